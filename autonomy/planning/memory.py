"""A simple cone memory in the map frame, for when no SLAM map arrives.

Detections (already transformed into the map frame) within ``assoc_radius_m`` of a remembered cone update
it (running mean of the position, colour votes weighted by the detector's colour probability); the others
become new cones. Cones seen fewer than ``min_hits`` times are not reported (single false detections). Each
cone keeps the stamp of its last sighting, so that the cones seen just now can be asked for (the SLAM map
takes a few sightings more before it has a new cone).
"""

from __future__ import annotations

import numpy as np

from autonomy.msgs import ConeColor
from autonomy.planning.params import MemoryParams

_N_COLORS = 5


class ConeMemory:
    """Accumulated cone positions and colours [map frame]."""

    def __init__(self, params: MemoryParams | None = None) -> None:
        self.params = params if params is not None else MemoryParams()
        self._xy = np.zeros((0, 2))
        self._n = np.zeros(0)
        self._votes = np.zeros((0, _N_COLORS))
        self._seen = np.zeros(0)

    def __len__(self) -> int:
        return int(np.count_nonzero(self._n >= self.params.min_hits))

    def add(
        self,
        xy_map: np.ndarray,
        colors: np.ndarray,
        color_prob: np.ndarray | None = None,
        stamp: float = 0.0,
    ) -> None:
        """Merge one set of detections.

        Args:
            xy_map: (N, 2) detected cone positions in the map frame [m] (non-finite rows are ignored).
            colors: (N,) ConeColor values.
            color_prob: (N,) probability that each colour is right (default 1).
            stamp: time of the detections [s] (each cone they update or add was last seen then).
        """
        xy = np.asarray(xy_map, dtype=float).reshape(-1, 2)
        cols = np.asarray(colors).astype(np.int64).reshape(-1)
        prob = np.ones(len(xy)) if color_prob is None else np.asarray(color_prob, dtype=float).reshape(-1)
        ok = np.isfinite(xy).all(axis=1) & (cols >= 0) & (cols < _N_COLORS) & np.isfinite(prob)
        xy, cols, prob = xy[ok], cols[ok], prob[ok]
        if len(xy) == 0:
            return
        votes = np.zeros((len(xy), _N_COLORS))
        votes[np.arange(len(xy)), cols] = np.where(cols == ConeColor.UNKNOWN, 0.1, np.clip(prob, 0.05, 1.0))
        if len(self._xy):
            d2 = ((xy[:, None, :] - self._xy[None, :, :]) ** 2).sum(axis=2)
            j = np.argmin(d2, axis=1)
            hit = d2[np.arange(len(xy)), j] <= self.params.assoc_radius_m**2
        else:
            j = np.zeros(len(xy), np.int64)
            hit = np.zeros(len(xy), bool)
        if hit.any():
            k = j[hit]
            # running means (two detections of one cone in a scan both count)
            sums = self._xy * self._n[:, None]
            np.add.at(sums, k, xy[hit])
            np.add.at(self._n, k, 1.0)
            self._xy = sums / self._n[:, None]
            np.add.at(self._votes, k, votes[hit])
            self._seen[k] = stamp
        new = ~hit
        if new.any():
            self._xy = np.vstack([self._xy, xy[new]])
            self._n = np.concatenate([self._n, np.ones(int(new.sum()))])
            self._votes = np.vstack([self._votes, votes[new]])
            self._seen = np.concatenate([self._seen, np.full(int(new.sum()), float(stamp))])
        extra = len(self._xy) - self.params.max_cones
        if extra > 0:
            self._xy, self._n, self._votes = self._xy[extra:], self._n[extra:], self._votes[extra:]
            self._seen = self._seen[extra:]

    def cones(
        self, seen_since: float | None = None, min_hits: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Remembered cones seen at least ``min_hits`` times.

        Args:
            seen_since: only the cones last seen at or after this time [s] (None: all).
            min_hits: sightings a cone needs (None: ``params.min_hits``).

        Returns:
            ``(xy (M, 2) [m], colors (M,) int8)``; a cone's colour is its most voted known colour.
        """
        keep = self._n >= (self.params.min_hits if min_hits is None else min_hits)
        if seen_since is not None:
            keep &= self._seen >= seen_since
        votes = self._votes[keep]
        known = votes[:, 1:]
        col = np.where(known.max(axis=1) > 0.0, np.argmax(known, axis=1) + 1, ConeColor.UNKNOWN)
        return self._xy[keep].copy(), col.astype(np.int8)

"""Colour-aware centreline from a Delaunay triangulation of the cones.

The blue (left) and yellow (right) cones are triangulated; every triangle edge that joins a blue and a yellow
cone crosses the track, and its midpoint lies on the centreline. The midpoints are ordered from the car
forward by a greedy walk with heading continuity (each crossing edge also gives the track direction: the
blue cone lies to its left). Smoothing and resampling happen in :mod:`autonomy.planning.path`.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial import Delaunay, QhullError

from autonomy.msgs import ConeColor
from autonomy.planning.lane import LaneEstimate, walk
from autonomy.planning.params import CenterlineParams

# plain ints: comparing arrays with the enum members costs a conversion every time
_BLUE, _YELLOW = int(ConeColor.BLUE), int(ConeColor.YELLOW)


@functools.lru_cache(maxsize=8)
def _delaunay_edges(points: bytes, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Edges ``(i (E,), j (E,))`` of the Delaunay triangulation of ``n`` points (float64 x, y pairs as bytes),
    each edge once; None if the points span no triangle. Cached: between two planning cycles the cones near the
    car are often the same."""
    pts = np.frombuffer(points, dtype=np.float64).reshape(n, 2)
    try:
        tri = Delaunay(pts)
    except (QhullError, ValueError):
        return None
    simp, nb = tri.simplices, tri.neighbors
    # the edge opposite vertex k of triangle t is shared with triangle neighbors[t, k]: keep it once
    e0 = simp[:, [1, 2, 0]].ravel()
    e1 = simp[:, [2, 0, 1]].ravel()
    once = nb.ravel() < np.repeat(np.arange(len(simp)), 3)
    i, j = e0[once], e1[once]
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j


def crossing_edges(
    cones_xy: np.ndarray,
    colors: np.ndarray,
    min_width_m: float,
    max_width_m: float,
    fan_max_width_m: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Blue-yellow edges of the Delaunay triangulation of the blue and yellow cones.

    Args:
        cones_xy: (N, 2) cone positions [m]; colors: (N,) ConeColor values.
        min_width_m, max_width_m: accepted edge lengths [m].
        fan_max_width_m: a longer edge, up to this length [m], is accepted too where it shares a cone with an
            accepted one: the crossings of a wide hairpin fan out from its apex cone (None: no such edges).

    Returns:
        ``(blue_idx (E,), yellow_idx (E,))`` indices into ``cones_xy`` of each crossing edge's ends.
    """
    sel = np.flatnonzero((colors == _BLUE) | (colors == _YELLOW))
    empty = np.zeros(0, np.int64)
    if sel.size < 3:
        return empty, empty
    pts = np.ascontiguousarray(cones_xy[sel], dtype=np.float64)
    edges = _delaunay_edges(pts.tobytes(), len(pts))
    if edges is None:
        return empty, empty
    a, b = sel[edges[0]], sel[edges[1]]
    ca, cb = colors[a], colors[b]
    cross = ca != cb
    a, b, ca = a[cross], b[cross], ca[cross]
    blue = np.where(ca == _BLUE, a, b)
    yellow = np.where(ca == _BLUE, b, a)
    w = np.hypot(*(cones_xy[blue] - cones_xy[yellow]).T)
    keep = (w >= min_width_m) & (w <= max_width_m)
    if fan_max_width_m is not None and fan_max_width_m > max_width_m:
        fan = (w > max_width_m) & (w <= fan_max_width_m)
        if fan.any() and keep.any():
            shared = np.zeros(len(cones_xy), bool)
            shared[blue[keep]] = True
            shared[yellow[keep]] = True
            keep |= fan & (shared[blue] | shared[yellow])
    return blue[keep], yellow[keep]


def delaunay_centerline(
    cones_xy: np.ndarray,
    colors: np.ndarray,
    position: np.ndarray,
    heading: float,
    horizon_m: float,
    params: CenterlineParams,
) -> LaneEstimate:
    """Ordered centre points between blue and yellow cones, from the car forward.

    Args:
        cones_xy: (N, 2) cone positions [m] in any frame; colors: (N,) ConeColor values (others ignored).
        position: (2,) car position [m] and heading [rad] in that frame.
        horizon_m: length of the centreline to find [m].
        params: walk and width limits.

    Returns:
        A LaneEstimate of kind "centerline" (``ok`` false with a reason when no crossing lies ahead).
    """
    n_blue = int(np.count_nonzero(colors == _BLUE))
    n_yellow = int(np.count_nonzero(colors == _YELLOW))
    if n_blue < 2 or n_yellow < 2:
        return LaneEstimate.failed(
            f"fewer than two blue and two yellow cones ({n_blue}, {n_yellow})", "centerline"
        )
    blue, yellow = crossing_edges(
        cones_xy, colors, params.min_width_m, params.max_width_m, params.fan_max_width_m
    )
    if blue.size == 0:
        return LaneEstimate.failed("no blue-yellow edge crosses a track", "centerline")
    pb, py = cones_xy[blue], cones_xy[yellow]
    mid = 0.5 * (pb + py)
    # only crossings the walk can reach: ahead of its start and within the horizon
    ch, sh = np.cos(heading), np.sin(heading)
    rel = mid - np.asarray(position, float)
    lon = rel[:, 0] * ch + rel[:, 1] * sh
    reach = horizon_m + params.first_point_max_m
    keep = (lon > -params.start_behind_m - 1.0) & (np.einsum("ij,ij->i", rel, rel) < reach * reach)
    blue, yellow, pb, py, mid = blue[keep], yellow[keep], pb[keep], py[keep], mid[keep]
    if blue.size == 0:
        return LaneEstimate.failed("no blue-yellow track crossing ahead of the car", "centerline")
    d = pb - py
    w = np.hypot(d[:, 0], d[:, 1])
    tangent = np.column_stack([d[:, 1], -d[:, 0]]) / w[:, None]
    # start the walk a little behind the car so that the crossings beside it are found
    back = np.array([np.cos(heading), np.sin(heading)]) * params.start_behind_m
    order = walk(
        mid,
        tangent,
        np.asarray(position, float) - back,
        heading,
        horizon_m,
        params.max_step_m,
        params.max_turn_rad,
        params.turn_weight_m,
        params.first_point_max_m + params.start_behind_m,
        params.max_tangent_turn_rad,
    )
    if order.size < 2:
        return LaneEstimate.failed("no blue-yellow track crossing ahead of the car", "centerline")
    left_idx = _unique_in_order(blue[order])
    right_idx = _unique_in_order(yellow[order])
    return LaneEstimate(
        centre=mid[order],
        left=cones_xy[left_idx],
        right=cones_xy[right_idx],
        width=w[order],
        virtual_left=np.zeros(len(left_idx), bool),
        virtual_right=np.zeros(len(right_idx), bool),
        used=np.concatenate([left_idx, right_idx]),
        used_side=np.concatenate([np.ones(len(left_idx), np.int8), -np.ones(len(right_idx), np.int8)]),
        ok=True,
        kind="centerline",
    )


def _unique_in_order(idx: np.ndarray) -> np.ndarray:
    """The distinct values of ``idx`` in the order they first appear."""
    return np.fromiter(dict.fromkeys(idx.tolist()), dtype=idx.dtype)

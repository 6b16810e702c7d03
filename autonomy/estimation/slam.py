"""GraphSLAM over cones with iSAM2, then localisation against the frozen map; lap counting; map files.

Mapping (:class:`ConeSlam` in mode ``"mapping"``):

* a keyframe every ``keyframe_min_dist_m`` of travel (or ``keyframe_min_yaw_rad`` of turn): a Pose2
  variable ``X(k)``, a BetweenFactorPose2 from the EKF odometry since the previous keyframe (noise growing
  with distance and turn), and a BearingRangeFactor2D with a Huber-robust noise model for every detection
  paired with a landmark ``L(j)`` (Point2);
* data association by Mahalanobis gating and a joint compatibility test (:mod:`.association`); when the
  normal gates leave many cones unexplained near landmarks mapped long ago (a revisit), the association is
  retried with the loop-closure pose uncertainty, so that the drift of a lap does not make duplicates
  (wide gates only when needed: along a line of evenly spaced cones they are ambiguous);
* unpaired detections clearly away from every landmark go to a candidate buffer; a candidate becomes a
  landmark after ``confirm_hits`` sightings in keyframes where it was in view at least ``confirm_ratio`` of
  the time; its buffered sightings become its first factors. A frame with far more cones than usual (a burst
  of false detections) makes no new candidates;
* colour is a vote per landmark: a histogram over ConeColor weighted by ``color_prob``;
* between keyframes the frame only re-aligns the map pose (cheap localiser), nothing enters the graph.

Loop closure: once the car has travelled ``loop_min_distance_m``, left the start region and come back within
``loop_radius_m`` of the staging pose, re-observing ``loop_min_matches`` landmarks mapped in the first
``early_distance_m`` closes the loop; the map keeps growing for ``post_closure_distance_m`` (the start area is
seen again), then it is frozen: final iSAM2 iterations, duplicate merging, removal of landmarks seen too
rarely for how often they were in view; the mode becomes ``"localisation"``. Landmark covariances are the
information sum of their sightings (with the mapping pose uncertainty added to each), not iSAM2 marginals,
which would cost about a second for 300 cones.

Localisation (frozen map, or a known layout passed in for skidpad / acceleration / trackdrive): each frame is
associated with the map and the pose is corrected by the association's small least-squares fit, with a
prior from odometry; the map no longer changes.

Frames: detections are in base_link at their stamp; the caller gives the odometry pose ``T_odom_base`` at
that stamp. The SLAM keeps ``T_map_odom``; the map pose is ``T_map_odom * T_odom_base``.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from autonomy.estimation.association import Association, associate, inv2, to_map
from autonomy.estimation.params import SlamParams
from autonomy.msgs import ConeColor, ConeDetections, ConeMap

log = logging.getLogger(__name__)

Pose = tuple[float, float, float]
KnownMap = tuple[np.ndarray, np.ndarray] | ConeMap
N_COLORS = len(ConeColor)


# ------------------------------------------------------------------------------------------------ SE(2)
def compose(a: Pose, b: Pose) -> Pose:
    """``a * b`` for planar poses (x, y, yaw)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], _wrap(a[2] + b[2])


def inverse(a: Pose) -> Pose:
    """``a^-1`` for a planar pose."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return -c * a[0] - s * a[1], s * a[0] - c * a[1], _wrap(-a[2])


def between(a: Pose, b: Pose) -> Pose:
    """``a^-1 * b``."""
    return compose(inverse(a), b)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# ------------------------------------------------------------------------------------------ lap counter
class LapCounter:
    """Counts crossings of the start gate: the line through the staging pose, across its heading.

    A crossing counts when the car passes the line forwards, within ``half_width_m`` of the staging point,
    after at least ``min_distance_m`` of travel since the start or the previous count.

    Args:
        start_pose: staging pose (x [m], y [m], yaw [rad]) in map.
        half_width_m: half width of the gate [m].
        min_distance_m: travel between two counts [m].
    """

    def __init__(self, start_pose: Pose, half_width_m: float, min_distance_m: float) -> None:
        self.x0, self.y0 = float(start_pose[0]), float(start_pose[1])
        self.hx, self.hy = math.cos(start_pose[2]), math.sin(start_pose[2])
        self.half_width_m = half_width_m
        self.min_distance_m = min_distance_m
        self.laps = 0
        self.travelled_m = 0.0
        self._since_m = 0.0
        self._prev: tuple[float, float] | None = None

    def update(self, x: float, y: float) -> bool:
        """Feed the car's map position [m]. Returns True when this step completed a lap."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return False
        prev = self._prev
        self._prev = (x, y)
        if prev is None:
            return False
        step = math.hypot(x - prev[0], y - prev[1])
        self.travelled_m += step
        self._since_m += step
        s0 = (prev[0] - self.x0) * self.hx + (prev[1] - self.y0) * self.hy
        s1 = (x - self.x0) * self.hx + (y - self.y0) * self.hy
        lat = -(x - self.x0) * self.hy + (y - self.y0) * self.hx
        if s0 < 0.0 <= s1 and abs(lat) <= self.half_width_m and self._since_m >= self.min_distance_m:
            self.laps += 1
            self._since_m = 0.0
            return True
        return False


# ------------------------------------------------------------------------------------------- map files
def save_map(path: str | Path, cone_map: ConeMap) -> None:
    """Write a cone map as JSON (xy, colors, ids, cov, closed, laps).

    Args:
        path: the file to write.
        cone_map: the map (usually a frozen one).
    """
    data = {
        "version": 1,
        "frame": cone_map.frame,
        "closed": bool(cone_map.closed),
        "laps": int(cone_map.laps),
        "xy": np.asarray(cone_map.xy, float).tolist(),
        "colors": np.asarray(cone_map.colors, int).tolist(),
        "ids": np.asarray(cone_map.ids, int).tolist(),
        "cov": np.asarray(cone_map.cov, float).tolist(),
    }
    Path(path).write_text(json.dumps(data), encoding="utf-8")


def load_map(path: str | Path) -> ConeMap:
    """Read a map written by :func:`save_map` (or any JSON with at least ``xy``, optionally ``colors``,
    ``ids``, ``cov``).

    Raises:
        ValueError: the file is not a valid cone map (names the problem).
    """
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read a cone map: {exc}") from exc
    if not isinstance(data, dict) or "xy" not in data:
        raise ValueError(f"{path}: a cone map needs an 'xy' list of [x, y]")
    xy = np.asarray(data["xy"], float).reshape(-1, 2) if data["xy"] else np.zeros((0, 2))
    n = len(xy)
    colors = np.asarray(data.get("colors", [0] * n), np.int8)
    ids = np.asarray(data.get("ids", list(range(n))), np.int32)
    cov = (
        np.asarray(data.get("cov", [[[0.01, 0.0], [0.0, 0.01]]] * n), float).reshape(-1, 2, 2)
        if n
        else np.zeros((0, 2, 2))
    )
    if not (len(colors) == len(ids) == len(cov) == n):
        raise ValueError(f"{path}: xy, colors, ids and cov have different lengths")
    if not (np.isfinite(xy).all() and np.isfinite(cov).all()):
        raise ValueError(f"{path}: non-finite cone positions or covariances")
    if n and (colors.min() < 0 or colors.max() >= N_COLORS):
        raise ValueError(f"{path}: colours must be ConeColor values 0..{N_COLORS - 1}")
    return ConeMap(0.0, xy, colors, ids, cov, bool(data.get("closed", True)), int(data.get("laps", 0)))


# ----------------------------------------------------------------------------------------------- SLAM
@dataclass
class SlamStats:
    """Counters of the SLAM (frames are cone detection messages)."""

    frames: int = 0
    keyframes: int = 0
    rejected_backwards: int = 0
    rejected_size: int = 0
    rejected_frozen: int = 0
    rejected_nonfinite: int = 0
    rejected_pose: int = 0
    burst_frames: int = 0
    pairs: int = 0
    wide_gating: int = 0
    jc_dropped: int = 0
    candidates_made: int = 0
    landmarks_made: int = 0
    merged: int = 0
    removed_weak: int = 0
    loc_updates: int = 0
    loc_rejected: int = 0
    isam_errors: int = 0
    closure_t: float | None = None
    frozen_t: float | None = None


@dataclass
class _Candidate:
    xy: np.ndarray
    n_xy: int
    hits: int
    in_view: int
    last_t: float
    votes: np.ndarray
    obs: list[tuple[int, float, float, gtsam.noiseModel.Base]] = field(default_factory=list)


class ConeSlam:
    """Cone GraphSLAM (iSAM2) with loop closure, freezing and localisation against the frozen map.

    Args:
        params: SLAM settings.
        initial_pose: staging pose (x [m], y [m], yaw [rad]) in map; the odometry starts here too.
        known_map: a known layout, (xy (N, 2), colors (N,)) or a ConeMap; when given the SLAM only
            localises against it from the start.
        known_map_std_m: position uncertainty assumed for a known layout's cones [m].
    """

    def __init__(
        self,
        params: SlamParams,
        initial_pose: Pose = (0.0, 0.0, 0.0),
        known_map: KnownMap | None = None,
        known_map_std_m: float = 0.05,
    ) -> None:
        self.p = params
        self.initial_pose: Pose = (float(initial_pose[0]), float(initial_pose[1]), float(initial_pose[2]))
        self.T_map_odom: Pose = (0.0, 0.0, 0.0)
        self.stats = SlamStats()
        self.mode: Literal["mapping", "localisation"] = "mapping"
        self.closed = False
        self.stamp = 0.0
        self._last_stamp = -math.inf
        self._n_avg: float | None = None
        self._burst = False
        self._prev_xy: np.ndarray | None = None
        self._prev_odom: Pose | None = None
        self._travel_m = 0.0
        self._odom_prev: Pose | None = None
        self._left_start = False
        self._closure_travel: float | None = None
        # landmarks
        self._n = 0
        cap = 64
        self._xy = np.zeros((cap, 2))
        self._cov = np.zeros((cap, 2, 2))
        self._info = np.zeros((cap, 2, 2))
        self._votes = np.zeros((cap, N_COLORS))
        self._hits = np.zeros(cap, int)
        self._in_view = np.zeros(cap, int)
        self._born_m = np.zeros(cap)
        self._ids = np.zeros(cap, np.int32)
        self._candidates: list[_Candidate] = []
        # graph
        isam_params = gtsam.ISAM2Params()
        isam_params.setRelinearizeThreshold(params.relinearize_threshold)
        isam_params.relinearizeSkip = params.relinearize_skip
        self._isam: gtsam.ISAM2 | None = gtsam.ISAM2(isam_params)
        self._huber = gtsam.noiseModel.mEstimator.Huber.Create(params.huber_k)
        self._k = -1
        self._kf_odom: Pose | None = None
        self._kf_stamp = 0.0
        self._kf_speed: float | None = None  # mean speed over the step to the last keyframe [m/s]
        self._kf_reuses = 0  # stationary frames attached to the last keyframe
        self._kf_travel = 0.0
        self._since_refresh = 0
        # localiser
        self._loc_cov = np.diag(
            [params.loc_min_xy_std_m**2, params.loc_min_xy_std_m**2, params.loc_min_yaw_std_rad**2]
        )
        self._loc_odom: Pose | None = None
        self._loc_misses = 0
        if known_map is not None:
            self._load_known(known_map, known_map_std_m)

    # ------------------------------------------------------------------------------------ landmarks
    def _grow(self) -> None:
        cap = 2 * self._xy.shape[0]
        for name in ("_xy", "_cov", "_info", "_votes", "_hits", "_in_view", "_born_m", "_ids"):
            old = getattr(self, name)
            new = np.zeros((cap,) + old.shape[1:], old.dtype)
            new[: old.shape[0]] = old
            setattr(self, name, new)

    def _add_landmark(self, xy: np.ndarray, cov: np.ndarray, votes: np.ndarray, hits: int) -> int:
        if self._n >= self._xy.shape[0]:
            self._grow()
        j = self._n
        self._xy[j] = xy
        self._cov[j] = cov
        self._info[j] = np.linalg.inv(cov)
        self._votes[j] = votes
        self._hits[j] = hits
        self._in_view[j] = hits
        self._born_m[j] = self._travel_m
        self._ids[j] = j
        self._n += 1
        return j

    def _load_known(self, known: KnownMap, std_m: float) -> None:
        if isinstance(known, ConeMap):
            xy, colors, cov = (
                np.asarray(known.xy, float),
                np.asarray(known.colors, int),
                np.asarray(known.cov, float),
            )
        else:
            xy, colors = np.asarray(known[0], float), np.asarray(known[1], int)
            cov = np.tile(np.eye(2) * std_m * std_m, (len(xy), 1, 1))
        if xy.ndim != 2 or xy.shape[1] != 2 or len(colors) != len(xy) or not np.isfinite(xy).all():
            raise ValueError("known_map needs xy (N, 2) finite positions and N colours")
        cov = np.where(np.isfinite(cov), cov, 0.0)
        for i in range(len(xy)):
            votes = np.zeros(N_COLORS)
            votes[int(colors[i]) if 0 <= int(colors[i]) < N_COLORS else 0] = 1.0
            c = cov[i] + np.eye(2) * 1e-6
            self._add_landmark(xy[i], c, votes, 1)
        self._freeze_arrays()
        self._isam = None
        self.mode = "localisation"
        self.closed = True

    @property
    def n_landmarks(self) -> int:
        return self._n

    def landmark_colors(self) -> np.ndarray:
        """(N,) int8 ConeColor of each landmark: the colour with the most votes, UNKNOWN with no votes."""
        v = self._votes[: self._n]
        known = v[:, 1:]
        col = np.argmax(known, axis=1) + 1
        col[known.max(axis=1) <= 0.0] = ConeColor.UNKNOWN
        return col.astype(np.int8)

    def cone_map(self, stamp: float, laps: int = 0) -> ConeMap:
        """The landmarks as a ConeMap (copies).

        Args:
            stamp: message stamp [s].
            laps: lap count to report.
        """
        n = self._n
        return ConeMap(
            stamp,
            self._xy[:n].copy(),
            self.landmark_colors(),
            self._ids[:n].copy(),
            self._cov[:n].copy(),
            self.closed,
            laps,
        )

    # ------------------------------------------------------------------------------------ interface
    def map_pose(self, T_odom_base: Pose) -> Pose:
        """The map pose of base_link for an odometry pose: ``T_map_odom * T_odom_base``."""
        return compose(self.T_map_odom, T_odom_base)

    def update(self, det: ConeDetections, T_odom_base: Pose) -> bool:
        """Process one frame of cone detections.

        Args:
            det: detections in base_link (with covariance) at ``det.stamp``.
            T_odom_base: odometry pose (x, y, yaw) of base_link at ``det.stamp``.

        Returns:
            True if the frame was used; a rejected frame is logged and changes nothing.
        """
        st = self.stats
        st.frames += 1
        if not self._validate(det, T_odom_base):
            return False
        xy = np.asarray(det.xy, float).reshape(-1, 2)
        cov = np.asarray(det.cov, float).reshape(-1, 2, 2)
        colors = np.asarray(det.colors, int).reshape(-1)
        prob = np.asarray(det.color_prob, float).reshape(-1)
        rng = np.hypot(xy[:, 0], xy[:, 1])
        ok = np.isfinite(xy).all(axis=1) & np.isfinite(cov).all(axis=(1, 2))
        if not ok.all():
            st.rejected_nonfinite += int((~ok).sum())
            log.warning("SLAM: %d non-finite detections dropped at t=%.3f", int((~ok).sum()), det.stamp)
        ok &= (rng <= self.p.max_range_m) & (rng >= self.p.min_range_m)
        xy, cov, colors, prob, rng = xy[ok], cov[ok], colors[ok], prob[ok], rng[ok]
        cov = self._floor_cov(xy, rng, cov)
        colors = np.where((colors >= 0) & (colors < N_COLORS), colors, 0)
        prob = np.clip(np.nan_to_num(prob), 0.0, 1.0)
        self._advance_odom(T_odom_base)
        self.stamp = det.stamp
        self._burst = self._is_burst(len(xy), det.stamp)
        if self.mode == "localisation":
            self._localise(xy, cov, colors, T_odom_base)
            return True
        return self._map_frame(det.stamp, xy, cov, colors, prob, T_odom_base)

    def _validate(self, det: ConeDetections, T_odom_base: Pose) -> bool:
        st = self.stats
        if not math.isfinite(det.stamp) or det.stamp <= self._last_stamp:
            st.rejected_backwards += 1
            if st.rejected_backwards <= 10 or st.rejected_backwards % 100 == 0:
                log.warning(
                    "SLAM: detections stamped %.3f, not after %.3f: rejected", det.stamp, self._last_stamp
                )
            return False
        n = len(det)
        shapes = (np.shape(det.xy), np.shape(det.cov), np.shape(det.colors), np.shape(det.color_prob))
        if shapes != ((n, 2), (n, 2, 2), (n,), (n,)):
            st.rejected_size += 1
            log.warning("SLAM: malformed detections at t=%.3f (shapes %s): rejected", det.stamp, shapes)
            return False
        if not all(math.isfinite(v) for v in T_odom_base):
            st.rejected_pose += 1
            log.warning("SLAM: non-finite odometry pose at t=%.3f: frame rejected", det.stamp)
            return False
        if n > self.p.max_detections:
            st.rejected_size += 1
            log.warning(
                "SLAM: %d detections at t=%.3f exceed %d: frame rejected", n, det.stamp, self.p.max_detections
            )
            return False
        if det.frame != "base_link":
            st.rejected_pose += 1
            log.warning("SLAM: detections in frame %r (expected base_link): rejected", det.frame)
            return False
        xy = np.asarray(det.xy)
        if (
            n > 0
            and self._prev_xy is not None
            and self._prev_odom is not None
            and xy.shape == self._prev_xy.shape
            and np.array_equal(xy, self._prev_xy)
        ):
            moved = math.hypot(T_odom_base[0] - self._prev_odom[0], T_odom_base[1] - self._prev_odom[1])
            if moved >= self.p.frozen_min_motion_m:
                st.rejected_frozen += 1
                if st.rejected_frozen <= 10 or st.rejected_frozen % 100 == 0:
                    log.warning(
                        "SLAM: cone sensor frozen (identical frame after %.2f m) at t=%.3f: rejected",
                        moved,
                        det.stamp,
                    )
                self._last_stamp = det.stamp
                return False
        else:
            self._prev_xy = xy.copy()
            self._prev_odom = T_odom_base
        self._last_stamp = det.stamp
        return True

    def _is_burst(self, n: int, stamp: float) -> bool:
        """Far more cones than usual in this frame: new candidates from it are not trusted."""
        p = self.p
        burst = self._n_avg is not None and n > p.burst_factor * max(self._n_avg, p.burst_min_count)
        if burst:
            self.stats.burst_frames += 1
            if self.stats.burst_frames <= 10 or self.stats.burst_frames % 100 == 0:
                log.warning(
                    "SLAM: %d cones at t=%.3f against %.1f usually: no new landmarks from this frame",
                    n,
                    stamp,
                    self._n_avg,
                )
        else:
            self._n_avg = float(n) if self._n_avg is None else self._n_avg + 0.05 * (n - self._n_avg)
        return burst

    def _floor_cov(self, xy: np.ndarray, rng: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """Covariance with the range / bearing noise floors added (keeps it positive definite)."""
        p = self.p
        r = np.maximum(rng, 1e-3)
        ux, uy = xy[:, 0] / r, xy[:, 1] / r
        sr2 = p.min_range_std_m**2
        sb2 = (p.min_bearing_std_rad * r) ** 2
        out = 0.5 * (cov + cov.transpose(0, 2, 1))
        out[:, 0, 0] += sr2 * ux * ux + sb2 * uy * uy
        out[:, 1, 1] += sr2 * uy * uy + sb2 * ux * ux
        off = (sr2 - sb2) * ux * uy
        out[:, 0, 1] += off
        out[:, 1, 0] += off
        return out

    def _advance_odom(self, T_odom_base: Pose) -> None:
        if self._odom_prev is not None:
            self._travel_m += math.hypot(
                T_odom_base[0] - self._odom_prev[0], T_odom_base[1] - self._odom_prev[1]
            )
        self._odom_prev = T_odom_base
        pose = self.map_pose(T_odom_base)
        d_start = math.hypot(pose[0] - self.initial_pose[0], pose[1] - self.initial_pose[1])
        if d_start > self.p.loop_leave_radius_m:
            self._left_start = True

    # ------------------------------------------------------------------------------------ localiser
    def _localise(self, xy: np.ndarray, cov: np.ndarray, colors: np.ndarray, T_odom_base: Pose) -> bool:
        """Correct ``T_map_odom`` from one frame against the landmarks (no graph change)."""
        p = self.p
        prev = self._loc_odom if self._loc_odom is not None else T_odom_base
        step = between(prev, T_odom_base)
        dist = math.hypot(step[0], step[1])
        self._loc_odom = T_odom_base
        c = self._loc_cov
        c[0, 0] += (p.loc_xy_std_per_m * dist) ** 2
        c[1, 1] += (p.loc_xy_std_per_m * dist) ** 2
        c[2, 2] += (p.loc_yaw_std_per_m * dist) ** 2 + (p.odom_yaw_std_per_rad * abs(step[2])) ** 2
        if len(xy) < p.loc_min_matches or self._n == 0:
            return False
        c_gate = c
        if self.lost:
            c_gate = c + np.diag(
                [p.loop_pose_std_xy_m**2, p.loop_pose_std_xy_m**2, p.loop_pose_std_yaw_rad**2]
            )
        pose = self.map_pose(T_odom_base)
        floor = np.diag([p.loc_min_xy_std_m**2, p.loc_min_xy_std_m**2, p.loc_min_yaw_std_rad**2])
        a = associate(
            xy,
            cov,
            pose,
            c_gate,
            self._xy[: self._n],
            self._cov[: self._n],
            colors,
            self.landmark_colors(),
            p.gate_prob,
            p.joint_prob,
            p.new_landmark_prob,
            min_pose_cov=floor,
            radius_m=p.max_range_m + 5.0,
        )
        self.stats.jc_dropped += a.dropped
        corr = math.hypot(a.correction[0], a.correction[1])
        need = p.loc_min_matches * (2 if self.lost else 1)  # re-acquiring with wide gates needs more support
        if len(a) < need or (corr > p.loc_max_correction_m and not self.lost):
            self._loc_misses += 1
            self.stats.loc_rejected += 1
            return False
        new_pose = (
            pose[0] + float(a.correction[0]),
            pose[1] + float(a.correction[1]),
            _wrap(pose[2] + float(a.correction[2])),
        )
        self.T_map_odom = compose(new_pose, inverse(T_odom_base))
        P = a.pose_cov.copy()
        np.fill_diagonal(P, np.maximum(np.diag(P), np.diag(floor)))
        self._loc_cov = P
        self._loc_misses = 0
        self.stats.loc_updates += 1
        return True

    @property
    def lost(self) -> bool:
        """``loc_lost_after`` frames in a row with cones in view matched none of the map (frames with too few
        cones, e.g. past the end of a layout, do not count: odometry carries the pose there)."""
        return self._loc_misses >= self.p.loc_lost_after

    # -------------------------------------------------------------------------------------- mapping
    def _is_keyframe(self, T_odom_base: Pose) -> bool:
        if self._kf_odom is None:
            return True
        d = between(self._kf_odom, T_odom_base)
        return (
            math.hypot(d[0], d[1]) >= self.p.keyframe_min_dist_m or abs(d[2]) >= self.p.keyframe_min_yaw_rad
        )

    def _revisit(self, pose: Pose, xy: np.ndarray) -> bool:
        """Landmarks mapped long ago (in travel) are in this frame's view: a loop may be closing."""
        n = self._n
        if n == 0 or len(xy) == 0:
            return False
        old = np.nonzero(self._born_m[:n] < self._travel_m - self.p.loop_min_distance_m)[0]
        if old.size == 0:
            return False
        return bool(self._in_view_of(xy, pose, self._xy[old], margin_m=3.0).any())

    def _in_view_of(self, xy: np.ndarray, pose: Pose, pts: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """Which map points lie in the region a frame's detections cover (their range and bearing span)."""
        rng = np.hypot(xy[:, 0], xy[:, 1])
        brg = np.arctan2(xy[:, 1], xy[:, 0])
        r_max, b_lo, b_hi = float(rng.max()) + margin_m, float(brg.min()), float(brg.max())
        c, s = math.cos(pose[2]), math.sin(pose[2])
        dx, dy = pts[:, 0] - pose[0], pts[:, 1] - pose[1]
        bx, by = c * dx + s * dy, -s * dx + c * dy
        rr, bb = np.hypot(bx, by), np.arctan2(by, bx)
        slack = np.arctan2(margin_m, np.maximum(rr, 1.0))
        return (rr <= r_max) & (bb >= b_lo - slack) & (bb <= b_hi + slack) & (rr >= self.p.min_range_m)

    def _map_frame(
        self,
        stamp: float,
        xy: np.ndarray,
        cov: np.ndarray,
        colors: np.ndarray,
        prob: np.ndarray,
        T_odom_base: Pose,
    ) -> bool:
        p = self.p
        pose = self.map_pose(T_odom_base)
        floor = np.diag([p.pose_std_xy_m**2, p.pose_std_xy_m**2, p.pose_std_yaw_rad**2]) * 0.25
        lm_xy, lm_cov, lm_col = self._xy[: self._n], self._cov[: self._n], self.landmark_colors()

        def run(sxy: float, syaw: float) -> Association:
            pose_cov = np.diag([sxy * sxy, sxy * sxy, syaw * syaw])
            return associate(
                xy,
                cov,
                pose,
                pose_cov,
                lm_xy,
                lm_cov,
                colors,
                lm_col,
                p.gate_prob,
                p.joint_prob,
                p.new_landmark_prob,
                min_pose_cov=floor,
                radius_m=p.max_range_m + 5.0,
                taken_min_separation_m=p.new_landmark_min_separation_m,
            )

        a = run(p.pose_std_xy_m, p.pose_std_yaw_rad)
        # near landmarks mapped long ago the drift of a loop may exceed the normal gates: only when the
        # normal gates leave many cones unexplained, try the wide ones, and keep them if they explain more
        unexplained = len(xy) - len(a)
        if unexplained >= max(3, 0.3 * len(xy)) and self._revisit(pose, xy):
            b = run(p.loop_pose_std_xy_m, p.loop_pose_std_yaw_rad)
            self.stats.wide_gating += 1
            kept = set(zip(a.det_idx.tolist(), a.lm_idx.tolist(), strict=True))
            kept &= set(zip(b.det_idx.tolist(), b.lm_idx.tolist(), strict=True))
            # the wide pairing must explain more and keep what the normal one explained (not a shifted fit)
            if len(b) >= len(a) + 3 and len(kept) >= len(a) - 1:
                a = b
        self.stats.jc_dropped += a.dropped
        self.stats.pairs += len(a)
        corrected = (
            pose[0] + float(a.correction[0]),
            pose[1] + float(a.correction[1]),
            _wrap(pose[2] + float(a.correction[2])),
        )
        if len(a):
            self._votes[a.lm_idx, colors[a.det_idx]] += np.where(colors[a.det_idx] > 0, prob[a.det_idx], 0.0)
        if self._is_stationary(T_odom_base):
            # a car waiting in staging sees the same cones at 10 Hz for minutes: past a few frames more
            # factors on the same keyframe add no information, only iSAM2 cost (it grows with each one)
            if self._kf_reuses < p.stationary_max_frames:
                self._kf_reuses += 1
                self._keyframe(stamp, xy, cov, colors, prob, T_odom_base, corrected, a, reuse=True)
        elif self._is_keyframe(T_odom_base):
            self._keyframe(stamp, xy, cov, colors, prob, T_odom_base, corrected, a, reuse=False)
        elif (
            len(a) >= p.loc_min_matches
            and math.hypot(a.correction[0], a.correction[1]) <= p.loc_max_correction_m
        ):
            self.T_map_odom = compose(corrected, inverse(T_odom_base))
        return True

    def _is_stationary(self, T_odom_base: Pose) -> bool:
        """The car has not moved since the last keyframe: this frame's sightings attach to it."""
        if self._kf_odom is None:
            return False
        d = between(self._kf_odom, T_odom_base)
        return math.hypot(d[0], d[1]) < self.p.stationary_dist_m and abs(d[2]) < self.p.stationary_yaw_rad

    def _br_noise(self, x: float, y: float, C: np.ndarray) -> tuple[float, float, gtsam.noiseModel.Base]:
        """Bearing [rad], range [m] and the Huber-robust noise model of a detection at (x, y) with cov C."""
        r2 = x * x + y * y
        r = math.sqrt(r2)
        (cxx, cxy), (_, cyy) = C.tolist()
        # J = [[-y / r2, x / r2], [x / r, y / r]];  S = J C J^T
        bb = (y * y * cxx - 2.0 * x * y * cxy + x * x * cyy) / (r2 * r2)
        rr = (x * x * cxx + 2.0 * x * y * cxy + y * y * cyy) / r2
        br = (-x * y * cxx + (x * x - y * y) * cxy + x * y * cyy) / (r2 * r)
        bb = max(bb, self.p.min_bearing_std_rad**2)
        rr = max(rr, self.p.min_range_std_m**2)
        br = max(-0.99 * math.sqrt(bb * rr), min(br, 0.99 * math.sqrt(bb * rr)))
        S = np.array([[bb, br], [br, rr]])
        model = gtsam.noiseModel.Robust.Create(self._huber, gtsam.noiseModel.Gaussian.Covariance(S))
        return math.atan2(y, x), r, model

    def _step_speed(self, d: Pose, stamp: float) -> float:
        """Mean speed [m/s] over the odometry step ``d`` from the last keyframe to ``stamp``."""
        dt = stamp - self._kf_stamp
        return math.hypot(d[0], d[1]) / dt if dt > 1e-3 else (self._kf_speed or 0.0)

    def _odom_noise(self, d: Pose, dv_mps: float = 0.0) -> gtsam.noiseModel.Base:
        """Noise of the odometry step ``d``: it grows with the travel, the turn and the change of speed
        ``dv_mps`` since the step before (the wheels slip under braking and traction: in the sim the
        odometry reads up to 4 % long into a braking zone, against 0.3 % at constant speed)."""
        p = self.p
        dist = math.hypot(d[0], d[1])
        s_long = p.odom_xy_std_min_m + p.odom_long_std_per_m * dist + p.odom_long_std_per_mps * dv_mps
        s_lat = p.odom_xy_std_min_m + p.odom_lat_std_per_m * dist + p.odom_lat_std_per_rad * abs(d[2])
        s_yaw = p.odom_yaw_std_min_rad + p.odom_yaw_std_per_m * dist + p.odom_yaw_std_per_rad * abs(d[2])
        return gtsam.noiseModel.Diagonal.Sigmas(np.array([s_long, s_lat, s_yaw]))

    def _keyframe(
        self,
        stamp: float,
        xy: np.ndarray,
        cov: np.ndarray,
        colors: np.ndarray,
        prob: np.ndarray,
        T_odom_base: Pose,
        pose: Pose,
        a: Association,
        reuse: bool,
    ) -> None:
        """Add a keyframe (or, with ``reuse``, attach this stationary frame's sightings to the last one)."""
        assert self._isam is not None
        p = self.p
        st = self.stats
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        if reuse:
            k = self._k
            pose = self.map_pose(T_odom_base)
        else:
            k = self._k + 1
            values.insert(X(k), gtsam.Pose2(*pose))
            if self._kf_odom is None:
                sig = np.array([p.prior_xy_std_m, p.prior_xy_std_m, p.prior_yaw_std_rad])
                graph.add(
                    gtsam.PriorFactorPose2(X(k), gtsam.Pose2(*pose), gtsam.noiseModel.Diagonal.Sigmas(sig))
                )
            else:
                d = between(self._kf_odom, T_odom_base)
                speed = self._step_speed(d, stamp)
                dv = abs(speed - self._kf_speed) if self._kf_speed is not None else 0.0
                graph.add(gtsam.BetweenFactorPose2(X(k - 1), X(k), gtsam.Pose2(*d), self._odom_noise(d, dv)))
        for i, j in zip(a.det_idx.tolist(), a.lm_idx.tolist(), strict=True):
            b, r, model = self._br_noise(float(xy[i, 0]), float(xy[i, 1]), cov[i])
            graph.add(gtsam.BearingRangeFactor2D(X(k), L(j), gtsam.Rot2(b), r, model))
        # landmark information (approximate covariance for gating) from this frame's pairs
        if len(a):
            self._hits[a.lm_idx] += 1
            _, cov_map, _ = to_map(xy[a.det_idx], cov[a.det_idx], pose)
            self._info[a.lm_idx] += inv2(cov_map + np.eye(2) * p.pose_std_xy_m**2)
            self._cov[a.lm_idx] = inv2(self._info[a.lm_idx])
        new_lms = self._candidates_step(stamp, k, xy, cov, colors, prob, pose, a, graph, values)
        self._view_counts(xy, pose)
        try:
            self._isam.update(graph, values)
            est_pose = self._isam.calculateEstimatePose2(X(k))
        except RuntimeError as exc:
            st.isam_errors += 1
            log.error("SLAM: iSAM2 update failed at t=%.3f (%s): keyframe dropped", stamp, exc)
            self._n -= len(new_lms)
            return
        if not reuse:
            if self._kf_odom is not None:
                self._kf_speed = self._step_speed(between(self._kf_odom, T_odom_base), stamp)
            self._k = k
            self._kf_odom = T_odom_base
            self._kf_stamp = stamp
            self._kf_reuses = 0
            st.keyframes += 1
        T_map_base = (est_pose.x(), est_pose.y(), est_pose.theta())
        self.T_map_odom = compose(T_map_base, inverse(T_odom_base))
        self._since_refresh += 1
        closing = self._check_closure(stamp, a)
        if closing or self._since_refresh >= p.refresh_every:
            self._refresh_all()
        else:
            for j in set(a.lm_idx.tolist()) | set(new_lms):
                self._xy[j] = self._isam.calculateEstimatePoint2(L(j))
        if (
            self._closure_travel is not None
            and self._travel_m - self._closure_travel >= p.post_closure_distance_m
        ):
            self.freeze(stamp)
        elif st.keyframes >= p.max_keyframes:
            log.warning("SLAM: %d keyframes without a loop closure: map frozen", st.keyframes)
            self.freeze(stamp)

    def _refresh_all(self) -> None:
        assert self._isam is not None
        self._since_refresh = 0
        if self._n == 0:
            return
        est = self._isam.calculateEstimate()
        pts = gtsam.utilities.extractPoint2(est)
        self._xy[: len(pts)] = pts

    def _view_counts(self, xy: np.ndarray, pose: Pose) -> None:
        """Count, per landmark and candidate, the keyframes whose field of view held it."""
        if len(xy) == 0:
            return
        if self._n:
            self._in_view[: self._n] += self._in_view_of(xy, pose, self._xy[: self._n])
        if self._candidates:
            vis = self._in_view_of(xy, pose, np.array([cd.xy for cd in self._candidates]))
            for cd, v in zip(self._candidates, vis.tolist(), strict=True):
                cd.in_view += int(v)

    def _candidates_step(
        self,
        stamp: float,
        k: int,
        xy: np.ndarray,
        cov: np.ndarray,
        colors: np.ndarray,
        prob: np.ndarray,
        pose: Pose,
        a: Association,
        graph: gtsam.NonlinearFactorGraph,
        values: gtsam.Values,
    ) -> list[int]:
        """Match this keyframe's new detections to candidates, promote confirmed ones, age out stale ones.

        Returns the indices of the landmarks created (their values and factors are added to the update).
        """
        p = self.p
        cands = self._candidates
        cands[:] = [cd for cd in cands if stamp - cd.last_t <= p.candidate_timeout_s]
        created: list[int] = []
        if a.new_idx.size == 0:
            return created
        p_map, _, _ = to_map(xy[a.new_idx], cov[a.new_idx], pose)
        taken: set[int] = set()
        n0 = len(cands)
        d = np.zeros((len(p_map), 0))
        if n0:
            C = np.array([cd.xy for cd in cands])
            d = np.linalg.norm(p_map[:, None, :] - C[None, :, :], axis=2)
        for row, i in enumerate(a.new_idx.tolist()):
            b, r, model = self._br_noise(float(xy[i, 0]), float(xy[i, 1]), cov[i])
            vote = np.zeros(N_COLORS)
            if colors[i] > 0:
                vote[colors[i]] = prob[i]
            best = -1
            if n0:
                order = np.argsort(d[row])
                for ci in order.tolist():
                    if d[row, ci] > p.candidate_gate_m:
                        break
                    if ci not in taken:
                        best = ci
                        break
            if best < 0:
                if self._burst:
                    continue
                cands.append(_Candidate(p_map[row].copy(), 1, 1, 1, stamp, vote, [(k, b, r, model)]))
                self.stats.candidates_made += 1
                continue
            taken.add(best)
            cd = cands[best]
            cd.xy = (cd.xy * cd.n_xy + p_map[row]) / (cd.n_xy + 1)
            cd.n_xy += 1
            cd.hits += 1
            cd.last_t = stamp
            cd.votes += vote
            cd.obs.append((k, b, r, model))
        keep: list[_Candidate] = []
        for cd in cands:
            if cd.hits >= p.confirm_hits and cd.hits >= p.confirm_ratio * cd.in_view:
                j = self._add_landmark(
                    cd.xy, np.eye(2) * (p.pose_std_xy_m**2 + 0.01) / cd.hits, cd.votes, cd.hits
                )
                values.insert(L(j), gtsam.Point2(*cd.xy))
                for kk, b, r, model in cd.obs:
                    graph.add(gtsam.BearingRangeFactor2D(X(kk), L(j), gtsam.Rot2(b), r, model))
                created.append(j)
                self.stats.landmarks_made += 1
            else:
                keep.append(cd)
        cands[:] = keep
        return created

    def _check_closure(self, stamp: float, a: Association) -> bool:
        """Detect the loop closure: early landmarks re-observed after a lap."""
        p = self.p
        if self._closure_travel is not None or not self._left_start or self._travel_m < p.loop_min_distance_m:
            return False
        pose = self.map_pose(self._kf_odom) if self._kf_odom is not None else self.initial_pose
        if math.hypot(pose[0] - self.initial_pose[0], pose[1] - self.initial_pose[1]) > p.loop_radius_m:
            return False
        if len(a) == 0:
            return False
        early = self._born_m[a.lm_idx] <= p.early_distance_m
        if int(early.sum()) < p.loop_min_matches:
            return False
        self._closure_travel = self._travel_m
        self.stats.closure_t = stamp
        log.info(
            "SLAM: loop closed at t=%.2f after %.1f m (%d early cones re-observed)",
            stamp,
            self._travel_m,
            int(early.sum()),
        )
        return True

    # --------------------------------------------------------------------------------------- freeze
    def freeze(self, stamp: float | None = None) -> None:
        """Freeze the map: final optimisation, duplicate merging, weak landmarks out; then localise only."""
        if self.mode == "localisation":
            return
        if self._isam is not None and self._n:
            try:
                for _ in range(3):
                    self._isam.update()
                self._refresh_all()
            except RuntimeError as exc:
                self.stats.isam_errors += 1
                log.error("SLAM: final optimisation failed (%s): map frozen as is", exc)
            if self._k >= 0 and self._kf_odom is not None:
                est = self._isam.calculateEstimatePose2(X(self._k))
                self.T_map_odom = compose((est.x(), est.y(), est.theta()), inverse(self._kf_odom))
        self._merge_duplicates()
        self._remove_weak()
        self._freeze_arrays()
        self._isam = None
        self._candidates.clear()
        self.mode = "localisation"
        self.closed = self._closure_travel is not None
        self.stats.frozen_t = stamp if stamp is not None else self.stamp
        self._loc_misses = 0
        self._loc_odom = self._odom_prev
        log.info("SLAM: map frozen with %d cones", self._n)

    def _merge_duplicates(self) -> None:
        n = self._n
        if n < 2 or self.p.merge_distance_m <= 0.0:
            return
        xy = self._xy[:n]
        d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=2)
        np.fill_diagonal(d, np.inf)
        parent = list(range(n))

        def root(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for i, j in zip(*np.nonzero(np.triu(d < self.p.merge_distance_m)), strict=True):
            ri, rj = root(int(i)), root(int(j))
            if ri != rj:
                parent[max(ri, rj)] = min(ri, rj)
        groups: dict[int, list[int]] = {}
        for i in range(n):
            groups.setdefault(root(i), []).append(i)
        if len(groups) == n:
            return
        keep = sorted(groups)
        for r, members in groups.items():
            if len(members) == 1:
                continue
            info = inv2(self._cov[members])
            C = np.linalg.inv(info.sum(axis=0))
            self._xy[r] = C @ np.einsum("kij,kj->i", info, self._xy[members])
            self._cov[r] = C
            self._votes[r] = self._votes[members].sum(axis=0)
            self._hits[r] = self._hits[members].sum()
            self._in_view[r] = self._in_view[members].max()
            self.stats.merged += len(members) - 1
        self._select(np.array(keep))

    def _remove_weak(self) -> None:
        n = self._n
        if n == 0:
            return
        ratio = self._hits[:n] / np.maximum(self._in_view[:n], 1)
        weak = (ratio < self.p.min_hit_ratio) & (self._hits[:n] < 3 * self.p.confirm_hits)
        if weak.any():
            self.stats.removed_weak += int(weak.sum())
            self._select(np.nonzero(~weak)[0])

    def _select(self, idx: np.ndarray) -> None:
        for name in ("_xy", "_cov", "_info", "_votes", "_hits", "_in_view", "_born_m", "_ids"):
            arr = getattr(self, name)
            sel = arr[idx].copy()
            arr[: len(idx)] = sel
        self._n = len(idx)

    def _freeze_arrays(self) -> None:
        n = self._n
        self._xy = self._xy[:n].copy()
        self._cov = self._cov[:n].copy()
        self._votes = self._votes[:n].copy()
        self._hits = self._hits[:n].copy()
        self._in_view = self._in_view[:n].copy()
        self._born_m = self._born_m[:n].copy()
        self._ids = self._ids[:n].copy()
        self._info = self._info[:n].copy()

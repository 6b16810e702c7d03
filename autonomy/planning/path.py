"""The local path planner's entry point, used the way teams use ft-fsd-path-planning.

``plan_path(cones_xy, colors, position, heading)`` returns the centre path ahead of the car in the frame of its
input. It tries the colour-aware Delaunay centreline first (:mod:`autonomy.planning.centerline`) and falls back
to the colour-free boundary planner (:mod:`autonomy.planning.boundaries`) when colours are missing or wrong or
the centreline is short. Either lane is smoothed with a spline, resampled and checked: long enough, no sharper
than a track allows, and no cone on the path. Where the centre is sharper than the car can steer (a tight
hairpin) or the car follows a line off it, the path is the curvature-limited line inside the lane
(:mod:`autonomy.planning.local_line`), stitched to the previous plan; the lane is still checked on its centre.
Bad input never raises: the result has ``valid`` false and a ``reason``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from autonomy.msgs import ConeColor
from autonomy.planning.boundaries import grow_boundaries
from autonomy.planning.centerline import delaunay_centerline
from autonomy.planning.geometry import arc_length, point_distances, project, signed_offsets, smooth
from autonomy.planning.lane import LaneEstimate
from autonomy.planning.local_line import curvature_limited_path
from autonomy.planning.params import LocalLineParams, PlanningParams

# plain ints: comparing arrays with the enum members costs a conversion every time
_UNKNOWN, _BLUE, _YELLOW = int(ConeColor.UNKNOWN), int(ConeColor.BLUE), int(ConeColor.YELLOW)

_CAR_CLEARANCE_M = 0.85  # a cone nearer the path than this would touch the car (half width + cone radius)
_BOUNDARY_TOLERANCE_M = 0.6  # boundary cones lie within this of half the lane width from the centre path
_DEPART_REACH_M = 10.0  # a fallback path is compared with the previous plan over this much of it
_DEPART_LIMIT_M = 1.0  # the only path found leaves the previous plan by more than this: keep that plan
_SIDE_BAND_M = (0.9, 3.0)  # a cone without a side colour this far left or right of the previous plan is on
# that side (for the colour-aware lane)
_EXTEND_AGREE_M = 0.3  # a colour-aware path is extended only where the longer one stays this close to it
_SWITCH_LIMIT_M = 0.4  # a longer colour-free path that leaves the previous plan by more than this (and more
# than the colour-aware path does) is not taken for its length alone


_DEFAULT_PARAMS = PlanningParams()


def _e2() -> np.ndarray:
    return np.zeros((0, 2))


@dataclass(frozen=True, slots=True)
class PlannedPath:
    """A planned centre path.

    Attributes:
        xy: (M, 2) path points [m], every ``planning.speed.ds_m``, from just behind the car forward.
        curvature: (M,) signed curvature [1/m], positive to the left.
        left, right: (K, 2) boundary points [m] the path was built from (virtual cones included).
        valid: a safe path was found; otherwise ``reason`` says why and the arrays may be empty.
        kind: "centerline" (colour-aware) or "boundary" (colour-free).
        departs: not valid because the only path found leaves ``previous`` (the plan the car is on) by more
            than ``_DEPART_LIMIT_M`` within ``_DEPART_REACH_M``: keep the previous plan for now.
        lane_m: length [m] of the lane known from the path's start: more than :attr:`length_m` where the lane
            goes on beyond the colours, through uncoloured cones or the ``seen_xy`` ones (a car on the path can
            stop within it); 0 when no more than the path is known.
        lane_curvature_1pm: the sharpest curvature [1/m] of that known lane beyond the path's end (0 if none).
    """

    xy: np.ndarray = field(default_factory=_e2)
    curvature: np.ndarray = field(default_factory=lambda: np.zeros(0))
    left: np.ndarray = field(default_factory=_e2)
    right: np.ndarray = field(default_factory=_e2)
    valid: bool = False
    reason: str = ""
    kind: str = "centerline"
    departs: bool = False
    lane_m: float = 0.0
    lane_curvature_1pm: float = 0.0

    @property
    def length_m(self) -> float:
        """Path length [m]."""
        return float(arc_length(self.xy)[-1]) if len(self.xy) > 1 else 0.0


def _previous(previous: np.ndarray | None) -> np.ndarray | None:
    """The previous path as (P >= 2, 2) finite floats, or None (a malformed one is ignored)."""
    if previous is None:
        return None
    try:
        prev = np.asarray(previous, dtype=float)
    except (TypeError, ValueError):
        return None
    if prev.ndim != 2 or prev.shape[1] != 2 or len(prev) < 2 or not np.isfinite(prev).all():
        return None
    return prev


def _invalid(reason: str, kind: str = "centerline") -> PlannedPath:
    return PlannedPath(valid=False, reason=reason, kind=kind)


def plan_path(
    cones_xy: np.ndarray,
    colors: np.ndarray,
    position: np.ndarray,
    heading: float,
    params: PlanningParams | None = None,
    previous: np.ndarray | None = None,
    speed_mps: float = 0.0,
    seen_xy: np.ndarray | None = None,
    seen_colors: np.ndarray | None = None,
    cut_turns: bool = False,
) -> PlannedPath:
    """Plan the centre path ahead of the car from the cones around it.

    Args:
        cones_xy: (N, 2) cone positions [m] in any frame (base_link or map).
        colors: (N,) ConeColor integer values; UNKNOWN (0) allowed, orange cones count as unknown.
        position: (2,) car position [m] in the cones' frame.
        heading: car yaw [rad] in the cones' frame.
        params: planner settings (defaults if None).
        previous: (P, 2) the path planned last time, in the same frame, or None. Where the path leaves the
            centre to stay drivable (a hairpin) it continues this one from the car on; an UNKNOWN cone 0.9-3 m
            beside it counts as a cone of that side for the colour-aware lane.
        speed_mps: the car's speed; such a path swerves no harder than the car can at the speed it can have.
        seen_xy, seen_colors: (K, 2) / (K,) more cones, seen but not yet mapped (a SLAM map ends short of what
            the sensors see): they count for ``lane_m`` only, not for the path (ignored if malformed).
        cut_turns: where the lane leaves room and its centre is steerable, the path cuts the turns inside it
            (:func:`autonomy.planning.local_line.curvature_limited_path` with ``race``: curvature lowered beyond
            ``params.local_line.race_curvature_1pm``); every line then keeps ``race_clearance_m`` (outside a
            turn ``race_outside_clearance_m``) to the lane's edges and cones where the centre turns no sharper
            than ``race_hairpin_curvature_1pm``, and ``previous`` up to ``race_stitch_m`` past the car.

    Returns:
        A :class:`PlannedPath` in the frame of the input. ``valid`` is false (with ``reason``) for fewer than
        two cones per side, non-finite input, or cones that form no track; it never raises on bad input. With
        ``previous``, it is also false, with ``departs`` set, when only the colour-free lane was found and it
        leaves ``previous`` by more than 1 m within 10 m (a caller keeps its previous path for a few cycles).
    """
    p = params if params is not None else _DEFAULT_PARAMS
    try:
        cones = np.asarray(cones_xy, dtype=float)
        cols = np.asarray(colors).astype(np.int64, copy=False)
        pos = np.asarray(position, dtype=float).reshape(-1)
        yaw = float(heading)
    except (TypeError, ValueError) as exc:
        return _invalid(f"unreadable input: {exc}")
    if cones.ndim != 2 or cones.shape[1] != 2:
        return _invalid(f"cones_xy must be (N, 2), got {cones.shape}")
    if cols.shape != (cones.shape[0],):
        return _invalid(f"colors must be ({cones.shape[0]},), got {cols.shape}")
    if pos.shape != (2,):
        return _invalid(f"position must be (2,), got {pos.shape}")
    if not (np.isfinite(cones).all() and np.isfinite(pos).all() and math.isfinite(yaw)):
        return _invalid("non-finite input (NaN or inf)")
    prev = _previous(previous)
    try:
        v0 = max(float(speed_mps), 0.0)
    except (TypeError, ValueError):
        v0 = 0.0
    if not math.isfinite(v0):
        v0 = 0.0
    if cones.shape[0] < 4:
        return _invalid(f"fewer than two cones per side ({cones.shape[0]} cones)")
    # keep the cones near the car, and not far behind it
    rel = cones - pos
    ch, sh = math.cos(yaw), math.sin(yaw)
    lon = rel[:, 0] * ch + rel[:, 1] * sh
    near = (np.einsum("ij,ij->i", rel, rel) <= p.crop_radius_m**2) & (lon > -6.0)
    cones, cols, lon = cones[near], cols[near], lon[near]
    if cones.shape[0] < 4:
        return _invalid(f"fewer than two cones per side ({cones.shape[0]} cones near the car)")
    reach = min(p.horizon_m, float(np.max(lon)) - 2.0)
    # orange cones mark zones on both sides: no colour cue for the sides
    side_cols = np.where((cols == _BLUE) | (cols == _YELLOW), cols, _UNKNOWN)
    reasons: list[str] = []
    best: PlannedPath | None = None
    # a cone the camera gave no colour beside the plan the car is on takes the side it lies on there: the
    # colour-aware lane keeps its corner cones (on thin, without one it cut the corner over it and ended there).
    # Orange cones are left out: they stand at zone and timekeeping lines, often off the lane's edges
    lane_cols = _sides_from(cones, cols, side_cols, prev) if prev is not None else side_cols
    lane = delaunay_centerline(cones, lane_cols, pos, yaw, p.horizon_m, p.centerline)
    if lane.ok:
        res = _finish(lane, cones, pos, yaw, p, prev, v0, cut_turns)
        if res.valid:
            # the lane ends where the camera's colours end, short of the cones the car sees: how far it goes on
            # through the uncoloured cones beyond (the car need only stop within the known lane)
            ext_cones, ext_cols = _with_seen(cones, lane_cols, seen_xy, seen_colors, pos, p.crop_radius_m)
            more = ext_cols == _UNKNOWN
            more[len(cones) :] = True
            if _more_beyond(res.xy, ext_cones, more, p.boundaries.max_gap_m):
                res = _extended(res, cones, ext_cones, ext_cols, pos, yaw, p, prev, v0, cut_turns)
        if res.valid and res.length_m >= 0.6 * reach:
            return res
        if res.valid:
            best = res
        else:
            reasons.append(f"centerline: {res.reason}")
    else:
        reasons.append(f"centerline: {lane.reason}")
    lane_b = grow_boundaries(cones, side_cols, pos, yaw, p.horizon_m, p.boundaries)
    if lane_b.ok:
        res_b = _finish(lane_b, cones, pos, yaw, p, prev, v0, cut_turns)
        if res_b.valid and best is None and prev is not None:
            # the colour-aware lane failed for this frame (a kink in it, a cone misread): a colour-free lane
            # that goes elsewhere than the plan the car is on is more likely a wrong lane than a new track (on
            # thin, one such frame in a hairpin had the car steer away and meet the turn at full lock)
            gone = _departure(res_b.xy, pos, prev)
            if gone > _DEPART_LIMIT_M:
                reasons.append(f"boundary: leaves the previous path by {gone:.1f} m")
                return PlannedPath(
                    left=res_b.left,
                    right=res_b.right,
                    valid=False,
                    reason="; ".join(reasons),
                    kind="boundary",
                    departs=True,
                )
        if res_b.valid and (
            best is None
            or (res_b.length_m > best.length_m + 1.0 and not _departs(res_b.xy, best.xy, pos, prev))
        ):
            best = res_b
        elif not res_b.valid:
            reasons.append(f"boundary: {res_b.reason}")
    else:
        reasons.append(f"boundary: {lane_b.reason}")
    if best is not None:
        return best
    return _invalid("; ".join(reasons), "boundary")


def _sides_from(cones: np.ndarray, cols: np.ndarray, side_cols: np.ndarray, prev: np.ndarray) -> np.ndarray:
    """``side_cols`` with each cone of colour UNKNOWN in ``cols`` that lies beside ``prev`` (two points or more,
    as :func:`_previous` gives it), projecting inside it and within :data:`_SIDE_BAND_M` of it, coloured for
    its side: BLUE on the left, YELLOW on the right."""
    unknown = np.flatnonzero(cols == _UNKNOWN)
    if len(unknown) == 0:
        return side_cols
    s, lat = signed_offsets(cones[unknown], prev)
    length = float(arc_length(prev)[-1])
    beside = (s > 0.0) & (s < length) & (np.abs(lat) >= _SIDE_BAND_M[0]) & (np.abs(lat) <= _SIDE_BAND_M[1])
    if not beside.any():
        return side_cols
    out = side_cols.copy()
    out[unknown[beside]] = np.where(lat[beside] > 0.0, _BLUE, _YELLOW)
    return out


def _with_seen(
    cones: np.ndarray,
    cols: np.ndarray,
    seen_xy: np.ndarray | None,
    seen_colors: np.ndarray | None,
    pos: np.ndarray,
    radius_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``cones`` and ``cols`` plus the finite seen cones within ``radius_m`` of the car (their orange and other
    non-side colours as UNKNOWN); the inputs alone when there are none or they are malformed."""
    if seen_xy is None or seen_colors is None:
        return cones, cols
    try:
        xy = np.asarray(seen_xy, dtype=float)
        sc = np.asarray(seen_colors).astype(np.int64, copy=False)
    except (TypeError, ValueError):
        return cones, cols
    if xy.ndim != 2 or xy.shape[1] != 2 or sc.shape != (len(xy),) or len(xy) == 0:
        return cones, cols
    ok = np.isfinite(xy).all(axis=1) & (np.einsum("ij,ij->i", xy - pos, xy - pos) <= radius_m**2)
    if not ok.any():
        return cones, cols
    sc = np.where((sc[ok] == _BLUE) | (sc[ok] == _YELLOW), sc[ok], _UNKNOWN)
    return np.vstack([cones, xy[ok]]), np.concatenate([cols, sc])


def _more_beyond(xy: np.ndarray, cones: np.ndarray, more: np.ndarray, gap_m: float) -> bool:
    """One of the cones ``more`` (a mask) lies ahead of the path's end (beyond the normal to its last segment),
    within ``gap_m`` of it: the lane may go on there."""
    if not more.any() or len(xy) < 2:
        return False
    t = xy[-1] - xy[-2]
    rel = cones[more] - xy[-1]
    ahead = rel @ t > 0.0
    return bool(np.any(ahead & (np.einsum("ij,ij->i", rel, rel) < gap_m * gap_m)))


def _extended(
    res: PlannedPath,
    res_cones: np.ndarray,
    cones: np.ndarray,
    lane_cols: np.ndarray,
    pos: np.ndarray,
    yaw: float,
    p: PlanningParams,
    prev: np.ndarray | None,
    v0: float,
    cut_turns: bool = False,
) -> PlannedPath:
    """``res`` with ``lane_m`` and ``lane_curvature_1pm`` of the colour-aware lane continued beyond its end
    through ``cones`` (``res_cones``, the ones ``res`` was planned on, then the seen ones) with the uncoloured
    ones among them (``res`` unchanged where it does not go on).

    The colour-free boundary planner sorts the cones, coloured and uncoloured, into left and right; where it
    puts no coloured cone on the side its colour contradicts, each uncoloured cone it used takes its side's
    colour (BLUE left, YELLOW right), and the colour-aware lane is found again. It counts when it is longer,
    valid (the checks of every path), and within ``_EXTEND_AGREE_M`` of ``res`` along all of ``res``. The path
    itself stays ``res``: the line through a turn only half seen (its colours and the far side's cones still
    missing) is drawn once the colours are there; measured on the autocross layouts, driving the continued
    line at once put the car wide at S-bends and hairpins and it hit cones there.
    """
    unknown = lane_cols == _UNKNOWN
    cols2 = lane_cols
    if unknown.any():
        lane_b = grow_boundaries(cones, lane_cols, pos, yaw, p.horizon_m, p.boundaries)
        if lane_b.ok and len(lane_b.used_side) == len(lane_b.used):
            used, side = lane_b.used, lane_b.used_side
            col = lane_cols[used]
            grey = unknown[used]
            agree = not (np.any((col == _BLUE) & (side < 0)) or np.any((col == _YELLOW) & (side > 0)))
            if agree and grey.any():
                cols2 = lane_cols.copy()
                cols2[used[grey]] = np.where(side[grey] > 0, _BLUE, _YELLOW)
    if cols2 is lane_cols and len(cones) == len(res_cones):
        return res  # no cone coloured and none seen beyond the path's own: the same lane again
    lane2 = delaunay_centerline(cones, cols2, pos, yaw, p.horizon_m, p.centerline)
    if not lane2.ok:
        return res
    res2 = _finish(lane2, cones, pos, yaw, p, prev, v0, cut_turns)
    if not res2.valid or res2.length_m < res.length_m + 1.0:
        return res
    if float(np.max(point_distances(res.xy, res2.xy))) > _EXTEND_AGREE_M:
        return res
    beyond = arc_length(res2.xy) > res.length_m
    k_beyond = float(np.max(np.abs(res2.curvature[beyond]))) if beyond.any() else 0.0
    return dataclasses.replace(res, lane_m=res2.length_m, lane_curvature_1pm=k_beyond)


def _departure(xy: np.ndarray, pos: np.ndarray, prev: np.ndarray) -> float:
    """Largest distance [m] of the first ``_DEPART_REACH_M`` of path ``xy`` from the previous plan ahead of
    the car (only as far as that plan goes)."""
    _, _, s_car, _ = project(prev, pos)
    ahead = float(arc_length(prev)[-1]) - s_car - 1.0
    s = arc_length(xy)
    part = xy[s <= min(_DEPART_REACH_M, ahead)]
    if len(part) == 0:
        return 0.0
    return float(np.max(point_distances(part, prev)))


def _departs(candidate: np.ndarray, other: np.ndarray, pos: np.ndarray, prev: np.ndarray | None) -> bool:
    """The candidate leaves the path the car is on where the other path stays with it.

    The colour-free planner can find a longer lane that is not the track (straight on at a hairpin, across
    to the next straight); taken for one cycle, the car steers for it and back.
    """
    if prev is None:
        return False
    d_cand = _departure(candidate, pos, prev)
    return d_cand > _SWITCH_LIMIT_M and d_cand > _departure(other, pos, prev) + 0.3


def _median(values: np.ndarray) -> float:
    """``np.median`` of a short 1-D array, without its overhead."""
    v = sorted(values.tolist())
    n = len(v)
    return float(v[n // 2]) if n % 2 else float(np.mean([v[n // 2 - 1], v[n // 2]]))


def _narrowest(left: np.ndarray, right: np.ndarray) -> float:
    """Narrowest gap of the lane [m]: the least distance from a cone of one side to the other side's line."""
    gaps = [math.inf]
    for a, b in ((left, right), (right, left)):
        if len(a) and len(b) >= 2:
            gaps.append(float(np.min(point_distances(a, b))))
    return min(gaps)


def _too_sharp(kappa: np.ndarray, s: np.ndarray, p: LocalLineParams) -> bool:
    """The centre path is sharper than ``p.trigger_curvature_1pm`` beyond its first metre."""
    return bool(np.any((np.abs(kappa) > p.trigger_curvature_1pm) & (s > 1.0)))


def _off_centre(centre: np.ndarray, pos: np.ndarray, previous: np.ndarray | None, p: LocalLineParams) -> bool:
    """The previous path (the one the car follows) is more than ``p.trigger_offset_m`` off the centre path beside
    the car."""
    if previous is None or len(previous) < 2:
        return False
    d = previous - pos
    q = previous[int(np.argmin(np.einsum("ij,ij->i", d, d)))]
    return bool(point_distances(q.reshape(1, 2), centre)[0] > p.trigger_offset_m)


def _finish(
    lane: LaneEstimate,
    cones: np.ndarray,
    pos: np.ndarray,
    yaw: float,
    p: PlanningParams,
    previous: np.ndarray | None = None,
    speed_mps: float = 0.0,
    cut_turns: bool = False,
) -> PlannedPath:
    """Smooth, resample and check a lane estimate (``cut_turns``: see :func:`plan_path`)."""
    c = lane.centre
    t0 = c[1] - c[0]
    n0 = math.hypot(t0[0], t0[1])
    if n0 > 1e-6 and float((pos - c[0]) @ t0) / n0 < 0.5:
        # the lane starts ahead of the car: the path starts at the car, 1 m behind it
        h = np.array([math.cos(yaw), math.sin(yaw)])
        c = np.vstack([pos - h, pos, c[np.hypot(*(c - pos).T) > 1.0]])
    centre, kappa = smooth(c, p.speed.ds_m, smoothing_m=0.15)

    def failed(reason: str) -> PlannedPath:
        return PlannedPath(left=lane.left, right=lane.right, valid=False, reason=reason, kind=lane.kind)

    if len(centre) < 2:
        return failed("path too short (one point)")
    xy, kappa_centre = centre, kappa
    s = s_centre = arc_length(xy)
    width = _median(lane.width) if len(lane.width) else 3.5
    narrow = _narrowest(lane.left, lane.right) < p.local_line.narrow_width_m
    sharp = _too_sharp(kappa, s, p.local_line)
    limit = narrow or sharp or _off_centre(centre, pos, previous, p.local_line)
    # turns are cut where the lane has room and the centre is steerable (a hairpin's line is the limit's)
    race = cut_turns and not narrow and not sharp
    if limit or race:
        # a centre path sharper than the car can steer, a car that follows a line off it, or a lane so narrow
        # that the car belongs in the middle of its room: a line that uses the width of the lane (outside,
        # apex, outside) and continues the one the car is on
        ll = p.local_line
        if cut_turns and float(np.max(np.abs(kappa[s > 1.0]), initial=0.0)) <= ll.race_hairpin_curvature_1pm:
            # a mission that cuts its turns keeps the race clearances where the lane ahead turns sharper than the
            # car steers, too: a line that took the narrower ones there moved under the car by up to 0.8 m; only
            # a hairpin's line needs all of the lane's room
            ll = ll.model_copy(
                update={"clearance_m": ll.race_clearance_m, "outside_clearance_m": ll.race_outside_clearance_m}
            )
        line = curvature_limited_path(
            centre,
            lane.left,
            lane.right,
            cones,
            pos,
            previous,
            width,
            p.speed.ds_m,
            ll,
            speed_mps=speed_mps,
            lateral_accel_mps2=p.lateral_accel_mps2,
            decel_mps2=p.decel_mps2,
            limit=limit and not race,
            race=race,
            stitch_m=ll.race_stitch_m if cut_turns else None,
        )
        if line is not None and len(line[0]) >= 2:
            xy, kappa = line
            s = arc_length(xy)
    # keep the path up to just before the first point that is too sharp or passes a cone
    cut, why = float(s[-1]), ""
    sharp = np.flatnonzero((np.abs(kappa) > p.max_curvature_1pm) & (s > 1.0))
    if sharp.size:
        cut, why = float(s[sharp[0]]) - 1.0, f"too sharp ({abs(float(kappa[sharp[0]])):.2f} 1/m)"
    if xy is not centre:
        # the lane itself must be a track's: a centre sharper than the tightest hairpin's is a cone cloud's
        bent = np.flatnonzero(
            (np.abs(kappa_centre) > p.local_line.max_centre_curvature_1pm) & (s_centre > 1.0)
        )
        if bent.size and float(s_centre[bent[0]]) - 1.0 < cut:
            k_bent = abs(float(kappa_centre[bent[0]]))
            cut, why = float(s_centre[bent[0]]) - 1.0, f"centre too sharp ({k_bent:.2f} 1/m)"
    step = max(1, int(round(1.0 / p.speed.ds_m)))
    coarse = xy[::step]
    if len(coarse) < 2:
        coarse = xy[[0, -1]]
    # a cone inside the lane (not one of its boundary cones) means the lane is not a track: the car would hit
    # it or the "boundaries" are a cone cloud. Cut the path before it.
    inside_m = max(_CAR_CLEARANCE_M, 0.5 * width - _BOUNDARY_TOLERANCE_M)
    used = lane.used[(lane.used >= 0) & (lane.used < len(cones))]
    unused = np.ones(len(cones), bool)
    unused[used] = False
    s_c, off_c = signed_offsets(cones, coarse)
    d = np.abs(off_c)
    inner = (s_c > 0.5) & (s_c < float(s[-1]) - 0.5)
    if xy is centre:
        blocking = ((d < _CAR_CLEARANCE_M) | (unused & (d < inside_m))) & inner
        s_blocking = s_c
    else:
        # the lane test (a cone inside it, or on its centre) is about the centre; the car's clearance about both
        sub = centre[::step] if len(centre) > 2 * step else centre
        s_m, off_m = signed_offsets(cones, sub)
        d_m = np.abs(off_m)
        inner_m = (s_m > 0.5) & (s_m < float(s_centre[-1]) - 0.5)
        on_centre = ((d_m < _CAR_CLEARANCE_M) | (unused & (d_m < inside_m))) & inner_m
        on_line = (d < _CAR_CLEARANCE_M) & inner
        blocking = on_centre | on_line
        s_blocking = np.where(on_centre, np.where(on_line, np.minimum(s_m, s_c), s_m), s_c)
    if blocking.any():
        s_block = float(np.min(s_blocking[blocking])) - 1.5
        if s_block < cut:
            cut, why = s_block, f"{int(blocking.sum())} cone(s) on the lane"
    # the boundary cones must stay on their side of the path: where one crosses, the lane ends
    if len(lane.used_side) == len(lane.used) and len(used) == len(lane.used):
        wrong = (lane.used_side * off_c[used] < 0.0) & inner[used]
        if wrong.any():
            s_cross = float(np.min(s_c[used][wrong])) - 1.5
            if s_cross < cut:
                cut, why = s_cross, "boundary cone on the wrong side"
    # a lane that runs into a cone soon is a cone cloud, not a short track; so is a short colour-free lane
    cloud = " cone" in why
    need = p.min_clear_path_m if cloud else p.min_path_m
    if cut < need:
        return failed(f"path {why or 'too short'}: {max(cut, 0.0):.1f} m usable")
    keep = s <= cut + 1e-9
    return PlannedPath(xy[keep], kappa[keep], lane.left, lane.right, True, "", lane.kind)

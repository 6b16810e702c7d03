"""Curvature-limited local path inside the lane: the open-line counterpart of :mod:`autonomy.planning.raceline`.

The centre of a tight hairpin can be sharper than the car can steer (this car: 1.53 m wheelbase and 0.4 rad of
steering, so 0.28 1/m at most), and a centre path cut where it gets too sharp ends the lane in the turn. There
(and where the lane is very narrow, or the car still follows such a line) :func:`autonomy.planning.path.plan_path`
shifts the smoothed centre path along its normals, ``r_i = p_i + alpha_i n_i``, to use the width of the lane:
outside before the turn, inside at the apex, outside after it. The shifts minimise

``penalty sum_i w_i (|kappa_i| - cap_i)_+^2 + smooth sum_j (alpha_j+1 - alpha_j)^2 / ds_j
+ regularise sum_j alpha_j^2`` (where the lane leaves a station less than :data:`_TIGHT_ROOM_M` of room, its
last term pulls it to the middle of that room instead)

(three-point curvature ``kappa_i`` of the inner stations, ``w_i`` their length, ``cap_i`` the curvature limit
``max_curvature_1pm``, lower where the car is too fast to turn that hard yet): the least shift, in the
smoothest way, that brings the curvature under the limit where the lane allows it, subject to

* bounds that keep ``clearance_m`` to both boundary polylines and to every cone (measured to the samples near
  each normal, not only along it), ``outside_clearance_m`` on the outside of a turn,
* the start: beside the car and up to ``stitch_m`` past it the line keeps the previous plan's line where the
  car is on it (trajectory stitching: each plan continues the one the car follows, so the tracking error stays
  the controller's to correct and the line does not creep outwards with it), else it passes through the car.

The normals stay those of the (slightly smoothed) centre path, so the bounds are exact along them; each
Gauss-Newton step (a small bounded least-squares problem, solved densely by an active set) is followed by a
backtracking line search on the true cost, until it no longer falls.
"""

from __future__ import annotations

import numpy as np

from autonomy.planning.geometry import arc_length, normals, point_distances, resample, signed_offsets, smooth
from autonomy.planning.params import LocalLineParams

_MISS_REACH_M = 3.0  # where a normal misses a boundary polyline, samples this far across still count
_PENALTY = 200.0  # weight of the squared curvature beyond the limit [m^2 per (1/m)^2 m]
_SMOOTH = 1.0  # weight of the squared shift change [1/m per m^2]
_REGULARISE = 0.01  # weight of the squared shift [1/m^2]: where the centre path is fine, the line joins it
_RELAX_SLOPE = 0.3  # the bounds widened to the car's position close in by this much per metre past it
# ... and no faster than a parabola of this curvature [1/m]: the line leaves the car's heading smoothly
_RELAX_CURVATURE_1PM = 0.15
_FULL_TURN_1PM = 0.2  # a turn this sharp keeps the full outside clearance
_BEHIND_M = 3.0  # the line behind the car keeps within this of the car's offset [m]
_TIGHT_ROOM_M = 0.8  # a station with less room than this for its shift keeps to the middle of it [m]
_CENTRE = 2.0  # weight of the squared distance from that middle [1/m^2]
_REFERENCE_SMOOTHING_M = 0.3  # RMS distance the reference of the shifts may keep from the centre path [m]


def curvature_limited_path(
    path_xy: np.ndarray,
    left: np.ndarray,
    right: np.ndarray,
    cones_xy: np.ndarray,
    position: np.ndarray,
    previous: np.ndarray | None,
    width_m: float,
    ds_out_m: float,
    params: LocalLineParams,
    *,
    speed_mps: float = 0.0,
    lateral_accel_mps2: float = 6.0,
    decel_mps2: float = 6.0,
    limit: bool = True,
    race: bool = False,
    stitch_m: float | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """A line inside the lane, continuing the previous plan, whose curvature stays under the limit where it can.

    Args:
        path_xy: (M, 2) the smoothed centre path [m], ordered from just behind the car forward.
        left, right: (L, 2) / (R, 2) ordered boundary points [m] of the lane (open polylines).
        cones_xy: (N, 2) every cone near the car [m]; each one is kept ``clearance_m`` away as well.
        position: (2,) car position [m].
        previous: (P, 2) the path planned last time [m], or None.
        width_m: typical width of the lane [m] (where a normal misses a boundary, half of it is the edge).
        ds_out_m: spacing of the returned path [m].
        params: curvature limit, clearance, stitching and solver settings.
        speed_mps: the car's speed; lateral_accel_mps2, decel_mps2: its budgets. Where the car cannot have
            braked to ``sqrt(lateral_accel / kappa)`` yet, the limit is the curvature it can take at the speed
            it can have there (no sharp swerve right in front of a fast car).
        limit: bring the curvature under the limit (False: the centre path is steerable as it is; the line
            starts from it).
        race: then also cut the turns: the line lowers every curvature beyond ``race_curvature_1pm`` within
            the same bounds.
        stitch_m: how far past the car the line keeps the previous one (None: ``params.stitch_m``).

    Returns:
        ``(xy (K, 2), curvature (K,))`` of the line in the frame of the input, from the start of ``path_xy``;
        None when the path is too short to optimise.
    """
    p = params
    ref = resample(np.asarray(path_xy, dtype=float), p.ds_m)
    if len(ref) < 5:
        return None
    # a kink where the path joins the car would cross the normals of its neighbours
    ref, _ = smooth(ref, p.ds_m, smoothing_m=_REFERENCE_SMOOTHING_M)
    m = len(ref)
    if m < 5:
        return None
    nrm = normals(ref)
    sides = _Sides(ref, nrm, [_as_poly(left), _as_poly(right)], _obstacles(left, right, cones_xy))
    s = arc_length(ref)
    pos = np.asarray(position, dtype=float).reshape(1, 2)
    s_car, lat_car = signed_offsets(pos, ref)
    sc = float(s_car[0])
    # at least two stations: the line keeps the previous one's direction as well as its place
    stitch_m = p.stitch_m if stitch_m is None else stitch_m
    stitched = (s >= sc - p.ds_m) & (s <= sc + max(stitch_m, p.ds_m))
    start = stitch_offsets(
        ref[stitched], nrm[stitched], previous, pos[0], float(lat_car[0]), p.stitch_tolerance_m
    )
    if start is None:
        stitched = np.abs(s - sc) == np.min(np.abs(s - sc))
        start = np.full(int(np.count_nonzero(stitched)), float(lat_car[0]))
    pinned = np.flatnonzero(stitched)

    def limits(clear: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = _bounds(sides, clear, 0.5 * width_m)
        # a car nearer the cones than the clearance: the bounds widen to where it is, and close in ahead of it,
        # first along a parabola (linearly from the car they would kink the line at it, sharper than the car
        # can steer, and pure pursuit, aiming short at the kink, would not turn in)
        past = np.maximum(s - s[pinned[-1]], 0.0)
        reach = np.minimum(_RELAX_SLOPE * past, 0.5 * _RELAX_CURVATURE_1PM * past**2)
        lo = np.minimum(lo, float(np.min(start)) + reach)
        hi = np.maximum(hi, float(np.max(start)) - reach)
        # behind the car the line only continues the one the car came along: no bounds but a wide box
        behind = np.arange(m) < pinned[0]
        lo[behind] = float(np.min(start)) - _BEHIND_M
        hi[behind] = float(np.max(start)) + _BEHIND_M
        lo[stitched] = hi[stitched] = start
        return lo, hi

    seg = np.diff(s)
    v2 = np.maximum(speed_mps**2 - 2.0 * decel_mps2 * np.maximum(s[1:-1] - sc, 0.0), 1e-6)
    cap = np.minimum(p.max_curvature_1pm, lateral_accel_mps2 / v2)
    cost = _Cost(0.5 * (seg[:-1] + seg[1:]), seg, cap)
    # the previous line where it runs beside the stations: where the car's line turns, and the first guess
    alpha0 = np.zeros(m)
    beside = np.zeros(m, bool)
    if previous is not None and len(previous) >= 2:
        prev = np.asarray(previous, dtype=float)
        fwd, back = _ray_distance(ref, nrm, prev), _ray_distance(ref, -nrm, prev)
        beside = np.minimum(fwd, back) < 2.0
        alpha0 = np.where(beside, np.where(fwd <= back, fwd, -back), 0.0)
    # the outside of a turn: where the reference turns away from, and where the line the car follows does
    left_c, right_c = _side_clearance(_station_curvature(ref), p.clearance_m, p.outside_clearance_m)
    if beside.any():
        k_prev = np.where(beside, _station_curvature(ref + nrm * alpha0[:, None]), 0.0)
        left_p, right_p = _side_clearance(k_prev, p.clearance_m, p.outside_clearance_m)
        left_c, right_c = np.maximum(left_c, left_p), np.maximum(right_c, right_p)
    lo, hi = limits((left_c, right_c))
    # where the lane leaves little room, the line keeps to the middle of what there is
    tight = (hi - lo < _TIGHT_ROOM_M) & (lo < hi)
    if tight.any():
        cost.centre(tight, 0.5 * (lo + hi))
    alpha = np.clip(alpha0, lo, hi)
    if limit:
        alpha = _descend(cost, ref, nrm, alpha, lo, hi, p.iterations)
    if race:
        # the turns cut: the curvature cap lowered, within the same bounds (a caller that wants wider clearances
        # for the cut passes them in ``params``, as plan_path does)
        cost.cap = np.minimum(cost.cap, p.race_curvature_1pm)
        alpha = _descend(cost, ref, nrm, alpha, lo, hi, p.iterations)
    return smooth(ref + nrm * alpha[:, None], ds_out_m, smoothing_m=0.03)


def _descend(
    cost: _Cost,
    ref: np.ndarray,
    nrm: np.ndarray,
    alpha: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    iterations: int,
) -> np.ndarray:
    """Gauss-Newton steps from ``alpha`` within ``[lo, hi]``, each with a backtracking line search on the true
    cost (every step keeps the bounds: a box is convex), until the cost no longer falls."""
    xy = ref + nrm * alpha[:, None]
    f = cost.value(xy, alpha)
    for _ in range(iterations):
        step = cost.step(xy, nrm, alpha, lo, hi)
        t = 1.0
        while t > 1e-3:
            a_new = alpha + t * step
            xy_new = ref + nrm * a_new[:, None]
            f_new = cost.value(xy_new, a_new)
            if f_new < f:
                break
            t *= 0.5
        else:
            break
        alpha, xy = a_new, xy_new
        done = f - f_new < 1e-3 * f or float(np.max(np.abs(t * step))) < 0.02
        f = f_new
        if done:
            break
    return alpha


def stitch_offsets(
    stations: np.ndarray,
    nrm: np.ndarray,
    previous: np.ndarray | None,
    position: np.ndarray,
    lat_car: float,
    tolerance_m: float,
) -> np.ndarray | None:
    """Shifts along the normals that put the stations beside the car on the previous path.

    Args:
        stations: (K, 2) stations [m]; nrm: (K, 2) their unit normals.
        previous: (P, 2) the previous path [m], or None.
        position: (2,) car position [m]; the previous path counts only if it passes within ``tolerance_m``.
        lat_car: the car's offset from the stations' line [m]; every shift lies within twice ``tolerance_m`` of
            it.
        tolerance_m: largest distance of the car from the previous path [m].

    Returns:
        (K,) shifts [m], or None when there are no stations, or the previous path is missing, too far from the
        car, or does not cross the stations' normals near the car.
    """
    if previous is None or len(previous) < 2 or len(stations) == 0:
        return None
    prev = np.asarray(previous, dtype=float)
    if float(point_distances(position.reshape(1, 2), prev)[0]) > tolerance_m:
        return None
    fwd = _ray_distance(stations, nrm, prev)
    back = _ray_distance(stations, -nrm, prev)
    out = np.where(fwd <= back, fwd, -back)
    if not np.all(np.abs(out - lat_car) <= 2.0 * tolerance_m):
        return None
    return out


class _Cost:
    """The cost of the module docstring (``w`` the lengths of the inner stations, ``cap`` their curvature limits,
    ``seg`` the segment lengths)."""

    def __init__(self, w: np.ndarray, seg: np.ndarray, cap: np.ndarray) -> None:
        self.w = w
        self.cap = cap
        m = len(seg) + 1
        D = np.zeros((m - 1, m))
        rows = np.arange(m - 1)
        D[rows, rows] = -1.0
        D[rows, rows + 1] = 1.0
        self.S = _SMOOTH * (D.T / np.maximum(seg, 1e-6)) @ D
        self.S[np.diag_indices(m)] += _REGULARISE
        self.lin = np.zeros(m)
        self.active: tuple[np.ndarray, np.ndarray] | None = None  # the last step's active set (warm start)

    def centre(self, where: np.ndarray, target: np.ndarray) -> None:
        """Pull the shifts of the stations ``where`` to ``target`` (the middle of their room) instead of 0."""
        idx = np.flatnonzero(where)
        self.S[idx, idx] += _CENTRE - _REGULARISE
        self.lin[idx] = _CENTRE * target[idx]

    def value(self, xy: np.ndarray, alpha: np.ndarray) -> float:
        kappa = _menger(xy[:-2], xy[1:-1], xy[2:])
        excess = np.maximum(np.abs(kappa) - self.cap, 0.0)
        quad = alpha @ (self.S @ alpha) - 2.0 * (self.lin @ alpha)
        return float(_PENALTY * (self.w @ (excess * excess)) + quad)

    def step(
        self, xy: np.ndarray, nrm: np.ndarray, alpha: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> np.ndarray:
        """Step of the shifts that minimises the cost linearised about the line ``xy``, within the bounds: the
        excess is linearised at the stations over the limit on ``xy`` (Gauss-Newton), and the bounded quadratic
        problem is solved densely by an active set."""
        m = len(xy)
        a, b, c = xy[:-2], xy[1:-1], xy[2:]
        k0 = _menger(a, b, c)
        over = np.flatnonzero(np.abs(k0) > self.cap)
        H = self.S.copy()
        g = self.lin - self.S @ alpha
        if over.size:
            ja, jb, jc = _menger_gradient(a[over], b[over], c[over], nrm[over], nrm[over + 1], nrm[over + 2])
            J = np.zeros((over.size, m))
            rows = np.arange(over.size)
            J[rows, over] = ja
            J[rows, over + 1] = jb
            J[rows, over + 2] = jc
            k = k0[over]
            JW = J.T * (_PENALTY * self.w[over])
            H += JW @ J
            g -= JW @ (k - np.sign(k) * self.cap[over])
        x, self.active = _box_qp(H, g, lo - alpha, hi - alpha, start=self.active)
        return x


def _as_poly(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) < 2:
        return np.zeros((0, 2))
    return pts


def _obstacles(left: np.ndarray, right: np.ndarray, cones_xy: np.ndarray) -> np.ndarray:
    """Points the path must keep clear of: the boundary polylines every 0.5 m and every cone."""
    parts = [np.asarray(cones_xy, dtype=float).reshape(-1, 2)]
    for poly in (left, right):
        pts = np.asarray(poly, dtype=float).reshape(-1, 2)
        if len(pts) >= 2 and float(arc_length(pts)[-1]) > 1e-6:
            parts.append(resample(pts, 0.5))
        else:
            parts.append(pts)
    return np.vstack(parts)


def _ray_distance(p: np.ndarray, d: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance along each ray ``p_i + t d_i`` (t > 0) to the open polyline ``poly``; inf where it misses."""
    if len(poly) < 2:
        return np.full(len(p), np.inf)
    a = poly[:-1]
    e = poly[1:] - a
    ap_x = a[None, :, 0] - p[:, None, 0]
    ap_y = a[None, :, 1] - p[:, None, 1]
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ap_x * e[None, :, 1] - ap_y * e[None, :, 0]) / den
        u = (ap_x * d[:, None, 1] - ap_y * d[:, None, 0]) / den
    hit = (np.abs(den) > 1e-12) & (u >= 0.0) & (u <= 1.0) & (t > 0.0)
    return np.min(np.where(hit, t, np.inf), axis=1)


class _Sides:
    """Where the lane's edges and obstacles lie from each station: along each normal the distance to the
    boundary polyline on either side (inf where it misses), and every obstacle point's offset along the
    station's tangent and normal (computed once, for every set of clearances)."""

    def __init__(self, ref: np.ndarray, nrm: np.ndarray, polys: list[np.ndarray], obstacles: np.ndarray) -> None:
        tan = np.column_stack([nrm[:, 1], -nrm[:, 0]])
        rel = obstacles[None, :, :] - ref[:, None, :]
        self.along = np.einsum("mkj,mj->mk", rel, tan)
        self.across = np.einsum("mkj,mj->mk", rel, nrm)
        self.rays = (_ray_distance(ref, nrm, polys[0]), _ray_distance(ref, -nrm, polys[1]))


def _bounds(
    sides: _Sides, clearance: tuple[np.ndarray, np.ndarray], half_width: float
) -> tuple[np.ndarray, np.ndarray]:
    """Range ``[lo, hi]`` of the shift along each normal that keeps the clearance to the lane's edges.

    On each side the shift is limited by the boundary polyline where the normal crosses it, less that side's
    clearance (where the normal misses it, by ``half_width`` less the clearance), and by every obstacle point
    within the clearance of the normal line, between the point and that crossing (or ``half_width`` and at
    least :data:`_MISS_REACH_M` across). Where the lane is narrower than the two clearances both limits are its
    middle.

    Args:
        clearance: ``(left (M,), right (M,))`` clearance of each station on either side [m].
    """
    along, across = sides.along, sides.across
    out = []
    for w_ray, sign, c in ((sides.rays[0], 1.0, clearance[0]), (sides.rays[1], -1.0, clearance[1])):
        hit = np.isfinite(w_ray)
        lim = np.where(hit, w_ray - c, np.maximum(half_width - c, 0.0))
        reach = np.where(hit, w_ray + 0.01, max(half_width, _MISS_REACH_M))
        lat = sign * across
        cc = c[:, None]
        ok = (np.abs(along) < cc) & (lat > 0.0) & (lat <= reach[:, None])
        sag = np.sqrt(np.maximum(cc * cc - along * along, 0.0))
        bound = np.min(np.where(ok, lat - sag, np.inf), axis=1)
        out.append(sign * np.minimum(lim, bound))
    hi, lo = out[0], out[1]
    narrow = lo > hi
    # too narrow for both clearances: the middle between the edges, as if both were the same
    mid = 0.5 * (lo + hi) + 0.5 * (clearance[0] - clearance[1])
    return np.where(narrow, mid, lo), np.where(narrow, mid, hi)


def _station_curvature(xy: np.ndarray) -> np.ndarray:
    """Three-point curvature of each station [1/m] (the ends copy their neighbours), averaged over five."""
    m = len(xy)
    k = np.zeros(m)
    k[1:-1] = _menger(xy[:-2], xy[1:-1], xy[2:])
    k[0], k[-1] = k[1], k[-2]
    return np.convolve(np.pad(k, 2, mode="edge"), np.full(5, 0.2), mode="valid")


def _side_clearance(kappa: np.ndarray, inside_m: float, outside_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Clearance of each station to the left and to the right [m] for a line of curvature ``kappa`` there:
    ``outside_m`` on the outside of a turn (the front corner of the car swings out there), ``inside_m`` on its
    inside, blended by the curvature up to :data:`_FULL_TURN_1PM`."""
    share = np.clip(np.abs(kappa) / _FULL_TURN_1PM, 0.0, 1.0)
    out = inside_m + (outside_m - inside_m) * share
    left = np.where(kappa < 0.0, out, inside_m)
    right = np.where(kappa > 0.0, out, inside_m)
    return left, right


def _menger(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Signed curvature of the circle through a, b, c (each (M, 2)) [1/m]."""
    ab, bc, ca = b - a, c - b, a - c
    cross = ab[:, 0] * bc[:, 1] - ab[:, 1] * bc[:, 0]
    den = np.hypot(ab[:, 0], ab[:, 1]) * np.hypot(bc[:, 0], bc[:, 1]) * np.hypot(ca[:, 0], ca[:, 1])
    return 2.0 * cross / np.maximum(den, 1e-12)


def _menger_gradient(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, na: np.ndarray, nb: np.ndarray, nc: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Derivatives of :func:`_menger` ``(a, b, c)`` with respect to moving ``a`` along ``na``, ``b`` along
    ``nb`` and ``c`` along ``nc`` (each (M, 2); unit vectors) [1/m per m].

    With ``u = b - a``, ``w = c - b``, ``z = a - c``, ``kappa = 2 (u x w) / (|u| |w| |z|)``: a move ``d`` of a
    point changes the cross product and each length it enters; ``d kappa = 2 d(u x w) / (|u| |w| |z|) - kappa
    (d|u| / |u| + d|w| / |w| + d|z| / |z|)`` (well defined on a straight line, where the cross product is 0).
    """
    u, w, z = b - a, c - b, a - c
    lu, lw, lz = np.hypot(u[:, 0], u[:, 1]), np.hypot(w[:, 0], w[:, 1]), np.hypot(z[:, 0], z[:, 1])
    lu, lw, lz = np.maximum(lu, 1e-12), np.maximum(lw, 1e-12), np.maximum(lz, 1e-12)
    cross = u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]
    inv = 2.0 / (lu * lw * lz)
    kappa = cross * inv

    def cr(p: np.ndarray, q: np.ndarray) -> np.ndarray:
        return p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]

    def dot(p: np.ndarray, q: np.ndarray) -> np.ndarray:
        return p[:, 0] * q[:, 0] + p[:, 1] * q[:, 1]

    # a moves: du = -n, dz = n; b moves: du = n, dw = -n; c moves: dw = n, dz = -n
    ja = -cr(na, w) * inv - kappa * (-dot(u, na) / lu**2 + dot(z, na) / lz**2)
    jb = cr(nb, c - a) * inv - kappa * (dot(u, nb) / lu**2 - dot(w, nb) / lw**2)
    jc = cr(u, nc) * inv - kappa * (dot(w, nc) / lw**2 - dot(z, nc) / lz**2)
    return ja, jb, jc


def _box_qp(
    H: np.ndarray,
    g: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    max_passes: int = 25,
    start: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Minimise ``x^T H x / 2 - g^T x`` over ``lo <= x <= hi`` (H positive definite) with an active set, from the
    active set ``start`` (``(at_lo, at_hi)`` masks) if given; returns the minimiser and its active set."""
    m = len(g)
    fixed_lo = lo >= hi  # a pinned or collapsed variable stays where it is
    x = np.clip(np.zeros(m), lo, hi)
    if start is not None:
        # the active set of the previous solve (a Gauss-Newton step's changes little from the last one's)
        at_lo, at_hi = start[0] & ~fixed_lo, start[1] & ~fixed_lo & ~start[0]
    else:
        # start from the bounds that x = 0 touches and the descent direction presses against
        at_lo = (x <= lo + 1e-12) & (g < 0.0) & ~fixed_lo
        at_hi = (x >= hi - 1e-12) & (g > 0.0) & ~fixed_lo
    for _ in range(max_passes):
        act = at_lo | at_hi | fixed_lo
        x = np.where(at_lo, lo, np.where(at_hi, hi, x))
        x[fixed_lo] = lo[fixed_lo]
        free = ~act
        if free.any():
            Hf = H[free]
            x[free] = np.linalg.solve(Hf[:, free], g[free] - Hf[:, act] @ x[act])
        below = free & (x < lo - 1e-9)
        above = free & (x > hi + 1e-9)
        if below.any() or above.any():
            at_lo |= below
            at_hi |= above
            continue
        grad = H @ x - g
        release = (at_lo & (grad < -1e-12)) | (at_hi & (grad > 1e-12))
        # release only the most wrong one: the others may be right once it moves
        if not release.any():
            break
        k = int(np.argmax(np.where(release, np.abs(grad), -1.0)))
        at_lo[k] = at_hi[k] = False
    return np.clip(x, lo, hi), (at_lo, at_hi)

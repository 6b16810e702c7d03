"""Pure pursuit steering with a speed-scheduled look-ahead, and path helpers shared by the controllers.

The look-ahead point lies ``L = min(lookahead_min_m + lookahead_gain_s * v, lookahead_max_m)`` along the path
beyond the rear axle's closest point, shortened in turns to ``sqrt(2 curve_offset_m / dkappa)`` (the chord of
that length sags ``curve_offset_m`` from an arc of curvature ``dkappa``), but not below ``lookahead_floor_m``.
``dkappa`` is the largest change of the path's curvature within the look-ahead from its value at the rear axle,
or :data:`STEADY_CURVATURE_SHARE` of the sharpest curvature there if more: the steady-turn geometry below
follows a constant arc exactly, so mainly turning in, turning out or tightening cuts the path, and a longer
chord on a steady arc steers more calmly near the grip limit.

The path is the one the CoG should drive, while pure pursuit steers the rear axle. With the path's curvature
the geometry is made consistent for steady turns (a constant-radius turn is then tracked without the car
running wide):

* the target is moved from the CoG path to the rear axle's path: ``p - lr h`` with ``h`` the heading the car
  has on that path point in steady cornering, the path tangent turned by the CoG side slip
  ``beta = atan(lr kappa / cos(alpha_r) - tan(alpha_r))`` (``lr kappa`` kinematically; ``alpha_r`` the rear
  slip angle); ``kappa`` is the target's curvature, but no more than the curvature the car is in now (and
  zero across a change of direction): turning in, the target stays where plain pursuit puts it and the car
  does not cut to the inside;
* the rear axle moves along its velocity, the heading turned back by the rear slip angle ``alpha_r`` it needs
  for the lateral acceleration ``v^2 kappa`` of the turn it is in now (steady state, magic formula, axle
  loads with downforce): the arc starts tangent to that direction, ``kappa_r = 2 sin(bearing) / d``;
* the steering that holds the arc: ``delta = alpha_f + atan(wheelbase kappa_r / cos(alpha_r) - tan(alpha_r))``
  (single-track model in steady state; ``atan(wheelbase kappa_r)`` without slip).

Without a curvature the steering is the plain geometric ``delta = atan(2 wheelbase sin(alpha) / L)`` with
``alpha`` the point's bearing from the car's heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autonomy.control.params import PurePursuitParams
from autonomy.estimation.ekf import wrap_angle
from autonomy.estimation.tyres import inverse_magic_formula
from autonomy.vehicle.params import VehicleParams

G_MPS2 = 9.81
MAX_STEADY_UTILISATION = 0.95  # steady-state slip angles are taken at most at this share of an axle's grip
# share of the curvature itself (beside its change ahead) that shortens the look-ahead: the steady-turn geometry
# is exact on an arc, but the path a local planner redraws every cycle still needs the feedback of a short chord
STEADY_CURVATURE_SHARE = 0.3


@dataclass(frozen=True, slots=True)
class PathPoint:
    """The closest point of a path to the car.

    Attributes:
        s: arc length of the point [m]; index: its segment; lateral: signed offset of the car (+ left) [m];
        heading: path direction there [rad] (the vertex tangents interpolated along the segment).
    """

    s: float
    index: int
    lateral: float
    heading: float


def closest_point(
    xy: np.ndarray, s: np.ndarray, x: float, y: float, window: tuple[int, int] | None = None
) -> PathPoint:
    """Closest point of the open polyline ``xy`` (arc lengths ``s``) to (x, y).

    Args:
        xy: (M, 2) path [m], M >= 2; s: (M,) its arc length [m]; x, y: the query point [m].
        window: search only the segments ``[lo, hi)`` (e.g. around the last closest point).

    Returns:
        The :class:`PathPoint`.
    """
    lo, hi = (0, len(xy) - 1) if window is None else (max(0, window[0]), min(len(xy) - 1, window[1]))
    if hi <= lo:
        lo, hi = 0, len(xy) - 1
    a = xy[lo:hi]
    d = xy[lo + 1 : hi + 1] - a
    L2 = np.maximum(d[:, 0] ** 2 + d[:, 1] ** 2, 1e-12)
    rx, ry = x - a[:, 0], y - a[:, 1]
    t = np.clip((rx * d[:, 0] + ry * d[:, 1]) / L2, 0.0, 1.0)
    ex, ey = rx - t * d[:, 0], ry - t * d[:, 1]
    i = int(np.argmin(ex * ex + ey * ey))
    dx, dy = float(d[i, 0]), float(d[i, 1])
    seg = math.sqrt(dx * dx + dy * dy)
    cross = dx * float(ry[i]) - dy * float(rx[i])
    lat = math.copysign(math.hypot(float(ex[i]), float(ey[i])), cross) if cross != 0.0 else 0.0
    j, ti = lo + i, float(t[i])
    return PathPoint(float(s[j]) + ti * seg, j, lat, _tangent(xy, j, ti))


def _tangent(xy: np.ndarray, j: int, t: float) -> float:
    """Direction [rad] of the polyline ``xy`` at fraction ``t`` of segment ``j``: the tangents at its two
    vertices (each halfway between the chords that meet there, a circle's tangent) interpolated along it. The
    chord's own direction would step by the turn of a whole segment at each vertex (0.1 rad at 0.5 m spacing
    in a 5 m hairpin), a saw-tooth heading error for the MPC."""
    dx, dy = float(xy[j + 1, 0] - xy[j, 0]), float(xy[j + 1, 1] - xy[j, 1])
    h = math.atan2(dy, dx)
    if dx == 0.0 and dy == 0.0:
        return h
    t0 = t1 = 0.0
    if j > 0:
        px, py = float(xy[j, 0] - xy[j - 1, 0]), float(xy[j, 1] - xy[j - 1, 1])
        if px != 0.0 or py != 0.0:
            t0 = -0.5 * wrap_angle(h - math.atan2(py, px))
    if j + 2 < len(xy):
        nx, ny = float(xy[j + 2, 0] - xy[j + 1, 0]), float(xy[j + 2, 1] - xy[j + 1, 1])
        if nx != 0.0 or ny != 0.0:
            t1 = 0.5 * wrap_angle(math.atan2(ny, nx) - h)
    return wrap_angle(h + t0 + t * (t1 - t0))


def point_at(xy: np.ndarray, s: np.ndarray, s_query: float) -> tuple[float, float]:
    """Point at arc length ``s_query`` [m], extrapolated straight beyond either end."""
    if s_query <= s[-1]:
        return float(np.interp(s_query, s, xy[:, 0])), float(np.interp(s_query, s, xy[:, 1]))
    dx, dy = xy[-1] - xy[-2]
    n = math.hypot(dx, dy) or 1.0
    extra = s_query - float(s[-1])
    return float(xy[-1, 0] + dx / n * extra), float(xy[-1, 1] + dy / n * extra)


@dataclass(frozen=True, slots=True)
class PursuitResult:
    """Steering of one pure pursuit step: ``steer_rad`` (clipped), the look-ahead [m] and point, the car's
    lateral error [m] and its arc length along the path [m]."""

    steer_rad: float
    lookahead_m: float
    target_xy: tuple[float, float]
    lateral_m: float
    s_m: float


def steady_slip_angles(vehicle: VehicleParams, v_mps: float, kappa_1pm: float) -> tuple[float, float]:
    """Front and rear slip angles of steady cornering at ``v_mps`` on curvature ``kappa_1pm``.

    Each axle carries its yaw-balanced share of ``m v^2 kappa`` (front ``lr / L``, rear ``lf / L``) on its
    load (static split plus downforce); the slip angle is the magic formula's inverse at that share of the
    axle's friction (capped at :data:`MAX_STEADY_UTILISATION`).

    Args:
        vehicle: the car; v_mps: speed [m/s]; kappa_1pm: signed curvature [1/m] (+ left).

    Returns:
        ``(alpha_f, alpha_r)`` [rad], signed like ``kappa_1pm``.
    """
    v = max(v_mps, 0.0)
    if kappa_1pm == 0.0 or v == 0.0:
        return 0.0, 0.0
    m, wb = vehicle.mass_kg, vehicle.wheelbase_m
    f_y = m * v * v * abs(kappa_1pm)
    w = m * G_MPS2 + vehicle.downforce_n(v)
    t = vehicle.tyre
    u_f = min(f_y * vehicle.lr_m / wb / (t.mu * w * vehicle.front_mass_fraction), MAX_STEADY_UTILISATION)
    u_r = min(f_y * vehicle.lf_m / wb / (t.mu * w * (1.0 - vehicle.front_mass_fraction)), MAX_STEADY_UTILISATION)
    a_f = inverse_magic_formula(u_f, t.B, t.C, t.E)[0]
    if abs(u_r - u_f) < 1e-12 and t.rear_B_factor == 1.0:
        a_r = a_f  # neutral steer: both axles at the same share of their grip
    else:
        a_r = inverse_magic_formula(u_r, t.B * t.rear_B_factor, t.C, t.E)[0]
    return math.copysign(a_f, kappa_1pm), math.copysign(a_r, kappa_1pm)


def _mean_curvature(s: np.ndarray, curvature: np.ndarray, s0: float, s1: float) -> float:
    """Mean of the signed curvature over the stations in ``[s0, s1]`` (the nearest station if none)."""
    i0 = int(np.searchsorted(s, s0))
    i1 = int(np.searchsorted(s, s1, side="right"))
    if i1 <= i0:
        return float(curvature[min(max(i0, 0), len(curvature) - 1)])
    return float(curvature[i0:i1].sum()) / (i1 - i0)


def _tangent_at(xy: np.ndarray, s: np.ndarray, s_query: float) -> float:
    """Direction [rad] of the segment at arc length ``s_query`` (the end segments beyond either end)."""
    i = min(max(int(np.searchsorted(s, s_query)) - 1, 0), len(xy) - 2)
    dx, dy = xy[i + 1] - xy[i]
    return math.atan2(float(dy), float(dx))


def pure_pursuit(
    xy: np.ndarray,
    x: float,
    y: float,
    yaw: float,
    v_mps: float,
    params: PurePursuitParams,
    vehicle: VehicleParams,
    s: np.ndarray | None = None,
    at_car: PathPoint | None = None,
    curvature: np.ndarray | None = None,
) -> PursuitResult:
    """Pure pursuit steering towards the path ``xy``.

    Args:
        xy: (M, 2) path [m], M >= 2, in the frame of the pose.
        x, y, yaw: car pose (CoG) [m, rad]; v_mps: speed.
        params: look-ahead schedule; vehicle: wheelbase, CoG position, tyres and steering limit.
        s: (M,) arc length of ``xy`` (computed if None).
        at_car: the path's closest point to the CoG if already known (its search window is reused).
        curvature: (M,) signed path curvature [1/m]; when given, curvature changes ahead shorten the look-ahead
            and the steady-turn geometry (rear axle path, slip angles) is used.

    Returns:
        The :class:`PursuitResult`.
    """
    if s is None:
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    c, sn = math.cos(yaw), math.sin(yaw)
    lr, wb = vehicle.lr_m, vehicle.wheelbase_m
    rx, ry = x - lr * c, y - lr * sn
    cg = at_car if at_car is not None else closest_point(xy, s, x, y)
    # the rear axle is ``lr`` behind the CoG: its closest point lies just before the CoG's
    back = int(np.searchsorted(s, cg.s - lr - 2.0))
    cp = closest_point(xy, s, rx, ry, (back - 1, cg.index + 2))
    v = max(v_mps, 0.0)
    look = min(params.lookahead_min_m + params.lookahead_gain_s * v, params.lookahead_max_m)
    look = max(look, params.lookahead_min_m)
    steady = curvature is not None and len(curvature) == len(xy)
    if steady:
        assert curvature is not None
        i0 = cp.index
        i1 = int(np.searchsorted(s, cp.s + look)) + 1
        # the steady-turn geometry follows an arc exactly at any look-ahead: only the curvature's change
        # ahead of the car (turning in, out, or into a tighter turn) makes the chord cut the path
        ahead = curvature[i0 : max(i1, i0 + 1)]
        k_max = float(
            max(np.max(np.abs(ahead - curvature[i0])), STEADY_CURVATURE_SHARE * np.max(np.abs(ahead)))
        )
        if k_max > 1e-6:
            look_curve = math.sqrt(2.0 * params.curve_offset_m / k_max)
            look = max(min(look, look_curve), min(params.lookahead_floor_m, look))
    if not steady:
        tx, ty = point_at(xy, s, cp.s + look)
        dx, dy = tx - rx, ty - ry
        dist = max(math.hypot(dx, dy), 1e-3)
        alpha = math.atan2(dy, dx) - yaw
        steer = math.atan2(2.0 * wb * math.sin(alpha), dist)
    else:
        assert curvature is not None
        # the CoG path point whose rear axle point lies ``look`` ahead of the rear axle
        s_t = cp.s + lr + look
        k_t = _mean_curvature(s, curvature, s_t - 1.0, s_t + 1.0)
        # the turn the car is in now (rear axle to CoG): its slip angles, and the bound of the target's shift
        k_now = _mean_curvature(s, curvature, cp.s, cp.s + lr)
        # the target moves to the rear axle's path only as far as the car already turns: turning in (the
        # target in a sharper turn than the car) it stays where plain pursuit puts it, so the car does not cut in
        k_shift = 0.0 if k_t * k_now <= 0.0 else math.copysign(min(abs(k_t), abs(k_now)), k_t)
        # the rear axle moves along its velocity: the heading less the rear slip of the turn it is in
        a_f, a_r = steady_slip_angles(vehicle, v, k_now)
        a_rt = a_r if k_shift == k_now else steady_slip_angles(vehicle, v, k_shift)[1]
        beta_t = math.atan(lr * k_shift / math.cos(a_rt) - math.tan(a_rt))
        px, py = point_at(xy, s, s_t)
        h_t = _tangent_at(xy, s, s_t) - beta_t
        tx, ty = px - lr * math.cos(h_t), py - lr * math.sin(h_t)
        dx, dy = tx - rx, ty - ry
        dist = max(math.hypot(dx, dy), 1e-3)
        alpha = math.atan2(dy, dx) - (yaw - a_r)
        kappa_r = 2.0 * math.sin(alpha) / dist
        steer = a_f + math.atan(wb * kappa_r / math.cos(a_r) - math.tan(a_r))
    lim = vehicle.max_steer_rad
    return PursuitResult(max(-lim, min(lim, steer)), look, (tx, ty), cg.lateral, cg.s)

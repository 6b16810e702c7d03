"""Pure pursuit with the path's curvature: the look-ahead shrinks where the curvature changes ahead, and the
steady-turn geometry (rear axle path, slip angles) tracks a circle without running wide."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonomy.control.params import PurePursuitParams
from autonomy.control.pure_pursuit import STEADY_CURVATURE_SHARE, pure_pursuit, steady_slip_angles
from autonomy.sim.dynamics import VehicleSim
from autonomy.vehicle.params import VehicleParams

VP = VehicleParams()


def arc(radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Half a counter-clockwise circle round (0, R) from the origin, and its curvature."""
    phi = np.arange(0.0, math.pi, 0.1 / radius_m)
    xy = np.column_stack([radius_m * np.sin(phi), radius_m - radius_m * np.cos(phi)])
    return xy, np.full(len(xy), 1.0 / radius_m)


def straight_then_arc(radius_m: float, straight_m: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """A straight along +x ending at the origin, then :func:`arc`; the car sits 1 m before the turn."""
    xs = np.arange(-straight_m, 0.0, 0.1)
    xy_a, k_a = arc(radius_m)
    return np.vstack([np.column_stack([xs, np.zeros(len(xs))]), xy_a]), np.concatenate([np.zeros(len(xs)), k_a])


def test_turn_ahead_shortens_the_lookahead_to_the_chord_limit():
    p = PurePursuitParams(lookahead_floor_m=0.5)
    xy, kappa = straight_then_arc(6.0)
    x_cog = -1.0 + VP.lr_m  # rear axle 1 m before the turn
    res = pure_pursuit(xy, x_cog, 0.0, 0.0, 8.0, p, VP, curvature=kappa)
    assert res.lookahead_m == pytest.approx(math.sqrt(2.0 * p.curve_offset_m * 6.0), rel=1e-6)


def test_floor_and_steady_turns_keep_a_longer_lookahead():
    p = PurePursuitParams()
    xy, kappa = straight_then_arc(4.0)
    tight = pure_pursuit(xy, -1.0 + VP.lr_m, 0.0, 0.0, 8.0, p, VP, curvature=kappa)
    assert tight.lookahead_m == pytest.approx(p.lookahead_floor_m)
    schedule = min(p.lookahead_min_m + p.lookahead_gain_s * 8.0, p.lookahead_max_m)
    # turning into a wide arc the chord limit shortens the look-ahead; on the arc itself only a share of the
    # curvature counts (the steady geometry follows the arc), so the look-ahead is longer there
    xy_w, kappa_w = straight_then_arc(16.0)
    turn_in = pure_pursuit(xy_w, -1.0 + VP.lr_m, 0.0, 0.0, 8.0, p, VP, curvature=kappa_w)
    assert turn_in.lookahead_m == pytest.approx(math.sqrt(2.0 * p.curve_offset_m * 16.0))
    xy_a, kappa_a = arc(16.0)
    on_arc = pure_pursuit(xy_a, 0.0, 0.0, 0.0, 8.0, p, VP, curvature=kappa_a)
    assert on_arc.lookahead_m == pytest.approx(
        min(schedule, math.sqrt(2.0 * p.curve_offset_m * 16.0 / STEADY_CURVATURE_SHARE))
    )
    assert on_arc.lookahead_m > turn_in.lookahead_m + 1.0
    xy_v, kappa_v = arc(200.0)
    wide = pure_pursuit(xy_v, 0.0, 0.0, 0.0, 8.0, p, VP, curvature=kappa_v)
    plain = pure_pursuit(xy_v, 0.0, 0.0, 0.0, 8.0, p, VP)
    assert wide.lookahead_m == pytest.approx(schedule) and plain.lookahead_m == pytest.approx(schedule)


def test_steady_slip_angles_are_neutral_steer_and_signed():
    a_f, a_r = steady_slip_angles(VP, 10.0, 1.0 / 9.0)
    assert a_f > 0.02 and a_f == pytest.approx(a_r, rel=1e-6)  # loads split like the mass: neutral steer
    b_f, b_r = steady_slip_angles(VP, 10.0, -1.0 / 9.0)
    assert (b_f, b_r) == pytest.approx((-a_f, -a_r))
    assert steady_slip_angles(VP, 0.0, 0.2) == (0.0, 0.0)
    assert steady_slip_angles(VP, 10.0, 0.0) == (0.0, 0.0)


def _circle_run(radius_m: float, v_mps: float, with_curvature: bool, t_s: float = 8.0) -> float:
    """Mean radial error [m] (+ wide) of the last 3 s on a counter-clockwise circle, dynamic single track."""
    phi = np.arange(0.0, 3 * 2 * np.pi, 0.25 / radius_m)
    xy = np.column_stack([radius_m * np.sin(phi), radius_m - radius_m * np.cos(phi)])
    kappa = np.full(len(xy), 1.0 / radius_m)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    car = VehicleSim(VP, 0.0, 0.0, 0.0)
    p = PurePursuitParams()
    dt, errs = 0.02, []
    # speed held by a drive torque that balances drag, rolling resistance and the tyres' cornering drag
    for k in range(int(t_s / dt)):
        res = pure_pursuit(
            xy, car.x, car.y, car.yaw, car.vx, p, VP, s, curvature=kappa if with_curvature else None
        )
        torque = max(0.0, 800.0 * (v_mps - car.vx) + 60.0)
        car.step(dt, res.steer_rad, torque, 0.0, False)
        if k * dt > t_s - 3.0:
            errs.append(math.hypot(car.x, car.y - radius_m) - radius_m)
    assert abs(car.vx - v_mps) < 0.3
    return float(np.mean(errs))


@pytest.mark.parametrize(("radius_m", "v_mps"), [(8.6, 5.0), (8.6, 9.0), (15.0, 10.0)])
def test_steady_turn_geometry_removes_the_wide_line(radius_m: float, v_mps: float):
    before = _circle_run(radius_m, v_mps, with_curvature=False)
    after = _circle_run(radius_m, v_mps, with_curvature=True)
    # plain pure pursuit aims the rear axle at the CoG's path and ignores the slip: it runs wide
    assert before > 0.05
    assert abs(after) < 0.02 and abs(after) < 0.1 * before

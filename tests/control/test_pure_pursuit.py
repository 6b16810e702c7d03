"""Pure pursuit on a circle in a kinematic bicycle loop: small steady error, the geometric steering angle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonomy.control.params import PurePursuitParams
from autonomy.control.pure_pursuit import closest_point, point_at, pure_pursuit
from autonomy.vehicle.params import VehicleParams

VP = VehicleParams()


def circle(radius_m: float, laps: float = 1.5) -> np.ndarray:
    """Counter-clockwise circle round (0, R) starting at the origin heading +x."""
    phi = np.arange(0.0, laps * 2 * np.pi, 0.25 / radius_m)
    return np.column_stack([radius_m * np.sin(phi), radius_m - radius_m * np.cos(phi)])


def kinematic_step(
    x: float, y: float, yaw: float, v: float, steer: float, dt: float
) -> tuple[float, float, float]:
    """Kinematic bicycle about the CoG."""
    beta = math.atan(VP.lr_m / VP.wheelbase_m * math.tan(steer))
    x += v * math.cos(yaw + beta) * dt
    y += v * math.sin(yaw + beta) * dt
    yaw += v / VP.lr_m * math.sin(beta) * dt
    return x, y, yaw


@pytest.mark.parametrize(("radius_m", "v_mps"), [(10.0, 5.0), (15.0, 10.0), (30.0, 15.0)])
def test_tracks_a_circle(radius_m: float, v_mps: float):
    path = circle(radius_m)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    p = PurePursuitParams()
    x, y, yaw, steer = 0.0, 0.5, 0.0, 0.0  # 0.5 m off the line at the start
    dt, errs = 0.02, []
    for k in range(int(2 * np.pi * radius_m / v_mps / dt)):
        res = pure_pursuit(path, x, y, yaw, v_mps, p, VP, s)
        # actuator: the steering rate limit
        steer += max(-VP.max_steer_rate_radps * dt, min(VP.max_steer_rate_radps * dt, res.steer_rad - steer))
        x, y, yaw = kinematic_step(x, y, yaw, v_mps, steer, dt)
        if k * dt > 3.0:
            errs.append(abs(math.hypot(x, y - radius_m) - radius_m))
    assert max(errs) < 0.25
    # in steady state the command approaches the geometric steering of the circle
    assert abs(steer - math.atan(VP.wheelbase_m / radius_m)) < 0.02


def test_lookahead_grows_with_speed():
    path = circle(20.0)
    p = PurePursuitParams()
    slow = pure_pursuit(path, 0.0, 0.0, 0.0, 2.0, p, VP)
    fast = pure_pursuit(path, 0.0, 0.0, 0.0, 15.0, p, VP)
    assert slow.lookahead_m == pytest.approx(p.lookahead_min_m + p.lookahead_gain_s * 2.0)
    assert fast.lookahead_m == pytest.approx(
        min(p.lookahead_min_m + p.lookahead_gain_s * 15.0, p.lookahead_max_m)
    )
    assert fast.lookahead_m > slow.lookahead_m
    very_fast = pure_pursuit(path, 0.0, 0.0, 0.0, 40.0, p, VP)
    assert very_fast.lookahead_m == pytest.approx(p.lookahead_max_m)


def test_steering_is_clipped_and_signed():
    path = np.column_stack([np.linspace(0, 20, 41), np.zeros(41)])
    p = PurePursuitParams()
    left = pure_pursuit(path, 0.0, -3.0, 0.0, 3.0, p, VP)  # right of the line: steer left
    right = pure_pursuit(path, 0.0, 3.0, 0.0, 3.0, p, VP)
    assert left.steer_rad > 0 > right.steer_rad
    assert left.lateral_m == pytest.approx(-3.0) and right.lateral_m == pytest.approx(3.0)
    hard = pure_pursuit(path, 5.0, -1.0, -math.pi / 2, 1.0, p, VP)  # facing away from the line
    assert hard.steer_rad == pytest.approx(VP.max_steer_rad)


def test_path_helpers():
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    s = np.array([0.0, 10.0, 20.0])
    cp = closest_point(xy, s, 4.0, 1.0)
    assert (
        cp.s == pytest.approx(4.0) and cp.lateral == pytest.approx(1.0)
    )
    # the heading: the vertex tangents (halfway between the chords meeting there) interpolated along the segment
    assert cp.heading == pytest.approx(0.4 * math.pi / 4)
    assert point_at(xy, s, 15.0) == pytest.approx((10.0, 5.0))
    assert point_at(xy, s, 25.0) == pytest.approx((10.0, 15.0))  # straight on beyond the end


def test_the_heading_at_the_closest_point_follows_the_arc_not_the_chords():
    """On a 5 m circle sampled every 0.5 m the chords' directions step by 0.1 rad at each vertex; the heading
    at the closest point follows the circle's tangent within a few milliradians (a saw-tooth heading error
    made the MPC's steering hunt in hairpins)."""
    r = 5.0
    a = np.arange(0.0, 3.0, 0.1)
    xy = np.c_[r * np.cos(a), r * np.sin(a)]
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]
    worst = 0.0
    for th in np.linspace(0.2, 2.5, 47):
        cp = closest_point(xy, s, (r + 0.3) * math.cos(th), (r + 0.3) * math.sin(th))
        worst = max(worst, abs(math.remainder(cp.heading - (th + math.pi / 2), 2.0 * math.pi)))
    assert worst < 0.005

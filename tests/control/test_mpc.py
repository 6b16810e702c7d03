"""LTV MPC on a lane change, in closed loop with a dynamic bicycle model with magic-formula tyres."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonomy.control.mpc import LateralMpc, cornering_stiffness, horizon_reference, operating_stiffness, wrap
from autonomy.control.params import MpcParams
from autonomy.control.pure_pursuit import closest_point
from autonomy.planning.geometry import discrete_curvature
from autonomy.vehicle.params import VehicleParams

VP = VehicleParams()
G = 9.81


def lane_change(offset_m: float = 3.5, start_m: float = 30.0, length_m: float = 25.0) -> np.ndarray:
    x = np.arange(-10.0, 140.0, 0.5)
    u = np.clip((x - start_m) / length_m, 0.0, 1.0)
    y = offset_m * (0.5 - 0.5 * np.cos(np.pi * u))
    return np.column_stack([x, y])


def tyre(alpha: float, fz: float, vp: VehicleParams = VP) -> float:
    t = vp.tyre
    b = t.B * alpha
    return t.mu * fz * math.sin(t.C * math.atan(b - t.E * (b - math.atan(b))))


def dynamic_step(s: list[float], steer: float, vx: float, dt: float, vp: VehicleParams = VP) -> list[float]:
    """Dynamic bicycle at constant forward speed (static axle loads); s = [x, y, yaw, vy, r]."""
    x, y, yaw, vy, r = s
    m, iz, lf, lr = vp.mass_kg, vp.yaw_inertia_kgm2, vp.lf_m, vp.lr_m
    fzf = m * G * vp.front_mass_fraction
    fzr = m * G - fzf
    af = steer - math.atan2(vy + lf * r, vx)
    ar = -math.atan2(vy - lr * r, vx)
    fyf, fyr = tyre(af, fzf, vp), tyre(ar, fzr, vp)
    dvy = (fyf * math.cos(steer) + fyr) / m - vx * r
    dr = (lf * fyf * math.cos(steer) - lr * fyr) / iz
    c, sn = math.cos(yaw), math.sin(yaw)
    return [
        x + (vx * c - vy * sn) * dt,
        y + (vx * sn + vy * c) * dt,
        yaw + r * dt,
        vy + dvy * dt,
        r + dr * dt,
    ]


@pytest.mark.parametrize("v_mps", [8.0, 14.0])
def test_lane_change_tracking_and_limits(v_mps: float):
    path = lane_change()
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    kappa = discrete_curvature(path)
    speed = np.full(len(path), v_mps)
    p = MpcParams()
    mpc = LateralMpc(p, VP)
    state = [0.0, 0.0, 0.0, 0.0, 0.0]
    steer, steer_cmd, dt_ctrl, sub = 0.0, 0.0, 0.02, 5
    errs, cmds = [], []
    for _ in range(int(110.0 / v_mps / dt_ctrl)):
        x, y, yaw, vy, r = state
        cp = closest_point(path, s, x, y)
        vh, kh = horizon_reference(s, kappa, speed, cp.s, v_mps, p.horizon, p.dt_s)
        res = mpc.solve(cp.lateral, wrap(yaw - cp.heading), vy, r, steer_cmd, vh, kh, dt_ctrl)
        assert res.ok, res.status
        cmds.append(res.steer_rad)
        steer_cmd = res.steer_rad
        for _k in range(sub):  # actuator follows the command within its rate limit
            step = VP.max_steer_rate_radps * dt_ctrl / sub
            steer += max(-step, min(step, steer_cmd - steer))
            state = dynamic_step(state, steer, v_mps, dt_ctrl / sub)
        errs.append(cp.lateral)
    errs = np.abs(np.asarray(errs))
    cmds = np.asarray(cmds)
    assert errs.max() < 0.3
    assert errs[-20:].max() < 0.05
    assert np.all(np.abs(cmds) <= VP.max_steer_rad + 1e-9)
    assert np.all(np.abs(np.diff(cmds)) <= VP.max_steer_rate_radps * dt_ctrl + 1e-6)


def test_limits_are_active_on_a_hard_demand():
    """A 3 m offset at 10 m/s: the plan saturates the steering rate and stays within the angle limit."""
    mpc = LateralMpc(MpcParams(), VP)
    n = mpc.N
    res = mpc.solve(3.0, 0.0, 0.0, 0.0, 0.0, np.full(n, 10.0), np.zeros(n), 0.02)
    assert res.ok
    rates = np.diff(res.predicted[:, 4]) / mpc.params.dt_s
    assert np.max(np.abs(rates)) == pytest.approx(VP.max_steer_rate_radps, rel=0.02)
    assert np.max(np.abs(res.predicted[:, 4])) <= VP.max_steer_rad + 1e-4
    assert res.steer_rad < 0.0  # left of the path: steer right


def test_steady_state_on_a_circle_is_the_model_steering():
    """On a circle with zero errors the plan holds the steady-state (understeer-corrected) steering."""
    mpc = LateralMpc(MpcParams(), VP)
    n, v, R = mpc.N, 10.0, 25.0
    cf, cr = cornering_stiffness(VP)
    k_us = VP.mass_kg / VP.wheelbase_m * (VP.lr_m / cf - VP.lf_m / cr)
    d_ss = math.atan(VP.wheelbase_m / R) + k_us * v * v / R
    vy_ss = v * (VP.lr_m / R - VP.mass_kg * VP.lf_m * v * v / (cr * VP.wheelbase_m * R))
    res = mpc.solve(0.0, 0.0, vy_ss, v / R, d_ss, np.full(n, v), np.full(n, 1.0 / R), 0.02)
    assert res.ok
    assert res.steer_rad == pytest.approx(d_ss, abs=0.01)
    assert np.max(np.abs(res.predicted[:, 0])) < 0.05


def _circle_error(share: float, stiffness: str) -> tuple[float, float]:
    """Mean lateral error over the last second and the largest one [m] of the MPC holding an 8 m circle at
    ``share`` of the tyres' grip for 4 s (the test's bicycle has no downforce, nor has the MPC's car)."""
    vp = VP.model_copy(update={"cla_m2": 0.0})
    R = 8.0
    v = math.sqrt(share * vp.tyre.mu * G * R)
    th = np.arange(-0.5, 3.0 * math.pi, 0.25 / R)
    path = np.column_stack([R * np.sin(th), R * (1.0 - np.cos(th))])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    kappa = np.full(len(path), 1.0 / R)
    p = MpcParams(tyre_stiffness=stiffness)
    mpc = LateralMpc(p, vp)
    state = [0.0, 0.0, 0.0, 0.0, v / R]
    steer = steer_cmd = math.atan(vp.wheelbase_m / R)
    dt, sub = 0.02, 5
    errs = []
    for _ in range(int(4.0 / dt)):
        x, y, yaw, vy, r = state
        cp = closest_point(path, s, x, y)
        vh, kh = horizon_reference(s, kappa, np.full(len(path), v), cp.s, v, p.horizon, p.dt_s)
        res = mpc.solve(cp.lateral, wrap(yaw - cp.heading), vy, r, steer_cmd, vh, kh, dt)
        assert res.ok, res.status
        steer_cmd = res.steer_rad
        for _k in range(sub):
            step = vp.max_steer_rate_radps * dt / sub
            steer += max(-step, min(step, steer_cmd - steer))
            state = dynamic_step(state, steer, v, dt / sub, vp)
        errs.append(cp.lateral)
    e = np.asarray(errs)
    return abs(float(np.mean(e[-50:]))), float(np.max(np.abs(e)))


@pytest.mark.parametrize("share", [0.5, 0.85, 0.9])
def test_operating_stiffness_holds_a_circle_near_the_grip_limit(share: float):
    """With ``tyre_stiffness: operating`` the car keeps within 5 cm of an 8 m circle up to 0.9 of its grip; the
    stiffness at the origin (the default) tells too little slip near the limit and the car settles wider
    (measured: 9 cm at 0.85, 12 cm at 0.9)."""
    mean_op, max_op = _circle_error(share, "operating")
    assert mean_op < 0.05 and max_op < 0.08
    if share >= 0.85:
        mean_origin, _ = _circle_error(share, "origin")
        assert mean_origin > 2.0 * mean_op


def test_operating_stiffness_falls_towards_the_limit_and_with_the_load():
    """The secant stiffness is the origin's on a straight with no longitudinal force (downforce adds load) and
    falls as the axle's lateral force grows; braking moves load (and stiffness) from the rear to the front and
    takes a share of both axles' friction."""
    vp = VP.model_copy(update={"cda_m2": 0.0})  # no drag: rolling on at 10 m/s takes no force
    mpc = LateralMpc(MpcParams(), vp)
    cf0, cr0 = cornering_stiffness(vp)
    v = np.full(3, 10.0)
    cf, cr = operating_stiffness(vp, v, np.array([0.0, 0.06, 0.14]), mpc._tables)
    down = 1.0 + vp.downforce_n(10.0) / (vp.mass_kg * G)
    assert cf[0] == pytest.approx(cf0 * down) and cr[0] == pytest.approx(cr0 * down)
    assert cf[0] > cf[1] > cf[2] > 0.5 * cf[0]
    assert cr[0] > cr[1] > cr[2]
    # the slip angle that carries the front axle's share at 0.14 1/m: the magic formula gives that force back
    fy = vp.mass_kg * 100.0 * 0.14 * vp.lr_m / vp.wheelbase_m
    alpha = fy / cf[2]
    assert tyre(alpha, vp.mass_kg * G * down * vp.front_mass_fraction) == pytest.approx(fy, rel=1e-3)
    # braking at 6 m/s^2 in the same turn: the rear loses stiffness, more than the front
    bf, br = operating_stiffness(vp, v[:1], np.array([0.06]), mpc._tables, np.array([-6.0]))
    assert br[0] < cr[1] and br[0] / cr[1] < bf[0] / cf[1]


def test_the_envelope_keeps_the_planned_rear_slip_within_the_rear_axles_grip():
    """Turning in at 19 m/s (the raceline of fsds_default, seed 1, where the car spun): without the envelope
    the linear tyres let the plan overshoot the yaw rate with a rear slip beyond the axle's grip; with it
    every predicted step keeps the rear's model force within ``rear_max_utilisation`` of its capacity."""
    v = np.array([19.3, 19.35, 19.38, 19.29, 19.15, 18.95, 18.72, 18.46, 18.17, 17.87])
    v = np.concatenate([v, np.full(10, 17.45)])
    kappa = np.minimum(0.031 + 0.003 * np.arange(20), 0.049)
    state = (-0.02, -0.014, -0.123, 0.671, 0.093)
    worst = {}
    for weight in (0.0, MpcParams().envelope_weight):
        mpc = LateralMpc(MpcParams(envelope_weight=weight), VP)
        res = mpc.solve(*state, v, kappa, 0.02)
        assert res.ok, res.status
        bound = mpc.envelope(v, np.gradient(v, mpc.params.dt_s), np.full(mpc.N, mpc.cr))
        slip = np.abs(res.predicted[1:, 2] - VP.lr_m * res.predicted[1:, 3])
        worst[weight] = float(np.max(slip / bound))
    assert worst[0.0] > 1.05
    assert worst[MpcParams().envelope_weight] < 1.01

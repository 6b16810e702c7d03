"""Per-axle combined-slip limits, the front slip window, and braking in a turn near the grip limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonomy import msgs
from autonomy.control.grip import (
    axle_force_limits,
    front_slip_window,
    lateral_capacities,
    magic_formula,
    max_front_slip,
)
from autonomy.control.node import PathFollower
from autonomy.control.params import ControlParams
from autonomy.control.pid import SpeedPid
from autonomy.control.pure_pursuit import pure_pursuit
from autonomy.planning.params import MissionParams
from autonomy.planning.speed_profile import traction_limits
from autonomy.sim.dynamics import VehicleSim
from autonomy.vehicle.params import VehicleParams

VP = VehicleParams()
G = 9.81


def axle_usage(v: float, ay: float, force: float, driving: bool) -> tuple[float, float]:
    """Friction used by the front and rear axle (force over mu times load) at total force ``force``."""
    m, k = VP.mass_kg, VP.cog_height_m / VP.wheelbase_m
    w = m * G + VP.downforce_n(v)
    dfz = -k * force if driving else k * force
    wf, wr = w * VP.front_mass_fraction + dfz, w * (1.0 - VP.front_mass_fraction) - dfz
    sf = 1.0 - VP.rear_drive_fraction if driving else VP.brake_front_fraction
    fyf = m * ay * VP.lr_m / VP.wheelbase_m
    fyr = m * ay * VP.lf_m / VP.wheelbase_m
    mu = VP.tyre.mu
    return math.hypot(sf * force, fyf) / (mu * wf), math.hypot((1.0 - sf) * force, fyr) / (mu * wr)


@pytest.mark.parametrize("v", [0.0, 10.0, 20.0])
def test_straight_line_limits_equal_the_planners_traction_limits(v: float) -> None:
    for share in (0.7, 1.0):
        for split in ("fixed", "load"):
            assert axle_force_limits(VP, v, 0.0, share, split) == pytest.approx(
                traction_limits(VP, v, share, split), rel=1e-9
            )


@pytest.mark.parametrize("ay", [4.0, 8.0, 12.0])
def test_the_limiting_axle_sits_exactly_on_its_friction_circle(ay: float) -> None:
    v = 12.0
    drive, brake = axle_force_limits(VP, v, ay, 1.0, "fixed")
    use_d = axle_usage(v, ay, drive, driving=True)
    use_b = axle_usage(v, ay, brake, driving=False)
    assert max(use_d) == pytest.approx(1.0, abs=1e-9)
    assert max(use_b) == pytest.approx(1.0, abs=1e-9)
    # braking in a turn: the rear (unloaded, carrying 55 % of the lateral force) is the one at its limit
    assert use_b[1] > use_b[0]
    # driving out of a turn: the front (unloaded, half the drive force)
    assert use_d[0] > use_d[1]


def test_limits_shrink_with_cornering_and_vanish_at_the_lateral_limit() -> None:
    v = 12.0
    brakes = [axle_force_limits(VP, v, ay, 0.9, "fixed")[1] for ay in np.linspace(0.0, 14.0, 15)]
    assert all(b1 < b0 for b0, b1 in zip(brakes, brakes[1:], strict=False))
    # at 12 m/s^2 (80 % of the grip) only a third of the straight-line braking is left
    assert brakes[12] / brakes[0] == pytest.approx(0.35, abs=0.03)
    assert axle_force_limits(VP, v, 16.0, 0.9, "fixed") == (0.0, 0.0)
    assert axle_force_limits(VP, v, 16.0, 0.9, "load") == (0.0, 0.0)


def test_lateral_capacity_moves_with_the_load() -> None:
    d_f0, d_r0 = lateral_capacities(VP, 15.0, 0.0)
    d_fb, d_rb = lateral_capacities(VP, 15.0, -8.0)
    assert d_fb > d_f0 and d_rb < 0.75 * d_r0  # braking loads the front and takes the rear's grip


def test_front_slip_limit_and_rear_guard() -> None:
    t = VP.tyre
    a = max_front_slip(VP, 15.0, 0.0, 0.92)
    assert magic_formula(a, t.B, t.C, t.E) == pytest.approx(0.92, abs=1e-6)
    assert a == pytest.approx(0.106, abs=0.002)  # half the peak slip angle (0.2 rad) for 92 % of the force
    # braking with the rear already near its limit: the front may only ask what the rear can balance
    guarded = max_front_slip(VP, 15.0, -8.0, 0.92, rear_slip_rad=0.15)
    assert guarded < 0.5 * a
    # a rear far from its limit leaves the front alone
    assert max_front_slip(VP, 15.0, -8.0, 0.92, rear_slip_rad=0.02) == pytest.approx(a)


def test_front_slip_window_is_centred_on_the_front_axles_direction() -> None:
    vx, vy, r = 12.0, -0.3, 0.8
    beta_f = math.atan((vy + VP.lf_m * r) / vx)
    lo, hi = front_slip_window(VP, vx, vy, r, 0.1)
    assert lo == pytest.approx(beta_f - 0.1) and hi == pytest.approx(beta_f + 0.1)
    assert front_slip_window(VP, 2.0, vy, r, 0.1) == (-VP.max_steer_rad, VP.max_steer_rad)


# ------------------------------------------------------------------------------------ closed loop
def straight_then_circle(radius: float, v_in: float, v_turn: float, brake_at_deg: float) -> msgs.Path:
    """25 m straight along x into a left circle of ``radius``; the target speed drops to ``v_turn``
    ``brake_at_deg`` into the turn (the car has to brake while it corners)."""
    ds = 0.5
    straight = np.column_stack([np.arange(-25.0, 0.0, ds), np.zeros(50)])
    phi = np.arange(0.0, 1.5 * math.pi, ds / radius)
    arc = np.column_stack([radius * np.sin(phi), radius * (1.0 - np.cos(phi))])
    xy = np.vstack([straight, arc])
    kappa = np.concatenate([np.zeros(len(straight)), np.full(len(arc), 1.0 / radius)])
    speed = np.concatenate(
        [np.full(len(straight), v_in), np.where(phi < math.radians(brake_at_deg), v_in, v_turn)]
    )
    return msgs.Path(0.0, xy, kappa, speed)


def drive(path: msgs.Path, combined: bool, t_end: float = 6.0) -> dict[str, float]:
    """Closed loop on the simulator's dynamics with the true state: the control node's follower
    (``combined``) or pure pursuit with a speed PID blind to the cornering force (the former controller)."""
    car = VehicleSim(VP, -25.0, 0.0, 0.0)
    params = ControlParams()
    follower = PathFollower(params, MissionParams(), VP)
    follower.split_applied = True
    pid = SpeedPid(params.speed_pid, VP, "fixed")
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path.xy, axis=0).T))])
    max_beta = max_rear_slip = max_off = 0.0
    dt, t = 0.02, 0.0
    while t < t_end:
        st = msgs.VehicleState(t, car.x, car.y, car.yaw, car.vx, car.vy, car.yaw_rate, car.ax, car.steer_rad)
        if combined:
            cmd = follower.command(path, st, t, dt)
            steer, torque, brake = cmd.steer_rad, cmd.torque_nm, cmd.brake
            shares = (cmd.rear_torque_share, cmd.brake_front_share)
        else:
            pp = pure_pursuit(path.xy, st.x, st.y, st.yaw, st.vx, params.pure_pursuit, VP, s)
            v_ref = float(np.interp(pp.s_m + params.speed_preview_s * st.vx + 0.5, s, path.speed))
            lon = pid.update(v_ref, st.vx, 0.0, dt)
            steer, torque, brake = follower.rate_limited(pp.steer_rad, dt), lon.torque_nm, lon.brake
            shares = (None, None)
        for _ in range(4):
            car.step(dt / 4, steer, torque, brake, False, *shares)
        t += dt
        if car.vx > 3.0:
            max_beta = max(max_beta, abs(math.atan2(car.vy, car.vx)))
            max_rear_slip = max(max_rear_slip, abs(math.atan2(car.vy - VP.lr_m * car.yaw_rate, car.vx)))
        off = abs(math.hypot(car.x, car.y - 15.0) - 15.0) if car.x > 0.0 else abs(car.y)
        max_off = max(max_off, off)
    return {"beta": max_beta, "rear_slip": max_rear_slip, "off": max_off, "v": car.vx}


def test_braking_in_a_turn_near_the_limit_does_not_spin_the_car() -> None:
    """13 m/s into a 15 m circle (11 m/s^2, 70 % of the grip), then the target drops to 7 m/s: braking as hard
    as in a straight line saturates the unloaded rear axle and the car spins; the combined limits brake
    with what the rear has left and the car stays on the circle."""
    path = straight_then_circle(15.0, 13.0, 7.0, 25.0)
    blind = drive(path, combined=False)
    assert blind["rear_slip"] > 0.2 and blind["beta"] > 0.2  # past the tyre's peak: a spin
    ok = drive(path, combined=True)
    assert ok["rear_slip"] < 0.15 and ok["beta"] < 0.1  # below the peak slip angle (0.2 rad)
    assert ok["off"] < 0.5  # on the circle
    assert ok["v"] < 7.5  # and it still slowed down to the target

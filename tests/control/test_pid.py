"""Speed PID with feed-forward and anti-windup on a longitudinal point-mass car."""

from __future__ import annotations

import numpy as np
import pytest

from autonomy.control.params import SpeedPidParams
from autonomy.control.pid import SpeedPid
from autonomy.vehicle.params import VehicleParams

VP = VehicleParams()
G = 9.81


def plant_step(v: float, torque: float, brake: float, dt: float, vp: VehicleParams = VP) -> float:
    """Longitudinal point mass: drive force (power limited), brake force, drag, rolling resistance."""
    f = torque / vp.tyre.radius_m
    f = min(f, vp.power_limit_w / max(v, 0.5))
    f -= brake * vp.max_brake_force_n if v > 0 else 0.0
    f -= vp.drag_n(v) + (vp.rolling_resistance * (vp.mass_kg * G + vp.downforce_n(v)) if v > 0 else 0.0)
    return max(0.0, v + f / vp.mass_kg * dt)


def run(pid: SpeedPid, v0: float, target, a_ref=lambda t: 0.0, t_end: float = 10.0, dt: float = 0.02):
    v, t = v0, 0.0
    vs, cmds = [], []
    while t < t_end:
        cmd = pid.update(target(t), v, a_ref(t), dt)
        cmds.append(cmd)
        v = plant_step(v, cmd.torque_nm, cmd.brake, dt)
        vs.append(v)
        t += dt
    return np.asarray(vs), cmds


@pytest.mark.parametrize("target", [5.0, 10.0, 20.0])
def test_step_reaches_target_without_overshoot(target: float):
    pid = SpeedPid(SpeedPidParams(), VP)
    vs, cmds = run(pid, 0.0, lambda t: target, t_end=12.0)
    assert vs.max() <= 1.05 * target
    assert abs(vs[-1] - target) < 0.02 * target
    for c in cmds:
        assert c.torque_nm >= 0.0 and 0.0 <= c.brake <= 1.0
        assert c.torque_nm == 0.0 or c.brake == 0.0


def test_ramp_with_feed_forward_tracks_closely():
    """Following a 3 m/s^2 ramp with its slope as feed-forward: the lag stays small."""
    pid = SpeedPid(SpeedPidParams(), VP)
    vs, _ = run(pid, 0.0, lambda t: min(3.0 * t, 15.0), a_ref=lambda t: 3.0 if t < 5.0 else 0.0, t_end=8.0)
    t = np.arange(1, len(vs) + 1) * 0.02
    ref = np.minimum(3.0 * t, 15.0)
    assert np.max(np.abs(vs - ref)[t > 0.5]) < 0.3


def test_braking_to_stop_and_hold():
    pid = SpeedPid(SpeedPidParams(), VP)
    vs, cmds = run(
        pid, 12.0, lambda t: max(12.0 - 6.0 * t, 0.0), a_ref=lambda t: -6.0 if t < 2.0 else 0.0, t_end=4.0
    )
    assert vs[-1] < 0.05
    assert cmds[-1].brake == pytest.approx(SpeedPidParams().hold_brake) and cmds[-1].torque_nm == 0.0
    assert any(c.brake > 0.2 for c in cmds[:50])


def test_anti_windup_after_long_saturation():
    """A weak motor saturates for seconds on the way to the target: no overshoot from a wound-up integrator."""
    weak = VP.model_copy(update={"max_drive_torque_nm": 80.0})
    pid = SpeedPid(SpeedPidParams(), weak)
    v, t, dt, vs, saturated = 0.0, 0.0, 0.02, [], 0
    while t < 25.0:
        cmd = pid.update(8.0, v, 0.0, dt)
        saturated += cmd.torque_nm >= 80.0 - 1e-9
        v = plant_step(v, cmd.torque_nm, cmd.brake, dt, weak)
        vs.append(v)
        t += dt
    assert saturated * dt > 5.0
    assert max(vs) <= 8.0 * 1.05
    assert abs(vs[-1] - 8.0) < 0.1
    assert abs(pid.integral * pid.params.ki) <= pid.params.integral_limit_nm + 1e-9


def test_feed_forward_is_drag_rolling_and_inertia():
    pid = SpeedPid(SpeedPidParams(), VP)
    v = 15.0
    expect = VP.drag_n(v) + VP.rolling_resistance * (VP.mass_kg * G + VP.downforce_n(v)) + VP.mass_kg * 2.0
    assert pid.feed_forward_n(v, 2.0) == pytest.approx(expect)
    # at the target speed with no error the command is the feed-forward torque
    cmd = pid.update(v, v, 0.0, 0.02)
    assert cmd.torque_nm == pytest.approx(pid.feed_forward_n(v, 0.0) * VP.tyre.radius_m, rel=1e-6)


def test_cornering_takes_its_share_of_the_brakes_and_the_drive() -> None:
    """A full brake (or full drive) request is capped by what each axle's friction circle leaves beside the
    cornering force: at 12 m/s^2 of lateral acceleration about a third of the straight-line braking."""
    pid = SpeedPid(SpeedPidParams(), VP)
    straight = pid.update(2.0, 12.0, -10.0, 0.02)
    pid.reset()
    turning = pid.update(2.0, 12.0, -10.0, 0.02, ay_mps2=12.0)
    assert straight.brake > 0.0 and turning.brake > 0.0
    assert turning.brake / straight.brake == pytest.approx(0.35, abs=0.03)
    pid.reset()
    drive_straight = pid.update(20.0, 8.0, 5.0, 0.02)
    pid.reset()
    drive_turning = pid.update(20.0, 8.0, 5.0, 0.02, ay_mps2=-12.0)
    assert drive_turning.torque_nm < 0.6 * drive_straight.torque_nm

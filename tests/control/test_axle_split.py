"""The axle split by grip: the front/rear share follows the load, both axles reach the same utilisation, and
the caps become the whole car's friction (less the motor torque cap per axle)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonomy import msgs
from autonomy.control.grip import axle_force_limits, axle_loads, axle_split
from autonomy.control.node import PathFollower
from autonomy.control.params import ControlParams, SpeedPidParams
from autonomy.control.pid import SpeedPid
from autonomy.planning.params import MissionParams
from autonomy.sim.dynamics import VehicleSim
from autonomy.vehicle.params import VehicleParams

VP = VehicleParams()
G = 9.81
H_L = VP.cog_height_m / VP.wheelbase_m


@pytest.mark.parametrize("ax", [0.0, 4.0, 8.0, 12.0])
def test_launch_rear_share_follows_the_rear_load(ax: float) -> None:
    m = VP.mass_kg
    fzr = m * G * (1.0 - VP.front_mass_fraction) + m * ax * H_L
    share = axle_split(VP, 0.0, ax, 0.0, 500.0)  # small force: no motor cap
    assert share == pytest.approx(fzr / (m * G), rel=1e-9)
    if ax == 0.0:
        assert share == pytest.approx(0.55)


@pytest.mark.parametrize("ax", [-4.0, -10.0, -14.0])
def test_brake_front_share_follows_the_front_load(ax: float) -> None:
    v = 15.0
    fzf, fzr = axle_loads(VP, v, ax)
    assert axle_split(VP, v, ax, 0.0, -2000.0) == pytest.approx(fzf / (fzf + fzr), rel=1e-9)
    assert fzf / (fzf + fzr) > VP.front_mass_fraction


@pytest.mark.parametrize(("v", "ay", "driving"), [(10.0, 5.0, True), (15.0, 8.0, False), (12.0, 6.0, True)])
def test_both_axles_reach_the_same_utilisation_at_the_limit(v: float, ay: float, driving: bool) -> None:
    """At the load split's force limit, with the loads that force sets, both axles sit on their friction
    circle together (the fixed split leaves one axle short). Motors strong enough that their cap is not hit."""
    vp = VP.model_copy(update={"max_drive_torque_nm": 4000.0})
    m, mu = vp.mass_kg, vp.tyre.mu
    drive, brake = axle_force_limits(vp, v, ay, 1.0, "load")
    force = drive if driving else -brake
    ax = force / m  # the load transfer of that force (F h / L)
    fzf, fzr = axle_loads(vp, v, ax)
    share = axle_split(vp, v, ax, ay, force)
    front_x = abs(force) * ((1.0 - share) if driving else share)
    rear_x = abs(force) - front_x
    fyf = m * ay * VP.lr_m / VP.wheelbase_m
    fyr = m * ay * VP.lf_m / VP.wheelbase_m
    use_f = math.hypot(front_x, fyf) / (mu * fzf)
    use_r = math.hypot(rear_x, fyr) / (mu * fzr)
    assert use_f == pytest.approx(1.0, abs=1e-6)
    assert use_r == pytest.approx(1.0, abs=1e-6)
    fixed = axle_force_limits(vp, v, ay, 1.0, "fixed")
    assert abs(force) > (fixed[0] if driving else fixed[1])


def test_straight_line_limits_are_the_whole_car_friction_less_the_motor_cap() -> None:
    m, mu = VP.mass_kg, VP.tyre.mu
    cap = VP.axle_drive_torque_max_nm / VP.tyre.radius_m
    cap_brake_f = VP.brake_front_fraction * VP.max_brake_force_n
    for v in (0.0, 10.0, 20.0):
        w = m * G + VP.downforce_n(v)
        wf, wr = w * VP.front_mass_fraction, w * (1.0 - VP.front_mass_fraction)
        drive, brake = axle_force_limits(VP, v, 0.0, 1.0, "load")
        # braking: the whole car's friction, or the front at full pressure and the rear at its friction
        assert brake == pytest.approx(min(mu * w, (cap_brake_f + mu * wr) / (1.0 + mu * H_L)), rel=1e-6)
        # driving: the rear motor's cap (682.5 N m at the wheels), the front at its friction
        assert drive == pytest.approx(min(mu * w, (cap + mu * wf) / (1.0 + mu * H_L)), rel=1e-6)
    assert axle_force_limits(VP, 0.0, 0.0, 1.0, "load")[1] == pytest.approx(mu * m * G)
    # at standstill: 14.2 m/s^2 instead of the fixed 50/50 split's 8.3 m/s^2
    assert axle_force_limits(VP, 0.0, 0.0, 1.0, "load")[0] / m == pytest.approx(14.20, abs=0.01)
    assert axle_force_limits(VP, 0.0, 0.0, 1.0, "fixed")[0] / m == pytest.approx(8.34, abs=0.01)


def test_motor_cap_moves_the_excess_to_the_front() -> None:
    cap = VP.axle_drive_torque_max_nm / VP.tyre.radius_m
    force = 1.6 * cap
    share = axle_split(VP, 0.0, 14.0, 0.0, force)
    assert share * force == pytest.approx(cap)
    assert (1.0 - share) * force <= cap


def test_an_axle_out_of_lateral_grip_allows_no_force() -> None:
    """Near the lateral limit the drive unloads the front further: no total force fits."""
    assert axle_force_limits(VP, 16.0, 16.0, 0.9, "load") == (0.0, 0.0)
    assert axle_force_limits(VP, 16.0, 14.0, 0.9, "load")[0] > 0.0


def test_pid_requests_the_split_only_in_load_mode() -> None:
    load = SpeedPid(SpeedPidParams(), VP, "load")
    fixed = SpeedPid(SpeedPidParams(), VP, "fixed")
    drive = load.update(20.0, 2.0, 8.0, 0.02, ax_load_mps2=8.0)
    assert drive.torque_nm > 0.0 and drive.rear_torque_share == pytest.approx(
        axle_split(VP, 2.0, 8.0, 0.0, drive.torque_nm / VP.tyre.radius_m)
    )
    assert drive.brake_front_share is None
    brake = load.update(0.0, 15.0, -10.0, 0.02, ax_load_mps2=-10.0)
    # braking: the more front-biased of the split at the loads now and at the loads the force will set
    f_brake = -brake.brake * VP.max_brake_force_n
    now = axle_split(VP, 15.0, -10.0, 0.0, f_brake)
    ahead = axle_split(VP, 15.0, f_brake / VP.mass_kg, 0.0, f_brake)
    assert brake.brake > 0.0 and brake.brake_front_share == pytest.approx(max(now, ahead))
    assert brake.brake_front_share > 0.7
    # braking right after a hard acceleration (rear-heavy loads now): not rear-biased
    after = load.update(0.0, 15.0, -10.0, 0.02, ax_load_mps2=8.0, ay_mps2=8.0)
    assert after.brake_front_share is not None
    assert after.brake_front_share > axle_split(VP, 15.0, 8.0, 8.0, -after.brake * VP.max_brake_force_n) + 0.15
    f = fixed.update(20.0, 2.0, 8.0, 0.02)
    assert f.rear_torque_share is None and f.brake_front_share is None
    # the load split's cap is higher: more drive at a launch
    assert drive.torque_nm > f.torque_nm
    with pytest.raises(ValueError, match="split"):
        SpeedPid(SpeedPidParams(), VP, "magic")  # type: ignore[arg-type]


def test_launch_closed_loop_reaches_the_whole_car_traction() -> None:
    """A straight launch on the simulator, the follower choosing the split: the car accelerates near the
    whole car's traction limit (the fixed split: the front axle's 8.3 m/s^2)."""
    xy = np.column_stack([np.linspace(0.0, 200.0, 401), np.zeros(401)])
    path = msgs.Path(0.0, xy, np.zeros(401), np.full(401, 30.0))

    def launch(split: str, applied: bool = True) -> float:
        follower = PathFollower(ControlParams(), MissionParams(torque_split=split), VP)  # type: ignore[arg-type]
        follower.split_applied = applied
        car = VehicleSim(VP, 0.0, 0.0, 0.0)
        t, dt = 0.0, 0.02
        while t < 1.0:
            st = msgs.VehicleState(
                t, car.x, car.y, car.yaw, car.vx, car.vy, car.yaw_rate, car.ax, car.steer_rad
            )
            cmd = follower.command(path, st, t, dt)
            for _ in range(4):
                car.step(dt / 4, cmd.steer_rad, cmd.torque_nm, cmd.brake, False, cmd.rear_torque_share)
            t += dt
        return car.vx

    v_load, v_fixed = launch("load"), launch("fixed")
    # until the gated command is seen to carry the shares, the caps stay the fixed split's
    assert launch("load", applied=False) == pytest.approx(v_fixed, abs=0.3)
    # 0.9 traction share of 14.2 m/s^2, less the torque and load-transfer lags at the start
    assert v_load > 11.0
    assert v_fixed < 0.9 * 8.4 + 0.5
    assert v_load > 1.4 * v_fixed

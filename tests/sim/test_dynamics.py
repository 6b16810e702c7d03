"""Vehicle dynamics against analytic answers: circles, straight-line acceleration, braking, EBS, actuators."""

from __future__ import annotations

import dataclasses
import math
import random
from collections.abc import Callable

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from autonomy.sim.dynamics import (
    INTEGRATORS,
    N_STATES,
    VX,
    VehicleSim,
    VehicleSnapshot,
    axle_longitudinal,
    dynamics_constants,
    integrate,
    vehicle_dynamics,
)
from autonomy.vehicle.params import TyreParams, VehicleParams

DT = 0.005
G = 9.81
VP = VehicleParams()

Control = Callable[[VehicleSim], tuple[float, float, float, bool]]


def run(sim: VehicleSim, seconds: float, control: Control, record: bool = False) -> list[VehicleSnapshot]:
    """Step ``sim`` for ``seconds`` with ``control(sim) -> (steer, torque, brake, ebs)``; snapshots if asked."""
    out = []
    for _ in range(round(seconds / DT)):
        sim.step(DT, *control(sim))
        if record:
            out.append(sim.state())
    return out


def resist_n(vp: VehicleParams, v: float) -> float:
    """Drag plus rolling resistance at speed ``v`` on a level road [N]."""
    return vp.drag_n(v) + vp.rolling_resistance * (vp.mass_kg * G + vp.downforce_n(v))


def hold_speed(vp: VehicleParams, v_target: float, steer: float, gain: float = 3.0) -> Control:
    """A speed controller (feed-forward of the resistances plus a P term) at a constant steering request."""

    def control(sim: VehicleSim) -> tuple[float, float, float, bool]:
        f = resist_n(vp, sim.speed) + vp.mass_kg * gain * (v_target - sim.speed)
        return steer, max(0.0, f) * vp.tyre.radius_m, 0.0, False

    return control


def cornering_stiffness(vp: VehicleParams, v: float) -> tuple[float, float]:
    """Front and rear axle cornering stiffness B*C*D [N/rad] at speed ``v`` (D = mu * Fz with downforce)."""
    t = vp.tyre
    ff = vp.front_mass_fraction
    fz = vp.mass_kg * G + vp.downforce_n(v)
    return t.B * t.C * t.mu * fz * ff, t.B * t.rear_B_factor * t.C * t.mu * fz * (1.0 - ff)


def circle_radius(xy: np.ndarray) -> float:
    """Least-squares (Kasa) circle fit radius of points ``(N, 2)``."""
    a = np.column_stack([2.0 * xy[:, 0], 2.0 * xy[:, 1], np.ones(len(xy))])
    b = (xy**2).sum(axis=1)
    cx, cy, c = np.linalg.lstsq(a, b, rcond=None)[0]
    return float(math.sqrt(c + cx * cx + cy * cy))


# ------------------------------------------------------------------------------------ pure function
def test_vehicle_dynamics_is_pure_and_zero_at_rest() -> None:
    p = dynamics_constants(VP)
    x = [1.0, 2.0, 0.3, 0.0, 0.0, 0.0, 5.0, 0.0]
    u = (0.2, 0.0, 0.0)
    dx = vehicle_dynamics(x, u, p)
    assert x == [1.0, 2.0, 0.3, 0.0, 0.0, 0.0, 5.0, 0.0]
    assert len(dx) == N_STATES and all(isinstance(v, float) for v in dx)
    assert dx == pytest.approx([0.0] * N_STATES, abs=1e-12)
    # braking at standstill holds the car: no backwards acceleration
    assert vehicle_dynamics(x, (0.0, 0.0, 5000.0), p)[VX] == 0.0
    # a drive force stronger than the brake accelerates it forwards
    assert vehicle_dynamics(x, (0.0, 3000.0, 1000.0), p)[VX] > 0.0


def test_axle_longitudinal_matches_the_inlined_dynamics() -> None:
    """The wheel-speed helper and the derivative share one longitudinal model (straight line, no slip)."""
    p = dynamics_constants(VP)
    rng = random.Random(7)
    for _ in range(500):
        vx = rng.choice([0.0, rng.uniform(0.0, 0.002), rng.uniform(0.0, 35.0)])
        ax_lt = rng.uniform(-20.0, 15.0)
        f_drive, f_brake = rng.uniform(0.0, 6000.0), rng.choice([0.0, rng.uniform(0.0, 5000.0)])
        fzf, fzr, fxf, fxr, resist = axle_longitudinal(vx, ax_lt, f_drive, f_brake, p)
        fxf = max(-p.mu * fzf, min(p.mu * fzf, fxf))
        fxr = max(-p.mu * fzr, min(p.mu * fzr, fxr))
        dx = vehicle_dynamics([0.0, 0.0, 0.0, vx, 0.0, 0.0, 0.0, ax_lt], (0.0, f_drive, f_brake), p)
        assert dx[VX] == pytest.approx((fxf + fxr - resist) * p.inv_m, rel=1e-12, abs=1e-12)


def test_dynamics_kinematic_limit_and_position_rates() -> None:
    """At low speed, steady state: yaw rate vx tan(delta) / L, lateral velocity vx tan(delta) lr / L."""
    p = dynamics_constants(VP)
    delta, vx = 0.25, 0.8
    r = vx * math.tan(delta) / VP.wheelbase_m
    vy = r * VP.lr_m
    x = [0.0, 0.0, 0.5, vx, vy, r, 0.0, 0.0]
    dx = vehicle_dynamics(x, (delta, 0.0, 0.0), p)
    assert dx[4] == pytest.approx(dx[VX] * math.tan(delta) * VP.lr_m / VP.wheelbase_m, abs=1e-9)
    assert dx[5] == pytest.approx(dx[VX] * math.tan(delta) / VP.wheelbase_m, abs=1e-9)
    assert dx[0] == pytest.approx(vx * math.cos(0.5) - vy * math.sin(0.5))
    assert dx[1] == pytest.approx(vx * math.sin(0.5) + vy * math.cos(0.5))
    assert dx[2] == r
    assert dx[6] == pytest.approx(math.hypot(vx, vy))


def test_integrators_by_name_and_long_steps() -> None:
    p = dynamics_constants(VP)
    x = [0.0, 0.0, 0.0, 12.0, 0.0, 0.0, 0.0, 0.0]
    u = (0.05, 400.0, 0.0)
    fine = list(x)
    for _ in range(10):
        fine = integrate(fine, u, p, 0.005)
    coarse = integrate(x, u, p, 0.05)  # split internally into 5 ms steps
    assert coarse == pytest.approx(fine, rel=1e-9, abs=1e-9)
    euler = integrate(x, u, p, 0.05, "euler")
    assert euler[0] == pytest.approx(fine[0], rel=1e-3)
    assert set(INTEGRATORS) == {"rk4", "euler"}
    with pytest.raises(ValueError, match="unknown integrator"):
        integrate(x, u, p, 0.005, "midpoint")
    with pytest.raises(ValueError, match="unknown integrator"):
        VehicleSim(VP, 0.0, 0.0, 0.0, integrator="midpoint")


# ---------------------------------------------------------------------------------- steady circles
def test_low_speed_circle_matches_kinematic_radius() -> None:
    delta = 0.2
    sim = VehicleSim(VP, 0.0, 0.0, 0.0)
    snaps = run(sim, 16.0, hold_speed(VP, 2.0, delta), record=True)
    last = snaps[-1000:]  # 5 s, more than one lap
    assert np.mean([s.speed for s in last]) == pytest.approx(2.0, rel=0.01)
    expected = VP.wheelbase_m / math.tan(delta)
    r_rate = np.mean([s.speed for s in last]) / np.mean([s.yaw_rate for s in last])
    r_fit = circle_radius(np.array([(s.x, s.y) for s in last]))
    assert r_rate == pytest.approx(expected, rel=0.02)
    assert r_fit == pytest.approx(expected, rel=0.02)


@pytest.mark.parametrize("rear_b_factor", [1.0, 1.4])
def test_high_speed_circle_matches_understeer_gradient(rear_b_factor: float) -> None:
    vp = VehicleParams(tyre=TyreParams(rear_B_factor=rear_b_factor))
    v, delta = 12.0, 0.04
    sim = VehicleSim(vp, 0.0, 0.0, 0.0)
    run(sim, 6.0, hold_speed(vp, v, 0.0))
    snaps = run(sim, 8.0, hold_speed(vp, v, delta), record=True)
    last = snaps[-800:]
    cf, cr = cornering_stiffness(vp, v)
    k_us = vp.mass_kg / vp.wheelbase_m * (vp.lr_m / cf - vp.lf_m / cr)  # [rad / (m/s^2)]
    expected = (vp.wheelbase_m + k_us * v * v) / delta
    speed = np.mean([s.speed for s in last])
    assert speed == pytest.approx(v, rel=0.01)
    r_rate = speed / np.mean([s.yaw_rate for s in last])
    assert r_rate == pytest.approx(expected, rel=0.05)
    assert np.mean([s.ay for s in last]) == pytest.approx(speed * speed / r_rate, rel=0.02)
    if rear_b_factor > 1.0:
        assert r_rate > 1.1 * vp.wheelbase_m / delta  # understeer: a visibly larger circle


def test_lateral_acceleration_bounded_by_friction() -> None:
    """Steering ramped far past the grip limit at speed: |ay| never exceeds mu (g + downforce / m)."""
    for v0 in (10.0, 18.0):
        sim = VehicleSim(VP, 0.0, 0.0, 0.0)
        run(sim, 8.0, hold_speed(VP, v0, 0.0))
        t0 = sim.t_s

        def control(s: VehicleSim, t0: float = t0, v0: float = v0) -> tuple[float, float, float, bool]:
            steer = min(0.35, 0.35 * (s.t_s - t0))
            return hold_speed(VP, v0, steer)(s)

        worst = 0.0
        for snap in run(sim, 4.0, control, record=True):
            limit = VP.tyre.mu * (G + VP.downforce_n(snap.speed) / VP.mass_kg)
            worst = max(worst, abs(snap.ay) / limit)
        assert 0.8 < worst <= 1.01


# ------------------------------------------------------------------------------- straight line
def reference_acceleration(vp: VehicleParams, t_end: float) -> Callable[[float], float]:
    """1-D reference: full torque from standstill, m dv/dt = sum over axles of min(drive share, mu Fz)
    - drag - rolling, drive = min(T / r, P / v) tapered to zero at the top speed, torque lag, pitch lag."""
    m, r_t, mu = vp.mass_kg, vp.tyre.radius_m, vp.tyre.mu
    ff, k_lt = vp.front_mass_fraction, vp.mass_kg * vp.cog_height_m / vp.wheelbase_m

    def rhs(_t: float, s: np.ndarray) -> list[float]:
        v, a_lt, torque = s
        f = torque / r_t
        if v > 0.1:
            f = min(f, vp.power_limit_w / v)
        f *= min(1.0, max(0.0, (vp.max_speed_mps - v) / 0.5))
        down = vp.downforce_n(v)
        fz_f = (m * G + down) * ff - k_lt * a_lt
        fz_r = (m * G + down) * (1.0 - ff) + k_lt * a_lt
        fx = min(f * (1.0 - vp.rear_drive_fraction), mu * fz_f) + min(f * vp.rear_drive_fraction, mu * fz_r)
        a = (fx - resist_n(vp, v)) / m
        return [
            a,
            (a - a_lt) / vp.load_transfer_time_constant_s,
            (vp.max_drive_torque_nm - torque) / vp.torque_time_constant_s,
        ]

    sol = solve_ivp(
        rhs, (0.0, t_end), [0.0, 0.0, 0.0], method="LSODA", rtol=1e-9, atol=1e-9, dense_output=True
    )
    return lambda t: float(sol.sol(t)[0])


def test_straight_line_acceleration_matches_1d_reference() -> None:
    sim = VehicleSim(VP, 0.0, 0.0, 0.0)
    snaps = run(sim, 40.0, lambda s: (0.0, 1e9, 0.0, False), record=True)
    ref = reference_acceleration(VP, 40.0)
    for t in (0.5, 1.0, 2.0, 3.0, 5.0, 10.0, 20.0):
        assert snaps[round(t / DT) - 1].vx == pytest.approx(ref(t), rel=0.005), t
    # power at the wheels never above the limit
    for s in snaps:
        p_w = (VP.mass_kg * s.ax + resist_n(VP, s.vx)) * s.vx
        assert p_w <= VP.power_limit_w * 1.005
    t_100 = next(s.t_s for s in snaps if s.vx >= 100 / 3.6)
    assert 1.8 < t_100 < 4.0
    # top speed respected, and nearly reached
    assert max(s.vx for s in snaps) <= VP.max_speed_mps
    assert snaps[-1].vx > VP.max_speed_mps - 0.5
    assert snaps[-1].vy == 0.0 and snaps[-1].yaw == 0.0 and snaps[-1].y == 0.0
    assert sim.distance_m == pytest.approx(sim.x)


def test_hard_acceleration_shows_wheel_slip() -> None:
    sim = VehicleSim(VP, 0.0, 0.0, 0.0)
    run(sim, 0.4, lambda s: (0.0, 1e9, 0.0, False))
    ground = VP.wheel_rpm(sim.vx)
    fl, fr, rl, rr = sim.wheel_rpm
    assert fl == fr and rl == rr
    # both axles are driven: slip ratios of several percent, more at the unloaded front
    assert rl / ground - 1.0 > 0.03
    assert fl / ground - 1.0 > rl / ground - 1.0


def test_cruise_and_turn_wheel_speeds() -> None:
    sim = VehicleSim(VP, 0.0, 0.0, 0.0)
    run(sim, 6.0, hold_speed(VP, 10.0, 0.0))
    assert sim.wheel_rpm == pytest.approx((VP.wheel_rpm(sim.vx),) * 4, rel=0.002)
    run(sim, 4.0, hold_speed(VP, 10.0, 0.05))
    fl, fr, rl, rr = sim.wheel_rpm
    assert fl < fr and rl < rr  # left turn: the left wheels are inner
    k = VP.wheel_rpm(1.0)
    assert rr - rl == pytest.approx(sim.yaw_rate * VP.track_m * k, rel=0.02)


# ------------------------------------------------------------------------------------- braking
def test_full_brake_from_20mps_decelerates_at_friction_limit_and_holds() -> None:
    sim = VehicleSim(VP, 0.0, 0.0, 0.0)
    run(sim, 10.0, hold_speed(VP, 20.0, 0.0))
    v0 = sim.vx
    assert v0 == pytest.approx(20.0, abs=0.1)
    snaps = run(sim, 4.0, lambda s: (0.0, 0.0, 1.0, False), record=True)
    for s in snaps[40:]:  # after the hydraulic lag
        if s.vx < 1.0:
            break
        # friction limit of both axles with downforce, plus the resistances; with brake_front_fraction 0.6
        # the rear axle locks first and the front stays a little below its limit
        limit = VP.tyre.mu * (G + VP.downforce_n(s.vx) / VP.mass_kg) + resist_n(VP, s.vx) / VP.mass_kg
        assert 0.9 * limit < -s.ax <= limit * 1.001
        assert -s.ax > VP.tyre.mu * G
    # rear wheels nearly locked under full pressure
    locked = snaps[60]
    assert max(locked.wheel_rpm[2:]) < 0.2 * VP.wheel_rpm(locked.vx)
    stopped = [s for s in snaps if s.vx == 0.0]
    assert stopped, "the car did not stop"
    first = stopped[0]
    assert first.t_s - snaps[0].t_s < 1.6
    after = [s for s in snaps if s.t_s >= first.t_s]
    assert all(s.vx == 0.0 and s.vy == 0.0 and s.x == first.x for s in after)
    assert all(s.vx >= 0.0 for s in snaps)
    assert all(b.x >= a.x for a, b in zip(snaps, snaps[1:], strict=False))


def test_standstill_hold_without_creep_or_reversing() -> None:
    sim = VehicleSim(VP, 3.0, 4.0, 1.0)
    run(sim, 2.0, lambda s: (0.3, 200.0, 1.0, False))  # brake stronger than the torque
    assert (sim.x, sim.y, sim.vx, sim.speed, sim.distance_m) == (3.0, 4.0, 0.0, 0.0, 0.0)
    run(sim, 2.0, lambda s: (0.0, 0.0, 0.0, False))  # no command: rolling resistance holds it
    assert (sim.x, sim.y, sim.speed) == (3.0, 4.0, 0.0)
    assert sim.wheel_rpm == (0.0, 0.0, 0.0, 0.0)
    run(sim, 1.0, lambda s: (0.0, 400.0, 0.0, False))
    assert sim.vx > 0.5 and sim.distance_m > 0.2


def test_ebs_decelerates_after_reaction_time_and_holds() -> None:
    sim = VehicleSim(VP, 0.0, 0.0, 0.0)
    run(sim, 8.0, hold_speed(VP, 15.0, 0.0))
    t_trigger = sim.t_s
    snaps = run(sim, 4.0, lambda s: (0.0, 1e9, 0.0, True), record=True)  # torque request must be ignored
    reaction = VP.ebs_reaction_s
    assert sim.torque_nm == 0.0
    for s in snaps:
        t = s.t_s - t_trigger
        if t < reaction - 1e-9:
            assert -s.ax < 2.0  # only drag and rolling resistance
        elif t > reaction + DT and s.vx > 0.0:
            assert -s.ax >= VP.ebs_decel_mps2
    stop = next(s for s in snaps if s.vx == 0.0)
    # mean deceleration from the trigger, reaction time included, and the stop is permanent
    assert 15.0 / (stop.t_s - t_trigger - reaction) >= VP.ebs_decel_mps2
    assert all(s.vx == 0.0 and s.x == stop.x for s in snaps if s.t_s >= stop.t_s)


# ----------------------------------------------------------------------------------- actuators
def test_steering_dead_time_rate_and_angle_limits() -> None:
    sim = VehicleSim(VP, 0.0, 0.0, 0.0)
    delay, rate = VP.steer_delay_s, VP.max_steer_rate_radps
    for _ in range(200):
        sim.step(DT, 1.0, 0.0, 0.0, False)  # beyond the angle limit
        t = sim.t_s
        expected = min(VP.max_steer_rad, max(0.0, rate * (t - delay)))
        assert sim.steer_rad == pytest.approx(expected, abs=1e-9), t
    assert sim.steer_rad == VP.max_steer_rad
    t_cmd = sim.t_s
    for _ in range(200):
        sim.step(DT, -0.1, 0.0, 0.0, False)
        expected = max(-0.1, min(VP.max_steer_rad, VP.max_steer_rad - rate * (sim.t_s - t_cmd - delay)))
        assert sim.steer_rad == pytest.approx(expected, abs=1e-9)
    assert sim.steer_rad == pytest.approx(-0.1)


def test_bad_commands_are_clamped_or_ignored() -> None:
    sim = VehicleSim(VP, 0.0, 0.0, 0.0)
    run(sim, 3.0, hold_speed(VP, 8.0, 0.1))
    for bad in (math.nan, math.inf, -math.inf, 1e308, -1e308, "x", None):
        run(sim, 0.2, lambda s, b=bad: (b, b, b, False))  # type: ignore[misc]
        snap = sim.state()
        assert all(
            math.isfinite(getattr(snap, f.name)) for f in dataclasses.fields(snap) if f.name != "wheel_rpm"
        )
        assert all(math.isfinite(w) for w in sim.wheel_rpm)
        assert abs(sim.steer_rad) <= VP.max_steer_rad
    rng = random.Random(1)
    worst_ay = 0.0
    for _ in range(3000):
        cmd = [rng.choice([rng.uniform(-1e6, 1e6), rng.uniform(-2.0, 2.0), math.nan]) for _ in range(3)]
        sim.step(DT, cmd[0], cmd[1], cmd[2], rng.random() < 0.01)
        s = sim.state()
        assert all(math.isfinite(v) for v in (s.x, s.y, s.yaw, s.vx, s.vy, s.yaw_rate, s.ax, s.ay))
        assert s.vx >= 0.0 and abs(s.steer_rad) <= VP.max_steer_rad and s.speed <= VP.max_speed_mps + 1.0
        worst_ay = max(worst_ay, abs(s.ay))
    assert worst_ay < 2.0 * VP.tyre.mu * (G + VP.downforce_n(VP.max_speed_mps) / VP.mass_kg)
    for dt in (0.0, -0.005, math.nan, math.inf):
        with pytest.raises(ValueError, match="dt must be"):
            sim.step(dt, 0.0, 0.0, 0.0, False)


def test_torque_and_brake_lags() -> None:
    sim = VehicleSim(VP, 0.0, 0.0, 0.0)
    run(sim, VP.torque_time_constant_s, lambda s: (0.0, 500.0, 0.0, False))
    assert sim.torque_nm == pytest.approx(500.0 * (1.0 - math.exp(-1.0)), rel=1e-6)
    run(sim, 1.0, lambda s: (0.0, 500.0, 0.0, False))
    run(sim, VP.brake_time_constant_s, lambda s: (0.0, 0.0, 0.5, False))
    assert sim.brake_force_n == pytest.approx(0.5 * VP.max_brake_force_n * (1.0 - math.exp(-1.0)), rel=1e-6)


# ------------------------------------------------------------------------------ pose and snapshot
def test_pose_snapshot_reset_and_footprint() -> None:
    sim = VehicleSim(VP, 1.0, 2.0, 4.0)
    assert sim.yaw == pytest.approx(4.0 - 2.0 * math.pi)
    off = VP.footprint_offset_m
    assert sim.footprint_center() == pytest.approx((1.0 + off * math.cos(4.0), 2.0 + off * math.sin(4.0)))
    run(sim, 2.0, hold_speed(VP, 5.0, 0.1))
    snap = sim.state()
    with pytest.raises(dataclasses.FrozenInstanceError):
        snap.x = 0.0  # type: ignore[misc]
    assert snap.speed == pytest.approx(sim.speed) and snap.distance_m > 3.0
    msg = snap.to_msg(12.5)
    assert (msg.stamp, msg.x, msg.vx, msg.steer_rad) == (12.5, snap.x, snap.vx, snap.steer_rad)
    v = sim.vx
    sim.set_pose(10.0, -3.0, 0.5)
    assert (sim.x, sim.y, sim.yaw, sim.vx) == (10.0, -3.0, 0.5, v)
    sim.reset()
    assert (sim.x, sim.y, sim.vx, sim.steer_rad, sim.distance_m, sim.t_s) == (1.0, 2.0, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        sim.set_pose(math.nan, 0.0, 0.0)


def test_euler_agrees_with_rk4_in_a_turn() -> None:
    a = VehicleSim(VP, 0.0, 0.0, 0.0)
    b = VehicleSim(VP, 0.0, 0.0, 0.0, integrator="euler")
    for sim in (a, b):
        run(sim, 5.0, hold_speed(VP, 10.0, 0.0))
        run(sim, 3.0, hold_speed(VP, 10.0, 0.08))
    assert b.yaw_rate == pytest.approx(a.yaw_rate, rel=0.02)
    assert math.hypot(b.x - a.x, b.y - a.y) < 0.5


# ------------------------------------------------------------------------------------- axle split inputs
def test_share_inputs_match_the_analytic_straight_line_traction_limits() -> None:
    """Rear-wheel drive (share 1) at the traction limit: ``m a = mu (F_zr0 + m a h / L) - c_rr m g``, so
    ``a = (mu F_zr0 - c_rr m g) / (m - mu m h / L)``; the load split ``F_zr / (F_zf + F_zr)`` uses the whole
    car's friction, ``a = (mu - c_rr) g``; the default 3-entry input is the fixed 50/50 split."""
    p = dynamics_constants(VP)
    m, mu, crr = VP.mass_kg, VP.tyre.mu, VP.rolling_resistance
    k = m * VP.cog_height_m / VP.wheelbase_m
    big = 10.0 * m * G
    v = 0.5  # below the blend: the kinematic model
    p0 = p._replace(kdrag=0.0, kaf=0.0, kar=0.0)  # no aerodynamics
    a_rwd = (mu * p.fzr0 - crr * m * G) / (m - mu * k)
    x = [0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, a_rwd]
    assert vehicle_dynamics(x, (0.0, big, 0.0, 1.0, 0.65), p0)[VX] == pytest.approx(a_rwd, rel=1e-9)
    a_car = (mu - crr) * G
    x[7] = a_car
    fzf, fzr, *_ = axle_longitudinal(0.5, a_car, big, 0.0, p0)
    share = fzr / (fzf + fzr)
    assert vehicle_dynamics(x, (0.0, big, 0.0, share, 0.65), p0)[VX] == pytest.approx(a_car, rel=1e-9)
    # 3 entries: the constants' split
    mid = (0.0, 0.6 * big / 10.0, 0.0)
    assert vehicle_dynamics(x, mid, p0)[VX] == vehicle_dynamics(x, (*mid, 0.5, 0.65), p0)[VX]
    assert vehicle_dynamics(x, mid, p0)[VX] != vehicle_dynamics(x, (*mid, 0.7, 0.65), p0)[VX]
    # braking: all on the front axle, the front's friction only
    x[7] = 0.0
    _, _, fxf, fxr, _ = axle_longitudinal(0.5, 0.0, 0.0, big, p0, None, 1.0)
    assert fxr == 0.0 and fxf == -big


def test_sim_launch_with_the_load_split_keeps_both_axles_within_their_friction() -> None:
    """Launch for 1 s at 95 % of the whole car's traction (less the rear motor's cap, 14.2 m/s^2): split by
    the rear load, neither axle asks for more than its friction (no wheel spin) and the car reaches ~13 m/s;
    the fixed 50/50 split asks the front for up to ~1.6 times its friction."""
    torque = 0.95 * 14.2 * VP.mass_kg * VP.tyre.radius_m
    p = dynamics_constants(VP)

    def launch(load: bool) -> tuple[float, float]:
        sim = VehicleSim(VP, 0.0, 0.0, 0.0)
        worst = 0.0
        for i in range(200):
            x = sim._x
            share = p.fzr0 + p.k_lt * x[7]
            share = share / (p.fzf0 + p.fzr0) if load else None
            sim.step(DT, 0.0, torque, 0.0, False, share)
            u = sim._u
            fzf, fzr, fxf, fxr, _ = axle_longitudinal(sim.vx, sim._x[7], u[1], u[2], p, u[3], u[4])
            if i > 20:
                worst = max(worst, fxf / (VP.tyre.mu * fzf), fxr / (VP.tyre.mu * fzr))
        return sim.vx, worst

    v_load, use_load = launch(True)
    _, use_fixed = launch(False)
    assert use_load < 1.0
    assert v_load == pytest.approx(0.95 * 14.2, abs=0.8)
    assert use_fixed > 1.4


def test_sim_share_inputs_are_clamped_and_bad_values_keep_the_default() -> None:
    ref = VehicleSim(VP, 0.0, 0.0, 0.0)
    bad = VehicleSim(VP, 0.0, 0.0, 0.0)
    for _ in range(100):
        ref.step(DT, 0.0, 600.0, 0.0, False)
        bad.step(DT, 0.0, 600.0, 0.0, False, math.nan, math.inf)
    assert bad.vx == ref.vx and bad.axle_torques_nm == ref.axle_torques_nm
    # a share beyond 1 is 1, and the rear motor's cap (half the car's torque) is never exceeded
    over = VehicleSim(VP, 0.0, 0.0, 0.0)
    for _ in range(100):
        over.step(DT, 0.0, VP.max_drive_torque_nm, 0.0, False, 7.0)
    front, rear = over.axle_torques_nm
    assert front == pytest.approx(0.0, abs=1e-9)
    assert rear == pytest.approx(VP.axle_drive_torque_max_nm, rel=1e-6)


def test_sim_brake_front_share_moves_force_without_adding_any() -> None:
    """A front share other than the hydraulic balance changes the pressures, not the total (as long as the
    pressures allow); a share the rear cannot reach at this brake is moved to the front."""
    sims = {}
    for share in (None, 0.8, 0.4):
        sim = VehicleSim(VP, 0.0, 0.0, 0.0)
        sim.step(DT, 0.0, 0.0, 0.5, False, None, share)
        for _ in range(50):
            sim.step(DT, 0.0, 0.0, 0.5, False, None, share)
        sims[share] = sim
    f0 = sims[None].brake_force_n
    assert sims[0.8].brake_force_n == pytest.approx(f0, rel=1e-9)
    assert sims[0.8].brake_front_share == pytest.approx(0.8)
    assert sims[None].brake_front_share == pytest.approx(VP.brake_front_fraction)
    # 0.4 of 0.5 on the front, 0.3 on the rear: the rear's full pressure gives 0.35: reachable
    assert sims[0.4].brake_front_share == pytest.approx(0.4) and sims[0.4].brake_force_n == pytest.approx(f0)
    full = VehicleSim(VP, 0.0, 0.0, 0.0)
    for _ in range(200):
        full.step(DT, 0.0, 0.0, 1.0, False, None, 0.2)
    # the rear is at full pressure: the rest goes to the front, the total stays full
    assert full.brake_force_n == pytest.approx(VP.max_brake_force_n, rel=1e-6)
    assert full.brake_front_share == pytest.approx(VP.brake_front_fraction, rel=1e-6)

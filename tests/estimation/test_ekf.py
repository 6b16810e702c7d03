"""Odometry EKF: analytic motions, the update against filterpy, gating, divergence and time handling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonomy.estimation.ekf import IBG, IR, IVX, IVY, IYAW, OdometryEkf, reference_update
from autonomy.estimation.params import EkfParams
from autonomy.estimation.simdrive import DriveSpec, oval_track, simulate_drive
from autonomy.estimation.tyres import AxleSlipModel
from autonomy.msgs import ConeDetections, Imu, SteeringAngle, WheelSpeeds
from autonomy.sim.params import ImuParams, SensorsParams, WheelParams
from autonomy.vehicle.params import VehicleParams

VEH = VehicleParams()
# noise-free sensors at the CoG for the analytic cases (sensor noise only sets the measurement variances)
SENS = SensorsParams(
    imu=ImuParams(lever_arm_m=(0.0, 0.0, 0.0), accel_noise_mps2=0.0, gyro_noise_radps=0.0),
    wheels=WheelParams(noise_rpm=0.0),
)
NOISY = SensorsParams(imu=ImuParams(lever_arm_m=(0.0, 0.0, 0.0)))
RPM = 60.0 / (2.0 * math.pi * VEH.tyre.radius_m)  # rpm per m/s


def wheels(
    t: float,
    vx: float,
    r: float = 0.0,
    steer: float = 0.0,
    slip: float = 0.0,
    vy: float | None = None,
    ax: float = 0.0,
    ay: float | None = None,
) -> WheelSpeeds:
    """Wheel rpm of the car moving at (vx, vy, r): each wheel's ground speed times its tyre's slip ratio at the
    accelerations (ax, ay) (a driven or braked tyre turns faster or slower than the ground; the tyre model
    that gives the ratio is checked against the simulator in test_tyres.py), times ``1 + slip`` on top."""
    ht, lf = VEH.track_m / 2.0, VEH.lf_m
    vy = VEH.lr_m * r if vy is None else vy
    ay = vx * r if ay is None else ay
    c, s = math.cos(steer), math.sin(steer)
    vl, vr, vf = vx - r * ht, vx + r * ht, vy + r * lf
    sf, sr = AxleSlipModel(VEH, 0.05, 0.95).slip_ratios(vx, ax, ay, 0.0, steer) if vx > 1.0 else (0.0, 0.0)
    v = np.array([(vl * c + vf * s) * (1 + sf), (vr * c + vf * s) * (1 + sf), vl * (1 + sr), vr * (1 + sr)])
    return WheelSpeeds(t, *(float(x) for x in v * (1.0 + slip) * RPM))


def feed_constant_accel(
    ekf: OdometryEkf, a: float, t_end: float, slip_from: float = 1e9, slip: float = 0.0
) -> None:
    """Straight line from rest: ax = a, perfect sensors (IMU at the CoG), 200 Hz."""
    for k in range(1, int(round(t_end / 0.005)) + 1):
        t = k * 0.005
        ekf.process(Imu(t, a, 0.0, 9.81, 0.0, 0.0, 0.0))
        ekf.process(wheels(t + 0.001, a * (t + 0.001), slip=slip if t >= slip_from else 0.0, ax=a))
        if k % 2 == 0:
            ekf.process(SteeringAngle(t + 0.002, 0.0))


def test_constant_acceleration_matches_analytic() -> None:
    ekf = OdometryEkf(EkfParams(), VEH, SENS, (1.0, 2.0, 0.5), t0=0.0)
    feed_constant_accel(ekf, 2.0, 5.0)
    st = ekf.state()
    s = 0.5 * 2.0 * st.stamp**2
    assert st.vx == pytest.approx(2.0 * st.stamp, abs=0.02)
    assert st.x == pytest.approx(1.0 + s * math.cos(0.5), abs=0.05)
    assert st.y == pytest.approx(2.0 + s * math.sin(0.5), abs=0.05)
    assert st.yaw == pytest.approx(0.5, abs=1e-3)
    assert st.ax == pytest.approx(2.0, abs=0.05)
    assert st.valid


def slip_for_force(u: float, b: float) -> float:
    """Slip angle of the magic formula at normalised force ``u`` (bisection on the forward formula)."""
    t = VEH.tyre
    lo, hi = 0.0, 0.2
    for _ in range(60):
        a = 0.5 * (lo + hi)
        ba = b * a
        if math.sin(t.C * math.atan(ba - t.E * (ba - math.atan(ba)))) < u:
            lo = a
        else:
            hi = a
    return 0.5 * (lo + hi)


def steady_circle(v: float, radius: float) -> tuple[float, float, float]:
    """(vy, r, steer) of the single-track car with the magic-formula tyres on a circle at speed v."""
    r = v / radius
    ay = v * r
    m, L, lf, lr = VEH.mass_kg, VEH.wheelbase_m, VEH.lf_m, VEH.lr_m
    down = VEH.downforce_n(v)
    fz_f = (m * 9.81 + down) * VEH.front_mass_fraction
    fz_r = (m * 9.81 + down) * (1.0 - VEH.front_mass_fraction)
    mu, b = VEH.tyre.mu, VEH.tyre.B
    a_f = slip_for_force(m * ay * lr / L / (mu * fz_f), b)
    a_r = slip_for_force(m * ay * lf / L / (mu * fz_r), b * VEH.tyre.rear_B_factor)
    vy = lr * r - v * math.tan(a_r)
    steer = a_f + math.atan((vy + lf * r) / v)
    return vy, r, steer


@pytest.mark.parametrize("v, radius", [(6.0, 15.0), (11.0, 10.0)])
def test_steady_circle_matches_analytic(v: float, radius: float) -> None:
    """Constant speed on a circle with the tyres' side slip (2.4 and 12.1 m/s^2): the single-track model
    with slip gives the lateral velocity (the kinematic bicycle would be 0.05 and 0.8 m/s off), the pose
    follows the circle."""
    vy, r, steer = steady_circle(v, radius)
    ekf = OdometryEkf(EkfParams(), VEH, SENS, (0.0, 0.0, 0.0), t0=0.0)
    ekf.x[IVX], ekf.x[IR], ekf.x[IVY] = v, r, vy
    for k in range(1, 1201):
        t = k * 0.005
        ekf.process(Imu(t, -r * vy, r * v, 9.81, 0.0, 0.0, r))
        ekf.process(wheels(t + 0.001, v, r, steer, vy=vy, ax=-r * vy))
        if k % 2 == 0:
            ekf.process(SteeringAngle(t + 0.002, steer))
    st = ekf.state()
    assert st.vy == pytest.approx(vy, abs=0.02)
    # the CoG moves on a circle of radius hypot(R, ...) with sideslip beta = atan(vy / vx)
    beta = math.atan2(vy, v)
    speed = math.hypot(v, vy)
    rc = speed / r
    yaw = r * st.stamp
    course = yaw + beta
    x_exp = rc * (math.sin(course) - math.sin(beta))
    y_exp = rc * (math.cos(beta) - math.cos(course))
    assert st.yaw == pytest.approx((yaw + math.pi) % (2 * math.pi) - math.pi, abs=0.01)
    assert math.hypot(st.x - x_exp, st.y - y_exp) < 0.1
    assert st.yaw_rate == pytest.approx(r, abs=0.005)


def test_update_equals_filterpy_reference() -> None:
    ekf = OdometryEkf(EkfParams(), VEH, SENS, (0.0, 0.0, 0.0), t0=0.0)
    rng = np.random.default_rng(3)
    A = rng.normal(size=(9, 9))
    ekf.P = A @ A.T * 0.01 + np.eye(9) * 1e-3
    ekf.x[:] = rng.normal(size=9) * 0.1
    ekf.x[IVX] = 5.0
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    h, H = ekf.wheel_model(ekf.x, 0.1)
    z = h + np.array([0.05, -0.03, 0.02, 0.01])
    R = ekf.wheel_covariance(5.0)
    ok = ekf._update(H.copy(), z - h, R, 1e9, joint=False)
    assert all(ok)
    x_ref, P_ref = reference_update(x0, P0, z, h, H, R)
    np.testing.assert_allclose(ekf.x, x_ref, atol=1e-10)
    np.testing.assert_allclose(ekf.P, P_ref, atol=1e-10)


def test_covariance_jacobian_matches_numeric() -> None:
    """F of the covariance propagation equals the numerical Jacobian of the RK4 state step."""
    ekf = OdometryEkf(EkfParams(), VEH, SensorsParams(), (1.0, -2.0, 0.7), t0=0.0)
    ekf.x[3:] = [7.0, 0.3, 0.4, 0.001, 0.05, -0.03]
    ekf._ax_mps2, ekf._ay_mps2, ekf._yaw_accel_radps2 = 1.5, 2.8, 0.5
    dt = 0.004
    x0 = ekf.x.copy()

    def step(x: np.ndarray) -> np.ndarray:
        ekf.x = x.copy()
        ekf._cov_dt = -1e9  # keep the covariance out of it
        ekf._integrate(dt)
        return ekf.x.copy()

    J = np.zeros((9, 9))
    for j in range(9):
        e = np.zeros(9)
        e[j] = 1e-6
        J[:, j] = (step(x0 + e) - step(x0 - e)) / 2e-6
    ekf.x = x0.copy()
    F = ekf.transition_jacobian(dt)
    # F is the Jacobian of the continuous model to second order in dt; the input-driven change of the
    # velocities within the step (third order) is left out
    np.testing.assert_allclose(F, J, atol=1e-4)
    np.testing.assert_allclose(np.diag(F), np.diag(J), atol=1e-6)
    # the covariance propagation uses the motion rows; the dead-reckoned pose carries no covariance
    P0 = np.zeros((9, 9))
    P0[3:, 3:] = np.eye(6) * 0.01
    ekf.P = P0.copy()
    ekf._cov_dt = dt
    ekf._propagate_cov()
    np.testing.assert_allclose(ekf.P[:3], 0.0)
    np.testing.assert_allclose(
        ekf.P[3:, 3:], F[3:, 3:] @ P0[3:, 3:] @ F[3:, 3:].T + ekf._Q[3:, 3:] * dt, atol=1e-15
    )


def test_standstill_estimates_biases() -> None:
    """At rest the zero-velocity update makes the gyro and accelerometer biases observable."""
    ekf = OdometryEkf(EkfParams(), VEH, SensorsParams(), (0.0, 0.0, 0.0), t0=0.0)
    rng = np.random.default_rng(1)
    for k in range(1, 801):
        t = k * 0.005
        ekf.process(
            Imu(
                t,
                0.03 + rng.normal(0, 0.05),
                -0.02 + rng.normal(0, 0.05),
                9.81,
                0,
                0,
                0.004 + rng.normal(0, 0.002),
            )
        )
        ekf.process(WheelSpeeds(t + 0.001, 0.0, 0.0, 0.0, 0.0))
    assert ekf.x[IBG] == pytest.approx(0.004, abs=3e-4)
    assert ekf.x[7] == pytest.approx(0.03, abs=0.01)
    assert ekf.x[8] == pytest.approx(-0.02, abs=0.01)
    assert abs(ekf.x[IVX]) < 0.01 and ekf.stats.zupt > 700


def test_wheel_spin_is_gated_out() -> None:
    """All four wheels spinning 30 % fast for 0.4 s: the gate drops them, the velocity follows the IMU."""
    ekf = OdometryEkf(EkfParams(), VEH, SENS, (0.0, 0.0, 0.0), t0=0.0)
    feed_constant_accel(ekf, 3.0, 3.0, slip_from=2.5, slip=0.3)
    assert ekf.stats.wheel_rejected >= 300
    assert ekf.x[IVX] == pytest.approx(3.0 * ekf.t, abs=0.1)
    assert ekf.valid


def test_backwards_stamp_is_rejected() -> None:
    ekf = OdometryEkf(EkfParams(), VEH, SENS, (0.0, 0.0, 0.0), t0=0.0)
    feed_constant_accel(ekf, 1.0, 1.0)
    x = ekf.x.copy()
    t = ekf.t
    assert not ekf.process(WheelSpeeds(0.5, 1000.0, 1000.0, 1000.0, 1000.0))
    assert not ekf.process(Imu(0.2, 50.0, 0.0, 9.81, 0, 0, 3.0))
    assert ekf.t == t and np.array_equal(ekf.x, x)
    assert ekf.stats.wheels.backwards == 1 and ekf.stats.imu.backwards == 1


def test_frozen_imu_and_wheels_make_the_state_invalid() -> None:
    ekf = OdometryEkf(EkfParams(), VEH, NOISY, (0.0, 0.0, 0.0), t0=0.0)
    rng = np.random.default_rng(0)
    for k in range(1, 201):
        t = k * 0.005
        n = rng.normal(0.0, 0.01, 3)
        ekf.process(Imu(t, 1.0 + n[0], n[1], 9.81, 0.0, 0.0, n[2] * 0.1))
        ekf.process(WheelSpeeds(t + 0.001, *(float(v) for v in (t * RPM + rng.normal(0, 0.5, 4)))))
    assert ekf.valid
    for k in range(1, 41):
        t = 1.0 + k * 0.005
        ekf.process(Imu(t, 1.0, 0.0, 9.81, 0.0, 0.0, 0.0))
        ekf.process(WheelSpeeds(t + 0.001, 40.0, 40.0, 40.0, 40.0))
    assert "imu_frozen" in ekf.faults and "wheels_frozen" in ekf.faults
    assert not ekf.state().valid


def test_non_finite_input_never_reaches_the_state() -> None:
    ekf = OdometryEkf(EkfParams(), VEH, SENS, (0.0, 0.0, 0.0), t0=0.0)
    feed_constant_accel(ekf, 1.0, 1.0)
    assert not ekf.process(Imu(1.001, math.nan, 0.0, 9.81, 0, 0, 0))
    assert not ekf.process(WheelSpeeds(1.002, math.inf, 0.0, 0.0, 0.0))
    assert not ekf.process(SteeringAngle(1.003, math.nan))
    assert np.isfinite(ekf.x).all() and np.isfinite(ekf.P).all()
    ekf.P[IVX, IVX] = math.nan  # a corrupted covariance is caught and the last good state restored
    for k in range(1, 30):
        ekf.process(Imu(1.003 + k * 0.005, 1.0, 0.0, 9.81, 0, 0, 0))
    assert np.isfinite(ekf.x).all() and np.isfinite(ekf.P).all()
    assert ekf.stats.resets == 1 and "recovering" in ekf.faults


def test_persistent_gating_is_reported_then_recovers() -> None:
    """Wheels read 0.6 m/s below the IMU-propagated speed for longer than the timeout."""
    ekf = OdometryEkf(EkfParams(reject_timeout_s=0.3), VEH, SENS, (0.0, 0.0, 0.0), t0=0.0)
    feed_constant_accel(ekf, 2.0, 2.0)
    v = ekf.x[IVX]
    seen_invalid = False
    for k in range(1, 201):
        t = 2.0 + k * 0.005
        ekf.process(Imu(t, 0.0, 0.0, 9.81, 0, 0, 0))
        ekf.process(wheels(t + 0.001, v - 1.5))
        seen_invalid |= not ekf.valid
    assert seen_invalid and ekf.stats.resets >= 1
    assert ekf.x[IVX] == pytest.approx(v - 1.5, abs=0.1)  # after the reset the wheels are believed again


def test_dead_reckoning_drift_over_a_lap() -> None:
    drive = simulate_drive(oval_track(), spec=DriveSpec(laps=1, speed_mps=6.0, seed=2))
    ekf = OdometryEkf(EkfParams(), VEH, SensorsParams(), drive.initial_pose, t0=0.0)
    sensors = sorted(
        (m for _, m in drive.messages if not isinstance(m, ConeDetections)), key=lambda m: m.stamp
    )
    for m in sensors:
        ekf.process(m)
    st = ekf.state()
    tx, ty, tyaw = drive.truth.pose_at(st.stamp)
    assert math.hypot(st.x - tx, st.y - ty) < 0.01 * drive.lap_length_m
    assert abs((st.yaw - tyaw + math.pi) % (2 * math.pi) - math.pi) < 0.03
    assert ekf.x[IBG] == pytest.approx(drive.gyro_bias, abs=5e-4)
    assert ekf.stats.wheel_rejected < 0.01 * 4 * ekf.stats.wheels.received
    assert st.valid and abs(st.vy) < 1.0 and math.isfinite(ekf.x[IYAW]) and math.isfinite(ekf.x[IVY])

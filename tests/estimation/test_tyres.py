"""Axle slip angles from the IMU against the simulator's tyres, and the EKF's lateral velocity near the limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonomy.estimation.ekf import OdometryEkf
from autonomy.estimation.params import EkfParams
from autonomy.estimation.simdrive import limit_drive
from autonomy.estimation.tyres import AxleSlipModel, inverse_magic_formula
from autonomy.sim.dynamics import VehicleSim
from autonomy.sim.params import SensorsParams
from autonomy.vehicle.params import VehicleParams

VP = VehicleParams()


def mf(alpha: float, b: float, c: float, e: float) -> float:
    ba = b * alpha
    return math.sin(c * math.atan(ba - e * (ba - math.atan(ba))))


@pytest.mark.parametrize("u", [0.0, 0.1, 0.5, 0.9, 0.99])
def test_inverse_magic_formula_round_trip_and_slope(u: float) -> None:
    t = VP.tyre
    alpha, dadu = inverse_magic_formula(u, t.B, t.C, t.E)
    assert mf(alpha, t.B, t.C, t.E) == pytest.approx(u, abs=1e-9)
    assert 0.0 <= alpha < 0.2  # the rising side (peak at 0.2 rad)
    h = 1e-6
    numeric = (mf(alpha + h, t.B, t.C, t.E) - mf(alpha - h, t.B, t.C, t.E)) / (2 * h)
    assert dadu == pytest.approx(1.0 / numeric, rel=1e-4)


def true_slip(car: VehicleSim) -> tuple[float, float]:
    vx, vy, r = car.vx, car.vy, car.yaw_rate
    return car.steer_rad - math.atan((vy + VP.lf_m * r) / vx), -math.atan((vy - VP.lr_m * r) / vx)


@pytest.mark.parametrize(
    "steer, torque, brake",
    [(0.05, 150.0, 0.0), (0.1, 200.0, 0.0), (0.15, 250.0, 0.0), (0.1, 600.0, 0.0), (0.12, 0.0, 0.2)],
)
def test_slip_angles_match_the_simulators_tyres(steer: float, torque: float, brake: float) -> None:
    """Constant steering with drive or brake force from 12 m/s: the slip angles the IMU implies are those of the
    simulated car (its magic formula, friction circle, downforce and load transfer), within their std."""
    car = VehicleSim(VP, 0.0, 0.0, 0.0)
    model = AxleSlipModel(VP, force_std_ratio=0.05, max_utilisation=0.95)
    dt, r_prev, checked = 0.005, 0.0, 0
    while car.vx < 12.0:
        car.step(dt, 0.0, 1000.0, 0.0, False)
        model.update_load_transfer(car.ax, dt)
    for k in range(400):
        car.step(dt, steer, torque, brake, False)
        model.update_load_transfer(car.ax, dt)
        r_dot, r_prev = (car.yaw_rate - r_prev) / dt, car.yaw_rate
        if k < 100 or k % 20 or car.vx < 4.0:
            continue
        front, rear = model.slip_angles(car.vx, car.ax, car.ay, r_dot, car.steer_rad)
        a_f, a_r = true_slip(car)
        for est, true in ((front, a_f), (rear, a_r)):
            if est is None:
                assert abs(mf(abs(true), VP.tyre.B, VP.tyre.C, VP.tyre.E)) > 0.85  # only near the limit
                continue
            assert est.angle_rad == pytest.approx(true, abs=max(0.002, est.std_rad))
            checked += 1
    assert checked >= 10


def test_lateral_velocity_near_the_limit_on_the_simulators_dynamics() -> None:
    """The simulator's car and sensor models: 2 s at staging, a full-torque launch (the front wheels spin),
    then a slow steering sine at 12 m/s up to 13 m/s^2 (85 % of the grip). The kinematic bicycle's lateral
    velocity (l_r r) is off by almost 1 m/s; the EKF with tyre slip stays within 0.02 m/s, the spinning wheels
    are gated out, and the dead reckoning stays within 0.3 m over 120 m."""
    sp = SensorsParams()
    ekf = OdometryEkf(EkfParams(), VP, sp, (0.0, 0.0, 0.0), t0=0.0)
    vy_err, kin_err, vx_err = [], [], []
    max_ay = 0.0
    for t, car, messages in limit_drive(VP, sp):
        for msg in messages:
            ekf.process(msg)
        vx_err.append(ekf.x[3] - car.vx)
        if t > 4.5 and abs(car.ay) > 8.0:
            max_ay = max(max_ay, abs(car.ay))
            vy_err.append(ekf.x[4] - car.vy)
            kin_err.append(VP.lr_m * car.yaw_rate - car.vy)
    st = ekf.state()
    assert len(vy_err) > 200 and max_ay > 13.0
    assert float(np.max(np.abs(kin_err))) > 0.9
    assert float(np.sqrt(np.mean(np.square(vy_err)))) < 0.02
    assert float(np.max(np.abs(vx_err))) < 0.3 and ekf.stats.wheel_rejected > 100
    assert math.hypot(st.x - car.x, st.y - car.y) < 0.3 and car.distance_m > 110.0
    assert st.valid


def test_slip_ratios_follow_the_commanded_axle_split() -> None:
    """Driving at 6 m/s^2 on a straight: the slip ratio of each axle is its share of the force over its load
    (inverse longitudinal magic formula); the split the controller commands moves it, NaN keeps the car's."""
    model = AxleSlipModel(VP, 0.1, 0.95)
    for _ in range(200):
        model.update_load_transfer(6.0, 0.005)
    fixed = model.slip_ratios(10.0, 6.0, 0.0, 0.0, 0.0)
    model.set_split(0.8, None)
    rear_heavy = model.slip_ratios(10.0, 6.0, 0.0, 0.0, 0.0)
    assert rear_heavy[1] > fixed[1] and rear_heavy[0] < fixed[0]
    # the analytic slip of the rear: F_xr / (mu F_zr) = sin(Cx atan(Bx s))
    m, t = VP.mass_kg, VP.tyre
    v2 = 100.0
    resist = 0.5 * VP.air_density_kgpm3 * VP.cda_m2 * v2 + VP.rolling_resistance * (m * 9.81 + VP.downforce_n(10.0))
    fx = m * 6.0 + resist
    fzr = m * 9.81 * (1 - VP.front_mass_fraction) + VP.downforce_n(10.0) * (1 - VP.front_mass_fraction)
    fzr += model.k_lt * model.ax_lt_mps2
    use = 0.8 * fx / (t.mu * fzr)
    assert rear_heavy[1] == pytest.approx(math.tan(math.asin(use) / t.Cx) / t.Bx, rel=1e-9)
    model.set_split(math.nan, math.inf)
    assert model.slip_ratios(10.0, 6.0, 0.0, 0.0, 0.0) == fixed
    # braking: the front share of the brake force
    model.set_split(None, 0.9)
    f_b, r_b = model.slip_ratios(10.0, -6.0, 0.0, 0.0, 0.0)
    model.set_split(None, None)
    f0, r0 = model.slip_ratios(10.0, -6.0, 0.0, 0.0, 0.0)
    assert f_b < f0 < 0.0 and r0 < r_b <= 0.0

"""Speed profile under the friction circle, power limit and drag; the QSS limit lap time against analytic answers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from autonomy.planning import qss_lap_time
from autonomy.planning.params import RacelineParams
from autonomy.planning.speed_profile import G, SpeedLimits, downforce_per_v2, lap_time_s, speed_profile
from autonomy.vehicle.params import VehicleParams

VP = VehicleParams()
MARGIN = RacelineParams().margin_m


def v_circle(vp: VehicleParams, radius_m: float) -> float:
    """Steady speed on a circle at full grip with downforce: m v^2 / R = mu (m g + 0.5 rho ClA v^2)."""
    m, mu = vp.mass_kg, vp.tyre.mu
    den = m / radius_m - 0.5 * mu * vp.air_density_kgpm3 * vp.cla_m2
    return min(math.sqrt(mu * m * G / den), vp.max_speed_mps)


def ring(radius_m: float, half_width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Counter-clockwise ring: the left boundary is the inner circle."""
    th = np.linspace(0.0, 2 * np.pi, int(2 * np.pi * radius_m / 0.5), endpoint=False)
    c, s = np.cos(th), np.sin(th)
    r_in, r_out = radius_m - half_width_m, radius_m + half_width_m
    return np.column_stack([r_in * c, r_in * s]), np.column_stack([r_out * c, r_out * s])


def segment_forces(s: np.ndarray, kappa: np.ndarray, v: np.ndarray, lim: SpeedLimits):
    """Per segment (at its start speed): longitudinal tyre force, lateral force, grip and drive power."""
    ds = np.diff(s)
    v0, v1 = v[:-1], v[1:]
    a = (v1**2 - v0**2) / (2 * ds)
    resist = np.array([lim.resistance_n(x) for x in v0])
    fx = lim.mass_kg * a + resist  # what the tyres must push (+) or brake (-)
    fy = lim.mass_kg * v0**2 * np.abs(kappa[:-1])
    grip = np.array([lim.grip_n(x) for x in v0])
    return fx, fy, grip, fx * v0


@pytest.mark.parametrize("radius_m", [5.0, 9.125, 20.0, 50.0])
def test_qss_circle_matches_analytic(radius_m: float):
    """Corridor as wide as the car plus margins: the raceline is the circle; time = 2 pi R / v_max(R)."""
    half = VP.width_m / 2 + MARGIN
    t = qss_lap_time(ring(radius_m, half), VP)
    assert t == pytest.approx(2 * math.pi * radius_m / v_circle(VP, radius_m), rel=5e-3)


def test_qss_circle_without_drag_is_exact():
    vp = VP.model_copy(update={"cda_m2": 0.0, "rolling_resistance": 0.0})
    half = vp.width_m / 2 + MARGIN
    t = qss_lap_time(ring(15.0, half), vp)
    assert t == pytest.approx(2 * math.pi * 15.0 / v_circle(vp, 15.0), rel=2e-3)


def test_qss_wide_ring_drives_the_outer_edge():
    """On a wide ring the minimum-curvature line is the outermost circle the margins allow."""
    half = VP.width_m / 2 + MARGIN
    t = qss_lap_time(ring(15.0, half + 2.0), VP)
    r = 15.0 + 2.0
    assert t == pytest.approx(2 * math.pi * r / v_circle(VP, r), rel=5e-3)


def test_friction_circle_power_and_top_speed_hold():
    rng = np.random.default_rng(1)
    s = np.arange(0.0, 400.0, 0.5)
    kappa = np.convolve(rng.normal(0.0, 0.08, len(s)), np.ones(40) / 40, mode="same")
    kappa[(s > 150) & (s < 260)] = 0.0  # a long straight: power and top speed matter
    lim = SpeedLimits.from_vehicle(VP, axle_limits=True)
    v = speed_profile(s, kappa, lim, v_start=0.0, v_end=0.0)
    assert v[0] == 0.0 and v[-1] == 0.0
    fx, fy, grip, power = segment_forces(s, kappa, v, lim)
    assert np.all(np.hypot(fx, fy) <= grip * (1 + 1e-6) + 1e-6)
    assert np.all(power <= lim.power_w * (1 + 1e-6))
    assert np.all(fx <= lim.drive_force_n + 1e-6)
    load = grip / lim.mu
    assert np.all(fx <= lim.drive_traction * load * (1 + 1e-6))
    assert np.all(
        -fx <= lim.brake_traction * load * (1 + 1e-6) + np.array([lim.resistance_n(x) for x in v[:-1]])
    )
    assert np.all(v <= lim.v_max_mps + 1e-9)
    assert np.all(v <= lim.lateral_limit(kappa) + 1e-9)
    # the limits are reached, not just respected: full power on the straight, the circle in the bends
    assert np.max(power) > 0.99 * lim.power_w
    assert np.max(np.hypot(fx, fy) / grip) > 0.99


def test_budgets_hold():
    s = np.arange(0.0, 100.0, 0.5)
    kappa = np.where((s > 40) & (s < 60), 0.1, 0.0)
    lim = SpeedLimits.from_vehicle(
        VP, v_max_mps=12.0, a_lat_max_mps2=6.0, a_brake_max_mps2=5.0, a_accel_max_mps2=4.0
    )
    v = speed_profile(s, kappa, lim, v_start=2.0, v_end=0.0)
    a = (v[1:] ** 2 - v[:-1] ** 2) / (2 * np.diff(s))
    assert a.max() <= 4.0 + 1e-6
    assert a.min() >= -5.0 - 1e-6
    assert np.all(v**2 * np.abs(kappa) <= 6.0 + 1e-6)
    assert v.max() == pytest.approx(12.0)
    assert v[0] == pytest.approx(2.0)


@pytest.mark.parametrize("share", [0.5, 1.0])
def test_lateral_budget_grows_with_the_downforce_share(share: float):
    """With ``a_lat_per_v2`` the lateral budget is a share of the grip that grows with the downforce: at the budget
    speed of each curvature the lateral acceleration is ``a_lat (1 + share F_down(v) / m g)``; without, it is
    ``a_lat`` (the downforce grows the grip, not the budget)."""
    kappa = np.array([0.02, 0.05, 0.1, 0.2])
    c = share * downforce_per_v2(VP)
    assert c * VP.mass_kg * G * 15.0**2 == pytest.approx(share * VP.downforce_n(15.0))
    plain = SpeedLimits.from_vehicle(VP, grip_scale=0.9, a_lat_max_mps2=8.0)
    grown = SpeedLimits.from_vehicle(VP, grip_scale=0.9, a_lat_max_mps2=8.0, a_lat_per_v2=c)
    v0, v1 = plain.lateral_limit(kappa), grown.lateral_limit(kappa)
    assert np.allclose(v0**2 * kappa, 8.0)
    a_lat = v1**2 * kappa
    assert np.allclose(
        a_lat, 8.0 * (1.0 + share * np.array([VP.downforce_n(v) for v in v1]) / (VP.mass_kg * G))
    )
    assert np.all(v1 > v0) and v1[0] / v0[0] > v1[-1] / v0[-1]  # the faster the turn, the more it gains
    # the tyres' friction still bounds it: 8 m/s^2 of 13.2 at standstill never passes the grown circle
    grip = 0.9 * VP.tyre.mu * (G + np.array([VP.downforce_n(v) for v in v1]) / VP.mass_kg)
    assert np.all(a_lat <= grip)


def test_straight_from_standstill_matches_power_limited_acceleration():
    """Grip-, power- and top-speed-limited acceleration: the time to 75 m from the profile vs. a fine integration."""
    vp = VP
    lim = SpeedLimits.from_vehicle(vp, axle_limits=True)
    s = np.arange(0.0, 75.01, 0.05)
    v = speed_profile(s, np.zeros(len(s)), lim, v_start=0.0)
    t_profile = lap_time_s(s, v)
    t, x, vel, dt = 0.0, 0.0, 0.0, 1e-4
    while x < 75.0:
        load = lim.grip_n(vel) / lim.mu
        fx = min(lim.grip_n(vel), lim.drive_force_n, lim.power_w / max(vel, 0.1), lim.drive_traction * load)
        vel = min(vel + (fx - lim.resistance_n(vel)) / vp.mass_kg * dt, lim.v_max_mps)
        x += vel * dt
        t += dt
    assert t_profile == pytest.approx(t, rel=0.01)


def test_closed_loop_profile_is_periodic():
    s = np.linspace(0.0, 200.0, 401)
    kappa = 0.08 * np.sin(2 * np.pi * s[:-1] / 100.0)
    lim = SpeedLimits.from_vehicle(VP)
    v = speed_profile(s, kappa, lim, closed=True)
    assert len(v) == 400
    fx, fy, grip, _ = segment_forces(s, np.append(kappa, kappa[0]), np.append(v, v[0]), lim)
    assert np.all(np.hypot(fx, fy) <= grip * (1 + 1e-6) + 1e-6)
    # two identical halves: the same speeds
    assert np.allclose(v[:200], v[200:], atol=1e-6)


def test_axle_limits_follow_the_controllers_split() -> None:
    """With the split by load (the controller's default) the axle limit is the whole car's friction less the
    rear motor's cap: 14.2 m/s^2 at a launch, braking at mu g; the fixed 50/50 split: the front's 8.3 m/s^2."""
    from autonomy.planning.speed_profile import traction_limits

    m = VP.mass_kg
    drive_l, brake_l = traction_limits(VP, 0.0, 1.0, "load")
    drive_f, brake_f = traction_limits(VP, 0.0, 1.0, "fixed")
    k = VP.cog_height_m / VP.wheelbase_m
    mu = VP.tyre.mu
    cap = VP.axle_drive_torque_max_nm / VP.tyre.radius_m
    assert drive_l == pytest.approx((cap + mu * m * G * VP.front_mass_fraction) / (1.0 + mu * k), rel=1e-6)
    assert brake_l == pytest.approx(mu * m * G, rel=1e-9)
    assert drive_f / m == pytest.approx(mu * G * VP.front_mass_fraction / (0.5 + mu * k), rel=1e-9)
    assert drive_l / m == pytest.approx(14.2, abs=0.01) and drive_f / m == pytest.approx(8.34, abs=0.01)
    with pytest.raises(ValueError, match="split"):
        traction_limits(VP, 0.0, 1.0, "sometimes")
    # a 75 m launch planned with the load split is faster than with the fixed one, and at most the QSS
    s = np.arange(0.0, 75.25, 0.25)
    t = {
        sp: lap_time_s(
            s,
            speed_profile(
                s, np.zeros(len(s)), SpeedLimits.from_vehicle(VP, axle_limits=True, split=sp), v_start=0.0
            ),
        )
        for sp in ("load", "fixed")
    }
    t_qss = lap_time_s(s, speed_profile(s, np.zeros(len(s)), SpeedLimits.from_vehicle(VP), v_start=0.0))
    assert t_qss <= t["load"] < t["fixed"]
    assert t["load"] < 1.01 * t_qss


def test_acceleration_reference_counts_the_run_up_to_the_start_line():
    """The judge starts the clock when the car's front crosses the start line, the car having left the
    staging pose at rest: the reference lap is timed the same way."""
    from types import SimpleNamespace

    vp = VehicleParams()
    front = vp.footprint_offset_m + 0.5 * vp.length_m
    lim = SpeedLimits.from_vehicle(vp)

    def layout(run_up: float) -> SimpleNamespace:
        x0 = front + run_up
        return SimpleNamespace(
            kind="acceleration",
            start_xy=(0.0, 0.0),
            start_yaw=0.0,
            start_line=np.array([[x0, 1.5], [x0, -1.5]]),
            finish_line=np.array([[x0 + 75.0, 1.5], [x0 + 75.0, -1.5]]),
        )

    s = np.arange(0.0, 80.0 + 1e-9, 0.05)
    v = speed_profile(s, np.zeros(len(s)), lim, v_start=0.0)
    t = np.concatenate([[0.0], np.cumsum(2.0 * np.diff(s) / np.maximum(v[:-1] + v[1:], 1e-9))])
    for run_up in (0.0, 0.3, 2.0, 5.0):
        expect = float(np.interp(run_up + 75.0, s, t) - np.interp(run_up, s, t))
        assert qss_lap_time(layout(run_up), vp) == pytest.approx(expect, rel=1e-3)
    # without the staging pose: 75 m from standstill; a run-up only makes the timed part shorter
    bare = qss_lap_time(SimpleNamespace(kind="acceleration"), vp)
    assert bare == pytest.approx(qss_lap_time(layout(0.0), vp), rel=1e-3)
    assert qss_lap_time(layout(2.0), vp) < bare - 0.1


@pytest.mark.parametrize("split", ["fixed", "load"])
def test_combined_axle_limits_ask_no_axle_for_more_than_the_controller_gives(split: str) -> None:
    """A closed raceline planned with ``combined=True`` brakes into and drives out of each turn within the
    force the controller's per-axle caps allow at that speed and lateral acceleration (the whole-car circle
    alone asks the lightly loaded rear for more while braking into a turn), and it is slower than the circle."""
    from autonomy.control.grip import axle_force_limits
    from autonomy.planning.geometry import arc_length, discrete_curvature
    from autonomy.planning.raceline import min_curvature_raceline
    from autonomy.planning.speed_profile import axle_table
    from autonomy.sim.track import load_track

    tracks = Path(__file__).resolve().parents[3] / "shared" / "tracks"
    if not tracks.is_dir():
        pytest.skip("shared/tracks not found")
    tr = load_track(tracks / "pacsim" / "FSG21.yaml")
    line = min_curvature_raceline(np.asarray(tr.left), np.asarray(tr.right), VP, RacelineParams())
    s = arc_length(line.xy, closed=True)
    kappa = discrete_curvature(line.xy, closed=True)
    grip = 0.85
    kw = {"axle_limits": True, "split": split, "grip_scale": grip}
    v_comb = speed_profile(s, kappa, SpeedLimits.from_vehicle(VP, combined=True, **kw), closed=True)
    v_circ = speed_profile(s, kappa, SpeedLimits.from_vehicle(VP, **kw), closed=True)
    assert lap_time_s(s, v_circ) < lap_time_s(s, v_comb) < 1.1 * lap_time_s(s, v_circ)
    lim = SpeedLimits.from_vehicle(VP, combined=True, **kw)
    ss = s[: len(kappa) + 1]
    vv = np.append(v_comb, v_comb[0])
    fx, _, _, _ = segment_forces(ss, np.append(kappa, kappa[0]), vv, lim)
    worst = 0.0
    for i in range(len(kappa)):
        v0 = float(vv[i])
        drive, brake = axle_force_limits(VP, v0, v0 * v0 * abs(kappa[i]), grip, split)
        cap = drive if fx[i] >= 0.0 else brake
        worst = max(worst, abs(fx[i]) - cap)
    # within the table's interpolation (0.5 m/s x 0.25 m/s^2 grid) of the controller's own caps
    assert worst < 60.0
    tab = axle_table(VP, grip, split)
    assert axle_table(VP, grip, split) is tab  # cached per car, grip and split

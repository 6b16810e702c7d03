"""The speed profile's turn-exit hold: a turn's curvature lasts ``hold_m`` past its end."""

from __future__ import annotations

import numpy as np

from autonomy.planning.missions import _exit_hold


def test_curvature_is_held_for_the_window_after_a_turn():
    kappa = np.zeros(20)
    kappa[5:8] = -0.25  # a right turn, stations 0.5 m apart
    held = _exit_hold(kappa, 2.0, 0.5)
    assert np.all(held[:5] == 0.0)
    assert np.allclose(held[5:12], 0.25)  # the turn and 4 stations (2 m) after it
    assert np.all(held[12:] == 0.0)


def test_zero_window_is_the_absolute_curvature():
    kappa = np.array([0.1, -0.3, 0.0])
    assert np.allclose(_exit_hold(kappa, 0.0, 0.5), [0.1, 0.3, 0.0])


def test_an_s_bend_is_taken_no_faster_than_the_steering_sweeps_across():
    from autonomy.planning.missions import _steer_rate_curvature
    from autonomy.planning.params import PlanningParams
    from autonomy.planning.speed_profile import SpeedLimits, speed_profile
    from autonomy.vehicle.params import VehicleParams

    vp, pp = VehicleParams(), PlanningParams()
    s = np.arange(0.0, 40.0, 0.5)
    # left at 0.1 1/m, then across to the right within 2 m (0.1 1/m^2), then right
    kappa = np.interp(s, [0.0, 19.0, 21.0, 40.0], [0.1, 0.1, -0.1, -0.1])
    k_rate = _steer_rate_curvature(kappa, s, vp, 0.5, pp.lateral_accel_mps2)
    assert np.all(k_rate[(s < 18.5) | (s > 21.5)] < 1e-9)  # steady turns: no limit
    v_bound = 0.5 * vp.max_steer_rate_radps / vp.wheelbase_m / 0.1  # v |dkappa/ds| <= share rate / L
    mid = (s > 19.2) & (s < 20.8)
    assert np.allclose(np.sqrt(pp.lateral_accel_mps2 / k_rate[mid]), v_bound, rtol=0.01)
    limits = SpeedLimits.from_vehicle(vp, a_lat_max_mps2=pp.lateral_accel_mps2, v_max_mps=15.0)
    v_plain = speed_profile(s, np.abs(kappa), limits, v_start=8.0)
    v = speed_profile(s, np.maximum(np.abs(kappa), k_rate), limits, v_start=8.0)
    assert v_plain[mid].min() > v_bound + 1.0  # the grip alone allows more there
    assert np.all(v[mid] <= v_bound + 1e-6) and v[mid].max() > v_bound - 0.05


def test_the_steering_rate_bound_holds_with_a_budget_grown_by_the_downforce():
    """With the lateral budget grown by the downforce (``planning.speed.downforce_share``) the curvature the
    steering rate bound is expressed in still gives the speed ``share * rate / (wheelbase |dkappa/ds|)``."""
    from autonomy.planning.missions import _steer_rate_curvature
    from autonomy.planning.params import PlanningParams
    from autonomy.planning.speed_profile import SpeedLimits, downforce_per_v2, speed_profile
    from autonomy.vehicle.params import VehicleParams

    vp, pp = VehicleParams(), PlanningParams()
    c = downforce_per_v2(vp)
    s = np.arange(0.0, 40.0, 0.5)
    kappa = np.interp(s, [0.0, 19.0, 21.0, 40.0], [0.1, 0.1, -0.1, -0.1])
    k_rate = _steer_rate_curvature(kappa, s, vp, 0.5, pp.lateral_accel_mps2, c)
    v_bound = 0.5 * vp.max_steer_rate_radps / vp.wheelbase_m / 0.1
    limits = SpeedLimits.from_vehicle(
        vp, a_lat_max_mps2=pp.lateral_accel_mps2, v_max_mps=20.0, a_lat_per_v2=c
    )
    mid = (s > 19.2) & (s < 20.8)
    assert np.allclose(limits.lateral_limit(k_rate[mid]), v_bound, rtol=0.01)
    # steady turns: the rate bound adds nothing (its curvature is where the grown budget has no limit)
    steady = (s < 18.5) | (s > 21.5)
    assert np.all(
        np.isinf(limits.lateral_limit(k_rate[steady])) | (limits.lateral_limit(k_rate[steady]) >= 20.0)
    )
    v = speed_profile(s, np.maximum(np.abs(kappa), k_rate), limits, v_start=8.0)
    assert np.all(v[mid] <= v_bound + 1e-6)

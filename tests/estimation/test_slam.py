"""Cone SLAM: geometry helpers, lap counting, map files, and simulated drives against ground truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from autonomy.estimation.params import SlamParams
from autonomy.estimation.simdrive import (
    DriveSpec,
    from_track,
    load_pacsim_track,
    map_metrics,
    oval_track,
    run_estimator,
    simulate_drive,
    straight_track,
)
from autonomy.estimation.slam import ConeSlam, LapCounter, between, compose, inverse, load_map, save_map
from autonomy.msgs import ConeDetections, ConeMap

TRACKS = Path(__file__).resolve().parents[3] / "shared" / "tracks"


def test_se2_helpers() -> None:
    a, b = (1.0, 2.0, 0.3), (-0.5, 0.7, 2.9)
    ab = compose(a, b)
    np.testing.assert_allclose(between(a, ab), b, atol=1e-12)
    np.testing.assert_allclose(compose(a, inverse(a)), (0.0, 0.0, 0.0), atol=1e-12)
    assert -math.pi <= ab[2] < math.pi


def test_lap_counter_counts_forward_gate_crossings_only() -> None:
    lc = LapCounter((0.0, -10.0, 0.0), half_width_m=4.0, min_distance_m=30.0)
    th = np.linspace(-math.pi / 2, -math.pi / 2 + 2 * math.pi * 3.25, 3000)
    counted = [lc.update(10.0 * math.cos(t), 10.0 * math.sin(t)) for t in th]
    assert lc.laps == 3 and sum(counted) == 3
    assert lc.travelled_m == pytest.approx(2 * math.pi * 10.0 * 3.25, rel=1e-3)
    back = LapCounter((0.0, 0.0, 0.0), 4.0, 1.0)
    for x in np.linspace(5.0, -5.0, 50):  # crossing backwards does not count
        back.update(float(x), 0.0)
    assert back.laps == 0


def test_map_file_round_trip_and_errors(tmp_path: Path) -> None:
    m = ConeMap(
        1.0,
        np.array([[1.0, 2.0], [3.0, 4.0]]),
        np.array([1, 2], np.int8),
        np.array([5, 9], np.int32),
        np.tile(np.eye(2) * 0.01, (2, 1, 1)),
        closed=True,
        laps=1,
    )
    save_map(tmp_path / "map.json", m)
    back = load_map(tmp_path / "map.json")
    np.testing.assert_allclose(back.xy, m.xy)
    np.testing.assert_array_equal(back.colors, m.colors)
    np.testing.assert_array_equal(back.ids, m.ids)
    np.testing.assert_allclose(back.cov, m.cov)
    assert back.closed
    (tmp_path / "bad.json").write_text('{"xy": [[1, 2]], "colors": [1, 2]}')
    with pytest.raises(ValueError, match="different lengths"):
        load_map(tmp_path / "bad.json")
    (tmp_path / "nan.json").write_text('{"xy": [[NaN, 2]]}')
    with pytest.raises(ValueError, match="non-finite"):
        load_map(tmp_path / "nan.json")
    with pytest.raises(ValueError, match="cannot read"):
        load_map(tmp_path / "missing.json")


def _lap_end_time(drive, laps: int) -> float:  # type: ignore[no-untyped-def]
    return float(drive.truth.t[np.searchsorted(drive.truth.s, laps * drive.lap_length_m)])


@pytest.mark.slow
def test_two_laps_of_a_small_track_map_closes_and_localises() -> None:
    drive = simulate_drive(oval_track(), spec=DriveSpec(laps=2, speed_mps=6.0, seed=0))
    res = run_estimator(drive)
    slam = res.estimator.slam
    assert slam.closed and slam.mode == "localisation"
    assert slam.stats.frozen_t is not None and slam.stats.frozen_t < _lap_end_time(drive, 1) + 6.0
    m = map_metrics(res.map_final.xy, res.map_final.colors, drive.cones_xy, drive.colors)
    assert m.coverage == 1.0 and m.duplicates == 0 and m.false == 0
    assert m.rmse_m < 0.10 and m.color_accuracy == 1.0
    assert res.pose_rmse() < 0.15
    assert res.laps[-1] == 2
    assert res.valid.mean() > 0.99
    assert res.map_final.closed


@pytest.mark.slow
def test_false_cones_frozen_sensor_and_time_jump_do_not_corrupt_the_map() -> None:
    spec = DriveSpec(
        laps=2,
        speed_mps=6.0,
        seed=4,
        false_rate=1.0,
        false_burst=((8.0, 10.0, 40),),
        frozen_cones=(14.0, 15.0),
        cone_time_jump=(17.0, 3.0),
    )
    drive = simulate_drive(oval_track(), spec=spec)
    res = run_estimator(drive)
    st = res.estimator.slam.stats
    assert st.rejected_frozen >= 8
    assert res.estimator.rejected_stale_cones >= 1  # the frame stamped 3 s back has no odometry to place it
    m = map_metrics(res.map_final.xy, res.map_final.colors, drive.cones_xy, drive.colors)
    assert m.false == 0 and m.duplicates == 0 and m.coverage == 1.0
    assert m.rmse_m < 0.10
    assert res.pose_rmse() < 0.2


def _frame(stamp: float, xy: np.ndarray) -> ConeDetections:
    n = len(xy)
    return ConeDetections(
        stamp,
        xy.astype(np.float32),
        np.full(n, 1, np.int8),
        np.ones(n, np.float32),
        np.tile(np.eye(2, dtype=np.float32) * 0.02**2, (n, 1, 1)),
    )


def test_backwards_and_repeated_frames_are_rejected() -> None:
    slam = ConeSlam(SlamParams(confirm_hits=2), (0.0, 0.0, 0.0))
    cones = np.array([[6.0, 2.0], [6.0, -2.0], [11.0, 2.0], [11.0, -2.0]])
    assert slam.update(_frame(1.0, cones), (0.0, 0.0, 0.0))
    assert slam.update(_frame(1.1, cones - (0.5, 0.0)), (0.5, 0.0, 0.0))
    assert not slam.update(_frame(1.05, cones), (0.25, 0.0, 0.0))  # stamped before the previous frame
    assert not slam.update(_frame(1.1, cones), (0.5, 0.0, 0.0))  # the same stamp again
    assert slam.stats.rejected_backwards == 2
    assert slam.update(_frame(1.2, cones - (1.0, 0.0)), (1.0, 0.0, 0.0))
    m = slam.cone_map(1.2)
    assert len(m.xy) == 4
    np.testing.assert_allclose(np.sort(m.xy, axis=0), np.sort(cones, axis=0), atol=0.05)
    assert not slam.update(_frame(1.3, cones - (1.0, 0.0)), (1.5, 0.0, 0.0))  # frozen: same frame, car moved
    assert slam.stats.rejected_frozen == 1


def test_oversized_frame_is_rejected() -> None:
    slam = ConeSlam(SlamParams(max_detections=10), (0.0, 0.0, 0.0))
    n = 11
    det = ConeDetections(
        0.1,
        np.ones((n, 2), np.float32) * 5,
        np.zeros(n, np.int8),
        np.ones(n, np.float32),
        np.tile(np.eye(2, dtype=np.float32) * 0.01, (n, 1, 1)),
    )
    assert not slam.update(det, (0.0, 0.0, 0.0))
    assert slam.stats.rejected_size == 1 and slam.n_landmarks == 0


@pytest.mark.slow
def test_acceleration_localises_against_the_known_layout() -> None:
    track = straight_track()
    drive = simulate_drive(track, spec=DriveSpec(speed_mps=18.0, accel_mps2=6.0, brake_mps2=8.0, seed=1))
    res = run_estimator(drive, known_map=(track.cones_xy, track.colors))
    slam = res.estimator.slam
    assert slam.mode == "localisation" and slam.n_landmarks == len(track.cones_xy)
    assert slam.stats.loc_updates > 50
    assert res.pose_rmse() < 0.2
    err = np.hypot(*(res.pose[:, :2] - res.truth[:, :2]).T)
    odom_err = np.hypot(*(res.odom[:, :2] - res.truth[:, :2]).T)
    assert err.max() < odom_err.max()
    assert res.valid.all()


@pytest.mark.slow
def test_trackdrive_on_a_saved_map(tmp_path: Path) -> None:
    """Autocross maps the layout and saves it; the trackdrive run localises on it from the start."""
    track = oval_track()
    first = run_estimator(simulate_drive(track, spec=DriveSpec(laps=1, speed_mps=6.0, extra_m=25.0, seed=5)))
    assert first.estimator.slam.closed
    save_map(tmp_path / "autocross.json", first.estimator.cone_map(0.0))
    known = load_map(tmp_path / "autocross.json")
    drive = simulate_drive(track, spec=DriveSpec(laps=2, speed_mps=7.0, seed=6))
    res = run_estimator(drive, known_map=known)
    slam = res.estimator.slam
    assert slam.mode == "localisation" and slam.n_landmarks == len(known.xy)
    assert res.pose_rmse() < 0.1
    assert res.laps[-1] == 2


@pytest.mark.slow
def test_real_track_two_laps_meets_the_targets() -> None:
    track = load_pacsim_track(TRACKS / "pacsim" / "FSG21.yaml")
    drive = simulate_drive(track, spec=DriveSpec(laps=2, speed_mps=8.0, seed=1))
    res = run_estimator(drive)
    assert res.map_first_lap is not None
    m = map_metrics(res.map_final.xy, res.map_final.colors, drive.cones_xy, drive.colors)
    assert m.rmse_m <= 0.15 and m.duplicates == 0 and m.false == 0 and m.coverage == 1.0
    assert res.pose_rmse() <= 0.20
    assert res.laps[-1] == 2


@pytest.mark.slow
def test_skidpad_localises_against_the_known_layout() -> None:
    from autonomy.sim.track import load_track

    track = from_track(load_track(TRACKS / "track_database" / "skidpad_cones.csv"))
    drive = simulate_drive(track, spec=DriveSpec(speed_mps=8.0, brake_mps2=6.0, seed=2))
    res = run_estimator(drive, known_map=(track.cones_xy, track.colors))
    slam = res.estimator.slam
    assert slam.mode == "localisation" and slam.n_landmarks == len(track.cones_xy)
    assert res.pose_rmse() < 0.05
    assert np.hypot(*(res.pose[:, :2] - res.truth[:, :2]).T).max() < 0.15
    assert res.valid.all()


def test_waiting_in_staging_does_not_grow_the_graph() -> None:
    """Minutes at standstill (10 Hz frames of the same cones) stop adding factors after a few frames."""
    rng = np.random.default_rng(0)
    cones = np.array([[x, s * 1.5] for x in range(3, 20, 3) for s in (-1, 1)], float)
    slam = ConeSlam(SlamParams(stationary_max_frames=20), (0.0, 0.0, 0.0))
    assert slam._isam is not None
    sizes = []
    for k in range(300):
        assert slam.update(_frame(0.1 * k + 0.1, cones + rng.normal(0.0, 0.02, cones.shape)), (0.0, 0.0, 0.0))
        sizes.append(slam._isam.getFactorsUnsafe().size())
    assert sizes[-1] == sizes[40] > sizes[0]
    assert slam.stats.keyframes == 1 and slam.n_landmarks == len(cones)
    m = slam.cone_map(30.0)
    d = np.min(np.linalg.norm(m.xy[:, None, :] - cones[None, :, :], axis=2), axis=0)
    assert d.max() < 0.05


def test_odometry_factor_noise_grows_with_the_change_of_speed() -> None:
    slam = ConeSlam(SlamParams())
    step = (1.0, 0.0, 0.0)
    steady = slam._odom_noise(step).sigmas()
    braking = slam._odom_noise(step, 2.0).sigmas()
    # the wheels slip under braking: the longitudinal noise grows, the lateral and heading noise do not
    assert braking[0] == pytest.approx(steady[0] + 2.0 * SlamParams().odom_long_std_per_mps)
    assert braking[1:] == pytest.approx(steady[1:])


@pytest.mark.slow
def test_slam_closes_the_loop_of_a_large_track_on_a_seed_where_it_drifted() -> None:
    # fsds_default, seed 1: with the odometry factors 3 to 20 times looser than the odometry's measured
    # error the landmark chain drifted 0.6 m in lap 1 (odometry alone: 0.23 m), the loop never closed and
    # the car drove all laps on the local planner (pose RMSE 0.92 m)
    from autonomy.config import load_settings
    from autonomy.msgs import Mission
    from autonomy.sim.track import load_track
    from autonomy.stack import SimOptions, run_sim

    tr = load_track(TRACKS / "track_database" / "fsds_default_cones.csv")
    s = run_sim(load_settings(), tr, Mission.TRACKDRIVE, SimOptions(seed=1, laps=2))
    assert s["completed"], s["status"]
    assert s["pose_rmse_m"] < 0.2
    assert s["map_missing"] == 0
    assert s["lap_time_ratio"] < 1.3  # the second lap was on the raceline: the map closed

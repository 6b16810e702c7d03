"""Mission logic with an ideal follower (the car moves along the published path at the published speed)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from autonomy.msgs import ASState, ConeColor, Mission
from autonomy.planning.geometry import arc_length, headings, project
from autonomy.planning.missions import (
    LapCounter,
    MissionInput,
    MissionOutput,
    fit_lane_axis,
    fit_skidpad,
    make_mission,
    ordered_boundaries,
    skidpad_layout_path,
)
from autonomy.planning.params import MissionParams, PlanningParams
from autonomy.vehicle.params import VehicleParams

TRACKS = Path(__file__).resolve().parents[3] / "shared" / "tracks"
VP = VehicleParams()
needs_tracks = pytest.mark.skipif(not TRACKS.is_dir(), reason="shared/tracks not found")


def load(name: str):
    from autonomy.sim.track import load_track

    return load_track(TRACKS / name)


class IdealFollower:
    """Moves the car along the last published path at the path's speed profile, 10 Hz."""

    def __init__(self, x: float, y: float, yaw: float) -> None:
        self.x, self.y, self.yaw, self.v = x, y, yaw, 0.0
        self.log: list[tuple[float, float, float, float, str]] = []

    def move(self, out: MissionOutput, dt: float) -> None:
        if not out.valid or len(out.xy) < 2:
            self.v = 0.0
            return
        s = arc_length(out.xy)
        _, _, s0, _ = project(out.xy, np.array([self.x, self.y]))
        v0 = float(np.interp(s0, s, out.speed))
        # constant acceleration along the path to the profile's speed one step ahead
        s1 = s0 + v0 * dt
        v1 = float(np.interp(s1, s, out.speed))
        s_new = min(s0 + 0.5 * (v0 + v1) * dt, s[-1])
        self.x = float(np.interp(s_new, s, out.xy[:, 0]))
        self.y = float(np.interp(s_new, s, out.xy[:, 1]))
        h = headings(out.xy)
        self.yaw = float(np.interp(s_new, s, np.unwrap(h)))
        self.v = float(np.interp(s_new, s, out.speed))
        self.log.append((self.x, self.y, self.yaw, self.v, out.kind))


def drive(
    mission: Mission,
    tr,
    mp: MissionParams,
    t_max: float,
    as_state=lambda t: ASState.DRIVING,
    cones=None,
    pp: PlanningParams | None = None,
):
    logic = make_mission(mission, mp, pp or PlanningParams(), VP)
    car = IdealFollower(tr.start_xy[0], tr.start_xy[1], tr.start_yaw)
    xy = tr.cones_xy if cones is None else cones
    colors = tr.colors if cones is None else np.zeros(len(cones), np.int8)
    t, dt, out = 0.0, 0.1, None
    while t < t_max:
        out = logic.update(MissionInput(t, car.x, car.y, car.yaw, car.v, xy, colors, as_state=as_state(t)))
        if out.finished:
            break
        if as_state(t) is ASState.DRIVING:
            car.move(out, dt)
        t += dt
    return logic, car, out, t


# ----------------------------------------------------------------------------------------- pieces
def test_lap_counter_counts_line_crossings_once():
    c = LapCounter(
        0.0, -20.0, 0.0, 6.0, 6.0, 40.0
    )  # circle of radius 20 round the origin, start at the bottom
    laps = 0
    for phi in np.linspace(-np.pi / 2, -np.pi / 2 + 3 * 2 * np.pi + 0.5, 3000):
        jitter = 0.3 * math.sin(200 * phi)  # noise back and forth across the line does not count twice
        laps += c.update(20 * math.cos(phi) + jitter, 20 * math.sin(phi))
    assert laps == 3 and c.laps == 3 and c.started


def test_skidpad_layout():
    mp = MissionParams().for_mission(Mission.SKIDPAD)
    xy, kappa, marks = skidpad_layout_path(mp, 18.0, 0.5)
    R = mp.skidpad_center_radius_m
    circ = 2 * math.pi * R
    assert marks["circle4"] - marks["origin"] == pytest.approx(4 * circ)
    s = arc_length(xy)
    right = (s > marks["origin"] + 1) & (s < marks["circle2"] - 1)
    left = (s > marks["circle2"] + 1) & (s < marks["circle4"] - 1)
    assert np.allclose(kappa[right], -1 / R) and np.allclose(kappa[left], 1 / R)
    assert np.allclose(np.hypot(xy[right, 0], xy[right, 1] + R), R, atol=0.01)
    assert np.allclose(np.hypot(xy[left, 0], xy[left, 1] - R), R, atol=0.01)


@needs_tracks
@pytest.mark.parametrize("name", ["fssim/skidpad.yaml", "track_database/skidpad_cones.csv"])
def test_skidpad_fit_recovers_the_layout(name: str):
    tr = load(name)
    centres = tr.skidpad_centers  # rows: right circle, left circle
    true_o = centres.mean(axis=0)
    d = centres[1] - centres[0]
    true_yaw = math.atan2(-d[0], d[1])
    guess = true_o + np.array([0.8, -0.6])
    o, yaw, rms = fit_skidpad(tr.cones_xy, guess, true_yaw + math.radians(4.0), MissionParams())
    assert np.hypot(*(o - true_o)) < 0.1
    assert abs(math.degrees(yaw - true_yaw)) < 0.5
    assert rms < 0.4


@needs_tracks
@pytest.mark.parametrize("name", ["fssim/acceleration.yaml", "track_database/acceleration_cones.csv"])
def test_lane_axis_fit(name: str):
    tr = load(name)
    p, yaw = fit_lane_axis(tr.cones_xy, tr.colors, np.asarray(tr.start_xy) + [0.0, 0.4], tr.start_yaw + 0.05)
    c = tr.centerline
    h = math.atan2(c[-1, 1] - c[0, 1], c[-1, 0] - c[0, 0])
    assert abs(yaw - h) < math.radians(0.5)
    assert project(c, p)[3] == pytest.approx(0.0, abs=0.1)


@needs_tracks
def test_ordered_boundaries_follow_the_loop():
    tr = load("pacsim/FSG21.yaml")
    left, right = ordered_boundaries(tr.cones_xy, tr.colors, tr.centerline)
    assert len(left) == int(np.sum(tr.colors == ConeColor.BLUE))
    assert len(right) == int(np.sum(tr.colors == ConeColor.YELLOW))
    # consecutive boundary cones are neighbours along the track
    assert np.max(np.hypot(*np.diff(left, axis=0).T)) < 9.0
    assert np.max(np.hypot(*np.diff(right, axis=0).T)) < 9.0


# -------------------------------------------------------------------------------------- missions
@needs_tracks
@pytest.mark.slow
def test_autocross_one_lap_then_stop_in_the_zone():
    tr = load("pacsim/FSG21.yaml")
    logic, car, out, t = drive(Mission.AUTOCROSS, tr, MissionParams(), 120.0)
    assert out.finished and out.laps == 1
    # stopped after the start/finish line (6 m ahead of staging) and within 30 m of it
    line = LapCounter(tr.start_xy[0], tr.start_xy[1], tr.start_yaw, 6.0, 6.0, 40.0)
    beyond = line.along(car.x, car.y)
    assert 0.0 < beyond < 30.0
    assert max(v for *_, v, _ in car.log) <= PlanningParams().max_speed_mps + 1e-6


@needs_tracks
@pytest.mark.slow
def test_trackdrive_switches_to_the_raceline_and_counts_laps():
    tr = load("pacsim/FSG21.yaml")
    pp = PlanningParams(max_speed_mps=15.0)  # an exploration cap below the raceline's (the mission's 20 m/s)
    logic, car, out, t = drive(Mission.TRACKDRIVE, tr, MissionParams(laps=3), 200.0, pp=pp)
    assert out.finished and out.laps == 3
    kinds = [k for *_, k in car.log]
    assert "raceline" in kinds
    first_race = kinds.index("raceline")
    assert all(k == "raceline" for k in kinds[first_race:])
    line = LapCounter(tr.start_xy[0], tr.start_xy[1], tr.start_yaw, 6.0, 6.0, 40.0)
    assert 0.0 < line.along(car.x, car.y) < 30.0
    # faster on the raceline than the exploration cap
    assert max(v for *_, v, k in car.log if k == "raceline") > pp.max_speed_mps + 2.0


@needs_tracks
@pytest.mark.parametrize("name", ["pacsim/FSG21.yaml", "eufs_sim/Hairpin_02_03_2023.csv"])
def test_trackdrive_joins_the_raceline_from_the_cars_pose(name: str):
    """Where the raceline takes over the car is on the exploration path, up to a metre off the line: the first
    raceline window starts at the car's position and heading (no steering step at speed) and merges into the
    line; once the car is past the join the window is the line itself (Hairpin: a loop barely longer than the
    window)."""
    tr = load(name)
    logic = make_mission(Mission.TRACKDRIVE, MissionParams(laps=3), PlanningParams(), VP)
    car = IdealFollower(tr.start_xy[0], tr.start_xy[1], tr.start_yaw)
    t, first, later, local = 0.0, None, None, None
    while t < 120.0 and later is None:
        out = logic.update(
            MissionInput(t, car.x, car.y, car.yaw, car.v, tr.cones_xy, tr.colors, as_state=ASState.DRIVING)
        )
        if out.kind == "raceline":
            # a window of consecutive stations: no jumps in it
            assert np.max(np.hypot(*np.diff(out.xy, axis=0).T)) < 1.5
        if out.kind == "raceline" and first is None:
            first = (out, car.x, car.y, car.yaw)
            t_first = t
            # the path the car was on: the join starts with its curvature (no steering step either)
            j, _, _, _ = project(local.xy, np.array([car.x, car.y]))
            k_local = float(local.curvature[j])
        elif out.kind != "raceline":
            local = out
        elif first is not None and t > t_first + 8.0:
            later = out
        car.move(out, 0.1)
        t += 0.1
    assert first is not None and later is not None
    out, x, y, yaw = first
    line = logic.raceline
    _, _, _, off_line = project(line.xy, np.array([x, y]), closed=True)
    assert abs(off_line) > 0.1  # the case this is about: the car is not on the line
    i, frac, s_car, lat = project(out.xy, np.array([x, y]))
    assert abs(lat) < 0.05
    s_out = arc_length(out.xy)
    heading = float(np.interp(s_car, s_out, np.unwrap(headings(out.xy))))
    assert abs(math.remainder(heading - yaw, math.tau)) < 0.03
    k_join = float(np.interp(s_car, s_out, out.curvature))
    assert abs(k_join - k_local) < 0.02, (k_join, k_local)
    # the merge bends the path no sharper than the line's own turns
    assert np.max(np.abs(out.curvature)) < np.max(np.abs(line.curvature)) + 0.05
    # far enough on, the window lies on the line
    _, _, _, gap = project(line.xy, later.xy[len(later.xy) // 2], closed=True)
    assert logic._join is None and abs(gap) < 1e-6


@needs_tracks
def test_trackdrive_builds_the_raceline_on_the_worker_thread():
    """On the wall clock (``background_jobs``) the raceline is built on a worker thread: the planning cycles
    go on with valid local paths meanwhile, then the car takes the raceline."""
    import time

    tr = load("eufs_sim/Hairpin_02_03_2023.csv")
    logic = make_mission(Mission.TRACKDRIVE, MissionParams(laps=3), PlanningParams(), VP)
    logic.background_jobs = True
    car = IdealFollower(tr.start_xy[0], tr.start_xy[1], tr.start_yaw)
    t, pending_cycles, kinds = 0.0, 0, []
    while t < 60.0 and "raceline" not in kinds:
        inp = MissionInput(t, car.x, car.y, car.yaw, car.v, tr.cones_xy, tr.colors, as_state=ASState.DRIVING)
        out = logic.update(inp)
        if logic._race_job is not None:
            pending_cycles += 1
            assert out.valid and out.kind != "raceline"
            time.sleep(0.02)  # the worker's time: in the sim a cycle takes no wall time
        kinds.append(out.kind)
        car.move(out, 0.1)
        t += 0.1
    assert pending_cycles >= 1
    assert "raceline" in kinds and logic.raceline is not None and not logic.raceline_failed


def test_planning_node_runs_long_jobs_in_the_background_on_the_wall_clock():
    import asyncio

    from autonomy.clock import SimClock, WallClock
    from autonomy.planning.node import PlanningNode
    from autonomy.runtime import Runtime

    for clock, background in ((SimClock(), False), (WallClock(), True)):
        node = PlanningNode(PlanningParams(), Mission.TRACKDRIVE, VP)
        rt = Runtime(clock)
        rt.add(node)
        asyncio.run(node.start(rt))
        assert node.logic.background_jobs is background


@needs_tracks
@pytest.mark.slow
@pytest.mark.parametrize("name", ["pacsim/FSG21.yaml", "eufs_sim/Hairpin_02_03_2023.csv"])
def test_trackdrive_brakes_for_the_stop_zone_on_the_last_lap(name: str):
    """Without a speed cap the raceline crosses the finish line far faster than the car stops in 30 m: the
    stop point is fixed while the line is still ahead, and the car stops inside the zone. Hairpin's loop is
    shorter than the raceline window (which must not pass the car twice)."""
    tr = load(name)
    mp = MissionParams(laps=3, max_speed_mps=30.0)
    logic, car, out, t = drive(Mission.TRACKDRIVE, tr, mp, 200.0)
    assert out.finished and out.laps == 3
    line = LapCounter(tr.start_xy[0], tr.start_xy[1], tr.start_yaw, 6.0, 6.0, 40.0)
    assert 0.0 < line.along(car.x, car.y) < 30.0
    # and at the last crossing the car was already braking for the stop point, 12 m beyond the line
    along = np.array([line.along(x, y) for x, y, *_ in car.log])
    v = np.array([v for *_, v, _ in car.log])
    last = int(np.flatnonzero((along[:-1] < 0.0) & (along[1:] >= 0.0))[-1]) + 1
    assert v[last] ** 2 <= 2.0 * 1.5 * PlanningParams().decel_mps2 * 13.0 + 1e-6
    if name.startswith("pacsim"):
        assert max(v) > 21.0  # past the old 20 m/s mission cap on the straights


@needs_tracks
def test_acceleration_run():
    tr = load("fssim/acceleration.yaml")
    logic, car, out, t = drive(Mission.ACCELERATION, tr, MissionParams(), 30.0)
    assert out.finished
    s = [
        (x - tr.start_xy[0]) * math.cos(tr.start_yaw) + (y - tr.start_xy[1]) * math.sin(tr.start_yaw)
        for x, y, *_ in car.log
    ]
    finish = 0.3 + 75.0
    assert finish < s[-1] < finish + 75.0
    v_at_finish = float(np.interp(finish, s, [v for *_, v, _ in car.log]))
    assert v_at_finish > 15.0  # still accelerating at the finish line


@needs_tracks
@pytest.mark.slow
def test_skidpad_run():
    tr = load("fssim/skidpad.yaml")
    logic, car, out, t = drive(Mission.SKIDPAD, tr, MissionParams(), 120.0)
    assert out.finished and out.laps == 4
    centres = tr.skidpad_centers
    o = centres.mean(axis=0)
    d = centres[1] - centres[0]
    fwd = np.array([d[1], -d[0]]) / np.hypot(*d)
    beyond = float((np.array([car.x, car.y]) - o) @ fwd)
    assert 0.0 < beyond < 25.0
    xy = np.array([(x, y) for x, y, *_ in car.log])
    # the circles were driven on the line inside the lane: the inner cone ring (7.475 m on this layout) plus
    # half the car, the cone and the clearance (off the entry / exit straight and the transitions)
    r = np.minimum(np.hypot(*(xy - centres[0]).T), np.hypot(*(xy - centres[1]).T))
    side = (xy - o) @ np.array([-fwd[1], fwd[0]])
    on_circle = np.abs(side) > 1.5
    assert on_circle.sum() > 100
    r_line = 7.475 + 0.5 * VP.width_m + 0.114 + MissionParams().skidpad_inner_clearance_m
    assert logic.line_radius_m == pytest.approx(r_line, abs=0.02)
    assert np.max(np.abs(r[on_circle] - r_line)) < 0.05


@needs_tracks
def test_ebs_test_reaches_40_kmh_within_20_m_and_finishes_after_the_emergency_stop():
    tr = load("track_database/acceleration_cones.csv")
    t_stop = 6.0
    state = lambda t: ASState.DRIVING if t < t_stop else ASState.EMERGENCY  # noqa: E731
    logic, car, out, t = drive(Mission.EBS_TEST, tr, MissionParams(), 10.0, as_state=state)
    xy = np.array([(x, y) for x, y, *_ in car.log])
    d = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    v = np.array([v for *_, v, _ in car.log])
    assert np.max(v[d <= 20.0]) >= 40 / 3.6
    # after the EBS, standing still: finished
    logic.update(
        MissionInput(t + 1, car.x, car.y, car.yaw, 0.0, tr.cones_xy, tr.colors, as_state=ASState.EMERGENCY)
    )
    assert logic.finished


def _clear_of_cones(trace_xy: np.ndarray, cones_xy: np.ndarray) -> float:
    """Smallest distance [m] between the car's centre line points and a cone, less half the car and the cone."""
    d = np.hypot(*(trace_xy[:, None, :] - cones_xy[None, :, :]).transpose(2, 0, 1))
    return float(d.min()) - 0.5 * VP.width_m - 0.114


@needs_tracks
def test_ebs_test_without_the_res_stops_before_the_lane_turns_off_its_straight():
    # peanut's lane is straight for about 15 m, then turns right: the old straight ran on through its cones
    tr = load("eufs_sim/peanut.csv")
    logic, car, out, _t = drive(Mission.EBS_TEST, tr, MissionParams(), 15.0)
    assert logic.refused == ""
    xy = np.array([(x, y) for x, y, *_ in car.log])
    d = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    v = np.array([v for *_, v, _ in car.log])
    assert np.max(v[d <= 20.0]) >= 40 / 3.6
    # no RES came: the service brakes stopped the car on the straight, clear of every cone
    assert v[-1] < 0.5 and d[-1] < 20.0
    front = xy + (0.5 * VP.length_m + VP.footprint_offset_m) * np.column_stack(
        [np.cos([y for _, _, y, *_ in car.log]), np.sin([y for _, _, y, *_ in car.log])]
    )
    assert _clear_of_cones(np.vstack([xy, front]), tr.cones_xy) > 0.1


def test_ebs_test_on_a_lane_without_a_straight_refuses_and_the_car_stays():
    # a ring road (centre radius 12 m, 3.5 m wide): no straight anywhere for the test
    phi = np.linspace(0.0, 2 * math.pi, 60, endpoint=False)
    ring = lambda r: np.column_stack([r * np.sin(phi), -r * np.cos(phi)])  # noqa: E731
    cones = np.vstack([ring(10.25), ring(13.75)])
    colors = np.concatenate([np.full(60, ConeColor.BLUE), np.full(60, ConeColor.YELLOW)]).astype(np.int8)

    class _T:
        start_xy, start_yaw = (0.0, -12.0), 0.0
        cones_xy = cones

    _T.colors = colors
    logic, car, out, _t = drive(Mission.EBS_TEST, _T, MissionParams(), 20.0)
    assert "no straight" in logic.refused and "m clear of cones" in logic.refused
    assert out.valid and out.reason == logic.refused and out.finished and out.stopping
    assert np.all(out.speed == 0.0)
    assert (car.x, car.y) == (0.0, -12.0)  # the car never moved


def test_inspection_finishes_after_25_to_30_s():
    class _T:
        start_xy, start_yaw = (0.0, 0.0), 0.0
        cones_xy = np.zeros((0, 2))
        colors = np.zeros(0, np.int8)

    logic = make_mission(Mission.INSPECTION, MissionParams(), PlanningParams(), VP)
    t, done_at, speeds = 0.0, None, []
    while t < 40.0:
        v = 1.0 if t < 26.0 else 0.0  # wheels spin down when commanded to stop
        out = logic.update(MissionInput(t, 0.0, 0.0, 0.0, v, as_state=ASState.DRIVING))
        speeds.append(out.speed[0])
        assert out.kind == "inspection"
        if out.finished:
            done_at = t
            break
        t += 0.1
    assert done_at is not None and 25.0 <= done_at <= 30.0
    assert speeds[10] == pytest.approx(MissionParams().inspection_speed_mps) and speeds[-1] == 0.0


@needs_tracks
def test_mission_waits_for_as_driving():
    tr = load("pacsim/FSG21.yaml")
    logic = make_mission(Mission.AUTOCROSS, MissionParams(), PlanningParams(), VP)
    for k in range(50):
        out = logic.update(
            MissionInput(
                0.1 * k, *tr.start_xy, tr.start_yaw, 0.0, tr.cones_xy, tr.colors, as_state=ASState.READY
            )
        )
        assert out.valid and len(out.xy) > 10 and out.speed.max() > 0.0  # the path is shown
    assert logic.driven_m == 0.0 and logic.laps == 0 and logic._t_drive0 is None


@needs_tracks
def test_no_new_path_stops_on_the_last_safe_path():
    tr = load("pacsim/FSG21.yaml")
    logic = make_mission(Mission.AUTOCROSS, MissionParams(), PlanningParams(), VP)
    x, y = tr.start_xy
    good = logic.update(
        MissionInput(0.0, x, y, tr.start_yaw, 5.0, tr.cones_xy, tr.colors, as_state=ASState.DRIVING)
    )
    assert good.valid and not good.stopping
    lost = logic.update(
        MissionInput(
            0.1, x, y, tr.start_yaw, 5.0, np.zeros((0, 2)), np.zeros(0, np.int8), as_state=ASState.DRIVING
        )
    )
    assert lost.valid and lost.stopping and lost.reason
    assert np.allclose(lost.xy, good.xy)
    assert lost.speed[-1] == 0.0
    assert np.all(lost.speed <= good.speed + 1e-9)
    # braking within the budget: v^2 falls by at most 2 * decel per metre
    s = arc_length(lost.xy)
    dv2 = np.diff(lost.speed**2) / np.diff(s)
    assert dv2.min() >= -2 * PlanningParams().decel_mps2 - 1e-6


def test_manual_only_watches():
    logic = make_mission(Mission.MANUAL, MissionParams(), PlanningParams(), VP)
    x = np.arange(0.0, 40.0, 4.0)
    cones = np.vstack([np.column_stack([x, np.full(10, 1.75)]), np.column_stack([x, np.full(10, -1.75)])])
    colors = np.array([2] * 10 + [1] * 10, np.int8)
    out = logic.update(MissionInput(0.0, 0.0, 0.0, 0.0, 3.0, cones, colors, as_state=ASState.MANUAL))
    assert out.valid and np.all(out.speed == 0.0) and not out.finished


def test_a_lane_that_leaves_the_path_is_held_back_a_few_cycles_then_taken():
    from autonomy.planning.missions import _MAX_DEPARTS, _Plan

    # uncoloured cones of a straight lane; the car is on a path that turns left off it
    x = np.arange(-4.0, 60.0, 4.0)
    cones = np.vstack(
        [np.column_stack([x, np.full(len(x), 1.75)]), np.column_stack([x, np.full(len(x), -1.75)])]
    )
    colors = np.zeros(len(cones), int)
    a = np.linspace(0.0, 2.5, 60)
    turning = np.column_stack([8.0 * np.sin(a), 8.0 * (1.0 - np.cos(a))])
    logic = make_mission(Mission.AUTOCROSS, MissionParams(), PlanningParams(), VP)
    logic._last_safe = _Plan(turning, np.full(60, 1.0 / 8.0), kind="centerline", v_cap=10.0)
    inp = MissionInput(0.0, 0.0, 0.0, 0.0, 5.0, cones, colors, as_state=ASState.DRIVING)
    got = [logic._local(inp, 10.0) for _ in range(_MAX_DEPARTS + 1)]
    # held back (the mission keeps its last safe path), then believed: the car had the wrong path
    assert all(g is None for g in got[:_MAX_DEPARTS])
    assert "leaves the previous path" in logic._fail_reason
    new = got[-1]
    assert new is not None and new.kind == "boundary"
    assert float(np.max(np.abs(new.xy[:, 1]))) < 0.3
    # a lane that agrees with the path resets the count
    logic._last_safe = new
    assert logic._local(inp, 10.0) is not None and logic._departs == 0


def test_exploration_speed_counts_the_lane_known_beyond_the_colours():
    # a straight: cones coloured out to 12 m, uncoloured out to 20 m (beyond the camera's colour range)
    x = np.arange(-6.0, 20.0, 4.0)
    cones = np.vstack(
        [np.column_stack([x, np.full(len(x), 1.75)]), np.column_stack([x + 2.0, np.full(len(x), -1.75)])]
    )
    colors = np.array([ConeColor.BLUE] * len(x) + [ConeColor.YELLOW] * len(x), np.int8)
    grey = colors.copy()
    grey[cones[:, 0] > 12.0] = ConeColor.UNKNOWN

    def end_speed(cols: np.ndarray, keep: np.ndarray) -> tuple[float, float, float]:
        logic = make_mission(Mission.AUTOCROSS, MissionParams(), PlanningParams(), VP)
        out = logic.update(
            MissionInput(0.0, 0.0, 0.0, 0.0, 10.0, cones[keep], cols[keep], as_state=ASState.DRIVING)
        )
        assert out.valid, out.reason
        s = arc_length(out.xy)
        return float(out.speed[-1]), float(np.interp(s[-1] - 4.0, s, out.speed)), float(s[-1])

    v_end, v_ahead, length = end_speed(grey, np.ones(len(cones), bool))
    v_end0, v_ahead0, length0 = end_speed(colors, cones[:, 0] <= 12.0)  # nothing seen beyond the colours
    assert abs(length - length0) < 0.5  # the same path
    assert (
        v_end0 == 0.0 and v_end > 5.0
    )  # it may end at the speed the car can stop from within the known lane
    assert v_ahead > v_ahead0 + 1.0  # and it need not slow down for the end of the coloured lane


def test_exploration_profile_brakes_in_a_turn_no_harder_than_the_axles_allow():
    from autonomy.control.grip import axle_force_limits
    from autonomy.planning.missions import _Plan
    from autonomy.planning.speed_profile import SpeedLimits, speed_profile

    # 15 m straight, then a turn that tightens to a 4 m radius over 25 m (a clothoid), stations 0.5 m apart
    ds = 0.5
    s = np.arange(0.0, 40.0 + 1e-9, ds)
    kappa = np.clip((s - 15.0) / 25.0, 0.0, 1.0) * 0.25
    yaw = np.concatenate([[0.0], np.cumsum(kappa[:-1] * ds)])
    xy = np.column_stack([np.cumsum(np.cos(yaw)) * ds, np.cumsum(np.sin(yaw)) * ds]) - [ds, 0.0]
    pp = PlanningParams()
    logic = make_mission(Mission.AUTOCROSS, MissionParams(), pp, VP)
    inp = MissionInput(
        0.0, 0.0, 0.0, 0.0, 14.0, np.zeros((0, 2)), np.zeros(0, np.int8), as_state=ASState.DRIVING
    )
    plan = _Plan(xy, kappa, v_cap=15.0, v_end=None)
    v = logic._speed(inp, plan)
    s_xy = arc_length(xy)

    def overdraw(v: np.ndarray) -> float:
        """Largest braking force the profile asks for beyond the axles' limits in the turn [N]."""
        worst = -math.inf
        for i in range(len(v) - 1):
            decel = (v[i] ** 2 - v[i + 1] ** 2) / (2.0 * (s_xy[i + 1] - s_xy[i]))
            if decel <= 0.0 or kappa[i] <= 0.0:
                continue
            _, brake_n = axle_force_limits(VP, v[i], v[i] ** 2 * kappa[i], pp.speed.grip_scale, "fixed")
            resist = VP.drag_n(v[i]) + VP.rolling_resistance * (VP.mass_kg * 9.81 + VP.downforce_n(v[i]))
            worst = max(worst, VP.mass_kg * decel - resist - brake_n)
        return worst

    assert v[0] <= 14.0 + 1e-6 and v.min() > 3.0
    assert overdraw(v) < 0.03 * VP.mass_kg * 9.81  # within the per-axle limits (grid interpolation aside)
    # the whole car's friction circle alone asks the lightly loaded axle for more while turning
    plain = SpeedLimits.from_vehicle(
        VP,
        axle_limits=True,
        v_max_mps=15.0,
        a_lat_max_mps2=pp.lateral_accel_mps2,
        a_brake_max_mps2=pp.decel_mps2,
        a_accel_max_mps2=pp.speed.accel_mps2,
    )
    v_plain = speed_profile(s_xy, kappa, plain, v_start=14.0)
    assert overdraw(v_plain) > 0.1 * VP.mass_kg * 9.81


@needs_tracks
@pytest.mark.parametrize("hard", [False, True])
def test_trackdrive_takes_the_raceline_where_the_car_does_not_corner_hard(hard: bool):
    """A built raceline (a new path and, with ``mpc_raceline``, a new controller) waits while the car corners
    hard and takes over once it does not (at the latest ``_TAKE_MAX_WAIT_S`` after it is ready)."""
    from autonomy.planning.missions import _TAKE_MAX_WAIT_S

    tr = load("pacsim/FSG21.yaml")
    logic = make_mission(Mission.TRACKDRIVE, MissionParams(laps=3), PlanningParams(), VP)
    car = IdealFollower(tr.start_xy[0], tr.start_xy[1], tr.start_yaw)
    t, t_ready, taken, yaw_rate = 0.0, None, None, 0.0
    while t < 150.0 and taken is None:
        out = logic.update(
            MissionInput(
                t,
                car.x,
                car.y,
                car.yaw,
                car.v,
                tr.cones_xy,
                tr.colors,
                as_state=ASState.DRIVING,
                yaw_rate=yaw_rate,
            )
        )
        if t_ready is None and logic._race_ready is not None:
            t_ready = t
        if out.kind == "raceline":
            taken = (t, car.v, yaw_rate)
        yaw_before = car.yaw
        car.move(out, 0.1)
        # the car's yaw rate: as it follows the path, or (hard) a slide it does not recover from
        yaw_rate = 3.0 if hard else math.remainder(car.yaw - yaw_before, math.tau) / 0.1
        t += 0.1
    assert t_ready is not None and taken is not None
    t_taken, v, r = taken
    if hard:
        assert abs(t_taken - t_ready - _TAKE_MAX_WAIT_S) < 0.15
    else:
        assert t_taken - t_ready < _TAKE_MAX_WAIT_S and abs(v * r) <= 6.0


def _race_on(name: str, laps: int, t_max: float):
    """Trackdrive with the ideal follower: the mission and the time each lap was counted."""
    tr = load(name)
    logic = make_mission(Mission.TRACKDRIVE, MissionParams(laps=laps), PlanningParams(), VP)
    car = IdealFollower(tr.start_xy[0], tr.start_xy[1], tr.start_yaw)
    t, out, counted = 0.0, None, []
    while t < t_max:
        out = logic.update(
            MissionInput(t, car.x, car.y, car.yaw, car.v, tr.cones_xy, tr.colors, as_state=ASState.DRIVING)
        )
        if out.finished:
            break
        if len(counted) < out.laps:
            counted.append(t)
        car.move(out, 0.1)
        t += 0.1
    return logic, counted


@needs_tracks
def test_trackdrive_learns_more_grip_lap_by_lap_where_the_car_keeps_to_the_line():
    """A car that follows the raceline exactly earns ``learn_step`` more grip share at every station per lap,
    up to ``learn_max``: the profile rises, each station's lateral acceleration within its learnt share of the
    friction circle, and the laps get faster."""
    from autonomy.planning.missions import _raceline_speed
    from autonomy.planning.speed_profile import G as G_

    rp = PlanningParams().raceline
    logic, counted = _race_on("eufs_sim/Hairpin_02_03_2023.csv", 7, 120.0)
    assert len(counted) == 7 and logic.raceline is not None
    assert np.allclose(logic.race_grip, rp.learn_max)
    base = _raceline_speed(logic.raceline, VP, PlanningParams(), MissionParams())
    v = logic.race_v
    assert np.all(v >= base - 1e-9) and np.mean(v) > np.mean(base) + 0.1
    a_lat = v**2 * np.abs(logic.raceline.curvature)
    grip = rp.learn_max * VP.tyre.mu * (G_ + np.array([VP.downforce_n(x) for x in v]) / VP.mass_kg)
    assert np.all(a_lat <= grip + 1e-6)
    assert np.max(a_lat / grip) > 0.99  # the tightest corner at the learnt share
    laps = np.diff(counted)
    # the first raceline laps at grip_scale, the last ones at learn_max
    assert laps[-1] < laps[1] - 0.05, laps


@needs_tracks
def test_trackdrive_learning_backs_off_where_the_car_left_the_line_and_stays_below():
    """Where the car left the line by more than ``learn_bad_m`` the grip share of that station and of the
    ``learn_ahead_m`` before it falls by two steps (not below ``grip_scale``) and never again rises past a step
    below the share it failed at; stations the car did not pass on the line keep theirs."""
    rp = PlanningParams().raceline
    logic, _ = _race_on("eufs_sim/Hairpin_02_03_2023.csv", 10, 25.0)
    assert logic.raceline is not None
    n = len(logic.race_grip)
    logic.race_grip[:] = rp.grip_scale
    ds = logic.raceline.length_m / n
    clean = np.full(n, 0.05)
    for _ in range(2):
        logic._race_dev = clean.copy()
        logic._learn()
    assert np.allclose(logic.race_grip, rp.grip_scale + 2 * rp.learn_step)
    j = n // 2
    ahead = int(round(rp.learn_ahead_m / ds))
    dev = clean.copy()
    dev[j] = rp.learn_bad_m + 0.2
    # the car was not on the line over ahead + 5 stations (e.g. the join): the first 5 saw nothing in their window
    dev[(j + n // 4 + np.arange(ahead + 5)) % n] = np.nan
    unseen = (j + n // 4 + np.arange(5)) % n
    logic._race_dev = dev
    logic._learn()
    blamed = np.zeros(n, bool)
    blamed[(j - np.arange(ahead + 1)) % n] = True
    g = logic.race_grip
    assert np.allclose(g[blamed], rp.grip_scale)
    assert np.allclose(g[unseen], rp.grip_scale + 2 * rp.learn_step)
    assert np.allclose(g[(j + 1 + np.arange(10)) % n], rp.grip_scale + 3 * rp.learn_step)
    # the blamed stations corner within grip_scale's share of the friction circle again
    v = logic.race_v[blamed]
    circle = VP.tyre.mu * (9.81 + np.array([VP.downforce_n(x) for x in v]) / VP.mass_kg)
    assert np.all(v**2 * np.abs(logic.raceline.curvature[blamed]) <= rp.grip_scale * circle + 1e-6)
    for _ in range(5):
        logic._race_dev = clean.copy()
        logic._learn()
    assert np.allclose(logic.race_grip, np.where(blamed, rp.grip_scale + rp.learn_step, rp.learn_max))

    # the footprint's clearance to the cones: nearer than learn_clear_m holds the share, nearer than half of it
    # takes two steps back
    logic.race_grip[:] = rp.grip_scale + 2 * rp.learn_step
    logic._race_ceiling[:] = np.inf
    k_hold, k_back = n // 4, (3 * n) // 4
    clear = np.full(n, 1.0)
    clear[k_hold] = 0.75 * rp.learn_clear_m
    clear[k_back] = 0.25 * rp.learn_clear_m
    logic._race_dev, logic._race_clear = clean.copy(), clear
    logic._learn()
    g = logic.race_grip
    assert np.isclose(g[k_hold], rp.grip_scale + 2 * rp.learn_step)
    assert np.isclose(g[(k_hold - ahead) % n], rp.grip_scale + 2 * rp.learn_step)
    assert np.isclose(g[k_back], rp.grip_scale) and np.isclose(g[(k_back - ahead) % n], rp.grip_scale)
    assert np.isclose(g[(k_back + 1) % n], rp.grip_scale + 3 * rp.learn_step)


@needs_tracks
@pytest.mark.slow
def test_autocross_that_cuts_its_turns_is_faster_and_keeps_off_the_cones():
    """``cut_turns`` (autocross's default): the local path cuts the turns inside the lane, so the same lap is
    driven faster, and the path keeps more than half the car's width from every cone."""
    tr = load("pacsim/FSG21.yaml")
    times, near = {}, {}
    for cut in (False, True):
        logic, car, out, t = drive(Mission.AUTOCROSS, tr, MissionParams(cut_turns=cut), 120.0)
        assert out.finished and out.laps == 1
        times[cut] = t
        xy = np.array([(x, y) for x, y, *_ in car.log])
        d = np.hypot(xy[:, None, 0] - tr.cones_xy[None, :, 0], xy[:, None, 1] - tr.cones_xy[None, :, 1])
        near[cut] = float(d.min())
    assert times[True] < 0.97 * times[False]
    assert near[True] > 0.5 * VP.width_m + 0.1

"""The planning node's runtime contract, and closed loops of planning + control with a kinematic car."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from autonomy import msgs, topics
from autonomy.clock import SimClock
from autonomy.control.node import ControlNode
from autonomy.control.params import ControlParams
from autonomy.msgs import ASState, ConeColor, EBSState, Mission
from autonomy.planning.geometry import point_distances
from autonomy.planning.node import PlanningNode, cones_to_map
from autonomy.planning.params import MissionParams, PlanningParams
from autonomy.runtime import Node, Runtime
from autonomy.vehicle.params import VehicleParams

TRACKS = Path(__file__).resolve().parents[3] / "shared" / "tracks"
VP = VehicleParams()
BLUE, YELLOW = int(ConeColor.BLUE), int(ConeColor.YELLOW)


def lane_cones(length_m: float = 80.0) -> tuple[np.ndarray, np.ndarray]:
    x = np.arange(-6.0, length_m, 4.0)
    cones = np.vstack(
        [np.column_stack([x, np.full(len(x), 1.75)]), np.column_stack([x, np.full(len(x), -1.75)])]
    )
    return cones, np.array([BLUE] * len(x) + [YELLOW] * len(x), np.int8)


def detections(stamp: float, cones: np.ndarray, colors: np.ndarray, x: float, y: float, yaw: float):
    """Ideal detections in base_link: cones within 20 m and +-60 degrees."""
    rel = cones - [x, y]
    c, s = math.cos(yaw), math.sin(yaw)
    bx, by = rel[:, 0] * c + rel[:, 1] * s, -rel[:, 0] * s + rel[:, 1] * c
    m = (np.hypot(bx, by) < 20.0) & (np.abs(np.arctan2(by, bx)) < math.radians(60))
    n = int(m.sum())
    return msgs.ConeDetections(
        stamp,
        np.column_stack([bx[m], by[m]]).astype(np.float32),
        colors[m].astype(np.int8),
        np.ones(n, np.float32),
        np.zeros((n, 2, 2), np.float32),
    )


def make(mission: Mission = Mission.AUTOCROSS, **mp) -> tuple[Runtime, PlanningNode]:
    rt = Runtime(SimClock())
    node = PlanningNode(PlanningParams(), mission, VP, MissionParams(**mp))
    rt.add(node)
    return rt, node


def feed(
    rt: Runtime,
    t: float,
    x: float = 0.0,
    y: float = 0.0,
    yaw: float = 0.0,
    v: float = 0.0,
    state: ASState | None = ASState.DRIVING,
    cones=True,
) -> None:
    bus = rt.bus
    bus.publish(topics.POSE, msgs.VehicleState(t, x, y, yaw, v))
    if cones:
        c, col = lane_cones()
        bus.publish(topics.CONES, detections(t, c, col, x, y, yaw))
    if state is not None:
        bus.publish(topics.AS_STATUS, msgs.ASStatus(t, state, Mission.AUTOCROSS, EBSState.ARMED))


def test_detections_alone_give_a_path_in_the_map_frame():
    rt, node = make()
    yaw = 0.3
    c, col = lane_cones()
    R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    cones_map = c @ R.T + [5.0, 2.0]
    for k in range(3):
        t = 0.1 * k
        rt.bus.publish(topics.POSE, msgs.VehicleState(t, 5.0, 2.0, yaw, 0.0))
        rt.bus.publish(topics.CONES, detections(t, cones_map, col, 5.0, 2.0, yaw))
        node.step(t)
    path = rt.bus.latest(topics.PATH)
    assert path is not None and path.valid and path.frame == "map"
    # in the map frame: along the rotated lane
    back = (path.xy - [5.0, 2.0]) @ R
    assert np.max(np.abs(back[:, 1])) < 0.15 and back[-1, 0] > 15.0
    assert len(path.speed) == len(path.xy) and path.speed.max() > 0.0
    st = rt.bus.latest(topics.MISSION_STATUS)
    assert st.mission is Mission.AUTOCROSS and not st.finished and st.laps == 0
    assert len(node.memory) >= 8


def test_no_pose_no_path():
    rt, node = make()
    c, col = lane_cones()
    rt.bus.publish(topics.CONES, detections(0.0, c, col, 0.0, 0.0, 0.0))
    node.step(0.0)
    assert rt.bus.latest(topics.PATH) is None
    rt.bus.publish(topics.POSE, msgs.VehicleState(0.0, 0.0, 0.0, 0.0, 0.0, valid=False))
    node.step(0.05)
    assert rt.bus.latest(topics.PATH) is None


def test_map_is_used_when_present():
    rt, node = make()
    c, col = lane_cones()
    rt.bus.publish(
        topics.MAP, msgs.ConeMap(0.0, c, col, np.arange(len(c), dtype=np.int32), np.zeros((len(c), 2, 2)))
    )
    feed(rt, 0.0, cones=False)
    node.step(0.0)
    path = rt.bus.latest(topics.PATH)
    assert path.valid and path.xy[-1, 0] > 30.0  # beyond what a 20 m sensor sees: the map's cones
    assert len(node.memory) == 0


def test_mission_holds_outside_as_driving():
    rt, node = make()
    for k in range(20):
        feed(rt, 0.1 * k, x=0.2 * k, state=ASState.READY)
        node.step(0.1 * k)
    path = rt.bus.latest(topics.PATH)
    assert path.valid and path.speed.max() > 0.0
    assert node.logic.driven_m == 0.0


def test_lost_lane_stops_on_the_last_safe_path():
    rt, node = make()
    for k in range(3):
        feed(rt, 0.1 * k, v=6.0)
        node.step(0.1 * k)
    good = rt.bus.latest(topics.PATH)
    # the memory is wiped (e.g. a re-localisation): no cones any more
    node.memory = type(node.memory)(node.params.memory)
    feed(rt, 0.3, v=6.0, cones=False)
    node.step(0.3)
    stop = rt.bus.latest(topics.PATH)
    assert stop.valid and stop.reason and np.allclose(stop.xy, good.xy)
    assert stop.speed[-1] == 0.0 and stop.speed.max() <= good.speed.max() + 1e-9


def test_laps_from_the_map_finish_the_mission():
    rt, node = make()
    c, col = lane_cones()
    ids = np.arange(len(c), dtype=np.int32)
    for k in range(5):
        t = 0.1 * k
        rt.bus.publish(
            topics.MAP, msgs.ConeMap(t, c, col, ids, np.zeros((len(c), 2, 2)), laps=1 if k >= 2 else 0)
        )
        feed(rt, t, x=0.5 * k, v=0.0, cones=False)
        node.step(t)
    st = rt.bus.latest(topics.MISSION_STATUS)
    assert st.laps == 1 and st.finished


def test_cones_to_map():
    det = msgs.ConeDetections(
        1.0,
        np.array([[10.0, 0.0]], np.float32),
        np.array([1], np.int8),
        np.ones(1, np.float32),
        np.zeros((1, 2, 2), np.float32),
    )
    pose = msgs.VehicleState(1.0, 3.0, 4.0, math.pi / 2, 0.0)
    assert np.allclose(cones_to_map(det, pose), [[3.0, 14.0]])
    # a detection 0.1 s older than the pose: the car was 1 m further back
    det_old = msgs.ConeDetections(0.9, det.xy, det.colors, det.color_prob, det.cov)
    moving = msgs.VehicleState(1.0, 3.0, 4.0, math.pi / 2, 10.0)
    assert np.allclose(cones_to_map(det_old, moving), [[3.0, 13.0]], atol=1e-6)


# ------------------------------------------------------------------------------------ closed loop
class KinematicCar(Node):
    """Kinematic bicycle with steering-rate limit and a point-mass longitudinal model; ideal cone sensor."""

    name = "car"
    order = 10
    period_s = 0.01

    def __init__(self, track, drive_at_s: float = 1.0) -> None:
        super().__init__()
        self.track = track
        self.x, self.y = track.start_xy
        self.yaw = track.start_yaw
        self.v = self.steer = 0.0
        self.drive_at_s = drive_at_s
        self.next_cones = 0.0
        self.trace: list[tuple[float, float, float, float]] = []

    def step(self, now: float) -> None:
        dt = self.period_s
        cmd = self.bus.latest(topics.CMD)
        if cmd is not None:
            rate = VP.max_steer_rate_radps * dt
            self.steer += max(-rate, min(rate, cmd.steer_rad - self.steer))
            f = min(cmd.torque_nm / VP.tyre.radius_m, VP.power_limit_w / max(self.v, 0.5))
            f -= (cmd.brake * VP.max_brake_force_n if self.v > 0 else 0.0) + VP.drag_n(self.v)
            self.v = max(0.0, self.v + f / VP.mass_kg * dt)
        beta = math.atan(VP.lr_m / VP.wheelbase_m * math.tan(self.steer))
        self.x += self.v * math.cos(self.yaw + beta) * dt
        self.y += self.v * math.sin(self.yaw + beta) * dt
        self.yaw += self.v / VP.lr_m * math.sin(beta) * dt
        r = self.v * math.cos(beta) * math.tan(self.steer) / VP.wheelbase_m
        bus = self.bus
        bus.publish(
            topics.POSE,
            msgs.VehicleState(
                now, self.x, self.y, self.yaw, self.v * math.cos(beta), self.v * math.sin(beta), r
            ),
        )
        self.trace.append((now, self.x, self.y, self.v))
        if now >= self.next_cones:
            self.next_cones = now + 0.1
            bus.publish(
                topics.CONES,
                detections(now, self.track.cones_xy, self.track.colors, self.x, self.y, self.yaw),
            )
        state = ASState.DRIVING if now >= self.drive_at_s else ASState.READY
        bus.publish(topics.AS_STATUS, msgs.ASStatus(now, state, None, EBSState.ARMED))


async def closed_loop(track, mission: Mission, mp: MissionParams, t_max: float):
    rt = Runtime(SimClock())
    car = rt.add(KinematicCar(track))
    rt.add(PlanningNode(PlanningParams(), mission, VP, mp))
    rt.add(ControlNode(ControlParams(), mp, VP))
    await rt.start()

    def done() -> bool:
        st = rt.bus.latest(topics.MISSION_STATUS)
        return st is not None and st.finished

    t = rt.run_until(t_max, done)
    await rt.stop()
    return rt, car, t


@pytest.mark.slow
@pytest.mark.skipif(not TRACKS.is_dir(), reason="shared/tracks not found")
@pytest.mark.parametrize(
    ("mission", "controller", "laps"),
    [
        (Mission.AUTOCROSS, "pure_pursuit", None),
        (Mission.TRACKDRIVE, "mpc", 2),
    ],
)
async def test_closed_loop_on_fsg(mission: Mission, controller: str, laps: int | None):
    from autonomy.sim.track import load_track

    track = load_track(TRACKS / "pacsim" / "FSG21.yaml")
    rt, car, t = await closed_loop(track, mission, MissionParams(controller=controller, laps=laps), 150.0)
    st = rt.bus.latest(topics.MISSION_STATUS)
    assert st.finished and st.laps == (laps or 1)
    assert not rt.errors
    tr = np.asarray(car.trace)
    xy = tr[::5, 1:3]
    # the CoG keeps clear of both cone lines (the car's half width is 0.7 m; cones are 0.11 m in radius)
    clear = np.minimum(
        point_distances(xy, track.left, closed=True), point_distances(xy, track.right, closed=True)
    )
    assert clear.min() > 0.8
    assert tr[-1, 3] < 0.1


def test_memory_reports_the_cones_seen_since_a_time():
    from autonomy.planning.memory import ConeMemory

    mem = ConeMemory()
    a = np.array([[1.0, 2.0], [5.0, 2.0]])
    mem.add(a, np.array([BLUE, BLUE]), stamp=0.0)
    mem.add(a, np.array([BLUE, BLUE]), stamp=0.1)
    mem.add(a[1:] + 0.1, np.array([BLUE]), stamp=0.5)  # only the second cone seen again
    xy, _ = mem.cones(seen_since=0.3)
    assert len(mem.cones()[0]) == 2 and len(xy) == 1 and abs(xy[0, 0] - 5.03) < 0.01


def test_cones_seen_beyond_the_slam_map_let_the_car_keep_its_speed():
    # SLAM has the cones out to 10 m, the sensor sees them out to 20 m: the path is the map's, but the lane is
    # known beyond its end, so the speed profile need not come down to 0 there
    c, col = lane_cones()
    inmap = c[:, 0] <= 10.0

    def end_speed(closed: bool) -> tuple[float, float]:
        rt, node = make()
        ids = np.arange(int(inmap.sum()), dtype=np.int32)
        rt.bus.publish(
            topics.MAP, msgs.ConeMap(0.0, c[inmap], col[inmap], ids, np.zeros((0, 2, 2)), closed=closed)
        )
        for k in range(3):
            feed(rt, 0.1 * k, v=8.0)
            node.step(0.1 * k)
        path = rt.bus.latest(topics.PATH)
        assert path.valid and path.xy[-1, 0] < 11.0  # the map's lane
        return float(path.speed[-1]), float(path.xy[-1, 0])

    v_open, _ = end_speed(False)
    v_closed, _ = end_speed(True)  # a closed map is the whole track: nothing is added to it
    assert v_open > 5.0 and v_closed == 0.0

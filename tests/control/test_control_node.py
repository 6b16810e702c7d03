"""The control node's runtime contract: AS states, stale inputs, controller choice, inspection sine."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonomy import msgs, topics
from autonomy.clock import SimClock
from autonomy.control.node import ControlNode, predict
from autonomy.control.params import ControlParams
from autonomy.msgs import ASState, EBSState
from autonomy.planning.params import MissionParams
from autonomy.runtime import Runtime
from autonomy.vehicle.params import VehicleParams

VP = VehicleParams()


def straight_path(stamp: float, speed: float = 8.0, y0: float = 0.0, kind: str = "centerline") -> msgs.Path:
    xy = np.column_stack([np.arange(-2.0, 40.0, 0.5), np.full(84, y0)])
    return msgs.Path(stamp, xy, np.zeros(84), np.full(84, speed), kind=kind)


def make(controller: str = "pure_pursuit", **mission) -> tuple[Runtime, ControlNode]:
    rt = Runtime(SimClock())
    node = ControlNode(ControlParams(), MissionParams(controller=controller, **mission), VP)
    rt.add(node)
    return rt, node


def publish(
    rt: Runtime, now: float, state: ASState | None, pose=True, path=True, y=0.5, v=5.0, **path_kw
) -> None:
    bus = rt.bus
    if pose:
        bus.publish(topics.POSE, msgs.VehicleState(now, 0.0, y, 0.0, v))
    if path:
        bus.publish(topics.PATH, straight_path(now, **path_kw))
    if state is not None:
        bus.publish(topics.AS_STATUS, msgs.ASStatus(now, state, None, EBSState.ARMED))


@pytest.mark.parametrize("state", [None, ASState.OFF, ASState.READY, ASState.FINISHED, ASState.MANUAL])
def test_outside_driving_holds_still(state):
    rt, node = make()
    publish(rt, 0.0, state)
    node.step(0.0)
    cmd = rt.bus.latest(topics.CMD)
    assert (cmd.torque_nm, cmd.brake, cmd.steer_rad) == (0.0, 1.0, 0.0)


def test_emergency_brakes_fully_and_may_steer_along_the_path():
    rt, node = make()
    for k in range(20):
        t = 0.02 * k
        publish(rt, t, ASState.EMERGENCY, y=1.0)  # left of the path
        node.step(t)
    cmd = rt.bus.latest(topics.CMD)
    assert cmd.torque_nm == 0.0 and cmd.brake == 1.0
    assert cmd.steer_rad < -0.05


@pytest.mark.parametrize("controller", ["pure_pursuit", "mpc"])
def test_driving_tracks_and_accelerates(controller: str):
    rt, node = make(controller)
    for k in range(10):
        t = 0.02 * k
        publish(rt, t, ASState.DRIVING, y=1.0, v=3.0)
        node.step(t)
    cmd = rt.bus.latest(topics.CMD)
    assert cmd.torque_nm > 0.0 and cmd.brake == 0.0
    assert cmd.steer_rad < 0.0  # back towards the path on the right
    assert cmd.target_speed_mps == pytest.approx(8.0)
    if controller == "mpc":
        assert node.follower.mpc is not None and node.follower.mpc_failures == 0


@pytest.mark.parametrize("kind", ["centerline", "raceline"])
def test_mpc_raceline_steers_with_the_mpc_only_on_the_raceline(kind: str, monkeypatch):
    """``controller: mpc_raceline`` (trackdrive): the MPC on the closed raceline, pure pursuit on the local
    paths of the exploration lap; the target speed is read ``raceline_speed_preview_s`` ahead on the raceline."""
    from autonomy.control import mpc as mpc_module

    rt, node = make("mpc_raceline")
    calls = []
    orig = mpc_module.LateralMpc.solve
    monkeypatch.setattr(mpc_module.LateralMpc, "solve", lambda self, *a: calls.append(1) or orig(self, *a))
    for k in range(10):
        t = 0.02 * k
        publish(rt, t, ASState.DRIVING, y=1.0, v=3.0, kind=kind)
        node.step(t)
    cmd = rt.bus.latest(topics.CMD)
    assert cmd.torque_nm > 0.0 and cmd.steer_rad < 0.0
    assert node.follower.mpc is not None
    assert (len(calls) > 0) == (kind == "raceline")


def test_raceline_speed_preview_reads_its_own_distance_ahead():
    """A speed step 3 m ahead of the car at 10 m/s: a 0.3 s preview (3.5 m) sees it, a 0.1 s one (1.5 m) not."""
    from autonomy.planning.params import MissionParams as MP

    def target(kind: str, preview: float) -> float:
        params = ControlParams(raceline_speed_preview_s=preview, speed_preview_s=0.3)
        rt = Runtime(SimClock())
        node = ControlNode(params, MP(), VP)
        rt.add(node)
        xy = np.column_stack([np.arange(-2.0, 40.0, 0.5), np.zeros(84)])
        speed = np.where(xy[:, 0] < 3.0, 10.0, 5.0)
        rt.bus.publish(topics.POSE, msgs.VehicleState(0.0, 0.0, 0.0, 0.0, 10.0))
        rt.bus.publish(topics.PATH, msgs.Path(0.0, xy, np.zeros(84), speed, kind=kind))
        rt.bus.publish(topics.AS_STATUS, msgs.ASStatus(0.0, ASState.DRIVING, None, EBSState.ARMED))
        node.step(0.0)
        return rt.bus.latest(topics.CMD).target_speed_mps

    assert target("raceline", 0.1) == pytest.approx(10.0)
    assert target("raceline", 0.3) == pytest.approx(5.0)
    assert target("centerline", 0.1) == pytest.approx(5.0)  # local paths keep speed_preview_s (here 0.3 s)


def test_steering_rate_is_limited():
    rt, node = make()
    steers = []
    for k in range(10):
        t = 0.02 * k
        publish(rt, t, ASState.DRIVING, y=3.0)
        node.step(t)
        steers.append(rt.bus.latest(topics.CMD).steer_rad)
    assert np.max(np.abs(np.diff([0.0, *steers]))) <= VP.max_steer_rate_radps * 0.02 + 1e-9


def test_stale_path_brakes():
    rt, node = make()
    publish(rt, 0.0, ASState.DRIVING)
    node.step(0.0)
    # pose keeps coming, the path stops: after its age limit the car brakes
    for k in range(1, 40):
        t = 0.02 * k
        publish(rt, t, ASState.DRIVING, path=False)
        node.step(t)
    cmd = rt.bus.latest(topics.CMD)
    assert cmd.torque_nm == 0.0 and cmd.brake == pytest.approx(ControlParams().stale_brake)


def test_stale_pose_brakes():
    rt, node = make()
    publish(rt, 0.0, ASState.DRIVING)
    for k in range(1, 20):
        t = 0.02 * k
        publish(rt, t, ASState.DRIVING, pose=False)
        node.step(t)
    cmd = rt.bus.latest(topics.CMD)
    assert cmd.torque_nm == 0.0 and cmd.brake == pytest.approx(ControlParams().stale_brake)


def test_invalid_path_brakes():
    rt, node = make()
    rt.bus.publish(topics.POSE, msgs.VehicleState(0.0, 0.0, 0.0, 0.0, 5.0))
    rt.bus.publish(topics.AS_STATUS, msgs.ASStatus(0.0, ASState.DRIVING, None, EBSState.ARMED))
    rt.bus.publish(
        topics.PATH, msgs.Path(0.0, np.zeros((0, 2)), np.zeros(0), np.zeros(0), valid=False, reason="x")
    )
    node.step(0.0)
    cmd = rt.bus.latest(topics.CMD)
    assert cmd.torque_nm == 0.0 and cmd.brake > 0.0


def test_inspection_sweeps_the_steering():
    rt, node = make()
    mp = MissionParams()
    steers = []
    for k in range(int(5.0 / 0.02)):
        t = 0.02 * k
        publish(rt, t, ASState.DRIVING, v=0.5, speed=1.0, kind="inspection")
        node.step(t)
        steers.append(rt.bus.latest(topics.CMD).steer_rad)
    steers = np.asarray(steers)
    t = np.arange(len(steers)) * 0.02
    expect = mp.inspection_steer_amplitude_rad * np.sin(2 * math.pi * mp.inspection_steer_freq_hz * t)
    assert np.max(np.abs(steers - expect)[t > 0.5]) < 0.02
    assert rt.bus.latest(topics.CMD).torque_nm > 0.0


def test_prediction_moves_the_pose_to_now():
    st = msgs.VehicleState(1.0, 0.0, 0.0, 0.0, 10.0, yaw_rate=0.0)
    p = predict(st, 1.05)
    assert p.x == pytest.approx(0.5) and p.stamp == 1.05


def test_load_split_caps_only_once_the_gated_command_carries_the_shares():
    """The node asks for the axle split at once but keeps the fixed split's caps until CMD_SAFE is seen to
    carry the shares: a safety gate that drops them never leaves an axle overloaded."""
    rt, node = make(torque_split="load")
    publish(rt, 0.0, ASState.DRIVING, y=0.0, v=3.0, speed=20.0)
    node.step(0.0)
    cmd = rt.bus.latest(topics.CMD)
    assert cmd.torque_nm > 0.0 and cmd.rear_torque_share is not None
    assert not node.follower.split_applied
    # a gate that drops the shares: still the fixed split's caps
    rt.bus.publish(topics.CMD_SAFE, msgs.ControlCommand(0.0, cmd.steer_rad, cmd.torque_nm, 0.0, 20.0))
    publish(rt, 0.02, ASState.DRIVING, y=0.0, v=3.0, speed=20.0)
    node.step(0.02)
    fixed_cap = rt.bus.latest(topics.CMD).torque_nm
    assert not node.follower.split_applied
    rt.bus.publish(topics.CMD_SAFE, msgs.ControlCommand(0.02, 0.0, fixed_cap, 0.0, 20.0, 0.6))
    publish(rt, 0.04, ASState.DRIVING, y=0.0, v=3.0, speed=20.0)
    node.step(0.04)
    assert node.follower.split_applied
    assert rt.bus.latest(topics.CMD).torque_nm > 1.3 * fixed_cap


@pytest.mark.parametrize("kind", ["centerline", "raceline"])
def test_understeering_car_off_a_local_path_gets_no_more_speed(kind: str):
    """1.5 m off a local path, cornering away from it at 6.4 m/s^2 with the steering it needs past the front
    tyres' window: the target is held at the car's speed instead of the path's 12 m/s (the raceline's
    profile is left to the MPC and the PID)."""
    rt, node = make()
    rt.bus.publish(topics.POSE, msgs.VehicleState(0.0, 0.0, -1.5, 0.0, 8.0, yaw_rate=-0.8))
    rt.bus.publish(topics.PATH, straight_path(0.0, speed=12.0, kind=kind))
    rt.bus.publish(topics.AS_STATUS, msgs.ASStatus(0.0, ASState.DRIVING, None, EBSState.ARMED))
    node.step(0.0)
    cmd = rt.bus.latest(topics.CMD)
    if kind == "raceline":
        assert cmd.target_speed_mps == pytest.approx(12.0)
        assert node.follower.understeer_lifts == 0
    else:
        assert cmd.target_speed_mps == pytest.approx(8.0)
        assert node.follower.understeer_lifts == 1
    # on the path, the same car accelerates to the path's speed
    rt2, node2 = make()
    rt2.bus.publish(topics.POSE, msgs.VehicleState(0.0, 0.0, 0.0, 0.0, 8.0))
    rt2.bus.publish(topics.PATH, straight_path(0.0, speed=12.0, kind=kind))
    rt2.bus.publish(topics.AS_STATUS, msgs.ASStatus(0.0, ASState.DRIVING, None, EBSState.ARMED))
    node2.step(0.0)
    assert rt2.bus.latest(topics.CMD).target_speed_mps == pytest.approx(12.0)


def test_car_off_a_local_path_at_the_steering_lock_gets_no_more_speed():
    """Found on thin with full perception: past a bend's turn-in, 0.3-0.9 m off the new path and at full lock,
    the car sped up from 2.7 to 6.9 m/s for the path's profile and its circle widened into the outside cones.
    At the lock the car cannot turn tighter: the target is held at its speed, however little it corners."""
    rt, node = make()
    # 1.5 m right of the path, heading away from it: pursuit asks for more than the lock
    rt.bus.publish(topics.POSE, msgs.VehicleState(0.0, 0.0, -1.5, -0.8, 3.0, yaw_rate=0.0))
    rt.bus.publish(topics.PATH, straight_path(0.0, speed=12.0))
    rt.bus.publish(topics.AS_STATUS, msgs.ASStatus(0.0, ASState.DRIVING, None, EBSState.ARMED))
    node.step(0.0)
    cmd = rt.bus.latest(topics.CMD)
    assert cmd.target_speed_mps == pytest.approx(3.0)
    assert node.follower.understeer_lifts == 1


def test_car_staged_off_its_path_at_the_lock_creeps_onto_it():
    """Found on Hairpin (autocross, seed 2): staged 0.23 m off its first path and at full lock, the car was held
    at its speed, 0, for the whole run. The lift holds a standing car at a creep instead."""
    rt, node = make()
    rt.bus.publish(topics.POSE, msgs.VehicleState(0.0, 0.0, -1.5, -0.8, 0.0, yaw_rate=0.0))
    rt.bus.publish(topics.PATH, straight_path(0.0, speed=12.0))
    rt.bus.publish(topics.AS_STATUS, msgs.ASStatus(0.0, ASState.DRIVING, None, EBSState.ARMED))
    node.step(0.0)
    cmd = rt.bus.latest(topics.CMD)
    assert node.follower.understeer_lifts == 1
    assert cmd.target_speed_mps == pytest.approx(1.0)
    assert cmd.torque_nm > 0.0

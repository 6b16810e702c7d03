"""CanNode (AI) and CanVehicleIO (VCU + RES emulator) over a python-can virtual bus, with the SafetyNode."""

from __future__ import annotations

import math
import uuid
from dataclasses import dataclass

import can
import numpy as np
import pytest

from autonomy import topics
from autonomy.clock import SimClock
from autonomy.msgs import (
    ASState,
    ASStatus,
    ConeDetections,
    ControlCommand,
    EBSState,
    Mission,
    MissionStatus,
    Path,
    SteeringAngle,
    VehicleInputs,
    VehicleState,
    WheelSpeeds,
)
from autonomy.runtime import Node, Runtime
from autonomy.safety.node import SafetyNode
from autonomy.vehicle.can import AdsDvCodec, ai2vcu_values
from autonomy.vehicle.io import ActuatorRequest
from autonomy.vehicle.node import CanNode
from autonomy.vehicle.params import CanParams, VehicleParams
from autonomy.vehicle.vcu_emulator import CanVehicleIO

VP = VehicleParams()


def params() -> CanParams:
    return CanParams(enabled=True, interface="virtual", channel=f"test-{uuid.uuid4().hex}")


@dataclass
class Script:
    go_at: tuple[float, ...] = (6.5,)
    estop_at: float | None = None
    silence_at: float | None = None
    torque_nm: float = 400.0
    steer_rad: float = 0.12


class World(Node):
    """The car (a point mass) and its VCU through a VehicleIO, plus the stack's other outputs."""

    name = "world"
    period_s = 0.005
    order = 10

    def __init__(self, io, script: Script) -> None:
        super().__init__()
        self.io, self.s = io, script
        self.v = 0.0
        self.k = 0
        self.reqs: list[ActuatorRequest] = []
        self.sent: list[tuple[VehicleInputs, WheelSpeeds, SteeringAngle]] = []

    async def stop(self) -> None:
        self.io.close()

    def step(self, now: float) -> None:
        s, bus = self.s, self.bus
        req = self.io.actuators(now)
        if req is not None:
            self.reqs.append(req)
            a = -10.0 if req.ebs_trigger else req.torque_nm / 230.0 * 4.0 - req.brake * 9.0
            self.v = max(0.0, self.v + a * self.period_s)
        if s.silence_at is not None and now >= s.silence_at:
            self.io.silence(True)
        if self.k % 2 == 0:
            estop = s.estop_at is not None and now >= s.estop_at
            inputs = VehicleInputs(
                now,
                asms_on=True,
                ts_active=now >= 0.5,
                go=any(g <= now < g + 0.5 for g in s.go_at),
                res_estop=estop,
                ebs_armed=True,
                brakes_engaged=req is None or req.brake >= 0.3,
                mission=Mission.TRACKDRIVE,
                sdc_closed=not estop,
            )
            rpm = self.v / VP.tyre.radius_m * 60 / (2 * math.pi)
            wheels = WheelSpeeds(now, rpm, rpm + 0.4, rpm, rpm)
            steer = SteeringAngle(now, req.steer_rad if req is not None else 0.0)
            self.io.publish_vehicle(now, inputs, wheels, steer)
            self.sent.append((inputs, wheels, steer))
        if self.k % 4 == 0:
            bus.publish(topics.POSE, VehicleState(now, 0.0, 0.0, 0.0, self.v))
            bus.publish(topics.ODOM, VehicleState(now, 0.0, 0.0, 0.0, self.v))
        if self.k % 4 == 1:
            bus.publish(topics.CMD, ControlCommand(now, s.steer_rad, s.torque_nm, 0.0, 10.0))
        if self.k % 20 == 0:
            bus.publish(topics.PATH, Path(now, np.zeros((2, 2)), np.zeros(2), np.zeros(2)))
            bus.publish(topics.CONES, ConeDetections.empty(now))
            bus.publish(topics.MISSION_STATUS, MissionStatus(now, Mission.TRACKDRIVE))
        self.k += 1


class Rec:
    def __init__(self, bus) -> None:
        self.inputs: list[VehicleInputs] = []
        self.status = []
        self.wheels: list[WheelSpeeds] = []
        self.steer: list[SteeringAngle] = []
        bus.on(topics.VEHICLE_INPUTS, lambda _t, m: self.inputs.append(m))
        bus.on(topics.AS_STATUS, lambda _t, m: self.status.append(m))
        bus.on(topics.WHEELS, lambda _t, m: self.wheels.append(m))
        bus.on(topics.STEERING, lambda _t, m: self.steer.append(m))

    def first(self, state: ASState) -> float | None:
        return next((m.stamp for m in self.status if m.state is state), None)


async def closed_loop(script: Script, t_end: float):
    p = params()
    io = CanVehicleIO(p, vehicle=VP)
    rt = Runtime(SimClock())
    world = World(io, script)
    rt.add(world)
    rt.add(SafetyNode())
    can_node = CanNode(p, VP)
    rt.add(can_node)
    rec = Rec(rt.bus)
    await rt.start()
    rt.run_until(t_end)
    return rt, world, can_node, io, rec


async def test_closed_loop_over_can():
    rt, world, node, io, rec = await closed_loop(Script(), 12.0)
    try:
        assert rt.errors == []
        # VEHICLE_INPUTS at 100 Hz, equal to what the world reported (RES running from the first cycles)
        assert len(rec.inputs) == pytest.approx(1200, abs=3)
        sent = {round(i.stamp, 3): i for i, _, _ in world.sent}
        late = [m for m in rec.inputs if m.stamp > 0.1]
        for got in late:
            want = sent[round(got.stamp, 3)]
            assert (got.asms_on, got.ts_active, got.res_estop, got.mission) == (
                want.asms_on,
                want.ts_active,
                want.res_estop,
                want.mission,
            )
            assert got.ebs_armed and got.sdc_closed
        assert node.res.alive(12.0, 0.1) and node.heartbeat_ok
        # the start procedure through the frames: go (RES PDO and GO_SIGNAL) starts the car at 6.5 s
        assert rec.first(ASState.READY) == pytest.approx(0.5, abs=0.02)
        assert rec.first(ASState.DRIVING) == pytest.approx(6.5, abs=0.02)
        # the torque reaches the car after the 3 s drive hold, quantised to 0.1 N m per axle at the motor
        driving = [r for r in world.reqs if r.stamp > 9.6]
        assert driving and all(r.as_state is ASState.DRIVING for r in driving)
        assert all(r.torque_nm == pytest.approx(400.0, abs=0.4) and r.brake == 0.0 for r in driving)
        assert driving[-1].steer_rad == pytest.approx(0.12, abs=math.radians(0.05))
        assert all(r.torque_nm == 0.0 for r in world.reqs if r.stamp < 9.4)
        # wheel speeds (1 rpm) and steering (0.1 deg) arrive as the VCU measured them
        w_sent = {round(w.stamp, 3): w for _, w, _ in world.sent}
        for w in rec.wheels[-50:]:
            ref = w_sent[round(w.stamp, 3)]
            assert abs(w.rpm_fl - ref.rpm_fl) <= 0.5 and abs(w.rpm_fr - ref.rpm_fr) <= 0.5
        assert rec.steer[-1].steer_rad == pytest.approx(0.12, abs=math.radians(0.1))
        assert node.codec.counters.rejected == 0 and io.codec.counters.rejected == 0
        assert not io.comms_lost and rec.status[-1].state is ASState.DRIVING
    finally:
        await rt.stop()


async def test_vcu_silence_is_a_heartbeat_fault_within_50_ms():
    rt, world, node, io, rec = await closed_loop(Script(silence_at=10.0), 11.0)
    try:
        t_em = rec.first(ASState.EMERGENCY)
        assert t_em is not None
        em = next(m for m in rec.status if m.state is ASState.EMERGENCY)
        assert "can_heartbeat_stale" in em.cause
        safety = rt.node("safety")
        (lat,) = safety.fault_latencies
        assert lat.fault == "can_heartbeat_stale" and 0.0 <= lat.latency_s <= 0.05
        assert 10.09 <= t_em <= 10.13
        assert not node.heartbeat_ok and node.heartbeat_losses == 1
        # the AI's e-stop request reaches the VCU, which fires the EBS
        assert any(r.ebs_trigger for r in world.reqs if r.stamp >= t_em)
        assert world.reqs[-1].ebs_trigger and world.reqs[-1].torque_nm == 0.0
    finally:
        await rt.stop()


async def test_res_estop_over_can():
    rt, world, node, io, rec = await closed_loop(Script(estop_at=10.0), 10.5)
    try:
        t_em = rec.first(ASState.EMERGENCY)
        assert t_em is not None and 10.0 <= t_em <= 10.05  # PDO every 30 ms, node cycle 10 ms
        em = next(m for m in rec.status if m.state is ASState.EMERGENCY)
        assert em.cause == "RES e-stop" and "res_estop" in em.faults
    finally:
        await rt.stop()


# ----------------------------------------------------------------------------- emulator against raw frames
def ai_frames(codec: AdsDvCodec, cmd: ControlCommand, state: ASState, handshake: bool) -> list[can.Message]:
    st = ASStatus(0.0, state, Mission.TRACKDRIVE, EBSState.ARMED)
    vals = ai2vcu_values(cmd, st, None, handshake=handshake, vehicle=VP)
    out = [codec.encode(n, v) for n, v in vals.items()]
    out.append(
        codec.encode(
            "VCU2LOG_Status", {"State_ASSI": {ASState.DRIVING: 3, ASState.READY: 2}[state], "State_EBS": 2}
        )
    )
    return out


def inputs(t: float) -> VehicleInputs:
    return VehicleInputs(t, True, True, False, False, True, True, Mission.TRACKDRIVE, True)


@pytest.mark.parametrize("fault", ["silent", "handshake_frozen"])
def test_vcu_watchdog_fires_when_the_ai_falls_silent(fault):
    p = params()
    io = CanVehicleIO(p, vehicle=VP)
    ai = can.Bus(interface="virtual", channel=p.channel, receive_own_messages=False)
    codec = AdsDvCodec()
    try:
        t = 0.0
        hs = False
        cmd = ControlCommand(0.0, 0.0, 300.0, 0.0)
        req = None
        for k in range(200):
            t = round(k * 0.01, 9)
            io.publish_vehicle(t, inputs(t), WheelSpeeds(t, 0, 0, 0, 0), SteeringAngle(t, 0.0))
            if t < 1.0 or fault == "handshake_frozen":
                if t < 1.0:
                    hs = not hs
                for m in ai_frames(codec, cmd, ASState.DRIVING, hs):
                    ai.send(m)
            req = io.actuators(t)
            if t < 1.0:
                assert req is not None and not req.ebs_trigger
                assert req.torque_nm == pytest.approx(300.0, abs=0.4)
            if req is not None and req.ebs_trigger:
                break
        assert req is not None and req.ebs_trigger and io.comms_lost
        assert 1.09 <= t <= 1.12  # last good at 0.99 s, timeout 0.1 s
        assert req.torque_nm == 0.0 and req.brake == 1.0
        # the VCU reports why the shutdown circuit opened
        frames = []
        io.publish_vehicle(t + 0.01, inputs(t), WheelSpeeds(t, 0, 0, 0, 0), SteeringAngle(t, 0.0))
        while (m := ai.recv(timeout=0)) is not None:
            f = codec.decode(m)
            if f is not None and f.name == "VCU2AI_Status":
                frames.append(f)
        assert frames[-1].values["AI_COMMS_LOST"] == 1.0 and frames[-1].values["SHUTDOWN_CAUSE"] == 3.0
        assert frames[-1].values["AS_STATE"] == 4.0
    finally:
        ai.shutdown()
        io.close()


def test_emulator_zero_torque_with_brake_and_outside_running():
    p = params()
    io = CanVehicleIO(p, vehicle=VP)
    ai = can.Bus(interface="virtual", channel=p.channel, receive_own_messages=False)
    codec = AdsDvCodec()
    try:
        # a raw frame set asking for torque and brake at once (an AI breaking the rule): the VCU applies no torque
        ai.send(codec.encode("AI2VCU_Status", {"MISSION_STATUS": 2, "DIRECTION_REQUEST": 1, "HANDSHAKE": 1}))
        ai.send(codec.encode("AI2VCU_Drive_F", {"FRONT_AXLE_TRQ_REQUEST": 100.0}))
        ai.send(codec.encode("AI2VCU_Brake", {"HYD_PRESS_F_REQ_pct": 10.0}))
        req = io.actuators(0.0)
        # front pressure only: the front's share of full brake force (balance 0.65) and a front share of 1
        assert req is not None and req.torque_nm == 0.0 and req.brake == pytest.approx(0.1 * 0.65)
        assert req.brake_front_share == pytest.approx(1.0)
        ai.send(codec.encode("AI2VCU_Brake", {}))
        req = io.actuators(0.01)
        assert req.torque_nm == pytest.approx(350.0)
        ai.send(codec.encode("AI2VCU_Status", {"MISSION_STATUS": 1, "DIRECTION_REQUEST": 1}))
        assert io.actuators(0.02).torque_nm == 0.0
    finally:
        ai.shutdown()
        io.close()


# ------------------------------------------------------------------------------ CanNode against raw frames
class Harness:
    """A CanNode in a runtime, talking to a raw bus the test drives."""

    def __init__(self) -> None:
        self.p = params()
        self.vcu = can.Bus(interface="virtual", channel=self.p.channel, receive_own_messages=False)
        self.codec = AdsDvCodec()
        self.rt = Runtime(SimClock())
        self.node = CanNode(self.p, VP)
        self.rt.add(self.node)
        self.rec = Rec(self.rt.bus)

    def send(self, name: str, values: dict) -> None:
        self.vcu.send(self.codec.encode(name, values))

    def received(self) -> list:
        out = []
        while (m := self.vcu.recv(timeout=0)) is not None:
            f = self.codec.decode(m)
            if f is not None:
                out.append(f)
        return out

    def cycle(self, t_end: float, status: dict, pdo: dict | None) -> None:
        t = self.rt.now()
        while t < t_end - 1e-9:
            t = round(t + 0.01, 9)
            self.send("VCU2AI_Status", status)
            self.send("VCU2AI_Brake", {"STATUS_EBS": 2, "STATUS_BRK": 2})
            if pdo is not None and round(t * 100) % 3 == 0:
                self.send("RES_TPDO", pdo)
            self.rt.run_until(t)


STATUS = {"AS_SWITCH_STATUS": 1, "TS_SWITCH_STATUS": 1, "AMI_STATE": 4, "AS_STATE": 1}


async def test_res_boot_nmt_pdo_and_silence():
    h = Harness()
    await h.rt.start()
    try:
        h.rt.run_until(0.0)
        first = [f for f in h.received() if f.name == "NMT"]
        assert first and first[0].values == {"CMD": 1.0, "NODE_ID": 1.0}
        h.send("RES_Bootup", {"NMT_STATE": 0})
        h.rt.run_until(0.01)
        assert [f.values for f in h.received() if f.name == "NMT"] == [{"CMD": 1.0, "NODE_ID": 1.0}]
        h.cycle(1.0, STATUS, {"ESTOP_STATUS": 0, "K2_SWITCH_GO_STATUS": 0, "RADIO_STRENGTH": 90})
        last = h.rec.inputs[-1]
        assert not last.res_estop and last.asms_on and last.mission is Mission.TRACKDRIVE and last.ebs_armed
        h.cycle(1.3, STATUS, {"ESTOP_STATUS": 0, "K2_SWITCH_GO_STATUS": 1, "RADIO_STRENGTH": 90})
        assert h.rec.inputs[-1].go
        # the RES goes quiet: after res_timeout_s (0.1 s) the inputs report an e-stop
        h.cycle(1.5, STATUS, None)
        lost = [m for m in h.rec.inputs if m.stamp > 1.3 and m.res_estop]
        assert lost and lost[0].stamp == pytest.approx(1.3 + 0.1, abs=0.02)
        # and the node asks the RES to start again once nmt_retry_s has passed
        h.cycle(2.5, STATUS, None)
        assert any(f.name == "NMT" for f in h.received())
    finally:
        await h.rt.stop()
        h.vcu.shutdown()


async def test_handshake_echo_heartbeat_and_stop_frames():
    h = Harness()
    await h.rt.start()
    try:
        for k in range(10):
            hs = k % 2
            h.send("VCU2AI_Status", {**STATUS, "HANDSHAKE": hs})
            h.rt.run_until(round(0.01 * (k + 1), 9))
            echo = [f for f in h.received() if f.name == "AI2VCU_Status"]
            assert echo[-1].values["HANDSHAKE"] == hs
        assert h.node.heartbeat_ok
        h.rt.run_until(0.25)
        assert not h.node.heartbeat_ok and h.node.heartbeat_age_s(0.25) == pytest.approx(0.15)
        n_inputs = len(h.rec.inputs)
        h.rt.run_until(0.5)
        assert len(h.rec.inputs) == n_inputs  # a silent VCU: VEHICLE_INPUTS goes stale
        h.received()
    finally:
        await h.rt.stop()
    final = {f.name: f.values for f in h.received()}
    h.vcu.shutdown()
    assert final["AI2VCU_Brake"]["HYD_PRESS_F_REQ_pct"] == 100.0
    assert final["AI2VCU_Drive_F"]["FRONT_AXLE_TRQ_REQUEST"] == 0.0
    assert h.node.can_bus is None


async def test_bad_vcu_frames_are_counted_and_change_nothing():
    h = Harness()
    await h.rt.start()
    rng = np.random.default_rng(3)
    try:
        h.cycle(0.5, STATUS, {"ESTOP_STATUS": 0, "RADIO_STRENGTH": 90})
        ref = h.rec.inputs[-1]
        for k in range(300):
            kind = k % 3
            if kind == 0:  # wrong length
                h.vcu.send(
                    can.Message(
                        arbitration_id=0x520,
                        data=bytes(rng.integers(0, 256, 5).tolist()),
                        is_extended_id=False,
                    )
                )
            elif kind == 1:  # unknown id
                h.vcu.send(
                    can.Message(
                        arbitration_id=int(rng.integers(0x600, 0x6FF)), data=bytes(8), is_extended_id=False
                    )
                )
            else:  # AS_STATE 9, AMI_STATE 12: out of range
                m = h.codec.message("VCU2AI_Status")
                data = m.encode(
                    {**{s.name: 0 for s in m.signals}, "AS_SWITCH_STATUS": 0, "AS_STATE": 9, "AMI_STATE": 12},
                    scaling=False,
                    strict=False,
                )
                h.vcu.send(can.Message(arbitration_id=0x520, data=data, is_extended_id=False))
        n = len(h.rec.inputs)
        h.rt.run_until(0.6)
        assert len(h.rec.inputs) == n  # no valid VCU2AI_Status among them: nothing published
        c = h.node.codec.counters
        assert (c.malformed, c.unknown, c.out_of_range) == (100, 100, 100)
        h.cycle(0.7, STATUS, {"ESTOP_STATUS": 0, "RADIO_STRENGTH": 90})
        after = h.rec.inputs[-1]
        assert (after.asms_on, after.mission, after.ebs_armed) == (ref.asms_on, ref.mission, ref.ebs_armed)
    finally:
        await h.rt.stop()
        h.vcu.shutdown()

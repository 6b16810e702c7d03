"""The safety node: AS state machine, initial EBS check, watchdogs and the actuation gate in the runtime.

Runtime contract: period ``SafetyParams.period_s`` (0.005 to 0.01 s), order 48 (after control at 45),
shutdown stage 1 (it sends the safe stop).

Reads ``VEHICLE_INPUTS`` (switches, RES, EBS, mission), ``MISSION_STATUS`` (finished), ``CMD``, ``ODOM`` /
``POSE`` / ``WHEELS`` (speed for standstill) and watches the age of ``VEHICLE_INPUTS`` (the CAN heartbeat:
the CAN node publishes it only while VCU2AI_Status frames arrive), ``POSE`` (and its ``valid`` flag),
``PATH`` (an invalid path does not refresh it), ``CONES``, ``ODOM`` (validity, once it exists) and, in AS
Driving, ``CMD``.

Publishes ``AS_STATUS`` and ``CMD_SAFE`` every cycle: the command passes only in AS Driving (after the drive
hold); otherwise zero torque and full brake, and in AS Emergency the steering may follow the command.

Fault policy: the CAN heartbeat and the RES demand the EBS in AS Ready and AS Driving. The control inputs
(pose, path, cones, odom, cmd) demand it in AS Driving; in AS Ready they keep a go from being accepted. The
inspection mission needs no pose, path or cones.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

from autonomy import topics
from autonomy.msgs import ASState, ASStatus, ControlCommand, Mission, VehicleInputs
from autonomy.runtime import Node, Runtime
from autonomy.safety.as_state import ASDecision, ASInputs, ASStateMachine, command_valid, gate_command
from autonomy.safety.ebs import CheckStep, EbsCheck, SimulatedEbs, ebs_state
from autonomy.safety.params import SafetyParams
from autonomy.safety.plausibility import FrozenSignal, SteeringMonitor
from autonomy.safety.watchdog import Watchdog, WatchdogFault
from autonomy.topics import Topic

log = logging.getLogger(__name__)

STANDSTILL_DEBOUNCE_S = 0.1  # [s] a small speed must last this long to end standstill

HEARTBEAT = "can_heartbeat"
CONTROL_CHANNELS = ("pose", "path", "cones")
_WATCHED: tuple[tuple[str, Topic[Any]], ...] = (
    (HEARTBEAT, topics.VEHICLE_INPUTS),
    ("pose", topics.POSE),
    ("odom", topics.ODOM),
    ("path", topics.PATH),
    ("cones", topics.CONES),
    ("cmd", topics.CMD),
)


@dataclass(frozen=True, slots=True)
class FaultLatency:
    """One emergency brake request caused by a fault: ``latency_s = ebs_t - deadline`` [s]."""

    fault: str
    deadline: float
    ebs_t: float

    @property
    def latency_s(self) -> float:
        return self.ebs_t - self.deadline


class SafetyNode(Node):
    """FSG AS state machine, EBS check and watchdogs gating every control command.

    Args:
        params: the safety parameters.
    """

    name = "safety"
    order = 48
    critical = True
    shutdown_stage = 1

    def __init__(self, params: SafetyParams | None = None) -> None:
        super().__init__()
        self.params = params or SafetyParams()
        p = self.params
        self._moving_since: float | None = None
        self._was_standstill = False
        self.period_s = p.period_s
        wd = p.watchdog
        self.machine = ASStateMachine(p)
        self.watchdog = Watchdog(
            {
                HEARTBEAT: wd.vehicle_inputs_s,
                "pose": wd.pose_s,
                "path": wd.path_s,
                "cones": wd.cones_s,
                "odom": wd.pose_s,
                "cmd": wd.cmd_s,
            }
        )
        self.ebs_check = EbsCheck(p.ebs_check)
        self.steering = SteeringMonitor(p.plausibility)
        self._frozen = {
            "imu": FrozenSignal(p.plausibility.frozen_s),
            "wheel_speed": FrozenSignal(p.plausibility.frozen_s),
        }
        self.ebs_sim = SimulatedEbs(p.ebs_check)
        self.faults: tuple[str, ...] = ()
        self.fault_latencies: list[FaultLatency] = []
        self.decision: ASDecision | None = None
        self._last_steer = 0.0
        self._estop_since: float | None = None
        self._fed: dict[str, object] = {}
        self._required_cache: dict[tuple[object, ...], tuple[frozenset[str], frozenset[str]]] = {}

    # ------------------------------------------------------------------------------------- queries
    @property
    def state(self) -> ASState:
        return self.machine.state

    @property
    def max_latency_s(self) -> float | None:
        """Largest measured fault-deadline to EBS-request time [s] (None if no fault caused one)."""
        if not self.fault_latencies:
            return None
        return max(f.latency_s for f in self.fault_latencies)

    # ---------------------------------------------------------------------------------------- step
    def _standstill(self, now: float) -> bool:
        """Standstill from the estimated speed and the wheel speeds, debounced against single-sample blips.

        A speed of 5x the standstill limit ends standstill at once; a smaller one only after it has lasted
        ``STANDSTILL_DEBOUNCE_S`` (the last cycles of a stop and the EBS closing on a crawling car give
        estimate spikes of a few cm/s that are no movement).
        """
        p = self.params
        bus = self.bus
        seen = False
        speed = 0.0
        for topic in (topics.ODOM, topics.POSE):
            st = bus.fresh(topic, now)
            if st is not None and st.valid:
                speed = max(speed, math.hypot(st.vx, st.vy))
                seen = True
        wheels_moving = False
        wh = bus.fresh(topics.WHEELS, now)
        if wh is not None:
            lim = p.standstill_wheel_rpm
            wheels_moving = max(abs(wh.rpm_fl), abs(wh.rpm_fr), abs(wh.rpm_rl), abs(wh.rpm_rr)) >= lim
            seen = True
        if not seen:
            return False
        if speed >= 5.0 * p.standstill_mps:
            self._moving_since = now
            return False
        if speed >= p.standstill_mps or wheels_moving:
            if self._moving_since is None:
                self._moving_since = now
            return now - self._moving_since < STANDSTILL_DEBOUNCE_S and self._was_standstill
        self._moving_since = None
        return True

    def _feed(self) -> None:
        """Feed the watchdog with every message that is new since the last cycle."""
        bus, wd, last = self.bus, self.watchdog, self._fed
        for channel, topic in _WATCHED:
            msg = bus.latest(topic)
            if msg is None or last.get(channel) is msg:
                continue
            last[channel] = msg
            if channel == "path":
                if msg.valid:
                    wd.feed(channel, msg.stamp)
            elif channel == "cmd":
                wd.feed(channel, msg.stamp, command_valid(msg))
            elif channel in ("pose", "odom"):
                wd.feed(channel, msg.stamp, msg.valid)
            else:
                wd.feed(channel, msg.stamp)

    def _required(self, vi: VehicleInputs | None, state: ASState) -> tuple[frozenset[str], frozenset[str]]:
        """(channels whose fault demands the EBS now, channels that only block a go)."""
        key = (
            vi is not None,
            vi.mission if vi is not None else None,
            state is ASState.DRIVING,
            "odom" in self._fed,
        )
        hit = self._required_cache.get(key)
        if hit is not None:
            return hit
        base = {HEARTBEAT} if vi is not None else set()
        control: set[str] = set()
        if vi is None or vi.mission is not Mission.INSPECTION:
            control.update(CONTROL_CHANNELS)
        if "odom" in self._fed:
            control.add("odom")
        out: tuple[frozenset[str], frozenset[str]]
        if state is ASState.DRIVING:
            control.add("cmd")
            out = (frozenset(base | control), frozenset())
        else:
            out = (frozenset(base), frozenset(control))
        self._required_cache[key] = out
        return out

    def step(self, now: float) -> None:
        bus = self.bus
        self._feed()
        vi = bus.latest(topics.VEHICLE_INPUTS)
        prev = self.machine.state
        ebs_ch, block_ch = self._required(vi, prev)
        report = self.watchdog.check(now, ebs_ch | block_ch)
        ebs_faults = [f for f in report.faults if f.channel in ebs_ch]
        blockers = [f for f in report.faults if f.channel in block_ch]
        ms = bus.latest(topics.MISSION_STATUS)
        standstill = self._standstill(now)
        self._was_standstill = standstill
        actuator_faults = self._actuator_faults(now, prev)
        if vi is None:
            inputs = ASInputs(t=now, standstill=standstill)
            self.ebs_check.reset()
        else:
            check = self._run_check(now, vi)
            inputs = ASInputs(
                t=now,
                mission=vi.mission,
                asms_on=vi.asms_on,
                ts_active=vi.ts_active,
                go=vi.go,
                brakes_engaged=vi.brakes_engaged,
                res_estop=vi.res_estop,
                sdc_closed=vi.sdc_closed,
                ebs_armed=vi.ebs_armed,
                checks_ok=check,
                mission_finished=bool(
                    ms is not None and ms.finished and (ms.mission is None or ms.mission == vi.mission)
                ),
                standstill=standstill,
                faults=tuple(f.name for f in ebs_faults) + actuator_faults,
                go_blockers=tuple(f.name for f in blockers),
            )
            if vi.res_estop and self._estop_since is None:
                self._estop_since = vi.stamp
            elif not vi.res_estop:
                self._estop_since = None
        was_activated = self.machine.ebs_activated
        dec = self.machine.step(inputs)
        self.decision = dec
        if dec.ebs_activated and not was_activated:
            self._record_latency(now, ebs_faults, inputs)
        names = [f.name for f in report.faults]
        names.extend(actuator_faults)
        if vi is not None and vi.res_estop:
            names.append("res_estop")
        self.faults = tuple(names)
        self._publish(now, dec, vi)

    def _actuator_faults(self, now: float, state: ASState) -> tuple[str, ...]:
        """Plausibility faults: frozen IMU or wheel speeds, and, in AS Driving, a steering actuator that does
        not follow the command (the actuators are off otherwise)."""
        bus, pp = self.bus, self.params.plausibility
        if not pp.enabled:
            return ()
        out: list[str] = []
        imu = bus.latest(topics.IMU)
        if imu is not None and self._frozen["imu"].update(
            imu.stamp, (imu.ax_mps2, imu.ay_mps2, imu.az_mps2, imu.wx_radps, imu.wy_radps, imu.wz_radps)
        ):
            out.append("imu_frozen")
        wh = bus.latest(topics.WHEELS)
        if wh is not None:
            rpm = (wh.rpm_fl, wh.rpm_fr, wh.rpm_rl, wh.rpm_rr)
            if self._frozen["wheel_speed"].update(wh.stamp, rpm, exempt=not any(rpm)):
                out.append("wheel_speed_frozen")
        mon = self.steering
        if state is not ASState.DRIVING:
            mon.reset()
        else:
            st = bus.fresh(topics.STEERING, now)
            if mon.step(now, st.steer_rad if st is not None else None):
                out.append("steering_actuator")
        for name in out:
            if name not in self.faults:
                detail = f": {mon.error_rad:.3f} rad off the command" if name == "steering_actuator" else ""
                log.error("t=%.3f plausibility fault %s%s", now, name, detail)
        return tuple(out)

    def _run_check(self, now: float, vi: VehicleInputs) -> bool:
        """Run the initial EBS check while a mission is selected with the ASMS on; True once it passed."""
        chk = self.ebs_check
        active = vi.asms_on and vi.mission is not None and vi.mission is not Mission.MANUAL
        status = chk.status
        if not active:
            if status.step is not CheckStep.IDLE:
                chk.reset()
            return False
        if not (status.passed or status.failed):
            sdc_open = status.sdc_open_request or self.machine.ebs_activated
            tank, caliper = self.ebs_sim.step(now, sdc_open, vi.ebs_armed)
            status = chk.step(now, tank, caliper)
        return status.passed

    def _record_latency(self, now: float, ebs_faults: list[WatchdogFault], inputs: ASInputs) -> None:
        cause = self.machine.ebs_cause
        for f in ebs_faults:
            if f.name in cause:
                self.fault_latencies.append(FaultLatency(f.name, f.deadline, now))
                log.warning(
                    "t=%.3f EBS requested %.1f ms after the %s deadline",
                    now,
                    (now - f.deadline) * 1e3,
                    f.name,
                )
        if inputs.res_estop and self._estop_since is not None and "RES" in cause:
            self.fault_latencies.append(FaultLatency("res_estop", self._estop_since, now))

    def _status(self, now: float, dec: ASDecision, vi: VehicleInputs | None) -> ASStatus:
        armed = vi.ebs_armed if vi is not None else False
        return ASStatus(
            stamp=now,
            state=dec.state,
            mission=vi.mission if vi is not None else None,
            ebs=ebs_state(dec.ebs_activated, armed),
            assi=dec.assi,
            buzzer=dec.buzzer,
            cause=dec.cause,
            go=dec.r2d,
            faults=self.faults,
        )

    def _publish(self, now: float, dec: ASDecision, vi: VehicleInputs | None) -> None:
        bus, p = self.bus, self.params
        cmd = bus.fresh(topics.CMD, now, p.watchdog.cmd_s)
        safe = gate_command(
            dec.state,
            cmd,
            now,
            hold=self.machine.drive_hold_active(now),
            steer_in_emergency=p.steer_in_emergency,
            last_steer_rad=self._last_steer,
        )
        self._last_steer = safe.steer_rad
        if dec.state is ASState.DRIVING:
            self.steering.command(now, safe.steer_rad)
        bus.publish(topics.CMD_SAFE, safe)
        bus.publish(topics.AS_STATUS, self._status(now, dec, vi))

    async def stop(self) -> None:
        """Safe stop at shutdown: an AS still ready or driving activates the EBS; full brake, zero torque."""
        rt: Runtime | None = self.rt
        if rt is None:
            return
        now = rt.now()
        vi = self.bus.latest(topics.VEHICLE_INPUTS)
        if self.machine.state in (ASState.READY, ASState.DRIVING):
            self.decision = self.machine.step(
                ASInputs(
                    t=now,
                    mission=vi.mission if vi is not None else None,
                    asms_on=True,
                    ts_active=True,
                    brakes_engaged=True,
                    checks_ok=True,
                    faults=("runtime_shutdown",),
                    standstill=self._standstill(now),
                )
            )
        if self.decision is not None:
            self.bus.publish(topics.CMD_SAFE, ControlCommand(now, self._last_steer, 0.0, 1.0, 0.0))
            self.bus.publish(topics.AS_STATUS, self._status(now, self.decision, vi))

"""The simulator's VCU and RES on a CAN bus, speaking config/fsd.dbc (a :class:`VehicleIO`).

:class:`CanVehicleIO` is what the simulated world uses instead of :class:`DirectVehicleIO` to run the AI's
:class:`autonomy.vehicle.node.CanNode` over real frames (python-can ``virtual`` bus in the simulator):

* ``publish_vehicle`` sends, every ``CanParams.cycle_s``, VCU2AI_Status (HANDSHAKE toggled every frame,
  ASMS/TS switches, go, AS state, AMI mission, fault bits, shutdown cause), VCU2AI_Drive_F/_R, _Steer,
  _Brake (EBS and service brake status), _Speeds (wheel rpm, clamped to 0..1250), _Wheel_counts and
  VCU_STATUS (per-message timeout flags). The RES sends its boot-up frame, waits for the NMT start, then a PDO
  every 30 ms with the e-stop and go buttons of the inputs.
* ``actuators`` drains the AI frames and returns the latest request (total torque and its rear share from
  the two axle torque requests, total brake and its front share from the two pressures), with the VCU's rules applied (torque
  only with the mission running, direction forward and no brake request) and ``ebs_trigger`` set when the AI
  requests the e-stop, reports AS Emergency, or falls silent while ready or driving (no AI2VCU_Status, or its
  HANDSHAKE echo stops following, for ``heartbeat_timeout_s``).
* ``silence(True)`` stops the VCU's frames (fault injection "can_silence"); the RES keeps sending.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import can

from autonomy.msgs import ASState, EBSState, SteeringAngle, VehicleInputs, WheelSpeeds
from autonomy.vehicle.can import (
    AI_TX,
    AMI_CODE,
    AS_STATE_CODE,
    BRK_ENGAGED,
    BRK_RELEASED,
    EBS_CODE,
    LOGGER_TX,
    MAX_AXLE_TORQUE_NM,
    MAX_STEER_DEG,
    MAX_WHEEL_RPM,
    MISSION_RUNNING,
    NMT_START,
    SHUTDOWN_AI_COMMS,
    SHUTDOWN_AI_ESTOP,
    SHUTDOWN_NONE,
    SHUTDOWN_RES,
    SHUTDOWN_SDC,
    AdsDvCodec,
    AiRequestView,
    open_bus,
)
from autonomy.vehicle.io import ActuatorRequest
from autonomy.vehicle.params import CanParams, VehicleParams, brake_pressures, share_or

log = logging.getLogger(__name__)

RES_PDO_PERIOD_S = 0.030
RES_BOOT_RETRY_S = 1.0
MAX_DRAIN = 2000


class CanVehicleIO:
    """The VCU and RES of the simulated car on a CAN bus.

    Args:
        params: bus settings, cycle and timeouts.
        dbc_path: the DBC (default: ``params.dbc``).
        vehicle: gear ratio for the torque conversion (default VehicleParams()).
        can_bus: an open bus to use (default: opened from ``params``; closed by :meth:`close` only then).
    """

    def __init__(
        self,
        params: CanParams,
        dbc_path: str | Path | None = None,
        vehicle: VehicleParams | None = None,
        can_bus: can.BusABC | None = None,
    ) -> None:
        self.params = params
        self.vehicle = vehicle or VehicleParams()
        self.codec = AdsDvCodec(dbc_path if dbc_path is not None else params.dbc, params.res_node_id)
        self._own_bus = can_bus is None
        self.bus = (
            can_bus if can_bus is not None else open_bus(params.interface, params.channel, params.bitrate)
        )
        self.ai = AiRequestView()
        self._silent = False
        self._handshake = False
        self._next_tx: float | None = None
        self._res_operational = False
        self._res_boot_t: float | None = None
        self._res_next_pdo = 0.0
        self._comms_lost = False
        self._pulses = [0.0, 0.0, 0.0, 0.0]
        self._last_wheels_t: float | None = None
        self._request: ActuatorRequest | None = None
        self._closed = False
        self.tx_frames = 0

    # ------------------------------------------------------------------------------------ controls
    def silence(self, on: bool = True) -> None:
        """Stop (or resume) sending the VCU frames."""
        if on != self._silent:
            log.warning("VCU emulator: %s", "silenced" if on else "talking again")
        self._silent = on

    @property
    def silenced(self) -> bool:
        return self._silent

    @property
    def comms_lost(self) -> bool:
        """The VCU's watchdog has declared the AI lost (latched until the ASMS is switched off)."""
        return self._comms_lost

    # ---------------------------------------------------------------------------------------- I/O
    def _send(self, name: str, values: dict[str, float]) -> None:
        msg = self.codec.encode(name, values)
        try:
            self.bus.send(msg)
            self.codec.counters.tx += 1
            self.tx_frames += 1
        except can.CanError as exc:
            self.codec.counters.tx_errors += 1
            log.warning("VCU emulator: send %s failed: %s", name, exc)

    def _drain(self, now: float) -> None:
        accept = set(AI_TX) | set(LOGGER_TX) | {"NMT"}
        for _ in range(MAX_DRAIN):
            msg = self.bus.recv(timeout=0)
            if msg is None:
                break
            frame = self.codec.decode(msg, accept)
            if frame is None:
                continue
            if frame.name == "NMT":
                node = int(frame.values["NODE_ID"])
                if int(frame.values["CMD"]) == NMT_START and node in (0, self.params.res_node_id):
                    if not self._res_operational:
                        log.info("t=%.3f RES: NMT start received, operational", now)
                    self._res_operational = True
                continue
            self.ai.apply(now, frame)

    def _watchdog(self, now: float) -> None:
        ai = self.ai
        if not ai.started or self._comms_lost:
            return
        to = self.params.heartbeat_timeout_s
        last = ai.last_rx.get("AI2VCU_Status")
        silent = last is None or now - last > to + 1e-9
        frozen = ai.handshake_changed_at is None or now - ai.handshake_changed_at > to + 1e-9
        armed = ai.as_state in (ASState.READY, ASState.DRIVING) or ai.mission_status == MISSION_RUNNING
        if armed and (silent or frozen):
            self._comms_lost = True
            log.warning(
                "t=%.3f VCU watchdog: AI comms lost (%s)",
                now,
                "no AI2VCU_Status" if silent else "handshake frozen",
            )

    def _ebs_trigger(self) -> bool:
        return self.ai.estop_request or self.ai.as_state is ASState.EMERGENCY or self._comms_lost

    def _shutdown_cause(self, inputs: VehicleInputs) -> int:
        if inputs.res_estop:
            return SHUTDOWN_RES
        if self.ai.estop_request:
            return SHUTDOWN_AI_ESTOP
        if self._comms_lost:
            return SHUTDOWN_AI_COMMS
        if not inputs.sdc_closed:
            return SHUTDOWN_SDC
        return SHUTDOWN_NONE

    def _integrate_pulses(self, now: float, wheels: WheelSpeeds) -> None:
        dt = 0.0 if self._last_wheels_t is None else max(0.0, now - self._last_wheels_t)
        self._last_wheels_t = now
        ppr = self.params.wheel_pulses_per_rev
        for i, rpm in enumerate((wheels.rpm_fl, wheels.rpm_fr, wheels.rpm_rl, wheels.rpm_rr)):
            if math.isfinite(rpm):
                self._pulses[i] = (self._pulses[i] + abs(rpm) / 60.0 * ppr * dt) % 65536.0

    def publish_vehicle(
        self, now: float, inputs: VehicleInputs, wheels: WheelSpeeds, steering: SteeringAngle
    ) -> None:
        """Send the VCU frames (at ``cycle_s``) and the RES frames for the inputs at ``now`` [s]."""
        if self._closed:
            return
        self._drain(now)
        self._watchdog(now)
        if not inputs.asms_on and self._comms_lost:
            log.info("t=%.3f VCU: ASMS off, AI comms watchdog reset", now)
            self._comms_lost = False
        self._integrate_pulses(now, wheels)
        self._res(now, inputs)
        if self._next_tx is not None and now + 1e-9 < self._next_tx:
            return
        cycle = self.params.cycle_s
        self._next_tx = (
            now + cycle if self._next_tx is None or now - self._next_tx > cycle else self._next_tx + cycle
        )
        if self._silent:
            return
        self._send_vcu(now, inputs, wheels, steering)

    def _send_vcu(
        self, now: float, inputs: VehicleInputs, wheels: WheelSpeeds, steering: SteeringAngle
    ) -> None:
        ai = self.ai
        self._handshake = not self._handshake
        ebs = self._ebs_trigger()
        vcu_state = ASState.EMERGENCY if ebs else (ai.as_state or ASState.OFF)
        ami = AMI_CODE.get(inputs.mission, 0) if inputs.mission is not None else 0
        timeouts = ai.timeouts(now, self.params.heartbeat_timeout_s)
        self._send(
            "VCU2AI_Status",
            {
                "HANDSHAKE": 1.0 if self._handshake else 0.0,
                "AS_SWITCH_STATUS": 1.0 if inputs.asms_on else 0.0,
                "TS_SWITCH_STATUS": 1.0 if inputs.ts_active else 0.0,
                "GO_SIGNAL": 1.0 if inputs.go else 0.0,
                "STEERING_STATUS": 1.0 if vcu_state in (ASState.DRIVING, ASState.EMERGENCY) else 0.0,
                "AS_STATE": float(AS_STATE_CODE[vcu_state]),
                "AMI_STATE": float(ami),
                "FAULT_STATUS": 1.0 if (self._comms_lost or not inputs.ebs_armed) else 0.0,
                "AI_ESTOP_REQUEST": 1.0 if ai.estop_request else 0.0,
                "EBS_FAULT": 0.0 if inputs.ebs_armed else 1.0,
                "AI_COMMS_LOST": 1.0 if self._comms_lost else 0.0,
                "SHUTDOWN_CAUSE": float(self._shutdown_cause(inputs)),
            },
        )
        vp = self.vehicle
        gear = vp.gear_ratio
        req = self._current(now)
        rear_share = share_or(req.rear_torque_share, vp.rear_drive_fraction)
        axle_total = req.torque_nm / gear
        f_req = ai.drive_f.get("FRONT_AXLE_TRQ_REQUEST", 0.0)
        r_req = ai.drive_r.get("REAR_AXLE_TRQ_REQUEST", 0.0)
        self._send(
            "VCU2AI_Drive_F",
            {
                "FRONT_AXLE_TRQ": axle_total * (1.0 - rear_share),
                "FRONT_AXLE_TRQ_REQUEST": f_req,
                "FRONT_AXLE_TRQ_MAX": MAX_AXLE_TORQUE_NM,
            },
        )
        self._send(
            "VCU2AI_Drive_R",
            {
                "REAR_AXLE_TRQ_Nm": axle_total * rear_share,
                "REAR_AXLE_TRQ_REQUEST_Nm": r_req,
                "REAR_AXLE_TRQ_MAX_Nm": MAX_AXLE_TORQUE_NM,
            },
        )
        steer_deg = math.degrees(steering.steer_rad) if math.isfinite(steering.steer_rad) else 0.0
        self._send(
            "VCU2AI_Steer",
            {
                "ANGLE": steer_deg,
                "ANGLE_MAX": MAX_STEER_DEG,
                "ANGLE_REQUEST": ai.steer.get("STEER_REQUEST", 0.0),
            },
        )
        balance = vp.brake_front_fraction
        if ebs:
            pf = pr = 1.0
        else:
            pf, pr = brake_pressures(req.brake, share_or(req.brake_front_share, balance), balance)
        ebs_status = (
            EBSState.TRIGGERED if ebs else (EBSState.ARMED if inputs.ebs_armed else EBSState.UNAVAILABLE)
        )
        self._send(
            "VCU2AI_Brake",
            {
                "HYD_PRESS_F_pct": pf * 100.0,
                "HYD_PRESS_F_REQ_pct": ai.brake.get("HYD_PRESS_F_REQ_pct", 0.0),
                "HYD_PRESS_R_pct": pr * 100.0,
                "HYD_PRESS_R_REQ_pct": ai.brake.get("HYD_PRESS_R_REQ_pct", 0.0),
                "STATUS_BRK": float(BRK_ENGAGED if inputs.brakes_engaged else BRK_RELEASED),
                "STATUS_EBS": float(EBS_CODE[ebs_status]),
            },
        )

        def rpm(x: float) -> float:
            return min(MAX_WHEEL_RPM, max(0.0, x)) if math.isfinite(x) else 0.0

        self._send(
            "VCU2AI_Speeds",
            {
                "FL_WHEEL_SPEED": rpm(wheels.rpm_fl),
                "FR_WHEEL_SPEED": rpm(wheels.rpm_fr),
                "RL_WHEEL_SPEED": rpm(wheels.rpm_rl),
                "RR_WHEEL_SPEED": rpm(wheels.rpm_rr),
            },
        )
        p = self._pulses
        self._send(
            "VCU2AI_Wheel_counts",
            {
                "FL_PULSE_COUNT": math.floor(p[0]),
                "FR_PULSE_COUNT": math.floor(p[1]),
                "RL_PULSE_COUNT": math.floor(p[2]),
                "RR_PULSE_COUNT": math.floor(p[3]),
            },
        )
        self._send(
            "VCU_STATUS",
            {
                "AI2VCU_STATUS_TIMEOUT": float(timeouts["AI2VCU_Status"]),
                "AI2VCU_DRIVE_F_TIMEOUT": float(timeouts["AI2VCU_Drive_F"]),
                "AI2VCU_DRIVE_R_TIMEOUT": float(timeouts["AI2VCU_Drive_R"]),
                "AI2VCU_STEER_TIMEOUT": float(timeouts["AI2VCU_Steer"]),
                "AI2VCU_BRAKE_TIMEOUT": float(timeouts["AI2VCU_Brake"]),
            },
        )

    def _res(self, now: float, inputs: VehicleInputs) -> None:
        if not self._res_operational:
            if self._res_boot_t is None or now - self._res_boot_t >= RES_BOOT_RETRY_S:
                self._res_boot_t = now
                self._send("RES_Bootup", {"NMT_STATE": 0.0})
            self._res_next_pdo = now
            return
        if now + 1e-9 < self._res_next_pdo:
            return
        self._res_next_pdo = max(self._res_next_pdo + RES_PDO_PERIOD_S, now - RES_PDO_PERIOD_S)
        self._send(
            "RES_TPDO",
            {
                "ESTOP_STATUS": 1.0 if inputs.res_estop else 0.0,
                "K2_SWITCH_GO_STATUS": 1.0 if inputs.go else 0.0,
                "K3_SWITCH_STATUS": 0.0,
                "RADIO_STRENGTH": 100.0,
            },
        )

    # -------------------------------------------------------------------------------- actuators
    def _current(self, now: float) -> ActuatorRequest:
        ai = self.ai
        ebs = self._ebs_trigger()
        stamp = ai.last_rx.get("AI2VCU_Status", now)
        brake, front = (1.0, None) if ebs else ai.brake_request(self.vehicle.brake_front_fraction)
        torque = 0.0 if ebs else ai.torque_nm(self.vehicle.gear_ratio)
        return ActuatorRequest(
            stamp=stamp,
            steer_rad=ai.steer_rad(),
            torque_nm=torque,
            brake=brake,
            ebs_trigger=ebs,
            as_state=ai.as_state,
            rear_torque_share=ai.rear_torque_share() if torque > 0.0 else None,
            brake_front_share=front,
        )

    def actuators(self, now: float) -> ActuatorRequest | None:
        """Drain the AI frames; the latest request with the VCU's rules, None before the AI's first frame."""
        if self._closed:
            return self._request
        self._drain(now)
        self._watchdog(now)
        if not self.ai.started:
            return None
        self._request = self._current(now)
        return self._request

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._own_bus:
            self.bus.shutdown()

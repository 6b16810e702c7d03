"""ADS-DV CAN interface: the DBC codec with frame validation, and the mappings between frames and messages.

The message set is ``config/fsd.dbc`` (ADS-DV AI2VCU / VCU2AI frames, VCU_STATUS, the data logger frames and
the RES CANopen frames). :class:`AdsDvCodec` loads it with cantools and

* encodes a message from physical values, clamped to the DBC range (counted as ``clamped``);
* decodes a received frame only if it is a known standard frame of the right length with every signal inside
  its DBC range. Anything else is counted (``unknown``, ``malformed``, ``out_of_range``), logged (rate
  limited) and dropped, so it never reaches a command.

The pure mapping functions turn the stack's messages into signal values and back:

* :func:`ai2vcu_values` (AI side: command, AS status and mission status to AI2VCU frames) and
  :func:`logger_values` (data logger frames);
* :class:`VcuView` (AI side: accumulated VCU2AI frames to VehicleInputs / WheelSpeeds / SteeringAngle) and
  :class:`ResView` (the RES PDO, boot-up and emergency frames);
* :class:`AiRequestView` (VCU side, used by the emulator: AI2VCU frames to an actuator request).

Conventions: axle torque in the frames is taken at the motor shaft, so the wheel torque of an axle is
``axle request x gear_ratio`` (two axles of 195 N m at ratio 3.5 give VehicleParams.max_drive_torque_nm =
1365 N m); motor speed limits are ``axle rpm x gear_ratio``; the torque request is zero whenever a brake
pressure is requested. The command's axle shares set the two torque requests (``rear_torque_share``, capped
at 195 N m per axle with the excess moved to the other axle) and the two hydraulic pressures
(``brake_front_share`` through :func:`~autonomy.vehicle.params.brake_pressures`: equal pressures give the
car's balance ``brake_front_fraction``); without shares the car's fixed split and equal pressures.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.database.can import Database, Message

from autonomy.config import CONFIG_DIR
from autonomy.msgs import (
    ASState,
    ASStatus,
    ControlCommand,
    EBSState,
    Mission,
    MissionStatus,
    SteeringAngle,
    VehicleInputs,
    VehicleState,
    WheelSpeeds,
)
from autonomy.vehicle.params import VehicleParams, brake_from_pressures, brake_pressures, share_or

log = logging.getLogger(__name__)

DEFAULT_DBC = CONFIG_DIR / "fsd.dbc"

#: AS_STATE / State_ASSI codes (0 manual driving is the stack's extension).
AS_STATE_CODE: dict[ASState, int] = {
    ASState.MANUAL: 0,
    ASState.OFF: 1,
    ASState.READY: 2,
    ASState.DRIVING: 3,
    ASState.EMERGENCY: 4,
    ASState.FINISHED: 5,
}
CODE_AS_STATE: dict[int, ASState] = {v: k for k, v in AS_STATE_CODE.items()}
#: AMI_STATE codes of the ADS-DV (8 manual driving is the stack's extension; 7 autonomous demo has no mission).
AMI_CODE: dict[Mission, int] = {
    Mission.ACCELERATION: 1,
    Mission.SKIDPAD: 2,
    Mission.AUTOCROSS: 3,
    Mission.TRACKDRIVE: 4,
    Mission.INSPECTION: 5,
    Mission.EBS_TEST: 6,
    Mission.MANUAL: 8,
}
CODE_AMI: dict[int, Mission] = {v: k for k, v in AMI_CODE.items()}
AMI_AUTONOMOUS_DEMO = 7
EBS_CODE: dict[EBSState, int] = {EBSState.UNAVAILABLE: 1, EBSState.ARMED: 2, EBSState.TRIGGERED: 3}
CODE_EBS: dict[int, EBSState] = {v: k for k, v in EBS_CODE.items()}

MISSION_NOT_SELECTED, MISSION_SELECTED, MISSION_RUNNING, MISSION_FINISHED = 0, 1, 2, 3
DIRECTION_NEUTRAL, DIRECTION_FORWARD, DIRECTION_REVERSE = 0, 1, 2
SHUTDOWN_NONE, SHUTDOWN_RES, SHUTDOWN_AI_ESTOP, SHUTDOWN_AI_COMMS, SHUTDOWN_SDC = 0, 1, 2, 3, 4
BRK_UNAVAILABLE, BRK_RELEASED, BRK_ENGAGED = 0, 1, 2
SERVICE_BRAKE_DISENGAGED, SERVICE_BRAKE_ENGAGED = 1, 2
NMT_START = 1
RES_EMCY_BASE, RES_PDO_BASE, RES_BOOTUP_BASE = 0x080, 0x180, 0x700
RES_MESSAGES = {"RES_EMCY": RES_EMCY_BASE, "RES_TPDO": RES_PDO_BASE, "RES_Bootup": RES_BOOTUP_BASE}

MAX_AXLE_TORQUE_NM = 195.0
MAX_MOTOR_RPM = 4000.0
MAX_STEER_DEG = 21.0
MAX_WHEEL_RPM = 1250.0

AI_TX = ("AI2VCU_Status", "AI2VCU_Drive_F", "AI2VCU_Drive_R", "AI2VCU_Steer", "AI2VCU_Brake")
LOGGER_TX = ("VCU2LOG_Dynamics1", "AI2LOG_Dynamics2", "VCU2LOG_Status")
VCU_TX = (
    "VCU2AI_Status",
    "VCU2AI_Drive_F",
    "VCU2AI_Drive_R",
    "VCU2AI_Steer",
    "VCU2AI_Brake",
    "VCU2AI_Speeds",
    "VCU2AI_Wheel_counts",
    "VCU_STATUS",
)
RES_TX = ("RES_EMCY", "RES_TPDO", "RES_Bootup")


def resolve_dbc(path: str | Path | None = None) -> Path:
    """The DBC file: ``path`` as given if it exists, else relative to the repository root; default fsd.dbc.

    Raises:
        FileNotFoundError: naming the paths tried.
    """
    if path is None:
        return DEFAULT_DBC
    p = Path(path)
    if p.exists():
        return p
    alt = CONFIG_DIR.parent / p
    if alt.exists():
        return alt
    raise FileNotFoundError(f"DBC file not found: {p} (also tried {alt})")


def open_bus(interface: str, channel: str, bitrate: int) -> can.BusABC:
    """A python-can bus: ``virtual`` (tests, simulator) or ``socketcan`` (the car; bitrate set by ip link)."""
    if interface == "virtual":
        return can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    return can.Bus(interface=interface, channel=channel, bitrate=bitrate)


@dataclass(slots=True)
class FrameCounters:
    """Frame statistics: sent, accepted, and dropped by kind."""

    tx: int = 0
    tx_errors: int = 0
    rx: int = 0
    ignored: int = 0
    unknown: int = 0
    malformed: int = 0
    out_of_range: int = 0
    clamped: int = 0

    @property
    def rejected(self) -> int:
        return self.unknown + self.malformed + self.out_of_range

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in self.__slots__}  # type: ignore[attr-defined]


@dataclass(frozen=True, slots=True)
class Frame:
    """A validated, decoded frame: message ``name`` with physical signal ``values``."""

    name: str
    values: dict[str, float]


class AdsDvCodec:
    """cantools codec over the ADS-DV DBC, with validation of every received frame.

    Args:
        dbc_path: the DBC (default config/fsd.dbc).
        res_node_id: CANopen node id of the RES (its frames move by ``node - 1`` from the DBC's node-1 ids).
    """

    def __init__(self, dbc_path: str | Path | None = None, res_node_id: int = 1) -> None:
        if not 1 <= res_node_id <= 127:
            raise ValueError(f"RES node id {res_node_id} outside 1..127")
        self.path = resolve_dbc(dbc_path)
        self.db: Database = cantools.database.load_file(str(self.path), strict=True)  # type: ignore[assignment]
        self.res_node_id = res_node_id
        self.counters = FrameCounters()
        self._by_name: dict[str, Message] = {m.name: m for m in self.db.messages}
        self._ids: dict[str, int] = {}
        for m in self.db.messages:
            if m.name in RES_MESSAGES:
                self._ids[m.name] = RES_MESSAGES[m.name] + res_node_id
            else:
                self._ids[m.name] = m.frame_id
        self._by_id: dict[int, Message] = {self._ids[m.name]: m for m in self.db.messages}
        self._ranges: dict[str, list[tuple[str, float, float, float]]] = {}
        for m in self.db.messages:
            rows = []
            for s in m.signals:
                lo = float(s.minimum) if s.minimum is not None else -math.inf
                hi = float(s.maximum) if s.maximum is not None else math.inf
                rows.append((s.name, lo, hi, float(s.scale)))
            self._ranges[m.name] = rows
        self._bad_logged: dict[str, int] = {}

    def message(self, name: str) -> Message:
        return self._by_name[name]

    def frame_id(self, name: str) -> int:
        """CAN id of message ``name`` (RES frames at the configured node id)."""
        return self._ids[name]

    def name_of(self, frame_id: int) -> str | None:
        m = self._by_id.get(frame_id)
        return m.name if m is not None else None

    def encode(self, name: str, values: Mapping[str, float]) -> can.Message:
        """A frame of message ``name``; missing signals are 0, values are clamped to the DBC range.

        Raises:
            KeyError: unknown message. ValueError: a non-finite value.
        """
        m = self._by_name[name]
        data: dict[str, float] = {}
        for sig, lo, hi, scale in self._ranges[name]:
            v = float(values.get(sig, 0.0))
            if not math.isfinite(v):
                raise ValueError(f"{name}.{sig}: value {v} is not finite")
            if v < lo or v > hi:
                if v < lo - scale / 2 or v > hi + scale / 2:
                    self.counters.clamped += 1
                v = min(hi, max(lo, v))
            data[sig] = v
        payload = m.encode(data, scaling=True, padding=False, strict=False)
        return can.Message(arbitration_id=self._ids[name], data=payload, is_extended_id=False)

    def _bad(self, kind: str, msg: can.Message, detail: str) -> None:
        setattr(self.counters, kind, getattr(self.counters, kind) + 1)
        n = self._bad_logged.get(kind, 0) + 1
        self._bad_logged[kind] = n
        if n <= 10 or n % 1000 == 0:
            log.warning(
                "CAN frame dropped (%s, #%d): id=0x%X dlc=%d data=%s: %s",
                kind,
                n,
                msg.arbitration_id,
                msg.dlc,
                bytes(msg.data).hex(),
                detail,
            )

    def decode(self, msg: can.Message, accept: Collection[str] | None = None) -> Frame | None:
        """Validate and decode a received frame.

        Args:
            msg: the frame.
            accept: message names this receiver uses; other known frames are counted ``ignored``.

        Returns:
            The decoded frame, or None when it is dropped (counted and logged) or ignored.
        """
        if msg.is_error_frame or msg.is_remote_frame:
            self._bad("malformed", msg, "error or remote frame")
            return None
        if msg.is_extended_id:
            self._bad("unknown", msg, "extended id")
            return None
        m = self._by_id.get(msg.arbitration_id)
        if m is None:
            self._bad("unknown", msg, "id not in the DBC")
            return None
        if accept is not None and m.name not in accept:
            self.counters.ignored += 1
            return None
        data = bytes(msg.data)
        if len(data) != m.length or msg.dlc != m.length:
            self._bad("malformed", msg, f"{m.name}: length {len(data)} (dlc {msg.dlc}), expected {m.length}")
            return None
        try:
            raw: Mapping[str, Any] = m.decode(  # type: ignore[assignment]
                data, decode_choices=False, scaling=True, allow_truncated=False
            )
        except Exception as exc:
            self._bad("malformed", msg, f"{m.name}: {exc}")
            return None
        values: dict[str, float] = {}
        for sig, lo, hi, scale in self._ranges[m.name]:
            v = float(raw[sig])
            if not (lo - scale * 1e-3 <= v <= hi + scale * 1e-3):
                self._bad("out_of_range", msg, f"{m.name}.{sig} = {v:g} outside [{lo:g}, {hi:g}]")
                return None
            values[sig] = v
        self.counters.rx += 1
        return Frame(m.name, values)


# ------------------------------------------------------------------------------------------------ AI side
def _kmh(v_mps: float) -> float:
    return max(0.0, v_mps * 3.6) if math.isfinite(v_mps) else 0.0


def _finite(x: float, default: float = 0.0) -> float:
    return float(x) if math.isfinite(x) else default


def mission_status_code(status: ASStatus | None, mission: MissionStatus | None) -> int:
    """MISSION_STATUS of AI2VCU_Status: 0 not selected, 1 selected, 2 running, 3 finished."""
    sel = status.mission if status is not None else (mission.mission if mission is not None else None)
    if sel is None or sel is Mission.MANUAL:
        return MISSION_NOT_SELECTED
    finished = (mission is not None and mission.finished) or (
        status is not None and status.state is ASState.FINISHED
    )
    if finished:
        return MISSION_FINISHED
    if status is not None and status.state is ASState.DRIVING:
        return MISSION_RUNNING
    return MISSION_SELECTED


def motor_speed_limit_rpm(vehicle: VehicleParams) -> float:
    """Motor speed limit [rpm] for the car's top speed: axle (wheel) rpm x gear ratio, at most 4000."""
    return min(MAX_MOTOR_RPM, vehicle.wheel_rpm(vehicle.max_speed_mps) * vehicle.gear_ratio)


def ai2vcu_values(
    cmd: ControlCommand,
    status: ASStatus | None,
    mission: MissionStatus | None,
    *,
    handshake: bool,
    vehicle: VehicleParams,
    speed_mps: float = 0.0,
    cones_actual: int = 0,
    cones_all: int = 0,
) -> dict[str, dict[str, float]]:
    """Signal values of the five AI2VCU frames for one cycle.

    Args:
        cmd: the gated command (CMD_SAFE): total wheel torque [N m], brake 0..1, road-wheel steer [rad].
        status: the AS status (None before the safety node published: treated as AS Off).
        mission: the mission layer's status (laps, finished).
        handshake: the VCU's latest HANDSHAKE bit, echoed.
        vehicle: gear ratio, default torque split, brake balance and top speed.
        speed_mps: the car's speed [m/s]; cones_actual / cones_all: cones seen now / in the map.

    Returns:
        {message name: {signal: value}}.
    """
    state = status.state if status is not None else ASState.OFF
    brake = min(1.0, max(0.0, _finite(cmd.brake, 1.0)))
    balance = vehicle.brake_front_fraction
    pf, pr = brake_pressures(brake, share_or(cmd.brake_front_share, balance), balance)
    f_pct = round(pf * 200.0) / 2.0  # 0.5 % steps
    r_pct = round(pr * 200.0) / 2.0
    if brake > 0.0 and f_pct == 0.0 and r_pct == 0.0:
        f_pct = r_pct = 0.5  # a brake request below one step still releases the drive
    torque = max(0.0, _finite(cmd.torque_nm))
    if f_pct > 0.0 or r_pct > 0.0 or state is not ASState.DRIVING:
        torque = 0.0
    rear = torque * share_or(cmd.rear_torque_share, vehicle.rear_drive_fraction)
    front = torque - rear
    cap = MAX_AXLE_TORQUE_NM * vehicle.gear_ratio
    if rear > cap:
        front, rear = min(front + rear - cap, cap), cap
    elif front > cap:
        front, rear = cap, min(rear + front - cap, cap)
    rpm_max = motor_speed_limit_rpm(vehicle)
    steer_deg = math.degrees(_finite(cmd.steer_rad))
    estop = state is ASState.EMERGENCY
    laps = mission.laps if mission is not None else 0
    return {
        "AI2VCU_Status": {
            "HANDSHAKE": 1.0 if handshake else 0.0,
            "ESTOP_REQUEST": 1.0 if estop else 0.0,
            "MISSION_STATUS": float(mission_status_code(status, mission)),
            "DIRECTION_REQUEST": float(DIRECTION_FORWARD if state is ASState.DRIVING else DIRECTION_NEUTRAL),
            "LAP_COUNTER": float(max(0, laps) % 16),
            "CONES_COUNT_ACTUAL": float(min(255, max(0, cones_actual))),
            "CONES_COUNT_ALL": float(min(65535, max(0, cones_all))),
            "VEH_SPEED_ACTUAL": min(255.0, round(_kmh(speed_mps))),
            "VEH_SPEED_DEMAND": min(255.0, round(_kmh(cmd.target_speed_mps))),
        },
        "AI2VCU_Drive_F": {
            "FRONT_AXLE_TRQ_REQUEST": front / vehicle.gear_ratio,
            "FRONT_MOTOR_SPEED_MAX": rpm_max,
        },
        "AI2VCU_Drive_R": {
            "REAR_AXLE_TRQ_REQUEST": rear / vehicle.gear_ratio,
            "REAR_MOTOR_SPEED_MAX": rpm_max,
        },
        "AI2VCU_Steer": {"STEER_REQUEST": min(MAX_STEER_DEG, max(-MAX_STEER_DEG, steer_deg))},
        "AI2VCU_Brake": {"HYD_PRESS_F_REQ_pct": f_pct, "HYD_PRESS_R_REQ_pct": r_pct},
    }


def logger_values(
    cmd: ControlCommand,
    status: ASStatus | None,
    mission: MissionStatus | None,
    *,
    vehicle: VehicleParams,
    odom: VehicleState | None = None,
    steer_actual_rad: float = 0.0,
    brake_actual_pct: float = 0.0,
    torque_actual_nm: float = 0.0,
    cones_actual: int = 0,
    cones_all: int = 0,
) -> dict[str, dict[str, float]]:
    """Signal values of the data logger frames 0x500 to 0x502.

    Args:
        cmd: the gated command; status: AS status; mission: mission status.
        vehicle: torque limit for the torque percentages.
        odom: the state estimate (speed, ax, ay = vx * yaw rate, yaw rate); None gives zeros.
        steer_actual_rad: measured road-wheel angle [rad]; brake_actual_pct: measured pressure [%];
        torque_actual_nm: applied wheel torque, both axles [N m]; cones_actual / cones_all: cone counts.

    Returns:
        {message name: {signal: value}}.
    """
    state = status.state if status is not None else ASState.OFF
    ebs = status.ebs if status is not None else EBSState.UNAVAILABLE
    sel = status.mission if status is not None else None
    v = odom.speed if odom is not None and odom.valid else 0.0
    ax = _finite(odom.ax) if odom is not None else 0.0
    wz = _finite(odom.yaw_rate) if odom is not None else 0.0
    ay = _finite(odom.vx) * wz if odom is not None else 0.0
    tmax = vehicle.max_drive_torque_nm
    laps = mission.laps if mission is not None else 0
    return {
        "VCU2LOG_Dynamics1": {
            "Speed_actual": min(255.0, round(_kmh(v))),
            "Speed_target": min(255.0, round(_kmh(cmd.target_speed_mps))),
            "Steer_actual": math.degrees(_finite(steer_actual_rad)),
            "Steer_target": math.degrees(_finite(cmd.steer_rad)),
            "Brake_actual_pct": round(_finite(brake_actual_pct)),
            "Brake_target_pct": round(_finite(cmd.brake) * 100.0),
            "Drive_trq_actual_pct": round(100.0 * _finite(torque_actual_nm) / tmax),
            "Drive_trq_target_pct": round(100.0 * _finite(cmd.torque_nm) / tmax),
        },
        "AI2LOG_Dynamics2": {
            "Accel_longitudinal_mps2": ax,
            "Accel_lateral_mps2": ay,
            "Yaw_rate_degps": math.degrees(wz),
        },
        "VCU2LOG_Status": {
            "State_ASSI": float(AS_STATE_CODE[state]),
            "State_EBS": float(EBS_CODE[ebs]),
            "AMI_STATE": float(AMI_CODE.get(sel, 0) if sel is not None and sel is not Mission.MANUAL else 0),
            "State_steering": 1.0 if state in (ASState.DRIVING, ASState.EMERGENCY) else 0.0,
            "State_service_brake": float(
                SERVICE_BRAKE_ENGAGED if cmd.brake > 0 else SERVICE_BRAKE_DISENGAGED
            ),
            "Lap_counter": float(max(0, laps) % 16),
            "Cones_count_actual": float(min(255, max(0, cones_actual))),
            "Cones_count_all": float(min(131071, max(0, cones_all))),
        },
    }


@dataclass(slots=True)
class ResView:
    """The RES as seen on the bus: CANopen state, the latest PDO and any emergency message."""

    booted_at: float | None = None
    last_pdo: float | None = None
    estop: bool = False
    go: bool = False
    k3: bool = False
    radio_pct: float = 0.0
    emcy_code: int = 0

    def apply(self, now: float, frame: Frame) -> None:
        """Take a RES frame received at ``now`` [s]."""
        v = frame.values
        if frame.name == "RES_Bootup":
            self.booted_at = now
        elif frame.name == "RES_TPDO":
            self.last_pdo = now
            self.estop = v["ESTOP_STATUS"] >= 0.5
            self.go = v["K2_SWITCH_GO_STATUS"] >= 0.5
            self.k3 = v["K3_SWITCH_STATUS"] >= 0.5
            self.radio_pct = v["RADIO_STRENGTH"]
        elif frame.name == "RES_EMCY":
            self.emcy_code = int(v["RES_EEC"])
            if self.emcy_code:
                log.warning("RES emergency: code 0x%04X register 0x%02X", self.emcy_code, int(v["RES_ER"]))

    def alive(self, now: float, timeout_s: float) -> bool:
        """The RES sent a PDO within ``timeout_s``."""
        return self.last_pdo is not None and now - self.last_pdo <= timeout_s + 1e-9

    def estop_active(self, now: float, timeout_s: float, required: bool = True) -> bool:
        """E-stop: pressed, a RES emergency, or (when the RES is required) no PDO within ``timeout_s``."""
        if self.emcy_code or (self.estop and self.alive(now, timeout_s)):
            return True
        return required and not self.alive(now, timeout_s)

    def go_active(self, now: float, timeout_s: float) -> bool:
        return self.go and self.alive(now, timeout_s)


@dataclass(slots=True)
class VcuView:
    """The VCU as seen by the AI: the latest values of each VCU2AI frame."""

    status: dict[str, float] = field(default_factory=dict)
    brake: dict[str, float] = field(default_factory=dict)
    speeds: dict[str, float] = field(default_factory=dict)
    steer: dict[str, float] = field(default_factory=dict)
    drive_f: dict[str, float] = field(default_factory=dict)
    drive_r: dict[str, float] = field(default_factory=dict)
    counts: dict[str, float] = field(default_factory=dict)
    timeouts: dict[str, float] = field(default_factory=dict)
    last_status: float | None = None

    _SLOTS = {
        "VCU2AI_Status": "status",
        "VCU2AI_Brake": "brake",
        "VCU2AI_Speeds": "speeds",
        "VCU2AI_Steer": "steer",
        "VCU2AI_Drive_F": "drive_f",
        "VCU2AI_Drive_R": "drive_r",
        "VCU2AI_Wheel_counts": "counts",
        "VCU_STATUS": "timeouts",
    }

    def apply(self, now: float, frame: Frame) -> None:
        """Take a VCU frame received at ``now`` [s]."""
        attr = self._SLOTS.get(frame.name)
        if attr is None:
            return
        setattr(self, attr, frame.values)
        if frame.name == "VCU2AI_Status":
            self.last_status = now

    @property
    def handshake(self) -> bool:
        return self.status.get("HANDSHAKE", 0.0) >= 0.5

    @property
    def as_state(self) -> ASState | None:
        if not self.status:
            return None
        return CODE_AS_STATE.get(int(self.status["AS_STATE"]))

    @property
    def faults(self) -> tuple[str, ...]:
        """Names of the VCU fault flags that are set."""
        return tuple(k for k, v in self.status.items() if k.endswith("_FAULT") and v >= 0.5) + tuple(
            k for k in ("AI_COMMS_LOST", "AI_ESTOP_REQUEST") if self.status.get(k, 0.0) >= 0.5
        )

    def vehicle_inputs(self, stamp: float, res_estop: bool, res_go: bool) -> VehicleInputs:
        """VehicleInputs from the VCU status and brake frames and the RES.

        Args:
            stamp: the message stamp [s].
            res_estop: the RES e-stop (pressed, emergency or lost). res_go: the RES go button.

        Returns:
            The inputs (the RES e-stop also when the VCU names the RES as the shutdown cause); the EBS counts as armed and the brakes as engaged only when a VCU2AI_Brake says so.
        """
        s, b = self.status, self.brake
        cause = int(s.get("SHUTDOWN_CAUSE", SHUTDOWN_NONE))
        ami = int(s.get("AMI_STATE", 0))
        mission = CODE_AMI.get(ami)
        if ami == AMI_AUTONOMOUS_DEMO:
            mission = None
        return VehicleInputs(
            stamp=stamp,
            asms_on=s.get("AS_SWITCH_STATUS", 0.0) >= 0.5,
            ts_active=s.get("TS_SWITCH_STATUS", 0.0) >= 0.5,
            go=s.get("GO_SIGNAL", 0.0) >= 0.5 or res_go,
            res_estop=res_estop or cause == SHUTDOWN_RES,
            ebs_armed=int(b.get("STATUS_EBS", 1)) == EBS_CODE[EBSState.ARMED],
            brakes_engaged=int(b.get("STATUS_BRK", BRK_UNAVAILABLE)) == BRK_ENGAGED,
            mission=mission,
            sdc_closed=cause == SHUTDOWN_NONE,
        )

    def wheel_speeds(self, stamp: float) -> WheelSpeeds | None:
        w = self.speeds
        if not w:
            return None
        return WheelSpeeds(
            stamp, w["FL_WHEEL_SPEED"], w["FR_WHEEL_SPEED"], w["RL_WHEEL_SPEED"], w["RR_WHEEL_SPEED"]
        )

    def steering(self, stamp: float) -> SteeringAngle | None:
        if not self.steer:
            return None
        return SteeringAngle(stamp, math.radians(self.steer["ANGLE"]))

    def brake_pct(self) -> float:
        return max(self.brake.get("HYD_PRESS_F_pct", 0.0), self.brake.get("HYD_PRESS_R_pct", 0.0))

    def torque_nm(self, gear_ratio: float) -> float:
        """Applied wheel torque of both axles [N m] from the VCU's actual axle torques."""
        return (
            self.drive_f.get("FRONT_AXLE_TRQ", 0.0) + self.drive_r.get("REAR_AXLE_TRQ_Nm", 0.0)
        ) * gear_ratio


# ----------------------------------------------------------------------------------------------- VCU side
@dataclass(slots=True)
class AiRequestView:
    """The AI as seen by the VCU: the latest AI2VCU frames and the AS state from the logger status."""

    status: dict[str, float] = field(default_factory=dict)
    drive_f: dict[str, float] = field(default_factory=dict)
    drive_r: dict[str, float] = field(default_factory=dict)
    steer: dict[str, float] = field(default_factory=dict)
    brake: dict[str, float] = field(default_factory=dict)
    logger_status: dict[str, float] = field(default_factory=dict)
    last_rx: dict[str, float] = field(default_factory=dict)
    handshake_changed_at: float | None = None

    _SLOTS = {
        "AI2VCU_Status": "status",
        "AI2VCU_Drive_F": "drive_f",
        "AI2VCU_Drive_R": "drive_r",
        "AI2VCU_Steer": "steer",
        "AI2VCU_Brake": "brake",
        "VCU2LOG_Status": "logger_status",
    }

    def apply(self, now: float, frame: Frame) -> None:
        """Take an AI frame received at ``now`` [s]."""
        attr = self._SLOTS.get(frame.name)
        if attr is None:
            return
        if frame.name == "AI2VCU_Status":
            new_hs = frame.values["HANDSHAKE"] >= 0.5
            if not self.status or (self.status["HANDSHAKE"] >= 0.5) != new_hs:
                self.handshake_changed_at = now
        setattr(self, attr, frame.values)
        self.last_rx[frame.name] = now

    @property
    def started(self) -> bool:
        return bool(self.status)

    @property
    def as_state(self) -> ASState | None:
        if not self.logger_status:
            return None
        return CODE_AS_STATE.get(int(self.logger_status["State_ASSI"]))

    @property
    def estop_request(self) -> bool:
        return self.status.get("ESTOP_REQUEST", 0.0) >= 0.5

    @property
    def mission_status(self) -> int:
        return int(self.status.get("MISSION_STATUS", MISSION_NOT_SELECTED))

    @property
    def direction(self) -> int:
        return int(self.status.get("DIRECTION_REQUEST", DIRECTION_NEUTRAL))

    def brake_fraction(self) -> float:
        """Requested brake 0..1 (the larger of front and rear); full brake before any brake frame."""
        if not self.brake:
            return 1.0
        return max(self.brake["HYD_PRESS_F_REQ_pct"], self.brake["HYD_PRESS_R_REQ_pct"]) / 100.0

    def brake_request(self, balance: float) -> tuple[float, float | None]:
        """Requested total brake 0..1 and its front share from the two pressures (full brake and the car's
        balance before any brake frame).

        Args:
            balance: the car's front share at equal pressures (``VehicleParams.brake_front_fraction``).

        Returns:
            ``(brake, front_share)``; the share is None (the car's balance) without a brake request.
        """
        if not self.brake:
            return 1.0, None
        brake, front = brake_from_pressures(
            self.brake["HYD_PRESS_F_REQ_pct"] / 100.0, self.brake["HYD_PRESS_R_REQ_pct"] / 100.0, balance
        )
        return brake, (front if brake > 0.0 else None)

    def rear_torque_share(self) -> float | None:
        """Rear axle's share of the requested torque (None without a torque request)."""
        f = self.drive_f.get("FRONT_AXLE_TRQ_REQUEST", 0.0)
        r = self.drive_r.get("REAR_AXLE_TRQ_REQUEST", 0.0)
        return r / (f + r) if f + r > 0.0 else None

    def torque_nm(self, gear_ratio: float) -> float:
        """Requested wheel torque of both axles [N m]; zero with a brake request, without a forward
        direction or without the mission running (the VCU's own rules)."""
        if self.brake_fraction() > 0.0 or self.direction != DIRECTION_FORWARD:
            return 0.0
        if self.mission_status != MISSION_RUNNING:
            return 0.0
        f = self.drive_f.get("FRONT_AXLE_TRQ_REQUEST", 0.0)
        r = self.drive_r.get("REAR_AXLE_TRQ_REQUEST", 0.0)
        return (f + r) * gear_ratio

    def steer_rad(self) -> float:
        return math.radians(self.steer.get("STEER_REQUEST", 0.0))

    def timeouts(self, now: float, timeout_s: float) -> dict[str, bool]:
        """Per AI2VCU message: no frame within ``timeout_s`` (only once the AI has started)."""
        out = {}
        for name in AI_TX:
            last = self.last_rx.get(name)
            out[name] = self.started and (last is None or now - last > timeout_s + 1e-9)
        return out

"""The simulated world: the car's dynamics, its sensors, the VCU and RES, the judge and fault injection.

:class:`SimWorld` is one runtime node (order 10, every integration step). It publishes exactly what the car
publishes (sensor topics, and the VCU's inputs through a :class:`~autonomy.vehicle.io.VehicleIO`: either the
in-process bus or CAN frames through the VCU emulator) plus ground truth on separate topics that only
evaluation reads. It takes the safety layer's actuator requests back through the same ``VehicleIO``.

The simulated crew follows the FSG procedure: the mission is selected and the ASMS switched on at t = 0, the
TS is activated at 0.5 s, the RES "go" comes ``go_delay_s`` after the AS first reports AS Ready.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from autonomy import msgs, topics
from autonomy.msgs import ASState, Mission
from autonomy.runtime import Node
from autonomy.sim.dynamics import VehicleSim
from autonomy.sim.judge import Judge
from autonomy.sim.sensors import DelayLine
from autonomy.sim.track import Track
from autonomy.vehicle.io import ActuatorRequest, DirectVehicleIO, VehicleIO

log = logging.getLogger(__name__)

FAULT_KINDS = (
    "res_estop",
    "can_silence",
    "lidar_dropout",
    "camera_dropout",
    "imu_freeze",
    "wheel_speed_freeze",
    "steering_stuck",
)


EBS_TEST_TRIGGER_MPS = 40.0 / 3.6 + 0.3  # the EBS test is triggered at >= 40 km/h (D-rules, IN11.2.3)


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """``KIND@T``: inject fault ``kind`` at sim time ``at_s``."""

    kind: str
    at_s: float

    @staticmethod
    def parse(text: str) -> FaultSpec:
        kind, sep, at = text.partition("@")
        if not sep:
            raise ValueError(f"fault {text!r}: expected KIND@T, e.g. res_estop@20")
        if kind not in FAULT_KINDS:
            raise ValueError(f"fault {text!r}: unknown kind {kind!r} (one of {', '.join(FAULT_KINDS)})")
        try:
            t = float(at)
        except ValueError:
            raise ValueError(f"fault {text!r}: time {at!r} is not a number of seconds") from None
        if not math.isfinite(t) or t < 0:
            raise ValueError(f"fault {text!r}: time must be a finite number >= 0")
        return FaultSpec(kind, t)


@dataclass(slots=True)
class FaultRecord:
    spec: FaultSpec
    reaction_s: float | None = None
    outcome: str = "ignored"
    stop_xy: tuple[float, float] | None = None
    start_xy: tuple[float, float] | None = None
    speed_mps: float | None = None  # the car's speed when the fault hit

    def as_dict(self) -> dict[str, Any]:
        dist = None
        if self.stop_xy is not None and self.start_xy is not None:
            dist = round(math.dist(self.stop_xy, self.start_xy), 3)
        return {
            "kind": self.spec.kind,
            "at_s": self.spec.at_s,
            "reaction_ms": None if self.reaction_s is None else round(self.reaction_s * 1e3, 2),
            "outcome": self.outcome,
            "stop_distance_m": dist,
            "speed_mps": None if self.speed_mps is None else round(self.speed_mps, 3),
        }


@dataclass(slots=True)
class _Rate:
    """Fires every ``period`` seconds of sim time (integer tick counting, no drift)."""

    period: float
    next_t: float = 0.0
    fired: bool = False

    def due(self, t: float) -> bool:
        if t + 1e-9 >= self.next_t:
            self.next_t += self.period
            if self.next_t <= t:  # skipped cycles (wall-clock mode falling behind)
                self.next_t = t + self.period
            self.fired = True
            return True
        self.fired = False
        return False


@dataclass(slots=True)
class TraceRow:
    t: float
    x: float
    y: float
    yaw: float
    v: float
    steer: float


@dataclass(slots=True)
class WorldOptions:
    perception: str = "ideal"  # "ideal": the world publishes noisy GT detections; "full": LiDAR + camera
    camera: bool = True  # render the camera in full mode
    faults: list[FaultSpec] = field(default_factory=list)
    trace: bool = True
    auto_go: bool = True  # the simulated crew presses the RES go; False: wait for press_go() (pit wall)


class SimWorld(Node):
    """Vehicle dynamics, sensors, VCU/RES emulation and the judge, stepped in lockstep."""

    name = "sim"
    order = 10
    shutdown_stage = 2

    def __init__(
        self,
        track: Track,
        settings: Any,
        mission: Mission,
        laps: int,
        seed: int = 0,
        options: WorldOptions | None = None,
        vehicle_io: VehicleIO | None = None,
    ) -> None:
        super().__init__()
        self.track = track
        self.settings = settings
        self.mission = mission
        self.laps = laps
        self.seed = seed
        self.opt = options or WorldOptions()
        self.vp = settings.vehicle
        self.sp = settings.sensors
        self.simp = settings.sim
        self.period_s = self.simp.dt_s
        self.io = vehicle_io
        self.car = VehicleSim(self.vp, track.start_xy[0], track.start_xy[1], track.start_yaw)
        mp = settings.mission(mission)
        self.judge = Judge(track, mission, self.vp, laps, time_limit_s=mp.time_limit_s)
        self.t = 0.0
        self.trace: list[TraceRow] = []
        self.faults = [FaultRecord(f) for f in sorted(self.opt.faults, key=lambda f: f.at_s)]
        self._active_faults: set[str] = set()
        self._req: ActuatorRequest | None = None
        self._as_state: ASState | None = None
        self._ready_since: float | None = None
        self._go_at: float | None = None
        self._ebs = False
        self._ebs_since: float | None = None
        self._frozen: dict[str, Any] = {}
        self._stuck_steer: float | None = None
        self._start_pose = (track.start_xy[0], track.start_xy[1], track.start_yaw)
        self._ebs_official = False
        self._steer_msg: msgs.SteeringAngle | None = None
        self._inputs_msg: msgs.VehicleInputs | None = None
        self._build_sensors()

    # ----------------------------------------------------------------------------------------- setup
    def _build_sensors(self) -> None:
        from autonomy.sim.sensors import IdealPerception, ImuSim, SteeringSim, WheelSpeedSim

        sp, seed = self.sp, self.seed
        cones, colors = self.track.cones_xy, self.track.colors
        self.imu = ImuSim(sp.imu, seed + 1)
        self.wheels = WheelSpeedSim(sp.wheels, seed + 2)
        self.steer_sensor = SteeringSim(sp.steering, seed + 3)
        self.r_imu = _Rate(1.0 / sp.imu.rate_hz)
        self.r_wheels = _Rate(1.0 / sp.wheels.rate_hz)
        self.r_steer = _Rate(1.0 / sp.steering.rate_hz)
        self.r_vcu = _Rate(0.01)
        self.r_gt = _Rate(1.0 / 50.0)
        self.r_judge = _Rate(0.1)
        self.r_trace = _Rate(1.0 / self.simp.trace_rate_hz)
        self.lidar = self.camera = self.ideal = None
        if self.opt.perception == "full":
            from autonomy.sim.camera import CameraSim
            from autonomy.sim.sensors import LidarSim

            self.lidar = LidarSim(sp.lidar, cones, colors, seed + 4)
            self.r_lidar = _Rate(1.0 / sp.lidar.rate_hz)
            if self.opt.camera:
                self.camera = CameraSim(sp.camera, cones, colors, seed + 5)
                self.r_camera = _Rate(1.0 / sp.camera.rate_hz)
        else:
            self.ideal = IdealPerception(sp.ideal, cones, colors, seed + 6)
            self.r_ideal = _Rate(1.0 / sp.ideal.rate_hz)
        self.delay: DelayLine[tuple[Any, Any]] = DelayLine()

    async def start(self, rt: Any) -> None:
        if self.io is None:
            self.io = DirectVehicleIO(self.bus)
        t = rt.now()
        self.t = t
        for r in (self.r_imu, self.r_wheels, self.r_steer, self.r_vcu, self.r_gt, self.r_judge, self.r_trace):
            r.next_t = t
        if self.lidar is not None:
            self.r_lidar.next_t = t
        if self.camera is not None:
            self.r_camera.next_t = t
        if self.ideal is not None:
            self.r_ideal.next_t = t
        gt = msgs.ConeMap(
            t,
            self.track.cones_xy.copy(),
            self.track.colors.copy(),
            np.arange(len(self.track.colors), dtype=np.int32),
            np.zeros((len(self.track.colors), 2, 2)),
            closed=True,
        )
        self.bus.publish(topics.GT_CONES, gt)

    async def stop(self) -> None:
        if self.io is not None:
            self.io.close()

    # ------------------------------------------------------------------------------------------ step
    def step(self, now: float) -> None:
        dt = self.simp.dt_s
        # integrate in whole fixed steps up to ``now``: one step in lockstep, catch-up on the wall clock;
        # world time never runs ahead of ``now`` and never backwards
        n = min(200, int(math.floor((now - self.t) / dt + 1e-6)))
        for _ in range(n):
            self._substep(self.t + dt, dt)

    def _substep(self, t: float, dt: float) -> None:
        self.t = t
        self._apply_faults(t)
        io = self.io
        assert io is not None
        req = io.actuators(t)
        if req is not None:
            self._req = req
            self._on_as_state(t, req.as_state)
        ebs = self._ebs_should_fire(t, req, "res_estop" in self._active_faults)
        if ebs and not self._ebs:
            self._ebs_since = t
            self.judge.on_emergency(t, self.car.x, self.car.y)
        self._ebs = self._ebs or ebs
        r = self._req
        steer_cmd = r.steer_rad if r is not None else 0.0
        torque = r.torque_nm if (r is not None and not self._ebs) else 0.0
        brake = r.brake if r is not None else 1.0
        if self._stuck_steer is not None:
            steer_cmd = self._stuck_steer
        rear = r.rear_torque_share if r is not None else None
        front = r.brake_front_share if r is not None else None
        if dt > 0:
            self.car.step(dt, steer_cmd, torque, brake, self._ebs, rear, front)
            if self.mission is Mission.INSPECTION:
                # jacked up, wheels off the ground: the drivetrain turns, the car does not move
                self.car.set_pose(*self._start_pose)
            elif self.mission is Mission.EBS_TEST and not self._ebs_official and self.car.speed >= EBS_TEST_TRIGGER_MPS:
                # the official presses the RES e-stop once the car is at test speed
                self._ebs_official = True
                self.faults.append(FaultRecord(FaultSpec("res_estop", t)))
        car = self.car
        self.judge.update(t, car.x, car.y, car.yaw, car.speed)
        self._fault_outcomes(t)
        self._publish_sensors(t)

    def _inputs(self, t: float) -> msgs.VehicleInputs:
        manual = self.mission is Mission.MANUAL
        estop = "res_estop" in self._active_faults
        r = self._req
        brakes_engaged = self._ebs or r is None or r.brake >= 0.3
        if self._go_at is None and self._ready_since is not None and self.opt.auto_go:
            self._go_at = self._ready_since + self.simp.go_delay_s
        go = self._go_at is not None and self._go_at <= t < self._go_at + 1.0
        return msgs.VehicleInputs(
            stamp=t,
            asms_on=not manual,
            ts_active=t >= 0.5,
            go=go and not estop,
            res_estop=estop,
            ebs_armed=True,
            brakes_engaged=brakes_engaged,
            mission=self.mission,
            sdc_closed=not estop and not self._ebs,
        )

    def _on_as_state(self, t: float, state: ASState | None) -> None:
        if state is None or state == self._as_state:
            return
        self._as_state = state
        self.judge.on_as_state(t, state)
        if state is ASState.READY and self._ready_since is None:
            self._ready_since = t

    def _ebs_should_fire(self, t: float, req: ActuatorRequest | None, res_estop: bool) -> bool:
        if res_estop:
            return True  # the RES opens the shutdown circuit: hardware path, no software involved
        if req is not None and req.ebs_trigger:
            return True
        last = self._req
        # the VCU's own watchdog: the AI went silent while it was allowed to drive
        return self._as_state is ASState.DRIVING and (last is None or t - last.stamp > 0.2)

    # ---------------------------------------------------------------------------------- crew buttons
    def press_go(self) -> None:
        """The RES "go" button (K2), pressed now; the AS ignores it before 5 s in AS Ready."""
        self._go_at = self.t

    def press_estop(self) -> None:
        """The RES emergency stop: opens the shutdown circuit now."""
        self.faults.append(FaultRecord(FaultSpec("res_estop", self.t)))

    # ---------------------------------------------------------------------------------------- faults
    def _apply_faults(self, t: float) -> None:
        for rec in self.faults:
            kind = rec.spec.kind
            if kind in self._active_faults or t + 1e-9 < rec.spec.at_s:
                continue
            self._active_faults.add(kind)
            rec.start_xy = (self.car.x, self.car.y)
            rec.speed_mps = float(self.car.speed)
            log.warning("fault injected: %s at t=%.3f", kind, t)
            self.bus.publish(topics.FAULT, msgs.Fault(t, kind))
            if kind == "can_silence":
                silence = getattr(self.io, "silence", None)
                if silence is not None:
                    silence(True)
            elif kind == "steering_stuck":
                self._stuck_steer = self.car.steer_rad

    def _fault_outcomes(self, t: float) -> None:
        if not self._active_faults:
            return
        st = self.bus.latest(topics.AS_STATUS)
        for rec in self.faults:
            if rec.spec.kind not in self._active_faults:
                continue
            if rec.reaction_s is None:
                # the EBS that holds a finished car (AS Finished) is no reaction to the fault
                emergency = self._ebs or (
                    st is not None and st.stamp >= rec.spec.at_s and st.state is ASState.EMERGENCY
                )
                degraded = st is not None and st.stamp >= rec.spec.at_s and any(
                    rec.spec.kind.split("_")[0] in f for f in st.faults
                )
                if emergency:
                    when = self._ebs_since if self._ebs_since is not None else t
                    rec.reaction_s = max(0.0, min(when, t) - rec.spec.at_s)
                    rec.outcome = "emergency"
                elif degraded:
                    rec.reaction_s = max(0.0, t - rec.spec.at_s)
                    rec.outcome = "degraded"
            if rec.stop_xy is None and rec.reaction_s is not None and self.car.speed < 0.05:
                rec.stop_xy = (self.car.x, self.car.y)

    # --------------------------------------------------------------------------------------- sensors
    def _publish_sensors(self, t: float) -> None:
        bus, car, delay = self.bus, self.car, self.delay
        io = self.io
        assert io is not None
        # each vehicle sensor at its own rate (config/sensors.yaml); the VCU reports the switches and the
        # latest steering angle with every wheel-speed sample (over CAN the emulator sends at its cycle)
        wheels_due = self.r_wheels.due(t)
        steer_due = self.r_steer.due(t)
        imu_due = self.r_imu.due(t)
        snap = car.state() if (wheels_due or steer_due or imu_due) else None
        if steer_due:
            steer = self.steer_sensor.sample(snap, t)
            if steer is not None:
                self._steer_msg = steer
        if wheels_due:
            wheels = self.wheels.sample(snap, t)
            if "wheel_speed_freeze" in self._active_faults:
                wheels = msgs.WheelSpeeds(t, *self._frozen.setdefault("wheels", wheels)[1:])  # type: ignore[misc]
            if wheels is not None and self._steer_msg is not None:
                # the switches and the RES come with the VCU status frame, every 10 ms (ADS-DV cycle)
                if self.r_vcu.due(t) or self._inputs_msg is None:
                    self._inputs_msg = self._inputs(t)
                io.publish_vehicle(t, self._inputs_msg, wheels, self._steer_msg)
        if imu_due:
            imu = self.imu.sample(snap, t)
            if imu is not None:
                if "imu_freeze" in self._active_faults:
                    f = self._frozen.setdefault("imu", imu)
                    imu = msgs.Imu(t, f.ax_mps2, f.ay_mps2, f.az_mps2, f.wx_radps, f.wy_radps, f.wz_radps)
                delay.push(t + self.sp.imu.latency_s, (topics.IMU, imu))
        # a sensor's rate ticks on through a dropout (``due`` first), it just delivers nothing
        faults = self._active_faults
        if self.ideal is not None and self.r_ideal.due(t) and "lidar_dropout" not in faults:
            det = self.ideal.detect(car.x, car.y, car.yaw, t)
            delay.push(t + self.sp.ideal.latency_s, (topics.CONES, det))
        if self.lidar is not None and self.r_lidar.due(t) and "lidar_dropout" not in faults:
            delay.push(t + self.sp.lidar.latency_s, (topics.LIDAR, self.lidar.scan(car.x, car.y, car.yaw, t)))
        if self.camera is not None and self.r_camera.due(t) and "camera_dropout" not in faults:
            img = self.camera.capture(car.x, car.y, car.yaw, t)
            if img is not None:
                delay.push(t + self.sp.camera.latency_s, (topics.CAMERA, img))
        for topic, msg in delay.pop_ready(t):
            bus.publish(topic, msg)
        if self.r_gt.due(t):
            bus.publish(
                topics.GT_STATE,
                msgs.VehicleState(
                    t, car.x, car.y, car.yaw, car.vx, car.vy, car.yaw_rate, car.ax, car.steer_rad
                ),
            )
        if self.r_judge.due(t):
            bus.publish(topics.JUDGE, self.judge.status(t))
        if self.opt.trace and self.r_trace.due(t):
            fx, fy = car.footprint_center()
            self.trace.append(TraceRow(t, fx, fy, car.yaw, car.speed, car.steer_rad))

    # ---------------------------------------------------------------------------------------- result
    @property
    def as_state(self) -> ASState | None:
        return self._as_state

    def done(self) -> bool:
        """The run is over: the judge has a result and the car is at rest in a final AS state."""
        s = self.judge.summary()
        at_rest = self.car.speed < 0.05
        final = self._as_state in (ASState.FINISHED, ASState.EMERGENCY)
        if s["status"] == "dnf" and at_rest:
            return True
        return bool(final and at_rest and s["status"] != "running")

    def fault_report(self) -> list[dict[str, Any]]:
        return [f.as_dict() for f in self.faults]

"""The AI's CAN node: ADS-DV frames to and from the car's VCU and the RES.

Runtime contract: period ``CanParams.cycle_s`` (10 ms), order 49 (after the safety node at 48, so the frames
carry this cycle's gated command), shutdown stage 2 (vehicle I/O; it sends a last full-brake frame set).

Each step, synchronous and non-blocking:

1. drains the bus (``recv(timeout=0)``) and decodes every frame through :class:`AdsDvCodec` (malformed,
   unknown or out-of-range frames are counted, logged and dropped);
2. publishes ``WHEELS`` (wheel rpm) and ``STEERING`` when their frames arrived, and ``VEHICLE_INPUTS`` when a
   VCU2AI_Status arrived, with ``res_estop`` from the RES PDO (pressed, a RES emergency, or no PDO for
   ``res_timeout_s``) and ``go`` from the VCU's GO_SIGNAL or the RES K2 button; answers a RES boot-up with the
   NMT start;
3. sends the five AI2VCU frames (HANDSHAKE echoes the VCU's bit; torque zero with any brake request) from
   ``CMD_SAFE``, ``AS_STATUS`` and ``MISSION_STATUS``, and every ``logger_cycle_s`` the data logger frames.

CAN heartbeat: VEHICLE_INPUTS is published only while VCU2AI_Status frames arrive, so a silent VCU makes the
topic stale and the safety node's ``can_heartbeat`` watchdog demands the EBS. This node also reports the
heartbeat itself (:meth:`heartbeat_age_s`, :attr:`heartbeat_ok`, logged on loss and recovery).
"""

from __future__ import annotations

import logging
from pathlib import Path

import can

from autonomy import topics
from autonomy.msgs import ControlCommand
from autonomy.runtime import Node, Runtime
from autonomy.vehicle.can import (
    AI_TX,
    LOGGER_TX,
    NMT_START,
    RES_TX,
    VCU_TX,
    AdsDvCodec,
    ResView,
    VcuView,
    ai2vcu_values,
    logger_values,
    open_bus,
)
from autonomy.vehicle.params import CanParams, VehicleParams

log = logging.getLogger(__name__)

MAX_DRAIN = 2000


class CanNode(Node):
    """AI side of the ADS-DV CAN interface.

    Args:
        params: bus settings, cycle and timeouts.
        vehicle: gear ratio, torque split and top speed for the drive frames (default VehicleParams()).
        dbc_path: the DBC (default: ``params.dbc``).
        can_bus: an open bus to use (default: opened from ``params`` at start and shut down at stop).
    """

    name = "can"
    order = 49
    critical = True
    shutdown_stage = 2

    def __init__(
        self,
        params: CanParams | None = None,
        vehicle: VehicleParams | None = None,
        dbc_path: str | Path | None = None,
        can_bus: can.BusABC | None = None,
    ) -> None:
        super().__init__()
        self.params = params or CanParams()
        self.vehicle = vehicle or VehicleParams()
        self.period_s = self.params.cycle_s
        self.codec = AdsDvCodec(
            dbc_path if dbc_path is not None else self.params.dbc, self.params.res_node_id
        )
        self.can_bus = can_bus
        self._own_bus = can_bus is None
        self.vcu = VcuView()
        self.res = ResView()
        self.heartbeat_ok = False
        self.heartbeat_losses = 0
        self._next_logger: float | None = None
        self._nmt_sent_at: float | None = None
        self._accept = set(VCU_TX) | set(RES_TX)

    async def start(self, rt: Runtime) -> None:
        if self.can_bus is None:
            p = self.params
            self.can_bus = open_bus(p.interface, p.channel, p.bitrate)
            log.info("CAN node on %s:%s", p.interface, p.channel)

    async def stop(self) -> None:
        """Send a last frame set with zero torque and full brake, then release the bus."""
        if self.can_bus is None:
            return
        rt = self.rt
        now = rt.now() if rt is not None else 0.0
        last = self.bus.latest(topics.CMD_SAFE) if rt is not None else None
        steer = last.steer_rad if last is not None else 0.0
        try:
            self._transmit(now, ControlCommand(now, steer, 0.0, 1.0, 0.0), logger_now=True)
        except Exception:
            log.exception("CAN node: final safe frames not sent")
        if self._own_bus:
            self.can_bus.shutdown()
            self.can_bus = None

    # ----------------------------------------------------------------------------------- queries
    def heartbeat_age_s(self, now: float) -> float:
        """Time since the last VCU2AI_Status [s] (inf before the first)."""
        last = self.vcu.last_status
        return float("inf") if last is None else now - last

    @property
    def counters(self) -> dict[str, int]:
        return self.codec.counters.as_dict()

    # -------------------------------------------------------------------------------------- step
    def step(self, now: float) -> None:
        self._receive(now)
        self._heartbeat(now)
        cmd = self.bus.latest(topics.CMD_SAFE)
        if cmd is None or now - cmd.stamp > self.params.heartbeat_timeout_s:
            cmd = ControlCommand(now, cmd.steer_rad if cmd is not None else 0.0, 0.0, 1.0, 0.0)
        self._transmit(now, cmd)

    def _send(self, name: str, values: dict[str, float]) -> None:
        assert self.can_bus is not None
        msg = self.codec.encode(name, values)
        try:
            self.can_bus.send(msg)
            self.codec.counters.tx += 1
        except can.CanError as exc:
            self.codec.counters.tx_errors += 1
            if self.codec.counters.tx_errors <= 10:
                log.warning("CAN send %s failed: %s", name, exc)

    def _receive(self, now: float) -> None:
        bus = self.can_bus
        if bus is None:
            return
        got: set[str] = set()
        for _ in range(MAX_DRAIN):
            msg = bus.recv(timeout=0)
            if msg is None:
                break
            frame = self.codec.decode(msg, self._accept)
            if frame is None:
                continue
            got.add(frame.name)
            if frame.name in RES_TX:
                self.res.apply(now, frame)
                if frame.name == "RES_Bootup":
                    self._nmt_start(now)
            else:
                self.vcu.apply(now, frame)
        p = self.params
        if not self.res.alive(now, p.res_timeout_s) and (
            self._nmt_sent_at is None or now - self._nmt_sent_at >= p.nmt_retry_s
        ):
            self._nmt_start(now)
        if "VCU2AI_Speeds" in got:
            wheels = self.vcu.wheel_speeds(now)
            if wheels is not None:
                self.bus.publish(topics.WHEELS, wheels)
        if "VCU2AI_Steer" in got:
            steer = self.vcu.steering(now)
            if steer is not None:
                self.bus.publish(topics.STEERING, steer)
        if "VCU2AI_Status" in got:
            inputs = self.vcu.vehicle_inputs(
                now,
                res_estop=self.res.estop_active(now, p.res_timeout_s, p.res_required),
                res_go=self.res.go_active(now, p.res_timeout_s),
            )
            self.bus.publish(topics.VEHICLE_INPUTS, inputs)

    def _nmt_start(self, now: float) -> None:
        self._nmt_sent_at = now
        self._send("NMT", {"CMD": float(NMT_START), "NODE_ID": float(self.params.res_node_id)})

    def _heartbeat(self, now: float) -> None:
        ok = self.heartbeat_age_s(now) <= self.params.heartbeat_timeout_s + 1e-9
        if ok != self.heartbeat_ok:
            if ok:
                log.info("t=%.3f CAN heartbeat: VCU2AI_Status arriving", now)
            elif self.vcu.last_status is not None:
                self.heartbeat_losses += 1
                log.warning(
                    "t=%.3f CAN heartbeat lost: no VCU2AI_Status for %.3f s", now, self.heartbeat_age_s(now)
                )
        self.heartbeat_ok = ok

    def _transmit(self, now: float, cmd: ControlCommand, logger_now: bool = False) -> None:
        bus = self.bus
        status = bus.latest(topics.AS_STATUS)
        mission = bus.latest(topics.MISSION_STATUS)
        odom = bus.fresh(topics.ODOM, now) or bus.fresh(topics.POSE, now)
        cones = bus.latest(topics.CONES)
        cmap = bus.latest(topics.MAP)
        n_now = len(cones) if cones is not None else 0
        n_all = int(cmap.xy.shape[0]) if cmap is not None else 0
        speed = odom.speed if odom is not None and odom.valid else 0.0
        frames = ai2vcu_values(
            cmd,
            status,
            mission,
            handshake=self.vcu.handshake,
            vehicle=self.vehicle,
            speed_mps=speed,
            cones_actual=n_now,
            cones_all=n_all,
        )
        for name in AI_TX:
            self._send(name, frames[name])
        if logger_now or self._next_logger is None or now + 1e-9 >= self._next_logger:
            self._next_logger = now + self.params.logger_cycle_s
            steer = bus.latest(topics.STEERING)
            logs = logger_values(
                cmd,
                status,
                mission,
                vehicle=self.vehicle,
                odom=odom,
                steer_actual_rad=steer.steer_rad if steer is not None else 0.0,
                brake_actual_pct=self.vcu.brake_pct(),
                torque_actual_nm=self.vcu.torque_nm(self.vehicle.gear_ratio),
                cones_actual=n_now,
                cones_all=n_all,
            )
            for name in LOGGER_TX:
                self._send(name, logs[name])

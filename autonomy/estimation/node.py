"""The estimation stage: EKF odometry + cone SLAM, as a pure :class:`Estimator` and its runtime node.

Timing: sensor messages (IMU, wheel speeds, steering) wait ``reorder_window_s`` in a buffer so that those
of different latencies are fed to the EKF in stamp order; the EKF's output is extrapolated to ``now``. Cone
detections arrive later (perception latency); each is placed with the odometry pose interpolated at its stamp
from a short history, then handed to the SLAM.

Outputs: the odometry-only state (``frame="odom"``: the EKF, never corrected by SLAM; its origin is the
staging pose, so it is the dead-reckoning estimate in map coordinates), the map pose (``T_map_odom`` of the
SLAM applied to it), the cone map with ``closed`` and ``laps``.
"""

from __future__ import annotations

import bisect
import heapq
import logging
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from autonomy import topics
from autonomy.estimation.ekf import OdometryEkf
from autonomy.estimation.params import EstimationParams
from autonomy.estimation.slam import ConeSlam, KnownMap, LapCounter, Pose, compose, save_map
from autonomy.msgs import (
    ConeDetections,
    ConeMap,
    ControlCommand,
    Imu,
    SteeringAngle,
    VehicleState,
    WheelSpeeds,
)
from autonomy.runtime import Node, Runtime
from autonomy.sim.params import SensorsParams
from autonomy.topics import Subscription
from autonomy.vehicle.params import VehicleParams

log = logging.getLogger(__name__)

SensorMsg = Imu | WheelSpeeds | SteeringAngle


class Estimator:
    """EKF + SLAM + lap counting over a stream of messages (no bus, no asyncio).

    Args:
        params: estimation settings.
        vehicle: the car.
        sensors: sensor settings (noise, IMU lever arm).
        initial_pose: staging pose (x [m], y [m], yaw [rad]) in map.
        known_map: a known layout (xy (N, 2), colors (N,)) or ConeMap to localise against (no mapping).
    """

    def __init__(
        self,
        params: EstimationParams,
        vehicle: VehicleParams,
        sensors: SensorsParams,
        initial_pose: Pose = (0.0, 0.0, 0.0),
        known_map: KnownMap | None = None,
    ) -> None:
        self.p = params
        self.initial_pose: Pose = (float(initial_pose[0]), float(initial_pose[1]), float(initial_pose[2]))
        self.ekf = OdometryEkf(params.ekf, vehicle, sensors, self.initial_pose)
        self.slam = ConeSlam(params.slam, self.initial_pose, known_map)
        self.lap_counter = LapCounter(
            self.initial_pose, params.slam.lap_gate_half_width_m, params.slam.lap_min_distance_m
        )
        self._heap: list[tuple[float, int, SensorMsg]] = []
        self._seq = 0
        self._cones: list[tuple[float, int, ConeDetections]] = []
        self._hist_t: list[float] = []
        self._hist_pose: list[Pose] = []
        self.rejected_future = 0
        self.rejected_stale_cones = 0

    # ---------------------------------------------------------------------------------------- input
    def add(self, msg: SensorMsg | ConeDetections, now: float) -> bool:
        """Queue one message received at time ``now`` [s]. Returns False if it was rejected (logged)."""
        stamp = msg.stamp
        if not math.isfinite(stamp) or stamp > now + self.p.max_future_s:
            self.rejected_future += 1
            if self.rejected_future <= 10 or self.rejected_future % 1000 == 0:
                log.warning(
                    "estimation: %s stamped %.3f at t=%.3f (in the future): rejected",
                    type(msg).__name__,
                    stamp,
                    now,
                )
            return False
        self._seq += 1
        if isinstance(msg, ConeDetections):
            bisect.insort(self._cones, (stamp, self._seq, msg))
        elif isinstance(msg, Imu | WheelSpeeds | SteeringAngle):
            heapq.heappush(self._heap, (stamp, self._seq, msg))
        else:
            raise TypeError(
                f"the estimator takes sensor messages and ConeDetections, not {type(msg).__name__}"
            )
        return True

    def set_axle_split(self, cmd: ControlCommand | None) -> None:
        """Take the axle split of the command that reaches the actuators (None: the car's fixed split)."""
        if cmd is None:
            self.ekf.set_axle_split(None, None)
        else:
            self.ekf.set_axle_split(cmd.rear_torque_share, cmd.brake_front_share)

    def add_all(self, msgs: Iterable[SensorMsg | ConeDetections], now: float) -> None:
        """:meth:`add` each message."""
        for m in msgs:
            self.add(m, now)

    # -------------------------------------------------------------------------------------- advance
    def advance(self, now: float) -> None:
        """Process every buffered sensor message older than the reorder window, then the cone frames whose
        stamps the odometry has reached."""
        ekf = self.ekf
        horizon = now - self.p.reorder_window_s
        heap = self._heap
        hist_t, hist_p = self._hist_t, self._hist_pose
        while heap and heap[0][0] <= horizon:
            _, _, msg = heapq.heappop(heap)
            ekf.process(msg)
            t = ekf.t
            if t is not None and (not hist_t or t > hist_t[-1]):
                x, y, yaw = ekf.x[:3].tolist()
                hist_t.append(t)
                hist_p.append((x, y, yaw))
        if ekf.t is None:
            return
        self._feed_cones(now)
        if hist_t:
            mx, my, _ = self.slam.map_pose(hist_p[-1])
            self.lap_counter.update(mx, my)
            cut = bisect.bisect_left(hist_t, hist_t[-1] - self.p.history_s)
            if cut > 256:
                del hist_t[:cut]
                del hist_p[:cut]

    def _feed_cones(self, now: float) -> None:
        t_odom = self.ekf.t
        assert t_odom is not None
        while self._cones and self._cones[0][0] <= t_odom:
            stamp, _, det = self._cones.pop(0)
            pose = self.odom_pose_at(stamp)
            if pose is None:
                self.rejected_stale_cones += 1
                log.warning(
                    "estimation: cone frame stamped %.3f has no odometry (history from %.3f): rejected",
                    stamp,
                    self._hist_t[0] if self._hist_t else float("nan"),
                )
                continue
            self.slam.update(det, pose)
        while self._cones and now - self._cones[0][0] > self.p.history_s:
            stamp, _, _ = self._cones.pop(0)
            self.rejected_stale_cones += 1
            log.warning("estimation: cone frame stamped %.3f waited for odometry too long: dropped", stamp)

    def odom_pose_at(self, t: float) -> Pose | None:
        """Odometry pose interpolated at ``t`` [s] from the history (None outside it)."""
        ht = self._hist_t
        if not ht or t < ht[0] or t > ht[-1] + 1e-9:
            if ht and ht[-1] < t <= ht[-1] + self.p.reorder_window_s + 0.05:
                st = self.ekf.state(t)
                return st.x, st.y, st.yaw
            return None
        i = bisect.bisect_left(ht, t)
        if i == 0 or ht[i] == t:
            return self._hist_pose[i]
        t0, t1 = ht[i - 1], ht[i]
        a = (t - t0) / (t1 - t0)
        p0, p1 = self._hist_pose[i - 1], self._hist_pose[i]
        dyaw = (p1[2] - p0[2] + math.pi) % (2.0 * math.pi) - math.pi
        return p0[0] + a * (p1[0] - p0[0]), p0[1] + a * (p1[1] - p0[1]), p0[2] + a * dyaw

    # --------------------------------------------------------------------------------------- output
    def odom_state(self, now: float) -> VehicleState | None:
        """The odometry-only (dead-reckoning) state extrapolated to ``now``; None before any sensor data."""
        if self.ekf.t is None:
            return None
        return self.ekf.state(now, frame="odom")

    def pose_state(self, now: float) -> VehicleState | None:
        """The SLAM-corrected map state extrapolated to ``now``; None before any sensor data."""
        odom = self.odom_state(now)
        if odom is None:
            return None
        x, y, yaw = compose(self.slam.T_map_odom, (odom.x, odom.y, odom.yaw))
        return VehicleState(
            odom.stamp,
            x,
            y,
            yaw,
            odom.vx,
            odom.vy,
            odom.yaw_rate,
            odom.ax,
            odom.steer_rad,
            valid=odom.valid and not self.slam.lost,
            frame="map",
        )

    @property
    def laps(self) -> int:
        return self.lap_counter.laps

    @property
    def closed(self) -> bool:
        return self.slam.closed

    def cone_map(self, stamp: float) -> ConeMap:
        """The current map, with ``closed`` and ``laps``."""
        return self.slam.cone_map(stamp, self.laps)


class EstimationNode(Node):
    """Runtime node of the estimation stage (200 Hz, after the sensors, before planning).

    Subscribes to IMU, WHEELS, STEERING and CONES (every message); publishes ODOM every step, POSE at
    ``pose_rate_hz`` and MAP at ``map_rate_hz``.

    Args:
        params: estimation settings.
        vehicle: the car.
        sensors: sensor settings.
        initial_pose: the staging pose (x [m], y [m], yaw [rad]) in map (the track frame).
        known_map: a known layout (xy, colors) or ConeMap to localise against (skidpad, acceleration,
            trackdrive on a saved map).
    """

    name = "estimation"
    period_s = 0.005
    order = 30

    def __init__(
        self,
        params: EstimationParams,
        vehicle: VehicleParams,
        sensors: SensorsParams,
        initial_pose: Pose = (0.0, 0.0, 0.0),
        known_map: KnownMap | None = None,
    ) -> None:
        super().__init__()
        self.params = params
        self.estimator = Estimator(params, vehicle, sensors, initial_pose, known_map)
        self._subs: list[Subscription[Any]] = []
        self._next_pose_t = -math.inf
        self._next_map_t = -math.inf
        self._now = 0.0

    async def start(self, rt: Runtime) -> None:
        bus = rt.bus
        self._subs = [
            bus.subscribe(topics.IMU, 400),
            bus.subscribe(topics.WHEELS, 400),
            bus.subscribe(topics.STEERING, 200),
            bus.subscribe(topics.CONES, 50),
        ]

    def step(self, now: float) -> None:
        self._now = now
        est = self.estimator
        for sub in self._subs:
            for msg in sub.drain():
                est.add(msg, now)
        est.set_axle_split(self.bus.latest(topics.CMD_SAFE))
        est.advance(now)
        odom = est.odom_state(now)
        if odom is None:
            return
        self.bus.publish(topics.ODOM, odom)
        if now >= self._next_pose_t - 1e-9:
            pose = est.pose_state(now)
            if pose is not None:
                self.bus.publish(topics.POSE, pose)
            self._next_pose_t = max(self._next_pose_t + 1.0 / self.params.pose_rate_hz, now)
        if now >= self._next_map_t - 1e-9:
            self.bus.publish(topics.MAP, est.cone_map(now))
            self._next_map_t = max(self._next_map_t + 1.0 / self.params.map_rate_hz, now)

    async def stop(self) -> None:
        for sub in self._subs:
            sub.close()
        self._subs = []

    # ------------------------------------------------------------------------------------ accessors
    @property
    def odom_state(self) -> VehicleState | None:
        """The odometry-only (dead-reckoning) estimate at the last step."""
        return self.estimator.odom_state(self._now)

    @property
    def pose_state(self) -> VehicleState | None:
        """The SLAM-corrected map pose at the last step."""
        return self.estimator.pose_state(self._now)

    @property
    def cone_map(self) -> ConeMap:
        return self.estimator.cone_map(self._now)

    @property
    def laps(self) -> int:
        return self.estimator.laps

    @property
    def closed(self) -> bool:
        return self.estimator.closed

    def save_map(self, path: str | Path) -> None:
        """Write the current map (JSON) for a later run on the same layout."""
        save_map(path, self.cone_map)

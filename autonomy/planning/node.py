"""The planning node: cones and pose in, the mission's path (with its speed profile) and status out.

Reads POSE (map frame), MAP (the SLAM map, when it comes), CONES (detections in base_link, merged into a local
memory in the map frame so that planning works without SLAM) and AS_STATUS. Publishes PATH (map frame, the
target speed in ``Path.speed``) and MISSION_STATUS every ``1 / planning.rate_hz``. The mission only advances
in AS Driving. Without a fresh, valid pose nothing is published, so the controller sees a stale path and
brakes.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from autonomy import msgs, topics
from autonomy.clock import WallClock
from autonomy.msgs import Mission
from autonomy.planning.memory import ConeMemory
from autonomy.planning.missions import MissionInput, MissionLogic, make_mission
from autonomy.planning.params import MissionParams, PlanningParams
from autonomy.runtime import Node
from autonomy.vehicle.params import VehicleParams

log = logging.getLogger(__name__)


def cones_to_map(det: msgs.ConeDetections, pose: msgs.VehicleState) -> np.ndarray:
    """Detections (base_link) to the map frame with ``pose`` moved to the detections' stamp.

    Args:
        det: cone detections in base_link.
        pose: the car's pose in the map frame (at ``pose.stamp``).

    Returns:
        (N, 2) cone positions in the map frame [m].
    """
    dt = max(-0.5, min(0.5, det.stamp - pose.stamp))
    yaw = pose.yaw + pose.yaw_rate * dt
    c0, s0 = math.cos(pose.yaw), math.sin(pose.yaw)
    x = pose.x + (pose.vx * c0 - pose.vy * s0) * dt
    y = pose.y + (pose.vx * s0 + pose.vy * c0) * dt
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.asarray(det.xy, dtype=float).reshape(-1, 2)
    return np.column_stack([x + c * p[:, 0] - s * p[:, 1], y + s * p[:, 0] + c * p[:, 1]])


class PlanningNode(Node):
    """Mission logic and path planning at ``planning.rate_hz``."""

    name = "planning"
    order = 40
    shutdown_stage = 0

    def __init__(
        self,
        params: PlanningParams,
        mission: Mission,
        vehicle: VehicleParams,
        mission_params: MissionParams | None = None,
    ) -> None:
        """Args:
        params: planning settings (``settings.planning``).
        mission: the selected mission.
        vehicle: the car (``settings.vehicle``).
        mission_params: the mission's settings (``settings.mission(mission)``; rule values if None).
        """
        super().__init__()
        self.params = params
        self.mission = Mission(mission)
        self.vehicle = vehicle
        self.mission_params = mission_params if mission_params is not None else MissionParams()
        self.period_s = 1.0 / params.rate_hz
        self.logic: MissionLogic = make_mission(self.mission, self.mission_params, params, vehicle)
        self.memory = ConeMemory(params.memory)
        self._cones_stamp: float | None = None
        self.last_output: Any = None

    @classmethod
    def from_settings(cls, settings: Any, mission: Mission) -> PlanningNode:
        """A node configured from the settings tree for ``mission``."""
        return cls(settings.planning, mission, settings.vehicle, settings.mission(mission))

    async def start(self, rt: Any) -> None:
        """On the wall clock the mission's long jobs (the raceline) run on a worker thread: a planning cycle
        never blocks the event loop that also runs control and the CAN heartbeat."""
        self.logic.background_jobs = isinstance(rt.clock, WallClock)

    def update_params(self, params: PlanningParams) -> None:
        """Swap in new (validated) planning settings; they take effect at the next cycle."""
        self.params = params
        self.logic.pp = params
        self.memory.params = params.memory

    def _recent_beyond(self, map_xy: np.ndarray, since: float) -> tuple[np.ndarray, np.ndarray]:
        """The remembered cones seen since ``since`` (``memory.recent_min_hits`` times or more) that no cone of
        the SLAM map lies near.

        SLAM takes a cone into its map after a few sightings in keyframes, so the map ends several metres short
        of what the sensors see ahead; the lane the planner knows, and with it the speed the car can stop from,
        would end there. These cones only extend the known lane (:func:`autonomy.planning.plan_path`'s
        ``seen_xy``): with full perception, merged into the map they moved the path itself (FSS19, seed 0: a
        cone hit at an S-bend that the map alone drives clean), and with two sightings instead of three
        fsds_default lost its lane at the last turn.
        """
        mp = self.params.memory
        xy, cols = self.memory.cones(seen_since=since, min_hits=max(mp.recent_min_hits, mp.min_hits))
        if len(xy) == 0 or len(map_xy) == 0:
            return xy, cols
        d, _ = cKDTree(map_xy).query(xy, distance_upper_bound=mp.assoc_radius_m)
        new = ~np.isfinite(d)
        return xy[new], cols[new]

    def step(self, now: float) -> None:
        bus = self.bus
        p = self.params
        pose = bus.fresh(topics.POSE, now, p.pose_max_age_s)
        det = bus.latest(topics.CONES)
        if det is not None and pose is not None and det.stamp != self._cones_stamp and len(det) > 0:
            self._cones_stamp = det.stamp
            self.memory.add(cones_to_map(det, pose), det.colors, det.color_prob, det.stamp)
        if pose is None or not pose.valid or not all(map(math.isfinite, (pose.x, pose.y, pose.yaw, pose.vx))):
            return
        cmap = bus.fresh(topics.MAP, now, p.map_max_age_s)
        seen_xy, seen_colors = np.zeros((0, 2)), np.zeros(0, np.int8)
        if cmap is not None and len(cmap.xy) >= 4:
            cones_xy = np.asarray(cmap.xy, dtype=float)
            colors = np.asarray(cmap.colors)
            closed, map_laps = bool(cmap.closed), int(cmap.laps)
            seen = self._cones_stamp
            if not closed and p.memory.recent_s > 0.0 and seen is not None and now - seen <= p.map_max_age_s:
                # the cones of the last detection frames (recent_s before the latest one) the map lacks
                seen_xy, seen_colors = self._recent_beyond(cones_xy, seen - p.memory.recent_s)
        else:
            cones_xy, colors = self.memory.cones()
            closed, map_laps = False, None
        status = bus.latest(topics.AS_STATUS)
        state = status.state if status is not None else None
        out = self.logic.update(
            MissionInput(
                stamp=now,
                x=pose.x,
                y=pose.y,
                yaw=pose.yaw,
                v_mps=pose.vx,
                cones_xy=cones_xy,
                colors=colors,
                map_closed=closed,
                map_laps=map_laps,
                as_state=state,
                seen_xy=seen_xy,
                seen_colors=seen_colors,
                yaw_rate=pose.yaw_rate,
            )
        )
        self.last_output = out
        bus.publish(
            topics.PATH,
            msgs.Path(
                stamp=now,
                xy=np.asarray(out.xy, dtype=np.float64),
                curvature=np.asarray(out.curvature, dtype=np.float64),
                speed=np.asarray(out.speed, dtype=np.float64),
                left=np.asarray(out.left, dtype=np.float64).reshape(-1, 2),
                right=np.asarray(out.right, dtype=np.float64).reshape(-1, 2),
                valid=out.valid,
                reason=out.reason,
                kind=out.kind,
                frame="map",
            ),
        )
        bus.publish(topics.MISSION_STATUS, msgs.MissionStatus(now, self.mission, out.finished, out.laps))

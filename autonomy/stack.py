"""Assembly of the autonomy stack: the same nodes on the car and in simulation.

:func:`build_stack` adds the autonomy nodes (perception, estimation, planning, control, safety, and CAN when
enabled) to a runtime; :func:`build_sim` adds the simulated world in front of them; :func:`run_sim` runs a
whole mission headless in lockstep and returns the summary that ``fsd sim`` prints.
"""

from __future__ import annotations

import asyncio
import bisect
import csv
import gc
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from autonomy import topics
from autonomy.clock import SimClock, WallClock
from autonomy.config import Settings
from autonomy.msgs import ASState, Mission
from autonomy.runtime import Runtime
from autonomy.sim.track import Track
from autonomy.sim.world import FaultSpec, SimWorld, WorldOptions

log = logging.getLogger(__name__)

DEFAULT_LAPS = {
    Mission.ACCELERATION: 1,
    Mission.SKIDPAD: 4,
    Mission.AUTOCROSS: 1,
    Mission.TRACKDRIVE: 10,
    Mission.EBS_TEST: 1,
    Mission.INSPECTION: 0,
    Mission.MANUAL: 0,
}


@dataclass(slots=True)
class SimOptions:
    """What ``fsd sim`` takes beyond the track and the mission."""

    seed: int = 0
    laps: int | None = None
    perception: str = "ideal"
    faults: list[FaultSpec] = field(default_factory=list)
    log_path: str | None = None
    can: bool | None = None  # None: as config/server.yaml says
    camera: bool = True
    time_limit_s: float | None = None


def initial_pose(track: Track) -> tuple[float, float, float]:
    """The staging pose the crew sets the car at: the map frame is the track's frame."""
    return (float(track.start_xy[0]), float(track.start_xy[1]), float(track.start_yaw))


def known_layout(track: Track, mission: Mission) -> tuple[np.ndarray, np.ndarray] | None:
    """Skidpad and acceleration are localised against the event's published layout (the track file)."""
    if mission not in (Mission.SKIDPAD, Mission.ACCELERATION):
        return None
    return np.array(track.cones_xy, dtype=float), np.array(track.colors, dtype=np.int8)


def build_stack(
    rt: Runtime,
    settings: Settings,
    mission: Mission,
    *,
    initial: tuple[float, float, float] = (0.0, 0.0, 0.0),
    perception: str = "full",
    known_map: tuple[np.ndarray, np.ndarray] | None = None,
    can: bool = False,
    laps: int | None = None,
) -> None:
    """Add the autonomy nodes, as on the car: perception (full mode), estimation, planning, control, safety."""
    from autonomy.control.node import ControlNode
    from autonomy.estimation.node import EstimationNode
    from autonomy.planning.node import PlanningNode
    from autonomy.safety.node import SafetyNode

    if perception == "full":
        from autonomy.perception.node import PerceptionNode

        rt.add(PerceptionNode(settings.perception, settings.sensors))
    rt.add(
        EstimationNode(
            settings.estimation, settings.vehicle, settings.sensors, initial_pose=initial, known_map=known_map
        )
    )
    mp = settings.mission(mission)
    if laps is not None:
        mp = mp.model_copy(update={"laps": laps})
    rt.add(PlanningNode(settings.planning, mission, settings.vehicle, mp))
    rt.add(ControlNode(settings.control, mp.for_mission(mission), settings.vehicle))
    rt.add(SafetyNode(settings.safety))
    if can:
        from autonomy.vehicle.node import CanNode

        rt.add(CanNode(settings.can, settings.vehicle))


def build_sim(
    settings: Settings,
    track: Track,
    mission: Mission,
    opts: SimOptions,
    clock: SimClock | WallClock | None = None,
) -> tuple[Runtime, SimWorld]:
    """A runtime with the simulated world and the full autonomy stack, ready to start."""
    rt = Runtime(clock if clock is not None else SimClock())
    laps = opts.laps if opts.laps is not None else settings.mission(mission).laps or DEFAULT_LAPS[mission]
    use_can = settings.can.enabled if opts.can is None else opts.can
    vehicle_io = None
    if use_can:
        from autonomy.vehicle.vcu_emulator import CanVehicleIO

        vehicle_io = CanVehicleIO(settings.can, vehicle=settings.vehicle)
    world = SimWorld(
        track,
        settings,
        mission,
        laps,
        seed=opts.seed,
        options=WorldOptions(perception=opts.perception, camera=opts.camera, faults=list(opts.faults)),
        vehicle_io=vehicle_io,
    )
    rt.add(world)
    build_stack(
        rt,
        settings,
        mission,
        initial=initial_pose(track),
        perception=opts.perception,
        known_map=known_layout(track, mission),
        can=use_can,
        laps=laps,
    )
    if opts.log_path:
        from autonomy.record.mcap_log import McapLogger

        rt.add(McapLogger(opts.log_path))
    return rt, world


class _Accuracy:
    """Pose error of the stack's estimate against ground truth, sampled at every published pose, and the
    error of the odometry alone (the EKF's dead reckoning, without SLAM) at the same instants."""

    def __init__(self, rt: Runtime, world: SimWorld) -> None:
        self.world = world
        self.bus = rt.bus
        self.sq: list[float] = []
        self.odom_t: list[float] = []
        self.odom_err: list[float] = []
        rt.bus.on(topics.POSE, self._on_pose)

    def _on_pose(self, _topic: Any, msg: Any) -> None:
        car = self.world.car
        if self.world.car.distance_m <= 0.0:
            return
        self.sq.append((msg.x - car.x) ** 2 + (msg.y - car.y) ** 2)
        odom = self.bus.latest(topics.ODOM)
        if odom is not None:
            self.odom_t.append(msg.stamp)
            self.odom_err.append(math.hypot(odom.x - car.x, odom.y - car.y))

    def pose_rmse(self) -> float | None:
        return round(math.sqrt(float(np.mean(self.sq))), 4) if self.sq else None

    def odom_drift_first_lap(self) -> float | None:
        """Position error of the odometry alone at the end of the first timed lap [m] (None without a lap)."""
        judge = self.world.judge
        t0 = judge.start_time_s
        if t0 is None or not judge.lap_times_s or not self.odom_t:
            return None
        i = bisect.bisect_right(self.odom_t, t0 + judge.lap_times_s[0]) - 1
        return round(self.odom_err[i], 4) if i >= 0 else None


def map_rmse(cone_map: Any, track: Track) -> tuple[float | None, int, int]:
    """RMSE of mapped cones to their nearest true cone, duplicates (true cones matched twice), missing."""
    if cone_map is None or len(cone_map.xy) == 0:
        return None, 0, len(track.cones_xy)
    from scipy.spatial import cKDTree

    tree = cKDTree(track.cones_xy)
    d, idx = tree.query(np.asarray(cone_map.xy, float))
    ok = d < 1.0
    rmse = float(math.sqrt(float(np.mean(d[ok] ** 2)))) if ok.any() else None
    matched = idx[ok]
    dups = int(len(matched) - len(np.unique(matched)))
    return (None if rmse is None else round(rmse, 4)), dups, int(len(track.cones_xy) - len(np.unique(matched)))


def run_sim(settings: Settings, track: Track, mission: Mission, opts: SimOptions | None = None) -> dict[str, Any]:
    """Run ``mission`` on ``track`` headless in lockstep; return the summary (and keep the trace)."""
    return asyncio.run(run_sim_async(settings, track, mission, opts or SimOptions()))


async def run_sim_async(settings: Settings, track: Track, mission: Mission, opts: SimOptions) -> dict[str, Any]:
    wall0 = time.perf_counter()
    rt, world = build_sim(settings, track, mission, opts)
    acc = _Accuracy(rt, world)
    states: list[tuple[float, str]] = []
    rt.bus.on(topics.AS_STATUS, lambda _t, m: states.append((m.stamp, m.state.value)) if (not states or states[-1][1] != m.state.value) else None)
    limit = opts.time_limit_s or settings.sim.time_limit_s
    await rt.start()
    # everything built so far lives for the whole run: keep the cyclic GC from re-scanning it (torch, the
    # settings, the track) in every full collection; the messages of the run are collected as usual
    gc.freeze()
    try:
        t = 0.0
        while t < limit:
            t = rt.run_until(min(limit, t + 0.25))
            if world.done():
                # let the last AS transitions and the judge settle for a moment
                rt.run_until(t + 0.5)
                break
            if mission is Mission.MANUAL and t >= 10.0:
                break
    finally:
        await rt.stop()
        gc.unfreeze()
    wall = time.perf_counter() - wall0
    summary = dict(world.judge.summary())
    cone_map = rt.bus.latest(topics.MAP)
    mrmse, dups, missing = map_rmse(cone_map, track)
    out: dict[str, Any] = {
        "mission": mission.value,
        "track": track.path or track.name,
        "completed": bool(summary.get("completed")),
        "status": summary.get("status"),
        "lap_times_s": [round(x, 3) for x in summary.get("lap_times_s", [])],
        "total_time_s": _r(summary.get("total_time_s")),
        "cones_hit": summary.get("cones_hit", 0),
        "off_course": summary.get("off_course", 0),
        "penalty_s": _r(summary.get("penalty_s")),
        "stopped_in_zone": summary.get("stopped_in_zone"),
        "final_as_state": world.as_state.value if world.as_state else ASState.OFF.value,
        "sim_time_s": round(rt.now(), 3),
        "wall_time_s": round(wall, 3),
        "realtime_factor": round(rt.now() / wall, 2) if wall > 0 else None,
        "latency_ms": rt.latency_summary(),
        "pose_rmse_m": acc.pose_rmse(),
        "odom_drift_lap_m": acc.odom_drift_first_lap(),
        "map_rmse_m": mrmse,
        "map_cones": 0 if cone_map is None else int(len(cone_map.xy)),
        "map_duplicates": dups,
        "map_missing": missing,
        "dnf_reason": summary.get("dnf_reason", ""),
        "best_lap_s": _r(summary.get("best_lap_s")),
        "timed_lap_s": _r(summary.get("timed_lap_s")),
        "perception": opts.perception,
        "seed": opts.seed,
        "as_transitions": states,
        "errors": [f"{t:.3f} {n}: {e}" for t, n, e in rt.errors[:20]],
    }
    if summary.get("stop_distance_m") is not None:
        out["stop_distance_m"] = _r(summary["stop_distance_m"])
    if opts.faults:
        out["faults"] = world.fault_report()
    limit_lap = limit_lap_time(track, settings)
    if limit_lap:
        out["limit_lap_time_s"] = round(limit_lap, 3)
        ref = out["best_lap_s"] if mission is not Mission.SKIDPAD else out["timed_lap_s"]
        if mission is Mission.ACCELERATION:
            ref = out["total_time_s"]
        out["lap_time_ratio"] = round(ref / limit_lap, 3) if ref else None
    out["_trace"] = world.trace
    return out


def limit_lap_time(track: Track, settings: Settings) -> float | None:
    """The quasi-steady-state limit lap time of the default car on this layout (None if unavailable)."""
    try:
        from autonomy.planning.speed_profile import qss_lap_time
    except ImportError:
        return None
    try:
        return float(qss_lap_time(track, settings.vehicle))
    except Exception:  # a layout the limit solver cannot handle is reported without a limit
        log.exception("limit lap time failed for %s", track.name)
        return None


def _r(x: Any, nd: int = 3) -> Any:
    return round(float(x), nd) if isinstance(x, int | float) and x is not None else x


def write_trace(trace: list[Any], path: str | Path) -> None:
    """``t,x,y,yaw,v,steer`` at the trace rate, in the track file's frame, x/y the footprint centre."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "x", "y", "yaw", "v", "steer"])
        for r in trace:
            w.writerow([f"{r.t:.3f}", f"{r.x:.4f}", f"{r.y:.4f}", f"{r.yaw:.5f}", f"{r.v:.4f}", f"{r.steer:.5f}"])


def summary_json(summary: dict[str, Any]) -> str:
    return json.dumps({k: v for k, v in summary.items() if not k.startswith("_")}, indent=2)


def run_replay(settings: Settings, path: str | Path) -> dict[str, Any]:
    """Feed a recorded MCAP log back through the stack (perception when the log has raw sensor data,
    else from its recorded detections) and summarise what the stack produced against the log's ground truth.
    """
    return asyncio.run(_run_replay(settings, Path(path)))


async def _run_replay(settings: Settings, path: Path) -> dict[str, Any]:
    from autonomy.record.replay import DETECTION_TOPICS, SENSOR_TOPICS, ReplayNode, read_log, replay_summary

    info = replay_summary(path)
    have = info["topics"]
    has_lidar = topics.LIDAR.name in have
    first_pose = next((m for name, m in read_log(path, [topics.POSE.name]) if name == topics.POSE.name), None)
    inputs = next((m for n, m in read_log(path, [topics.VEHICLE_INPUTS.name])), None)
    mission = inputs.mission if inputs is not None and inputs.mission is not None else Mission.AUTOCROSS
    initial = (first_pose.x, first_pose.y, first_pose.yaw) if first_pose is not None else (0.0, 0.0, 0.0)
    replay = ReplayNode(path, topics=SENSOR_TOPICS if has_lidar else DETECTION_TOPICS)
    rt = Runtime(SimClock(start=replay.first_time_s))
    rt.add(replay)
    build_stack(rt, settings, mission, initial=initial, perception="full" if has_lidar else "ideal")
    gt = {n: m for n, m in read_log(path, [topics.GT_CONES.name])}
    gt_states = [m for _, m in read_log(path, [topics.GT_STATE.name])]
    errs: list[float] = []
    gt_i = 0

    def on_pose(_t: Any, msg: Any) -> None:
        nonlocal gt_i
        while gt_i + 1 < len(gt_states) and gt_states[gt_i + 1].stamp <= msg.stamp:
            gt_i += 1
        if gt_states:
            g = gt_states[gt_i]
            errs.append((msg.x - g.x) ** 2 + (msg.y - g.y) ** 2)

    rt.bus.on(topics.POSE, on_pose)
    wall0 = time.perf_counter()
    await rt.start()
    try:
        t_end = replay.first_time_s + float(info.get("duration_s") or 0.0) + 1.0
        rt.run_until(t_end, until=lambda: replay.done)
    finally:
        await rt.stop()
    cone_map = rt.bus.latest(topics.MAP)
    out: dict[str, Any] = {
        "log": str(path),
        "mission": mission.value,
        "replayed_topics": sorted(n for n in have if n in {t.name for t in replay.topics}),
        "messages": info["messages"],
        "duration_s": info.get("duration_s"),
        "wall_time_s": round(time.perf_counter() - wall0, 3),
        "perception": "full" if has_lidar else "recorded detections",
        "pose_rmse_m": round(math.sqrt(float(np.mean(errs))), 4) if errs else None,
        "map_cones": 0 if cone_map is None else int(len(cone_map.xy)),
        "latency_ms": rt.latency_summary(),
        "paths": rt.bus.counts.get(topics.PATH.name, 0),
        "errors": [f"{t:.3f} {n}: {e}" for t, n, e in rt.errors[:20]],
    }
    gt_cones = gt.get(topics.GT_CONES.name)
    if gt_cones is not None and cone_map is not None:
        from types import SimpleNamespace

        rmse, dups, missing = map_rmse(cone_map, SimpleNamespace(cones_xy=np.asarray(gt_cones.xy)))  # type: ignore[arg-type]
        out.update(map_rmse_m=rmse, map_duplicates=dups, map_missing=missing)
    return out

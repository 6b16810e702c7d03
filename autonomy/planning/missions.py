"""Mission logic: what path to drive, how fast, when a lap is done and when the mission is finished.

Each mission is a small class with one method, :meth:`MissionLogic.update`, that takes the car's state and the
cones (map frame) and returns the path to publish, with its speed profile, the lap count and whether the
mission is finished. The mission only advances (progress, laps, timers, finishing) while the AS is in AS
Driving; otherwise it keeps planning so the path can be shown, and the controller holds the car.

* acceleration: a straight line fitted to the lane's cones; full speed to the finish line 75 m after the
  start line, then brake to a stop in the stop zone.
* skidpad: the FSG figure-8 (D4) placed on the two circle centres fitted to the cones; right, right, left,
  left, exit; stop. The circles are driven on the tightest line the inner cone ring leaves (shorter laps at
  the same lateral acceleration), joined by clothoid transitions, at ``skidpad_grip_scale`` of the friction
  circle: a known steady circle allows a grip share close to the limit.
* autocross: one lap on the local planner (:func:`autonomy.planning.plan_path`), stop after the finish line.
* trackdrive: ``laps`` laps; after the first lap the minimum-curvature raceline on the closed map; stop after
  the last lap. Laps come from the map when it counts them, else from crossings of the start line.
* EBS test: accelerate straight to the test speed and keep the path; the safety layer's emergency stop ends
  it (a service-brake stop after ``ebs_run_m`` if none comes).
* inspection: the car is jacked up; the path is a short straight with a slow wheel speed, the controller
  sweeps the steering in a sine; after ``inspection_duration_s`` the wheels stop.
* manual: the stack only watches (it plans for display with zero speed and counts laps).

Every mission ends in standstill with ``finished`` set (manual never finishes: the driver ends it). When the
local planner finds no valid path the mission keeps its last safe path and brakes to a stop along it.
"""

from __future__ import annotations

import abc
import logging
import math
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from autonomy.msgs import ASState, ConeColor, Mission
from autonomy.planning.geometry import (
    arc_length,
    discrete_curvature,
    normals,
    point_distances,
    project,
    signed_offsets,
    smooth,
)
from autonomy.planning.params import MissionParams, PlanningParams
from autonomy.planning.path import PlannedPath, plan_path
from autonomy.planning.raceline import (
    Raceline,
    RacelineError,
    min_curvature_raceline,
    reference_from_boundaries,
)
from autonomy.planning.speed_profile import (
    SpeedLimits,
    axle_table,
    budget_speed,
    downforce_per_v2,
    speed_profile,
)
from autonomy.vehicle.params import VehicleParams

log = logging.getLogger(__name__)

_MAX_DEPARTS = 3  # cycles the last path is kept while the only lane found goes elsewhere (0.3 s at 10 Hz)


def _e2() -> np.ndarray:
    return np.zeros((0, 2))


def _e1() -> np.ndarray:
    return np.zeros(0)


@dataclass(frozen=True, slots=True)
class MissionInput:
    """What a mission sees in one planning cycle (map frame).

    Attributes:
        stamp: time [s]; x, y [m], yaw [rad]: car pose; v_mps: speed.
        cones_xy: (N, 2) cones [m]; colors: (N,) ConeColor values.
        map_closed: the SLAM map is closed (loop closure done).
        map_laps: laps the map counted, None when no map counts laps.
        as_state: the AS state (None: unknown, treated as not driving).
        seen_xy: (K, 2) cones the sensors saw just now that ``cones_xy`` (the SLAM map) lacks yet [m];
            seen_colors: (K,) their colours. They only tell how far the lane is known ahead (the exploration
            speed), not where the path goes.
        yaw_rate: the car's yaw rate [rad/s].
    """

    stamp: float
    x: float
    y: float
    yaw: float
    v_mps: float
    cones_xy: np.ndarray = field(default_factory=_e2)
    colors: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    map_closed: bool = False
    map_laps: int | None = None
    as_state: ASState | None = None
    seen_xy: np.ndarray = field(default_factory=_e2)
    seen_colors: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    yaw_rate: float = 0.0

    @property
    def driving(self) -> bool:
        return self.as_state is ASState.DRIVING


@dataclass(frozen=True, slots=True)
class MissionOutput:
    """The path to publish (map frame) and the mission's status.

    Attributes:
        xy: (M, 2) path [m]; curvature: (M,) [1/m]; speed: (M,) target speed [m/s].
        left, right: boundary points [m].
        valid: a path exists (false: brake); reason: why not, or why the car is stopping.
        kind: "centerline", "boundary", "raceline", "mission" or "inspection".
        finished: the mission is done and the car stands still; laps: laps completed.
        stopping: the car is braking to a stop on purpose (end of mission or no new path).
    """

    xy: np.ndarray = field(default_factory=_e2)
    curvature: np.ndarray = field(default_factory=_e1)
    speed: np.ndarray = field(default_factory=_e1)
    left: np.ndarray = field(default_factory=_e2)
    right: np.ndarray = field(default_factory=_e2)
    valid: bool = False
    reason: str = ""
    kind: str = "centerline"
    finished: bool = False
    laps: int = 0
    stopping: bool = False


@dataclass(frozen=True, slots=True)
class _Plan:
    """A mission's geometric plan before the speed profile."""

    xy: np.ndarray
    curvature: np.ndarray
    left: np.ndarray = field(default_factory=_e2)
    right: np.ndarray = field(default_factory=_e2)
    kind: str = "mission"
    v_cap: float = 1.0
    v_end: float | None = 0.0  # speed at the path's end (0: it ends in the unknown)
    v_ref: np.ndarray | None = None  # precomputed speed along the path (raceline), min'ed in
    stop_s: float | None = None  # arc length where the car must stand still
    budgets: bool = True  # apply the planning acceleration budgets (exploration) or the grip share (raceline)
    grip_scale: float | None = None  # without budgets: the grip share (None: the raceline's)
    # the curvature the speed profile sees (None: ``curvature``): the raceline's learnt grip scales it
    speed_curvature: np.ndarray | None = None
    # the profile starts free instead of at the car's speed (a known steady line: the controller closes a speed
    # lost to the tyres' cornering drag instead of the target sinking with the car)
    v_start_free: bool = False


class LapCounter:
    """Counts crossings of the start/finish line in the driving direction.

    The line lies ``line_m`` ahead of the staging pose, perpendicular to the staging heading. The first crossing
    is the start when the car is staged behind the line; a later crossing counts a lap once the car has driven
    ``min_lap_m`` since the last one.
    """

    def __init__(
        self, x0: float, y0: float, yaw0: float, line_m: float, half_width_m: float, min_lap_m: float
    ):
        self.hx, self.hy = math.cos(yaw0), math.sin(yaw0)
        self.lx, self.ly = x0 + line_m * self.hx, y0 + line_m * self.hy
        self.half_width_m = half_width_m
        self.min_lap_m = min_lap_m
        self.started = line_m <= 0.0
        self.laps = 0
        self._prev: float | None = None
        self._since = 0.0
        self._last_xy: tuple[float, float] | None = None

    def along(self, x: Any, y: Any) -> Any:
        """Signed distance of (x, y) past the line [m] (scalars or arrays)."""
        return (x - self.lx) * self.hx + (y - self.ly) * self.hy

    def lateral(self, x: Any, y: Any) -> Any:
        """Signed offset of (x, y) along the line from its middle [m] (scalars or arrays)."""
        return -(x - self.lx) * self.hy + (y - self.ly) * self.hx

    def update(self, x: float, y: float) -> bool:
        """Advance with the car at (x, y); true when this step completed a lap."""
        if self._last_xy is not None:
            self._since += math.hypot(x - self._last_xy[0], y - self._last_xy[1])
        self._last_xy = (x, y)
        a = self.along(x, y)
        lat = self.lateral(x, y)
        crossed = self._prev is not None and self._prev < 0.0 <= a and abs(lat) <= self.half_width_m
        self._prev = a
        if not crossed:
            return False
        if not self.started:
            self.started = True
            self._since = 0.0
            return False
        if self._since < self.min_lap_m:
            return False
        self.laps += 1
        self._since = 0.0
        return True


class MissionLogic(abc.ABC):
    """Base of the missions: speed profile, stop points, last safe path, the finished flag.

    Subclasses implement :meth:`_plan` (the geometry) and :meth:`_advance` (progress and finishing, called
    only in AS Driving).
    """

    mission: Mission = Mission.AUTOCROSS

    def __init__(self, params: MissionParams, planning: PlanningParams, vehicle: VehicleParams) -> None:
        self.mp = params.for_mission(self.mission)
        self.pp = planning
        self.vp = vehicle
        self.start: tuple[float, float, float] | None = None
        self.finished = False
        self.laps = 0
        self.stop_xy: np.ndarray | None = None
        self.stop_reason = ""
        self.driven_m = 0.0
        self._last_xy: tuple[float, float] | None = None
        self._last_safe: _Plan | None = None
        self._t_drive0: float | None = None
        # long computations (the raceline) run on a worker thread: set by a planning node on the wall clock,
        # where a blocked event loop would starve control and the CAN heartbeat; lockstep runs stay in-line
        # and deterministic
        self.background_jobs = False

    # ----------------------------------------------------------------------------------- interface
    def update(self, inp: MissionInput) -> MissionOutput:
        """One planning cycle.

        Args:
            inp: the car's state and the cones, map frame.

        Returns:
            The path with its speed profile and the mission status.
        """
        if self.start is None:
            self.start = (inp.x, inp.y, inp.yaw)
            # the budgeted profiles' per-axle limits (tens of milliseconds to tabulate): before the car moves
            axle_table(self.vp, self.pp.speed.grip_scale, self.mp.torque_split or "fixed")
            self._on_start(inp)
        if inp.driving:
            if self._t_drive0 is None:
                self._t_drive0 = inp.stamp
            if self._last_xy is not None:
                self.driven_m += math.hypot(inp.x - self._last_xy[0], inp.y - self._last_xy[1])
            self._last_xy = (inp.x, inp.y)
        plan = self._plan(inp)
        reason = ""
        stopping = False
        if plan is None:
            reason = self._fail_reason or "no path"
            plan = self._fallback(inp)
            stopping = True
            if plan is None:
                if inp.driving:
                    self._advance(inp, None)
                return MissionOutput(
                    valid=False, reason=reason, finished=self.finished, laps=self.laps, stopping=True
                )
        else:
            self._last_safe = plan
        if inp.driving and not self.finished:
            self._advance(inp, plan)
        if self.stop_xy is not None:
            stopping = True
            reason = reason or self.stop_reason
        speed = self._speed(inp, plan)
        return MissionOutput(
            xy=plan.xy,
            curvature=plan.curvature,
            speed=speed,
            left=plan.left,
            right=plan.right,
            valid=True,
            reason=reason,
            kind=plan.kind,
            finished=self.finished,
            laps=self.laps,
            stopping=stopping,
        )

    # ------------------------------------------------------------------------------------- hooks
    _fail_reason = ""
    _departs = 0  # cycles in a row the only lane found left the path the car is on

    def _on_start(self, inp: MissionInput) -> None:
        """Called once with the first (staging) pose."""

    @abc.abstractmethod
    def _plan(self, inp: MissionInput) -> _Plan | None:
        """The path to follow now (None: keep the last safe one); each mission has its own."""

    def _advance(self, inp: MissionInput, plan: _Plan | None) -> None:
        """Progress, laps and finishing; only called in AS Driving."""

    # ----------------------------------------------------------------------------------- helpers
    def _local(self, inp: MissionInput, v_cap: float) -> _Plan | None:
        """The local planner's path ahead of the car."""
        last = self._last_safe
        previous = last.xy if last is not None and last.kind in ("centerline", "boundary") else None

        def plan(prev: np.ndarray | None) -> PlannedPath:
            return plan_path(
                inp.cones_xy,
                inp.colors,
                np.array([inp.x, inp.y]),
                inp.yaw,
                self.pp,
                previous=prev,
                speed_mps=max(inp.v_mps, 0.0),
                seen_xy=inp.seen_xy,
                seen_colors=inp.seen_colors,
                cut_turns=self.mp.cut_turns,
            )

        res = plan(previous)
        if res.departs:
            # the only lane found leaves the path the car is on: keep that path for a few cycles (a one-frame
            # wrong lane), then believe the new lane (the car had the wrong path)
            self._departs += 1
            if self._departs > _MAX_DEPARTS:
                res = plan(None)
        if res.valid:
            self._departs = 0
        else:
            self._fail_reason = res.reason
            return None
        # the path ends where the lane is known to go on (through uncoloured cones): the car need only be able to
        # stop within the known lane
        beyond = max(res.lane_m - res.length_m, 0.0)
        v_end = math.sqrt(2.0 * self.pp.decel_mps2 * beyond)
        if res.lane_curvature_1pm > 0.0:
            v_lane = budget_speed(
                np.array([res.lane_curvature_1pm]), self.pp.lateral_accel_mps2, self._a_lat_per_v2()
            )
            v_end = min(v_end, float(v_lane[0]))
        return _Plan(res.xy, res.curvature, res.left, res.right, kind=res.kind, v_cap=v_cap, v_end=v_end)

    def _fallback(self, inp: MissionInput) -> _Plan | None:
        """The last safe path, to stop on."""
        last = self._last_safe
        if last is None:
            return None
        return _Plan(
            last.xy,
            last.curvature,
            last.left,
            last.right,
            kind=last.kind,
            v_cap=last.v_cap,
            v_end=0.0,
            v_ref=last.v_ref,
            stop_s=float(arc_length(last.xy)[-1]) if last.stop_s is None else last.stop_s,
            budgets=last.budgets,
            grip_scale=last.grip_scale,
        )

    def _standstill(self, inp: MissionInput) -> bool:
        return abs(inp.v_mps) < self.mp.standstill_mps

    def _set_stop(self, inp: MissionInput, plan: _Plan | None, distance_m: float, reason: str) -> None:
        """Fix a stop point ``distance_m`` ahead of the car along ``plan`` (or straight ahead)."""
        if self.stop_xy is not None:
            return
        d = max(distance_m, 0.5 * inp.v_mps**2 / self.pp.decel_mps2 + 1.0)
        if plan is not None and len(plan.xy) > 1:
            s = arc_length(plan.xy)
            _, _, s_car, _ = project(plan.xy, np.array([inp.x, inp.y]))
            target = s_car + d
            if target <= s[-1]:
                self.stop_xy = np.array(
                    [np.interp(target, s, plan.xy[:, 0]), np.interp(target, s, plan.xy[:, 1])]
                )
            else:
                t = plan.xy[-1] - plan.xy[-2]
                t = t / max(float(np.hypot(*t)), 1e-9)
                self.stop_xy = plan.xy[-1] + t * (target - s[-1])
        else:
            self.stop_xy = np.array([inp.x + d * math.cos(inp.yaw), inp.y + d * math.sin(inp.yaw)])
        self.stop_reason = reason

    def _a_lat_per_v2(self) -> float:
        """The lateral budget's growth with speed: the downforce's share of it (``planning.speed``)."""
        return self.pp.speed.downforce_share * downforce_per_v2(self.vp)

    def _speed(self, inp: MissionInput, plan: _Plan) -> np.ndarray:
        """Speed profile along ``plan`` from the car's current speed, with the stop point if any."""
        xy = plan.xy
        n = len(xy)
        if n < 2:
            return np.zeros(n)
        s = arc_length(xy)
        i_car, t_car, s_car, _ = project(xy, np.array([inp.x, inp.y]))
        stop_s = plan.stop_s
        if self.stop_xy is not None:
            _, _, s_stop, lat = project(xy, self.stop_xy)
            if abs(lat) > 3.0 and s_stop >= s[-1] - 1e-6:
                s_stop = s[-1]
            stop_s = s_stop if stop_s is None else min(stop_s, s_stop)
        if plan.budgets:
            limits = SpeedLimits.from_vehicle(
                self.vp,
                axle_limits=True,
                split=self.mp.torque_split or "fixed",
                v_max_mps=plan.v_cap,
                a_lat_max_mps2=self.pp.lateral_accel_mps2,
                a_brake_max_mps2=self.pp.decel_mps2,
                a_accel_max_mps2=self.pp.speed.accel_mps2,
                grip_scale=self.pp.speed.grip_scale,
                combined=True,
                a_lat_per_v2=self._a_lat_per_v2(),
            )
        else:
            limits = SpeedLimits.from_vehicle(
                self.vp,
                axle_limits=True,
                split=self.mp.torque_split or "fixed",
                grip_scale=self.pp.raceline.grip_scale if plan.grip_scale is None else plan.grip_scale,
                v_max_mps=plan.v_cap,
                a_brake_max_mps2=self.pp.decel_mps2 * 1.5,
            )
        i0 = min(i_car, n - 2)
        v_end = plan.v_end
        i_end = n - 1
        if stop_s is not None:
            if stop_s <= s_car + 0.05:
                return np.zeros(n)
            i_end = max(i0 + 1, int(np.searchsorted(s, stop_s)))
            i_end = min(i_end, n - 1)
            v_end = 0.0
        ss = s[i0 : i_end + 1].copy()
        if stop_s is not None:
            ss[-1] = max(min(ss[-1], stop_s), ss[-2] + 1e-3)
        kappa = plan.curvature if plan.speed_curvature is None else plan.speed_curvature
        if plan.budgets:
            held = _exit_hold(kappa, self.pp.speed.exit_hold_m, self.pp.speed.ds_m)
            share = self.pp.speed.steer_rate_share
            if share > 0.0:
                # through an S-bend the car must swing its steering across as fast as the path's curvature changes
                rate_k = _steer_rate_curvature(
                    kappa, s, self.vp, share, self.pp.lateral_accel_mps2, self._a_lat_per_v2()
                )
                held = np.maximum(held, rate_k)
            kappa = held
        kappa = kappa[i0 : i_end + 1]
        v_start = None if plan.v_start_free else max(inp.v_mps, 0.0)
        v = speed_profile(ss, kappa, limits, v_start=v_start, v_end=v_end)
        if plan.v_ref is not None:
            v = np.minimum(v, plan.v_ref[i0 : i_end + 1])
        out = np.zeros(n)
        out[i0 : i_end + 1] = v
        out[:i0] = v[0]
        return out


def _steer_rate_curvature(
    kappa: np.ndarray,
    s: np.ndarray,
    vehicle: VehicleParams,
    share: float,
    a_lat: float,
    a_lat_per_v2: float = 0.0,
) -> np.ndarray:
    """Per station, the curvature whose speed under the lateral budget, ``sqrt(a_lat / k)``, is the fastest at
    which the car changes its curvature as the path does: ``v |dkappa/ds| <= share * steer_rate / wheelbase``
    (``kappa ~ steer / wheelbase``; the rest of the steering rate is left for correcting the car's errors).

    Measured: without it the car left its path by up to 0.44 m while the steering swept across an S-bend
    (FSE23, seed 2, at 9 m/s) and on FSS19 (full perception, seed 0) hit the outside cone of one, with share
    0.7 too; with 0.5 no autocross layout hit a cone (seeds 0-2 ideal, seed 0 full perception).

    Args:
        kappa: (M,) signed curvature [1/m] at arc lengths ``s`` (M,) [m]; vehicle: steering rate and wheelbase;
        share: the share of the steering rate; a_lat: the lateral acceleration budget [m/s^2];
        a_lat_per_v2: its growth with speed (``SpeedLimits.a_lat_per_v2``; the speed is then
        ``sqrt(a_lat / (k - a_lat a_lat_per_v2))``).

    Returns:
        (M,) curvature [1/m], >= 0.
    """
    k = np.asarray(kappa, dtype=float)
    if len(k) < 3:
        return np.zeros(len(k))
    dk = np.abs(np.gradient(k, s))
    rate = share * vehicle.max_steer_rate_radps / vehicle.wheelbase_m
    # the budget's curvature at the speed v = rate / |dk/ds|: v^2 k = a_lat (1 + c v^2)
    return a_lat * ((dk / rate) ** 2 + a_lat_per_v2)


def _exit_hold(kappa: np.ndarray, hold_m: float, ds_m: float) -> np.ndarray:
    """``|kappa|`` with each station's value the sharpest of the last ``hold_m`` before it.

    The car accelerates out of a turn only once its whole length is out of it (it understeers wide when it
    speeds up while still turning).

    Args:
        kappa: (M,) curvature at stations ``ds_m`` apart [1/m]; hold_m: the window behind each station [m].

    Returns:
        (M,) the held absolute curvature [1/m].
    """
    k = np.abs(np.asarray(kappa, dtype=float))
    n = int(round(hold_m / max(ds_m, 1e-6)))
    if n <= 0 or len(k) < 2:
        return k
    out = k.copy()
    for j in range(1, min(n, len(k) - 1) + 1):
        np.maximum(out[j:], k[:-j], out=out[j:])
    return out


# ------------------------------------------------------------------------------------ acceleration
def fit_lane_axis(
    cones_xy: np.ndarray,
    colors: np.ndarray,
    origin: np.ndarray,
    yaw: float,
    half_width_m: float = 4.0,
    length_m: float = 200.0,
) -> tuple[np.ndarray, float]:
    """Straight lane axis from the cones on either side of a guessed axis.

    Args:
        cones_xy: (N, 2) cones [m]; colors: (N,) ConeColor values (big orange timekeeping cones ignored).
        origin: (2,) a point on the guessed axis [m]; yaw: its direction [rad].
        half_width_m: cones farther from the guess are not lane cones.
        length_m: only cones within this distance ahead of ``origin`` count.

    Returns:
        ``(point (2,), yaw)`` of the fitted centre axis (the guess when fewer than two cones per side).
    """
    col = np.asarray(colors)
    p, y = np.asarray(origin, float), float(yaw)
    # near cones first (a heading error moves far cones across the guessed axis), then farther
    for reach in sorted({min(r, length_m) for r in (25.0, 60.0, length_m)}):
        h = np.array([math.cos(y), math.sin(y)])
        nrm = np.array([-h[1], h[0]])
        rel = cones_xy - p
        a = rel @ h
        lat = rel @ nrm
        # a heading error of up to ~8 degrees moves far cones sideways: a window that grows with distance
        window = half_width_m + 0.15 * np.clip(a, 0.0, None)
        use = (a > -10.0) & (a < reach) & (np.abs(lat) < window) & (np.abs(lat) > 0.3)
        use &= col != ConeColor.BIG_ORANGE
        # sides from the colours where the lane has them, else from the side of the guessed axis
        blue, yellow = use & (col == ConeColor.BLUE), use & (col == ConeColor.YELLOW)
        if blue.sum() >= 2 and yellow.sum() >= 2:
            left, right = blue, yellow
        else:
            left, right = use & (lat > 0), use & (lat < 0)
        if left.sum() < 2 or right.sum() < 2:
            return p, y
        # one direction for both lines: total least squares on the side-centred points
        pts = np.vstack(
            [cones_xy[left] - cones_xy[left].mean(axis=0), cones_xy[right] - cones_xy[right].mean(axis=0)]
        )
        _, _, vt = np.linalg.svd(pts, full_matrices=False)
        d = vt[0] if vt[0] @ h >= 0 else -vt[0]
        y_new = math.atan2(d[1], d[0])
        n2 = np.array([-d[1], d[0]])
        off = 0.5 * ((cones_xy[left] - p) @ n2).mean() + 0.5 * ((cones_xy[right] - p) @ n2).mean()
        p, y = p + n2 * off, y_new
    return p, y


def _straight(p0: np.ndarray, yaw: float, s_from: float, s_to: float, ds: float) -> np.ndarray:
    n = max(2, int(round((s_to - s_from) / ds)) + 1)
    s = np.linspace(s_from, s_to, n)
    return p0[None, :] + s[:, None] * np.array([math.cos(yaw), math.sin(yaw)])[None, :]


class AccelerationMission(MissionLogic):
    """Straight to the finish line at full speed, then brake to a stop in the stop zone."""

    mission = Mission.ACCELERATION

    def _on_start(self, inp: MissionInput) -> None:
        self.axis_p = np.array([inp.x, inp.y])
        self.axis_yaw = inp.yaw

    def _frame(self) -> tuple[np.ndarray, np.ndarray]:
        h = np.array([math.cos(self.axis_yaw), math.sin(self.axis_yaw)])
        assert self.start is not None
        # the staging point projected on the axis: s = 0 there
        p0 = self.axis_p + h * ((np.array(self.start[:2]) - self.axis_p) @ h)
        return p0, h

    def _plan(self, inp: MissionInput) -> _Plan | None:
        if len(inp.cones_xy):
            p, yaw = fit_lane_axis(inp.cones_xy, inp.colors, self.axis_p, self.axis_yaw)
            self.axis_p, self.axis_yaw = p, yaw
        p0, _h = self._frame()
        self.finish_s = float(self.mp.start_line_m or 0.0) + self.mp.acceleration_length_m
        stop_s = self.finish_s + (self.mp.stop_after_finish_m or 0.0)
        xy = _straight(p0, self.axis_yaw, -3.0, stop_s + 10.0, self.pp.speed.ds_m)
        return _Plan(
            xy,
            np.zeros(len(xy)),
            kind="mission",
            v_cap=float(self.mp.max_speed_mps or self.vp.max_speed_mps),
            v_end=0.0,
            stop_s=stop_s + 3.0,
        )

    def _advance(self, inp: MissionInput, plan: _Plan | None) -> None:
        p0, h = self._frame()
        s_car = float((np.array([inp.x, inp.y]) - p0) @ h)
        if s_car >= self.finish_s and self.stop_xy is None:
            self.stop_reason = "finish line passed"
        if s_car >= self.finish_s and self._standstill(inp):
            self.finished = True


# ------------------------------------------------------------------------------------------ skidpad
SMALL_CONE_RADIUS_M = 0.114  # base radius of a small cone (228 mm, handbook)


def _clothoid(length_m: float, kappa_end: float, ds_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A clothoid from the origin heading +x, curvature linear from 0 to ``kappa_end`` over ``length_m``.

    Returns:
        ``(xy (N, 2), curvature (N,))`` at equally spaced stations at most ``ds_m`` apart (both ends included).
    """
    n = max(2, int(math.ceil(length_m / ds_m)) + 1)
    u = np.linspace(0.0, length_m, n)
    k = kappa_end * u / max(length_m, 1e-12)
    um = 0.5 * (u[1:] + u[:-1])
    thm = 0.5 * kappa_end * um * um / max(length_m, 1e-12)
    du = np.diff(u)
    xy = np.zeros((n, 2))
    xy[1:, 0] = np.cumsum(du * np.cos(thm))
    xy[1:, 1] = np.cumsum(du * np.sin(thm))
    return xy, k


def _clothoid_centre(length_m: float, radius_m: float) -> np.ndarray:
    """Centre of the circle of radius ``radius_m`` a left clothoid (0 to ``1 / radius_m``) joins tangentially."""
    xy, _ = _clothoid(length_m, 1.0 / radius_m, 0.005)
    phi = 0.5 * length_m / radius_m
    return xy[-1] + radius_m * np.array([-math.sin(phi), math.cos(phi)])


def _solve_length(radius_m: float, target: float, value: Callable[[np.ndarray], float]) -> float:
    """Clothoid length whose ``value(centre)`` reaches ``target`` (bisection; it grows with the length)."""
    lo, hi = 0.0, 4.0 * radius_m
    if value(_clothoid_centre(hi, radius_m)) < target:
        return hi
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if value(_clothoid_centre(mid, radius_m)) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _rotate(xy: np.ndarray, ang: float) -> np.ndarray:
    """Points ``xy`` (N, 2) turned counter-clockwise by ``ang`` [rad] about the origin."""
    c, s = math.cos(ang), math.sin(ang)
    return xy @ np.array([[c, s], [-s, c]])


def _arc(centre: np.ndarray, radius_m: float, a0: float, a1: float, ds_m: float) -> np.ndarray:
    """Points of the arc round ``centre`` from angle ``a0`` to ``a1`` (either direction), both ends included."""
    n = max(2, int(math.ceil(abs(a1 - a0) * radius_m / ds_m)) + 1)
    a = np.linspace(a0, a1, n)
    return centre[None, :] + radius_m * np.column_stack([np.cos(a), np.sin(a)])


def skidpad_line_radius(
    mp: MissionParams, vehicle: VehicleParams, inner_radius_m: float | None = None
) -> float:
    """Radius of the driven circles: the inner cone ring plus half the car, the cone and the clearance.

    Args:
        mp: the layout's dimensions and ``skidpad_inner_clearance_m``; vehicle: the car's width.
        inner_radius_m: the inner cone ring's radius seen on the cones (None: the rule value).

    Returns:
        The radius [m], at most the lane centre radius.
    """
    inner = mp.skidpad_inner_radius_m if inner_radius_m is None else inner_radius_m
    r = inner + 0.5 * vehicle.width_m + SMALL_CONE_RADIUS_M + mp.skidpad_inner_clearance_m
    return min(r, 0.5 * mp.skidpad_center_distance_m)


def skidpad_layout_path(
    mp: MissionParams, entry_m: float, ds_m: float, line_radius_m: float | None = None
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """The FSG skidpad sequence in the layout frame (origin at the crossing of the circles, x forward).

    The circles round the cone centres ``(0, -D)`` (right) and ``(0, D)`` (left), ``D`` half the centre
    distance, are driven on ``line_radius_m`` (default: the lane centre radius ``D``). A smaller radius is
    a shorter lap at the same lateral acceleration, but the circles then no longer touch at the crossing;
    curvature-continuous transitions join them:

    * entry: the straight on the lane axis (``y = 0``), then a clothoid (curvature 0 to ``-1 / r``) onto the
      right circle;
    * right to left: an S through the origin whose curvature runs linearly from ``-1 / r`` to ``1 / r``
      (point-symmetric about the origin; it crosses the timekeeping line slanted);
    * exit: the entry mirrored through the origin, from the left circle onto the exit straight on the axis.

    The right circle is driven twice clockwise, the left twice counter-clockwise, between the transitions.

    Args:
        mp: the layout's dimensions and the stop distance; entry_m: the entry straight starts this far before
            the crossing [m]; ds_m: station spacing [m].
        line_radius_m: radius of the driven circles [m] (None: the lane centre radius).

    Returns:
        ``(xy (M, 2), curvature (M,), marks)``; marks holds the arc lengths of ``origin`` (first pass of the
        crossing), the passes that end each circle (``"circle1"`` .. ``"circle4"``), ``stop`` and ``end``.
    """
    D = 0.5 * mp.skidpad_center_distance_m
    r = D if line_radius_m is None else min(float(line_radius_m), D)
    stop_after = float(mp.stop_after_finish_m or 12.0)
    fine = min(0.02, ds_m / 10.0)
    c_r, c_l = np.array([0.0, -D]), np.array([0.0, D])
    pieces: list[tuple[np.ndarray, np.ndarray]] = []
    if D - r > 1e-6:
        # entry: straight on y = 0, clothoid to the right circle (the mirror of a left clothoid)
        l_e = _solve_length(r, D, lambda c: float(c[1]))
        ce = _clothoid_centre(l_e, r)
        cl_xy, cl_k = _clothoid(l_e, 1.0 / r, fine)
        x_s = -float(ce[0])
        entry_cl = np.column_stack([cl_xy[:, 0] + x_s, -cl_xy[:, 1]])
        entry_k = -cl_k
        # the S: its second half is a left clothoid from the origin, turned so it joins the left circle
        l_s = _solve_length(r, D, lambda c: float(np.hypot(*c)))
        cs = _clothoid_centre(l_s, r)
        theta0 = math.pi / 2 - math.atan2(float(cs[1]), float(cs[0]))
        half_xy, half_k = _clothoid(l_s, 1.0 / r, fine)
        half_xy = _rotate(half_xy, theta0)
        s_xy = np.vstack([-half_xy[::-1], half_xy[1:]])
        s_k = np.concatenate([-half_k[::-1], half_k[1:]])
    else:
        x_s = 0.0
        entry_cl, entry_k = np.zeros((1, 2)), np.zeros(1)
        s_xy, s_k = np.zeros((1, 2)), np.full(1, -1.0 / r)
    # straight entry up to the clothoid
    n_e = max(2, int(math.ceil((x_s + entry_m) / fine)) + 1)
    entry = np.column_stack([np.linspace(-entry_m, x_s, n_e), np.zeros(n_e)])
    pieces.append((entry[:-1], np.zeros(n_e - 1)))
    pieces.append((entry_cl[:-1], entry_k[:-1]))
    # right circle clockwise from the entry clothoid's end to the S's start, two laps
    a_in = math.atan2(float(entry_cl[-1, 1] - c_r[1]), float(entry_cl[-1, 0] - c_r[0]))
    a_s = math.atan2(float(s_xy[0, 1] - c_r[1]), float(s_xy[0, 0] - c_r[0]))
    span_r = 2.0 * 2.0 * math.pi - ((a_s - a_in) % (2.0 * math.pi))
    right = _arc(c_r, r, a_in, a_in - span_r, fine)
    pieces.append((right[:-1], np.full(len(right) - 1, -1.0 / r)))
    pieces.append((s_xy[:-1], s_k[:-1]))
    # left circle counter-clockwise from the S's end to the exit clothoid's start, two laps
    exit_cl = -entry_cl[::-1]
    exit_k = -entry_k[::-1]
    b_s = math.atan2(float(s_xy[-1, 1] - c_l[1]), float(s_xy[-1, 0] - c_l[0]))
    b_out = math.atan2(float(exit_cl[0, 1] - c_l[1]), float(exit_cl[0, 0] - c_l[0]))
    span_l = 2.0 * 2.0 * math.pi - ((b_s - b_out) % (2.0 * math.pi))
    left = _arc(c_l, r, b_s, b_s + span_l, fine)
    pieces.append((left[:-1], np.full(len(left) - 1, 1.0 / r)))
    pieces.append((exit_cl[:-1], exit_k[:-1]))
    x_end = float(exit_cl[-1, 0])
    exit_len = max(stop_after + 15.0 - x_end, 2.0 * ds_m)
    n_x = max(2, int(math.ceil(exit_len / fine)) + 1)
    pieces.append(
        (np.column_stack([np.linspace(x_end, x_end + exit_len, n_x), np.zeros(n_x)]), np.zeros(n_x))
    )
    dense = np.vstack([p for p, _ in pieces])
    dense_k = np.concatenate([k for _, k in pieces])
    s_d = arc_length(dense)
    s = np.arange(0.0, float(s_d[-1]) + 1e-9, ds_m)
    xy = np.column_stack([np.interp(s, s_d, dense[:, 0]), np.interp(s, s_d, dense[:, 1])])
    kappa = np.interp(s, s_d, dense_k)
    # the timekeeping line: passes of x = 0 in the driving direction near the axis (the circles' far sides
    # cross x = 0 backwards)
    x0, x1 = dense[:-1, 0], dense[1:, 0]
    hit = np.flatnonzero((x0 < 0.0) & (x1 >= 0.0) & (np.abs(dense[:-1, 1]) < (D - r) + 2.0))
    f = -x0[hit] / np.maximum(x1[hit] - x0[hit], 1e-12)
    passes = s_d[hit] + f * (s_d[hit + 1] - s_d[hit])
    if len(passes) != 5:
        raise ValueError(f"skidpad line crosses the timekeeping line {len(passes)} times, expected 5")
    marks = {"origin": float(passes[0])}
    for i in range(4):
        marks[f"circle{i + 1}"] = float(passes[i + 1])
    marks["stop"] = marks["circle4"] + stop_after
    marks["end"] = float(s[-1])
    return xy, kappa, marks


def fit_skidpad(
    cones_xy: np.ndarray,
    origin: np.ndarray,
    yaw: float,
    mp: MissionParams,
    iterations: int = 10,
    coarse: bool = True,
) -> tuple[np.ndarray, float, float]:
    """Fit the skidpad's crossing point and axis to the cones seen (Gauss-Newton, robust).

    Parameters are the crossing point, the axis yaw and the inner / outer cone ring radii (with a prior on the
    rule values). Each cone belongs to the nearer circle and ring; cones more than 1.2 m off every ring
    (the entry and exit lanes, timekeeping) do not count.

    Args:
        cones_xy: (N, 2) cones [m]; origin, yaw: the guess [m, rad]; mp: the layout's dimensions.
        iterations: Gauss-Newton steps; coarse: search +-6 m along, +-2 m across and +-6 degrees first
            (for a guess from the staging pose; off when refining an earlier fit).

    Returns:
        ``(origin (2,), yaw, rms residual [m])`` (the guess and inf with fewer than 6 ring cones).
    """
    R = 0.5 * mp.skidpad_center_distance_m
    x = np.array([origin[0], origin[1], yaw, mp.skidpad_inner_radius_m, mp.skidpad_outer_radius_m])
    prior = x[3:].copy()
    pts = np.asarray(cones_xy, float)
    if len(pts) < 6:
        return np.asarray(origin, float), yaw, math.inf

    def residuals(v: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        c, s_ = math.cos(v[2]), math.sin(v[2])
        n = np.array([-s_, c])
        cr = v[:2] - R * n
        cl = v[:2] + R * n
        dr = np.hypot(*(pts - cr).T)
        dl = np.hypot(*(pts - cl).T)
        d = np.minimum(dr, dl)
        res = np.where(np.abs(d - v[3]) < np.abs(d - v[4]), d - v[3], d - v[4])
        use = np.abs(res) < 1.2 if mask is None else mask
        return res, use

    if coarse:
        x = _skidpad_grid(pts, x, R)
    res, use = residuals(x)
    for _ in range(iterations):
        if use.sum() < 6:
            return np.asarray(origin, float), yaw, math.inf
        r0, _ = residuals(x, use)
        J = np.zeros((len(pts), 5))
        for k in range(5):
            dx = np.zeros(5)
            dx[k] = 1e-4
            J[:, k] = (residuals(x + dx, use)[0] - r0) / 1e-4
        w = np.where(use, 1.0 / np.maximum(1.0, np.abs(r0) / 0.3), 0.0)  # Huber weights
        A = J * w[:, None]
        Jp = np.zeros((2, 5))
        Jp[0, 3] = Jp[1, 4] = 1.0 / 0.3
        rp = (x[3:] - prior) / 0.3
        H = A.T @ J + Jp.T @ Jp
        g = A.T @ r0 + Jp.T @ rp
        step = np.linalg.solve(H + 1e-6 * np.eye(5), -g)
        x = x + step
        res, use = residuals(x)
        if np.max(np.abs(step)) < 1e-5:
            break
    rms = float(np.sqrt(np.mean(res[use] ** 2))) if use.any() else math.inf
    return x[:2].copy(), float(x[2]), rms


def _skidpad_grid(pts: np.ndarray, x: np.ndarray, R: float) -> np.ndarray:
    """The grid pose (+-6 m along, +-2 m across, +-6 degrees) with the most cones on the rings."""
    origin, yaw = x[:2], float(x[2])
    h0 = np.array([math.cos(yaw), math.sin(yaw)])
    n0 = np.array([-h0[1], h0[0]])
    along = np.arange(-6.0, 6.01, 0.25)
    across = np.arange(-2.0, 2.01, 0.25)
    yaws = yaw + np.radians(np.arange(-6.0, 6.1, 2.0))
    A, C, Y = np.meshgrid(along, across, yaws, indexing="ij")
    ox = origin[0] + A.ravel() * h0[0] + C.ravel() * n0[0]
    oy = origin[1] + A.ravel() * h0[1] + C.ravel() * n0[1]
    yy = Y.ravel()
    nx, ny = -np.sin(yy), np.cos(yy)
    scores = []
    for cx, cy in ((ox - R * nx, oy - R * ny), (ox + R * nx, oy + R * ny)):
        d = np.hypot(pts[None, :, 0] - cx[:, None], pts[None, :, 1] - cy[:, None])
        r_err = np.minimum(np.abs(d - x[3]), np.abs(d - x[4]))
        scores.append(np.clip(1.0 - r_err / 0.4, 0.0, None))
    k = int(np.argmax(np.maximum(scores[0], scores[1]).sum(axis=1)))
    return np.array([ox[k], oy[k], yy[k], x[3], x[4]])


def skidpad_inner_radius(
    cones_xy: np.ndarray, origin: np.ndarray, yaw: float, mp: MissionParams, window_m: float = 0.6
) -> float | None:
    """Radius of the inner cone rings about the fitted circle centres (median of the cones near it).

    Args:
        cones_xy: (N, 2) cones [m]; origin, yaw: the fitted crossing and axis [m, rad]; mp: the layout's
            dimensions; window_m: cones this close to the rule inner radius belong to the ring.

    Returns:
        The radius [m], None with fewer than 6 ring cones.
    """
    pts = np.asarray(cones_xy, float).reshape(-1, 2)
    R = 0.5 * mp.skidpad_center_distance_m
    n = np.array([-math.sin(yaw), math.cos(yaw)])
    o = np.asarray(origin, float)
    d = np.minimum(np.hypot(*(pts - (o - R * n)).T), np.hypot(*(pts - (o + R * n)).T))
    ring = d[np.abs(d - mp.skidpad_inner_radius_m) < window_m]
    if len(ring) < 6:
        return None
    return float(np.median(ring))


class SkidpadMission(MissionLogic):
    """The figure-8 on the fitted layout: right, right, left, left, exit, stop.

    The circles are driven on :func:`skidpad_line_radius` of the inner cone ring seen on the cones (the rule
    value until enough ring cones are seen; the layout is rebuilt while the fit still moves), at
    ``skidpad_grip_scale`` of the friction circle; once past the start the speed profile starts free (the
    steady circle speed) rather than at the car's speed, so speed lost to the tyres' cornering drag is driven
    back instead of lowering the target.
    """

    mission = Mission.SKIDPAD

    def _on_start(self, inp: MissionInput) -> None:
        h = np.array([math.cos(inp.yaw), math.sin(inp.yaw)])
        self.origin = np.array([inp.x, inp.y]) + h * float(self.mp.start_line_m or 15.0)
        self.yaw = inp.yaw
        self.frozen = False
        self.progress_s: float | None = None
        self.fit_rms = math.inf
        self.inner_radius_m: float | None = None
        self._build_layout()

    def _build_layout(self) -> None:
        """The layout path on the line radius of the inner ring seen so far (the rule value before)."""
        entry = float(self.mp.start_line_m or 15.0) + 3.0
        self.line_radius_m = skidpad_line_radius(self.mp, self.vp, self.inner_radius_m)
        self.layout_xy, self.layout_k, self.marks = skidpad_layout_path(
            self.mp, entry, self.pp.speed.ds_m, self.line_radius_m
        )
        self.layout_s = arc_length(self.layout_xy)

    def _world(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        Rm = np.array([[c, -s], [s, c]])
        return self.layout_xy @ Rm.T + self.origin

    def _plan(self, inp: MissionInput) -> _Plan | None:
        if not self.frozen and len(inp.cones_xy) >= 6:
            # the first fit searches round the staging guess; later ones refine it as more cones are seen
            first = not math.isfinite(self.fit_rms)
            o, y, rms = fit_skidpad(inp.cones_xy, self.origin, self.yaw, self.mp, coarse=first)
            if math.isfinite(rms) and rms < 0.6 and np.hypot(*(o - self.origin)) < (8.0 if first else 1.0):
                self.origin, self.yaw, self.fit_rms = o, y, rms
                inner = skidpad_inner_radius(inp.cones_xy, o, y, self.mp)
                if inner is not None and (
                    self.inner_radius_m is None or abs(inner - self.inner_radius_m) > 0.02
                ):
                    self.inner_radius_m = inner
                    self._build_layout()
        world = self._world()
        s_all = self.layout_s
        p = np.array([inp.x, inp.y])
        if self.progress_s is None:
            # before the start: the car is on the entry straight
            _, _, s_car, _ = project(world[: int(np.searchsorted(s_all, self.marks["origin"])) + 1], p)
        else:
            lo = int(np.searchsorted(s_all, self.progress_s - 3.0))
            hi = int(np.searchsorted(s_all, self.progress_s + 8.0)) + 1
            lo, hi = max(lo, 0), min(hi, len(world))
            _, _, s_loc, _ = project(world[lo:hi], p)
            s_car = float(s_all[lo]) + s_loc
        self.s_car = s_car
        a = int(np.searchsorted(s_all, s_car - 4.0))
        b = int(np.searchsorted(s_all, s_car + self.pp.horizon_m)) + 1
        a, b = max(a, 0), min(b, len(world))
        stop_s = self.marks["stop"] - float(s_all[a])
        return _Plan(
            world[a:b],
            self.layout_k[a:b],
            kind="mission",
            v_cap=float(self.mp.max_speed_mps or 12.0),
            v_end=None if b < len(world) else 0.0,
            stop_s=stop_s if stop_s < float(s_all[b - 1] - s_all[a]) else None,
            budgets=False,
            grip_scale=self.mp.skidpad_grip_scale,
            v_start_free=self.progress_s is not None and self.progress_s > self.marks["origin"],
        )

    def _advance(self, inp: MissionInput, plan: _Plan | None) -> None:
        s_car = self.s_car
        self.progress_s = s_car if self.progress_s is None else max(self.progress_s, s_car)
        if not self.frozen and self.progress_s > self.marks["origin"] - 2.0:
            self.frozen = True
        self.laps = sum(1 for i in range(4) if self.progress_s >= self.marks[f"circle{i + 1}"] - 0.5)
        if self.laps >= 4 and self.stop_xy is None:
            self.stop_reason = "skidpad done"
        if self.progress_s >= self.marks["stop"] - 3.0 and self._standstill(inp):
            self.finished = True


# ------------------------------------------------------------------------------- autocross, trackdrive
def ordered_boundaries(
    cones_xy: np.ndarray, colors: np.ndarray, loop: np.ndarray, max_offset_m: float = 4.5
) -> tuple[np.ndarray, np.ndarray]:
    """Left and right boundaries of a closed track, ordered along a driven loop.

    Each cone is assigned to the side of ``loop`` it lies on (blue cones only left, yellow only right) and
    ordered by where it projects on the loop.

    Args:
        cones_xy: (N, 2) map cones [m]; colors: (N,) ConeColor values.
        loop: (M, 2) closed line inside the track (e.g. the first lap's trajectory) [m].
        max_offset_m: cones farther from the loop belong to no side.

    Returns:
        ``(left (L, 2), right (R, 2))`` ordered loops [m].
    """
    s, off = signed_offsets(cones_xy, loop, closed=True)
    col = np.asarray(colors)
    left = (off > 0.3) & (off < max_offset_m) & (col != ConeColor.YELLOW)
    right = (off < -0.3) & (off > -max_offset_m) & (col != ConeColor.BLUE)
    L = cones_xy[left][np.argsort(s[left], kind="stable")]
    R = cones_xy[right][np.argsort(s[right], kind="stable")]
    return L, R


class AutocrossMission(MissionLogic):
    """Explore with the local planner for ``laps`` laps, then stop after the finish line."""

    mission = Mission.AUTOCROSS

    def _on_start(self, inp: MissionInput) -> None:
        self.counter = LapCounter(
            inp.x,
            inp.y,
            inp.yaw,
            float(self.mp.start_line_m or 0.0),
            self.mp.line_half_width_m,
            self.mp.min_lap_m,
        )
        self.own_laps = 0

    def _v_explore(self) -> float:
        return min(self.pp.max_speed_mps, float(self.mp.max_speed_mps or self.pp.max_speed_mps))

    def _plan(self, inp: MissionInput) -> _Plan | None:
        return self._local(inp, self._v_explore())

    def _count(self, inp: MissionInput) -> bool:
        """Update the lap count; true when a lap was completed this cycle."""
        before = self.laps
        if self.counter.update(inp.x, inp.y):
            self.own_laps = self.counter.laps
        # both count the same line: the map's count when it has one, else our own (the larger wins)
        self.laps = max(self.own_laps, inp.map_laps or 0)
        return self.laps > before

    def _advance(self, inp: MissionInput, plan: _Plan | None) -> None:
        self._count(inp)
        target = int(self.mp.laps or 1)
        if self.laps >= target:
            self._set_stop(inp, plan, float(self.mp.stop_after_finish_m or 12.0), f"{self.laps} laps done")
            if self._standstill(inp):
                self.finished = True


class TrackdriveMission(AutocrossMission):
    """``laps`` laps: explore the first, then drive the minimum-curvature raceline; stop after the last."""

    mission = Mission.TRACKDRIVE

    def _on_start(self, inp: MissionInput) -> None:
        super()._on_start(inp)
        self.trajectory: list[tuple[float, float]] = []
        self.lap_loop: np.ndarray | None = None
        self.raceline: Raceline | None = None
        self.race_v: np.ndarray | None = None
        self.raceline_failed = False
        self._race_idx: int | None = None
        self._lap_m = 0.0  # [m] driven since the last lap was counted
        self._join: tuple[int, np.ndarray] | None = None  # (first raceline index, lateral offsets from it)
        self._race_job: Future[_RaceResult] | None = None
        # a built raceline waits while the car corners hard (a new path and controller mid-slide): since when
        self._race_ready: Callable[[], _RaceResult] | None = None
        self._race_ready_t = 0.0
        # the raceline's per-axle limits (tens of milliseconds to tabulate): now, not in the cycle that builds it
        axle_table(self.vp, self.pp.raceline.grip_scale, self.mp.torque_split or "fixed")

    def _plan(self, inp: MissionInput) -> _Plan | None:
        if self._race_job is not None and self._race_job.done():
            job, self._race_job = self._race_job, None
            self._ready(inp, job.result)
        if self._race_ready is not None and (
            self._calm(inp) or inp.stamp - self._race_ready_t >= _TAKE_MAX_WAIT_S
        ):
            result, self._race_ready = self._race_ready, None
            self._take_raceline(inp, result)
        can_build = (
            self.raceline is None
            and not self.raceline_failed
            and self.lap_loop is not None
            and self._race_job is None
            and self._race_ready is None
        )
        if can_build and self.mp.raceline and (inp.map_closed or inp.map_laps is None):
            self._build_raceline(inp)
        if self.raceline is not None:
            return self._race_window(inp)
        return self._local(inp, self._v_explore())

    def _advance(self, inp: MissionInput, plan: _Plan | None) -> None:
        t = self.trajectory
        if not t or math.hypot(inp.x - t[-1][0], inp.y - t[-1][1]) >= 0.5:
            if t:
                self._lap_m += math.hypot(inp.x - t[-1][0], inp.y - t[-1][1])
            t.append((inp.x, inp.y))
        lap_done = self._count(inp)
        if lap_done:
            self._lap_m = 0.0
            if self.raceline is not None:
                self._learn()
        if lap_done and self.lap_loop is None and len(t) > 20:
            # the first lap's trajectory, from the line back to the line: a closed loop inside the track
            self.lap_loop = np.asarray(t)
        target = int(self.mp.laps or 10)
        if self.laps >= target:
            self._set_stop(inp, plan, float(self.mp.stop_after_finish_m or 12.0), f"{self.laps} laps done")
            if self._standstill(inp):
                self.finished = True

    def _build_raceline(self, inp: MissionInput) -> None:
        """Start the raceline on the closed map: in-line, or on the worker thread (``background_jobs``); the
        car stays on the local planner until it is taken."""
        assert self.lap_loop is not None
        loop = self.lap_loop
        # the loop from where it crosses the start line
        along = self.counter.along(loop[:, 0], loop[:, 1])
        start = int(np.argmin(np.abs(along[: max(2, len(loop) // 4)])))
        args = (
            loop[start:].copy(),
            np.array(inp.cones_xy, float),
            np.array(inp.colors),
            self.vp,
            self.pp,
            self.mp,
        )
        if self.background_jobs:
            self._race_job = _worker().submit(_make_raceline, *args)
        else:
            self._ready(inp, lambda: _make_raceline(*args))

    def _ready(self, inp: MissionInput, result: Callable[[], _RaceResult]) -> None:
        self._race_ready, self._race_ready_t = result, inp.stamp

    def _calm(self, inp: MissionInput) -> bool:
        """The car neither corners hard nor follows a path that does, here: the moment to change path and
        controller (the join starts with the path's curvature, but a car sliding through a turn at the grip's
        edge answers any new command with a swing)."""
        v = max(inp.v_mps, 0.0)
        return (
            abs(v * inp.yaw_rate) <= _TAKE_MAX_LATERAL_MPS2
            and v * v * abs(self._path_curvature(inp)) <= _TAKE_MAX_LATERAL_MPS2
        )

    def _take_raceline(self, inp: MissionInput, result: Callable[[], _RaceResult]) -> None:
        try:
            line, race_v, left, right = result()
        except RacelineError as exc:
            log.warning("raceline not built, staying on the local planner: %s", exc)
            self.raceline_failed = True
            return
        self.race_v = race_v
        self.raceline = line
        self.race_left, self.race_right = left, right
        n = len(line.xy)
        self.race_grip = np.full(n, self.pp.raceline.grip_scale)  # the learnt grip share of each station
        self._race_ceiling = np.full(n, np.inf)  # below the share at which the car left the line there
        self._race_nrm = normals(line.xy, closed=True)
        self._race_dev = np.full(n, np.nan)  # the car's largest offset from the line at each station this lap
        self._race_clear = np.full(n, np.nan)  # its footprint's least clearance to a cone there this lap
        self._join = _join_offsets(
            line, inp, max(15.0, self.pp.raceline.join_s * max(inp.v_mps, 0.0)), self._path_curvature(inp)
        )

    def _clearance(self, inp: MissionInput) -> float:
        """Least distance from the car's footprint (a rectangle about the wheelbase) to a cone's base in the
        map [m] (inf without cones within 6 m; negative: touching)."""
        cones = np.asarray(inp.cones_xy, float)
        if len(cones) == 0:
            return math.inf
        vp = self.vp
        c, s = math.cos(inp.yaw), math.sin(inp.yaw)
        o = np.array([inp.x + vp.footprint_offset_m * c, inp.y + vp.footprint_offset_m * s])
        d = cones - o
        near = np.einsum("ij,ij->i", d, d) < 36.0
        if not near.any():
            return math.inf
        d = d[near]
        qx = np.maximum(np.abs(d[:, 0] * c + d[:, 1] * s) - 0.5 * vp.length_m, 0.0)
        qy = np.maximum(np.abs(d[:, 1] * c - d[:, 0] * s) - 0.5 * vp.width_m, 0.0)
        return float(np.min(np.hypot(qx, qy))) - _CONE_BASE_RADIUS_M

    def _learn(self) -> None:
        """After a lap on the raceline: more grip where the car kept to the line, less where it left it.

        A station's grip share rises by ``learn_step`` (up to ``learn_max``) when the car's largest offset from
        the line at it and over the ``learn_ahead_m`` after it stayed within ``learn_ok_m`` and its footprint
        kept ``learn_clear_m`` from the cones, and falls by two steps (not below ``grip_scale``) when the offset
        passed ``learn_bad_m`` or the clearance fell below half of ``learn_clear_m`` there: the speed into a
        corner shows on its exit. Stations the car did not pass on the line this lap (the join) keep theirs. The
        profile is rebuilt with the learnt shares.
        """
        rp = self.pp.raceline
        dev, self._race_dev = self._race_dev, np.full(len(self._race_dev), np.nan)
        clear, self._race_clear = self._race_clear, np.full(len(self._race_clear), np.nan)
        line = self.raceline
        if rp.learn_step <= 0.0 or line is None or not np.isfinite(dev).any():
            return
        n = len(dev)
        ahead = int(round(rp.learn_ahead_m / (line.length_m / n)))
        seen = np.isfinite(dev)
        d = np.where(seen, dev, 0.0)
        c = np.where(np.isfinite(clear), clear, np.inf)
        blame, near, covered = d.copy(), c.copy(), seen.copy()
        for k in range(1, ahead + 1):
            blame = np.maximum(blame, np.roll(d, -k))
            near = np.minimum(near, np.roll(c, -k))
            covered |= np.roll(seen, -k)
        g0 = rp.grip_scale
        g = np.maximum(self.race_grip, g0)
        up = covered & (blame <= rp.learn_ok_m) & (near >= rp.learn_clear_m)
        down = covered & ((blame > rp.learn_bad_m) | (near < 0.5 * rp.learn_clear_m))
        self._race_ceiling = np.where(
            down, np.minimum(self._race_ceiling, g - rp.learn_step), self._race_ceiling
        )
        g = np.where(up, np.minimum(g + rp.learn_step, max(rp.learn_max, g0)), g)
        g = np.where(down, g - 2.0 * rp.learn_step, g)
        g = np.maximum(np.minimum(g, self._race_ceiling), g0)
        self.race_grip = g
        self.race_v = _raceline_speed(line, self.vp, self.pp, self.mp, g)
        log.info(
            "raceline learnt: grip share %.3f-%.3f (mean %.3f), %d stations up, %d down; worst offset %.2f m, "
            "least cone clearance %.2f m",
            float(g.min()),
            float(g.max()),
            float(g.mean()),
            int(up.sum()),
            int(down.sum()),
            float(d.max()),
            float(c.min()),
        )

    def _path_curvature(self, inp: MissionInput) -> float:
        """Curvature of the path the car follows now, at the car (0 without one)."""
        last = self._last_safe
        if last is None or len(last.xy) < 2 or len(last.curvature) != len(last.xy):
            return 0.0
        i, _, _, _ = project(last.xy, np.array([inp.x, inp.y]))
        return float(last.curvature[min(i, len(last.curvature) - 1)])

    def _pre_stop(self, inp: MissionInput, window: np.ndarray, i_car: int) -> None:
        """On the last lap, fix the stop point ``stop_after_finish_m`` past the finish line as soon as it lies
        on the window ahead: the car brakes for it from the raceline speed in time to stop inside the stop
        zone (set only after crossing the line, at full speed it would stop far beyond it)."""
        target = int(self.mp.laps or 10)
        if self.stop_xy is not None or self.laps != target - 1 or len(window) < 3:
            return
        # well into the lap (the map's count and our own may see the line a metre apart)
        assert self.raceline is not None
        if self._lap_m < 0.5 * self.raceline.length_m:
            return
        c = self.counter
        along = c.along(window[:, 0], window[:, 1])
        lat = c.lateral(window[:, 0], window[:, 1])
        k = np.flatnonzero((along[:-1] < 0.0) & (along[1:] >= 0.0) & (np.abs(lat[1:]) <= c.half_width_m))
        k = k[k + 1 > i_car]
        if len(k) == 0:
            return
        s = arc_length(window)
        j = int(k[0]) + 1
        target_s = s[j] + float(self.mp.stop_after_finish_m or 12.0)
        if target_s > s[-1] - 1.0:
            return
        self.stop_xy = np.array([np.interp(target_s, s, window[:, 0]), np.interp(target_s, s, window[:, 1])])
        self.stop_reason = f"{target} laps done"

    def _race_window(self, inp: MissionInput) -> _Plan:
        line = self.raceline
        assert line is not None and self.race_v is not None
        xy = line.xy
        n = len(xy)
        p = np.array([inp.x, inp.y])
        if self._race_idx is None:
            i = int(np.argmin(np.hypot(*(xy - p).T)))
        else:
            idx = (self._race_idx + np.arange(-10, 40)) % n
            i = int(idx[int(np.argmin(np.hypot(*(xy[idx] - p).T)))])
            if float(np.hypot(*(xy[i] - p))) > 3.0:
                i = int(np.argmin(np.hypot(*(xy - p).T)))
        self._race_idx = i
        ds = line.length_m / n
        back = int(round(4.0 / ds))
        # never more than one loop (less 10 m): on a short loop a longer window passes the car twice, and
        # the car's (or the stop point's) projection could land on the wrong pass
        ahead = min(int(round(self.pp.horizon_m * 1.5 / ds)), n - back - int(round(10.0 / ds)))
        idx = (i + np.arange(-back, ahead)) % n
        window, kappa = xy[idx], line.curvature[idx]
        if self._join is not None:
            window, kappa = self._joined(idx, back)
        elif inp.driving:
            off = abs(float(np.dot(p - xy[i], self._race_nrm[i])))
            self._race_dev[i] = np.fmax(self._race_dev[i], off)
            self._race_clear[i] = np.fmin(self._race_clear[i], self._clearance(inp))
        self._pre_stop(inp, window, back)
        return _Plan(
            window,
            kappa,
            self.race_left,
            self.race_right,
            kind="raceline",
            v_cap=float(self.mp.max_speed_mps or 20.0),
            v_end=float(self.race_v[idx[-1]]),
            v_ref=self.race_v[idx],
            budgets=False,
            speed_curvature=_learnt_curvature(kappa, self.race_grip[idx], self.pp.raceline.grip_scale),
        )

    def _joined(self, idx: np.ndarray, back: int) -> tuple[np.ndarray, np.ndarray]:
        """The window ``idx`` of the raceline (the car at ``idx[back]``) with the join's offsets applied, and
        its curvature; the join ends once the car is past it."""
        assert self._join is not None and self.raceline is not None
        line = self.raceline
        n = len(line.xy)
        i0, offsets = self._join
        m = len(offsets)
        # stations from the join's start, counted along the window (which never wraps a whole loop)
        r_car = (int(idx[back]) - i0 + n // 2) % n - n // 2
        if r_car >= m:
            self._join = None
            return line.xy[idx], line.curvature[idx]
        r = r_car + np.arange(len(idx)) - back
        ds = line.length_m / n
        bend = (offsets[2] - 2.0 * offsets[1] + offsets[0]) / ds**2 if m > 2 else 0.0
        slope = (offsets[1] - offsets[0]) / ds - 0.5 * bend * ds
        # before the join's start: the curve through the car's pose (its heading and curvature); after its
        # end: the raceline
        x = r * ds
        off = np.where(r < 0, offsets[0] + slope * x + 0.5 * bend * x**2, offsets[np.clip(r, 0, m - 1)])
        off[r >= m] = 0.0
        window = line.xy[idx] + normals(line.xy, closed=True)[idx] * off[:, None]
        return window, discrete_curvature(window)


_RaceResult = tuple[Raceline, np.ndarray, np.ndarray, np.ndarray]
_WORKER: ThreadPoolExecutor | None = None


def _worker() -> ThreadPoolExecutor:
    """The one thread that runs the missions' long jobs (created on first use)."""
    global _WORKER
    if _WORKER is None:
        _WORKER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="planning-job")
    return _WORKER


def _make_raceline(
    loop: np.ndarray,
    cones_xy: np.ndarray,
    colors: np.ndarray,
    vp: VehicleParams,
    pp: PlanningParams,
    mp: MissionParams,
) -> _RaceResult:
    """The raceline of the closed map and its speed profile, from the first lap's trajectory ``loop`` (from the
    start line on).

    Returns:
        ``(line, speed, left, right)``: the raceline, its closed speed profile and the ordered boundaries.

    Raises:
        RacelineError: too few boundary cones, no solution, or a line that passes too close to a cone.
    """
    try:
        ref, _ = smooth(loop, 1.0, smoothing_m=0.3, closed=True)
        left, right = ordered_boundaries(cones_xy, colors, ref)
        if len(left) < 4 or len(right) < 4:
            raise RacelineError(f"too few boundary cones ({len(left)} left, {len(right)} right)")
        guess = reference_from_boundaries(left, right, pp.raceline.ds_m)
        line = min_curvature_raceline(left, right, vp, pp.raceline, reference=guess)
    except ValueError as exc:  # RacelineError included
        raise RacelineError(str(exc)) from exc
    # every cone must stay clear of the car on the raceline
    clear = point_distances(cones_xy, line.xy, closed=True)
    if len(clear) and float(np.min(clear)) < 0.5 * vp.width_m:
        raise RacelineError(f"raceline passes {float(np.min(clear)):.2f} m from a cone")
    return line, _raceline_speed(line, vp, pp, mp), left, right


def _raceline_speed(
    line: Raceline, vp: VehicleParams, pp: PlanningParams, mp: MissionParams, grip: np.ndarray | None = None
) -> np.ndarray:
    """The raceline's closed speed profile at ``grip_scale`` of the tyres, or at a grip share per station
    (``grip``, at least ``grip_scale``): its curvature scaled by ``grip_scale / grip`` asks each station's
    lateral force of the friction circle at its own share, while braking and driving keep ``grip_scale``'s
    limits (headroom for the controller)."""
    g0 = pp.raceline.grip_scale
    limits = SpeedLimits.from_vehicle(
        vp,
        axle_limits=True,
        split=mp.torque_split or "fixed",
        grip_scale=g0,
        v_max_mps=float(mp.max_speed_mps or 20.0),
        a_brake_max_mps2=pp.decel_mps2 * 1.5,
        combined=True,
    )
    kappa = line.curvature if grip is None else _learnt_curvature(line.curvature, grip, g0)
    return speed_profile(line.s, kappa, limits, closed=True)


def _learnt_curvature(kappa: np.ndarray, grip: np.ndarray, grip_scale: float) -> np.ndarray:
    """The curvature a profile at ``grip_scale`` sees for stations learnt at ``grip`` (at least
    ``grip_scale``): ``kappa * grip_scale / grip``, their lateral force at their own share."""
    return kappa * (grip_scale / np.maximum(grip, grip_scale))


def _join_offsets(
    line: Raceline, inp: MissionInput, length_m: float, kappa0: float = 0.0
) -> tuple[int, np.ndarray] | None:
    """Where the car meets a new raceline: the first index at the car and the lateral offsets from the line
    (left +) of a quintic that starts at the car's position, heading and path curvature ``kappa0`` and ends on
    the line, tangent to it and with the line's curvature, ``length_m`` on; None when the car is on it already.

    The curvature matters where the car corners when the line takes over: a join that starts straight asks
    for a steering step the car answers with a swing across the line."""
    xy = line.xy
    n = len(xy)
    # the car's projection: on the segment from station i, ``along`` past it
    i, frac, _, _ = project(xy, np.array([inp.x, inp.y]), closed=True)
    seg = xy[(i + 1) % n] - xy[i]
    along = frac * float(np.hypot(*seg))
    normal = normals(xy, closed=True)[i]
    foot = xy[i] + seg * frac
    d0 = float(np.dot([inp.x - foot[0], inp.y - foot[1]], normal))
    k_line = float(line.curvature[i])
    heading = math.atan2(-normal[0], normal[1]) + k_line * along  # the line's heading at the projection
    slope = math.tan(max(-0.5, min(0.5, math.remainder(inp.yaw - heading, math.tau))))
    # an offset curve's curvature: the line's at that offset plus the offset's second derivative
    bend = kappa0 - k_line / max(1.0 - k_line * d0, 0.2)
    bend = max(-_JOIN_MAX_BEND, min(_JOIN_MAX_BEND, bend))
    ds = line.length_m / n
    m = min(int(round(length_m / ds)), n // 3)
    if m < 2 or (abs(d0) < 0.05 and abs(slope) < 0.02 and abs(bend) < 0.01):
        return None
    length = m * ds
    # from the car's projection on (station i lies ``along`` behind it: the curve's extension there)
    u = (np.arange(m) * ds - along) / length
    # quintic Hermite: o(0) = d0, o'(0) = slope, o''(0) = bend, o = o' = o'' = 0 at L
    h0 = 1.0 - 10.0 * u**3 + 15.0 * u**4 - 6.0 * u**5
    h1 = u - 6.0 * u**3 + 8.0 * u**4 - 3.0 * u**5
    h2 = 0.5 * u**2 - 1.5 * u**3 + 1.5 * u**4 - 0.5 * u**5
    return i, d0 * h0 + slope * length * h1 + bend * length**2 * h2


_JOIN_MAX_BEND = 0.3  # [1/m] the largest curvature difference a join starts with
_CONE_BASE_RADIUS_M = 0.114  # a small cone's base (228 mm square) [m]
_TAKE_MAX_LATERAL_MPS2 = 6.0  # the raceline takes over where the car corners at no more than this
_TAKE_MAX_WAIT_S = 10.0  # and at the latest this long after it is ready


# --------------------------------------------------------------------------------------- EBS test
EBS_CORRIDOR_MARGIN_M = 0.3  # clearance kept to the cones beside the straight [m]
EBS_AHEAD_MARGIN_M = 1.0  # and between the car's nose and the first cone ahead of it [m]
EBS_RULE_SPEED_MPS = 40.0 / 3.6  # the test speed of the rules: the RES is pressed from here on [m/s]
EBS_SPEED_MARGIN_MPS = 0.5  # the straight must allow this much over it [m/s]
EBS_STRAIGHT_GRIP_SHARE = 0.9  # share of the tyres' friction the straight's end may brake with
# the speed control brakes this much ahead of the profile (control.speed_preview_s) [s]
EBS_CONTROL_LAG_S = 0.3
EBS_CHOOSE_M = 0.5  # the straight is chosen before the car has driven this far [m]
EBS_SEARCH_YAW_RAD = 0.3  # the straights searched round the staging heading [rad]
EBS_SEARCH_OFFSET_M = 1.0  # and sideways of the staging point [m]
EBS_AXIS_FIT_M = 25.0  # the lane axis is fitted on the cones this far ahead (the straight the test uses) [m]


class EbsTestMission(AccelerationMission):
    """Accelerate hard to the test speed; the EBS (RES) stop ends it.

    Where the lane starts with a straight long enough for the test (the run-up to 40 km/h and a service-brake
    stop from it, should no RES come), the path is that straight: the fitted lane axis (as in acceleration), or
    where that axis has no room (a lane that bends soon), the line through the staging area with the most room
    beside it among those that have it. Not the local planner's short path that ends in the unknown, so the
    speed profile may reach the test speed within the first few metres with the ``ebs_accel_mps2`` budget. The
    straight ends before the first cone inside the car's corridor. Where no straight has the room, the car does
    not move: the mission says why and finishes at standstill (it never drives a straight line through cones,
    nor a fast lap of an unknown lane, to look for a straight).
    """

    mission = Mission.EBS_TEST
    refused = ""  # set when no straight ahead of the staging point has the room: why the car stays

    def _needed_m(self) -> float:
        """Straight the test needs: the run-up to the rule's test speed and a service-brake stop from it.

        The speed profile stops the car at the straight's end on its own, so it must reach the test speed (where
        the RES is pressed) before it has to brake for that end.
        """
        v = EBS_RULE_SPEED_MPS + EBS_SPEED_MARGIN_MPS
        return 0.5 * v * v * (1.0 / self.mp.ebs_accel_mps2 + 1.0 / self._decel()) + v * EBS_CONTROL_LAG_S

    def _decel(self) -> float:
        """Braking budget for the straight's end: the tyres' on a straight (a known, clear one), at least the
        planning budget."""
        return max(self.pp.decel_mps2, EBS_STRAIGHT_GRIP_SHARE * self.vp.tyre.mu * 9.81)

    def _v_test(self) -> float:
        return min(self.mp.ebs_target_speed_mps, float(self.mp.max_speed_mps or self.mp.ebs_target_speed_mps))

    def _straight_room(
        self, inp: MissionInput, p: np.ndarray, yaw: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Free length and side clearance of candidate straights (lines through ``p`` (K, 2) along ``yaw`` (K,)).

        Returns:
            ``(free (K,), clearance (K,))``: the length [m] the car's position may drive before the first cone in
            its corridor (less its nose and a margin; ``inf`` when none) and the smallest lateral distance [m] of
            a cone beside the straight over the length the test needs.
        """
        h = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
        rel = np.asarray(inp.cones_xy, float)[None, :, :] - p[:, None, :]
        along = np.einsum("knd,kd->kn", rel, h)
        lat = rel[..., 1] * h[:, None, 0] - rel[..., 0] * h[:, None, 1]
        s_car = np.einsum("kd,kd->k", np.array([inp.x, inp.y])[None, :] - p, h)[:, None]
        nose = 0.5 * self.vp.length_m + self.vp.footprint_offset_m
        half = 0.5 * self.vp.width_m + _CONE_BASE_RADIUS_M + EBS_CORRIDOR_MARGIN_M
        ahead = along > s_car
        hit = ahead & (np.abs(lat) < half)
        first = np.where(hit, along, np.inf).min(axis=1, initial=np.inf)
        free = first - nose - EBS_AHEAD_MARGIN_M
        beside = ahead & (along < s_car + self._needed_m() + nose + EBS_AHEAD_MARGIN_M)
        clearance = np.where(beside, np.abs(lat), np.inf).min(axis=1, initial=np.inf)
        return free, clearance

    def _choose_straight(self, inp: MissionInput) -> tuple[tuple[np.ndarray, float] | None, float]:
        """The straight for the test, before the car moves: the fitted lane axis where it has the room, else the
        line with the most side clearance among those through the staging area that do.

        Returns:
            ``((point (2,), yaw) or None when no line has the room, the fitted axis's free length [m])``.
        """
        assert self.start is not None
        need = self._needed_m()
        p, yaw = fit_lane_axis(inp.cones_xy, inp.colors, self.axis_p, self.axis_yaw, length_m=EBS_AXIS_FIT_M)
        axis_free = float(self._straight_room(inp, p[None, :], np.array([yaw]))[0][0])
        if axis_free >= need:
            return (p, yaw), axis_free
        x0, y0, yaw0 = self.start
        dy, off = np.meshgrid(
            np.linspace(-EBS_SEARCH_YAW_RAD, EBS_SEARCH_YAW_RAD, 41),
            np.linspace(-EBS_SEARCH_OFFSET_M, EBS_SEARCH_OFFSET_M, 13),
        )
        yaws = yaw0 + dy.ravel()
        pts = np.array([x0, y0])[None, :] + off.ravel()[:, None] * np.stack(
            [-np.sin(yaws), np.cos(yaws)], axis=1
        )
        free, clearance = self._straight_room(inp, pts, yaws)
        ok = free >= need
        if not ok.any():
            return None, axis_free
        k = int(np.argmax(np.where(ok, clearance, -np.inf)))
        return (pts[k], float(yaws[k])), axis_free

    def _plan(self, inp: MissionInput) -> _Plan | None:
        if not self.refused and len(inp.cones_xy) and self.driven_m < EBS_CHOOSE_M:
            chosen, axis_free = self._choose_straight(inp)
            if chosen is None:
                self.refused = (
                    f"EBS test refused: no straight of {self._needed_m():.1f} m clear of cones ahead of the "
                    f"staging point (the lane axis has {max(axis_free, 0.0):.1f} m); stage the car on a straight"
                )
                log.warning("%s", self.refused)
            else:
                self.axis_p, self.axis_yaw = chosen
        if self.refused:
            # a valid path that stands: the car stays where it is (no stale path fault), and says why
            self.stop_xy, self.stop_reason = np.array([inp.x, inp.y]), self.refused
            xy = _straight(np.array([inp.x, inp.y]), inp.yaw, -1.0, 1.0, self.pp.speed.ds_m)
            return _Plan(xy, np.zeros(len(xy)), kind="mission", v_cap=0.0, v_end=0.0, stop_s=0.0)
        p0, _h = self._frame()
        # the straight ends before the first cone in the car's corridor (one seen late cuts it short)
        free = float(self._straight_room(inp, p0[None, :], np.array([self.axis_yaw]))[0][0])
        end = max(min(self.mp.ebs_run_m + 20.0, free), -2.0)
        xy = _straight(p0, self.axis_yaw, -3.0, end, self.pp.speed.ds_m)
        stop_s = max(min(self.mp.ebs_run_m, free), -3.0) + 3.0  # the path starts 3 m behind the staging point
        return _Plan(xy, np.zeros(len(xy)), kind="mission", v_cap=self._v_test(), v_end=0.0, stop_s=stop_s)

    def _speed(self, inp: MissionInput, plan: _Plan) -> np.ndarray:
        """The base profile with the EBS test's acceleration and braking budgets."""
        pp = self.pp
        self.pp = pp.model_copy(
            update={
                "speed": pp.speed.model_copy(update={"accel_mps2": self.mp.ebs_accel_mps2}),
                "decel_mps2": self._decel(),
            }
        )
        try:
            return MissionLogic._speed(self, inp, plan)
        finally:
            self.pp = pp

    def _advance(self, inp: MissionInput, plan: _Plan | None) -> None:
        if self.refused and self._standstill(inp):
            self.finished = True  # the car never moved: nothing to test here
        if self.driven_m >= self.mp.ebs_run_m:
            self._set_stop(inp, plan, 0.0, "EBS test run length reached")
        if self.driven_m > 5.0 and self._standstill(inp):
            self.finished = True

    def update(self, inp: MissionInput) -> MissionOutput:
        out = MissionLogic.update(self, inp)
        if (
            inp.as_state is ASState.EMERGENCY
            and self.driven_m > 5.0
            and self._standstill(inp)
            and not self.finished
        ):
            # the emergency brake stopped the car after the run: the test is done
            self.finished = True
            return MissionOutput(
                out.xy,
                out.curvature,
                np.zeros(len(out.xy)),
                out.left,
                out.right,
                out.valid,
                "stopped by the EBS",
                out.kind,
                True,
                out.laps,
                True,
            )
        return out


# ------------------------------------------------------------------------------------- inspection
class InspectionMission(MissionLogic):
    """Jacked-up car: slow wheel speed and a steering sine (the controller's), then stop."""

    mission = Mission.INSPECTION

    def _plan(self, inp: MissionInput) -> _Plan | None:
        assert self.start is not None
        x0, y0, yaw0 = self.start
        xy = _straight(np.array([x0, y0]), yaw0, -2.0, 10.0, self.pp.speed.ds_m)
        return _Plan(xy, np.zeros(len(xy)), kind="inspection", v_cap=self.mp.inspection_speed_mps, v_end=None)

    def _speed(self, inp: MissionInput, plan: _Plan) -> np.ndarray:
        elapsed = 0.0 if self._t_drive0 is None else inp.stamp - self._t_drive0
        spinning = self._t_drive0 is not None and elapsed < self.mp.inspection_duration_s
        return np.full(len(plan.xy), self.mp.inspection_speed_mps if spinning else 0.0)

    def _advance(self, inp: MissionInput, plan: _Plan | None) -> None:
        assert self._t_drive0 is not None
        elapsed = inp.stamp - self._t_drive0
        if elapsed >= self.mp.inspection_duration_s:
            self.stop_reason = "inspection done"
            self.stop_xy = np.array([inp.x, inp.y])
            if self._standstill(inp) or elapsed >= self.mp.inspection_duration_s + 2.5:
                self.finished = True


# ----------------------------------------------------------------------------------------- manual
class ManualMission(AutocrossMission):
    """The driver drives: plan for display at zero speed, count laps, never finish."""

    mission = Mission.MANUAL

    def update(self, inp: MissionInput) -> MissionOutput:
        if self.start is None:
            self.start = (inp.x, inp.y, inp.yaw)
            self._on_start(inp)
        self._count(inp)
        plan = self._local(inp, self._v_explore())
        if plan is None:
            return MissionOutput(valid=False, reason=self._fail_reason, laps=self.laps)
        return MissionOutput(
            plan.xy,
            plan.curvature,
            np.zeros(len(plan.xy)),
            plan.left,
            plan.right,
            True,
            "manual driving",
            plan.kind,
            False,
            self.laps,
            False,
        )


_MISSIONS: dict[Mission, type[MissionLogic]] = {
    Mission.ACCELERATION: AccelerationMission,
    Mission.SKIDPAD: SkidpadMission,
    Mission.AUTOCROSS: AutocrossMission,
    Mission.TRACKDRIVE: TrackdriveMission,
    Mission.EBS_TEST: EbsTestMission,
    Mission.INSPECTION: InspectionMission,
    Mission.MANUAL: ManualMission,
}


def make_mission(
    mission: Mission, params: MissionParams, planning: PlanningParams, vehicle: VehicleParams
) -> MissionLogic:
    """The mission logic for ``mission``.

    Args:
        mission: which mission.
        params: its settings (None fields take the rule values).
        planning: planner settings; vehicle: the car.

    Returns:
        A fresh :class:`MissionLogic`.
    """
    return _MISSIONS[Mission(mission)](params, planning, vehicle)


__all__ = [
    "AccelerationMission",
    "AutocrossMission",
    "EbsTestMission",
    "InspectionMission",
    "LapCounter",
    "ManualMission",
    "MissionInput",
    "MissionLogic",
    "MissionOutput",
    "SkidpadMission",
    "TrackdriveMission",
    "fit_lane_axis",
    "fit_skidpad",
    "make_mission",
    "ordered_boundaries",
    "skidpad_inner_radius",
    "skidpad_layout_path",
    "skidpad_line_radius",
]

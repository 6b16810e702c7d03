"""The simulator's judge: lap timing, cones down or out, off course and the stop zone, as FSG officials do it.

The judge sees the TRUE state of the car (its CoG pose and speed) at every simulation step and the AS state,
and keeps the official record of the run. Rules it applies (FS Rules 2025, D4 to D9, see shared/RULES.md):

* **Timekeeping** is done by the photocells, so a line is crossed when the front of the car's footprint
  (``vehicle.footprint_offset_m + length_m / 2`` ahead of the CoG) crosses the line segment (the segment
  between its two end points, extended by :data:`LINE_MARGIN_M` at both ends) in the driving direction. The
  crossing time is interpolated linearly between two steps. If the car is staged with its nose already over
  the start line, the CoG is used instead for every line of that run (so lap times stay consistent).
* **Closed tracks** (autocross, trackdrive): the first crossing of the start line starts the timing, every
  later crossing completes a lap once the car has covered more than :data:`LAP_PROGRESS_FRACTION` of the lap
  length along the centreline since the last counted crossing (driving back over the line counts nothing).
* **Acceleration**: the run time is from the start line to the finish line.
* **Skidpad**: the car passes the timekeeping line between the circles five times; the four laps in between
  must be driven right, right, left, left (the circle of a lap is the side of the line the car spent it on);
  the timed result is the mean of the 2nd right and the 2nd left lap.
* **Cones down or out**: a cone is hit when the footprint rectangle touches its base circle (small cone
  radius 0.114 m, big orange 0.1425 m); each cone counts once; 2 s each, 0.2 s on skidpad.
* **Off course**: all four wheel centres outside the drivable area (bounded by the lines through the boundary
  cones); one count per excursion, re-armed once the CoG is back on the track. 10 s each in autocross and
  trackdrive, DNF in acceleration and skidpad.
* **Time limits**: acceleration and skidpad results over 25 s are a DNF; ``time_limit_s`` (if given) bounds
  every mission, counted from the start of the timing (before it starts: from the first update).
* **Stop zone**: after the last lap the car must reach standstill (v < 0.1 m/s) on the track with its front
  at most 75 m (acceleration), 25 m (skidpad) or 30 m (autocross, trackdrive) past the finish line along the
  centreline, and reach AS Finished within 30 s of stopping; otherwise it is an unsafe stop (DNF).
* **EBS test**: passes when the car comes to a standstill after the emergency brake was triggered while it
  was moving (:meth:`Judge.on_emergency`); the straight-line stop distance from the trigger point is recorded.
  AS Finished without such a trigger is a DNF. No laps are timed.
* **Inspection, manual driving**: no laps; finished at AS Finished.

An AS Emergency (outside the EBS test) ends the run with status ``"emergency"``. Once the result is decided
it no longer changes.

Hot path: :meth:`Judge.update` uses plain-float math: a cone candidate list from a KD-tree re-queried only when
the footprint has moved :data:`CONE_QUERY_MARGIN_M`, a raster of the drivable area for the wheel tests, and a
hill-climbing nearest-centreline-point search starting at the last index for the progress.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import cv2
import numpy as np
from scipy.spatial import cKDTree

from autonomy.msgs import ASState, ConeColor, JudgeStatus, Mission
from autonomy.vehicle.params import VehicleParams

log = logging.getLogger(__name__)

SMALL_CONE_RADIUS_M = 0.114  # base of a 228 x 228 mm cone [m]
BIG_CONE_RADIUS_M = 0.1425  # base of a 285 x 285 mm big orange cone [m]
CONE_PENALTY_S = 2.0  # cone down or out (D9.1.7) [s]
SKIDPAD_CONE_PENALTY_S = 0.2  # cone down or out on skidpad [s]
OFF_COURSE_PENALTY_S = 10.0  # off course in autocross / trackdrive [s]
EVENT_TIME_LIMIT_S = 25.0  # acceleration and skidpad: a result over this is a DNF [s]
STANDSTILL_MPS = 0.1  # below: the car is at a standstill [m/s]
FINISHED_WITHIN_S = 30.0  # AS Finished must follow the stop within this [s]
LAP_PROGRESS_FRACTION = 0.75  # share of the lap length to cover before a crossing counts as a lap
STOP_ZONE_M = {"acceleration": 75.0, "skidpad": 25.0, "closed": 30.0}  # zone length after the finish [m]
LINE_MARGIN_M = 1.0  # a timekeeping line reaches this far beyond its end points [m]
CONE_QUERY_MARGIN_M = 2.0  # cone candidates are re-queried after the footprint moved this far [m]
SUBSTEP_M = 0.5  # longer moves between two updates are checked for cones at this spacing [m]
RELOCATE_M = 5.0  # farther than this beyond the track edge: search the whole centreline again [m]
SKIDPAD_CENTRE_RADIUS_M = 9.125  # lane centre radius (D4), used if the centreline does not give the laps [m]
GRID_MAX_CELLS = 6_000_000  # cap on the drivable-area raster size
GRID_RES_M = 0.05  # finest raster resolution [m]
LANE_EXTENSION_M = 5.0  # open centrelines: the lane reaches this far beyond both ends [m]

_MISSION_KIND = {
    Mission.ACCELERATION: "acceleration",
    Mission.SKIDPAD: "skidpad",
    Mission.AUTOCROSS: "closed",
    Mission.TRACKDRIVE: "closed",
}
_KINDS = ("closed", "acceleration", "skidpad")
_SKIDPAD_ORDER = ("right", "right", "left", "left")


class _Line:
    """A timekeeping line: segment A-B with the unit normal ``n`` pointing in the driving direction."""

    __slots__ = ("ax", "ay", "ux", "uy", "length", "nx", "ny", "mx", "my")

    def __init__(self, pts: np.ndarray, tangent_xy: tuple[float, float]) -> None:
        ax, ay, bx, by = (float(v) for v in pts.reshape(4))
        length = math.hypot(bx - ax, by - ay)
        if not length > 0.0:
            raise ValueError(f"timekeeping line {pts.tolist()} has zero length")
        self.ax, self.ay, self.length = ax, ay, length
        self.ux, self.uy = (bx - ax) / length, (by - ay) / length
        nx, ny = -self.uy, self.ux
        if nx * tangent_xy[0] + ny * tangent_xy[1] < 0.0:
            nx, ny = -nx, -ny
        self.nx, self.ny = nx, ny
        self.mx, self.my = 0.5 * (ax + bx), 0.5 * (ay + by)

    def side(self, x: float, y: float) -> float:
        """Signed distance [m] of (x, y) ahead of the line (positive: past it in the driving direction)."""
        return (x - self.ax) * self.nx + (y - self.ay) * self.ny

    def crossing(self, x0: float, y0: float, x1: float, y1: float) -> float | None:
        """Fraction in [0, 1] of the move (x0, y0) -> (x1, y1) where it crosses the line forwards, or None."""
        s0 = (x0 - self.ax) * self.nx + (y0 - self.ay) * self.ny
        s1 = (x1 - self.ax) * self.nx + (y1 - self.ay) * self.ny
        if not (s0 < 0.0 <= s1):
            return None
        f = -s0 / (s1 - s0)
        u = (x0 + f * (x1 - x0) - self.ax) * self.ux + (y0 + f * (y1 - y0) - self.ay) * self.uy
        if -LINE_MARGIN_M <= u <= self.length + LINE_MARGIN_M:
            return f
        return None


def _as_xy(a: Any, name: str, min_rows: int = 0) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < min_rows:
        raise ValueError(
            f"track.{name}: expected an (N, 2) array with N >= {min_rows}, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"track.{name}: contains non-finite values")
    return arr


class Judge:
    """The officials of one run: timing, penalties, DNF and the stop zone.

    Args:
        track: a :class:`autonomy.sim.track.Track` (uses ``name, kind, cones_xy, colors, start_line,
            finish_line, left, right, centerline, width``).
        mission: the mission being run.
        vehicle: the car (footprint ``length_m x width_m`` centred ``footprint_offset_m`` ahead of the CoG,
            wheels at ``lf_m`` / ``lr_m`` ahead / behind the CoG and ``track_m / 2`` to each side).
        laps: laps to drive on a closed track (ignored for the other missions).
        time_limit_s: DNF when the mission is not done within this [s] (None: no limit beyond the rules').

    Raises:
        ValueError: the track is malformed, does not fit the mission, or ``laps`` / ``time_limit_s`` are bad.
    """

    def __init__(
        self,
        track: Any,
        mission: Mission,
        vehicle: VehicleParams,
        laps: int,
        time_limit_s: float | None = None,
    ) -> None:
        self.mission = Mission(mission)
        kind = str(track.kind)
        if kind not in _KINDS:
            raise ValueError(f"track {track.name!r}: unknown kind {kind!r} (one of {', '.join(_KINDS)})")
        need = _MISSION_KIND.get(self.mission)
        if need is not None and need != kind:
            raise ValueError(
                f"mission {self.mission.value} needs a track of kind {need!r}; {track.name!r} is {kind!r}"
            )
        if self.mission in (Mission.AUTOCROSS, Mission.TRACKDRIVE) and (laps is None or int(laps) < 1):
            raise ValueError(f"laps must be >= 1 for {self.mission.value}, got {laps}")
        if time_limit_s is not None and not (time_limit_s > 0.0 and math.isfinite(time_limit_s)):
            raise ValueError(f"time_limit_s must be a positive number of seconds, got {time_limit_s}")
        self.track = track
        self.kind = kind
        self.vehicle = vehicle
        self.time_limit_s = time_limit_s
        self._timed = need is not None  # a mission with laps and lines
        if self.mission is Mission.SKIDPAD:
            self.laps_target = 4
        elif self.mission is Mission.ACCELERATION:
            self.laps_target = 1
        elif self._timed:
            self.laps_target = int(laps)
        else:
            self.laps_target = 0
        self._cone_penalty_s = SKIDPAD_CONE_PENALTY_S if self.mission is Mission.SKIDPAD else CONE_PENALTY_S
        self._off_course_dnf = self.mission in (Mission.ACCELERATION, Mission.SKIDPAD)

        # --- car geometry
        self._off_m = float(vehicle.footprint_offset_m)
        self._hl = 0.5 * float(vehicle.length_m)
        self._hw = 0.5 * float(vehicle.width_m)
        self._front_m = self._off_m + self._hl
        self._lf = float(vehicle.lf_m)
        self._lr = float(vehicle.lr_m)
        self._ht = 0.5 * float(vehicle.track_m)

        self._build_cones(track)
        self._build_centerline(track)
        self._build_lines(track)
        self._build_grid(track)

        # --- run state
        self._started_update = False
        self._t_first: float | None = None
        self._t = 0.0
        self._x = self._y = self._yaw = self._v = 0.0
        self._fx = self._fy = 0.0  # timing reference point (front of the footprint, or CoG)
        self._use_cog = False
        self._ci = 0
        self._s = 0.0
        self.progress_m = 0.0
        self._hit = np.zeros(len(self._cone_r), dtype=bool)
        self.cones_hit = 0
        self.off_course = 0
        self._off_armed = True
        self._cand: list[tuple[float, float, float, int]] = []
        self._qx = self._qy = math.inf
        # timing
        self._t_start: float | None = None
        self._p_last_cross = 0.0
        self._t_last_cross = 0.0
        self.lap_times_s: list[float] = []
        self._lap_lat_sum = 0.0
        self._lap_sides: list[str] = []
        self._t_done: float | None = None  # all laps done (finish crossing)
        self._p_done = 0.0
        # stop
        self._t_stop: float | None = None
        self.stopped_in_zone: bool | None = None
        self._t_as_finished: float | None = None
        self._as_state: ASState | None = None
        # emergency
        self._emerg_xy: tuple[float, float] | None = None
        self._t_emerg: float | None = None
        self._emerg_moving = False  # the car was moving when the emergency brake was triggered
        self.stop_distance_m: float | None = None
        # outcome
        self._outcome = "running"  # running | finished | dnf | emergency
        self.dnf_reason = ""
        self._t_end: float | None = None

    # ------------------------------------------------------------------------------------- building
    def _build_cones(self, track: Any) -> None:
        xy = np.asarray(track.cones_xy, dtype=np.float64).reshape(-1, 2)
        colors = np.asarray(track.colors).reshape(-1)
        if colors.shape[0] != xy.shape[0]:
            raise ValueError(f"track.colors has {colors.shape[0]} entries for {xy.shape[0]} cones")
        if not np.all(np.isfinite(xy)):
            raise ValueError("track.cones_xy contains non-finite values")
        self._cone_xy = xy
        self._cone_r = np.where(colors == int(ConeColor.BIG_ORANGE), BIG_CONE_RADIUS_M, SMALL_CONE_RADIUS_M)
        self._tree = cKDTree(xy) if len(xy) else None
        self._reach = math.hypot(self._hl, self._hw)  # footprint centre to a corner [m]
        self._q_radius = self._reach + BIG_CONE_RADIUS_M + CONE_QUERY_MARGIN_M

    def _build_centerline(self, track: Any) -> None:
        c = _as_xy(track.centerline, "centerline", 2)
        w = np.asarray(track.width, dtype=np.float64).reshape(-1)
        if w.shape[0] != c.shape[0]:
            raise ValueError(f"track.width has {w.shape[0]} entries for {c.shape[0]} centreline points")
        if not np.all(np.isfinite(w)) or np.any(w <= 0.0):
            raise ValueError("track.width must be positive and finite")
        self._closed = self.kind == "closed"
        if self._closed and c.shape[0] > 2 and np.hypot(*(c[-1] - c[0])) < 1e-6:
            c, w = c[:-1], w[:-1]
        keep = np.ones(len(c), dtype=bool)
        keep[1:] = np.hypot(*np.diff(c, axis=0).T) > 1e-9
        c, w = c[keep], w[keep]
        if len(c) < 2:
            raise ValueError("track.centerline needs at least two distinct points")
        nxt = np.roll(c, -1, axis=0) if self._closed else np.vstack([c[1:], c[-1:] + (c[-1] - c[-2])])
        seg = np.hypot(*(nxt - c).T)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        self._length_m = float(cum[-1]) if self._closed else float(cum[-2])
        cum = cum[:-1]
        prv = np.roll(c, 1, axis=0) if self._closed else np.vstack([c[:1] - (c[1] - c[0]), c[:-1]])
        tan = nxt - prv
        tan /= np.maximum(np.hypot(*tan.T), 1e-12)[:, None]
        self._c = c
        self._cw = w
        self._cx, self._cy = c[:, 0].tolist(), c[:, 1].tolist()
        self._tx, self._ty = tan[:, 0].tolist(), tan[:, 1].tolist()
        self._cum = cum.tolist()
        self._m = len(c)
        self._ctree = cKDTree(c)
        self._relocate_d2 = (0.5 * float(w.max()) + RELOCATE_M) ** 2

    def _centerline_crossings(self, line: _Line) -> list[tuple[float, float, float]]:
        """Where the centreline crosses ``line`` (in either direction): (arc length [m], tangent x, y)."""
        c = self._c
        nxt = np.roll(c, -1, axis=0) if self._closed else c[1:]
        cur = c if self._closed else c[:-1]
        s0 = (cur[:, 0] - line.ax) * line.nx + (cur[:, 1] - line.ay) * line.ny
        s1 = (nxt[:, 0] - line.ax) * line.nx + (nxt[:, 1] - line.ay) * line.ny
        out = []
        for i in np.flatnonzero((s0 < 0.0) != (s1 < 0.0)):
            f = s0[i] / (s0[i] - s1[i])
            px, py = cur[i] + f * (nxt[i] - cur[i])
            u = (px - line.ax) * line.ux + (py - line.ay) * line.uy
            if -LINE_MARGIN_M <= u <= line.length + LINE_MARGIN_M:
                d = nxt[i] - cur[i]
                n = math.hypot(d[0], d[1])
                out.append((self._cum[i] + f * n, d[0] / n, d[1] / n))
        return out

    def _line(self, pts: Any, name: str) -> _Line:
        p = _as_xy(pts, name, 2)[:2]
        mid = p.mean(axis=0)
        probe = _Line(p, (1.0, 0.0))
        cross = self._centerline_crossings(probe)
        if cross:
            best = min(cross, key=lambda cr: abs(cr[0] - self._cum[self._nearest_index(mid[0], mid[1])]))
            tangent = (best[1], best[2])
        else:
            i = self._nearest_index(mid[0], mid[1])
            tangent = (self._tx[i], self._ty[i])
        return _Line(p, tangent)

    def _build_lines(self, track: Any) -> None:
        self._start = self._line(track.start_line, "start_line")
        self._finish = (
            self._line(track.finish_line, "finish_line") if self.kind == "acceleration" else self._start
        )
        self._lap_len_m = self._length_m
        if self.kind == "skidpad":
            fwd = [
                cr[0]
                for cr in self._centerline_crossings(self._start)
                if cr[1] * self._start.nx + cr[2] * self._start.ny > 0.0
            ]
            laps = np.diff(sorted(fwd))
            laps = laps[laps > 10.0]
            self._lap_len_m = float(laps.min()) if len(laps) else 2.0 * math.pi * SKIDPAD_CENTRE_RADIUS_M

    def _build_grid(self, track: Any) -> None:
        """Raster of the drivable area, looked up by :meth:`on_track`.

        Closed tracks: the area between the left and the right cone lines (united with the lane around the
        centreline if those lines do not hold the centreline). Acceleration: the lane around the centreline
        united with the area between the cone lines. Skidpad: the lane around the centreline (its cone rings
        overlap). Open centrelines are extended by :data:`LANE_EXTENSION_M` at both ends.
        """
        c, w = self._c, self._cw
        tan = np.column_stack([self._tx, self._ty])
        if not self._closed:
            c = np.vstack([c[:1] - LANE_EXTENSION_M * tan[:1], c, c[-1:] + LANE_EXTENSION_M * tan[-1:]])
            w = np.r_[w[:1], w, w[-1:]]
            tan = np.vstack([tan[:1], tan, tan[-1:]])
        left = np.asarray(track.left, dtype=np.float64).reshape(-1, 2)
        right = np.asarray(track.right, dtype=np.float64).reshape(-1, 2)
        pts = [c - 0.5 * w.max(), c + 0.5 * w.max()]
        if self.kind != "skidpad":
            pts += [p for p in (left, right) if len(p)]
        allp = np.vstack(pts)
        lo = allp.min(axis=0) - 2.0
        span = allp.max(axis=0) + 2.0 - lo
        res = max(GRID_RES_M, math.sqrt(float(span[0] * span[1]) / GRID_MAX_CELLS))
        nx, ny = int(math.ceil(span[0] / res)) + 1, int(math.ceil(span[1] / res)) + 1
        self._gx0, self._gy0 = float(lo[0]), float(lo[1])
        self._gres = res
        self._gnx, self._gny = nx, ny
        shift = 4
        scale = res / (1 << shift)

        def fill(polys: list[np.ndarray]) -> np.ndarray:
            g = np.zeros((ny, nx), dtype=np.uint8)
            for poly in polys:
                cv2.fillPoly(g, [np.round((poly - lo) / scale).astype(np.int32)], 1, cv2.LINE_8, shift=shift)
            return g

        half = (0.5 * w)[:, None] * np.column_stack([-tan[:, 1], tan[:, 0]])
        le, ri = c + half, c - half
        n = len(c)
        quads = [
            np.array([le[i], le[(i + 1) % n], ri[(i + 1) % n], ri[i]])
            for i in range(n if self._closed else n - 1)
        ]
        if self.kind == "closed" and len(left) >= 3 and len(right) >= 3:
            grid = fill([left]) ^ fill([right])
            self._gbytes = grid.tobytes()
            inside = sum(self.on_track(x, y) for x, y in zip(self._cx, self._cy, strict=True))
            if inside < self._m:
                log.warning(
                    "track %r: the cone lines leave %d centreline points out; adding the lane",
                    track.name,
                    self._m - inside,
                )
                grid |= fill(quads)
        elif self.kind == "acceleration" and len(left) >= 2 and len(right) >= 2:
            grid = fill(quads) | fill([np.vstack([left, right[::-1]])])
        else:
            grid = fill(quads)
        self._gbytes = grid.tobytes()

    # ---------------------------------------------------------------------------------------- queries
    def on_track(self, x: float, y: float) -> bool:
        """Whether the point (x, y) [m, map] is inside the track boundaries."""
        col = int((x - self._gx0) / self._gres + 0.5)
        row = int((y - self._gy0) / self._gres + 0.5)
        if col < 0 or row < 0 or col >= self._gnx or row >= self._gny:
            return False
        return self._gbytes[row * self._gnx + col] != 0

    def _nearest_index(self, x: float, y: float) -> int:
        return int(self._ctree.query((x, y))[1])

    def _locate(self, x: float, y: float) -> None:
        """Advance ``_ci`` to the nearest centreline point by hill climbing from the last one."""
        cx, cy, m, closed = self._cx, self._cy, self._m, self._closed
        i = self._ci
        best = (cx[i] - x) ** 2 + (cy[i] - y) ** 2
        for step in (1, -1):
            moved = False
            while True:
                improved = False
                for k in (step, 2 * step):
                    j = i + k
                    if closed:
                        j %= m
                    elif j < 0 or j >= m:
                        continue
                    d = (cx[j] - x) ** 2 + (cy[j] - y) ** 2
                    if d < best:
                        best, i, improved = d, j, True
                        break
                if not improved:
                    break
                moved = True
            if moved:
                break
        if best > self._relocate_d2:
            i = self._nearest_index(x, y)
        self._ci = i

    def _arc(self, x: float, y: float) -> float:
        i = self._ci
        return self._cum[i] + (x - self._cx[i]) * self._tx[i] + (y - self._cy[i]) * self._ty[i]

    # ---------------------------------------------------------------------------------------- inputs
    def update(self, t: float, x: float, y: float, yaw: float, v: float) -> None:
        """One simulation step with the TRUE CoG pose and speed.

        Args:
            t: sim time [s], non-decreasing.
            x, y: CoG position [m] in map.
            yaw: heading [rad], counter-clockwise from map x.
            v: speed [m/s].
        """
        if not math.isfinite(t + x + y + yaw + v):  # any nan or inf makes the sum non-finite
            log.warning("judge: non-finite state at t=%r ignored", t)
            return
        c, s = math.cos(yaw), math.sin(yaw)
        fx = x + self._front_m * c
        fy = y + self._front_m * s
        if not self._started_update:
            self._first_update(t, x, y, yaw, v, fx, fy)
            return
        if t < self._t:
            log.warning("judge: time went back from %.4f to %.4f; sample ignored", self._t, t)
            return
        t0, x0, y0, yaw0 = self._t, self._x, self._y, self._yaw
        rx0, ry0 = self._fx, self._fy
        rx1, ry1 = (x, y) if self._use_cog else (fx, fy)
        self._t, self._x, self._y, self._yaw, self._v = t, x, y, yaw, v
        self._fx, self._fy = rx1, ry1

        # progress along the centreline
        self._locate(x, y)
        s_new = self._arc(x, y)
        ds = s_new - self._s
        if self._closed:
            half = 0.5 * self._length_m
            if ds > half:
                ds -= self._length_m
            elif ds < -half:
                ds += self._length_m
        p0 = self.progress_m
        self._s = s_new
        self.progress_m = p0 + ds

        if self._outcome != "running":
            self._track_stop(t, x, y, v)
            return

        # cones down or out
        if self._tree is not None:
            dist = math.hypot(x - x0, y - y0)
            if dist > SUBSTEP_M:
                n = int(math.ceil(dist / SUBSTEP_M))
                dyaw = math.remainder(yaw - yaw0, 2.0 * math.pi)
                for k in range(1, n):
                    f = k / n
                    yk = yaw0 + f * dyaw
                    self._cones(x0 + f * (x - x0), y0 + f * (y - y0), math.cos(yk), math.sin(yk))
            self._cones(x, y, c, s)

        # off course: all four wheels outside
        lfc, lfs, lrc, lrs = self._lf * c, self._lf * s, self._lr * c, self._lr * s
        tc, ts = self._ht * c, self._ht * s
        on = self.on_track
        if on(x, y):
            self._off_armed = True
        elif (
            self._off_armed
            and not on(x + lfc - ts, y + lfs + tc)
            and not on(x + lfc + ts, y + lfs - tc)
            and not on(x - lrc - ts, y - lrs + tc)
            and not on(x - lrc + ts, y - lrs - tc)
        ):
            self._off_armed = False
            self.off_course += 1
            if self._off_course_dnf:
                self._dnf(t, "off course")

        if self._timed and self._outcome == "running":
            self._timing(t0, t, rx0, ry0, rx1, ry1, p0, x, y)
        self._track_stop(t, x, y, v)
        self._check_time(t)

    def _first_update(self, t: float, x: float, y: float, yaw: float, v: float, fx: float, fy: float) -> None:
        self._started_update = True
        self._t_first = t
        self._t, self._x, self._y, self._yaw, self._v = t, x, y, yaw, v
        self._ci = self._nearest_index(x, y)
        self._s = self._arc(x, y)
        line = self._start
        front_over = line.side(fx, fy) >= 0.0 > line.side(x, y)
        u = (x - line.ax) * line.ux + (y - line.ay) * line.uy
        self._use_cog = front_over and -LINE_MARGIN_M <= u <= line.length + LINE_MARGIN_M
        self._fx, self._fy = (x, y) if self._use_cog else (fx, fy)
        if self._tree is not None:
            self._cones(x, y, math.cos(yaw), math.sin(yaw))
        self._check_time(t)

    def _cones(self, x: float, y: float, c: float, s: float) -> None:
        """Count the cones the footprint rectangle touches with the CoG at (x, y) and heading (c, s)."""
        ox = x + self._off_m * c
        oy = y + self._off_m * s
        if (ox - self._qx) ** 2 + (oy - self._qy) ** 2 > CONE_QUERY_MARGIN_M**2:
            self._qx, self._qy = ox, oy
            assert self._tree is not None
            idx = self._tree.query_ball_point((ox, oy), self._q_radius)
            xy, r, hit = self._cone_xy, self._cone_r, self._hit
            self._cand = [(float(xy[i, 0]), float(xy[i, 1]), float(r[i]), i) for i in idx if not hit[i]]
        if not self._cand:
            return
        hl, hw = self._hl, self._hw
        reach = self._reach + BIG_CONE_RADIUS_M
        reach2 = reach * reach
        hits = None
        for cand in self._cand:
            dx = cand[0] - ox
            dy = cand[1] - oy
            if dx * dx + dy * dy > reach2:
                continue
            qx = abs(dx * c + dy * s) - hl
            qy = abs(dy * c - dx * s) - hw
            qx = qx if qx > 0.0 else 0.0
            qy = qy if qy > 0.0 else 0.0
            if qx * qx + qy * qy <= cand[2] * cand[2]:
                hits = [cand] if hits is None else [*hits, cand]
        if hits:
            for cand in hits:
                self._hit[cand[3]] = True
                self.cones_hit += 1
                self._cand.remove(cand)

    def _timing(
        self,
        t0: float,
        t1: float,
        rx0: float,
        ry0: float,
        rx1: float,
        ry1: float,
        p0: float,
        x: float,
        y: float,
    ) -> None:
        """Line crossings of the timing reference point between the last step and this one."""
        if self.mission is Mission.SKIDPAD and self._t_start is not None:
            lt = self._start
            self._lap_lat_sum += (x - lt.mx) * -lt.ny + (y - lt.my) * lt.nx
        if self._t_done is not None:
            return
        if self._t_start is None:
            f = self._start.crossing(rx0, ry0, rx1, ry1)
            if f is not None:
                self._t_start = self._t_last_cross = t0 + f * (t1 - t0)
                self._p_last_cross = p0 + f * (self.progress_m - p0)
                self._lap_lat_sum = 0.0
            return
        if self.mission is Mission.ACCELERATION:
            f = self._finish.crossing(rx0, ry0, rx1, ry1)
            if f is not None:
                tc = t0 + f * (t1 - t0)
                self.lap_times_s.append(tc - self._t_start)
                self._done(tc, p0 + f * (self.progress_m - p0))
                if tc - self._t_start > EVENT_TIME_LIMIT_S:
                    self._dnf(tc, f"over {EVENT_TIME_LIMIT_S:g} s")
            return
        f = self._start.crossing(rx0, ry0, rx1, ry1)
        if f is None:
            return
        pc = p0 + f * (self.progress_m - p0)
        if pc - self._p_last_cross <= LAP_PROGRESS_FRACTION * self._lap_len_m:
            return
        tc = t0 + f * (t1 - t0)
        self.lap_times_s.append(tc - self._t_last_cross)
        self._t_last_cross, self._p_last_cross = tc, pc
        if self.mission is Mission.SKIDPAD:
            side = "right" if self._lap_lat_sum < 0.0 else "left"
            self._lap_lat_sum = 0.0
            k = len(self._lap_sides)
            self._lap_sides.append(side)
            if side != _SKIDPAD_ORDER[k]:
                self._dnf(tc, f"skidpad lap {k + 1} on the {side} circle, expected {_SKIDPAD_ORDER[k]}")
                return
        if len(self.lap_times_s) >= self.laps_target:
            self._done(tc, pc)
            timed = self._timed_result()
            if self.mission is Mission.SKIDPAD and timed is not None and timed > EVENT_TIME_LIMIT_S:
                self._dnf(tc, f"over {EVENT_TIME_LIMIT_S:g} s")

    def _done(self, t: float, progress: float) -> None:
        self._t_done = t
        self._p_done = progress

    def _track_stop(self, t: float, x: float, y: float, v: float) -> None:
        """Standstill after the finish (stop zone) and after an emergency (stop distance)."""
        if self._emerg_xy is not None and self.stop_distance_m is None and v < STANDSTILL_MPS:
            self.stop_distance_m = math.hypot(x - self._emerg_xy[0], y - self._emerg_xy[1])
            if self.mission is Mission.EBS_TEST and self._outcome == "running" and self._emerg_moving:
                self._finish_run(t)
        if self._outcome != "running":
            return
        if self._timed and self._t_done is not None and self._t_stop is None:
            past_m = self.progress_m - self._p_done
            zone_m = STOP_ZONE_M[self.kind]
            if v < STANDSTILL_MPS:
                self._latch_stop(t, x, y, past_m)
            elif past_m > zone_m:
                self.stopped_in_zone = False
                self._dnf(t, f"unsafe stop: not stopped within {zone_m:g} m after the finish line")

    def _latch_stop(self, t: float, x: float, y: float, past_m: float) -> None:
        zone_m = STOP_ZONE_M[self.kind]
        self._t_stop = t
        inside = self.on_track(x, y)
        self.stopped_in_zone = past_m <= zone_m and inside
        if not self.stopped_in_zone:
            where = "off the track" if not inside else f"{past_m:.1f} m after the finish line"
            self._dnf(t, f"unsafe stop: stopped {where} (zone {zone_m:g} m)")
        elif self._t_as_finished is not None:
            self._finish_run(t)

    def _check_time(self, t: float) -> None:
        """Rules that fire on time alone: limits, AS Finished after the stop."""
        if self._outcome != "running":
            return
        if self._timed and self._t_stop is not None and self._t_as_finished is None:
            if t - self._t_stop > FINISHED_WITHIN_S:
                self._dnf(
                    self._t_stop + FINISHED_WITHIN_S,
                    f"unsafe stop: AS Finished not reached within {FINISHED_WITHIN_S:g} s of stopping",
                )
            return
        if self._t_done is not None:
            return
        if self._timed and self._t_start is not None:
            elapsed = t - self._t_start
            if self.mission is Mission.ACCELERATION and elapsed > EVENT_TIME_LIMIT_S:
                self._dnf(t, f"over {EVENT_TIME_LIMIT_S:g} s")
                return
            if self.mission is Mission.SKIDPAD:
                n = len(self.lap_times_s)
                timed_sum = sum(self.lap_times_s[k] for k in (1, 3) if k < n)
                if n in (1, 3):
                    timed_sum += t - self._t_last_cross
                if timed_sum > 2.0 * EVENT_TIME_LIMIT_S:
                    self._dnf(t, f"over {EVENT_TIME_LIMIT_S:g} s")
                    return
        else:
            elapsed = t - (self._t_first if self._t_first is not None else t)
        if self.time_limit_s is not None and elapsed > self.time_limit_s:
            self._dnf(t, f"time limit of {self.time_limit_s:g} s exceeded")

    def on_as_state(self, t: float, state: ASState) -> None:
        """The AS state changed (AS Finished ends the mission, AS Emergency ends the run).

        Args:
            t: sim time [s].
            state: the new AS state.
        """
        state = ASState(state)
        self._check_time(t)
        self._as_state = state
        if state is ASState.FINISHED and self._t_as_finished is None:
            self._t_as_finished = t
            if self._outcome != "running":
                return
            if self.mission is Mission.EBS_TEST:
                if not self._emerg_moving:
                    self._dnf(t, "EBS test: AS Finished without an emergency brake while moving")
                    return
                if self.stop_distance_m is None and self._emerg_xy is not None:
                    self.stop_distance_m = math.hypot(
                        self._x - self._emerg_xy[0], self._y - self._emerg_xy[1]
                    )
                self._finish_run(t)
            elif not self._timed:
                self._t_stop = t
                self._finish_run(t)
            elif self._t_done is None:
                self._dnf(t, "AS Finished before the mission was complete")
            elif self._t_stop is None:
                self._latch_stop(t, self._x, self._y, self.progress_m - self._p_done)
            elif self.stopped_in_zone:
                self._finish_run(t)
        elif state is ASState.EMERGENCY:
            if self._emerg_xy is None:
                self.on_emergency(t, self._x, self._y)
            if self._outcome == "running" and self.mission is not Mission.EBS_TEST:
                self._outcome = "emergency"
                self._t_end = t

    def on_emergency(self, t: float, x: float, y: float) -> None:
        """The RES e-stop or an emergency opened the shutdown circuit: the stop distance counts from here.

        Args:
            t: sim time [s] of the trigger.
            x, y: CoG position [m] in map at the trigger.
        """
        if self._emerg_xy is None:
            self._emerg_xy = (float(x), float(y))
            self._t_emerg = t
            self._emerg_moving = self._v >= STANDSTILL_MPS

    # -------------------------------------------------------------------------------------- outcome
    def _dnf(self, t: float, reason: str) -> None:
        if self._outcome == "running":
            self._outcome = "dnf"
            self.dnf_reason = reason
            self._t_end = t

    def _finish_run(self, t: float) -> None:
        if self._outcome == "running":
            self._outcome = "finished"
            self._t_end = t

    def _timed_result(self) -> float | None:
        if self.mission is Mission.ACCELERATION and self.lap_times_s:
            return self.lap_times_s[0]
        if self.mission is Mission.SKIDPAD and len(self.lap_times_s) >= 4:
            return 0.5 * (self.lap_times_s[1] + self.lap_times_s[3])
        return None

    @property
    def start_time_s(self) -> float | None:
        """When the timing started (first crossing of the start line) [s], None before."""
        return self._t_start

    @property
    def penalty_s(self) -> float:
        """Time penalties [s]: cones down or out, plus off course where it is not a DNF."""
        off = 0.0 if self._off_course_dnf else OFF_COURSE_PENALTY_S * self.off_course
        return self.cones_hit * self._cone_penalty_s + off

    @property
    def completed(self) -> bool:
        """All laps done, stopped in the zone, AS Finished, no DNF."""
        return self._outcome == "finished"

    @property
    def outcome(self) -> str:
        """``"running"``, ``"finished"``, ``"dnf"`` or ``"emergency"``."""
        return self._outcome

    def status(self, t: float) -> JudgeStatus:
        """The officials' record at time ``t`` (time-based rules are applied up to ``t`` first).

        Args:
            t: sim time [s].

        Returns:
            The current :class:`autonomy.msgs.JudgeStatus`.
        """
        self._check_time(t)
        reason = self.dnf_reason or ("AS Emergency" if self._outcome == "emergency" else "")
        return JudgeStatus(
            stamp=t,
            laps=len(self.lap_times_s),
            lap_times_s=tuple(self.lap_times_s),
            cones_hit=self.cones_hit,
            off_course=self.off_course,
            penalty_s=self.penalty_s,
            finished=self.completed,
            dnf=self._outcome == "dnf",
            reason=reason,
            stopped_in_zone=self.stopped_in_zone,
        )

    def summary(self) -> dict[str, Any]:
        """The result of the run so far.

        Returns:
            ``completed, status, laps, lap_times_s, total_time_s, cones_hit, off_course, penalty_s,
            stopped_in_zone, dnf_reason, best_lap_s, timed_lap_s, progress_m, stop_distance_m``. Times exclude
            penalties. ``total_time_s`` is the sum of the laps for timed missions, otherwise the event time
            (first update to AS Finished / the stop / now).
        """
        laps = list(self.lap_times_s)
        if self._timed:
            total = float(sum(laps))
        else:
            t_end = self._t_end if self._t_end is not None else self._t
            total = t_end - self._t_first if self._t_first is not None else 0.0
        return {
            "completed": self.completed,
            "status": self._outcome,
            "laps": len(laps),
            "lap_times_s": laps,
            "total_time_s": total,
            "cones_hit": self.cones_hit,
            "off_course": self.off_course,
            "penalty_s": self.penalty_s,
            "stopped_in_zone": self.stopped_in_zone,
            "dnf_reason": self.dnf_reason,
            "best_lap_s": min(laps) if laps else None,
            "timed_lap_s": self._timed_result(),
            "progress_m": self.progress_m,
            "stop_distance_m": self.stop_distance_m,
        }

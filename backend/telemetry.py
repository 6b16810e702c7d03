"""Telemetry for the page's WebSocket ``/ws``: JSON frames built once per tick and shared by every client.

Message types (JSON objects, SI units as named, poses in the map frame, ``null`` where unknown):

``{"type": "telemetry", ...}`` at ``server.ws_rate_hz`` (20 Hz)
    ``seq``, ``wall`` (unix time [s]), ``t`` (runtime clock [s]), ``run`` (increments with every rebuild),
    ``mode``, ``mission``, ``track``, ``as`` {``state, assi, ebs, buzzer, go, cause, faults``},
    ``asms_on``, ``go_pending``, ``pose`` {``x, y, yaw, valid``}, ``true_pose`` (simulation), ``speed_mps``,
    ``target_speed_mps``, ``steer_rad`` (measured), ``steer_cmd_rad``, ``torque_nm``, ``brake``,
    ``lap``, ``laps_target``, ``lap_times_s``, ``cones_hit``, ``penalty_s``, ``status``,
    ``path`` {``xy`` (<= :data:`PATH_POINTS` points), ``kind``, ``valid``}.
``{"type": "map", ...}`` at most every :data:`MAP_PERIOD_S` when the cone map changed, and on connect
    ``t``, ``run``, ``xy`` [[x, y], ...], ``colors`` (ConeColor ints), ``closed``.
``{"type": "track", ...}`` on connect and after every rebuild (simulation)
    ``run``, ``name``, ``kind``, ``cones`` {``xy, colors``} (the layout's true cones), ``start_line``,
    ``finish_line`` ([[x, y], [x, y]]), ``centerline`` (decimated).

Each client has a small queue that drops its oldest frame when the client is slow, so a slow page never
holds up the others or the runtime.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from typing import Any

import numpy as np

from autonomy import topics
from backend.session import PhasedTicker, Session

log = logging.getLogger(__name__)

PATH_POINTS = 60
MAP_PERIOD_S = 0.5
CENTERLINE_POINTS = 400
CLIENT_QUEUE = 16


def _r(v: float | None, nd: int = 3) -> float | None:
    if v is None:
        return None
    f = float(v)
    return round(f, nd) if math.isfinite(f) else None


def _xy_list(a: np.ndarray, max_points: int | None = None, nd: int = 2) -> list[list[float]]:
    arr = np.asarray(a, dtype=np.float64).reshape(-1, 2)
    if max_points is not None and len(arr) > max_points:
        step = int(math.ceil(len(arr) / max_points))
        last = arr[-1:]
        arr = np.vstack([arr[::step], last]) if (len(arr) - 1) % step else arr[::step]
    arr = arr[np.all(np.isfinite(arr), axis=1)]
    return np.round(arr, nd).tolist()


def _pose(st: Any) -> dict[str, Any] | None:
    if st is None:
        return None
    return {"x": _r(st.x), "y": _r(st.y), "yaw": _r(st.yaw, 4), "valid": bool(st.valid)}


def telemetry_frame(session: Session, seq: int, run_id: int) -> dict[str, Any]:
    """The telemetry frame of the running stack now (see the module docstring)."""
    lt = session.latest
    st = lt(topics.AS_STATUS)
    pose = lt(topics.POSE) or lt(topics.ODOM)
    gt = lt(topics.GT_STATE)
    steer = lt(topics.STEERING)
    cmd = lt(topics.CMD_SAFE) or lt(topics.CMD)
    path = lt(topics.PATH)
    judge = lt(topics.JUDGE)
    run = session.run
    speed = pose.speed if pose is not None else (gt.speed if gt is not None else None)
    if judge is not None:
        laps, lap_times, cones_hit, penalty = (
            judge.laps,
            list(judge.lap_times_s),
            judge.cones_hit,
            judge.penalty_s,
        )
        status = "dnf" if judge.dnf else ("finished" if judge.finished else "running")
    else:
        laps = run.laps if run is not None else 0
        lap_times = list(run.lap_times_s) if run is not None else []
        cones_hit, penalty = None, None
        status = "finished" if run is not None and run.mission_finished else "running"
    return {
        "type": "telemetry",
        "seq": seq,
        "wall": round(time.time(), 3),
        "t": _r(session.now()),
        "run": run_id,
        "mode": session.mode,
        "mission": session.mission.value,
        "track": session.track_label,
        "as": None
        if st is None
        else {
            "state": st.state.value,
            "assi": st.assi,
            "ebs": st.ebs.value,
            "buzzer": st.buzzer,
            "go": st.go,
            "cause": st.cause,
            "faults": list(st.faults),
        },
        "asms_on": session.asms_on(),
        "go_pending": bool(run.go_pending) if run is not None else False,
        "pose": _pose(pose),
        "true_pose": _pose(gt),
        "speed_mps": _r(speed),
        "target_speed_mps": _r(cmd.target_speed_mps) if cmd is not None else None,
        "steer_rad": _r(steer.steer_rad, 4) if steer is not None else None,
        "steer_cmd_rad": _r(cmd.steer_rad, 4) if cmd is not None else None,
        "torque_nm": _r(cmd.torque_nm, 1) if cmd is not None else None,
        "brake": _r(cmd.brake) if cmd is not None else None,
        "lap": laps,
        "laps_target": session.laps_target(),
        "lap_times_s": [round(x, 3) for x in lap_times],
        "cones_hit": cones_hit,
        "penalty_s": _r(penalty),
        "status": status,
        "path": None
        if path is None
        else {"xy": _xy_list(path.xy, PATH_POINTS), "kind": path.kind, "valid": bool(path.valid)},
    }


def map_frame(cone_map: Any, run_id: int) -> dict[str, Any]:
    return {
        "type": "map",
        "t": _r(cone_map.stamp),
        "run": run_id,
        "xy": _xy_list(cone_map.xy),
        "colors": [int(c) for c in np.asarray(cone_map.colors).reshape(-1)],
        "closed": bool(cone_map.closed),
    }


def track_frame(session: Session, run_id: int) -> dict[str, Any]:
    track = session.track
    if track is None:
        return {
            "type": "track",
            "run": run_id,
            "name": None,
            "kind": None,
            "cones": None,
            "start_line": None,
            "finish_line": None,
            "centerline": [],
        }
    return {
        "type": "track",
        "run": run_id,
        "name": session.track_label,
        "kind": track.kind,
        "cones": {"xy": _xy_list(track.cones_xy), "colors": [int(c) for c in track.colors]},
        "start_line": _xy_list(track.start_line),
        "finish_line": _xy_list(track.finish_line),
        "centerline": _xy_list(track.centerline, CENTERLINE_POINTS),
    }


def _dumps(d: dict[str, Any]) -> str:
    return json.dumps(d, separators=(",", ":"), allow_nan=False)


class Client:
    """One WebSocket client's outgoing queue (``None`` ends it)."""

    def __init__(self) -> None:
        self.queue: asyncio.Queue[str | None] = asyncio.Queue(maxsize=CLIENT_QUEUE)
        self.dropped = 0
        self.sent = 0

    def offer(self, text: str | None) -> None:
        if self.queue.full():
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait(text)


class Broadcaster:
    """Builds the frames at ``rate_hz`` on the runtime's loop and hands them to every client.

    Each frame is serialised once and queued to every client without waiting; the ticks fall on the
    runtime's grid off the control loop's instants (:class:`~backend.session.PhasedTicker`).

    Args:
        session: the session whose bus it reads.
        rate_hz: telemetry frames per second.
    """

    def __init__(self, session: Session, rate_hz: float) -> None:
        if not rate_hz > 0:
            raise ValueError(f"ws_rate_hz must be > 0, got {rate_hz}")
        self.session = session
        self.period_s = 1.0 / rate_hz
        self.clients: set[Client] = set()
        self.seq = 0
        self.frames = 0
        self._run_obj: Any = None
        self.run_id = 0
        self._track_text: str | None = None
        self._map_obj: Any = None
        self._map_text: str | None = None
        self._map_sent_wall = -math.inf
        self._task: asyncio.Task[None] | None = None
        self._ticker: PhasedTicker | None = None

    def join(self) -> Client:
        """A new client; it gets the track and the latest map at once."""
        c = Client()
        self._check_run()
        if self._track_text is not None:
            c.offer(self._track_text)
        if self._map_text is not None:
            c.offer(self._map_text)
        self.clients.add(c)
        return c

    def leave(self, c: Client) -> None:
        self.clients.discard(c)

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._loop(), name="pitwall:ws")

    async def stop(self) -> None:
        for c in list(self.clients):
            c.offer(None)
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    def _check_run(self) -> bool:
        """Track a rebuild: new run id, new track frame, no map. Returns whether the run changed."""
        run = self.session.run
        if run is self._run_obj:
            return False
        self._run_obj = run
        self.run_id += 1
        self._track_text = _dumps(track_frame(self.session, self.run_id))
        self._map_obj, self._map_text = None, None
        return True

    def tick(self) -> None:
        """Build this tick's frames and queue them for every client."""
        if self._check_run():
            for c in self.clients:
                c.offer(self._track_text)
        self.seq += 1
        text = _dumps(telemetry_frame(self.session, self.seq, self.run_id))
        self.frames += 1
        out = [text]
        cone_map = self.session.latest(topics.MAP)
        now = time.monotonic()
        if (
            cone_map is not None
            and cone_map is not self._map_obj
            and now - self._map_sent_wall >= MAP_PERIOD_S
        ):
            self._map_obj = cone_map
            self._map_text = _dumps(map_frame(cone_map, self.run_id))
            self._map_sent_wall = now
            out.append(self._map_text)
        for c in self.clients:
            for t in out:
                c.offer(t)

    @property
    def ticker_phase_s(self) -> float | None:
        """The phase of the ticks on the runtime's grid [s] (None while they run free)."""
        t = self._ticker
        return t.phase_s if t is not None and t.phased else None

    async def _loop(self) -> None:
        self._ticker = ticker = PhasedTicker(self.session, self.period_s)
        while True:
            if self.clients:
                try:
                    self.tick()
                except Exception:  # a bad frame is logged, the stream goes on
                    log.exception("telemetry frame failed")
            await ticker.sleep()

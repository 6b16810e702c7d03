"""The viser 3D view of the running stack: cones, the car and its trail, the path, the LiDAR, parameters.

Threads: viser runs its own server thread and loop. A feeder task on the runtime's loop takes a snapshot of
the latest bus messages at :data:`RATE_HZ` (references to immutable messages, nothing else) and hands it
to the drawing thread, which does every viser call; so drawing never runs on, and never blocks, the
control loop. Parameter edits in the viser GUI go back to the runtime's loop with
``loop.call_soon_threadsafe`` and through the same validation as ``PATCH /api/params`` (and the same
token, typed into the GUI's token field).

Scene (map frame, z up): the SLAM map's cones as cone meshes in their colours, the current detections as
markers above them, in simulation the true layout as faint dots, the start and finish lines, the car as a
model with its trail, the planned path (green, the raceline magenta) with its boundaries, the LiDAR points
coloured by height. GUI: follow-car and top-view camera buttons, layers, and the tunable parameters.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from autonomy import topics
from autonomy.msgs import ConeColor
from backend.auth import Token
from backend.session import ParamsInvalid, PhasedTicker, Session

log = logging.getLogger(__name__)

RATE_HZ = 10.0
MAP_PERIOD_S = 0.5
LAYER_PERIOD_S = 0.2  # detections, LiDAR and path: at most 5 Hz
TRAIL_PERIOD_S = 0.5
TRAIL_STEP_M = 0.25
TRAIL_POINTS = 2000
LIDAR_MAX_POINTS = 15000
SMALL_CONE = (0.114, 0.325)  # base radius, height [m]
BIG_CONE = (0.1425, 0.505)
CONE_RGB = {
    int(ConeColor.UNKNOWN): (150, 150, 150),
    int(ConeColor.YELLOW): (245, 200, 20),
    int(ConeColor.BLUE): (30, 100, 230),
    int(ConeColor.ORANGE): (255, 125, 0),
    int(ConeColor.BIG_ORANGE): (255, 90, 0),
}
PATH_RGB = (40, 200, 90)
RACELINE_RGB = (220, 40, 200)
TRAIL_RGB = (230, 60, 60)
DYNAMIC_NODES = (
    "/map/cones/small",
    "/map/cones/big",
    "/detections",
    "/lidar",
    "/path/line",
    "/path/left",
    "/path/right",
    "/raceline",
    "/trail",
)


def yaw_wxyz(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation by ``yaw`` [rad] about z."""
    return (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))


def cone_mesh(radius_m: float, height_m: float, segments: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) float32 and faces (M, 3) uint32 of a closed cone standing on z = 0."""
    ang = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    ring = np.column_stack([radius_m * np.cos(ang), radius_m * np.sin(ang), np.zeros(segments)])
    verts = np.vstack([[0.0, 0.0, height_m], [0.0, 0.0, 0.0], ring]).astype(np.float32)
    i = np.arange(segments)
    j = (i + 1) % segments
    side = np.column_stack([np.zeros(segments), 2 + i, 2 + j])
    base = np.column_stack([np.ones(segments), 2 + j, 2 + i])
    return verts, np.vstack([side, base]).astype(np.uint32)


def segments_of(xy: np.ndarray, z: float) -> np.ndarray:
    """(N-1, 2, 3) line segments joining the points of a polyline (N, 2) at height ``z``."""
    p = np.asarray(xy, dtype=np.float32).reshape(-1, 2)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) < 2:
        return np.zeros((0, 2, 3), np.float32)
    p3 = np.column_stack([p, np.full(len(p), z, np.float32)])
    return np.stack([p3[:-1], p3[1:]], axis=1)


def base_to_map(xy_base: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
    """Points (N, 2) from base_link to the map frame, for a car at (x, y, yaw)."""
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.asarray(xy_base, dtype=np.float64).reshape(-1, 2)
    return np.column_stack([x + c * p[:, 0] - s * p[:, 1], y + s * p[:, 0] + c * p[:, 1]])


def lidar_to_map(points: np.ndarray, mount: tuple[float, ...], x: float, y: float, yaw: float) -> np.ndarray:
    """LiDAR points (N, 3) from the sensor frame to the map frame (mount: x, y, z, roll, pitch, yaw in base)."""
    mx, my, mz, roll, pitch, myaw = mount
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(myaw),
        math.sin(myaw),
    )
    r_base_lidar = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    p_base = np.asarray(points, dtype=np.float64).reshape(-1, 3) @ r_base_lidar.T + np.array([mx, my, mz])
    c, s = math.cos(yaw), math.sin(yaw)
    out = np.empty_like(p_base)
    out[:, 0] = x + c * p_base[:, 0] - s * p_base[:, 1]
    out[:, 1] = y + s * p_base[:, 0] + c * p_base[:, 1]
    out[:, 2] = p_base[:, 2]
    return out


@dataclass(slots=True)
class Snapshot:
    """What the drawing thread needs from one feeder tick (references to immutable messages)."""

    run: Any
    track: Any
    vehicle: Any
    lidar_mount: tuple[float, ...]
    pose: Any
    true_pose: Any
    cone_map: Any
    detections: Any
    cloud: Any
    path: Any
    trail: np.ndarray
    version: int
    settings: Any


class Viz:
    """The viser server and its drawing thread.

    Args:
        session: the session whose bus it shows.
        host: address viser listens on.
        port: viser's port (0: any free one; if taken, viser tries the next ones).
        token: the token the GUI's parameter edits must carry.
    """

    def __init__(self, session: Session, host: str, port: int, token: Token) -> None:
        self.session = session
        self.host = host
        self.requested_port = port
        self.token = token
        self.server: Any = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self.draws = 0
        self.edits: list[tuple[dict[str, Any], str]] = []  # (changes, outcome) of GUI edits
        self._slot: Snapshot | None = None
        self._event = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._feeder: asyncio.Task[None] | None = None
        self._follow: set[int] = set()
        self._drawn: dict[str, Any] = {}
        self._last: dict[str, float] = {}
        self._trail: list[tuple[float, float]] = []
        self._trail_run: Any = None
        self._gui_params: dict[str, Any] = {}
        self._gui_version = -1
        self._errors_logged: set[str] = set()
        self._extent = (0.0, 0.0, 50.0)

    # ----------------------------------------------------------------------------------- lifecycle
    @property
    def port(self) -> int:
        return int(self.server.get_port()) if self.server is not None else self.requested_port

    def client_count(self) -> int:
        return len(self.server.get_clients()) if self.server is not None else 0

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """Start viser, the GUI, the drawing thread and (on ``loop``, the runtime's) the feeder task."""
        import viser

        self.loop = loop
        self.server = viser.ViserServer(
            host=self.host, port=self.requested_port, label="FSD pit wall", verbose=False
        )
        self.server.scene.set_up_direction("+z")
        self.server.scene.add_grid(
            "/ground",
            width=400.0,
            height=400.0,
            cell_size=5.0,
            section_size=25.0,
            cell_color=(215, 215, 215),
            section_color=(180, 180, 180),
            plane_color=(245, 245, 240),
            plane_opacity=1.0,
            position=(0.0, 0.0, -0.01),
        )
        self._build_gui()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(lambda c: self._follow.discard(c.client_id))
        self._thread = threading.Thread(target=self._draw_loop, name="pitwall-viz", daemon=True)
        self._thread.start()
        self._feeder = loop.create_task(self._feed(), name="pitwall:viz")

    def stop(self) -> None:
        """Stop the feeder, the drawing thread and viser (frees its port)."""
        if self._feeder is not None:
            self._feeder.cancel()
            self._feeder = None
        self._stop.set()
        self._event.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self.server is not None:
            self.server.stop()
            self.server = None

    # -------------------------------------------------------------------------------------- feeder
    async def _feed(self) -> None:
        ticker = PhasedTicker(self.session, 1.0 / RATE_HZ)
        while True:
            try:
                self._slot = self.snapshot()
                self._event.set()
            except Exception:
                log.exception("viz snapshot failed")
            await ticker.sleep()

    def snapshot(self) -> Snapshot:
        """The latest bus values (call on the runtime's loop)."""
        s = self.session
        lt = s.latest
        pose = lt(topics.POSE) or lt(topics.ODOM)
        gt = lt(topics.GT_STATE)
        if s.run is not self._trail_run:
            self._trail_run = s.run
            self._trail = []
        car = pose if pose is not None else gt
        moved = car is not None and (
            not self._trail
            or math.hypot(car.x - self._trail[-1][0], car.y - self._trail[-1][1]) >= TRAIL_STEP_M
        )
        if moved:
            self._trail.append((car.x, car.y))
            if len(self._trail) > TRAIL_POINTS:
                del self._trail[: len(self._trail) - TRAIL_POINTS]
        return Snapshot(
            run=s.run,
            track=s.track,
            vehicle=s.settings.vehicle,
            lidar_mount=tuple(s.settings.sensors.lidar.pose),
            pose=pose,
            true_pose=gt,
            cone_map=lt(topics.MAP),
            detections=lt(topics.CONES),
            cloud=lt(topics.LIDAR),
            path=lt(topics.PATH),
            trail=np.array(self._trail, dtype=np.float32).reshape(-1, 2),
            version=s.version,
            settings=s.settings,
        )

    # ------------------------------------------------------------------------------------- drawing
    def _draw_loop(self) -> None:
        while not self._stop.is_set():
            if not self._event.wait(0.5):
                continue
            self._event.clear()
            snap = self._slot
            if snap is None or self._stop.is_set():
                continue
            try:
                with self.server.atomic():  # one wake-up of viser's loop per frame, applied together
                    self.draw(snap)
                self.draws += 1
            except Exception as exc:  # a drawing error is logged once per kind, the view goes on
                key = type(exc).__name__
                if key not in self._errors_logged:
                    self._errors_logged.add(key)
                    log.exception("viz draw failed")

    def _changed(self, key: str, obj: Any, period_s: float = 0.0) -> bool:
        if obj is None or self._drawn.get(key) is obj:
            return False
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) < period_s:
            return False
        self._drawn[key] = obj
        self._last[key] = now
        return True

    def draw(self, snap: Snapshot) -> None:
        """Bring the scene up to ``snap`` (drawing thread)."""
        scene = self.server.scene
        if snap.run is None:  # no runtime (a rebuild failed): keep the last picture
            return
        if self._changed("run", snap.run):
            self._draw_static(snap)
        car = snap.pose if snap.pose is not None else snap.true_pose
        if car is not None:
            self._car.position = (car.x, car.y, 0.0)
            self._car.wxyz = yaw_wxyz(car.yaw)
        if snap.true_pose is not None and snap.pose is not None:
            show = bool(self._gui_truth.value)
            if self._truth.visible != show:
                self._truth.visible = show
            if show:
                self._truth.position = (snap.true_pose.x, snap.true_pose.y, 0.02)
                self._truth.wxyz = yaw_wxyz(snap.true_pose.yaw)
        if self._changed("map", snap.cone_map, MAP_PERIOD_S):
            self._draw_cones("/map/cones", snap.cone_map.xy, snap.cone_map.colors)
        det = snap.detections
        if car is not None and self._gui_det.value and self._changed("det", det, LAYER_PERIOD_S):
            pts = (
                base_to_map(det.xy, car.x, car.y, car.yaw)
                if det.frame == "base_link"
                else np.asarray(det.xy, float)
            )
            cols = np.array([CONE_RGB.get(int(c), CONE_RGB[0]) for c in det.colors], dtype=np.uint8).reshape(
                -1, 3
            )
            p3 = np.column_stack([pts, np.full(len(pts), 0.6)]).astype(np.float32)
            if len(p3):
                scene.add_point_cloud("/detections", p3, cols, point_size=0.18, point_shape="sparkle")
            else:
                scene.remove_by_name("/detections")
        cloud = snap.cloud
        if car is not None and self._gui_lidar.value and self._changed("lidar", cloud, LAYER_PERIOD_S):
            pts = np.asarray(cloud.points, dtype=np.float64).reshape(-1, 3)
            pts = pts[np.all(np.isfinite(pts), axis=1)]
            if len(pts) > LIDAR_MAX_POINTS:
                pts = pts[:: int(math.ceil(len(pts) / LIDAR_MAX_POINTS))]
            p_map = lidar_to_map(pts, snap.lidar_mount, car.x, car.y, car.yaw)
            h = np.clip((p_map[:, 2] + 0.1) / 0.7, 0.0, 1.0)
            cols = np.column_stack([40 + 215 * h, 120 + 60 * (1 - h), 255 - 200 * h]).astype(np.uint8)
            if len(p_map):
                scene.add_point_cloud(
                    "/lidar", p_map.astype(np.float32), cols, point_size=0.04, point_shape="circle"
                )
            else:
                scene.remove_by_name("/lidar")
        path = snap.path
        if self._changed("path", path, LAYER_PERIOD_S):
            rgb = RACELINE_RGB if path.kind == "raceline" else PATH_RGB
            seg = segments_of(path.xy, 0.05)
            if len(seg) and path.valid:
                scene.add_line_segments("/path/line", seg, rgb, thickness=0.12)
            for side, pts in (("left", path.left), ("right", path.right)):
                sseg = segments_of(pts, 0.04)
                if len(sseg):
                    col = CONE_RGB[int(ConeColor.BLUE if side == "left" else ConeColor.YELLOW)]
                    scene.add_line_segments(f"/path/{side}", sseg, col, thickness=0.05)
            if path.kind == "raceline" and len(seg):
                scene.add_line_segments("/raceline", seg, RACELINE_RGB, thickness=0.08)
        if len(snap.trail) >= 2 and self._changed("trail", snap.trail, TRAIL_PERIOD_S):
            scene.add_line_segments("/trail", segments_of(snap.trail, 0.03), TRAIL_RGB, thickness=0.08)
        if car is not None and self._follow:
            self._chase(car)
        if snap.version != self._gui_version:
            self._sync_gui(snap.settings, snap.version)

    def _draw_cones(
        self, name: str, xy: np.ndarray, colors: np.ndarray, opacity: float | None = None
    ) -> None:
        xy = np.asarray(xy, dtype=np.float32).reshape(-1, 2)
        colors = np.asarray(colors).reshape(-1)
        scene = self.server.scene
        for big in (False, True):
            sel = (colors == int(ConeColor.BIG_ORANGE)) if big else (colors != int(ConeColor.BIG_ORANGE))
            sub = f"{name}/{'big' if big else 'small'}"
            if not sel.any():
                scene.remove_by_name(sub)
                continue
            verts, faces = cone_mesh(*(BIG_CONE if big else SMALL_CONE))
            n = int(sel.sum())
            pos = np.column_stack([xy[sel], np.zeros(n, np.float32)])
            rgb = np.array([CONE_RGB.get(int(c), CONE_RGB[0]) for c in colors[sel]], dtype=np.uint8)
            scene.add_batched_meshes_simple(
                sub,
                verts,
                faces,
                batched_wxyzs=np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (n, 1)),
                batched_positions=pos,
                batched_colors=rgb,
                opacity=opacity,
                cast_shadow=False,
            )

    def _draw_static(self, snap: Snapshot) -> None:
        """A new run: the car model, the true layout (simulation), the lines; clear the dynamic layers."""
        scene = self.server.scene
        for name in DYNAMIC_NODES:
            scene.remove_by_name(name)
        for key in ("map", "det", "lidar", "path", "trail"):
            self._drawn.pop(key, None)
        vp = snap.vehicle
        self._car = scene.add_frame("/car", show_axes=False)
        self._add_car_model("/car", vp, (200, 30, 40), 1.0)
        self._truth = scene.add_frame("/truth", show_axes=False, visible=False)
        self._add_car_model("/truth", vp, (120, 120, 120), 0.25)
        track = snap.track
        if track is not None:
            xy = np.asarray(track.cones_xy, dtype=np.float32).reshape(-1, 2)
            cols = np.array(
                [CONE_RGB.get(int(c), CONE_RGB[0]) for c in track.colors], dtype=np.uint8
            ).reshape(-1, 3)
            scene.add_point_cloud(
                "/layout",
                np.column_stack([xy, np.full(len(xy), 0.02, np.float32)]),
                cols,
                point_size=0.35,
                point_shape="circle",
                visible=bool(self._gui_truth.value),
            )
            for name, line, rgb in (
                ("/lines/start", track.start_line, (255, 255, 255)),
                ("/lines/finish", track.finish_line, (20, 20, 20)),
            ):
                seg = segments_of(np.asarray(line).reshape(-1, 2), 0.02)
                if len(seg):
                    scene.add_line_segments(name, seg, rgb, thickness=0.25)
            lo, hi = xy.min(axis=0), xy.max(axis=0)
            self._extent = (float(0.5 * (lo[0] + hi[0])), float(0.5 * (lo[1] + hi[1])), float(max(hi - lo)))
        elif snap.pose is not None:
            self._extent = (snap.pose.x, snap.pose.y, 60.0)

    def _add_car_model(self, root: str, vp: Any, rgb: tuple[int, int, int], opacity: float) -> None:
        scene = self.server.scene
        op = None if opacity >= 1.0 else opacity
        off = float(vp.footprint_offset_m)
        r = float(vp.tyre.radius_m)
        scene.add_box(
            f"{root}/body",
            rgb,
            (float(vp.length_m) * 0.78, float(vp.width_m) * 0.42, 0.28),
            position=(off, 0.0, 0.28),
            opacity=op,
        )
        scene.add_box(
            f"{root}/front_wing",
            rgb,
            (0.25, float(vp.width_m), 0.05),
            position=(off + 0.5 * float(vp.length_m) - 0.12, 0.0, 0.1),
            opacity=op,
        )
        scene.add_box(
            f"{root}/rear_wing",
            (30, 30, 30),
            (0.22, float(vp.width_m) * 0.8, 0.05),
            position=(off - 0.5 * float(vp.length_m) + 0.12, 0.0, 0.95),
            opacity=op,
        )
        scene.add_box(f"{root}/halo", (40, 40, 40), (0.5, 0.5, 0.35), position=(0.0, 0.0, 0.55), opacity=op)
        wheel_q = (math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0)
        for i, (x, y) in enumerate(
            (
                (vp.lf_m, 0.5 * vp.track_m),
                (vp.lf_m, -0.5 * vp.track_m),
                (-vp.lr_m, 0.5 * vp.track_m),
                (-vp.lr_m, -0.5 * vp.track_m),
            )
        ):
            scene.add_cylinder(
                f"{root}/wheel{i}",
                radius=r,
                height=0.2,
                color=(25, 25, 25),
                wxyz=wheel_q,
                position=(float(x), float(y), r),
                opacity=op,
                radial_segments=20,
            )

    # -------------------------------------------------------------------------------------- camera
    def _chase(self, car: Any) -> None:
        c, s = math.cos(car.yaw), math.sin(car.yaw)
        pos = (car.x - 9.0 * c, car.y - 9.0 * s, 4.5)
        look = (car.x + 6.0 * c, car.y + 6.0 * s, 0.0)
        for cid, client in self.server.get_clients().items():
            if cid in self._follow:
                with client.atomic():
                    client.camera.position = pos
                    client.camera.look_at = look

    def _top_view(self, client: Any) -> None:
        cx, cy, extent = self._extent
        with client.atomic():
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = (cx, cy - 0.3 * extent, 0.8 * extent + 6.0)
            client.camera.look_at = (cx, cy, 0.0)

    def _on_connect(self, client: Any) -> None:
        self._top_view(client)

    # ------------------------------------------------------------------------------------------ GUI
    def _build_gui(self) -> None:
        gui = self.server.gui
        with gui.add_folder("View"):
            follow = gui.add_button("Follow car", icon=None)
            top = gui.add_button("Top view")
            self._gui_truth = gui.add_checkbox("True layout (sim)", True)
            self._gui_det = gui.add_checkbox("Detections", True)
            self._gui_lidar = gui.add_checkbox("LiDAR points", True)

        @follow.on_click
        def _(event: Any) -> None:
            if event.client is not None:
                self._follow.add(event.client.client_id)

        @top.on_click
        def _(event: Any) -> None:
            if event.client is not None:
                self._follow.discard(event.client.client_id)
                self._top_view(event.client)

        @self._gui_truth.on_update
        def _(_: Any) -> None:
            self._drawn.pop("run", None)

        with gui.add_folder("Parameters", expand_by_default=False):
            self._gui_token = gui.add_text("Token", initial_value="", hint="the pit wall's bearer token")
            self._gui_status = gui.add_markdown("Edits need the token.")
            for p in self.session.param_table(tunable_only=True):
                self._add_param(p)

    def _add_param(self, p: dict[str, Any]) -> None:
        gui = self.server.gui
        path, value = p["path"], p["effective"]
        hint = f"{p['description']} [{p['unit']}]" if p["unit"] else p["description"] or path
        if isinstance(value, bool):
            h = gui.add_checkbox(path, value, hint=hint)
        elif isinstance(value, int | float):
            is_int = p["type"].startswith("int")
            lo, hi = p["min"], p["max"]
            step = 1 if is_int else _step_of(lo, hi, float(value))
            h = gui.add_number(path, value, min=lo, max=hi, step=step, hint=hint)
        else:
            return
        self._gui_params[path] = h

        @h.on_update
        def _(event: Any) -> None:
            if event.client is None:  # our own update from the settings
                return
            self.gui_edit({path: h.value}, self._gui_token.value)

    def gui_edit(self, changes: dict[str, Any], token: str) -> str:
        """Apply a GUI edit on the runtime's loop (viser's thread); returns the outcome shown in the GUI."""
        if not self.token.matches(token):
            outcome = "refused: enter the pit wall's token first"
            self._gui_version = -1  # put the GUI back to the settings in force
        else:
            assert self.loop is not None
            fut: concurrent.futures.Future[list[str]] = concurrent.futures.Future()

            def apply() -> None:
                try:
                    fut.set_result(self.session.patch_params(changes))
                except Exception as exc:
                    fut.set_exception(exc)

            self.loop.call_soon_threadsafe(apply)
            try:
                nodes = fut.result(timeout=5.0)
                outcome = f"applied {', '.join(f'{k} = {v}' for k, v in changes.items())} ({', '.join(nodes) or 'no node'})"
            except ParamsInvalid as exc:
                outcome = "refused: " + "; ".join(exc.errors.values())
                self._gui_version = -1
            except Exception as exc:
                outcome = f"failed: {exc}"
                self._gui_version = -1
        self.edits.append((changes, outcome))
        if self.server is not None:
            self._gui_status.content = outcome
        return outcome

    def _sync_gui(self, settings: Any, version: int) -> None:
        self._gui_version = version
        for path, h in self._gui_params.items():
            try:
                value = self.session.effective_value(path, settings)
            except KeyError:
                continue
            if h.value != value:
                h.value = value


def _step_of(lo: float | None, hi: float | None, value: float) -> float:
    span = (hi - lo) if lo is not None and hi is not None else max(abs(value), 1.0) * 10.0
    step = 10.0 ** math.floor(math.log10(max(span, 1e-6) / 200.0))
    return float(step)

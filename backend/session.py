"""The pit wall's session: owns the autonomy runtime of ``fsd serve`` and every change made to it.

Two modes:

* **sim** (``fsd serve``): the simulated world and the whole stack on a track, on a
  :class:`~autonomy.clock.WallClock` (``speed`` > 1 runs faster than real time). The world starts *staged*:
  the car at its staging pose with the ASMS off, so the AS is Off and the mission and track can be changed.
  The simulated crew follows the pit wall instead of its own script: "go" switches the ASMS on (the TS
  follows :data:`TS_DELAY_S` later) in a fresh run and presses the RES go once the AS has been Ready for
  ``safety.ready_to_go_s``; "stop" is the RES e-stop; "reset" stages the car again.
* **car** (``fsd serve --car``): the stack only, with the ADS-DV CAN bus on socketcan and no simulator. The
  mission is the one the AMI reports; when it changes in AS Off the stack is rebuilt for it.

Changes of mission or track rebuild the runtime and are refused unless the AS is Off; a change that cannot
run (a mission the track does not fit) is refused before anything stops. If a new runtime fails to start,
the session reports it (``/api/health``, 503 on the simulation buttons) and ``reset`` tries again.

Before each runtime starts, the heap is collected and frozen (:func:`freeze_heap`): the garbage
collector's full collections then no longer stall the control loop.

Parameter edits are validated against the whole settings tree (:meth:`Settings.updated`, tunable
parameters only) and then applied in one synchronous call on the runtime's event loop, so every node sees
either all of an edit or none of it, from its next cycle on. Nodes hold references to their settings
sections: each reference to an old section (or the whole tree) is swapped for the new one; a node with an
``apply_settings(settings)`` method is given the new tree instead.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import gc
import logging
import math
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel

from autonomy import msgs, topics
from autonomy.clock import WallClock
from autonomy.config import ConfigError, Settings, field_info, flatten, unflatten
from autonomy.msgs import ASState, Mission
from autonomy.runtime import WALL_SCHEDULER_TASK, Lifecycle, Node, Runtime
from autonomy.sim.track import Track, load_track
from autonomy.sim.world import SimWorld
from autonomy.vehicle.io import ActuatorRequest, DirectVehicleIO, VehicleIO

log = logging.getLogger(__name__)

TS_DELAY_S = 0.5
"""The crew activates the TS this long after switching the ASMS on [s] (sim clock)."""
SETTLE_LAG_S = 0.02
"""A fresh simulation counts as booted once its world is within this of the clock [s] (plus one step)."""
SETTLE_TIMEOUT_S = 5.0
TICKER_GUARD_S = 0.001
"""A :class:`PhasedTicker` ticks this much [s] (wall) after the phase the runtime hands out: it wakes on its
own timer, not through the runtime's scheduler, and timers fire up to a millisecond off, so the extra
guard keeps it behind a critical tick whose wake came late."""
GO_MARGIN_S = 0.25
"""The crew presses go this long after the AS allows it (``safety.ready_to_go_s`` in AS Ready) [s]."""
TRACK_SUFFIXES = (".yaml", ".yml", ".csv")
MISSION_TRACK_KIND: dict[Mission, str] = {
    Mission.ACCELERATION: "acceleration",
    Mission.SKIDPAD: "skidpad",
    Mission.AUTOCROSS: "closed",
    Mission.TRACKDRIVE: "closed",
}
"""The layout each timed mission needs (FS Rules D4 to D8); the others run on any layout."""
DEFAULT_MISSION_OF_KIND = {
    "closed": Mission.AUTOCROSS,
    "acceleration": Mission.ACCELERATION,
    "skidpad": Mission.SKIDPAD,
}
REBIND_DEPTH = 3
LIST_LIMIT = 64
"""Lists longer than this (traces, queues of messages) are not searched for settings references."""


class SessionError(Exception):
    """A request the session refuses; ``status`` is the HTTP status the API answers with."""

    status = 400


class Conflict(SessionError):
    """Not possible in the current state (AS not Off, no simulator, mission does not fit the track)."""

    status = 409


class NotFound(SessionError):
    status = 404


class Unavailable(SessionError):
    """The runtime is not running (a rebuild failed); ``POST /api/sim/reset`` tries again."""

    status = 503


class ParamsInvalid(SessionError):
    """Parameter edits that do not validate: ``errors`` maps each offending path to its message."""

    status = 422

    def __init__(self, errors: dict[str, str]) -> None:
        super().__init__("; ".join(f"{k}: {v}" for k, v in errors.items()))
        self.errors = errors


def mission_fits(mission: Mission, kind: str | None) -> bool:
    """Whether ``mission`` can run on a track of ``kind`` (None: no track, on the car)."""
    need = MISSION_TRACK_KIND.get(mission)
    return need is None or kind is None or need == kind


# ------------------------------------------------------------------------------------- the ASMS switch
class AsmsSwitch:
    """The crew's ASMS and TS switches between the simulated VCU and the AI (a :class:`VehicleIO` wrapper).

    While the switch is off the AI sees the ASMS and the TS off; after it is switched on the TS follows
    :data:`TS_DELAY_S` later. Everything else passes through to ``inner`` (the in-process bus or the CAN VCU
    emulator), including attributes such as the emulator's ``silence`` used by fault injection.

    Args:
        inner: the world's vehicle I/O.
        on: the switch position at the start.
    """

    def __init__(self, inner: VehicleIO, on: bool = False) -> None:
        self.inner = inner
        self.on = on
        self.since: float | None = 0.0 if on else None

    def switch(self, on: bool) -> None:
        """Set the ASMS; the TS activation delay counts from the next report."""
        if on != self.on:
            self.on = on
            self.since = None

    def publish_vehicle(
        self, now: float, inputs: msgs.VehicleInputs, wheels: msgs.WheelSpeeds, steering: msgs.SteeringAngle
    ) -> None:
        if not self.on:
            inputs = dataclasses.replace(inputs, asms_on=False, ts_active=False)
        else:
            if self.since is None:
                self.since = now
            if now - self.since < TS_DELAY_S:
                inputs = dataclasses.replace(inputs, ts_active=False)
        self.inner.publish_vehicle(now, inputs, wheels, steering)

    def actuators(self, now: float) -> ActuatorRequest | None:
        return self.inner.actuators(now)

    def close(self) -> None:
        self.inner.close()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def freeze_heap() -> None:
    """Collect the garbage (of the run before) and move every object alive now out of the cyclic garbage
    collector's sight (:func:`gc.freeze`), so that its full collections, which would walk the whole heap
    (some 100 000 objects, tens of milliseconds) and stall the control loop, only walk what the run
    allocates from now on. Called before each runtime starts; :meth:`Session.stop` unfreezes."""
    gc.unfreeze()
    gc.collect()
    gc.freeze()


def step_whole(world: SimWorld) -> None:
    """Make the world integrate only whole steps up to the wall clock, never past it.

    On the wall clock ``SimWorld.step(now)`` rounds ``(now - t) / dt`` and integrates at least one step, so
    its time can run ahead of ``now`` and, at the next call, be set back to ``now``: sensor stamps then go
    backwards (the EKF rejects them, the judge ignores the samples). Stepping it with ``t + k dt`` for the
    whole ``k`` that fit keeps its time monotonic and within one step of the clock.
    """
    inner = world.step
    dt = float(world.simp.dt_s)

    def step(now: float) -> None:
        k = math.floor((now - world.t) / dt + 1e-9)
        if k >= 1:
            inner(world.t + k * dt)

    world.step = step  # type: ignore[method-assign]


# ---------------------------------------------------------------------------------------- live edits
def _model_pairs(old: BaseModel, new: BaseModel, out: dict[int, tuple[Any, Any]]) -> None:
    out[id(old)] = (old, new)
    for name in type(old).model_fields:
        a, b = getattr(old, name), getattr(new, name)
        if isinstance(a, BaseModel) and isinstance(b, BaseModel):
            _model_pairs(a, b, out)


def settings_pairs(old: Settings, new: Settings) -> dict[int, tuple[Any, Any]]:
    """id(old object) -> (old, new) for the tree and every section, sub-section and mission of it."""
    out: dict[int, tuple[Any, Any]] = {id(old): (old, new)}
    for name in old.section_names():
        _model_pairs(getattr(old, name), getattr(new, name), out)
    for m, p in old.missions.items():
        if m in new.missions:
            _model_pairs(p, new.missions[m], out)
    return out


def _walkable(value: Any) -> bool:
    """Objects of the autonomy packages that may hold settings references (not messages, nodes, models)."""
    tp = type(value)
    mod = getattr(tp, "__module__", "") or ""
    if not mod.startswith("autonomy.") or isinstance(value, BaseModel | Node | Runtime | type):
        return False
    return not mod.startswith(("autonomy.msgs", "autonomy.topics", "autonomy.runtime", "autonomy.clock"))


def _attr_names(obj: Any) -> list[str]:
    names = list(vars(obj)) if hasattr(obj, "__dict__") else []
    for klass in type(obj).__mro__:
        for s in getattr(klass, "__slots__", ()):
            if s not in names and not s.startswith("__"):
                names.append(s)
    return names


def rebind(
    obj: Any,
    pairs: dict[int, tuple[Any, Any]],
    equal: list[tuple[Any, Any]],
    depth: int = REBIND_DEPTH,
    seen: set[int] | None = None,
) -> int:
    """Swap every settings reference held by ``obj`` (and the autonomy objects it holds) for its new value.

    Args:
        obj: a node, or an object a node holds.
        pairs: from :func:`settings_pairs` (identity matches).
        equal: (old, new) pairs matched by equality instead, for copies such as ``MissionParams.for_mission``.
        depth: how many levels of held objects to walk.
        seen: ids already walked.

    Returns:
        The number of references swapped.
    """
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return 0
    seen.add(id(obj))
    swapped = 0
    for name in _attr_names(obj):
        if name == "rt":
            continue
        try:
            value = getattr(obj, name)
        except AttributeError:
            continue
        new = _replacement(value, pairs, equal)
        if new is not None:
            try:
                setattr(obj, name, new)
                swapped += 1
            except (AttributeError, TypeError):
                log.warning(
                    "live edit: %s.%s is read-only; it keeps its settings until a rebuild",
                    type(obj).__name__,
                    name,
                )
        elif depth > 0 and isinstance(value, list) and len(value) <= LIST_LIMIT:
            for i, item in enumerate(value):
                repl = _replacement(item, pairs, equal)
                if repl is not None:
                    value[i] = repl
                    swapped += 1
                elif _walkable(item):
                    swapped += rebind(item, pairs, equal, depth - 1, seen)
        elif depth > 0 and _walkable(value):
            swapped += rebind(value, pairs, equal, depth - 1, seen)
    return swapped


def held_models(obj: Any, model: type[BaseModel], depth: int = REBIND_DEPTH) -> list[BaseModel]:
    """The settings objects of type ``model`` that ``obj`` holds, directly or through the autonomy objects it
    holds (as :func:`rebind` walks them): which settings a node runs with, for checks and diagnostics."""
    found: list[BaseModel] = []
    seen: set[int] = set()

    def walk(o: Any, d: int) -> None:
        if id(o) in seen:
            return
        seen.add(id(o))
        for name in _attr_names(o):
            if name == "rt":
                continue
            try:
                value = getattr(o, name)
            except AttributeError:
                continue
            if isinstance(value, list) and len(value) > LIST_LIMIT:
                continue
            items = value if isinstance(value, list) else [value]
            for item in items:
                if isinstance(item, Settings):
                    for sec in item.section_names():
                        in_model(getattr(item, sec))
                    for p in item.missions.values():
                        in_model(p)
                elif isinstance(item, BaseModel):
                    in_model(item)
                elif d > 0 and _walkable(item):
                    walk(item, d - 1)

    def in_model(m: BaseModel) -> None:
        if isinstance(m, model):
            found.append(m)
        for f in type(m).model_fields:
            sub = getattr(m, f)
            if isinstance(sub, BaseModel):
                in_model(sub)

    walk(obj, depth)
    return found


def _replacement(value: Any, pairs: dict[int, tuple[Any, Any]], equal: list[tuple[Any, Any]]) -> Any:
    hit = pairs.get(id(value))
    if hit is not None and hit[0] is value:
        return hit[1] if hit[1] is not value else None
    if isinstance(value, BaseModel):
        for old, new in equal:
            if type(value) is type(old) and value == old:
                return new
    return None


# --------------------------------------------------------------------------------------------- a run
@dataclass(slots=True)
class Run:
    """One runtime and what the pit wall tracks about it."""

    rt: Runtime
    mission: Mission
    track: Track | None
    world: SimWorld | None = None
    switch: AsmsSwitch | None = None
    state: ASState | None = None
    ready_since: float | None = None
    go_pending: bool = False
    transitions: deque[tuple[float, ASState, str]] = field(default_factory=lambda: deque(maxlen=20))
    laps: int = 0
    lap_times_s: list[float] = field(default_factory=list)
    lap_start: float | None = None
    mission_finished: bool = False
    ami_mission: Mission | None = None
    unsubscribe: list[Callable[[], None]] = field(default_factory=list)


@dataclass(slots=True)
class SessionOptions:
    """How ``fsd serve`` runs.

    Attributes:
        car: the car (CAN, no simulator) instead of the simulation.
        track: track file (a path, or a name relative to the tracks folder; default ``server.default_track``).
        mission: the mission at the start (default: the track kind's own; on the car autocross until the
            AMI reports one).
        perception: "ideal" or "full" (simulation; the car always runs full perception).
        speed: simulation speed-up of the wall clock.
        seed: simulation seed.
        tracks_dir: folder of track files (default ``server.tracks_dir``, else ../shared/tracks).
        car_can_interface: python-can interface on the car (tests use "virtual").
        overlay_path: where ``POST /api/params/save`` writes (default ``server.overlay``, repo-relative).
    """

    car: bool = False
    track: str | None = None
    mission: Mission | None = None
    perception: str = "ideal"
    speed: float = 1.0
    seed: int = 0
    tracks_dir: Path | None = None
    car_can_interface: str = "socketcan"
    overlay_path: Path | None = None


class Session:
    """Owner of the serve-mode runtime.

    Args:
        settings: the settings in force (the overlay of saved edits already applied).
        options: mode, track, mission and simulation options.
        base_settings: the settings without the overlay (saved edits are the difference to these; default
            ``settings``).
    """

    def __init__(self, settings: Settings, options: SessionOptions, base_settings: Settings | None = None):
        from autonomy.cli import default_tracks_dir, repo_root

        if not options.speed > 0:
            raise ValueError(f"simulation speed must be > 0, got {options.speed}")
        self.settings = settings
        self.base_settings = base_settings if base_settings is not None else settings
        self.options = options
        self.mode: Literal["sim", "car"] = "car" if options.car else "sim"
        srv = settings.server
        self.tracks_dir = Path(options.tracks_dir or srv.tracks_dir or default_tracks_dir()).resolve()
        overlay = Path(options.overlay_path or srv.overlay)
        self.overlay_path = overlay if overlay.is_absolute() else repo_root() / overlay
        self.version = 0
        self.error = ""
        self.run: Run | None = None
        self.started_wall = time.monotonic()
        self._lock = asyncio.Lock()
        self._track_cache: dict[Path, tuple[float, Track | None, str]] = {}
        self._ami_task: asyncio.Task[None] | None = None
        self._track_path: Path | None = None
        self._mission = options.mission or Mission.AUTOCROSS
        if not options.car:
            self._track_path = self.resolve_track(options.track or srv.default_track, api=False)
            track = self.load_track_file(self._track_path)
            if options.mission is None:
                self._mission = DEFAULT_MISSION_OF_KIND.get(track.kind, Mission.AUTOCROSS)
            elif not mission_fits(options.mission, track.kind):
                raise ValueError(
                    f"mission {options.mission.value} needs a {MISSION_TRACK_KIND[options.mission]} track; "
                    f"{self.track_name(self._track_path)} is {track.kind}"
                )

    # ---------------------------------------------------------------------------------- properties
    @property
    def sim(self) -> bool:
        return self.mode == "sim"

    @property
    def rt(self) -> Runtime | None:
        return self.run.rt if self.run is not None else None

    @property
    def world(self) -> SimWorld | None:
        return self.run.world if self.run is not None else None

    @property
    def mission(self) -> Mission:
        return self._mission

    @property
    def track(self) -> Track | None:
        return self.run.track if self.run is not None else None

    @property
    def track_label(self) -> str | None:
        return self.track_name(self._track_path) if self._track_path is not None else None

    def now(self) -> float:
        rt = self.rt
        return rt.now() if rt is not None else 0.0

    def latest(self, topic: topics.Topic[Any]) -> Any:
        """The latest message of ``topic`` on the running bus (None if none or no runtime)."""
        rt = self.rt
        return rt.bus.latest(topic) if rt is not None else None

    def laps_target(self) -> int:
        """Laps of the selected mission: the judge's count in simulation, the mission's settings on the car."""
        world = self.world
        if world is not None:
            return int(world.judge.laps_target)
        mp = self.settings.mission(self._mission).for_mission(self._mission)
        return int(mp.laps or 0)

    def as_state(self) -> ASState:
        st = self.latest(topics.AS_STATUS)
        return st.state if st is not None else ASState.OFF

    def asms_on(self) -> bool | None:
        run = self.run
        if run is not None and run.switch is not None:
            return run.switch.on
        vi = self.latest(topics.VEHICLE_INPUTS)
        return vi.asms_on if vi is not None else None

    # ----------------------------------------------------------------------------------- lifecycle
    async def start(self) -> None:
        """Build and start the runtime. Raises whatever the build or a node's start raises."""
        async with self._lock:
            run = self._build(self._mission, asms_on=False)
            await self._start_run(run)
        if not self.sim:
            self._ami_task = asyncio.get_running_loop().create_task(self._follow_ami(), name="pitwall:ami")

    async def stop(self) -> None:
        """Stop the runtime (staged shutdown: the safety node sends the safe stop)."""
        if self._ami_task is not None:
            self._ami_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._ami_task
            self._ami_task = None
        async with self._lock:
            await self._stop_run()
        gc.unfreeze()

    async def _start_run(self, run: Run) -> None:
        freeze_heap()
        try:
            await run.rt.start()
        except BaseException:
            with contextlib.suppress(Exception):
                await run.rt.stop()
            raise
        self.run = run
        self.error = ""

    async def _stop_run(self) -> None:
        run, self.run = self.run, None
        if run is None:
            return
        try:
            await run.rt.stop()
        finally:
            for off in run.unsubscribe:
                off()

    async def _replace(self, mission: Mission, track_path: Path | None, asms_on: bool = False) -> Run:
        """Check the change (a refusal changes nothing), stop the old runtime, build and start the new one.

        The old runtime stops first, so the two never hold the same I/O (a CAN channel, the MQTT client id).
        """
        self._check(mission, track_path)
        await self._stop_run()
        self._track_path, self._mission = track_path, mission
        try:
            run = self._build(mission, asms_on=asms_on)
            await self._start_run(run)
        except Exception as exc:
            self.error = f"runtime failed to start: {exc!r}"
            log.exception("pit wall: the new runtime failed to start")
            raise Unavailable(self.error) from exc
        return run

    def _check(self, mission: Mission, track_path: Path | None) -> None:
        """Raise :class:`Conflict` if ``mission`` cannot run on the track at ``track_path``."""
        if not self.sim:
            return
        assert track_path is not None
        try:
            track = self.load_track_file(track_path)
        except (ValueError, OSError) as exc:
            raise Conflict(f"track {self.track_name(track_path)}: {exc}") from exc
        if not mission_fits(mission, track.kind):
            raise Conflict(
                f"mission {mission.value} needs a {MISSION_TRACK_KIND[mission]} track; "
                f"{self.track_name(track_path)} is {track.kind}"
            )

    # --------------------------------------------------------------------------------------- build
    def _build(self, mission: Mission, asms_on: bool) -> Run:
        settings = self.settings
        if self.sim:
            from autonomy.stack import SimOptions, build_sim

            assert self._track_path is not None
            self._check(mission, self._track_path)
            track = self.load_track_file(self._track_path)
            opts = SimOptions(
                seed=self.options.seed,
                perception=self.options.perception,
                log_path=settings.record.path if settings.record.enabled else None,
                camera=self.options.perception == "full",
            )
            rt, world = build_sim(settings, track, mission, opts, clock=WallClock(self.options.speed))
            world.opt.auto_go = False
            step_whole(world)
            inner = world.io if world.io is not None else DirectVehicleIO(rt.bus, settings.can)
            switch = AsmsSwitch(inner, on=asms_on)
            world.io = switch
            run = Run(rt, mission, track, world=world, switch=switch)
        else:
            from autonomy.stack import build_stack

            car_settings = settings.updated(
                {"can.enabled": True, "can.interface": self.options.car_can_interface}, only_tunable=False
            )
            rt = Runtime(WallClock())
            build_stack(rt, car_settings, mission, perception="full", can=True)
            if settings.record.enabled:
                from autonomy.record.mcap_log import McapLogger

                rt.add(McapLogger(settings.record.path))
            run = Run(rt, mission, None)
        if settings.telemetry.enabled:
            from autonomy.telemetry.mqtt import MqttTelemetry

            rt.add(MqttTelemetry(settings.telemetry))
        run.unsubscribe.append(rt.bus.on(topics.AS_STATUS, lambda _t, m: self._on_as(run, m)))
        if not self.sim:
            run.unsubscribe.append(rt.bus.on(topics.MISSION_STATUS, lambda _t, m: self._on_mission(run, m)))
            run.unsubscribe.append(rt.bus.on(topics.VEHICLE_INPUTS, lambda _t, m: self._on_inputs(run, m)))
        return run

    # ------------------------------------------------------------------------------------ the crew
    def _on_as(self, run: Run, st: msgs.ASStatus) -> None:
        """Every AS status: record transitions, and press the RES go when the crew is asked to."""
        if st.state is not run.state:
            run.state = st.state
            run.transitions.append((st.stamp, st.state, st.cause))
            if st.state is ASState.READY:
                run.ready_since = st.stamp
            if st.state is ASState.DRIVING and run.lap_start is None:
                run.lap_start = st.stamp
            if st.state in (ASState.DRIVING, ASState.EMERGENCY, ASState.FINISHED):
                run.go_pending = False
        if (
            run.go_pending
            and run.world is not None
            and st.state is ASState.READY
            and run.ready_since is not None
            and st.stamp - run.ready_since >= self.settings.safety.ready_to_go_s + GO_MARGIN_S
        ):
            run.world.press_go()
            run.go_pending = False

    def _on_mission(self, run: Run, ms: msgs.MissionStatus) -> None:
        """The car counts its laps: lap times between the increments, the first from AS Driving."""
        if ms.laps > run.laps:
            t0 = run.lap_start if run.lap_start is not None else ms.stamp
            run.lap_times_s.append(ms.stamp - t0)
            run.lap_start = ms.stamp
            run.laps = ms.laps
        run.mission_finished = ms.finished

    def _on_inputs(self, run: Run, vi: msgs.VehicleInputs) -> None:
        run.ami_mission = vi.mission

    async def _follow_ami(self) -> None:
        """On the car, rebuild the stack for the mission the AMI reports once it differs, in AS Off."""
        while True:
            await asyncio.sleep(0.5)
            run = self.run
            if run is None or run.ami_mission is None or run.ami_mission is self._mission:
                continue
            if self.as_state() is not ASState.OFF or self._lock.locked():
                continue
            log.warning("AMI mission %s: rebuilding the stack", run.ami_mission.value)
            try:
                async with self._lock:
                    await self._replace(run.ami_mission, None)
            except SessionError as exc:
                log.error("AMI mission change failed: %s", exc)

    # ------------------------------------------------------------------------------------- changes
    def _require_off(self, what: str) -> None:
        state = self.as_state()
        if state is not ASState.OFF:
            raise Conflict(
                f"{what} only in AS Off (the AS is {state.value}; reset the simulation first)"
                if self.sim
                else f"{what} only in AS Off (the AS is {state.value})"
            )

    async def select_mission(self, mission: Mission) -> None:
        """Select ``mission`` and rebuild the stack for it (AS Off only; it must fit the track)."""
        async with self._lock:
            self._require_off("mission selection")
            await self._replace(mission, self._track_path)

    async def select_track(self, name: str, mission: Mission | None = None) -> None:
        """Put the simulated car on track ``name`` (AS Off only).

        Args:
            name: a track file under the tracks folder, as :meth:`list_tracks` names it.
            mission: the mission to select with it (default: keep the current one if it fits, else the
                track kind's own).
        """
        if not self.sim:
            raise Conflict("no simulator on the car: the track is the real one")
        path = self.resolve_track(name)
        track = self.load_track_file(path)
        async with self._lock:
            self._require_off("track selection")
            if mission is None:
                fits = mission_fits(self._mission, track.kind)
                mission = (
                    self._mission if fits else DEFAULT_MISSION_OF_KIND.get(track.kind, Mission.AUTOCROSS)
                )
            await self._replace(mission, path)

    def _require_sim(self) -> tuple[Run, SimWorld]:
        if not self.sim:
            raise Conflict("only in simulation: on the car the crew uses the RES")
        run = self.run
        if run is None or run.world is None:
            raise Unavailable(self.error or "the simulation is not running")
        return run, run.world

    async def go(self) -> str:
        """The crew starts the mission: ASMS on (a fresh run if the car was staged), then the RES go.

        Returns:
            What happens next, for the crew.
        """
        async with self._lock:
            run, _ = self._require_sim()
            state = self.as_state()
            if state is ASState.DRIVING:
                raise Conflict("already driving")
            if state in (ASState.FINISHED, ASState.EMERGENCY):
                raise Conflict(f"the AS is {state.value}: reset the simulation first")
            wait = self.settings.safety.ready_to_go_s
            if run.switch is not None and not run.switch.on:
                run = await self._replace(self._mission, self._track_path, asms_on=False)
                await self._settle(run)
                assert run.switch is not None
                run.switch.switch(True)
                run.go_pending = True
                return f"ASMS on; the RES go follows {wait:g} s after AS Ready"
            run.go_pending = True
            if state is ASState.READY and run.ready_since is not None:
                left = max(0.0, run.ready_since + wait + GO_MARGIN_S - self.now())
                return f"go in {left:.1f} s" if left > 0 else "go"
            return f"the RES go follows {wait:g} s after AS Ready"

    async def _settle(self, run: Run) -> None:
        """Wait (at most :data:`SETTLE_TIMEOUT_S`) until a fresh run's world has caught up with the clock and
        every node has stepped: the crew switches the ASMS on once the car has booted, so the start-up of
        the runtime does not look like a silent VCU to the safety layer in AS Ready."""
        world = run.world
        assert world is not None
        loop = asyncio.get_running_loop()
        t_end = loop.time() + SETTLE_TIMEOUT_S
        dt = float(world.simp.dt_s)
        while loop.time() < t_end:
            behind = run.rt.now() - world.t
            st = run.rt.bus.latest(topics.AS_STATUS)
            stepped = all(run.rt.latency[n.name].count > 0 for n in run.rt.nodes if n.period_s > 0)
            if behind < SETTLE_LAG_S + dt and stepped and st is not None:
                return
            await asyncio.sleep(0.02)
        log.warning(
            "pit wall: the simulation is %.3f s behind the clock; ASMS on anyway", run.rt.now() - world.t
        )

    def estop(self) -> str:
        """The RES emergency stop (opens the shutdown circuit at once)."""
        run, world = self._require_sim()
        run.go_pending = False
        world.press_estop()
        return "RES emergency stop"

    async def reset(self) -> str:
        """Stage the simulated car again: a fresh world at the staging pose, ASMS off, AS Off."""
        if not self.sim:
            raise Conflict("only in simulation: on the car the crew uses the RES")
        async with self._lock:
            await self._replace(self._mission, self._track_path, asms_on=False)
        return "staged: ASMS off"

    # -------------------------------------------------------------------------------------- params
    def effective_value(self, path: str, settings: Settings | None = None) -> Any:
        """The value in force at ``path`` (of ``settings``, default the session's): a mission setting left
        unset (None) takes its rule value."""
        tree = settings if settings is not None else self.settings
        value = tree.get(path)
        parts = path.split(".")
        if value is None and len(parts) == 3 and parts[0] == "missions":
            m = Mission(parts[1])
            value = getattr(tree.mission(m).for_mission(m), parts[2], None)
        return value

    def param_table(self, tunable_only: bool = False) -> list[dict[str, Any]]:
        """Every setting: path, value, effective value, range, unit, tunability, description and type."""
        out = []
        for path, value in flatten(self.settings.as_dict()).items():
            info = field_info(self.settings, path) or {}
            if tunable_only and not info.get("tunable"):
                continue
            out.append(
                {
                    "path": path,
                    "value": value,
                    "effective": self.effective_value(path) if value is None else value,
                    "min": info.get("min"),
                    "max": info.get("max"),
                    "unit": info.get("unit", ""),
                    "tunable": bool(info.get("tunable", False)),
                    "description": info.get("description", ""),
                    "type": info.get("type", type(value).__name__),
                }
            )
        return out

    def validate_changes(self, changes: dict[str, Any]) -> Settings:
        """The settings with ``changes`` applied, validated; raises :class:`ParamsInvalid` naming each key."""
        errors: dict[str, str] = {}
        for path, value in changes.items():
            info = field_info(self.settings, path)
            if info is not None and isinstance(value, bool) and info.get("type") != "bool":
                errors[path] = f"{path}: expected a number, got a boolean"
                continue
            try:
                self.settings.updated({path: value}, only_tunable=True)
            except ConfigError as exc:
                errors[path] = "; ".join(exc.errors)
        if errors:
            raise ParamsInvalid(errors)
        try:
            return self.settings.updated(changes, only_tunable=True)
        except ConfigError as exc:
            raise ParamsInvalid({"changes": "; ".join(exc.errors)}) from exc

    def patch_params(self, changes: dict[str, Any]) -> list[str]:
        """Validate ``changes`` and apply them to the running stack at once (atomically, on the loop).

        Returns:
            The names of the nodes that took the new settings.
        """
        new = self.validate_changes(changes)
        return self.apply_settings(new)

    def apply_settings(self, new: Settings) -> list[str]:
        """Swap ``new`` into the session and every node of the running runtime."""
        old, self.settings = self.settings, new
        self.version += 1
        rt = self.rt
        if rt is None:
            return []
        pairs = settings_pairs(old, new)
        equal = []
        for m in Mission:
            a, b = old.mission(m).for_mission(m), new.mission(m).for_mission(m)
            if a != b:
                equal.append((a, b))
        took = []
        for node in rt.nodes:
            hook = getattr(node, "apply_settings", None)
            if callable(hook):
                hook(new)
                took.append(node.name)
            elif rebind(node, pairs, equal):
                took.append(node.name)
        return took

    def save_params(self) -> tuple[Path, dict[str, Any]]:
        """Write the live edits (tunable values that differ from the files) to the overlay YAML.

        Returns:
            The overlay's path and the flat edits written.
        """
        base = flatten(self.base_settings.as_dict())
        current = flatten(self.settings.as_dict())
        edits = {k: v for k, v in current.items() if base.get(k) != v and self.settings.is_tunable(k)}
        path = self.overlay_path
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        text = "# Live parameter edits saved by the pit wall (fsd serve); applied on top of config/.\n"
        text += yaml.safe_dump(unflatten(edits), sort_keys=True) if edits else "{}\n"
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
        return path, edits

    # -------------------------------------------------------------------------------------- tracks
    def track_name(self, path: Path) -> str:
        try:
            return path.resolve().relative_to(self.tracks_dir).as_posix()
        except ValueError:
            return str(path)

    def resolve_track(self, name: str, api: bool = True) -> Path:
        """The file of track ``name``.

        Args:
            name: relative to the tracks folder; from the command line (``api=False``) also any path.
            api: the name came over the API: only files inside the tracks folder are allowed.

        Raises:
            NotFound: no such track file (or outside the tracks folder).
        """
        p = Path(name)
        if not api and p.is_file():
            return p.resolve()
        cand = (self.tracks_dir / p).resolve()
        inside = cand == self.tracks_dir or self.tracks_dir in cand.parents
        if not inside or not cand.is_file() or cand.suffix.lower() not in TRACK_SUFFIXES:
            raise NotFound(f"no track {name!r} in {self.tracks_dir}")
        return cand

    def load_track_file(self, path: Path) -> Track:
        """Load (and cache by modification time) a track file; raises the loader's error."""
        mtime = path.stat().st_mtime
        hit = self._track_cache.get(path)
        if hit is not None and hit[0] == mtime:
            if hit[1] is None:
                raise ValueError(hit[2])
            return hit[1]
        try:
            track = load_track(path)
        except (ValueError, OSError) as exc:
            self._track_cache[path] = (mtime, None, str(exc))
            raise
        self._track_cache[path] = (mtime, track, "")
        return track

    def list_tracks(self) -> tuple[list[tuple[str, Track]], list[str]]:
        """Every readable track file under the tracks folder (name, track) and the errors of the others."""
        found, errors = [], []
        if self.tracks_dir.is_dir():
            for p in sorted(self.tracks_dir.rglob("*")):
                if not p.is_file() or p.suffix.lower() not in TRACK_SUFFIXES:
                    continue
                try:
                    found.append((self.track_name(p), self.load_track_file(p)))
                except (ValueError, OSError) as exc:
                    errors.append(f"{self.track_name(p)}: {exc}")
        return found, errors

    # -------------------------------------------------------------------------------------- status
    def health_status(self) -> Literal["ok", "degraded", "error", "starting"]:
        rt = self.rt
        if rt is None:
            return "error" if self.error else "starting"
        if rt.state is not Lifecycle.RUNNING:
            return "starting" if rt.state in (Lifecycle.CREATED, Lifecycle.STARTING) else "error"
        periodic = [n.name for n in rt.nodes if n.period_s > 0]
        dead = [name for name in periodic if f"node:{name}" not in rt.tasks]
        if periodic and isinstance(rt.clock, WallClock) and WALL_SCHEDULER_TASK not in rt.tasks:
            dead.append(WALL_SCHEDULER_TASK)
        return "degraded" if dead or rt.errors else "ok"


class PhasedTicker:
    """The sleep between the ticks of a periodic pit-wall task (telemetry broadcast, 3D view feeder).

    While the session's runtime runs on the wall clock, the ticks fall on its common grid at a phase it
    hands out (:meth:`Runtime.quiet_phase`, plus :data:`TICKER_GUARD_S`): never at the instants of the control loop and the safety
    gate, and in a frame the slow nodes leave free; a late tick is followed by the next instant at least
    half a period later (no burst). Without a running runtime the ticks run free at the period.

    Args:
        session: the session whose runtime sets the grid.
        period_s: the period in wall seconds (> 0).

    Attributes:
        phase_s: the phase on the current runtime's grid [s] (clock seconds).
        phased: whether the last tick was on the runtime's grid.
    """

    def __init__(self, session: Session, period_s: float) -> None:
        if not period_s > 0:
            raise ValueError(f"period must be > 0, got {period_s}")
        self.session = session
        self.period_s = float(period_s)
        self.phase_s = 0.0
        self.phased = False
        self._rt: Runtime | None = None
        self._due = -math.inf
        self._next_wall: float | None = None

    async def sleep(self) -> None:
        """Sleep until the next tick."""
        rt = self.session.rt
        if rt is not None and rt.state is Lifecycle.RUNNING and isinstance(rt.clock, WallClock):
            period = self.period_s * rt.clock.speed
            if rt is not self._rt:
                phase = (rt.quiet_phase(period) + TICKER_GUARD_S * rt.clock.speed) % period
                self._rt, self.phase_s, self._due = rt, phase, -math.inf
            # the next instant of the grid at least half a period away: never the one just served (a
            # wake may come a little early), and one tick, not two in a row, after a late one
            self._due = rt.next_tick(period, self.phase_s, after=max(rt.now(), self._due) + 0.5 * period)
            self._next_wall, self.phased = None, True
            await rt.sleep_until(self._due)
            return
        self.phased, self._rt = False, None
        loop = asyncio.get_running_loop()
        now = loop.time()
        nxt = now if self._next_wall is None else self._next_wall + self.period_s
        if nxt < now - 1.0:  # fell far behind: skip missed ticks rather than bursting
            nxt = now
        self._next_wall = nxt
        await asyncio.sleep(max(0.0, nxt - now))

"""Nodes, their scheduling and the lifecycle.

A :class:`Node` wraps a pure step: it reads the latest inputs from the bus, calls its algorithm and
publishes. The :class:`Runtime` owns the bus, the clock and every node:

* with a :class:`~autonomy.clock.SimClock` it runs a deterministic discrete-event loop (``run_until``):
  each node steps at its period, nodes due at the same instant in ascending ``order``;
* with a :class:`~autonomy.clock.WallClock` each node runs as a named asyncio task that steps at its period,
  on one grid anchored at clock time 0 (``phase + k * period``). One scheduler task wakes the node tasks,
  nodes due at the same instant in ascending ``order`` (critical nodes first when a late wake serves
  several instants); the runtime phases the nodes so that the critical ones (control, safety, vehicle
  I/O) have their instants to themselves and the others run just after (:meth:`Runtime.wall_phases`).
  A node that missed ticks steps once, late, instead of bursting.

Shutdown is staged (``stop``): periodic steps end, then nodes stop in ascending ``shutdown_stage``
(planners 0, safety 1 sends the safe stop, vehicle I/O 2, logging 3, other I/O 4), each under a timeout.
"""

from __future__ import annotations

import asyncio
import enum
import heapq
import logging
import math
import time
from collections import deque
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

import numpy as np

from autonomy.clock import SimClock, WallClock
from autonomy.topics import Bus

log = logging.getLogger(__name__)

WALL_GUARD_S = 0.001
"""Wall clock: non-critical nodes tick this long after the critical nodes' frame instants [s]."""
WALL_PRECISE_TOL_S = 2e-5
"""Wall clock: critical ticks start at most this early [s] (the last fraction of a timer tick is waited out)."""
WALL_COARSE_TOL_S = 5e-4
"""Wall clock: other ticks start at most this early [s] (no busy wait)."""
WALL_SAME_INSTANT_S = 1e-6
"""Ticks closer than this [s] are the same instant and step in ascending ``order``."""
WALL_MAX_HYPER_FRAMES = 1000
"""Wall clock: the placement of slow work looks at most this many frames ahead."""
WALL_SCHEDULER_TASK = "node-scheduler"
"""The task that wakes the node tasks at their ticks (wall clock)."""


class Lifecycle(enum.Enum):
    CREATED = "created"
    STARTING = "starting"
    RUNNING = "running"
    STOPPING = "stopping"
    STOPPED = "stopped"


class Node:
    """Base class of runtime nodes.

    Subclasses set ``name``, ``period_s`` (0 for nodes without a periodic step) and ``order`` (lower steps
    first when nodes are due together), and implement :meth:`step`. ``start``/``stop`` are for set-up and
    tear-down; background tasks go through :meth:`Runtime.spawn` so the runtime cancels them.

    On the wall clock only (lockstep ignores both): ``critical`` marks a node whose step must start on time
    (the control loop, the safety gate, vehicle I/O); critical nodes get the frame instants to themselves.
    ``phase_s`` [s] fixes the offset of a node's ticks on the runtime's common grid (None: the runtime
    picks it, see :meth:`Runtime.wall_phases`).
    """

    name: str = "node"
    period_s: float = 0.1
    order: int = 50
    shutdown_stage: int = 0
    latency_tracked: bool = True
    critical: bool = False
    phase_s: float | None = None

    def __init__(self) -> None:
        self.rt: Runtime | None = None

    @property
    def bus(self) -> Bus:
        assert self.rt is not None, f"node {self.name} is not attached to a runtime"
        return self.rt.bus

    async def start(self, rt: Runtime) -> None:
        """Called once before the first step."""

    def step(self, now: float) -> None:
        """One cycle at time ``now`` [s]."""

    async def stop(self) -> None:
        """Called once during shutdown, in ``shutdown_stage`` order."""


N = TypeVar("N", bound=Node)


class LatencyStats:
    """Wall-clock durations of a node's steps (a bounded window) [s]."""

    def __init__(self, window: int = 20000) -> None:
        self.samples: deque[float] = deque(maxlen=window)
        self.count = 0

    def add(self, dt: float) -> None:
        self.samples.append(dt)
        self.count += 1

    def percentile_ms(self, q: float) -> float:
        if not self.samples:
            return 0.0
        return float(np.percentile(np.fromiter(self.samples, float), q) * 1e3)

    def summary(self) -> dict[str, float]:
        return {"p50_ms": round(self.percentile_ms(50), 3), "p99_ms": round(self.percentile_ms(99), 3)}


class Runtime:
    """Owner of the bus, the clock, the nodes and their lifecycle."""

    def __init__(self, clock: SimClock | WallClock | None = None, bus: Bus | None = None) -> None:
        self.clock = clock if clock is not None else SimClock()
        self.bus = bus if bus is not None else Bus()
        self.nodes: list[Node] = []
        self.state = Lifecycle.CREATED
        self.latency: dict[str, LatencyStats] = {}
        self.errors: list[tuple[float, str, str]] = []
        self._tasks: dict[str, asyncio.Task[Any]] = {}
        self._heap: list[tuple[float, int, int, Node]] = []
        self._stop_callbacks: list[Callable[[], Any]] = []
        self.phases: dict[str, float] = {}
        self._slots: dict[tuple[int, int], int] = {}

    # ---------------------------------------------------------------------------------------- nodes
    def add(self, node: N) -> N:
        if self.state is not Lifecycle.CREATED:
            raise RuntimeError("nodes are added before the runtime starts")
        if any(n.name == node.name for n in self.nodes):
            raise ValueError(f"duplicate node name {node.name!r}")
        node.rt = self
        self.nodes.append(node)
        self.latency[node.name] = LatencyStats()
        return node

    def node(self, name: str) -> Node:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(name)

    def now(self) -> float:
        return self.clock.now()

    def _run_step(self, node: Node, now: float) -> None:
        t0 = time.perf_counter()
        try:
            node.step(now)
        except Exception as exc:  # a failing node never stops the runtime; its outputs go stale
            self.errors.append((now, node.name, repr(exc)))
            if len(self.errors) <= 20:
                log.exception("node %s failed at t=%.3f", node.name, now)
        if node.latency_tracked:
            self.latency[node.name].add(time.perf_counter() - t0)

    # ------------------------------------------------------------------------------------ lifecycle
    def spawn(self, name: str, coro: Coroutine[Any, Any, Any]) -> asyncio.Task[Any]:
        """Run ``coro`` as a named task that the runtime cancels when it stops."""
        if name in self._tasks and not self._tasks[name].done():
            raise ValueError(f"task {name!r} already running")
        task = asyncio.get_running_loop().create_task(coro, name=name)
        self._tasks[name] = task
        return task

    @property
    def tasks(self) -> dict[str, asyncio.Task[Any]]:
        return {k: t for k, t in self._tasks.items() if not t.done()}

    async def start(self) -> None:
        if self.state is not Lifecycle.CREATED:
            raise RuntimeError(f"runtime already {self.state.value}")
        self.state = Lifecycle.STARTING
        if isinstance(self.clock, WallClock) and self.clock.now() < 60.0:
            self.clock.reset()
        for node in sorted(self.nodes, key=lambda n: n.order):
            await node.start(self)
        now = self.clock.now()
        if isinstance(self.clock, SimClock):
            for i, node in enumerate(self.nodes):
                if node.period_s > 0:
                    heapq.heappush(self._heap, (now, node.order, i, node))
        else:
            self.phases = self.wall_phases()
            wakes: dict[str, asyncio.Event] = {}
            for node in self.nodes:
                if node.period_s > 0:
                    wakes[node.name] = asyncio.Event()
                    self.spawn(f"node:{node.name}", self._wall_node(node, wakes[node.name]))
            if wakes:
                self.spawn(WALL_SCHEDULER_TASK, self._wall_scheduler(wakes))
        self.state = Lifecycle.RUNNING

    # -------------------------------------------------------------------------------- wall clock
    def wall_frame_s(self) -> float | None:
        """The wall-clock frame [s]: the shortest period of the critical nodes (None without one)."""
        periods = [n.period_s for n in self.nodes if n.critical and n.period_s > 0]
        return min(periods) if periods else None

    def wall_phases(self) -> dict[str, float]:
        """The phase of every periodic node's wall-clock ticks [s], in ``[0, period_s)``.

        Every node ticks at ``phase + k * period_s`` of the runtime clock: one grid for all, anchored at
        t = 0. A node's own ``phase_s`` is taken as it is. Otherwise a critical node ticks at phase 0 (the
        frame instants, :meth:`wall_frame_s`) and the others at :meth:`quiet_phase`, so that nothing else
        is due when a critical node is. Without critical nodes every phase is 0.

        Returns:
            Node name -> phase [s] for every periodic node.
        """
        frame = self.wall_frame_s()
        self._slots = {}
        phases: dict[str, float] = {}
        for n in self.nodes:
            if n.period_s > 0 and n.phase_s is not None:
                phases[n.name] = n.phase_s % n.period_s
                self._occupy(n.period_s, phases[n.name])
        for n in sorted(self.nodes, key=lambda n: (not n.critical, n.order)):
            if n.period_s <= 0 or n.name in phases:
                continue
            phases[n.name] = 0.0 if frame is None or n.critical else self.quiet_phase(n.period_s)
        return phases

    def _frames_of(self, period_s: float) -> int:
        """How many frames ``period_s`` spans: a whole number >= 2, else 0."""
        frame = self.wall_frame_s()
        if frame is None:
            return 0
        n = round(period_s / frame)
        return n if n >= 2 and abs(n * frame - period_s) <= 1e-9 * period_s else 0

    def _occupy(self, period_s: float, phase_s: float) -> None:
        frame, n = self.wall_frame_s(), self._frames_of(period_s)
        if frame is not None and n:
            j = int(math.floor(phase_s / frame + 1e-9)) % n
            self._slots[(n, j)] = self._slots.get((n, j), 0) + 1

    def _load(self, n: int, j: int) -> int:
        """How many reserved slots share a frame with frame ``j`` of a period of ``n`` frames."""
        return sum(c for (m, i), c in self._slots.items() if (i - j) % math.gcd(n, m) == 0)

    def quiet_phase(self, period_s: float) -> float:
        """A phase [s] for periodic work off the critical instants: a non-critical node, or work that is
        not a node (the pit wall's telemetry broadcast).

        The work ticks :data:`WALL_GUARD_S` after a frame instant, once the critical steps are done. Work
        slower than two frames goes in a frame of its period that the slow work placed so far loads
        least and, among those, that ends at the instants where the fewest critical nodes are due (a
        long step that runs over then delays the safety gate, not the control loop); that slot is then
        reserved.

        Args:
            period_s: the work's period [s] (> 0).

        Returns:
            The phase in ``[0, period_s)`` (0 without critical nodes).
        """
        if not period_s > 0:
            raise ValueError(f"period must be > 0, got {period_s}")
        frame = self.wall_frame_s()
        if frame is None:
            return 0.0
        guard = min(WALL_GUARD_S, 0.25 * frame)
        n = self._frames_of(period_s)
        if n == 0:
            return guard % period_s
        j = min(range(n), key=lambda i: (self._load(n, i), self._critical_after(n, i), i))
        self._slots[(n, j)] = self._slots.get((n, j), 0) + 1
        return j * frame + guard

    def _critical_after(self, n: int, j: int) -> int:
        """Critical nodes due at the instants that end frame ``j`` of a period of ``n`` frames, summed over
        the occurrences of that frame in the critical nodes' common period."""
        frame = self.wall_frame_s()
        assert frame is not None
        crit = [max(1, round(c.period_s / frame)) for c in self.nodes if c.critical and c.period_s > 0]
        hyper = n
        for c in crit:
            hyper = min(hyper * c // math.gcd(hyper, c), WALL_MAX_HYPER_FRAMES)
        return sum(sum(1 for c in crit if (q + 1) % c == 0) for q in range(j, hyper, n))

    def next_tick(self, period_s: float, phase_s: float, after: float | None = None) -> float:
        """The first instant ``phase_s + k * period_s`` of the common grid after ``after`` [s].

        Args:
            period_s: the period [s] (> 0).
            phase_s: the phase [s].
            after: a clock time [s] (default now).
        """
        if not period_s > 0:
            raise ValueError(f"period must be > 0, got {period_s}")
        t = self.clock.now() if after is None else after
        # rounded to the nanosecond, so that the instants two grids share compare equal
        return round(phase_s + (math.floor((t - phase_s) / period_s + 1e-9) + 1) * period_s, 9)

    async def sleep_until(self, t: float, precise: bool = False) -> None:
        """Sleep until clock time ``t`` [s] on the wall clock, never waking early by more than a tolerance.

        Event loop timers may fire up to a millisecond early (uvloop rounds them to whole milliseconds);
        what is left is slept again. ``precise`` (critical ticks) wakes within :data:`WALL_PRECISE_TOL_S`
        (the last fraction of a millisecond is a busy wait that still serves the loop), otherwise within
        :data:`WALL_COARSE_TOL_S`.
        """
        clock = self.clock
        if not isinstance(clock, WallClock):
            raise RuntimeError("sleep_until needs the WallClock")
        tol = WALL_PRECISE_TOL_S if precise else WALL_COARSE_TOL_S
        while (left := clock.to_wall(t - clock.now())) > tol:
            await asyncio.sleep(left)

    async def _wall_node(self, node: Node, wake: asyncio.Event) -> None:
        clock = self.clock
        while True:
            await wake.wait()
            wake.clear()
            self._run_step(node, clock.now())

    async def _wall_scheduler(self, wakes: dict[str, asyncio.Event]) -> None:
        """Wake the node tasks at their ticks, the ticks of one instant in ascending ``order`` (as in
        lockstep). A node that missed ticks steps once, late, and goes on at its next tick of the grid;
        when one wake serves several instants (the scheduler itself was late), the critical nodes step
        first."""
        clock = self.clock
        periodic = [n for n in self.nodes if n.period_s > 0]
        now = clock.now()
        heap = [
            (self.next_tick(n.period_s, self.phases[n.name], now - 1e-9), n.order, i)
            for i, n in enumerate(periodic)
        ]
        heapq.heapify(heap)
        while True:
            due = heap[0][0]
            precise = any(periodic[i].critical for t, _, i in heap if t <= due + WALL_SAME_INSTANT_S)
            await self.sleep_until(due, precise)
            now = clock.now()
            batch: list[tuple[bool, float, int, int]] = []
            while heap[0][0] <= now + WALL_SAME_INSTANT_S:
                served, order, i = heapq.heappop(heap)
                node = periodic[i]
                batch.append((not node.critical, served, order, i))
                nxt = self.next_tick(node.period_s, self.phases[node.name], max(served, now))
                heapq.heappush(heap, (nxt, order, i))
            # woken late (the process was preempted or the loop busy), critical ticks go first
            for _, _, _, i in sorted(batch):
                wakes[periodic[i].name].set()

    def run_until(self, t_end: float, until: Callable[[], bool] | None = None) -> float:
        """Lockstep: step every due node up to sim time ``t_end`` or until ``until()`` is true.

        Returns the sim time reached.
        """
        clock = self.clock
        if not isinstance(clock, SimClock):
            raise RuntimeError("run_until needs the lockstep SimClock")
        if self.state is not Lifecycle.RUNNING:
            raise RuntimeError("start the runtime first")
        heap = self._heap
        stopped = False
        while heap and heap[0][0] <= t_end + 1e-12:
            t, order, i, node = heapq.heappop(heap)
            clock.advance_to(t)
            self._run_step(node, t)
            # integer-count scheduling avoids drift from repeated float additions
            heapq.heappush(heap, (round(t + node.period_s, 9), order, i, node))
            if until is not None and until():
                stopped = True
                break
        if not stopped:
            clock.advance_to(max(clock.now(), t_end))
        return clock.now()

    def on_stop(self, callback: Callable[[], Any]) -> None:
        """Run ``callback`` (sync or async) at the very end of :meth:`stop`."""
        self._stop_callbacks.append(callback)

    async def stop(self, timeout_s: float = 3.0) -> None:
        if self.state in (Lifecycle.STOPPING, Lifecycle.STOPPED):
            return
        self.state = Lifecycle.STOPPING
        self._heap.clear()
        node_tasks = [t for k, t in self._tasks.items() if k.startswith("node:") or k == WALL_SCHEDULER_TASK]
        for t in node_tasks:
            t.cancel()
        await asyncio.gather(*node_tasks, return_exceptions=True)
        for node in sorted(self.nodes, key=lambda n: n.shutdown_stage):
            try:
                await asyncio.wait_for(node.stop(), timeout_s)
            except Exception:
                log.exception("node %s failed to stop cleanly", node.name)
        rest = [t for t in self._tasks.values() if not t.done()]
        for t in rest:
            t.cancel()
        await asyncio.gather(*rest, return_exceptions=True)
        self._tasks.clear()
        for cb in self._stop_callbacks:
            res = cb()
            if asyncio.iscoroutine(res):
                await res
        self.state = Lifecycle.STOPPED

    def latency_summary(self) -> dict[str, dict[str, float]]:
        return {name: s.summary() for name, s in self.latency.items() if s.count}

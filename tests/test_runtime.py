"""Runtime lifecycle, lockstep determinism, staged shutdown, bus typing."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from autonomy import msgs, runtime, topics
from autonomy.clock import SimClock, WallClock
from autonomy.runtime import Lifecycle, Node, Runtime
from autonomy.topics import Bus


class Counter(Node):
    def __init__(self, name: str, period: float, order: int = 50, stage: int = 0, log: list | None = None):
        super().__init__()
        self.name, self.period_s, self.order, self.shutdown_stage = name, period, order, stage
        self.steps: list[float] = []
        self.log = log if log is not None else []

    def step(self, now: float) -> None:
        self.steps.append(now)
        self.log.append((self.name, now))

    async def stop(self) -> None:
        self.log.append(("stop", self.name))


class Boom(Node):
    name = "boom"
    period_s = 0.1

    def step(self, now: float) -> None:
        raise RuntimeError("bad step")


async def test_lockstep_rates_and_order():
    log: list = []
    rt = Runtime(SimClock())
    fast = rt.add(Counter("fast", 0.01, order=10, log=log))
    slow = rt.add(Counter("slow", 0.1, order=5, log=log))
    await rt.start()
    assert rt.state is Lifecycle.RUNNING
    t = rt.run_until(1.0)
    assert t == pytest.approx(1.0)
    assert len(fast.steps) == 101 and len(slow.steps) == 11
    # due together at t = 0.1: the lower order runs first
    i_slow = log.index(("slow", pytest.approx(0.1)))
    i_fast = log.index(("fast", pytest.approx(0.1)))
    assert i_slow < i_fast
    assert np.allclose(np.diff(fast.steps), 0.01)
    await rt.stop()
    assert rt.state is Lifecycle.STOPPED


async def test_run_until_predicate_stops_early():
    rt = Runtime(SimClock())
    n = rt.add(Counter("n", 0.01))
    await rt.start()
    t = rt.run_until(10.0, until=lambda: len(n.steps) >= 50)
    assert len(n.steps) == 50 and t == pytest.approx(0.49)
    await rt.stop()


async def test_deterministic_for_same_inputs():
    async def run() -> list:
        log: list = []
        rt = Runtime(SimClock())
        for i, p in enumerate([0.005, 0.02, 0.1]):
            rt.add(Counter(f"n{i}", p, order=i, log=log))
        await rt.start()
        rt.run_until(2.0)
        await rt.stop()
        return log

    assert await run() == await run()


async def test_staged_shutdown_order_and_tasks_cancelled():
    log: list = []
    rt = Runtime(SimClock())
    rt.add(Counter("io", 0.1, stage=4, log=log))
    rt.add(Counter("planner", 0.1, stage=0, log=log))
    rt.add(Counter("logger", 0.1, stage=3, log=log))
    rt.add(Counter("safety", 0.1, stage=1, log=log))
    await rt.start()

    async def forever():
        await asyncio.sleep(1000)

    task = rt.spawn("bg", forever())
    await rt.stop()
    stops = [n for kind, n in log if kind == "stop"]
    assert stops == ["planner", "safety", "logger", "io"]
    assert task.cancelled()
    assert rt.tasks == {}


async def test_failing_node_does_not_stop_runtime():
    rt = Runtime(SimClock())
    rt.add(Boom())
    ok = rt.add(Counter("ok", 0.1))
    await rt.start()
    rt.run_until(1.0)
    await rt.stop()
    assert len(ok.steps) == 11
    assert len(rt.errors) == 11 and "bad step" in rt.errors[0][2]


async def test_wall_clock_runs_nodes_as_named_tasks():
    rt = Runtime(WallClock(speed=10.0))
    n = rt.add(Counter("n", 0.05))
    await rt.start()
    assert "node:n" in rt.tasks
    await asyncio.sleep(0.1)  # 1 s of clock time at 10x
    await rt.stop()
    assert 10 <= len(n.steps) <= 25
    assert rt.tasks == {}


async def test_add_after_start_and_duplicate_names_refused():
    rt = Runtime(SimClock())
    rt.add(Counter("a", 0.1))
    with pytest.raises(ValueError):
        rt.add(Counter("a", 0.1))
    await rt.start()
    with pytest.raises(RuntimeError):
        rt.add(Counter("b", 0.1))
    await rt.stop()


def test_sim_clock_never_runs_backwards():
    c = SimClock()
    c.advance_to(1.0)
    with pytest.raises(ValueError):
        c.advance_to(0.5)


async def test_bus_types_latest_freshness_and_queues():
    bus = Bus()
    with pytest.raises(TypeError):
        bus.publish(topics.IMU, msgs.SteeringAngle(0.0, 0.1))
    sub = bus.subscribe(topics.STEERING, maxsize=3)
    seen = []
    remove = bus.on(topics.STEERING, lambda _t, m: seen.append(m.steer_rad))
    for i in range(5):
        bus.publish(topics.STEERING, msgs.SteeringAngle(i * 0.01, float(i)))
    assert bus.latest(topics.STEERING).steer_rad == 4.0
    assert [m.steer_rad for m in sub.drain()] == [2.0, 3.0, 4.0]
    assert sub.dropped == 2
    assert seen == [0.0, 1.0, 2.0, 3.0, 4.0]
    remove()
    bus.publish(topics.STEERING, msgs.SteeringAngle(0.05, 5.0))
    assert len(seen) == 5
    assert bus.fresh(topics.STEERING, now=0.06) is not None
    assert bus.fresh(topics.STEERING, now=10.0) is None


def test_topic_table_is_consistent():
    names = [t.name for t in topics.ALL]
    assert len(names) == len(set(names))
    assert all(t.rate_hz >= 0 for t in topics.ALL)
    assert topics.GT_STATE.ground_truth and not topics.POSE.ground_truth


# ---------------------------------------------------------------------------------- wall-clock phases
class Crit(Counter):
    critical = True


def stack_like(rt: Runtime, log: list) -> dict[str, Counter]:
    """The periods, orders and criticality of the sim stack's nodes."""
    return {
        "sim": rt.add(Counter("sim", 0.005, order=10, log=log)),
        "estimation": rt.add(Counter("estimation", 0.005, order=30, log=log)),
        "planning": rt.add(Counter("planning", 0.1, order=40, log=log)),
        "control": rt.add(Crit("control", 0.02, order=45, log=log)),
        "safety": rt.add(Crit("safety", 0.01, order=48, log=log)),
    }


def ticks(phase: float, period: float, horizon: float) -> np.ndarray:
    return phase + period * np.arange(round(horizon / period))


async def test_wall_phases_keep_the_critical_instants_free():
    rt = Runtime(WallClock())
    stack_like(rt, [])
    assert rt.wall_frame_s() == pytest.approx(0.01)
    ph = rt.wall_phases()
    assert ph["control"] == 0.0 and ph["safety"] == 0.0
    assert ph["sim"] == pytest.approx(runtime.WALL_GUARD_S) and ph["estimation"] == ph["sim"]
    # planning (10 frames) goes in a frame that ends where only the safety gate is due, not the control
    assert ph["planning"] == pytest.approx(runtime.WALL_GUARD_S)
    # over the hyperperiod no non-critical tick falls on (or within the guard after) a critical instant
    crit = np.concatenate([ticks(0.0, 0.02, 0.1), ticks(0.0, 0.01, 0.1)])
    for name in ("sim", "estimation", "planning"):
        t = ticks(ph[name], rt.node(name).period_s, 0.1)
        gap = np.min(np.abs(t[:, None] - crit[None, :]), axis=1)
        assert gap.min() >= runtime.WALL_GUARD_S - 1e-12, name
    # the telemetry (50 ms, 5 frames) gets a frame the planner leaves free
    tel = rt.quiet_phase(0.05)
    frame = round((tel - runtime.WALL_GUARD_S) / 0.01)
    assert tel == pytest.approx(frame * 0.01 + runtime.WALL_GUARD_S) and frame in (1, 2, 3, 4)
    # a second 100 ms worker: neither the planner's nor the telemetry's frames, and it ends before a
    # safety-only instant
    other = round((rt.quiet_phase(0.1) - runtime.WALL_GUARD_S) / 0.01)
    assert other not in (0, frame, frame + 5) and (other + 1) % 2 == 1


async def test_wall_phases_explicit_and_without_critical_nodes():
    rt = Runtime(WallClock())
    a = rt.add(Counter("a", 0.01))
    b = rt.add(Counter("b", 0.02))
    b.phase_s = 0.025  # taken modulo the period
    assert rt.wall_phases() == {"a": 0.0, "b": pytest.approx(0.005)}
    assert rt.quiet_phase(0.05) == 0.0
    with pytest.raises(ValueError):
        rt.quiet_phase(0.0)
    assert a.phase_s is None
    # lockstep ignores phases and criticality: the same order and times as ever
    log: list = []
    lock = Runtime(SimClock())
    nodes = stack_like(lock, log)
    nodes["sim"].phase_s = 0.003
    await lock.start()
    lock.run_until(0.02)
    await lock.stop()
    at_zero = [n for n, t in log if isinstance(t, float) and t == 0.0]
    assert at_zero == ["sim", "estimation", "planning", "control", "safety"]
    assert nodes["sim"].steps[:3] == pytest.approx([0.0, 0.005, 0.01])


async def test_wall_nodes_due_together_step_in_order():
    log: list = []
    rt = Runtime(WallClock())
    nodes = stack_like(rt, log)
    await rt.start()
    assert runtime.WALL_SCHEDULER_TASK in rt.tasks and "node:control" in rt.tasks
    await asyncio.sleep(0.25)
    await rt.stop()
    assert rt.tasks == {}
    steps = [n for n, _ in log if n != "stop"]
    assert len(nodes["control"].steps) >= 3 and len(nodes["sim"].steps) >= 10
    for i, name in enumerate(steps[:-1]):
        # control and safety share every control instant: control first, nothing in between
        if name == "control":
            assert steps[i + 1] == "safety", steps[i - 2 : i + 3]
        # sim and estimation share theirs, sim first
        if name == "sim":
            assert steps[i + 1] == "estimation", steps[i - 2 : i + 3]


class Blocker(Node):
    """Steps every 10 ms; its 3rd step blocks the loop for ``block_s`` (a stall of the process)."""

    name = "blocker"
    period_s = 0.01

    def __init__(self, block_s: float, log: list | None = None) -> None:
        super().__init__()
        self.block_s = block_s
        self.steps = 0
        self.block_end: float | None = None
        self.log = log if log is not None else []

    def step(self, now: float) -> None:
        self.steps += 1
        if self.steps == 3:
            time.sleep(self.block_s)
            self.block_end = self.rt.now()
            self.log.append(("block_end", self.block_end))


async def test_wall_missed_ticks_step_once_not_in_a_burst():
    rt = Runtime(WallClock())
    blocker = rt.add(Blocker(0.06))
    fast = rt.add(Counter("fast", 0.005))
    await rt.start()
    await asyncio.sleep(0.15)
    await rt.stop()
    assert blocker.block_end is not None
    after = np.array(fast.steps) - blocker.block_end
    # about 12 ticks were missed during the 60 ms block: one late step, then the grid again
    assert np.count_nonzero((after >= 0.0) & (after < 0.002)) <= 2
    assert np.count_nonzero(after >= 0.0) >= 5


async def test_wall_after_a_stall_the_critical_node_steps_first():
    log: list = []
    rt = Runtime(WallClock())
    blocker = rt.add(Blocker(0.03, log=log))
    blocker.period_s, blocker.phase_s = 0.02, 0.002
    rt.add(Counter("sim", 0.005, order=10, log=log))
    rt.add(Crit("control", 0.02, order=45, log=log))
    await rt.start()
    await asyncio.sleep(0.12)
    await rt.stop()
    assert rt.phases == {"blocker": pytest.approx(0.002), "sim": pytest.approx(0.001), "control": 0.0}
    i = next(k for k, (name, _) in enumerate(log) if name == "block_end")
    # the stall (from 2 ms after a control instant, 30 ms) missed sim ticks due before the next control
    # instant and that instant itself: control steps first, then sim
    assert [name for name, _ in log[i + 1 : i + 3]] == ["control", "sim"]

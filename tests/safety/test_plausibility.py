"""Steering actuator plausibility against the simulator's steering rack (dead time + rate limit)."""

from __future__ import annotations

import math

import numpy as np

from autonomy.config import load_settings
from autonomy.safety.params import PlausibilityParams
from autonomy.safety.plausibility import FrozenSignal, SteeringMonitor
from autonomy.sim.dynamics import VehicleSim

DT = 0.005


def _drive(
    cmd_of_t, seconds: float, stuck_at: float | None = None, rate_scale: float = 1.0, noise: float = 0.002
):
    """Drive the simulated rack with ``cmd_of_t``; return the first time the monitor reports a fault."""
    vp = load_settings().vehicle
    if rate_scale != 1.0:
        vp = vp.model_copy(update={"max_steer_rate_radps": vp.max_steer_rate_radps * rate_scale})
    car = VehicleSim(vp, 0.0, 0.0, 0.0)
    mon = SteeringMonitor(PlausibilityParams())
    rng = np.random.default_rng(0)
    stuck: float | None = None
    for k in range(int(seconds / DT)):
        t = k * DT
        cmd = cmd_of_t(t)
        mon.command(t, cmd)
        if stuck_at is not None and t >= stuck_at and stuck is None:
            stuck = car.steer_rad
        car.step(DT, cmd if stuck is None else stuck, 50.0, 0.0, False)
        if mon.step(t + DT, car.steer_rad + noise * rng.standard_normal()):
            return t + DT
    return None


def test_a_healthy_rack_never_trips_it() -> None:
    # slalom at the full angle and faster than the rack can follow, plus steps: the model follows the rack
    assert _drive(lambda t: 0.4 * math.copysign(1.0, math.sin(2.0 * math.pi * 0.8 * t)), 20.0) is None
    assert _drive(lambda t: 0.35 * math.sin(2.0 * math.pi * 1.5 * t), 20.0) is None
    assert _drive(lambda t: 0.0 if t < 1.0 else -0.4, 5.0) is None


def test_a_stuck_rack_is_a_fault_within_the_persistence_time() -> None:
    p = PlausibilityParams()
    # stuck at the centre, then the controller asks for a turn at t = 3 s
    fault_t = _drive(lambda t: 0.0 if t < 3.0 else 0.3, 6.0, stuck_at=1.0)
    assert fault_t is not None
    # the error passes the tolerance once the model has moved tolerance/rate past the dead time
    crosses = 3.0 + p.dead_time_s + p.tolerance_rad / p.rate_radps
    assert crosses + p.fault_s - 0.02 <= fault_t <= crosses + p.fault_s + 0.03


def test_a_weak_rack_that_cannot_keep_up_is_a_fault() -> None:
    assert (
        _drive(lambda t: 0.4 * math.copysign(1.0, math.sin(2.0 * math.pi * 0.5 * t)), 10.0, rate_scale=0.3)
        is not None
    )


def test_no_measurement_gives_no_new_verdict_and_reset_forgets() -> None:
    mon = SteeringMonitor(PlausibilityParams(fault_s=0.1))
    mon.command(0.0, 0.3)
    assert not mon.step(0.0, 0.0)
    assert not mon.step(0.2, 0.0)  # the model reached 0.3 rad, the rack reads 0: the error counts from 0.2 s
    assert not mon.step(0.25, None)
    assert mon.step(0.35, 0.0)
    mon.reset()
    assert not mon.step(0.4, 0.0)
    assert mon.error_rad == 0.0


def test_frozen_signal_needs_identical_samples_for_the_whole_time() -> None:
    f = FrozenSignal(0.1)
    rng = np.random.default_rng(1)
    for k in range(100):  # a live sensor: noise on every sample
        assert not f.update(0.005 * k, tuple(rng.standard_normal(6)))
    frozen = tuple(rng.standard_normal(6))
    verdicts = [f.update(0.5 + 0.005 * k, frozen) for k in range(40)]
    assert not any(verdicts[:20]) and all(verdicts[21:])
    assert f.update(0.5 + 0.005 * 40, frozen)  # the same message seen twice changes nothing
    assert not f.update(0.8, tuple(rng.standard_normal(6)))  # thawed


def test_wheels_at_rest_are_exempt() -> None:
    f = FrozenSignal(0.1)
    assert not any(f.update(0.01 * k, (0.0, 0.0, 0.0, 0.0), exempt=True) for k in range(100))

"""Cost of the vehicle dynamics: microseconds per ``VehicleSim.step`` and the implied real-time factor.

Run: ``python3 bench/bench_dynamics.py [--seconds 60]``. The manoeuvre mixes every regime of the model:
start-up (kinematic, blend), full-power acceleration, slalom at speed (dynamic, near the grip limit),
braking to standstill and standing still. Each integrator runs the same manoeuvre; the best of a few
repeats is reported, also with a ``state()`` snapshot (wheel rpm included) taken every step as the world does.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from autonomy.sim.dynamics import INTEGRATORS, VehicleSim  # noqa: E402
from autonomy.vehicle.params import VehicleParams  # noqa: E402

DT = 0.005


def commands(t: float, vx: float) -> tuple[float, float, float, bool]:
    """Steer, torque, brake, EBS of a 20 s cycle: accelerate, slalom at 15 m/s, brake, stand."""
    c = t % 20.0
    if c < 3.0:
        return 0.0, 1365.0, 0.0, False
    if c < 14.0:
        torque = max(0.0, 300.0 * (15.0 - vx))
        return 0.25 * math.sin(1.2 * c), torque, 0.0, False
    if c < 17.0:
        return 0.0, 0.0, 0.8, False
    return 0.0, 0.0, 1.0, False


def bench(integrator: str, seconds: float, snapshot: bool, repeats: int, shares: bool = False) -> float:
    """Best wall time per step [µs] over ``repeats`` runs of ``seconds`` of sim time (``shares``: with the
    controller's axle split, a rear torque share of 0.7 and a front brake share of 0.75, as inputs)."""
    vp = VehicleParams()
    n = round(seconds / DT)
    best = math.inf
    for _ in range(repeats):
        sim = VehicleSim(vp, 0.0, 0.0, 0.0, integrator=integrator)
        cmds = []
        t = 0.0
        # commands depend on the state; precompute them on a first pass so the timed loop holds only the sim
        for _ in range(n):
            cmds.append(commands(t, sim.vx))
            sim.step(DT, *cmds[-1])
            t += DT
        sim.reset()
        step = sim.step
        state = sim.state
        t0 = time.perf_counter()
        if shares:
            for c in cmds:
                step(DT, c[0], c[1], c[2], c[3], 0.7, 0.75)
        elif snapshot:
            for c in cmds:
                step(DT, c[0], c[1], c[2], c[3])
                state()
        else:
            for c in cmds:
                step(DT, c[0], c[1], c[2], c[3])
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(
        f"vehicle dynamics, dt = {DT * 1e3:.1f} ms ({1 / DT:.0f} Hz), {args.seconds:.0f} s simulated per run"
    )
    print(
        f"{'integrator':<10} {'step [us]':>10} {'RTF':>8} {'step+state() [us]':>18} {'RTF':>8}"
        f" {'step, axle shares [us]':>23} {'RTF':>8}"
    )
    for name in INTEGRATORS:
        us = bench(name, args.seconds, False, args.repeats)
        us_s = bench(name, args.seconds, True, args.repeats)
        us_a = bench(name, args.seconds, False, args.repeats, shares=True)
        print(
            f"{name:<10} {us:>10.1f} {DT * 1e6 / us:>7.0f}x {us_s:>18.1f} {DT * 1e6 / us_s:>7.0f}x"
            f" {us_a:>23.1f} {DT * 1e6 / us_a:>7.0f}x"
        )


if __name__ == "__main__":
    main()

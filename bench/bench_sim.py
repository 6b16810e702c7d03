"""Real-time factor of the simulator (sim seconds per wall second), single process.

Prints, on a real track (default pacsim/FSG21):
  * the world alone (dynamics at 200 Hz, VCU, judge) with ideal perception and with full sensor simulation
    (ray-cast LiDAR at 10 Hz, rendered camera at 20 Hz), the car driven along the centreline;
  * the whole closed loop (`fsd sim` autocross) with ideal perception and with full perception.

    python3 bench/bench_sim.py [--track pacsim/FSG21.yaml] [--seconds 20] [--repeat 3] [--no-closed-loop]
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import math
import statistics
import time

from autonomy.cli import resolve_track
from autonomy.config import load_settings
from autonomy.msgs import Mission
from autonomy.runtime import Runtime
from autonomy.sim.track import load_track
from autonomy.sim.world import SimWorld, WorldOptions
from autonomy.stack import SimOptions, run_sim
from autonomy.vehicle.io import ActuatorRequest


class _Follower:
    """A VehicleIO that drives the centreline with ground truth (only to load the world realistically).

    The nearest centreline point is tracked in a window around the last one, so the follower itself costs
    little next to the world it loads.
    """

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self._i = 0
        cl = world.track.centerline
        self._cx, self._cy = cl[:, 0].tolist(), cl[:, 1].tolist()

    def publish_vehicle(self, now, inputs, wheels, steering) -> None:  # noqa: ANN001
        pass

    def actuators(self, now: float) -> ActuatorRequest:
        car, cx, cy = self.world.car, self._cx, self._cy
        n = len(cx)
        x, y = car.x, car.y
        best, bi = math.inf, self._i
        for k in range(-3, 12):
            j = (self._i + k) % n
            d = (cx[j] - x) ** 2 + (cy[j] - y) ** 2
            if d < best:
                best, bi = d, j
        self._i = bi
        tx, ty = cx[(bi + 12) % n], cy[(bi + 12) % n]
        ang = math.atan2(ty - y, tx - x) - car.yaw
        ang = math.atan2(math.sin(ang), math.cos(ang))
        torque = 300.0 if car.speed < 8.0 else 0.0
        return ActuatorRequest(now, 1.2 * ang, torque, 0.0, False, None)

    def close(self) -> None:
        pass


def world_rtf(settings, track, perception: str, seconds: float) -> float:
    """Sim seconds per wall second of the world alone, the car following the centreline."""

    async def run() -> float:
        rt = Runtime()
        world = SimWorld(track, settings, Mission.AUTOCROSS, 1, options=WorldOptions(perception=perception))
        world.io = _Follower(world)
        rt.add(world)
        await rt.start()
        gc.freeze()  # as run_sim does
        t0 = time.perf_counter()
        rt.run_until(seconds)
        wall = time.perf_counter() - t0
        gc.unfreeze()
        await rt.stop()
        return seconds / wall

    return asyncio.run(run())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--track", default="pacsim/FSG21.yaml")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=3, help="world measurements per mode (median printed)")
    ap.add_argument("--no-closed-loop", action="store_true")
    args = ap.parse_args()
    settings = load_settings()
    track = load_track(resolve_track(args.track))
    print(f"track {track.name}, {args.seconds:.0f} sim s per world measurement")
    for perception in ("ideal", "full"):
        runs = sorted(world_rtf(settings, track, perception, args.seconds) for _ in range(args.repeat))
        print(
            f"world, {'ideal perception' if perception == 'ideal' else 'full sensor sim'}: "
            f"{statistics.median(runs):7.1f}x real time (median of {args.repeat}; min {runs[0]:.1f}, "
            f"max {runs[-1]:.1f}; target {'50' if perception == 'ideal' else '5'}x)"
        )
    if args.no_closed_loop:
        return
    for perception in ("ideal", "full"):
        s = run_sim(settings, track, Mission.AUTOCROSS, SimOptions(perception=perception))
        print(
            f"closed loop autocross, {perception:5s}: {s['realtime_factor']:7.1f}x real time "
            f"({s['sim_time_s']:.1f} sim s in {s['wall_time_s']:.1f} s, status {s['status']})"
        )


if __name__ == "__main__":
    main()

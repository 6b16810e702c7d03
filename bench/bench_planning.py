"""Planning benchmarks: local planner call time on full maps, colour-free planner time, raceline and QSS limit.

Run: ``python3 bench/bench_planning.py [--tracks DIR] [--repeat N]``. Prints one line per measurement: wall-clock
and process CPU time (the planner is single-threaded numpy / plain Python; on a shared machine the CPU time is
the fairer number). Target: ``plan_path`` median <= 2 ms on a full FSG map of 250 cones. The layouts with
hairpins tighter than the car can steer show the cost of the curvature-limited line where it is used.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np

from autonomy.planning import plan_path, qss_lap_time
from autonomy.planning.geometry import headings
from autonomy.planning.params import PlanningParams, RacelineParams
from autonomy.planning.raceline import min_curvature_raceline
from autonomy.vehicle.params import VehicleParams

DEFAULT_TRACKS = Path(__file__).resolve().parents[2] / "shared" / "tracks"


def percentiles(samples: list[tuple[float, float]]) -> str:
    wall = np.asarray([w for w, _ in samples]) * 1e3
    cpu = np.asarray([c for _, c in samples]) * 1e3
    return (
        f"wall median {np.median(wall):6.3f} ms p90 {np.percentile(wall, 90):6.3f} ms | "
        f"cpu median {np.median(cpu):6.3f} ms p90 {np.percentile(cpu, 90):6.3f} ms (n={len(wall)})"
    )


def time_plans(
    track, colors: np.ndarray, params: PlanningParams, repeat: int, cut_turns: bool = False
) -> tuple[list[tuple[float, float]], int]:
    """plan_path on the whole map from poses every ~2 m along the centreline: (wall, cpu) seconds per call."""
    c = track.centerline
    h = headings(c, closed=track.kind == "closed")
    samples, valid = [], 0
    for _ in range(repeat):
        for i in range(0, len(c), 4):
            t0, c0 = time.perf_counter(), time.process_time()
            res = plan_path(track.cones_xy, colors, c[i], h[i], params, cut_turns=cut_turns)
            samples.append((time.perf_counter() - t0, time.process_time() - c0))
            valid += res.valid
    return samples, valid


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--tracks", default=str(DEFAULT_TRACKS))
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    from autonomy.sim.track import load_track

    tracks = Path(args.tracks)
    params = PlanningParams()
    vp = VehicleParams()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# machine: {os.cpu_count()} cores, load average {load:.2f} (timings grow with other load)")
    print("# plan_path on the full map (the planner crops it to the car's surroundings)")
    for name in ("pacsim/FSO20.yaml", "pacsim/FSG21.yaml", "pacsim/FSE23.yaml"):
        tr = load_track(tracks / name)
        plan_path(tr.cones_xy, tr.colors, tr.centerline[0], 0.0, params)  # warm-up
        samples, valid = time_plans(tr, tr.colors, params, args.repeat)
        print(
            f"plan_path colour   {name:28s} {len(tr.cones_xy):4d} cones  {percentiles(samples)}  "
            f"valid {valid / len(samples):.0%}"
        )
        unknown = np.zeros(len(tr.cones_xy), np.int8)
        samples, valid = time_plans(tr, unknown, params, 1)
        print(
            f"plan_path no colour {name:27s} {len(tr.cones_xy):4d} cones  {percentiles(samples)}  "
            f"valid {valid / len(samples):.0%}"
        )
    print("# plan_path on layouts with hairpins tighter than the car steers (the curvature-limited line)")
    for name in ("fssim/thin.yaml", "eufs_sim/Hairpin_02_03_2023.csv", "pacsim/FSS19.yaml"):
        tr = load_track(tracks / name)
        samples, valid = time_plans(tr, tr.colors, params, args.repeat)
        print(
            f"plan_path colour   {name:28s} {len(tr.cones_xy):4d} cones  {percentiles(samples)}  "
            f"valid {valid / len(samples):.0%}"
        )
    print("# plan_path with cut_turns (autocross: every lane with room gets the turn-cutting line)")
    for name in ("pacsim/FSO20.yaml", "pacsim/FSG21.yaml", "fssim/thin.yaml"):
        tr = load_track(tracks / name)
        samples, valid = time_plans(tr, tr.colors, params, args.repeat, cut_turns=True)
        print(
            f"plan_path cut turns {name:27s} {len(tr.cones_xy):4d} cones  {percentiles(samples)}  "
            f"valid {valid / len(samples):.0%}"
        )
    print("# minimum-curvature raceline and QSS limit lap time (full grip), closed layouts")
    rp = RacelineParams()
    for path in sorted(tracks.glob("*/*")):
        if path.suffix not in (".yaml", ".csv"):
            continue
        try:
            tr = load_track(path)
        except Exception as exc:  # a file the loader rejects is reported, not fatal
            print(f"skip {path.name}: {exc}")
            continue
        if tr.kind != "closed":
            continue
        t0 = time.perf_counter()
        line = min_curvature_raceline(tr.left, tr.right, vp, rp)
        t_line = time.perf_counter() - t0
        t0 = time.perf_counter()
        lap = qss_lap_time(tr, vp)
        t_qss = time.perf_counter() - t0
        print(
            f"raceline {tr.name:26s} length {line.length_m:6.1f} m  build {t_line * 1e3:6.0f} ms   "
            f"QSS limit lap {lap:6.2f} s  (computed in {t_qss * 1e3:5.0f} ms)"
        )
    print("# summary")
    tr = load_track(tracks / "pacsim/FSO20.yaml")
    samples, _ = time_plans(tr, tr.colors, params, args.repeat)
    wall = statistics.median(w for w, _ in samples) * 1e3
    cpu = statistics.median(c for _, c in samples) * 1e3
    verdict = "met" if min(wall, cpu) <= 2.0 else "missed"
    print(
        f"plan_path median on {len(tr.cones_xy)} cones: wall {wall:.3f} ms, cpu {cpu:.3f} ms (target <= 2 ms: {verdict})"
    )
    samples, _ = time_plans(tr, tr.colors, params, args.repeat, cut_turns=True)
    wall = statistics.median(w for w, _ in samples) * 1e3
    cpu = statistics.median(c for _, c in samples) * 1e3
    verdict = "met" if min(wall, cpu) <= 2.0 else "missed"
    print(
        f"plan_path median on {len(tr.cones_xy)} cones with cut_turns: wall {wall:.3f} ms, cpu {cpu:.3f} ms "
        f"(target <= 2 ms: {verdict})"
    )


if __name__ == "__main__":
    main()

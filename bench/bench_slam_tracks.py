"""Estimation with full perception on every closed real track: trackdrive, 10 laps, against ground truth.

For each closed layout (``--tracks``, default every track in ``../shared/tracks``; open layouts are skipped)
``fsd sim --mission trackdrive --perception full`` is run (simulated LiDAR and camera, Patchwork++ and the
CNN, the EKF and GraphSLAM: nothing is taken from ground truth) and one line printed per track with:

* laps driven, pose RMSE of the SLAM pose over the whole run (target <= 0.20 m over 10 laps);
* the odometry-only drift (EKF dead reckoning, no SLAM) at the end of the first lap, beside it;
* map RMSE of the final map (frozen at loop closure after the first lap; target <= 0.15 m), the number
  of mapped cones, duplicated cones (target 0) and missing cones (target 0: every cone mapped);
* cones hit, the run's real-time factor.

Then a verdict per target over all tracks. The runs are lockstep (seed ``--seed``), so every number but
the real-time factor is independent of the machine's load. A full run takes long (each track about
3-8 minutes of one core): ``--jobs 2`` uses both cores.

Run: ``python3 bench/bench_slam_tracks.py [--laps 10] [--jobs 1] [--seed 0] [--tracks FILE_OR_DIR ...]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from autonomy.cli import default_tracks_dir  # noqa: E402
from autonomy.config import load_settings  # noqa: E402
from autonomy.eval.backends import LocalBackend  # noqa: E402
from autonomy.eval.runner import evaluate, plan_runs, resolve_tracks, sweep_points, validate_sweep  # noqa: E402
from autonomy.msgs import Mission  # noqa: E402

POSE_RMSE_TARGET_M = 0.20
MAP_RMSE_TARGET_M = 0.15


def _f(x: Any, nd: int = 3) -> str:
    return f"{x:.{nd}f}" if isinstance(x, int | float) else "-"


def line(row: dict[str, Any]) -> str:
    if not row.get("ok"):
        return f"{row['track_id']:<40} {row.get('status')}: {row.get('error', '')[:80]}"
    return (
        f"{row['track_id']:<40} laps {row.get('laps', 0):2d}  pose RMSE {_f(row.get('pose_rmse_m'))} m  "
        f"odom drift lap 1 {_f(row.get('odom_drift_lap_m'), 2)} m  map RMSE {_f(row.get('map_rmse_m'))} m  "
        f"map {row.get('map_cones')} cones, {row.get('map_duplicates')} dup, {row.get('map_missing')} missing  "
        f"cones hit {row.get('cones_hit')}  {row.get('status')}  RTF {_f(row.get('realtime_factor'), 2)}x"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tracks", nargs="+", default=[str(default_tracks_dir())], help="track files or folders")
    ap.add_argument("--laps", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=3600.0, help="wall-clock limit of one run [s]")
    args = ap.parse_args()

    settings = load_settings()
    variants = validate_sweep(settings, sweep_points({}))
    tracks = [t for t in resolve_tracks(args.tracks) if t.track.kind == "closed"]
    specs = plan_runs(tracks, [Mission.TRACKDRIVE], [args.seed], "full", variants, laps=args.laps)
    print(f"trackdrive, {args.laps} laps, full perception, seed {args.seed}, {len(specs)} closed tracks")
    with tempfile.TemporaryDirectory() as tmp:
        rows = evaluate(
            specs,
            variants,
            tracks,
            tmp,
            LocalBackend(args.jobs),
            timeout_s=args.timeout,
            on_result=lambda r: print(line(r), flush=True),
        )
    ok = [r for r in rows if r.get("ok")]
    full = [r for r in ok if r.get("laps", 0) >= args.laps]

    def worst(key: str) -> float | None:
        vals = [r[key] for r in ok if isinstance(r.get(key), int | float)]
        return max(vals) if vals else None

    pose, mapr = worst("pose_rmse_m"), worst("map_rmse_m")
    print(f"runs with all {args.laps} laps: {len(full)} of {len(rows)}")
    print(f"worst pose RMSE {_f(pose)} m (target <= {POSE_RMSE_TARGET_M})")
    print(f"worst map RMSE {_f(mapr)} m (target <= {MAP_RMSE_TARGET_M})")
    print(f"duplicated cones {sum(int(r.get('map_duplicates') or 0) for r in ok)} (target 0)")
    print(f"missing cones {sum(int(r.get('map_missing') or 0) for r in ok)} (target 0)")
    print(f"worst odometry-only drift at the end of lap 1 {_f(worst('odom_drift_lap_m'), 2)} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())

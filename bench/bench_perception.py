"""Perception benchmark: LiDAR and camera cost, and quality on simulated drives over the real tracks.

Run: ``python3 bench/bench_perception.py [--step 1.0] [--tracks FILE...] [--appearance default|random]
[--ground plane|patchworkpp]``.

For each real track (every file under ../shared/tracks unless ``--tracks``), the car pose follows the
centreline, one sample every ``--step`` metres: a LiDAR scan (the default sensor, ~50 k points) and a camera
frame (960 x 600) are simulated, the LiDAR pipeline, the camera detector and the fusion run, and the outputs
are matched to the true cones (Hungarian, 0.5 m gate). Printed per track and overall:

* LiDAR recall of the cones within 20 m in the sensor's field of view that the scan has at least 3 returns
  on (``hidden``: cones fully behind others, not counted), precision of the cones reported within 20 m,
  median position error of the matched cones;
* colour accuracy of the fused cones within 15 m that lie in the camera image (UNKNOWN counts as wrong),
  and (``col_vis``) of those at least half visible in the image (not hidden behind nearer cones);
* camera box recall (true boxes >= 8 px tall within 15 m found with IoU >= 0.3 and the right class).

Then the cost per scan / frame (mean, p50, p99 [ms]) of the LiDAR pipeline (plane ground and Patchwork++
for comparison), the camera detector and the fusion, against the targets (LiDAR <= 15 ms, p99 <= 25 ms;
camera <= 30 ms). Timings depend on what else runs on the machine: the load average is printed with them.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
from scipy.optimize import linear_sum_assignment  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from autonomy.perception.camera import ConeDetector  # noqa: E402
from autonomy.perception.fusion import box_iou, fuse, match_points  # noqa: E402
from autonomy.perception.lidar import LidarConeDetector  # noqa: E402
from autonomy.perception.params import PerceptionParams  # noqa: E402
from autonomy.sim.camera import Appearance, CameraSim, PinholeCamera  # noqa: E402
from autonomy.sim.params import SensorsParams  # noqa: E402
from autonomy.sim.sensors import LidarSim, map_to_base, pose_matrix  # noqa: E402
from autonomy.sim.track import load_track  # noqa: E402

TRACKS_DIR = Path(__file__).resolve().parents[2] / "shared" / "tracks"
LIDAR_RANGE_M = 20.0
COLOR_RANGE_M = 15.0


def track_files() -> list[Path]:
    return sorted(p for p in TRACKS_DIR.rglob("*") if p.suffix in (".yaml", ".csv"))


def poses(centerline: np.ndarray, step_m: float) -> list[tuple[float, float, float]]:
    """Poses along the centreline every ``step_m`` metres, heading along it."""
    seg = np.linalg.norm(np.diff(centerline, axis=0), axis=1)
    s = np.concatenate(([0.0], np.cumsum(seg)))
    out = []
    for si in np.arange(0.0, s[-1] - 1e-6, step_m):
        i = min(int(np.searchsorted(s, si, side="right")) - 1, len(centerline) - 2)
        f = (si - s[i]) / max(seg[i], 1e-9)
        p = centerline[i] + f * (centerline[i + 1] - centerline[i])
        d = centerline[i + 1] - centerline[i]
        out.append((float(p[0]), float(p[1]), math.atan2(d[1], d[0])))
    return out


class Tally:
    def __init__(self) -> None:
        self.tp = self.fn = self.fp = 0
        self.err: list[float] = []
        self.col_ok = self.col_n = 0
        self.colv_ok = self.colv_n = 0
        self.box_hit = self.box_n = 0
        self.frames = 0
        self.occluded = 0

    def add(self, other: Tally) -> None:
        for k in (
            "tp",
            "fn",
            "fp",
            "col_ok",
            "col_n",
            "colv_ok",
            "colv_n",
            "box_hit",
            "box_n",
            "frames",
            "occluded",
        ):
            setattr(self, k, getattr(self, k) + getattr(other, k))
        self.err += other.err

    def row(self, name: str) -> str:
        rec = self.tp / max(self.tp + self.fn, 1)
        prec = self.tp / max(self.tp + self.fp, 1)
        med = float(np.median(self.err)) if self.err else float("nan")
        col = self.col_ok / max(self.col_n, 1)
        colv = self.colv_ok / max(self.colv_n, 1)
        box = self.box_hit / max(self.box_n, 1)
        return (
            f"{name:32s} {self.frames:6d} {rec:8.4f} {prec:9.4f} {med:9.4f} {col:8.4f} ({self.col_n:5d})"
            f" {colv:8.4f} ({self.colv_n:5d}) {box:8.4f} ({self.box_n:5d}) {self.occluded:6d}"
        )


def run_track(
    path: Path,
    args: argparse.Namespace,
    pp: PerceptionParams,
    sp: SensorsParams,
    detector: ConeDetector,
    times: dict[str, list[float]],
) -> Tally:
    track = load_track(path)
    lsim = LidarSim(sp.lidar, track.cones_xy, track.colors, seed=11)
    csim = CameraSim(sp.camera, track.cones_xy, track.colors, seed=11)
    lidar = LidarConeDetector(pp.lidar, sp.lidar)
    cam = PinholeCamera(sp.camera)
    rng = np.random.default_rng(5)
    appearance = Appearance.random(rng) if args.appearance == "random" else None
    tally = Tally()
    ox = sp.lidar.pose[0]
    half_fov = math.radians(sp.lidar.h_fov_deg) / 2 - 0.03
    for k, (x, y, yaw) in enumerate(poses(track.centerline, args.step)):
        if args.appearance == "random" and k % 40 == 39:
            appearance = Appearance.random(rng)
        pc = lsim.scan(x, y, yaw, 0.0)
        t0 = time.perf_counter()
        lc = lidar.detect(pc.points)
        times["lidar"].append(time.perf_counter() - t0)
        img, gt_boxes = csim.render(x, y, yaw, 0.0, appearance=appearance)
        t0 = time.perf_counter()
        boxes = detector.detect(img.data)
        times["camera"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        fused = fuse(lc, boxes, cam, pp.fusion)
        times["fusion"].append(time.perf_counter() - t0)
        tally.frames += 1
        gt = map_to_base(track.cones_xy, x, y, yaw)
        rel = gt - [ox, 0.0]
        in_view = (np.hypot(gt[:, 0], gt[:, 1]) <= LIDAR_RANGE_M) & (
            np.abs(np.arctan2(rel[:, 1], rel[:, 0])) < half_fov
        )
        in_view &= gt[:, 0] > pp.lidar.roi_x_min_m + 0.3
        vis = visible_cones(pc.points, sp.lidar.pose, gt)
        tally.occluded += int((in_view & ~vis).sum())
        in_view &= vis
        i, j = match_points(lc.xy, gt, 0.5)
        hit = np.zeros(len(gt), bool)
        hit[j] = True
        tally.tp += int((hit & in_view).sum())
        tally.fn += int((~hit & in_view).sum())
        matched = np.zeros(len(lc), bool)
        matched[i] = True
        tally.fp += int((~matched & (np.hypot(lc.xy[:, 0], lc.xy[:, 1]) <= LIDAR_RANGE_M)).sum())
        tally.err += [
            float(np.linalg.norm(lc.xy[a] - gt[b])) for a, b in zip(i, j, strict=True) if in_view[b]
        ]
        # colour of the fused LiDAR cones within 15 m that the camera sees
        nl = len(lc)
        fi, fj = match_points(fused.xy[:nl], gt, 0.5)
        near = np.hypot(gt[fj, 0], gt[fj, 1]) <= COLOR_RANGE_M
        seen = cam.project(np.column_stack((gt[fj], np.full(len(fj), 0.16))))[1]
        sel = near & seen
        right = fused.colors[fi] == track.colors[fj]
        tally.col_n += int(sel.sum())
        tally.col_ok += int((right & sel).sum())
        vis_of = {b.cone_index: b.visible for b in gt_boxes}
        clear = sel & np.array([vis_of.get(int(q), 0.0) >= 0.5 for q in fj], bool)
        tally.colv_n += int(clear.sum())
        tally.colv_ok += int((right & clear).sum())
        # camera boxes
        good = [b for b in gt_boxes if b.distance_m <= COLOR_RANGE_M and b.y2 - b.y1 >= 8 and b.visible > 0.5]
        tally.box_n += len(good)
        if good and len(boxes):
            g = np.array([[b.x1, b.y1, b.x2, b.y2] for b in good])
            iou = box_iou(g, boxes.boxes.astype(np.float64))
            a, b = linear_sum_assignment(-iou)
            ok = iou[a, b] >= 0.3
            cls_ok = boxes.colors[b] == np.array([int(good[q].cls) for q in a])
            tally.box_hit += int((ok & cls_ok).sum())
    return tally


def visible_cones(
    points: np.ndarray, pose: tuple[float, ...], gt_base: np.ndarray, min_returns: int = 3
) -> np.ndarray:
    """(N,) bool: the scan has at least ``min_returns`` returns on each true cone (not hidden behind others)."""
    T = pose_matrix(pose)
    pb = points[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    pb = pb[pb[:, 2] > 0.03]
    if len(gt_base) == 0 or len(pb) == 0:
        return np.zeros(len(gt_base), bool)
    d, k = cKDTree(gt_base).query(pb[:, :2], distance_upper_bound=0.2)
    counts = np.bincount(k[np.isfinite(d)], minlength=len(gt_base))
    return counts >= min_returns


def stats(name: str, ts: list[float], target: str) -> str:
    a = np.array(ts) * 1e3
    return f"{name:28s} mean {a.mean():6.2f}  p50 {np.median(a):6.2f}  p99 {np.percentile(a, 99):6.2f} ms   ({target})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=float, default=1.0, help="metres between samples along the centreline")
    ap.add_argument("--tracks", nargs="*", help="track files (default: every real track)")
    ap.add_argument("--appearance", choices=["default", "random"], default="default")
    ap.add_argument("--weights", help="detector weights (default: the shipped model)")
    ap.add_argument(
        "--ground",
        choices=["plane", "patchworkpp"],
        help="ground removal of the drives (default: as configured)",
    )
    args = ap.parse_args()
    pp, sp = PerceptionParams(), SensorsParams()
    default_ground = pp.lidar.ground_method
    if args.ground:
        pp = pp.model_copy(update={"lidar": pp.lidar.model_copy(update={"ground_method": args.ground})})
    print(f"LiDAR ground removal of the drives: {pp.lidar.ground_method}")
    detector = ConeDetector(pp.camera, args.weights)
    files = [Path(t) for t in args.tracks] if args.tracks else track_files()
    times: dict[str, list[float]] = {"lidar": [], "camera": [], "fusion": []}
    print(f"quality ({args.appearance} appearance, a sample every {args.step} m)")
    print(
        f"{'track':32s} {'frames':>6s} {'recall':>8s} {'precision':>9s} {'med_err_m':>9s} {'colour':>8s} {'(n)':>7s}"
        f" {'col_vis':>8s} {'(n)':>7s} {'box_rec':>8s} {'(n)':>7s} {'hidden':>6s}"
    )
    total = Tally()
    for f in files:
        t = run_track(f, args, pp, sp, detector, times)
        total.add(t)
        print(t.row(f"{f.parent.name}/{f.stem}"), flush=True)
    print(total.row("OVERALL"))
    print(
        "targets: recall >= 0.95, precision >= 0.98 (LiDAR, 20 m), median error <= 0.10 m, colour >= 0.97 (15 m)"
    )
    # cost, the plane ground against Patchwork++ on the same scans
    track = load_track(files[0])
    lsim = LidarSim(sp.lidar, track.cones_xy, track.colors, seed=2)
    scans = [lsim.scan(x, y, yaw, 0.0).points for x, y, yaw in poses(track.centerline, 2.0)[:60]]
    pw = LidarConeDetector(pp.lidar.model_copy(update={"ground_method": "patchworkpp"}), sp.lidar)
    plane = LidarConeDetector(pp.lidar.model_copy(update={"ground_method": "plane"}), sp.lidar)
    t_plane, t_pw, g_plane, g_pw = [], [], [], []
    for s in scans:
        t0 = time.perf_counter()
        r = plane.detect(s)
        t_plane.append(time.perf_counter() - t0)
        g_plane.append(r.ground_ms / 1e3)
        t0 = time.perf_counter()
        r = pw.detect(s)
        t_pw.append(time.perf_counter() - t0)
        g_pw.append(r.ground_ms / 1e3)
    print(
        f"\ncost (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores, "
        f"{np.mean([len(s) for s in scans]):.0f} points per scan)"
    )
    print(stats("lidar (drives above)", times["lidar"], "target mean <= 15, p99 <= 25"))
    role = {m: "default" if m == default_ground else "selectable" for m in ("plane", "patchworkpp")}
    print(stats("lidar, plane ground", t_plane, role["plane"]))
    print(stats("  of which ground", g_plane, ""))
    print(stats("lidar, Patchwork++ ground", t_pw, role["patchworkpp"]))
    print(stats("  of which ground", g_pw, ""))
    print(stats("camera detector 960x600", times["camera"], "target <= 30"))
    print(stats("fusion", times["fusion"], ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())

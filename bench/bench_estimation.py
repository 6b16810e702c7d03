"""Benchmark of the estimation stage: EKF and SLAM timings, accuracy over simulated drives on real tracks.

Prints (each against its target):

* EKF: time per message and per 200 Hz node step (every message of the step), hand-written update vs
  filterpy's ``ExtendedKalmanFilter`` on the same wheel update;
* SLAM: time per cone frame while mapping and while localising, on a layout with at least 300 cones;
* accuracy over a trackdrive of ``--laps`` laps at 8 m/s: map pose RMSE, map RMSE after the first lap (the
  frozen map), duplicates, false and missing cones, colour accuracy, odometry-only drift over one lap, laps
  counted;
* near the grip limit, on the simulator's own dynamics and sensor models (``autonomy.sim``): a full-torque
  launch (spinning front wheels) and a steering sine at 12 m/s up to 13 m/s^2: lateral-velocity error of the
  EKF with tyre slip against that of the kinematic bicycle, the worst speed error, the dead-reckoning error,
  and the cost of one steering update (the tyre model inverted twice).

Timings are wall clock (``perf_counter``) and CPU time of the thread (``thread_time``); on a shared machine
the CPU time is the steadier number. Run: ``python3 bench/bench_estimation.py [--laps 10] [--track FSG21]``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from autonomy.estimation.ekf import OdometryEkf  # noqa: E402
from autonomy.estimation.node import Estimator  # noqa: E402
from autonomy.estimation.params import EstimationParams  # noqa: E402
from autonomy.estimation.simdrive import (  # noqa: E402
    DriveSpec,
    SimTrack,
    load_pacsim_track,
    map_metrics,
    simulate_drive,
)
from autonomy.msgs import ConeDetections, SteeringAngle  # noqa: E402
from autonomy.sim.params import SensorsParams  # noqa: E402
from autonomy.vehicle.params import VehicleParams  # noqa: E402

TRACKS = ROOT.parent / "shared" / "tracks"


def pct(v: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(v), q)) if v else float("nan")


def line(name: str, value: str, target: str = "", ok: bool | None = None) -> None:
    mark = "" if ok is None else ("  ok" if ok else "  MISSED")
    print(f"  {name:<44} {value:<28} {target}{mark}")


def densify(track: SimTrack, n_min: int) -> SimTrack:
    """Add cones halfway between neighbours of the same boundary until there are at least ``n_min``."""
    path = track.path_xy
    d = np.linalg.norm(track.cones_xy[:, None, :] - path[None, :, :], axis=2)
    idx = d.argmin(axis=1)
    t = np.roll(path, -1, axis=0)[idx] - path[idx]
    rel = track.cones_xy - path[idx]
    side = np.sign(t[:, 0] * rel[:, 1] - t[:, 1] * rel[:, 0])
    extra: list[np.ndarray] = []
    colors: list[int] = []
    need = n_min - len(track.cones_xy)
    for sgn in (-1.0, 1.0):
        sel = np.nonzero(side == sgn)[0]
        sel = sel[np.argsort(idx[sel])]
        for a, b in zip(sel[::2], np.roll(sel, -1)[::2], strict=True):
            if len(extra) >= need:
                break
            if np.linalg.norm(track.cones_xy[a] - track.cones_xy[b]) > 2.0:
                extra.append(0.5 * (track.cones_xy[a] + track.cones_xy[b]))
                colors.append(int(track.colors[a]))
    xy = np.vstack([track.cones_xy, np.array(extra).reshape(-1, 2)])
    col = np.r_[track.colors, np.array(colors, np.int8)]
    return SimTrack(xy, col, track.path_xy, track.start_xy, track.start_yaw, track.closed)


def run(drive: Any, params: EstimationParams, sample_s: float = 0.02) -> dict[str, Any]:
    """Drive the Estimator as the node does (200 Hz steps), timing every step and SLAM frame."""
    vehicle, sensors = VehicleParams(), SensorsParams()
    est = Estimator(params, vehicle, sensors, drive.initial_pose)
    slam = est.slam
    slam_update = slam.update
    slam_t: dict[str, list[tuple[float, float]]] = {"mapping": [], "localisation": []}

    def timed_update(det: ConeDetections, pose: Any) -> bool:
        mode = slam.mode
        w0, c0 = time.perf_counter(), time.thread_time()
        ok = slam_update(det, pose)
        slam_t[mode].append((time.perf_counter() - w0, time.thread_time() - c0))
        return ok

    slam.update = timed_update  # type: ignore[method-assign, assignment]
    msgs = drive.messages
    step = 0.005
    n_steps = int(drive.truth.t[-1] / step)
    every = int(round(sample_s / step))
    steps_wall: list[float] = []
    steps_cpu: list[float] = []
    rec_t, rec_pose, rec_odom, rec_laps = [], [], [], []
    map_first = None
    i = 0
    for k in range(1, n_steps + 1):
        now = k * step
        while i < len(msgs) and msgs[i][0] <= now + 1e-12:
            est.add(msgs[i][1], now)
            i += 1
        n_frames = len(slam_t["mapping"]) + len(slam_t["localisation"])
        w0, c0 = time.perf_counter(), time.thread_time()
        est.advance(now)
        w, c = time.perf_counter() - w0, time.thread_time() - c0
        if len(slam_t["mapping"]) + len(slam_t["localisation"]) == n_frames:  # EKF-only steps
            steps_wall.append(w)
            steps_cpu.append(c)
        if map_first is None and slam.mode == "localisation":
            map_first = est.cone_map(now)
        if k % every == 0:
            ps, od = est.pose_state(now), est.odom_state(now)
            if ps is not None and od is not None:
                rec_t.append(now)
                rec_pose.append((ps.x, ps.y))
                rec_odom.append((od.x, od.y))
                rec_laps.append(est.laps)
    t = np.array(rec_t)
    truth = drive.truth.poses_at(t)[:, :2]
    return {
        "est": est,
        "t": t,
        "pose_err": np.hypot(*(np.array(rec_pose) - truth).T),
        "odom_err": np.hypot(*(np.array(rec_odom) - truth).T),
        "laps": rec_laps[-1] if rec_laps else 0,
        "map_first": map_first,
        "steps_wall": steps_wall,
        "steps_cpu": steps_cpu,
        "slam": slam_t,
    }


def bench_ekf_micro() -> None:
    """Hand-written wheel update against filterpy's ExtendedKalmanFilter.update on the same numbers."""
    from filterpy.kalman import ExtendedKalmanFilter

    ekf = OdometryEkf(EstimationParams().ekf, VehicleParams(), SensorsParams(), (0.0, 0.0, 0.0), t0=0.0)
    rng = np.random.default_rng(0)
    A = rng.normal(size=(9, 9))
    P0 = A @ A.T * 0.01 + np.eye(9) * 1e-3
    ekf.x[3] = 8.0
    h, H = ekf.wheel_model(ekf.x, 0.05)
    R = ekf.wheel_covariance(8.0, 1.0)
    z = h + 0.01
    n = 3000

    def ours() -> None:
        ekf.P = P0.copy()
        ekf._update(H, z - h, R, 1e9, joint=False)

    kf = ExtendedKalmanFilter(dim_x=9, dim_z=4)
    kf.x = ekf.x.reshape(-1, 1).copy()
    zz = z.reshape(-1, 1)
    hh = h.reshape(-1, 1)

    def theirs() -> None:
        kf.P = P0.copy()
        kf.update(zz, lambda _x: H, lambda _x: hh, R=R)

    for name, fn in (("hand-written 4-wheel update", ours), ("filterpy EKF.update (same)", theirs)):
        best = math.inf
        for _ in range(5):
            c0 = time.thread_time()
            for _ in range(n):
                fn()
            best = min(best, (time.thread_time() - c0) / n)
        line(name, f"{best * 1e6:.1f} us (CPU, best of 5)")


def bench_near_the_limit() -> None:
    """EKF on the simulator's car near the grip limit (see the module docstring)."""
    from autonomy.estimation.params import EkfParams
    from autonomy.estimation.simdrive import limit_drive

    vp, sp = VehicleParams(), SensorsParams()
    ekf = OdometryEkf(EkfParams(), vp, sp, (0.0, 0.0, 0.0), t0=0.0)
    vy_err: list[float] = []
    kin_err: list[float] = []
    vx_err: list[float] = []
    steer_cpu: list[float] = []
    max_ay = 0.0
    for t, car, messages in limit_drive(vp, sp):
        for msg in messages:
            c0 = time.thread_time()
            ekf.process(msg)
            if isinstance(msg, SteeringAngle):
                steer_cpu.append(time.thread_time() - c0)
        vx_err.append(abs(float(ekf.x[3]) - car.vx))
        if t > 4.5 and abs(car.ay) > 8.0:
            max_ay = max(max_ay, abs(car.ay))
            vy_err.append(float(ekf.x[4]) - car.vy)
            kin_err.append(vp.lr_m * car.yaw_rate - car.vy)
    st = ekf.state()
    rms = float(np.sqrt(np.mean(np.square(vy_err))))
    line(
        f"vy RMSE above 8 m/s^2 (max {max_ay:.1f} m/s^2)",
        f"{rms:.4f} m/s (kinematic bicycle max {np.max(np.abs(kin_err)):.2f})",
        "<= 0.05 m/s",
        rms <= 0.05,
    )
    line(
        "worst |vx error| (launch with wheel spin)",
        f"{max(vx_err):.3f} m/s",
        "<= 0.3 m/s",
        max(vx_err) <= 0.3,
    )
    pos = math.hypot(st.x - car.x, st.y - car.y)
    line("dead reckoning after 12 s", f"{pos:.3f} m over {car.distance_m:.0f} m", "<= 0.3 m", pos <= 0.3)
    line("steering update with the tyre model, median", f"{pct(steer_cpu, 50) * 1e6:.1f} us CPU")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=int, default=10)
    ap.add_argument("--track", default="FSG21", help="PacSim track for the accuracy drive")
    ap.add_argument(
        "--dense-track", default="FSO20", help="PacSim track densified to >= 300 cones for SLAM timing"
    )
    ap.add_argument("--speed", type=float, default=8.0)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    params = EstimationParams()
    print(f"estimation benchmark (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")

    print("\nEKF")
    bench_ekf_micro()

    track = load_pacsim_track(TRACKS / "pacsim" / f"{args.track}.yaml")
    drive = simulate_drive(track, spec=DriveSpec(laps=args.laps, speed_mps=args.speed, seed=args.seed))
    t0 = time.perf_counter()
    r = run(drive, params)
    wall = time.perf_counter() - t0
    sw, sc = r["steps_wall"], r["steps_cpu"]
    line(
        "EKF node step (all msgs of 5 ms), median",
        f"{pct(sw, 50) * 1e3:.3f} ms wall, {pct(sc, 50) * 1e3:.3f} CPU",
        "<= 0.2 ms",
        pct(sc, 50) <= 2e-4,
    )
    line("EKF node step p99", f"{pct(sw, 99) * 1e3:.3f} ms wall, {pct(sc, 99) * 1e3:.3f} CPU")

    est = r["est"]
    lap_end = float(drive.truth.t[np.searchsorted(drive.truth.s, drive.lap_length_m)])
    i_lap = int(np.searchsorted(r["t"], lap_end))
    print(
        f"\nAccuracy: {args.track}, {args.laps} laps at {args.speed:g} m/s ({drive.lap_length_m:.0f} m a lap, "
        f"{drive.truth.t[-1]:.0f} s, ran in {wall:.0f} s wall)"
    )
    rmse = float(np.sqrt(np.mean(r["pose_err"] ** 2)))
    line(
        f"pose RMSE over {args.laps} laps",
        f"{rmse:.3f} m (max {r['pose_err'].max():.2f})",
        "<= 0.20 m",
        rmse <= 0.20,
    )
    mf = r["map_first"]
    if mf is not None:
        m = map_metrics(mf.xy, mf.colors, drive.cones_xy, drive.colors)
        line(
            "map RMSE after the first lap (frozen map)",
            f"{m.rmse_m:.3f} m (max {m.max_err_m:.2f})",
            "<= 0.15 m",
            m.rmse_m <= 0.15,
        )
        line("duplicated cones", f"{m.duplicates}", "0", m.duplicates == 0)
        line("false cones (no true cone within 1 m)", f"{m.false}", "0", m.false == 0)
        line(
            "coverage (true cones mapped)",
            f"{m.coverage * 100:.1f} % of {len(drive.cones_xy)}",
            "100 %",
            m.coverage == 1.0,
        )
        line("colour accuracy", f"{m.color_accuracy * 100:.1f} %")
        st = est.slam.stats
        line(
            "loop closed / map frozen at",
            f"{st.closure_t:.1f} s / {st.frozen_t:.1f} s (lap 1 ends {lap_end:.1f} s)",
        )
    else:
        line("map", "never frozen", "", False)
    odo = float(r["odom_err"][min(i_lap, len(r["odom_err"]) - 1)])
    line(
        "odometry-only drift over one lap", f"{odo:.2f} m ({100 * odo / drive.lap_length_m:.2f} % of the lap)"
    )
    line("odometry-only error at the end", f"{r['odom_err'][-1]:.2f} m after {args.laps} laps")
    line("laps counted", f"{r['laps']}", f"{args.laps}", r["laps"] == args.laps)

    print("\nNear the grip limit (simulator dynamics and sensors)")
    bench_near_the_limit()

    print(f"\nSLAM timing: {args.dense_track} densified")
    dense = densify(load_pacsim_track(TRACKS / "pacsim" / f"{args.dense_track}.yaml"), 300)
    d2 = simulate_drive(dense, spec=DriveSpec(laps=2, speed_mps=args.speed, seed=args.seed))
    r2 = run(d2, params)
    m2 = map_metrics(
        r2["est"].slam.cone_map(0.0).xy, r2["est"].slam.landmark_colors(), d2.cones_xy, d2.colors
    )
    line(
        "cones in the layout / landmarks mapped",
        f"{len(d2.cones_xy)} / {m2.n_landmarks}",
        "",
        m2.coverage == 1.0,
    )
    line("map RMSE / duplicates", f"{m2.rmse_m:.3f} m / {m2.duplicates}")
    for mode in ("mapping", "localisation"):
        v = r2["slam"][mode]
        if not v:
            continue
        w = [a for a, _ in v]
        c = [b for _, b in v]
        line(
            f"SLAM {mode} frame, median ({len(v)} frames)",
            f"{pct(w, 50) * 1e3:.2f} ms wall, {pct(c, 50) * 1e3:.2f} CPU",
            "<= 5 ms",
            pct(c, 50) <= 5e-3,
        )
        line(
            f"SLAM {mode} frame, p99",
            f"{pct(w, 99) * 1e3:.2f} ms wall, {pct(c, 99) * 1e3:.2f} CPU",
            "<= 20 ms",
            pct(c, 99) <= 20e-3,
        )
        line(f"SLAM {mode} frame, max", f"{max(w) * 1e3:.1f} ms wall, {max(c) * 1e3:.1f} CPU")
    allc = [b for v in r2["slam"].values() for _, b in v]
    line("SLAM frame, all, median / p99 (CPU)", f"{pct(allc, 50) * 1e3:.2f} / {pct(allc, 99) * 1e3:.2f} ms")


if __name__ == "__main__":
    main()

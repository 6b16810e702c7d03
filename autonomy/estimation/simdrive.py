"""Simulated drives for the estimation tests and benchmark.

A car follows a track's centreline (or any path) with a speed profile; its ground-truth body motion includes
the steady-state tyre side slip of a linear single-track model (so the EKF's kinematic steering model has a
real model error to cope with). From the truth it draws what the car's sensors report: IMU at the lever arm
with biases and noise, wheel rpm per wheel with slip and noise, the steering angle, and cone detections in
base_link with range / bearing noise, misses, false positives and colour errors. Each message comes with the
time it is released (stamp + latency), as a bus would deliver it.

This is a test fixture of the estimation stage, not the project's simulator (``autonomy.sim``).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.interpolate import splev, splprep

from autonomy.msgs import ConeColor, ConeDetections, Imu, SteeringAngle, WheelSpeeds
from autonomy.sim.params import SensorsParams
from autonomy.vehicle.params import VehicleParams

_PACSIM_CLASS = {
    "blue": ConeColor.BLUE,
    "yellow": ConeColor.YELLOW,
    "orange": ConeColor.ORANGE,
    "big_orange": ConeColor.BIG_ORANGE,
    "big-orange": ConeColor.BIG_ORANGE,
    "unknown": ConeColor.UNKNOWN,
}


@dataclass(frozen=True)
class SimTrack:
    """Cone layout and the path the simulated car follows.

    Attributes:
        cones_xy: (N, 2) cone positions [m] in map; colors: (N,) int8 ConeColor.
        path_xy: (M, 2) path points [m] in driving order (closed: the last point connects to the first).
        start_xy, start_yaw: staging pose [m], [rad].
        closed: the path is a loop.
    """

    cones_xy: np.ndarray
    colors: np.ndarray
    path_xy: np.ndarray
    start_xy: tuple[float, float]
    start_yaw: float
    closed: bool = True


def load_pacsim_track(path: str | Path) -> SimTrack:
    """Read a PacSim track YAML (left lane blue, right lane yellow) and derive its centreline.

    Timekeeping device positions are not cones and are left out.

    Args:
        path: the YAML file.

    Returns:
        The SimTrack, its path the smoothed centreline starting at the point nearest the start pose.
    """
    with open(path, encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    if not isinstance(data, dict) or "track" not in data:
        raise ValueError(f"{path}: not a PacSim track file (no 'track' key)")
    trk = data["track"]
    xy: list[list[float]] = []
    col: list[int] = []
    sides: dict[str, list[list[float]]] = {"left": [], "right": []}
    for key in ("left", "right", "unknown"):
        for cone in trk.get(key) or []:
            cls = str(cone.get("class", "unknown"))
            if cls not in _PACSIM_CLASS:
                raise ValueError(f"{path}: unknown cone class {cls!r}")
            p = [float(cone["position"][0]), float(cone["position"][1])]
            xy.append(p)
            col.append(int(_PACSIM_CLASS[cls]))
            if key in sides:
                sides[key].append(p)
    start = trk.get("start") or {}
    sx, sy = (float(v) for v in (start.get("position") or [0.0, 0.0])[:2])
    yaw = float((start.get("orientation") or [0.0, 0.0, 0.0])[2])
    closed = bool(trk.get("lanesFirstWithLastConnected", True))
    center = centerline_from_boundaries(np.array(sides["left"]), np.array(sides["right"]), closed)
    center = _orient_path(center, (sx, sy), yaw, closed)
    return SimTrack(np.array(xy), np.array(col, dtype=np.int8), center, (sx, sy), yaw, closed)


def centerline_from_boundaries(
    left: np.ndarray, right: np.ndarray, closed: bool = True, ds_m: float = 0.5
) -> np.ndarray:
    """Smoothed centreline between two ordered boundaries.

    Args:
        left, right: (K, 2) boundary cones [m], each in driving order.
        closed: the boundaries are loops.
        ds_m: spacing of the returned points [m].

    Returns:
        (M, 2) centreline points [m] in the left boundary's order.
    """
    if len(left) < 3 or len(right) < 3:
        raise ValueError("each boundary needs at least 3 cones")
    dense_r = _resample(right, 0.1, closed)
    dense_l = _resample(left, 0.5, closed)
    d2 = ((dense_l[:, None, :] - dense_r[None, :, :]) ** 2).sum(-1)
    mid = 0.5 * (dense_l + dense_r[np.argmin(d2, axis=1)])
    keep = np.r_[True, np.linalg.norm(np.diff(mid, axis=0), axis=1) > 0.05]
    mid = mid[keep]
    tck, _ = splprep([mid[:, 0], mid[:, 1]], s=len(mid) * 0.05, per=1 if closed else 0)
    u = np.linspace(0.0, 1.0, 4000, endpoint=not closed)
    pts = np.column_stack(splev(u, tck))
    return _resample(pts, ds_m, closed)


def _resample(pts: np.ndarray, ds_m: float, closed: bool) -> np.ndarray:
    p = np.vstack([pts, pts[:1]]) if closed else pts
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    n = max(3, int(s[-1] / ds_m))
    q = np.linspace(0.0, s[-1], n, endpoint=not closed)
    return np.column_stack([np.interp(q, s, p[:, 0]), np.interp(q, s, p[:, 1])])


def _orient_path(
    path: np.ndarray, start_xy: tuple[float, float], start_yaw: float, closed: bool
) -> np.ndarray:
    i0 = int(np.argmin(np.linalg.norm(path - np.asarray(start_xy), axis=1)))
    if closed:
        path = np.roll(path, -i0, axis=0)
        fwd = np.array([math.cos(start_yaw), math.sin(start_yaw)])
        if float((path[1] - path[0]) @ fwd) < 0.0:
            path = np.roll(path[::-1], 1, axis=0)
    return path


def from_track(track: Any) -> SimTrack:
    """A SimTrack from a track of ``autonomy.sim.track.load_track`` (any of its formats).

    The drive follows the track's centreline from the point nearest the staging pose (closed tracks: one loop;
    acceleration and skidpad: the whole centreline, staging to the end of the stop zone).

    Args:
        track: an object with ``cones_xy``, ``colors``, ``centerline``, ``start_xy``, ``start_yaw`` and
            ``closed`` (e.g. ``autonomy.sim.track.Track``).
    """
    closed = bool(track.closed)
    path = np.asarray(track.centerline, float)
    start = (float(track.start_xy[0]), float(track.start_xy[1]))
    if closed:
        path = _orient_path(path, start, float(track.start_yaw), True)
    else:
        i0 = int(np.argmin(np.linalg.norm(path - np.asarray(start), axis=1)))
        path = np.vstack([np.asarray(start)[None, :], path[i0 + 1 :]])
    return SimTrack(
        np.asarray(track.cones_xy, float),
        np.asarray(track.colors, np.int8),
        path,
        start,
        float(track.start_yaw),
        closed,
    )


def oval_track(
    straight_m: float = 30.0, radius_m: float = 12.0, width_m: float = 3.5, spacing_m: float = 4.0
) -> SimTrack:
    """A small closed test track: two straights joined by two half circles, driven counter-clockwise.

    The car starts at the middle of the lower straight, heading +x; blue cones on the left (inside).

    Args:
        straight_m: length of each straight [m]; radius_m: centreline radius of the turns [m].
        width_m: track width [m]; spacing_m: cone spacing along each boundary [m].
    """

    def loop(r: float, ds: float) -> np.ndarray:
        pts = []
        half = straight_m / 2.0
        n_s = max(1, int(round(straight_m / ds)))
        n_c = max(2, int(round(math.pi * r / ds)))
        pts += [(-half + straight_m * i / n_s, -r) for i in range(n_s)]
        pts += [
            (half + r * math.sin(math.pi * i / n_c), -r * math.cos(math.pi * i / n_c)) for i in range(n_c)
        ]
        pts += [(half - straight_m * i / n_s, r) for i in range(n_s)]
        pts += [
            (-half - r * math.sin(math.pi * i / n_c), r * math.cos(math.pi * i / n_c)) for i in range(n_c)
        ]
        return np.array(pts)

    inner = loop(radius_m - width_m / 2.0, spacing_m)
    outer = loop(radius_m + width_m / 2.0, spacing_m)
    path = _resample(loop(radius_m, 0.5), 0.5, True)
    cones = np.vstack([inner, outer])
    colors = np.r_[np.full(len(inner), ConeColor.BLUE), np.full(len(outer), ConeColor.YELLOW)].astype(np.int8)
    path = _orient_path(path, (0.0, -radius_m), 0.0, True)
    return SimTrack(cones, colors, path, (0.0, -radius_m), 0.0, True)


def straight_track(
    length_m: float = 75.0, width_m: float = 3.5, spacing_m: float = 5.0, run_out_m: float = 75.0
) -> SimTrack:
    """An acceleration-event-like layout: a straight lane from x = 0 to ``length_m`` (blue left, yellow right),
    big orange cones at the finish, then a run-out lined with orange cones.

    Returns:
        The SimTrack (open path from the start at the origin, heading +x, to the end of the run-out).
    """
    xs = np.arange(spacing_m, length_m + 1e-9, spacing_m)
    left = np.column_stack([xs, np.full(len(xs), width_m / 2.0)])
    right = np.column_stack([xs, np.full(len(xs), -width_m / 2.0)])
    gate = np.array([[length_m + 0.5, width_m / 2.0], [length_m + 0.5, -width_m / 2.0]])
    xo = np.arange(length_m + spacing_m, length_m + run_out_m - 5.0, spacing_m)
    out = np.vstack([np.column_stack([xo, np.full(len(xo), w)]) for w in (width_m / 2.0, -width_m / 2.0)])
    cones = np.vstack([left, right, gate, out])
    colors = np.r_[
        np.full(len(xs), ConeColor.BLUE),
        np.full(len(xs), ConeColor.YELLOW),
        np.full(2, ConeColor.BIG_ORANGE),
        np.full(len(out), ConeColor.ORANGE),
    ].astype(np.int8)
    path = np.column_stack(
        [np.arange(0.0, length_m + run_out_m, 0.5), np.zeros(int((length_m + run_out_m) / 0.5) + 1)[:-1]]
    )
    return SimTrack(cones, colors, path, (0.0, 0.0), 0.0, False)


# ------------------------------------------------------------------------------------------- truth
@dataclass
class Truth:
    """Ground truth on the simulation grid (all arrays (T,)): time [s], pose in map, body velocities,
    yaw rate, body accelerations at the CoG, yaw acceleration, road-wheel angle, wheel slip ratio."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    r: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    rdot: np.ndarray
    steer: np.ndarray
    slip: np.ndarray
    s: np.ndarray

    def pose_at(self, t: float) -> tuple[float, float, float]:
        """Interpolated (x, y, yaw) at time ``t`` [s]."""
        yaw = np.interp(t, self.t, np.unwrap(self.yaw))
        return float(np.interp(t, self.t, self.x)), float(np.interp(t, self.t, self.y)), float(yaw)

    def poses_at(self, t: np.ndarray) -> np.ndarray:
        """(len(t), 3) interpolated poses."""
        yaw = np.interp(t, self.t, np.unwrap(self.yaw))
        return np.column_stack(
            [np.interp(t, self.t, self.x), np.interp(t, self.t, self.y), np.angle(np.exp(1j * yaw))]
        )


@dataclass
class DriveSpec:
    """What the simulated car does.

    Attributes:
        speed_mps: cruise speed along the path; lat_accel_mps2: lateral acceleration limit in corners.
        laps: laps of a closed path (open paths are driven once).
        accel_mps2: launch acceleration from rest; brake_mps2: deceleration to rest at the end (0: no stop).
        extra_m: distance driven after the last lap before stopping (or ending).
        standstill_s: time at rest at the staging pose before the launch.
        dt_s: truth grid step.
        slip_events: (t_start, t_end, slip_ratio) wheel slip injected on all wheels (+ spin, - lock).
        false_rate: mean false cones per detection frame; false_burst: (t_start, t_end, count) bursts.
        frozen_cones: (t_start, t_end) the cone sensor repeats its last frame (with new stamps).
        cone_time_jump: (t, jump_s) one detection frame stamped ``jump_s`` earlier.
        wrong_color_prob: probability a coloured cone is reported as the other side's colour.
        seed: random seed.
    """

    speed_mps: float = 8.0
    lat_accel_mps2: float = 8.0
    laps: int = 1
    accel_mps2: float = 3.0
    brake_mps2: float = 0.0
    extra_m: float = 5.0
    standstill_s: float = 2.0
    dt_s: float = 0.001
    slip_events: tuple[tuple[float, float, float], ...] = ()
    false_rate: float = 0.3
    false_burst: tuple[tuple[float, float, int], ...] = ()
    frozen_cones: tuple[float, float] | None = None
    cone_time_jump: tuple[float, float] | None = None
    wrong_color_prob: float = 0.01
    seed: int = 0


def _path_tables(path: np.ndarray, closed: bool) -> tuple[Any, float]:
    pts = np.vstack([path, path[:1]]) if closed else path
    tck, u = splprep([pts[:, 0], pts[:, 1]], s=0.0, per=1 if closed else 0)
    uu = np.linspace(0.0, 1.0, max(2000, 20 * len(path)))
    d = np.column_stack(splev(uu, tck, der=1))
    speed = np.linalg.norm(d, axis=1)
    s = np.r_[0.0, np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(uu))]
    return (tck, uu, s), float(s[-1])


def simulate_truth(
    path: np.ndarray, closed: bool, vehicle: VehicleParams, spec: DriveSpec
) -> tuple[Truth, float]:
    """Ground truth of a drive along ``path`` (see :class:`DriveSpec`).

    Returns:
        (truth, lap length [m]).
    """
    (tck, uu, s_tab), length = _path_tables(path, closed)
    total = (spec.laps * length if closed else length) + (spec.extra_m if closed else 0.0)
    dt = spec.dt_s
    # speed profile over distance: curvature limit, launch from rest, optional stop at the end
    ds = 0.05
    s_grid = np.arange(0.0, total + ds, ds)
    u_grid = np.interp(np.mod(s_grid, length) if closed else np.minimum(s_grid, length), s_tab, uu)
    gx, gy = splev(u_grid, tck, der=1)
    gxx, gyy = splev(u_grid, tck, der=2)
    k_grid = _smooth((gx * gyy - gy * gxx) / np.maximum((gx * gx + gy * gy) ** 1.5, 1e-9), int(1.0 / ds))
    v_lim = np.minimum(spec.speed_mps, np.sqrt(spec.lat_accel_mps2 / np.maximum(np.abs(k_grid), 1e-6)))
    v_prof = v_lim.copy()
    v_prof[0] = 0.0
    for i in range(len(v_prof) - 1):
        v_prof[i + 1] = min(v_prof[i + 1], math.sqrt(v_prof[i] ** 2 + 2.0 * spec.accel_mps2 * ds))
    brake = spec.brake_mps2 if spec.brake_mps2 > 0.0 else 4.0
    if spec.brake_mps2 > 0.0:
        v_prof[-1] = 0.0
    for i in range(len(v_prof) - 2, -1, -1):
        v_prof[i] = min(v_prof[i], math.sqrt(v_prof[i + 1] ** 2 + 2.0 * brake * ds))
    v_mid = np.maximum(0.5 * (v_prof[1:] + v_prof[:-1]), 0.05)
    t_grid = np.r_[0.0, np.cumsum(ds / v_mid)]
    t = np.arange(0.0, t_grid[-1], dt)
    s = np.interp(t, t_grid, s_grid)
    v = np.interp(s, s_grid, v_prof)
    n_still = int(round(spec.standstill_s / dt))
    if n_still > 0:
        t = np.r_[np.arange(n_still) * dt, t + n_still * dt]
        s = np.r_[np.zeros(n_still), s]
        v = np.r_[np.zeros(n_still), v]
    s_mod = np.mod(s, length) if closed else np.minimum(s, length)
    u = np.interp(s_mod, s_tab, uu)
    px, py = splev(u, tck)
    dx, dy = splev(u, tck, der=1)
    ddx, ddy = splev(u, tck, der=2)
    theta = np.unwrap(np.arctan2(dy, dx))
    kappa = (dx * ddy - dy * ddx) / np.maximum((dx * dx + dy * dy) ** 1.5, 1e-9)
    kappa = _smooth(kappa, int(0.05 / dt) + 1)
    # steady-state side slip of the linear single-track model (Pacejka slope B C D per axle)
    g = 9.81
    m_f = vehicle.mass_kg * vehicle.front_mass_fraction
    m_r = vehicle.mass_kg - m_f
    tyre = vehicle.tyre
    c_f = tyre.B * tyre.C * tyre.mu * m_f * g
    c_r = tyre.B * tyre.C * tyre.mu * m_r * g
    beta = kappa * (vehicle.lr_m - m_r * v * v / c_r)
    yaw = theta - beta
    vx = v * np.cos(beta)
    vy = v * np.sin(beta)
    r = np.gradient(yaw, t)
    rdot = np.gradient(r, t)
    # body accelerations at the CoG from the map-frame acceleration
    vmx, vmy = v * np.cos(theta), v * np.sin(theta)
    amx, amy = np.gradient(vmx, t), np.gradient(vmy, t)
    c, sn = np.cos(yaw), np.sin(yaw)
    ax = c * amx + sn * amy
    ay = -sn * amx + c * amy
    k_us = m_f / c_f - m_r / c_r
    steer = np.arctan(vehicle.wheelbase_m * r / np.maximum(vx, 0.3)) + k_us * vx * r
    slip = np.zeros_like(t)
    for t0, t1, ratio in spec.slip_events:
        slip[(t >= t0) & (t < t1)] = ratio
    truth = Truth(
        t, np.asarray(px), np.asarray(py), np.angle(np.exp(1j * yaw)), vx, vy, r, ax, ay, rdot, steer, slip, s
    )
    return truth, length


def _smooth(a: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return a
    k = np.ones(n) / n
    pad = n // 2
    ap = np.r_[np.full(pad, a[0]), a, np.full(n - 1 - pad, a[-1])]
    return np.convolve(ap, k, mode="valid")


# ----------------------------------------------------------------------------------------- sensors
@dataclass
class Drive:
    """A simulated drive: truth, the sensor messages as (release time [s], message), the true cones."""

    truth: Truth
    messages: list[tuple[float, Any]]
    cones_xy: np.ndarray
    colors: np.ndarray
    lap_length_m: float
    initial_pose: tuple[float, float, float]
    gyro_bias: float = 0.0
    accel_bias: tuple[float, float] = (0.0, 0.0)


def simulate_drive(
    track: SimTrack,
    vehicle: VehicleParams | None = None,
    sensors: SensorsParams | None = None,
    spec: DriveSpec | None = None,
) -> Drive:
    """Simulate ``spec`` on ``track`` and draw every sensor message.

    Args:
        track: cones and the path to follow.
        vehicle: the car (default VehicleParams()).
        sensors: sensor models (default SensorsParams()).
        spec: the drive (default DriveSpec()).

    Returns:
        The Drive, its messages sorted by release time.
    """
    vehicle = vehicle or VehicleParams()
    sensors = sensors or SensorsParams()
    spec = spec or DriveSpec()
    rng = np.random.default_rng(spec.seed)
    truth, length = simulate_truth(track.path_xy, track.closed, vehicle, spec)
    t = truth.t
    dt = spec.dt_s
    msgs_out: list[tuple[float, Any]] = []

    def idx_every(rate_hz: float, phase_s: float = 0.0) -> np.ndarray:
        step = max(1, int(round(1.0 / (rate_hz * dt))))
        return np.arange(int(round(phase_s / dt)), len(t), step)

    # IMU
    imu = sensors.imu
    bias = rng.choice([-1.0, 1.0], 3) * np.array(
        [imu.accel_bias_mps2, imu.accel_bias_mps2, imu.gyro_bias_radps]
    )
    lx, ly = imu.lever_arm_m[0], imu.lever_arm_m[1]
    ii = idx_every(imu.rate_hz)
    r, rd = truth.r[ii], truth.rdot[ii]
    a_x = truth.ax[ii] - r * r * lx - rd * ly + bias[0] + rng.normal(0.0, imu.accel_noise_mps2, len(ii))
    a_y = truth.ay[ii] - r * r * ly + rd * lx + bias[1] + rng.normal(0.0, imu.accel_noise_mps2, len(ii))
    w_z = r + bias[2] + rng.normal(0.0, imu.gyro_noise_radps, len(ii))
    w_xy = rng.normal(0.0, imu.gyro_noise_radps, (len(ii), 2))
    a_z = 9.81 + rng.normal(0.0, imu.accel_noise_mps2, len(ii))
    for k, i in enumerate(ii):
        if imu.dropout > 0.0 and rng.random() < imu.dropout:
            continue
        m = Imu(
            float(t[i]),
            float(a_x[k]),
            float(a_y[k]),
            float(a_z[k]),
            float(w_xy[k, 0]),
            float(w_xy[k, 1]),
            float(w_z[k]),
        )
        msgs_out.append((float(t[i]) + imu.latency_s, m))
    # wheel speeds
    wh = sensors.wheels
    ii = idx_every(wh.rate_hz, 0.001)
    vx, vy, r, d = truth.vx[ii], truth.vy[ii], truth.r[ii], truth.steer[ii]
    ht, lf = 0.5 * vehicle.track_m, vehicle.lf_m
    vl, vr, vf = vx - r * ht, vx + r * ht, vy + r * lf
    v_w = np.column_stack([vl * np.cos(d) + vf * np.sin(d), vr * np.cos(d) + vf * np.sin(d), vl, vr])
    long_slip = 0.004 * truth.ax[ii] + truth.slip[ii]
    v_w = v_w * (1.0 + long_slip[:, None])
    rpm = v_w / vehicle.tyre.radius_m * 60.0 / (2.0 * math.pi) + rng.normal(0.0, wh.noise_rpm, v_w.shape)
    rpm = np.clip(rpm, 0.0, 1250.0)
    for k, i in enumerate(ii):
        if wh.dropout > 0.0 and rng.random() < wh.dropout:
            continue
        msgs_out.append((float(t[i]) + wh.latency_s, WheelSpeeds(float(t[i]), *(float(v) for v in rpm[k]))))
    # steering
    sp = sensors.steering
    ii = idx_every(sp.rate_hz, 0.002)
    steer = truth.steer[ii] + rng.normal(0.0, sp.noise_rad, len(ii))
    for k, i in enumerate(ii):
        msgs_out.append((float(t[i]) + sp.latency_s, SteeringAngle(float(t[i]), float(steer[k]))))
    # cones
    msgs_out.extend(_cone_frames(track, truth, sensors, spec, rng))
    msgs_out.sort(key=lambda m: m[0])
    pose0 = (float(truth.x[0]), float(truth.y[0]), float(truth.yaw[0]))
    return Drive(
        truth,
        msgs_out,
        track.cones_xy,
        track.colors,
        length,
        pose0,
        float(bias[2]),
        (float(bias[0]), float(bias[1])),
    )


def _cone_frames(
    track: SimTrack, truth: Truth, sensors: SensorsParams, spec: DriveSpec, rng: np.random.Generator
) -> list[tuple[float, ConeDetections]]:
    ip = sensors.ideal
    dt = spec.dt_s
    step = max(1, int(round(1.0 / (ip.rate_hz * dt))))
    out: list[tuple[float, ConeDetections]] = []
    half_fov = math.radians(ip.fov_deg) / 2.0
    latency = 0.02
    last: ConeDetections | None = None
    for i in range(int(round(0.003 / dt)), len(truth.t), step):
        stamp = float(truth.t[i])
        if (
            spec.frozen_cones is not None
            and spec.frozen_cones[0] <= stamp < spec.frozen_cones[1]
            and last is not None
        ):
            out.append(
                (
                    stamp + latency,
                    ConeDetections(stamp, last.xy, last.colors, last.color_prob, last.cov, "ideal"),
                )
            )
            continue
        x, y, yaw = float(truth.x[i]), float(truth.y[i]), float(truth.yaw[i])
        c, s = math.cos(yaw), math.sin(yaw)
        rel = track.cones_xy - (x, y)
        bx = c * rel[:, 0] + s * rel[:, 1]
        by = -s * rel[:, 0] + c * rel[:, 1]
        rng_m = np.hypot(bx, by)
        brg = np.arctan2(by, bx)
        vis = (rng_m < ip.max_range_m) & (np.abs(brg) < half_fov) & (rng_m > 0.5)
        vis &= rng.random(len(vis)) >= ip.miss_prob
        idx = np.nonzero(vis)[0]
        sig_r = ip.range_noise_m * np.maximum(rng_m[idx], 1.0) / 10.0
        sig_b = np.full(len(idx), ip.bearing_noise_rad)
        colors = track.colors[idx].astype(np.int8).copy()
        n_false = rng.poisson(spec.false_rate)
        for t0, t1, count in spec.false_burst:
            if t0 <= stamp < t1:
                n_false += count
        fr = np.sqrt(rng.uniform(1.0, ip.max_range_m**2, n_false))
        fb = rng.uniform(-half_fov, half_fov, n_false)
        m_r = np.r_[rng_m[idx] + rng.normal(0.0, 1.0, len(idx)) * sig_r, fr]
        m_b = np.r_[brg[idx] + rng.normal(0.0, 1.0, len(idx)) * sig_b, fb]
        sig_r = np.r_[sig_r, ip.range_noise_m * np.maximum(fr, 1.0) / 10.0]
        sig_b = np.r_[sig_b, np.full(n_false, ip.bearing_noise_rad)]
        colors = np.r_[colors, rng.choice([1, 2], n_false).astype(np.int8)]
        prob = np.ones(len(colors), dtype=np.float32)
        swap = rng.random(len(colors)) < spec.wrong_color_prob
        orig = colors.copy()
        colors[swap & (orig == ConeColor.BLUE)] = ConeColor.YELLOW
        colors[swap & (orig == ConeColor.YELLOW)] = ConeColor.BLUE
        prob[swap] = 0.6
        unknown = (rng.random(len(colors)) < ip.color_error_prob) | (m_r > ip.color_range_m)
        colors[unknown] = ConeColor.UNKNOWN
        prob[unknown] = 0.0
        cb, sb = np.cos(m_b), np.sin(m_b)
        xy = np.column_stack([m_r * cb, m_r * sb]).astype(np.float32)
        # covariance of (range, bearing) noise in Cartesian coordinates
        J = np.empty((len(m_r), 2, 2))
        J[:, 0, 0], J[:, 0, 1] = cb, -m_r * sb
        J[:, 1, 0], J[:, 1, 1] = sb, m_r * cb
        D = np.zeros((len(m_r), 2, 2))
        D[:, 0, 0], D[:, 1, 1] = sig_r**2, sig_b**2
        cov = (J @ D @ J.transpose(0, 2, 1)).astype(np.float32)
        perm = rng.permutation(len(m_r))
        det = ConeDetections(stamp, xy[perm], colors[perm], prob[perm], cov[perm], "ideal")
        last = det
        release = stamp + latency
        if spec.cone_time_jump is not None and abs(stamp - spec.cone_time_jump[0]) < 0.5 * step * dt:
            det = ConeDetections(
                stamp - spec.cone_time_jump[1], det.xy, det.colors, det.color_prob, det.cov, "ideal"
            )
        out.append((release, det))
    return out


# -------------------------------------------------------------------------------------- evaluation
@dataclass
class MapMetrics:
    """Map against the true cones: RMSE [m] of each landmark to its nearest true cone (landmarks within
    ``match_m``), duplicates (landmarks sharing a true cone, or nearer than 0.5 m to another), false
    landmarks (no true cone within ``match_m``), coverage (true cones with a landmark within ``match_m``)."""

    rmse_m: float
    max_err_m: float
    n_landmarks: int
    duplicates: int
    false: int
    coverage: float
    color_accuracy: float


def map_metrics(
    xy: np.ndarray, colors: np.ndarray, true_xy: np.ndarray, true_colors: np.ndarray, match_m: float = 1.0
) -> MapMetrics:
    """Compare a cone map with the true cones (see :class:`MapMetrics`)."""
    if len(xy) == 0:
        return MapMetrics(float("nan"), float("nan"), 0, 0, 0, 0.0, float("nan"))
    d = np.linalg.norm(xy[:, None, :] - true_xy[None, :, :], axis=2)
    nearest = d.argmin(axis=1)
    err = d[np.arange(len(xy)), nearest]
    ok = err <= match_m
    _, counts = np.unique(nearest[ok], return_counts=True)
    dup_shared = int((counts - 1).sum())
    dl = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=2)
    np.fill_diagonal(dl, np.inf)
    dup_close = int(np.triu(dl < 0.5).sum())
    covered = (d.min(axis=0) <= match_m).mean()
    col_ok = colors[ok] == true_colors[nearest[ok]]
    return MapMetrics(
        float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else float("nan"),
        float(err[ok].max()) if ok.any() else float("nan"),
        len(xy),
        max(dup_shared, dup_close),
        int((~ok).sum()),
        float(covered),
        float(col_ok.mean()) if ok.any() else float("nan"),
    )


@dataclass
class RunResult:
    """Outcome of :func:`run_estimator`: time series at the pose rate, maps, timings [s]."""

    t: np.ndarray
    pose: np.ndarray  # (T, 3) SLAM-corrected map pose
    odom: np.ndarray  # (T, 3) odometry-only pose
    truth: np.ndarray  # (T, 3)
    valid: np.ndarray  # (T,) VehicleState.valid of the map pose
    laps: np.ndarray  # (T,) lap count
    map_first_lap: Any  # ConeMap when the map froze (or at the end of lap 1)
    map_final: Any
    ekf_times: dict[str, list[float]]
    slam_times: dict[str, list[float]]
    estimator: Any

    def pose_rmse(self, t_from: float = 0.0) -> float:
        sel = self.t >= t_from
        e = self.pose[sel, :2] - self.truth[sel, :2]
        return float(np.sqrt(np.mean((e**2).sum(axis=1))))

    def odom_error_at(self, t: float) -> float:
        i = int(np.searchsorted(self.t, t))
        i = min(i, len(self.t) - 1)
        return float(np.hypot(*(self.odom[i, :2] - self.truth[i, :2])))


def run_estimator(
    drive: Drive,
    params: Any = None,
    vehicle: VehicleParams | None = None,
    sensors: SensorsParams | None = None,
    known_map: Any = None,
    step_s: float = 0.005,
    sample_s: float = 0.02,
    timed: bool = False,
    t_end: float | None = None,
) -> RunResult:
    """Run the :class:`~autonomy.estimation.node.Estimator` over a drive as the node would (200 Hz steps,
    messages delivered at their release time) and record its outputs against the truth.

    Args:
        drive: the simulated drive.
        params: EstimationParams (default settings if None).
        vehicle, sensors: as used for the drive.
        known_map: layout to localise against (None: SLAM).
        step_s: node period [s]; sample_s: recording period [s].
        timed: measure the wall time of every EKF message and SLAM frame.
        t_end: stop early at this time [s].
    """
    import time

    from autonomy.estimation.node import Estimator
    from autonomy.estimation.params import EstimationParams

    params = params or EstimationParams()
    vehicle = vehicle or VehicleParams()
    sensors = sensors or SensorsParams()
    est = Estimator(params, vehicle, sensors, drive.initial_pose, known_map)
    ekf_times: dict[str, list[float]] = {"Imu": [], "WheelSpeeds": [], "SteeringAngle": [], "cycle": []}
    slam_times: dict[str, list[float]] = {"mapping": [], "localisation": []}
    if timed:
        ekf, slam = est.ekf, est.slam
        ekf_process, slam_update = ekf.process, slam.update

        def timed_process(msg: Any) -> bool:
            t0 = time.perf_counter()
            ok = ekf_process(msg)
            ekf_times[type(msg).__name__].append(time.perf_counter() - t0)
            return ok

        def timed_update(det: Any, pose: Any) -> bool:
            mode = slam.mode
            t0 = time.perf_counter()
            ok = slam_update(det, pose)
            slam_times[mode].append(time.perf_counter() - t0)
            return ok

        ekf.process = timed_process  # type: ignore[method-assign, assignment]
        slam.update = timed_update  # type: ignore[method-assign, assignment]
    msgs = drive.messages
    t_stop = drive.truth.t[-1] if t_end is None else min(t_end, drive.truth.t[-1])
    n_steps = int(t_stop / step_s)
    every = max(1, int(round(sample_s / step_s)))
    rec_t, rec_pose, rec_odom, rec_valid, rec_laps = [], [], [], [], []
    i = 0
    map_first = None
    for k in range(1, n_steps + 1):
        now = k * step_s
        while i < len(msgs) and msgs[i][0] <= now + 1e-12:
            est.add(msgs[i][1], now)
            i += 1
        t0 = time.perf_counter()
        est.advance(now)
        if timed:
            ekf_times["cycle"].append(time.perf_counter() - t0)
        if map_first is None and (est.slam.mode == "localisation" or est.laps >= 1) and known_map is None:
            map_first = est.cone_map(now)
        if k % every == 0:
            ps, od = est.pose_state(now), est.odom_state(now)
            if ps is None or od is None:
                continue
            rec_t.append(now)
            rec_pose.append((ps.x, ps.y, ps.yaw))
            rec_odom.append((od.x, od.y, od.yaw))
            rec_valid.append(ps.valid)
            rec_laps.append(est.laps)
    t_arr = np.array(rec_t)
    return RunResult(
        t_arr,
        np.array(rec_pose),
        np.array(rec_odom),
        drive.truth.poses_at(t_arr),
        np.array(rec_valid),
        np.array(rec_laps),
        map_first,
        est.cone_map(t_stop),
        ekf_times,
        slam_times,
        est,
    )


def limit_drive(
    vehicle: VehicleParams, sensors: SensorsParams, seconds: float = 12.0
) -> Iterator[tuple[float, Any, list[Any]]]:
    """The simulator's car (``autonomy.sim``) driven near the grip limit, with its sensor models.

    2 s at staging, a full-torque launch (the front wheels spin), then from 4 s a slow steering sine at about
    12 m/s that reaches ~13 m/s^2 lateral. Yields, every 5 ms step, ``(t, car, messages)``: the sim time [s],
    the :class:`~autonomy.sim.dynamics.VehicleSim` (ground truth) and the sensor messages of that step (IMU,
    wheel speeds, and the steering angle every other step; a dropped sample is None).
    """
    from autonomy.sim.dynamics import VehicleSim
    from autonomy.sim.sensors import ImuSim, SteeringSim, WheelSpeedSim

    car = VehicleSim(vehicle, 0.0, 0.0, 0.0)
    imu, wheels, steering = (
        ImuSim(sensors.imu, 1),
        WheelSpeedSim(sensors.wheels, 2),
        SteeringSim(sensors.steering, 3),
    )
    dt, t, k = 0.005, 0.0, 0
    while t < seconds:
        go = t > 2.0
        torque = max(0.0, 200.0 + 600.0 * (12.0 - car.vx)) if go else 0.0
        steer = 0.14 * math.sin(0.6 * (t - 4.0)) if t > 4.0 else 0.0
        car.step(dt, steer, torque, 0.0 if go else 1.0, False)
        t += dt
        k += 1
        snap = car.state()
        out = [imu.sample(snap, t), wheels.sample(snap, t)]
        if k % 2 == 0:
            out.append(steering.sample(snap, t))
        yield t, car, out

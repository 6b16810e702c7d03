"""Sensor models of the simulator: IMU, wheel speeds, steering angle, LiDAR and an ideal cone sensor.

Every model is a small class over numpy arrays with its own seeded :class:`numpy.random.Generator`, so a
simulation is deterministic for a seed. ``sample``/``scan``/``detect`` return the message as captured at
``stamp`` (or ``None`` when the sample is lost); the sensor's latency is applied by whoever publishes,
with a :class:`DelayLine` (push at ``stamp + latency_s``, pop when the clock gets there).

Inputs:
    cones_xy  (N, 2) float64 cone positions [m] in the map frame
    colors    (N,) int8 :class:`~autonomy.msgs.ConeColor` values
    pose      x, y [m], yaw [rad] of base_link in the map frame
    snapshot  the dynamics' ground truth (:class:`DynamicsSnapshot`)

Cone geometry (:data:`SMALL_CONE`, :data:`BIG_CONE`): a frustum standing on the ground, base radius, top radius
and height of the FS handbook cones (228 x 228 x 325 mm, big orange 285 x 285 x 505 mm), with the heights of
the stripes. The camera model (:mod:`autonomy.sim.camera`) draws the same shapes.
"""

from __future__ import annotations

import heapq
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import numpy as np

from autonomy.msgs import ConeColor, ConeDetections, Imu, PointCloud, SteeringAngle, WheelSpeeds
from autonomy.sim.params import (
    IdealPerceptionParams,
    ImuParams,
    LidarParams,
    SteeringSensorParams,
    WheelParams,
)

log = logging.getLogger(__name__)

GRAVITY_MPS2 = 9.80665
_UNKNOWN, _BLUE, _YELLOW = int(ConeColor.UNKNOWN), int(ConeColor.BLUE), int(ConeColor.YELLOW)

T = TypeVar("T")


# ------------------------------------------------------------------------------------------ geometry
@dataclass(frozen=True, slots=True)
class ConeShape:
    """A traffic cone as a frustum on the ground.

    Attributes:
        base_radius_m: radius at the ground [m].
        top_radius_m: radius of the (rounded) tip [m].
        height_m: height [m].
        stripes_m: (z_lo, z_hi) height bands of the stripes [m].
    """

    base_radius_m: float
    top_radius_m: float
    height_m: float
    stripes_m: tuple[tuple[float, float], ...]

    def radius_at(self, z_m: float) -> float:
        """Radius of the frustum at height ``z_m`` [m]."""
        return self.base_radius_m + (self.top_radius_m - self.base_radius_m) * z_m / self.height_m


SMALL_CONE = ConeShape(0.114, 0.02, 0.325, ((0.13, 0.21),))
BIG_CONE = ConeShape(0.1425, 0.025, 0.505, ((0.175, 0.235), (0.29, 0.35)))

# LiDAR reflectivity (0..1) of the cone body and its stripes; white stripes are retro-reflective-ish
BODY_REFLECTIVITY = {
    ConeColor.UNKNOWN: 0.4,
    ConeColor.YELLOW: 0.55,
    ConeColor.BLUE: 0.3,
    ConeColor.ORANGE: 0.45,
    ConeColor.BIG_ORANGE: 0.45,
}
STRIPE_REFLECTIVITY = {
    ConeColor.UNKNOWN: 0.9,
    ConeColor.YELLOW: 0.06,  # black stripe
    ConeColor.BLUE: 0.9,
    ConeColor.ORANGE: 0.9,
    ConeColor.BIG_ORANGE: 0.9,
}


def cone_shape(color: int) -> ConeShape:
    """The shape of a cone of colour ``color`` (big orange cones are bigger, all others small)."""
    return BIG_CONE if int(color) == ConeColor.BIG_ORANGE else SMALL_CONE


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll) (ROS convention; positive pitch tilts x down).

    Args:
        roll, pitch, yaw: angles [rad].

    Returns:
        (3, 3) float64 rotation from the rotated frame to the parent frame.
    """
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def pose_matrix(pose: Sequence[float]) -> np.ndarray:
    """Homogeneous transform of a sensor mounting pose.

    Args:
        pose: x, y, z [m], roll, pitch, yaw [rad] of the sensor in base_link.

    Returns:
        (4, 4) float64 ``T_base_sensor`` (maps sensor-frame points to base_link).
    """
    if len(pose) != 6 or not all(math.isfinite(float(v)) for v in pose):
        raise ValueError(f"a sensor pose is 6 finite numbers (x, y, z, roll, pitch, yaw), got {pose!r}")
    T_base_sensor = np.eye(4)
    T_base_sensor[:3, :3] = rotation_rpy(float(pose[3]), float(pose[4]), float(pose[5]))
    T_base_sensor[:3, 3] = [float(pose[0]), float(pose[1]), float(pose[2])]
    return T_base_sensor


def map_to_base(xy_map: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
    """Points from the map frame into base_link.

    Args:
        xy_map: (N, 2) points [m] in the map frame.
        x, y, yaw: pose of base_link in the map frame [m, m, rad].

    Returns:
        (N, 2) float64 points [m] in base_link.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    dx = xy_map[:, 0] - x
    dy = xy_map[:, 1] - y
    return np.stack((c * dx + s * dy, -s * dx + c * dy), axis=1)


def check_cones(cones_xy: np.ndarray, colors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate a track's cones.

    Args:
        cones_xy: (N, 2) cone positions [m], map frame.
        colors: (N,) ConeColor values.

    Returns:
        The cones as (N, 2) float64 and the colours as (N,) int8.

    Raises:
        ValueError: on a wrong shape, non-finite positions or unknown colour values.
    """
    xy = np.asarray(cones_xy, dtype=np.float64)
    col = np.asarray(colors)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"cones_xy must have shape (N, 2), got {xy.shape}")
    if col.shape != (xy.shape[0],):
        raise ValueError(f"colors must have shape ({xy.shape[0]},), got {col.shape}")
    if not np.all(np.isfinite(xy)):
        raise ValueError("cones_xy holds NaN or infinite values")
    if col.size and (col.min() < 0 or col.max() > max(ConeColor)):
        raise ValueError(f"colors must be ConeColor values 0..{int(max(ConeColor))}")
    return np.ascontiguousarray(xy), col.astype(np.int8)


def _finite_pose(x: float, y: float, yaw: float) -> bool:
    return math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)


# ----------------------------------------------------------------------------------------- plumbing
class DelayLine(Generic[T]):
    """Holds messages until their release time (sensor latency), then hands them out in time order.

    Messages with the same release time come out in the order they were pushed.
    """

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, T]] = []
        self._n = 0

    def push(self, release_time: float, msg: T) -> None:
        """Queue ``msg`` for release at ``release_time`` [s]."""
        self._n += 1
        heapq.heappush(self._heap, (float(release_time), self._n, msg))

    def pop_ready(self, now: float) -> list[T]:
        """The messages whose release time is at or before ``now`` [s], oldest first."""
        out: list[T] = []
        heap = self._heap
        while heap and heap[0][0] <= now + 1e-9:
            out.append(heapq.heappop(heap)[2])
        return out

    def clear(self) -> None:
        """Drop every queued message."""
        self._heap.clear()

    def __len__(self) -> int:
        return len(self._heap)


class DynamicsSnapshot(Protocol):
    """What the vehicle sensors read from the dynamics (base_link, at the CoG).

    ``ax``/``ay`` are the specific force an IMU at the CoG measures (centripetal terms included, gravity
    removed) [m/s^2]. A ``yaw_accel`` [rad/s^2] attribute is used when present, else the IMU model
    differentiates ``yaw_rate`` between its samples.
    """

    vx: float
    vy: float
    yaw_rate: float
    ax: float
    ay: float
    steer_rad: float
    wheel_rpm: tuple[float, float, float, float]


class _NoisePool:
    """Pre-drawn standard normal and uniform samples, read at a random offset for each call.

    Drawing ~10^5 fresh samples costs about a millisecond on the target machine; slices of a pool of 2^20
    samples at independent random offsets are statistically the same for a sensor model and cost nothing.
    """

    def __init__(self, rng: np.random.Generator, size: int = 1 << 20) -> None:
        self._rng = rng
        self._normal = rng.standard_normal(size, dtype=np.float32)
        self._uniform = rng.random(size, dtype=np.float32)

    def _take(self, pool: np.ndarray, n: int) -> np.ndarray:
        if n > pool.size // 2:
            raise ValueError(f"noise pool of {pool.size} samples too small for {n}")
        start = int(self._rng.integers(0, pool.size - n))
        return pool[start : start + n]

    def normal(self, n: int) -> np.ndarray:
        """``n`` standard normal float32 samples (a read-only view)."""
        return self._take(self._normal, n)

    def uniform(self, n: int) -> np.ndarray:
        """``n`` uniform [0, 1) float32 samples (a read-only view)."""
        return self._take(self._uniform, n)


# --------------------------------------------------------------------------------- vehicle sensors
class ImuSim:
    """IMU at a lever arm from the CoG: specific force and angular rate with noise and constant biases.

    For planar motion with yaw rate ``r`` and yaw acceleration ``r_dot`` the specific force at the lever arm
    ``(lx, ly, lz)`` is the CoG's plus the rigid-body terms ``alpha x l + omega x (omega x l)``::

        ax_imu = ax - r^2 lx - r_dot ly
        ay_imu = ay - r^2 ly + r_dot lx
        az_imu = g

    The biases are drawn once per instance (random sign, magnitude from the params) and exposed as
    ``accel_bias_mps2`` / ``gyro_bias_radps``.
    """

    def __init__(self, params: ImuParams, seed: int = 0) -> None:
        """Args:
        params: IMU noise, bias, lever arm, dropout.
        seed: seed of the model's random generator.
        """
        self.params = params
        self._rng = np.random.default_rng(seed)
        signs = self._rng.choice((-1.0, 1.0), size=6)
        self.accel_bias_mps2: tuple[float, float, float] = tuple(  # type: ignore[assignment]
            float(v) for v in signs[:3] * params.accel_bias_mps2
        )
        self.gyro_bias_radps: tuple[float, float, float] = tuple(  # type: ignore[assignment]
            float(v) for v in signs[3:] * params.gyro_bias_radps
        )
        lever = tuple(float(v) for v in params.lever_arm_m)
        if len(lever) != 3 or not all(math.isfinite(v) for v in lever):
            raise ValueError(f"imu.lever_arm_m must be 3 finite numbers [m], got {params.lever_arm_m!r}")
        self._lever = lever
        self._last: tuple[float, float] | None = None  # (stamp, yaw rate) of the previous sample
        self._noise: list[float] = []
        self._k = 0

    def sample(self, snap: DynamicsSnapshot, stamp: float) -> Imu | None:
        """One IMU sample captured at ``stamp``.

        Args:
            snap: the dynamics at ``stamp``.
            stamp: capture time [s].

        Returns:
            The measurement, or None when the sample is dropped or the snapshot is not finite.
        """
        p = self.params
        r = float(snap.yaw_rate)
        ax, ay = float(snap.ax), float(snap.ay)
        if not (math.isfinite(r) and math.isfinite(ax) and math.isfinite(ay)):
            log.warning("imu: non-finite dynamics snapshot at t=%.3f, sample skipped", stamp)
            return None
        r_dot = getattr(snap, "yaw_accel", None)
        if r_dot is None or not math.isfinite(float(r_dot)):
            last = self._last
            r_dot = (r - last[1]) / (stamp - last[0]) if last is not None and stamp - last[0] > 1e-9 else 0.0
        self._last = (stamp, r)
        if p.dropout > 0.0 and self._rng.random() < p.dropout:
            return None
        lx, ly, _ = self._lever
        if self._k + 6 > len(self._noise):  # noise in blocks: one numpy call per 1024 samples
            self._noise = self._rng.standard_normal(6144).tolist()
            self._k = 0
        k = self._k
        self._k = k + 6
        n0, n1, n2, n3, n4, n5 = self._noise[k : k + 6]
        ba, bg = self.accel_bias_mps2, self.gyro_bias_radps
        sa, sg = p.accel_noise_mps2, p.gyro_noise_radps
        return Imu(
            stamp,
            ax - r * r * lx - r_dot * ly + ba[0] + sa * n0,
            ay - r * r * ly + r_dot * lx + ba[1] + sa * n1,
            GRAVITY_MPS2 + ba[2] + sa * n2,
            bg[0] + sg * n3,
            bg[1] + sg * n4,
            r + bg[2] + sg * n5,
        )


class WheelSpeedSim:
    """Wheel speeds [rpm] with Gaussian noise, clipped to the VCU's range ``[0, max_rpm]``.

    A wheel at rest reads exactly 0 (no encoder pulses).
    """

    def __init__(self, params: WheelParams, seed: int = 0) -> None:
        """Args:
        params: noise, range, dropout.
        seed: seed of the model's random generator.
        """
        self.params = params
        self._rng = np.random.default_rng(seed)
        self._noise: list[float] = []
        self._k = 0

    def sample(self, snap: DynamicsSnapshot, stamp: float) -> WheelSpeeds | None:
        """One wheel-speed sample captured at ``stamp``.

        Args:
            snap: the dynamics at ``stamp`` (``wheel_rpm``: fl, fr, rl, rr [rpm]).
            stamp: capture time [s].

        Returns:
            The measurement, or None when dropped or the snapshot is not finite.
        """
        p = self.params
        rpm = [float(v) for v in snap.wheel_rpm]
        if len(rpm) != 4 or not all(math.isfinite(v) for v in rpm):
            log.warning("wheels: bad wheel_rpm %r at t=%.3f, sample skipped", snap.wheel_rpm, stamp)
            return None
        if p.dropout > 0.0 and self._rng.random() < p.dropout:
            return None
        n = self._noise
        if self._k + 4 > len(n):  # draw the noise in blocks: one numpy call per 1024 samples, not per sample
            n = self._noise = (self._rng.standard_normal(4096) * p.noise_rpm).tolist()
            self._k = 0
        k = self._k
        self._k = k + 4
        hi = p.max_rpm
        out = [0.0 if v == 0.0 else min(max(v + n[k + i], 0.0), hi) for i, v in enumerate(rpm)]
        return WheelSpeeds(stamp, out[0], out[1], out[2], out[3])


class SteeringSim:
    """Road-wheel steering angle with a constant bias and Gaussian noise."""

    def __init__(self, params: SteeringSensorParams, seed: int = 0) -> None:
        """Args:
        params: noise, bias, dropout.
        seed: seed of the model's random generator.
        """
        self.params = params
        self._rng = np.random.default_rng(seed)

    def sample(self, snap: DynamicsSnapshot, stamp: float) -> SteeringAngle | None:
        """One steering sample captured at ``stamp``.

        Args:
            snap: the dynamics at ``stamp`` (``steer_rad``).
            stamp: capture time [s].

        Returns:
            The measurement, or None when dropped or the snapshot is not finite.
        """
        p = self.params
        steer = float(snap.steer_rad)
        if not math.isfinite(steer):
            log.warning("steering: non-finite steer_rad at t=%.3f, sample skipped", stamp)
            return None
        if p.dropout > 0.0 and self._rng.random() < p.dropout:
            return None
        return SteeringAngle(stamp, steer + p.bias_rad + p.noise_rad * float(self._rng.standard_normal()))


# ------------------------------------------------------------------------------------------- LiDAR
class LidarSim:
    """Ray-casting LiDAR against the flat ground and every cone's frustum.

    The rays form a regular azimuth x elevation grid (``h_fov_deg`` x ``v_fov_deg`` at ``h_res_deg`` x
    ``v_res_deg``, centred on ``v_center_deg``), mounted at ``params.pose`` in base_link. Ground returns are
    the same for every scan on flat ground and are computed once; per scan, each cone in range only tests the
    rays of its angular window (indexed straight from the grid), with an exact ray-frustum intersection
    (side and top cap), and each ray keeps its nearest hit. Rays that hit nothing within ``max_range_m``
    give no return. Each return gets range noise along its ray (plus ground roughness, which grows as
    ``roughness / |sin(grazing angle)|``) and is dropped with probability ``dropout``.

    ``intensity`` is a reflectivity in [0, 1]: the surface's reflectivity times ``0.35 + 0.65 cos(incidence)``
    with multiplicative noise; asphalt ~0.12, cone bodies 0.3..0.55, white stripes 0.9, the yellow cone's black
    stripe 0.06.

    Points are float32 in the lidar frame (x forward, y left, z up), in row-major grid order (elevation rows
    from the lowest up, azimuth from right to left).
    """

    def __init__(self, params: LidarParams, cones_xy: np.ndarray, colors: np.ndarray, seed: int = 0) -> None:
        """Args:
        params: field of view, resolution, mounting pose, noise.
        cones_xy: (N, 2) cone positions [m], map frame.
        colors: (N,) ConeColor values.
        seed: seed of the model's random generator.

        Raises:
            ValueError: on bad cones or a sensor mounted at or below the ground.
        """
        self.params = params
        self._xy, self._colors = check_cones(cones_xy, colors)
        self._rng = np.random.default_rng(seed)
        self._pool = _NoisePool(self._rng)

        # per-cone shape
        shapes = [cone_shape(c) for c in self._colors]
        self._r0 = np.array([s.base_radius_m for s in shapes], dtype=np.float64)
        r1 = np.array([s.top_radius_m for s in shapes], dtype=np.float64)
        self._h = np.array([s.height_m for s in shapes], dtype=np.float64)
        self._r1 = r1
        self._k = (self._r0 - r1) / self._h  # radius lost per metre of height
        self._z_apex = self._r0 / self._k
        stripes = np.full((len(shapes), 2, 2), -1.0)
        for i, s in enumerate(shapes):
            for j, band in enumerate(s.stripes_m[:2]):
                stripes[i, j] = band
        self._stripes = stripes
        self._refl_body = np.array([BODY_REFLECTIVITY[ConeColor(int(c))] for c in self._colors])
        self._refl_stripe = np.array([STRIPE_REFLECTIVITY[ConeColor(int(c))] for c in self._colors])

        # ray grid
        self.n_cols = max(1, int(round(params.h_fov_deg / params.h_res_deg)))
        self.n_rows = max(1, int(round(params.v_fov_deg / params.v_res_deg)))
        self._full_circle = params.h_fov_deg >= 360.0 - 1e-6
        self._dh = math.radians(params.h_fov_deg) / self.n_cols
        self._dv = math.radians(params.v_fov_deg) / self.n_rows
        self._az0 = -math.pi if self._full_circle else -0.5 * math.radians(params.h_fov_deg)
        self._el0 = math.radians(params.v_center_deg - 0.5 * params.v_fov_deg)
        az = self._az0 + (np.arange(self.n_cols) + 0.5) * self._dh
        el = self._el0 + (np.arange(self.n_rows) + 0.5) * self._dv
        ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
        d_lidar = np.stack(
            (
                ce * np.cos(az)[None, :],
                ce * np.sin(az)[None, :],
                np.broadcast_to(se, (self.n_rows, self.n_cols)),
            ),
            axis=-1,
        ).reshape(-1, 3)
        self.T_base_lidar = pose_matrix(params.pose)
        R = self.T_base_lidar[:3, :3]
        self._R_base_lidar = R
        self._o_base = self.T_base_lidar[:3, 3].copy()
        if self._o_base[2] <= 0.0:
            raise ValueError(f"lidar.pose z must be above the ground (> 0 m), got {self._o_base[2]}")
        self._d_lidar32 = np.ascontiguousarray(d_lidar, dtype=np.float32)
        self._d_rows = self._d_lidar32.view(np.dtype((np.void, 12))).ravel()
        self._d_base = d_lidar @ R.T  # (n_rays, 3) float64

        # ground returns (flat ground, constant for every scan)
        dz = self._d_base[:, 2]
        down = dz < -1e-9
        t_ground = np.full(dz.shape, np.inf)
        t_ground[down] = self._o_base[2] / -dz[down]
        t_ground[t_ground > params.max_range_m] = np.inf
        self._t_ground = t_ground.astype(np.float32)
        cos_inc = np.clip(-dz, 0.0, 1.0)
        self._i_ground = (params.ground_reflectivity * (0.35 + 0.65 * cos_inc)).astype(np.float32)
        sig_rough = params.ground_roughness_m / np.maximum(cos_inc, 1e-3)
        self._sig_ground = np.sqrt(params.range_noise_m**2 + sig_rough**2).astype(np.float32)

    @property
    def n_rays(self) -> int:
        """Number of rays of one scan."""
        return self.n_rows * self.n_cols

    def ray_directions(self) -> np.ndarray:
        """(n_rays, 3) float32 unit ray directions in the lidar frame, row-major (elevation, azimuth)."""
        return self._d_lidar32.copy()

    def scan(self, x: float, y: float, yaw: float, stamp: float) -> PointCloud:
        """One scan from the car pose.

        Args:
            x, y, yaw: pose of base_link in the map frame [m, m, rad].
            stamp: capture time [s].

        Returns:
            The point cloud (points (M, 3) float32 and intensity (M,) float32, lidar frame); empty for a
            non-finite pose.
        """
        p = self.params
        if not _finite_pose(x, y, yaw):
            log.warning("lidar: non-finite pose at t=%.3f, empty scan", stamp)
            return PointCloud(stamp, np.zeros((0, 3), np.float32), np.zeros(0, np.float32))
        t = self._t_ground.copy()
        inten = self._i_ground.copy()
        sigma = self._sig_ground.copy()
        hit = self._cast_cones(x, y, yaw)
        if hit is not None:
            flat, t_hit, i_hit = hit
            np.minimum.at(t, flat, t_hit)
            won = t_hit == t[flat]
            fw = flat[won]
            inten[fw] = i_hit[won]
            sigma[fw] = p.range_noise_m
        sel = np.flatnonzero((t <= p.max_range_m) & (t >= p.min_range_m))
        if p.dropout > 0.0:
            sel = sel[self._pool.uniform(sel.size) >= p.dropout]
        m = sel.size
        r = np.take(t, sel) + self._pool.normal(m) * np.take(sigma, sel)
        # gather the (x, y, z) rows as 12-byte records (much faster than 2-D fancy indexing), scale in 1-D
        points = np.take(self._d_rows, sel).view(np.float32).reshape(m, 3)
        points.reshape(-1)[:] *= np.repeat(r, 3)
        i_out = np.take(inten, sel)
        if p.intensity_noise > 0.0:
            i_out = np.clip(i_out * (1.0 + p.intensity_noise * self._pool.normal(m)), 0.0, 1.0)
        return PointCloud(stamp, points, i_out.astype(np.float32, copy=False))

    def _cast_cones(self, x: float, y: float, yaw: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Ray-frustum hits of every cone in range: (flat ray index, range [m], intensity), or None."""
        p = self.params
        if self._xy.shape[0] == 0:
            return None
        o = self._o_base
        c_base = map_to_base(self._xy, x, y, yaw)
        rel = c_base - o[:2]
        dist = np.hypot(rel[:, 0], rel[:, 1])
        r0 = self._r0
        near = np.flatnonzero((dist < p.max_range_m + r0) & (dist > 1.5 * r0 + 0.05))
        if near.size == 0:
            return None
        # angular window of each cone from its bounding box corners, in the lidar frame
        sx = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0])
        sy = np.array([-1.0, -1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0])
        sz = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0])
        rn, hn = r0[near, None], self._h[near, None]
        corners = np.stack(
            (rel[near, 0, None] + sx * rn, rel[near, 1, None] + sy * rn, sz * hn - o[2]), axis=-1
        )  # (m, 8, 3) base-aligned, relative to the sensor
        cl = corners @ self._R_base_lidar  # into the lidar frame
        centre = (
            np.stack((rel[near, 0], rel[near, 1], 0.5 * self._h[near] - o[2]), axis=-1) @ self._R_base_lidar
        )
        az_c = np.arctan2(centre[:, 1], centre[:, 0])
        daz = np.arctan2(cl[..., 1], cl[..., 0]) - az_c[:, None]
        daz = (daz + math.pi) % (2.0 * math.pi) - math.pi
        el = np.arctan2(cl[..., 2], np.hypot(cl[..., 0], cl[..., 1]))
        c0 = np.ceil((az_c + daz.min(axis=1) - self._az0) / self._dh - 0.5).astype(np.int64)
        c1 = np.floor((az_c + daz.max(axis=1) - self._az0) / self._dh - 0.5).astype(np.int64)
        r0w = np.ceil((el.min(axis=1) - self._el0) / self._dv - 0.5).astype(np.int64)
        r1w = np.floor((el.max(axis=1) - self._el0) / self._dv - 0.5).astype(np.int64)
        if not self._full_circle:
            c0 = np.maximum(c0, 0)
            c1 = np.minimum(c1, self.n_cols - 1)
        r0w = np.maximum(r0w, 0)
        r1w = np.minimum(r1w, self.n_rows - 1)
        ok = (c1 >= c0) & (r1w >= r0w)
        if not np.any(ok):
            return None
        near, c0, c1, r0w, r1w = near[ok], c0[ok], c1[ok], r0w[ok], r1w[ok]
        ncol = c1 - c0 + 1
        size = (r1w - r0w + 1) * ncol
        total = int(size.sum())
        which = np.repeat(np.arange(near.size), size)
        local = np.arange(total) - np.repeat(np.cumsum(size) - size, size)
        ncol_w = ncol[which]
        rows = r0w[which] + local // ncol_w
        cols = c0[which] + local % ncol_w
        if self._full_circle:
            cols %= self.n_cols
        flat = rows * self.n_cols + cols
        cone = near[which]

        # exact ray-frustum intersection in base_link, relative to each cone's base centre
        d = self._d_base[flat]
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        ox, oy = -rel[cone, 0], -rel[cone, 1]
        oz = o[2]
        k2 = self._k[cone] ** 2
        w = self._z_apex[cone] - oz
        h = self._h[cone]
        a = dx * dx + dy * dy - k2 * dz * dz
        b = 2.0 * (ox * dx + oy * dy + k2 * w * dz)
        c = ox * ox + oy * oy - k2 * w * w
        disc = b * b - 4.0 * a * c
        good = (disc >= 0.0) & (np.abs(a) > 1e-12)
        sq = np.sqrt(np.where(good, disc, 0.0))
        inv2a = np.where(good, 0.5 / np.where(good, a, 1.0), 0.0)
        ta = (-b - sq) * inv2a
        tb = (-b + sq) * inv2a
        t_lo, t_hi = np.minimum(ta, tb), np.maximum(ta, tb)
        z_lo, z_hi = oz + t_lo * dz, oz + t_hi * dz
        ok_lo = good & (t_lo > 0.0) & (z_lo >= 0.0) & (z_lo <= h)
        ok_hi = good & (t_hi > 0.0) & (z_hi >= 0.0) & (z_hi <= h)
        t_side = np.where(ok_lo, t_lo, np.where(ok_hi, t_hi, np.inf))
        # top cap (a small disc at the tip, seen from above)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_cap = (h - oz) / dz
        qx, qy = ox + t_cap * dx, oy + t_cap * dy
        ok_cap = (dz < 0.0) & (t_cap > 0.0) & (qx * qx + qy * qy <= self._r1[cone] ** 2)
        on_cap = ok_cap & (t_cap < t_side)
        t_hit = np.where(on_cap, t_cap, t_side)
        keep = np.isfinite(t_hit)
        if not np.any(keep):
            return None
        flat, cone, t_hit, on_cap = flat[keep], cone[keep], t_hit[keep], on_cap[keep]
        dx, dy, dz, ox, oy = dx[keep], dy[keep], dz[keep], ox[keep], oy[keep]
        # surface normal (gradient of x^2 + y^2 - k^2 (z_apex - z)^2) and the stripe bands for intensity
        qx, qy, qz = ox + t_hit * dx, oy + t_hit * dy, oz + t_hit * dz
        nz = k2[keep] * (self._z_apex[cone] - qz)
        nrm = np.sqrt(qx * qx + qy * qy + nz * nz)
        cos_side = np.abs(qx * dx + qy * dy + nz * dz) / np.maximum(nrm, 1e-12)
        cos_inc = np.where(on_cap, np.abs(dz), cos_side)
        st = self._stripes[cone]
        in_stripe = ((qz >= st[:, 0, 0]) & (qz <= st[:, 0, 1])) | ((qz >= st[:, 1, 0]) & (qz <= st[:, 1, 1]))
        refl = np.where(in_stripe & ~on_cap, self._refl_stripe[cone], self._refl_body[cone])
        i_hit = (refl * (0.35 + 0.65 * cos_inc)).astype(np.float32)
        return flat, t_hit.astype(np.float32), i_hit


# ---------------------------------------------------------------------------------- ideal perception
class IdealPerception:
    """fssim-style cone sensor: the true cones in range and field of view, with noise and errors.

    Noise model, per reported cone at true range ``r`` and bearing ``b`` (from base_link)::

        sigma_r = range_noise_m * max(r, 1 m) / range_noise_ref_m       (grows linearly with range)
        sigma_b = bearing_noise_rad                                      (lateral error grows with range)
        r_meas = r + sigma_r n1,  b_meas = b + sigma_b n2
        cov = J diag(sigma_r^2, sigma_b^2) J^T,  J = d(x, y)/d(r, b) at the measurement

    Each visible cone is missed with ``miss_prob``. Its colour is reported UNKNOWN beyond ``color_range_m`` or
    with ``color_error_prob``; blue and yellow are swapped with ``color_swap_prob``. ``color_prob`` is
    ``1 - color_swap_prob`` for a reported colour and 0 for UNKNOWN. With ``occlusion`` a cone whose centre
    bearing lies behind a nearer cone's silhouette is not reported. ``false_positive_rate`` spurious cones
    (Poisson mean per call) appear uniformly over the field of view's area, colour UNKNOWN.
    """

    def __init__(
        self, params: IdealPerceptionParams, cones_xy: np.ndarray, colors: np.ndarray, seed: int = 0
    ) -> None:
        """Args:
        params: range, field of view, noise and error rates.
        cones_xy: (N, 2) cone positions [m], map frame.
        colors: (N,) ConeColor values.
        seed: seed of the model's random generator.
        """
        self.params = params
        xy, self._colors = check_cones(cones_xy, colors)
        self._cx = xy[:, 0].copy()
        self._cy = xy[:, 1].copy()
        self._radius = np.array([cone_shape(c).base_radius_m for c in self._colors])
        self._rng = np.random.default_rng(seed)

    def detect(self, x: float, y: float, yaw: float, stamp: float) -> ConeDetections:
        """The cones seen from the car pose.

        Args:
            x, y, yaw: pose of base_link in the map frame [m, m, rad].
            stamp: capture time [s].

        Returns:
            Detections in base_link (source ``ideal``); empty for a non-finite pose.
        """
        p = self.params
        if not _finite_pose(x, y, yaw):
            log.warning("ideal perception: non-finite pose at t=%.3f, no detections", stamp)
            return ConeDetections.empty(stamp, "ideal")
        rng = self._rng
        c, s = math.cos(yaw), math.sin(yaw)
        dx = self._cx - x
        dy = self._cy - y
        xb = c * dx + s * dy
        yb = c * dy - s * dx
        r2 = xb * xb + yb * yb
        half_fov = math.radians(p.fov_deg) * 0.5
        in_range = (r2 <= p.max_range_m**2) & (r2 >= p.min_range_m**2)
        if half_fov < math.pi:
            # |atan2(yb, xb)| <= half_fov without the atan2 of every cone
            if half_fov <= 0.5 * math.pi:
                in_range &= (xb > 0.0) & (np.abs(yb) <= xb * math.tan(half_fov))
            else:
                in_range &= (xb > 0.0) | (np.abs(yb) >= -xb * math.tan(math.pi - half_fov))
        idx = np.flatnonzero(in_range)
        r = np.sqrt(r2[idx])
        b = np.arctan2(yb[idx], xb[idx])
        if p.occlusion and idx.size > 1:
            keep = self._unoccluded(r, b, self._radius[idx])
            idx, r, b = idx[keep], r[keep], b[keep]
        if p.miss_prob > 0.0 and idx.size:
            keep = rng.random(idx.size) >= p.miss_prob
            idx, r, b = idx[keep], r[keep], b[keep]
        m = idx.size
        colors = self._colors[idx].copy()
        n_fp = int(rng.poisson(p.false_positive_rate)) if p.false_positive_rate > 0.0 else 0
        if n_fp:
            lo = max(p.min_range_m, 0.5)
            r_fp = np.sqrt(rng.uniform(lo * lo, p.max_range_m**2, n_fp))
            b_fp = rng.uniform(-min(half_fov, math.pi), min(half_fov, math.pi), n_fp)
            r = np.concatenate((r, r_fp))
            b = np.concatenate((b, b_fp))
            colors = np.concatenate((colors, np.zeros(n_fp, np.int8)))
        n = r.size
        if n == 0:
            return ConeDetections.empty(stamp, "ideal")
        sig_r = p.range_noise_m * np.maximum(r, 1.0) / p.range_noise_ref_m
        noise = rng.standard_normal((2, n))
        r_m = np.maximum(r + sig_r * noise[0], 0.0)
        b_m = b + p.bearing_noise_rad * noise[1]
        cb, sb = np.cos(b_m), np.sin(b_m)
        xy = np.stack((r_m * cb, r_m * sb), axis=1).astype(np.float32)

        u = rng.random((2, m))
        unknown = (r[:m] > p.color_range_m) | (u[0] < p.color_error_prob)
        if p.color_swap_prob > 0.0:
            swap = (u[1] < p.color_swap_prob) & ~unknown
            col = colors[:m]
            by = swap & ((col == _BLUE) | (col == _YELLOW))
            col[by] = np.where(col[by] == _BLUE, _YELLOW, _BLUE)
        colors[:m][unknown] = _UNKNOWN
        color_prob = np.where(colors == _UNKNOWN, 0.0, 1.0 - p.color_swap_prob).astype(np.float32)

        # covariance of (x, y) = J diag(sr^2, sb^2) J^T with J = [[cb, -r sb], [sb, r cb]]
        vr = sig_r * sig_r
        vb = (p.bearing_noise_rad * r_m) ** 2
        cov = np.empty((n, 2, 2), np.float32)
        cov[:, 0, 0] = vr * cb * cb + vb * sb * sb
        cov[:, 1, 1] = vr * sb * sb + vb * cb * cb
        cov[:, 0, 1] = cov[:, 1, 0] = (vr - vb) * cb * sb
        return ConeDetections(stamp, xy, colors, color_prob, cov, "ideal")

    @staticmethod
    def _unoccluded(r: np.ndarray, b: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """Mask of cones whose centre bearing is not covered by a nearer cone's silhouette."""
        half = np.arcsin(np.clip(radius / np.maximum(r, 1e-6), 0.0, 1.0))
        db = np.abs((b[:, None] - b[None, :] + math.pi) % (2.0 * math.pi) - math.pi)  # [i, j]
        covered = (r[None, :] < r[:, None]) & (db < half[None, :])
        return ~np.any(covered, axis=1)

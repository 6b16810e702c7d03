"""Typed messages exchanged on the bus.

Every message is a frozen, slotted dataclass with a ``stamp`` (sim or wall time, seconds) and, where the
frame matters, a ``frame`` (``map``, ``base_link``, ``lidar``, ``camera``). Arrays are numpy arrays with the
shapes documented on each field. Messages are never mutated after publishing; arrays inside them are treated
as read-only by every consumer.

Frames:
    map        the track file's frame, x/y on the ground plane, z up  [m]
    base_link  the car: origin at the centre of gravity projected on the ground, x forward, y left, z up
    lidar      the LiDAR sensor frame (x forward, y left, z up), pose in config/sensors.yaml
    camera     OpenCV camera frame (x right, y down, z forward)
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class ConeColor(enum.IntEnum):
    """Cone colours, with the integer values of ft-fsd-path-planning."""

    UNKNOWN = 0
    YELLOW = 1  # right boundary
    BLUE = 2  # left boundary
    ORANGE = 3  # small orange (start / stop zones)
    BIG_ORANGE = 4  # big orange (timekeeping lines)


class Mission(str, enum.Enum):
    """Missions of FS rules T14.10."""

    ACCELERATION = "acceleration"
    SKIDPAD = "skidpad"
    AUTOCROSS = "autocross"
    TRACKDRIVE = "trackdrive"
    EBS_TEST = "ebs_test"
    INSPECTION = "inspection"
    MANUAL = "manual"


class ASState(str, enum.Enum):
    """Autonomous system states of FS rules T14.8, plus manual driving."""

    OFF = "off"
    READY = "ready"
    DRIVING = "driving"
    EMERGENCY = "emergency"
    FINISHED = "finished"
    MANUAL = "manual"


class EBSState(str, enum.Enum):
    """Emergency brake system status, as the ADS-DV VCU reports it."""

    UNAVAILABLE = "unavailable"
    ARMED = "armed"
    TRIGGERED = "triggered"


def _empty(shape: tuple[int, ...], dtype: type = np.float32) -> np.ndarray:
    return np.zeros(shape, dtype=dtype)


# --------------------------------------------------------------------------------------------- sensors
@dataclass(frozen=True, slots=True)
class Imu:
    """IMU sample in the IMU frame (aligned with base_link, at the IMU's lever arm)."""

    stamp: float
    ax_mps2: float
    ay_mps2: float
    az_mps2: float
    wx_radps: float
    wy_radps: float
    wz_radps: float
    frame: str = "imu"


@dataclass(frozen=True, slots=True)
class WheelSpeeds:
    """Wheel speeds as the ADS-DV VCU reports them: wheel [rpm] (0 to 1250) per wheel (fl, fr, rl, rr)."""

    stamp: float
    rpm_fl: float
    rpm_fr: float
    rpm_rl: float
    rpm_rr: float


@dataclass(frozen=True, slots=True)
class SteeringAngle:
    """Measured road-wheel steering angle [rad], positive to the left."""

    stamp: float
    steer_rad: float


@dataclass(frozen=True, slots=True)
class PointCloud:
    """LiDAR scan. ``points`` (N, 3) float32 [m] in ``frame``; ``intensity`` (N,) float32 or empty."""

    stamp: float
    points: np.ndarray
    intensity: np.ndarray = field(default_factory=lambda: _empty((0,)))
    frame: str = "lidar"


@dataclass(frozen=True, slots=True)
class Image:
    """Camera frame. ``data`` (H, W, 3) uint8, BGR (OpenCV order)."""

    stamp: float
    data: np.ndarray
    frame: str = "camera"


# ------------------------------------------------------------------------------------------ perception
@dataclass(frozen=True, slots=True)
class ConeDetections:
    """Cones seen in one sensor cycle.

    Attributes:
        xy: (N, 2) float32 cone positions [m] in ``frame`` (base_link: x forward, y left).
        colors: (N,) int8 ConeColor values.
        color_prob: (N,) float32 probability that ``colors`` is right (1.0 for known colours in ideal mode).
        cov: (N, 2, 2) float32 position covariance [m^2].
        source: "ideal", "lidar", "camera" or "fusion".
    """

    stamp: float
    xy: np.ndarray
    colors: np.ndarray
    color_prob: np.ndarray
    cov: np.ndarray
    source: str = "ideal"
    frame: str = "base_link"

    @staticmethod
    def empty(stamp: float, source: str = "ideal") -> ConeDetections:
        return ConeDetections(
            stamp, _empty((0, 2)), _empty((0,), np.int8), _empty((0,)), _empty((0, 2, 2)), source
        )

    def __len__(self) -> int:
        return int(self.xy.shape[0])


# ------------------------------------------------------------------------------------------ estimation
@dataclass(frozen=True, slots=True)
class VehicleState:
    """Estimated (or true) planar state of the car's base_link in the map frame.

    x, y [m], yaw [rad] in map; vx, vy [m/s] and yaw_rate [rad/s] in base_link; ax [m/s^2] longitudinal.
    ``steer_rad`` is the road-wheel angle. ``valid`` is false when the estimator has diverged.
    """

    stamp: float
    x: float
    y: float
    yaw: float
    vx: float
    vy: float = 0.0
    yaw_rate: float = 0.0
    ax: float = 0.0
    steer_rad: float = 0.0
    valid: bool = True
    frame: str = "map"

    @property
    def speed(self) -> float:
        return float(np.hypot(self.vx, self.vy))


@dataclass(frozen=True, slots=True)
class ConeMap:
    """Cone landmarks in the map frame.

    Attributes:
        xy: (N, 2) float64 [m]; colors: (N,) int8 ConeColor; ids: (N,) int32 landmark ids;
        cov: (N, 2, 2) float64 [m^2]; closed: the loop is closed and the map frozen (localisation mode);
        laps: laps counted from the map.
    """

    stamp: float
    xy: np.ndarray
    colors: np.ndarray
    ids: np.ndarray
    cov: np.ndarray
    closed: bool = False
    laps: int = 0
    frame: str = "map"


# -------------------------------------------------------------------------------------------- planning
@dataclass(frozen=True, slots=True)
class Path:
    """Planned path in ``frame``.

    Attributes:
        xy: (M, 2) float64 path points [m]; curvature: (M,) [1/m]; speed: (M,) target speed [m/s];
        left, right: (K, 2) boundary points [m]; valid: false with ``reason`` when no safe path exists.
        kind: "centerline", "boundary", "raceline" or "mission".
    """

    stamp: float
    xy: np.ndarray
    curvature: np.ndarray
    speed: np.ndarray
    left: np.ndarray = field(default_factory=lambda: _empty((0, 2), np.float64))
    right: np.ndarray = field(default_factory=lambda: _empty((0, 2), np.float64))
    valid: bool = True
    reason: str = ""
    kind: str = "centerline"
    frame: str = "map"


# --------------------------------------------------------------------------------------------- control
@dataclass(frozen=True, slots=True)
class ControlCommand:
    """Actuator request.

    steer_rad: road-wheel steering angle request [rad], + left. torque_nm: total drive torque at the wheels
    [N m], >= 0. brake: service brake request as a fraction of full hydraulic pressure, 0..1 (with a brake
    balance other than the car's own: the total brake force as a fraction of the force at full pressure on
    both axles). target_speed_mps: the speed the controller aims for (for display and logging).
    rear_torque_share: share of ``torque_nm`` on the rear axle, 0..1 (AI2VCU_Drive_F / _R); None: the car's
    fixed split ``VehicleParams.rear_drive_fraction``. brake_front_share: share of the brake force on the
    front axle, 0..1 (HYD_PRESS_F_REQ_pct / HYD_PRESS_R_REQ_pct); None: the car's hydraulic balance
    ``VehicleParams.brake_front_fraction`` (equal pressures). Neither share changes the total.
    """

    stamp: float
    steer_rad: float
    torque_nm: float
    brake: float
    target_speed_mps: float = 0.0
    rear_torque_share: float | None = None
    brake_front_share: float | None = None


# ---------------------------------------------------------------------------------------------- safety
@dataclass(frozen=True, slots=True)
class MissionStatus:
    """The mission layer's view: selected mission, whether it is finished, laps done."""

    stamp: float
    mission: Mission | None
    finished: bool = False
    laps: int = 0


@dataclass(frozen=True, slots=True)
class ASStatus:
    """State of the autonomous system and its EBS.

    ``assi`` is the ASSI light pattern ("off", "yellow", "yellow_flashing", "blue_flashing", "blue"),
    ``buzzer`` whether the emergency buzzer sounds, ``cause`` the reason of the last transition.
    """

    stamp: float
    state: ASState
    mission: Mission | None
    ebs: EBSState
    assi: str = "off"
    buzzer: bool = False
    cause: str = ""
    go: bool = False
    faults: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class VehicleInputs:
    """The car's switches and signals as the VCU (or the sim's VCU emulator) reports them."""

    stamp: float
    asms_on: bool = False
    ts_active: bool = False
    go: bool = False
    res_estop: bool = False
    ebs_armed: bool = True
    brakes_engaged: bool = True
    mission: Mission | None = None
    sdc_closed: bool = True


# ----------------------------------------------------------------------------------------- sim / judge
@dataclass(frozen=True, slots=True)
class JudgeStatus:
    """What the officials see: laps, cones hit, penalties, and the outcome once decided."""

    stamp: float
    laps: int
    lap_times_s: tuple[float, ...]
    cones_hit: int
    off_course: int
    penalty_s: float
    finished: bool = False
    dnf: bool = False
    reason: str = ""
    stopped_in_zone: bool | None = None


@dataclass(frozen=True, slots=True)
class Fault:
    """A fault injected into the simulation (``kind`` as in ``fsd sim --fault``)."""

    stamp: float
    kind: str
    active: bool = True

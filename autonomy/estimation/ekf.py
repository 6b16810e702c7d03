"""Odometry EKF: planar state of the car from IMU, wheel speeds and steering angle.

State vector (9), in the odometry frame (the map frame at start, never corrected by SLAM). The pose
(x, y, yaw) is dead-reckoned from the motion states and carries no covariance (nothing measures it); the
filter's covariance covers the motion states and the biases:

    ====  ========  =======  ====================================================
    idx   name      unit     meaning
    ====  ========  =======  ====================================================
    0     x         m        base_link position in odom
    1     y         m
    2     yaw       rad      heading, counter-clockwise from odom x
    3     vx        m/s      base_link velocity, base_link x (forward)
    4     vy        m/s      base_link velocity, base_link y (left)
    5     r         rad/s    yaw rate
    6     b_gz      rad/s    gyro z bias
    7     b_ax      m/s^2    accelerometer x bias
    8     b_ay      m/s^2    accelerometer y bias
    ====  ========  =======  ====================================================

Choice of model: the IMU **accelerations are inputs** of the prediction and the **gyro is a measurement**.
The prediction integrates planar rigid-body kinematics with RK4 (the kinematic bicycle's pose equations,
with the body velocities driven by the measured accelerations)::

    x'  = vx cos(yaw) - vy sin(yaw)          vx' = a_x + r vy
    y'  = vx sin(yaw) + vy cos(yaw)          vy' = a_y - r vx
    yaw' = r                                  r'  = 0 (random walk), biases random walks

with ``a`` the IMU specific force moved from the IMU's lever arm ``l`` to the CoG and unbiased:
``a_x = ax_imu - b_ax + r^2 l_x + r' l_y``, ``a_y = ay_imu - b_ay + r^2 l_y - r' l_x`` (``r'`` from the
smoothed gyro derivative). Driving the velocities with the accelerometer keeps the prediction good over a
few hundred milliseconds, which is what lets the chi-square gate recognise slipping or locked wheels.

Measurements:

* gyro: ``wz = r + b_gz``;
* wheel speeds (wheel rpm, v = rpm 2 pi / 60 R): the velocity of each wheel's contact point projected on
  the wheel's heading, rear ``vx -+ r t/2``, front ``(vx -+ r t/2) cos d + (vy + r l_f) sin d``, times
  ``1 + slip ratio`` of its axle (the longitudinal force from the accelerometer through the tyre model: the
  wheels of a driven car turn faster than the ground, of a braking one slower); each wheel is gated on its
  own so one slipping wheel is dropped while the others still update;
* steering angle through the single-track model with tyre slip, one constraint per axle: the axle's velocity
  points along its wheels turned by the slip angle, ``vy + l_f r = vx tan(d - alpha_f)`` and
  ``vy - l_r r = -vx tan(alpha_r)``. The slip angles come from the IMU through the tyre model
  (:mod:`autonomy.estimation.tyres`: axle forces from the lateral and yaw accelerations, the friction circle,
  the inverse magic formula) with a standard deviation that grows towards the tyre's peak; an axle beyond
  ``steer_max_utilisation`` of its grip gives no constraint. The kinematic bicycle (zero slip) reads ``vy``
  wrong by ``vx tan(alpha_r)``, over 1 m/s near the limit, which is what made the dead reckoning and the
  controllers drift when the car drove at high grip;
* zero-velocity update: every wheel at (almost) 0 rpm pins ``vx = vy = r = 0`` and stops the process noise
  of the motion states, so the gyro and accelerometer biases settle while the car waits at staging.

Wheel slip: a slip common to all wheels grows with the longitudinal acceleration and is correlated in time,
so the wheel update uses an inflated common-mode variance (the accelerometer carries the speed under hard
acceleration or braking) while the chi-square gate tests against the physical slip level and drops spinning
or locked wheels.

Divergence: the state is not ``valid`` while any of :attr:`OdometryEkf.faults` holds: velocity or yaw-rate
covariance blown up, IMU or wheel data stale, every wheel gated out for ``reject_timeout_s`` (then the speed
is re-anchored on the wheels), a frozen sensor (a noisy sensor repeating a sample exactly
``frozen_samples`` times), or the hold time after a non-finite state was replaced by the last good one.

Implementation: the hot path is hand-written: plain-float RK4 per message, the covariance propagated once
``cov_step_s`` of time has gathered with the analytic Jacobian (10 entries filled in place), one vectorised
update per message solved with LAPACK ``dposv``. filterpy's ``ExtendedKalmanFilter`` was measured at about
2.5 times the cost of this update (its Joseph-form update and general ``predict`` with full matrices and
per-call allocations), too much for 200 Hz inside a 50x-real-time simulation; it is kept as the reference:
:func:`reference_update` runs the same update through it, the tests check both agree and the benchmark
prints both timings.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg.lapack import dposv as _dposv
from scipy.linalg.lapack import dpotrs as _dpotrs
from scipy.special import chdtri

from autonomy.estimation.params import EkfParams
from autonomy.estimation.tyres import AxleSlip, AxleSlipModel
from autonomy.msgs import Imu, SteeringAngle, VehicleState, WheelSpeeds
from autonomy.sim.params import SensorsParams
from autonomy.vehicle.params import VehicleParams

log = logging.getLogger(__name__)

N_STATE = 9
IX, IY, IYAW, IVX, IVY, IR, IBG, IBAX, IBAY = range(N_STATE)
RPM_TO_RADPS = 2.0 * math.pi / 60.0
_DIAG = np.arange(N_STATE) * (N_STATE + 1)


@dataclass
class SensorStats:
    """Counts of one sensor's messages."""

    received: int = 0
    accepted: int = 0
    rejected: int = 0  # gated (per message: at least one component rejected)
    backwards: int = 0  # stamp older than the filter time
    frozen: int = 0
    skipped: int = 0  # not applicable (steering: lateral acceleration beyond the kinematic range)


@dataclass
class EkfStats:
    imu: SensorStats = field(default_factory=SensorStats)
    wheels: SensorStats = field(default_factory=SensorStats)
    steering: SensorStats = field(default_factory=SensorStats)
    wheel_rejected: int = 0  # single wheels gated out
    zupt: int = 0  # zero-velocity updates at standstill
    resets: int = 0
    gaps: int = 0


_NO_SLIP = AxleSlip(0.0, 0.0, 0.0)


def wrap_angle(a: float) -> float:
    """``a`` wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class OdometryEkf:
    """Odometry EKF over (x, y, yaw, vx, vy, r, b_gz, b_ax, b_ay).

    Feed every sensor message in stamp order through :meth:`process` (or the ``update_*`` methods); read
    the estimate with :meth:`state`. A message stamped before the filter time is rejected and logged.

    Args:
        params: EKF settings.
        vehicle: the car (wheelbase, CoG position, track width, tyre radius).
        sensors: sensor settings (noise levels, the IMU lever arm).
        initial_pose: (x [m], y [m], yaw [rad]) at start, in the map frame.
        t0: filter time [s]; None to take the first message's stamp.
    """

    def __init__(
        self,
        params: EkfParams,
        vehicle: VehicleParams,
        sensors: SensorsParams,
        initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        t0: float | None = None,
    ) -> None:
        self.p = params
        self.wheelbase_m = vehicle.wheelbase_m
        self.lf_m = vehicle.lf_m
        self.lr_m = vehicle.lr_m
        self.half_track_m = 0.5 * vehicle.track_m
        self.rpm_to_mps = RPM_TO_RADPS * vehicle.tyre.radius_m
        self.lever_x_m = float(sensors.imu.lever_arm_m[0])
        self.lever_y_m = float(sensors.imu.lever_arm_m[1])
        self.gyro_var = max(sensors.imu.gyro_noise_radps, params.gyro_min_std_radps) ** 2
        self.wheel_var = max(sensors.wheels.noise_rpm * self.rpm_to_mps, params.wheel_min_std_mps) ** 2
        self.steer_noise_rad = sensors.steering.noise_rad
        self.gate_wheel = float(chdtri(1, 1.0 - params.wheel_gate_prob))
        self.gate_gyro = float(chdtri(1, 1.0 - params.gyro_gate_prob))
        self.gate_steer = float(chdtri(1, 1.0 - params.steer_gate_prob))
        self.slip_model = AxleSlipModel(vehicle, params.tyre_force_std_ratio, params.steer_max_utilisation)
        self.kinematic_below_mps = vehicle.kinematic_blend_low_mps
        q = np.zeros(N_STATE)
        q[IVX] = q[IVY] = params.accel_process_std_mps2**2
        q[IR] = params.yaw_accel_process_std_radps2**2
        q[IBG] = params.gyro_bias_walk_radps_rts**2
        q[IBAX] = q[IBAY] = params.accel_bias_walk_mps2_rts**2
        self.stats = EkfStats()
        self.t: float | None = t0
        self.x = np.zeros(N_STATE)
        self.P = np.zeros((N_STATE, N_STATE))
        self._Q = np.diag(q)
        q_still = q.copy()
        q_still[[IX, IY, IYAW, IVX, IVY, IR]] = 0.0
        self._Q_still = np.diag(q_still)
        self._still = False
        self._F = np.eye(N_STATE)
        self._F_idx = np.array(
            [IVX * N_STATE + j for j in (IVX, IVY, IR, IBAX, IBAY)]
            + [IVY * N_STATE + j for j in (IVX, IVY, IR, IBAX, IBAY)]
        )
        self._cov_dt = 0.0
        self._n_updates = 0
        self._H_wheels = np.zeros((4, N_STATE))
        self._H_wheels[2, IVX] = self._H_wheels[3, IVX] = 1.0
        self._H_wheels_idx = np.array(
            [0 * N_STATE + IVX, 0 * N_STATE + IVY, 0 * N_STATE + IR, 1 * N_STATE + IVX, 1 * N_STATE + IVY]
            + [1 * N_STATE + IR, 2 * N_STATE + IR, 3 * N_STATE + IR]
        )
        self._ones4 = np.ones((4, 4))
        self._axles4 = np.kron(np.eye(2), np.ones((2, 2)))
        self._eye4 = np.eye(4)
        self._H_steer = np.zeros((2, N_STATE))
        self._H_steer[0, IVY] = self._H_steer[1, IVY] = 1.0
        self._H_steer[0, IR] = vehicle.lf_m
        self._H_steer[1, IR] = -vehicle.lr_m
        self._R_steer = np.zeros((2, 2))
        self._H_zupt = np.zeros((3, N_STATE))
        self._H_zupt[0, IVX] = self._H_zupt[1, IVY] = self._H_zupt[2, IR] = 1.0
        self._R_zupt = np.diag(
            [params.zupt_vel_std_mps**2, params.zupt_vel_std_mps**2, params.zupt_yaw_rate_std_radps**2]
        )
        self.gate_zupt = float(chdtri(3, 1.0 - params.wheel_gate_prob))
        self._reset_state(initial_pose)
        # inputs (held between IMU samples) and sensor bookkeeping
        self._ax_mps2 = 0.0
        self._ay_mps2 = 0.0
        self._wz_prev: float | None = None
        self._t_imu_prev: float | None = None
        self._yaw_accel_radps2 = 0.0
        self.steer_rad = 0.0
        self._t_last_imu: float | None = None
        self._t_last_wheels: float | None = None
        self._t_wheel_accept: float | None = None
        self._imu_prev: tuple[float, ...] | None = None
        self._imu_same = 0
        self._wheels_prev: tuple[float, ...] | None = None
        self._wheels_same = 0
        self.imu_frozen = False
        self.wheels_frozen = False
        # a noisy sensor never repeats a sample exactly; a noise-free (simulated) one may
        self._imu_noisy = sensors.imu.accel_noise_mps2 > 0.0 or sensors.imu.gyro_noise_radps > 0.0
        self._wheels_noisy = sensors.wheels.noise_rpm > 0.0
        self._invalid_until = -math.inf
        self._good_x = self.x.copy()
        self._good_P = self.P.copy()
        self._since_snapshot = 0

    # ------------------------------------------------------------------------------------------ state
    def _reset_state(
        self, pose: tuple[float, float, float], velocity: tuple[float, float, float] = (0, 0, 0)
    ) -> None:
        p = self.p
        self.x[:] = 0.0
        self.x[IX], self.x[IY], self.x[IYAW] = float(pose[0]), float(pose[1]), wrap_angle(float(pose[2]))
        self.x[IVX], self.x[IVY], self.x[IR] = velocity
        self.P[:] = 0.0
        self.P.flat[_DIAG] = [
            0.0,
            0.0,
            0.0,
            0.1**2,
            0.1**2,
            0.05**2,
            p.gyro_bias_init_std_radps**2,
            p.accel_bias_init_std_mps2**2,
            p.accel_bias_init_std_mps2**2,
        ]

    def reset(self, pose: tuple[float, float, float], t: float | None = None) -> None:
        """Restart the filter at ``pose`` (standing still), e.g. at staging.

        Args:
            pose: (x [m], y [m], yaw [rad]) in the map frame.
            t: new filter time [s] (None: keep the current one).
        """
        self._reset_state(pose)
        if t is not None:
            self.t = float(t)
        self._cov_dt = 0.0
        self._still = False
        self._good_x = self.x.copy()
        self._good_P = self.P.copy()

    # ------------------------------------------------------------------------------------ prediction
    def _integrate(self, dt: float) -> None:
        """RK4 of the state over ``dt`` with the held IMU inputs; the covariance waits in ``_cov_dt``."""
        x = self.x
        px, py, yaw, vx, vy, r, _, bax, bay = x.tolist()
        lx, ly, rdot = self.lever_x_m, self.lever_y_m, self._yaw_accel_radps2
        ax = self._ax_mps2 - bax + r * r * lx + rdot * ly
        ay = self._ay_mps2 - bay + r * r * ly - rdot * lx
        h = 0.5 * dt
        # RK4 on (x, y, yaw, vx, vy); r is constant over the step
        c1, s1 = math.cos(yaw), math.sin(yaw)
        k1x, k1y, k1u, k1v = vx * c1 - vy * s1, vx * s1 + vy * c1, ax + r * vy, ay - r * vx
        yaw2 = yaw + h * r
        vx2, vy2 = vx + h * k1u, vy + h * k1v
        c2, s2 = math.cos(yaw2), math.sin(yaw2)
        k2x, k2y, k2u, k2v = vx2 * c2 - vy2 * s2, vx2 * s2 + vy2 * c2, ax + r * vy2, ay - r * vx2
        vx3, vy3 = vx + h * k2u, vy + h * k2v
        k3x, k3y, k3u, k3v = vx3 * c2 - vy3 * s2, vx3 * s2 + vy3 * c2, ax + r * vy3, ay - r * vx3
        yaw4 = yaw + dt * r
        vx4, vy4 = vx + dt * k3u, vy + dt * k3v
        c4, s4 = math.cos(yaw4), math.sin(yaw4)
        k4x, k4y, k4u, k4v = vx4 * c4 - vy4 * s4, vx4 * s4 + vy4 * c4, ax + r * vy4, ay - r * vx4
        w = dt / 6.0
        x[:IR] = (
            px + w * (k1x + 2.0 * (k2x + k3x) + k4x),
            py + w * (k1y + 2.0 * (k2y + k3y) + k4y),
            wrap_angle(yaw4),
            vx + w * (k1u + 2.0 * (k2u + k3u) + k4u),
            vy + w * (k1v + 2.0 * (k2v + k3v) + k4v),
        )
        self._cov_dt += dt
        if self._cov_dt >= self.p.cov_step_s:
            self._propagate_cov()

    def transition_jacobian(self, dt: float) -> np.ndarray:
        """(9, 9) ``F = I + A dt + (A dt)^2 / 2`` with the analytic Jacobian ``A`` of the continuous model at
        the current state, pose rows included (the covariance propagation uses only the motion rows)."""
        yaw, vx, vy, r = self.x[IYAW : IR + 1].tolist()
        c, s = math.cos(yaw), math.sin(yaw)
        a1, a2 = -vx * s - vy * c, vx * c - vy * s
        b1, b2 = vy + 2.0 * r * self.lever_x_m, -vx + 2.0 * r * self.lever_y_m
        h = 0.5 * dt * dt
        F = np.eye(N_STATE)
        F[IX, [IYAW, IVX, IVY, IR, IBAX, IBAY]] = (
            a1 * dt,
            c * dt + s * r * h,
            -s * dt + c * r * h,
            (a1 + c * b1 - s * b2) * h,
            -c * h,
            s * h,
        )
        F[IY, [IYAW, IVX, IVY, IR, IBAX, IBAY]] = (
            a2 * dt,
            s * dt - c * r * h,
            c * dt + s * r * h,
            (a2 + s * b1 + c * b2) * h,
            -s * h,
            -c * h,
        )
        F[IYAW, IR] = dt
        F[IVX, [IVX, IVY, IR, IBAX, IBAY]] = (1.0 - r * r * h, r * dt, b1 * dt + r * b2 * h, -dt, -r * h)
        F[IVY, [IVX, IVY, IR, IBAX, IBAY]] = (-r * dt, 1.0 - r * r * h, b2 * dt - r * b1 * h, r * h, -dt)
        return F

    def _propagate_cov(self) -> None:
        """P <- F P F^T + Q dt over the accumulated time, for the motion states (vx, vy, r, biases).

        The pose (x, y, yaw) is dead-reckoned and carries no covariance: nothing measures it, and its
        cross-covariances, linearised along a long drive, would let a bias update at a stop move the pose by
        decimetres. The motion states do not depend on the pose, so dropping its rows changes nothing else.
        The motion rows of F are those of :meth:`transition_jacobian` (10 entries filled in place).
        """
        dt = self._cov_dt
        if dt <= 0.0:
            return
        self._cov_dt = 0.0
        vx, vy, r = self.x[IVX : IR + 1].tolist()
        b1, b2 = vy + 2.0 * r * self.lever_x_m, -vx + 2.0 * r * self.lever_y_m
        h = 0.5 * dt * dt
        F = self._F
        F.put(
            self._F_idx,
            (
                # row vx: columns vx, vy, r, b_ax, b_ay
                1.0 - r * r * h,
                r * dt,
                b1 * dt + r * b2 * h,
                -dt,
                -r * h,
                # row vy: columns vx, vy, r, b_ax, b_ay
                -r * dt,
                1.0 - r * r * h,
                b2 * dt - r * b1 * h,
                r * h,
                -dt,
            ),
        )
        P = F @ self.P @ F.T
        P += (self._Q_still if self._still else self._Q) * dt
        self.P = P

    def predict(self, t: float) -> bool:
        """Move the filter to time ``t`` [s]. Returns False (and changes nothing) if ``t`` is in the past."""
        if self.t is None:
            self.t = float(t)
            return True
        dt = float(t) - self.t
        if dt < -1e-9:
            return False
        if dt <= 0.0:
            return True
        if dt > self.p.max_gap_s:
            self.stats.gaps += 1
            log.warning("EKF: %.3f s without sensor data before t=%.3f", dt, t)
        n = max(1, math.ceil(dt / self.p.substep_s - 1e-9))
        n = min(n, 200)
        h = dt / n
        for _ in range(n):
            self._integrate(h)
        self.t = float(t)
        return True

    def _begin(self, stamp: float, stats: SensorStats, what: str) -> bool:
        stats.received += 1
        if not math.isfinite(stamp):
            stats.backwards += 1
            log.warning("EKF: %s message with a non-finite stamp rejected", what)
            return False
        if not self.predict(stamp):
            stats.backwards += 1
            if stats.backwards <= 10 or stats.backwards % 1000 == 0:
                log.warning(
                    "EKF: %s stamp %.4f is before the filter time %.4f: rejected (%d so far)",
                    what,
                    stamp,
                    self.t,
                    stats.backwards,
                )
            return False
        return True

    # -------------------------------------------------------------------------------------- updates
    def _update(
        self,
        H: np.ndarray,
        y: np.ndarray,
        R: np.ndarray,
        gate: float,
        joint: bool,
        gate_var_delta: float = 0.0,
    ) -> list[bool]:
        """Gated EKF update with measurement covariance ``R`` (m, m). Returns which rows were accepted.

        With ``joint`` the whole vector passes or fails one chi-square test; otherwise each row is gated on
        its own (against its marginal innovation variance plus ``gate_var_delta``) and the accepted rows
        update together.
        """
        if self._cov_dt > 0.0:
            self._propagate_cov()
        PHt = self.P @ H.T
        S = H @ PHt
        S += R
        if joint:
            chol, sol, info = _dposv(S, y)
            accept = info == 0 and float(y @ sol) <= gate
            ok = [accept] * y.shape[0]
            if not accept:
                return ok
            Kt, info = _dpotrs(chol, PHt.T)
        else:
            ok = [
                yi * yi <= gate * (si + gate_var_delta)
                for yi, si in zip(y.tolist(), S.diagonal().tolist(), strict=True)
            ]
            if not any(ok):
                return ok
            if not all(ok):
                sub = [i for i, o in enumerate(ok) if o]
                PHt = PHt[:, sub]
                S = S[np.ix_(sub, sub)]
                y = y[sub]
            _, Kt, info = _dposv(S, PHt.T)
        if info != 0:
            return [False] * len(ok)
        self.x += y @ Kt
        self.P -= PHt @ Kt
        self._n_updates += 1
        if self._n_updates % 16 == 0:
            self.P = 0.5 * (self.P + self.P.T)
        return ok

    def set_axle_split(self, rear_drive_share: float | None, brake_front_share: float | None) -> None:
        """The axle split the actuators apply now (from the gated command), for the tyre slip model.

        Args:
            rear_drive_share: rear share of the drive torque; brake_front_share: front share of the brake
                force; None: the car's fixed split.
        """
        self.slip_model.set_split(rear_drive_share, brake_front_share)

    def update_imu(self, msg: Imu) -> bool:
        """Take one IMU sample: predict to its stamp, hold its accelerations as inputs, update the gyro.

        Returns True if the sample was used.
        """
        st = self.stats.imu
        if not self._begin(msg.stamp, st, "IMU"):
            return False
        vals = (msg.ax_mps2, msg.ay_mps2, msg.az_mps2, msg.wx_radps, msg.wy_radps, msg.wz_radps)
        if not all(math.isfinite(v) for v in vals):
            st.rejected += 1
            log.warning("EKF: non-finite IMU sample at t=%.3f rejected", msg.stamp)
            return False
        self._imu_same = self._imu_same + 1 if vals == self._imu_prev else 0
        self._imu_prev = vals
        frozen = self._imu_noisy and self._imu_same >= self.p.frozen_samples
        if frozen != self.imu_frozen:
            log.warning(
                "EKF: IMU %s at t=%.3f", "frozen (identical samples)" if frozen else "alive again", msg.stamp
            )
            self.imu_frozen = frozen
        if frozen:
            st.frozen += 1
            self._ax_mps2 = self._ay_mps2 = 0.0
            self._yaw_accel_radps2 = 0.0
            return False
        self._t_last_imu = msg.stamp
        wz = msg.wz_radps
        if self._wz_prev is not None and self._t_imu_prev is not None and msg.stamp > self._t_imu_prev:
            dt = msg.stamp - self._t_imu_prev
            raw = (wz - self._wz_prev) / dt
            a = dt / (self.p.yaw_accel_smoothing_s + dt)
            self._yaw_accel_radps2 += a * (raw - self._yaw_accel_radps2)
        if self._t_imu_prev is not None:
            self.slip_model.update_load_transfer(self.longitudinal_accel_mps2(), msg.stamp - self._t_imu_prev)
        self._wz_prev, self._t_imu_prev = wz, msg.stamp
        self._ax_mps2, self._ay_mps2 = msg.ax_mps2, msg.ay_mps2
        if self._cov_dt > 0.0:
            self._propagate_cov()
        P = self.P
        PHt = P[:, IR] + P[:, IBG]
        s = float(PHt[IR]) + float(PHt[IBG]) + self.gyro_var
        y = wz - float(self.x[IR]) - float(self.x[IBG])
        if y * y > self.gate_gyro * s:
            st.rejected += 1
            return False
        K = PHt * (1.0 / s)
        self.x += K * y
        P -= np.multiply.outer(K, PHt)
        st.accepted += 1
        self._after_update()
        return True

    def wheel_model(
        self, x: np.ndarray, steer_rad: float, slip_front: float = 0.0, slip_rear: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Predicted wheel speeds (fl, fr, rl, rr) [m/s] and their Jacobian (4, 9) at state ``x``.

        Each wheel turns at its contact point's ground speed along the wheel times ``1 + slip`` (the axle's
        longitudinal slip ratio, + driving). The front wheels' ``vy sin(d)`` term is in the prediction but not
        in the Jacobian: a difference of front and rear slip (drive or brake split) would otherwise be read as
        lateral velocity, amplified by ``1 / sin(d)``; vy comes from the accelerometer and the steering
        constraint instead.
        """
        vx, vy, r = x[IVX : IR + 1].tolist()
        ht, lf = self.half_track_m, self.lf_m
        c, s = math.cos(steer_rad), math.sin(steer_rad)
        kf, kr = 1.0 + slip_front, 1.0 + slip_rear
        vl, vr, vf = vx - r * ht, vx + r * ht, vy + r * lf
        H = self._H_wheels
        H.put(
            self._H_wheels_idx,
            (kf * c, 0.0, kf * (-ht * c + lf * s), kf * c, 0.0, kf * (ht * c + lf * s), -ht * kr, ht * kr),
        )
        H[2, IVX] = H[3, IVX] = kr
        return np.array((kf * (vl * c + vf * s), kf * (vr * c + vf * s), kr * vl, kr * vr)), H

    def wheel_covariance(self, v_mps: float, ax_mps2: float = 0.0) -> np.ndarray:
        """(4, 4) wheel speed noise at speed ``v_mps`` and longitudinal acceleration ``ax_mps2``: each wheel's
        own noise, a slip common to all wheels and one common to each axle (front and rear slip differ with
        the drive and brake split), both growing with the drive or brake force. The slip is correlated in
        time, so its variance is inflated (``wheel_slip_per_accel``) to stop 200 Hz samples of the same slip
        from out-voting the accelerometer."""
        p = self.p
        a = abs(ax_mps2)
        common = ((p.wheel_slip_std_ratio + p.wheel_slip_per_accel * a) * v_mps) ** 2
        axle = ((p.wheel_axle_slip_std_ratio + p.wheel_axle_slip_per_accel * a) * v_mps) ** 2
        own = self.wheel_var + (p.wheel_model_std_ratio * v_mps) ** 2
        return self._ones4 * common + self._axles4 * axle + self._eye4 * own

    def update_wheels(self, msg: WheelSpeeds) -> bool:
        """Update with the four wheel speeds (wheel rpm); slipping wheels are gated out one by one.

        Returns True if at least one wheel was used.
        """
        st = self.stats.wheels
        if not self._begin(msg.stamp, st, "wheel speed"):
            return False
        rpm = (msg.rpm_fl, msg.rpm_fr, msg.rpm_rl, msg.rpm_rr)
        if not all(math.isfinite(v) for v in rpm):
            st.rejected += 1
            log.warning("EKF: non-finite wheel speeds at t=%.3f rejected", msg.stamp)
            return False
        self._wheels_same = self._wheels_same + 1 if rpm == self._wheels_prev and any(rpm) else 0
        self._wheels_prev = rpm
        frozen = self._wheels_noisy and self._wheels_same >= self.p.frozen_samples
        if frozen != self.wheels_frozen:
            log.warning(
                "EKF: wheel speeds %s at t=%.3f",
                "frozen (identical samples)" if frozen else "alive again",
                msg.stamp,
            )
            self.wheels_frozen = frozen
        if frozen:
            st.frozen += 1
            return False
        self._t_last_wheels = msg.stamp
        slip_f = slip_r = 0.0
        vx_state = float(self.x[IVX])
        if vx_state > self.kinematic_below_mps:
            r, rdot = float(self.x[IR]), self._yaw_accel_radps2
            ay = self._ay_mps2 - float(self.x[IBAY]) + r * r * self.lever_y_m - rdot * self.lever_x_m
            slip_f, slip_r = self.slip_model.slip_ratios(
                vx_state, self.longitudinal_accel_mps2(), ay, rdot, self.steer_rad
            )
        h, H = self.wheel_model(self.x, self.steer_rad, slip_f, slip_r)
        k = self.rpm_to_mps
        y = np.array((rpm[0] * k, rpm[1] * k, rpm[2] * k, rpm[3] * k))
        y -= h
        v = abs(float(self.x[IVX]))
        if self._zupt(rpm, v):
            return True
        ax = abs(self._ax_mps2 - float(self.x[IBAX]))
        p = self.p
        # update with the slip variance inflated for its time correlation, gate against the physical slip
        gate_delta = ((p.wheel_slip_std_ratio + p.wheel_gate_slip_per_accel * ax) * v) ** 2 - (
            (p.wheel_slip_std_ratio + p.wheel_slip_per_accel * ax) * v
        ) ** 2
        ok = self._update(
            H, y, self.wheel_covariance(v, ax), self.gate_wheel, joint=False, gate_var_delta=gate_delta
        )
        n_ok = sum(ok)
        self.stats.wheel_rejected += 4 - n_ok
        if n_ok < 4:
            st.rejected += 1
        if n_ok == 0:
            self._check_wheel_lock(msg.stamp)
            return False
        st.accepted += 1
        self._t_wheel_accept = msg.stamp
        self._after_update()
        return True

    def _zupt(self, rpm: tuple[float, float, float, float], v_mps: float) -> bool:
        """Zero-velocity update when every wheel reads (almost) nothing and the estimate agrees.

        Returns True if the car was taken as standing still (vx = vy = r = 0 applied).
        """
        p = self.p
        lim = p.standstill_speed_mps / self.rpm_to_mps
        if max(rpm) > lim or v_mps > 2.0 * p.standstill_speed_mps + 3.0 * math.sqrt(float(self.P[IVX, IVX])):
            self._still = False
            return False
        R = self._R_zupt
        y = -self.x[IVX : IR + 1]
        ok = self._update(self._H_zupt, y, R, self.gate_zupt, joint=True)
        self._still = ok[0]
        if not ok[0]:
            return False
        self.stats.wheels.accepted += 1
        self.stats.zupt += 1
        self._t_wheel_accept = self._t_last_wheels
        self._after_update()
        return True

    def _check_wheel_lock(self, t: float) -> None:
        """Every wheel gated out for too long: the velocity estimate lost its anchor; re-open it."""
        if self._t_wheel_accept is None:
            self._t_wheel_accept = t
            return
        if t - self._t_wheel_accept > self.p.reject_timeout_s:
            log.warning(
                "EKF: every wheel speed rejected for %.2f s at t=%.3f: velocity reset",
                t - self._t_wheel_accept,
                t,
            )
            self.P[IVX, :] = 0.0
            self.P[:, IVX] = 0.0
            self.P[IVX, IVX] = 4.0
            self._t_wheel_accept = t
            self._invalid_until = t + self.p.recover_hold_s
            self.stats.resets += 1

    def steering_model(
        self, x: np.ndarray, steer_rad: float, alpha_f_rad: float = 0.0, alpha_r_rad: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Single-track constraint residuals of the front and rear axle and their Jacobian (2, 9).

        The velocity of each axle points along its wheels turned by the slip angle::

            front: v_y + l_f r - v_x tan(d - alpha_f) = 0        rear: v_y - l_r r + v_x tan(alpha_r) = 0

        (with zero slip angles: the kinematic bicycle). The slip angles are measurements (from the IMU), not
        functions of the state.
        """
        vx, vy, r = x[IVX : IR + 1].tolist()
        tan_f = math.tan(steer_rad - alpha_f_rad)
        tan_r = math.tan(alpha_r_rad)
        H = self._H_steer
        H[0, IVX] = -tan_f
        H[1, IVX] = tan_r
        return np.array((vy + self.lf_m * r - vx * tan_f, vy - self.lr_m * r + vx * tan_r)), H

    def update_steering(self, msg: SteeringAngle) -> bool:
        """Update with the measured road-wheel angle through the single-track model with tyre slip.

        The axles' slip angles come from the IMU (:class:`~autonomy.estimation.tyres.AxleSlipModel`): what
        the lateral acceleration and the yaw acceleration ask of each axle, turned into a slip angle by the
        magic formula. An axle near its friction limit (``steer_max_utilisation``) gives no constraint; each
        row is gated on its own.

        Returns True if at least one axle's constraint was used.
        """
        st = self.stats.steering
        if not self._begin(msg.stamp, st, "steering"):
            return False
        d = msg.steer_rad
        if not math.isfinite(d) or abs(d) > 1.2:
            st.rejected += 1
            log.warning("EKF: steering angle %r at t=%.3f rejected", d, msg.stamp)
            return False
        self.steer_rad = d
        p = self.p
        x = self.x
        vx, r = float(x[IVX]), float(x[IR])
        if vx > self.kinematic_below_mps:
            lx, ly, rdot = self.lever_x_m, self.lever_y_m, self._yaw_accel_radps2
            ay = self._ay_mps2 - float(x[IBAY]) + r * r * ly - rdot * lx
            front, rear = self.slip_model.slip_angles(vx, self.longitudinal_accel_mps2(), ay, rdot, d)
        else:
            # rolling slowly: the tyres carry almost nothing (and the car's model is kinematic there)
            front = rear = _NO_SLIP
        if front is None and rear is None:
            # both axles near saturation (or sliding): the tyre model says nothing about vy and r
            st.skipped += 1
            return False
        a_f = front.angle_rad if front is not None else 0.0
        a_r = rear.angle_rad if rear is not None else 0.0
        c, H = self.steering_model(x, d, a_f, a_r)
        base = p.steer_vy_std_mps**2
        R = self._R_steer
        R[0, 1] = R[1, 0] = 0.0
        if front is not None:
            sec2 = 1.0 + math.tan(d - a_f) ** 2
            R[0, 0] = base + (vx * sec2) ** 2 * (self.steer_noise_rad**2 + front.std_rad**2)
        if rear is not None:
            sec2 = 1.0 + math.tan(a_r) ** 2
            R[1, 1] = base + (vx * sec2 * rear.std_rad) ** 2
        c *= -1.0
        if front is not None and rear is not None:
            ok = self._update(H, c, R, self.gate_steer, joint=False)
        else:
            i = 0 if front is not None else 1
            ok = self._update(
                H[i : i + 1], c[i : i + 1], R[i : i + 1, i : i + 1], self.gate_steer, joint=False
            )
        if not any(ok):
            st.rejected += 1
            return False
        st.accepted += 1
        self._after_update()
        return True

    def process(self, msg: Imu | WheelSpeeds | SteeringAngle) -> bool:
        """Dispatch one sensor message to its update. Returns True if it was used."""
        if isinstance(msg, Imu):
            return self.update_imu(msg)
        if isinstance(msg, WheelSpeeds):
            return self.update_wheels(msg)
        if isinstance(msg, SteeringAngle):
            return self.update_steering(msg)
        raise TypeError(f"the EKF takes Imu, WheelSpeeds or SteeringAngle, not {type(msg).__name__}")

    # ---------------------------------------------------------------------------------- divergence
    def _after_update(self) -> None:
        """NaN guard (state every update, covariance with each snapshot) and the last-good snapshot."""
        self._since_snapshot += 1
        check_P = self._since_snapshot >= 20
        if math.isfinite(float(self.x.sum())) and (not check_P or math.isfinite(float(self.P.trace()))):
            if check_P:
                self._since_snapshot = 0
                self._good_x = self.x.copy()
                self._good_P = self.P.copy()
            return
        t = self.t if self.t is not None else 0.0
        log.error("EKF: non-finite state at t=%.3f: restored the last good state", t)
        self.x = self._good_x.copy()
        self.P = self._good_P.copy()
        self.P[IVX : IR + 1, :] = 0.0
        self.P[:, IVX : IR + 1] = 0.0
        self.P.flat[_DIAG[IVX : IR + 1]] = [1.0, 1.0, 0.25]
        self._invalid_until = t + self.p.recover_hold_s
        self._since_snapshot = 0
        self.stats.resets += 1

    @property
    def faults(self) -> tuple[str, ...]:
        """Why the estimate is not trustworthy now (empty when it is)."""
        out: list[str] = []
        t = self.t
        p = self.p
        if t is None:
            return ("no_data",)
        if t < self._invalid_until:
            out.append("recovering")
        P = self.P
        if P[IVX, IVX] > p.max_vel_std_mps**2 or P[IVY, IVY] > p.max_vel_std_mps**2:
            out.append("velocity_covariance")
        if P[IR, IR] > p.max_yaw_rate_std_radps**2:
            out.append("yaw_rate_covariance")
        if self._t_last_imu is None or t - self._t_last_imu > p.stale_timeout_s:
            out.append("imu_stale")
        if self._t_last_wheels is None or t - self._t_last_wheels > p.stale_timeout_s:
            out.append("wheels_stale")
        if self._t_wheel_accept is not None and t - self._t_wheel_accept > p.reject_timeout_s:
            out.append("wheels_rejected")
        if self.imu_frozen:
            out.append("imu_frozen")
        if self.wheels_frozen:
            out.append("wheels_frozen")
        return tuple(out)

    @property
    def valid(self) -> bool:
        return not self.faults

    # -------------------------------------------------------------------------------------- output
    def longitudinal_accel_mps2(self) -> float:
        """Unbiased longitudinal acceleration at the CoG [m/s^2] (from the held IMU input)."""
        r = float(self.x[IR])
        return (
            self._ax_mps2
            - float(self.x[IBAX])
            + r * r * self.lever_x_m
            + self._yaw_accel_radps2 * self.lever_y_m
        )

    def state(self, t: float | None = None, frame: str = "odom") -> VehicleState:
        """The estimate as a VehicleState, extrapolated (state only) to ``t`` if later than the filter time.

        Args:
            t: output time [s] (None: the filter time).
            frame: the frame name written into the message.

        Returns:
            The VehicleState; ``valid`` is False while any of :attr:`faults` holds.
        """
        x = self.x
        px, py, yaw = float(x[IX]), float(x[IY]), float(x[IYAW])
        vx, vy, r = float(x[IVX]), float(x[IVY]), float(x[IR])
        t_f = self.t if self.t is not None else 0.0
        stamp = t_f
        if t is not None and t > t_f:
            dt = min(t - t_f, self.p.max_gap_s)
            px, py, yaw = extrapolate_pose(px, py, yaw, vx, vy, r, dt)
            stamp = float(t)
        return VehicleState(
            stamp=stamp,
            x=px,
            y=py,
            yaw=yaw,
            vx=vx,
            vy=vy,
            yaw_rate=r,
            ax=self.longitudinal_accel_mps2(),
            steer_rad=self.steer_rad,
            valid=self.valid,
            frame=frame,
        )


def extrapolate_pose(
    x: float, y: float, yaw: float, vx: float, vy: float, r: float, dt: float
) -> tuple[float, float, float]:
    """Pose after ``dt`` [s] at constant body velocity (vx, vy) [m/s] and yaw rate ``r`` [rad/s] (midpoint)."""
    ym = yaw + 0.5 * r * dt
    c, s = math.cos(ym), math.sin(ym)
    return x + (vx * c - vy * s) * dt, y + (vx * s + vy * c) * dt, wrap_angle(yaw + r * dt)


def reference_update(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, h: np.ndarray, H: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The same (ungated) EKF update through filterpy's ``ExtendedKalmanFilter.update``.

    Used by the tests to check the hand-written update and by the benchmark for its timing.

    Args:
        x: (9,) prior state; P: (9, 9) prior covariance.
        z: (m,) measurement; h: (m,) predicted measurement at ``x``; H: (m, 9) Jacobian.
        R: (m, m) measurement covariance.

    Returns:
        Posterior (x, P).
    """
    from filterpy.kalman import ExtendedKalmanFilter  # heavy import (scipy.stats), only for this check

    kf = ExtendedKalmanFilter(dim_x=x.shape[0], dim_z=z.shape[0])
    kf.x = x.reshape(-1, 1).copy()
    kf.P = P.copy()
    kf.update(z.reshape(-1, 1), lambda _x: H, lambda _x: h.reshape(-1, 1), R=R)
    return kf.x.ravel(), kf.P

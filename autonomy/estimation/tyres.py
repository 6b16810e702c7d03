"""Axle slip angles from the measured accelerations: the single-track tyre model turned around.

The kinematic bicycle (``r = v_x tan(delta) / L``, ``v_y = l_r r``) assumes the tyres roll without side slip.
Near the grip limit they slip by several degrees, and the lateral velocity the kinematic model implies is wrong
by ``v_x tan(alpha_r)``, 1 m/s and more at 10 m/s: enough to corrupt the EKF's lateral velocity, the dead
reckoning and every controller that reads it. The slip angles, though, follow from what the IMU measures:

* axle lateral forces from the lateral specific force and the yaw acceleration (force and moment balance)::

      F_yf,body = (m a_y l_r + I_z r') / L        F_yr = (m a_y l_f - I_z r') / L

  the front force turned into the tyre frame with the steering angle and the front longitudinal force;
* axle longitudinal forces from the longitudinal specific force plus drag and rolling resistance, split like
  the drive or the brakes: the split the controller commands (:meth:`AxleSlipModel.set_split`, from the gated
  command's axle shares), else the car's ``rear_drive_fraction`` and ``brake_front_fraction``;
* axle loads: static share plus downforce, minus / plus the longitudinal load transfer ``m a_x h / L`` of a
  pitch-lagged ``a_x`` (``load_transfer_time_constant_s``);
* the friction circle leaves ``D = sqrt((mu F_z)^2 - F_x^2)`` laterally; the magic formula
  ``F_y = D sin(C atan(B a - E (B a - atan(B a))))`` is inverted for the slip angle ``a`` on its rising side.

The inversion is ill-conditioned towards the peak (the curve is flat there), so each slip angle comes with a
standard deviation from the force's relative error (friction and model uncertainty) through the slope of the
curve; beyond ``max_utilisation`` of an axle's capacity no slip angle is returned for it (the tyre may be
sliding); the other axle's may still be good.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autonomy.vehicle.params import VehicleParams, share_or

G = 9.81


@dataclass(frozen=True, slots=True)
class AxleSlip:
    """Slip angle of one axle [rad] (sign as its lateral force), its standard deviation [rad] and the axle's
    utilisation (lateral force over the lateral capacity the friction circle leaves, 0..1)."""

    angle_rad: float
    std_rad: float
    utilisation: float


def inverse_magic_formula(u: float, b: float, c: float, e: float) -> tuple[float, float]:
    """Slip angle whose normalised lateral force ``sin(C atan(B a - E (B a - atan(B a))))`` is ``u``.

    Args:
        u: normalised force, ``0 <= u < 1`` (the rising side of the curve).
        b, c, e: the magic formula's B [1/rad], C, E.

    Returns:
        ``(alpha [rad], d alpha / d u [rad])``.
    """
    u = min(max(u, 0.0), 1.0 - 1e-9)
    phi = math.asin(u) / c
    z = math.tan(phi)
    # x (1 - E) + E atan(x) = z, monotonic in x for E < 1: Newton from the linear guess
    x = z
    for _ in range(8):
        f = x - e * (x - math.atan(x)) - z
        dfdx = 1.0 - e + e / (1.0 + x * x)
        step = f / dfdx
        x -= step
        if abs(step) < 1e-10:
            break
    dzdx = 1.0 - e + e / (1.0 + x * x)
    dz_du = 1.0 / (c * math.cos(phi) ** 2 * math.sqrt(max(1.0 - u * u, 1e-18)))
    return x / b, dz_du / (dzdx * b)


class AxleSlipModel:
    """Slip angles of the front and rear axle from IMU accelerations, speed and steering angle.

    Keeps one state: the pitch-lagged longitudinal acceleration that sets the load transfer (feed every IMU
    sample through :meth:`update_load_transfer`).

    Args:
        vehicle: the car (mass, inertia, CoG, tyres, aero, drive split, brake balance).
        force_std_ratio: relative error of an axle's estimated lateral force (friction and model error).
        max_utilisation: above this share of an axle's lateral capacity no slip angle is given.
    """

    def __init__(self, vehicle: VehicleParams, force_std_ratio: float, max_utilisation: float) -> None:
        t = vehicle.tyre
        self.m = vehicle.mass_kg
        self.iz = vehicle.yaw_inertia_kgm2
        self.lf = vehicle.lf_m
        self.lr = vehicle.lr_m
        self.inv_l = 1.0 / vehicle.wheelbase_m
        self.mu = t.mu
        self.b_front = t.B
        self.b_rear = t.B * t.rear_B_factor
        self.c = t.C
        self.e = t.E
        self.bx = t.Bx
        self.cx = t.Cx
        ff = vehicle.front_mass_fraction
        q = 0.5 * vehicle.air_density_kgpm3
        self.fzf0 = self.m * G * ff
        self.fzr0 = self.m * G * (1.0 - ff)
        self.kaf = q * vehicle.cla_m2 * ff
        self.kar = q * vehicle.cla_m2 * (1.0 - ff)
        self.kdrag = q * vehicle.cda_m2
        self.crr = vehicle.rolling_resistance
        self.k_lt = self.m * vehicle.cog_height_m / vehicle.wheelbase_m
        self.tau_lt = vehicle.load_transfer_time_constant_s
        self.rear_drive_default = vehicle.rear_drive_fraction
        self.brake_front_default = vehicle.brake_front_fraction
        self.rear_drive = self.rear_drive_default
        self.brake_front = self.brake_front_default
        self.fz_min = 0.02 * self.m * G
        self.force_std_ratio = force_std_ratio
        self.max_utilisation = max_utilisation
        self.ax_lt_mps2 = 0.0

    def set_split(self, rear_drive_share: float | None, brake_front_share: float | None) -> None:
        """The axle split the actuators apply now (the gated command's shares).

        Args:
            rear_drive_share: the rear axle's share of the drive torque; brake_front_share: the front axle's
                share of the brake force; None or a non-finite value: the car's fixed split; clamped to 0..1.
        """
        self.rear_drive = share_or(rear_drive_share, self.rear_drive_default)
        self.brake_front = share_or(brake_front_share, self.brake_front_default)

    def update_load_transfer(self, ax_mps2: float, dt_s: float) -> None:
        """Advance the pitch-lagged longitudinal acceleration by ``dt_s`` towards ``ax_mps2``."""
        if dt_s <= 0.0:
            return
        a = 1.0 - math.exp(-dt_s / self.tau_lt) if self.tau_lt > 0.0 else 1.0
        self.ax_lt_mps2 += a * (ax_mps2 - self.ax_lt_mps2)

    def _slip(self, f_y: float, d: float, b: float) -> AxleSlip | None:
        """The slip of one axle with lateral force ``f_y`` and lateral capacity ``d`` (None: beyond the limit)."""
        if d <= 1e-6:
            return None
        u = abs(f_y) / d
        if u > self.max_utilisation:
            return None
        alpha, dadu = inverse_magic_formula(u, b, self.c, self.e)
        std_u = self.force_std_ratio * u + 0.01
        return AxleSlip(math.copysign(alpha, f_y), dadu * std_u, u)

    def _forces(
        self, vx_mps: float, ax_mps2: float, ay_mps2: float, yaw_accel_radps2: float, steer_rad: float
    ) -> tuple[float, float, float, float, float, float]:
        """Axle forces ``(fxf, fxr, fyf, fyr, fzf, fzr)`` [N] in the tyre frames (see the module docstring)."""
        m = self.m
        v2 = vx_mps * vx_mps
        cd, sd = math.cos(steer_rad), math.sin(steer_rad)
        # lateral: force and moment balance
        fy_front = (m * ay_mps2 * self.lr + self.iz * yaw_accel_radps2) * self.inv_l
        fyr = (m * ay_mps2 * self.lf - self.iz * yaw_accel_radps2) * self.inv_l
        # the tyres' longitudinal forces: fxf cos(d) + fxr = m a_x + resistances + (front lateral) sin(d)
        resist = self.kdrag * v2 + self.crr * (self.fzf0 + self.fzr0 + (self.kaf + self.kar) * v2)
        f_x = m * ax_mps2 + fy_front * sd + (resist if vx_mps > 0.1 else 0.0)
        share_f = 1.0 - self.rear_drive if f_x >= 0.0 else self.brake_front
        f_tyres = f_x / (share_f * cd + 1.0 - share_f)
        fxf, fxr = share_f * f_tyres, (1.0 - share_f) * f_tyres
        fyf = (fy_front - fxf * sd) / cd
        # loads
        dfz = self.k_lt * self.ax_lt_mps2
        fzf = max(self.fzf0 + self.kaf * v2 - dfz, self.fz_min)
        fzr = max(self.fzr0 + self.kar * v2 + dfz, self.fz_min)
        return fxf, fxr, fyf, fyr, fzf, fzr

    def slip_angles(
        self, vx_mps: float, ax_mps2: float, ay_mps2: float, yaw_accel_radps2: float, steer_rad: float
    ) -> tuple[AxleSlip | None, AxleSlip | None]:
        """Slip angles of both axles now.

        Args:
            vx_mps: longitudinal speed [m/s].
            ax_mps2, ay_mps2: specific force at the CoG, base_link [m/s^2] (unbiased IMU).
            yaw_accel_radps2: yaw acceleration [rad/s^2].
            steer_rad: road-wheel angle [rad].

        Returns:
            ``(front, rear)``, each None when that axle works beyond ``max_utilisation``.
        """
        fxf, fxr, fyf, fyr, fzf, fzr = self._forces(vx_mps, ax_mps2, ay_mps2, yaw_accel_radps2, steer_rad)
        # what the friction circle leaves laterally
        df2 = (self.mu * fzf) ** 2 - fxf * fxf
        dr2 = (self.mu * fzr) ** 2 - fxr * fxr
        front = self._slip(fyf, math.sqrt(df2) if df2 > 0.0 else 0.0, self.b_front)
        rear = self._slip(fyr, math.sqrt(dr2) if dr2 > 0.0 else 0.0, self.b_rear)
        return front, rear

    def slip_ratios(
        self, vx_mps: float, ax_mps2: float, ay_mps2: float, yaw_accel_radps2: float, steer_rad: float
    ) -> tuple[float, float]:
        """Longitudinal slip ratios of the front and rear wheels (+ driving, - braking), with the
        longitudinal magic formula ``F_x / (mu F_z) = sin(Cx atan(Bx s))`` inverted, capped at the peak.

        A driven or braked tyre turns faster or slower than the ground under it: 0.2 % at a cruise, several
        per cent under hard braking; without it the wheel odometry reads the speed high (driving) or low.

        Args:
            vx_mps, ax_mps2, ay_mps2, yaw_accel_radps2, steer_rad: as :meth:`slip_angles`.

        Returns:
            ``(front, rear)`` slip ratios.
        """
        fxf, fxr, _, _, fzf, fzr = self._forces(vx_mps, ax_mps2, ay_mps2, yaw_accel_radps2, steer_rad)
        return self._slip_ratio(fxf / (self.mu * fzf)), self._slip_ratio(fxr / (self.mu * fzr))

    def _slip_ratio(self, use: float) -> float:
        mag = min(abs(use), 1.0)
        s = math.tan(math.asin(mag) / self.cx) / self.bx
        return s if use >= 0.0 else -s

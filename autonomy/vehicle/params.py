"""Parameters of the car (config/vehicle.yaml) and its CAN bus (config/server.yaml, section ``can``)."""

from __future__ import annotations

import math
from typing import Literal

from autonomy.config import Params, param


class TyreParams(Params):
    """Pacejka magic formula coefficients (lateral), shared by both axles, and the peak friction."""

    mu: float = param(1.5, 0.3, 3.0, "", "peak tyre friction coefficient")
    B: float = param(10.0, 1.0, 30.0, "1/rad", "stiffness factor")
    C: float = param(1.5, 0.5, 3.0, "", "shape factor")
    E: float = param(0.3, -2.0, 1.0, "", "curvature factor")
    radius_m: float = param(0.2525, 0.1, 0.5, "m", "loaded tyre radius")
    Bx: float = param(
        12.0, 1.0, 50.0, "", "longitudinal stiffness factor (slip ratio -> force, wheel speeds)"
    )
    Cx: float = param(1.65, 1.05, 2.5, "", "longitudinal shape factor (peak slip ratio tan(pi/(2 Cx))/Bx)")
    rear_B_factor: float = param(
        1.0, 0.5, 2.0, "", "rear axle B = B * this (1: neutral steer with this load split; > 1: understeer)"
    )


class VehicleParams(Params):
    """The default car of the benchmarks and the judge."""

    mass_kg: float = param(230.0, 50.0, 1000.0, "kg", "mass with driver ballast")
    wheelbase_m: float = param(1.53, 0.5, 4.0, "m")
    front_mass_fraction: float = param(0.45, 0.2, 0.8, "", "share of static mass on the front axle")
    cog_height_m: float = param(0.30, 0.05, 1.0, "m")
    track_m: float = param(1.22, 0.5, 2.5, "m", "track width (wheel centre to wheel centre)")
    length_m: float = param(2.9, 1.0, 6.0, "m", "footprint length")
    width_m: float = param(1.4, 0.5, 3.0, "m", "footprint width")
    yaw_inertia_kgm2: float = param(110.0, 1.0, 2000.0, "kg m^2")
    tyre: TyreParams = TyreParams()
    cla_m2: float = param(2.5, 0.0, 10.0, "m^2", "downforce coefficient times area")
    cda_m2: float = param(1.2, 0.0, 5.0, "m^2", "drag coefficient times area")
    air_density_kgpm3: float = param(1.2, 0.8, 1.5, "kg/m^3")
    rolling_resistance: float = param(0.015, 0.0, 0.1, "", "rolling resistance coefficient")
    power_limit_w: float = param(80e3, 1e3, 300e3, "W")
    max_speed_mps: float = param(30.0, 1.0, 60.0, "m/s", "top speed")
    max_drive_torque_nm: float = param(1365.0, 10.0, 5000.0, "N m", "at the wheels, both axles together")
    gear_ratio: float = param(3.5, 1.0, 20.0, "", "motor rpm / wheel rpm")
    rear_drive_fraction: float = param(0.5, 0.0, 1.0, "", "share of drive torque on the rear axle")
    brake_front_fraction: float = param(0.65, 0.0, 1.0, "", "brake force share on the front axle")
    max_steer_rad: float = param(0.40, 0.05, 1.0, "rad", "road-wheel steering limit")
    max_steer_rate_radps: float = param(1.5, 0.1, 10.0, "rad/s")
    steer_delay_s: float = param(0.030, 0.0, 0.5, "s", "actuator dead time")
    ebs_decel_mps2: float = param(10.5, 10.0, 20.0, "m/s^2", "emergency brake deceleration (>= 10)")
    ebs_reaction_s: float = param(0.15, 0.0, 0.2, "s", "shutdown-circuit opening to deceleration")
    kinematic_blend_low_mps: float = param(1.0, 0.0, 10.0, "m/s", "below: kinematic model only")
    kinematic_blend_high_mps: float = param(3.0, 0.1, 20.0, "m/s", "above: dynamic model only")
    torque_time_constant_s: float = param(0.02, 0.0, 0.5, "s", "first-order lag of the drive torque")
    brake_time_constant_s: float = param(0.04, 0.0, 0.5, "s", "first-order lag of the hydraulic brake")
    load_transfer_time_constant_s: float = param(
        0.05, 0.005, 0.5, "s", "pitch lag of the longitudinal load transfer behind the acceleration"
    )

    @property
    def lf_m(self) -> float:
        """CoG to front axle [m]."""
        return self.wheelbase_m * (1.0 - self.front_mass_fraction)

    @property
    def lr_m(self) -> float:
        """CoG to rear axle [m]."""
        return self.wheelbase_m * self.front_mass_fraction

    @property
    def footprint_offset_m(self) -> float:
        """Footprint centre ahead of the CoG [m] (the footprint is centred on the wheelbase)."""
        return self.wheelbase_m / 2.0 - self.lr_m

    @property
    def max_brake_force_n(self) -> float:
        """Hydraulic brake force at full pressure [N] (beyond what the tyres can hold, as on a real car)."""
        return 1.3 * self.tyre.mu * self.mass_kg * 9.81

    def downforce_n(self, v_mps: float) -> float:
        return 0.5 * self.air_density_kgpm3 * self.cla_m2 * v_mps * v_mps

    def drag_n(self, v_mps: float) -> float:
        return 0.5 * self.air_density_kgpm3 * self.cda_m2 * v_mps * v_mps

    def wheel_rpm(self, v_mps: float) -> float:
        """Wheel rpm at ground speed ``v_mps``."""
        return v_mps / self.tyre.radius_m * 60.0 / (2.0 * math.pi)

    @property
    def axle_drive_torque_max_nm(self) -> float:
        """Drive torque limit of one axle at the wheels [N m]: one motor per axle, half of the car's."""
        return 0.5 * self.max_drive_torque_nm


def share_or(share: float | None, default: float) -> float:
    """An axle share clamped to 0..1; ``default`` for None or a value that is not a finite number.

    Args:
        share: the requested share (of the drive torque on the rear axle, or of the brake force on the front).
        default: the car's own split.

    Returns:
        The share to apply.
    """
    if share is None:
        return default
    try:
        v = float(share)
    except (TypeError, ValueError, OverflowError):
        return default
    if not math.isfinite(v):
        return default
    return 0.0 if v < 0.0 else 1.0 if v > 1.0 else v


def brake_pressures(brake: float, front_share: float, balance: float) -> tuple[float, float]:
    """Front and rear hydraulic pressure (fractions of full) for a total brake and its front share.

    ``brake`` is the total brake force as a fraction of the force at full pressure on both axles; at equal
    pressures the hydraulics give the front ``balance`` of the force. A share the hydraulics cannot reach at
    this brake level (one axle beyond full pressure) moves the excess to the other axle, so the total brake
    force is kept as long as both axles together can give it.

    Args:
        brake: total brake request 0..1. front_share: wanted front share of the brake force 0..1.
        balance: front share at equal pressures (``VehicleParams.brake_front_fraction``), 0 < b < 1.

    Returns:
        ``(front, rear)`` pressures, each 0..1.
    """
    b = min(max(brake, 0.0), 1.0)
    if b == 0.0:
        return 0.0, 0.0
    f = b * front_share
    r = b - f
    if f > balance:
        f, r = balance, b - balance
    elif r > 1.0 - balance:
        f, r = b - (1.0 - balance), 1.0 - balance
    pf = f / balance if balance > 0.0 else b
    pr = r / (1.0 - balance) if balance < 1.0 else b
    return min(max(pf, 0.0), 1.0), min(max(pr, 0.0), 1.0)


def brake_from_pressures(front: float, rear: float, balance: float) -> tuple[float, float]:
    """Total brake 0..1 and its front share from the two axle pressures (inverse of :func:`brake_pressures`).

    Args:
        front, rear: pressures, fractions of full (clamped to 0..1). balance: front share at equal pressures.

    Returns:
        ``(brake, front_share)``; the share is ``balance`` without any pressure.
    """
    pf = min(max(front, 0.0), 1.0)
    pr = min(max(rear, 0.0), 1.0)
    f = pf * balance
    total = f + pr * (1.0 - balance)
    if total <= 0.0:
        return 0.0, balance
    return total, f / total


def split_force_limit(
    w_front_n: float,
    w_rear_n: float,
    transfer: float,
    fy_front_n: float,
    fy_rear_n: float,
    mu: float,
    cap_front_n: float = math.inf,
    cap_rear_n: float = math.inf,
) -> float:
    """Largest total longitudinal force [N] of a car that splits it between its axles by their grip.

    Each axle gives at most what its friction circle leaves beside its lateral force,
    ``sqrt((mu F_z)^2 - F_y^2)``, and at most its actuator cap; the loads move with the force itself,
    ``F_z,front = w_front - transfer F``, ``F_z,rear = w_rear + transfer F``. The limit is the largest
    ``F`` with ``F <= C_front(F) + C_rear(F)`` (bisection; with no lateral force and no cap it is
    ``mu (w_front + w_rear)``: the whole car's friction).

    Args:
        w_front_n, w_rear_n: axle loads at zero longitudinal force (static plus downforce) [N].
        transfer: load moved to the rear per newton of force: ``+h / L`` driving, ``-h / L`` braking.
        fy_front_n, fy_rear_n: the axles' lateral forces [N] (sign ignored).
        mu: the friction coefficient used.
        cap_front_n, cap_rear_n: the actuators' largest force per axle [N].

    Returns:
        The force [N], >= 0.
    """

    def excess(f: float) -> float:
        fzf = w_front_n - transfer * f
        fzr = w_rear_n + transfer * f
        df = (mu * fzf) ** 2 - fy_front_n * fy_front_n if fzf > 0.0 else -fy_front_n * fy_front_n
        dr = (mu * fzr) ** 2 - fy_rear_n * fy_rear_n if fzr > 0.0 else -fy_rear_n * fy_rear_n
        if df < 0.0 or dr < 0.0:
            return -1.0  # an axle can no longer carry its lateral force
        return min(math.sqrt(df), cap_front_n) + min(math.sqrt(dr), cap_rear_n) - f

    hi = mu * max(w_front_n + w_rear_n, 0.0)
    caps = cap_front_n + cap_rear_n
    if caps < hi and excess(caps) >= 0.0:
        return caps  # both actuators at their cap: nothing more to give
    if excess(hi) >= 0.0:
        return hi
    if excess(0.0) < 0.0:
        return 0.0
    lo = 0.0
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if excess(mid) >= 0.0:
            lo = mid
        else:
            hi = mid
    return lo


def grip_share(fz_a_n: float, fz_b_n: float, fy_a_n: float, fy_b_n: float, mu: float) -> float:
    """Share of a longitudinal force for axle ``a`` that uses both axles' remaining grip equally.

    Each axle's longitudinal capacity is what its friction circle leaves beside its lateral force; the force
    is split in proportion, so both axles reach their limit together (without lateral force: in proportion to
    the loads, the same utilisation on both).

    Args:
        fz_a_n, fz_b_n: the axle loads [N]. fy_a_n, fy_b_n: their lateral forces [N]. mu: friction.

    Returns:
        Axle ``a``'s share 0..1 (by loads when neither has capacity left).
    """
    da = (mu * fz_a_n) ** 2 - fy_a_n * fy_a_n if fz_a_n > 0.0 else 0.0
    db = (mu * fz_b_n) ** 2 - fy_b_n * fy_b_n if fz_b_n > 0.0 else 0.0
    ca = math.sqrt(da) if da > 0.0 else 0.0
    cb = math.sqrt(db) if db > 0.0 else 0.0
    if ca + cb > 1e-9:
        return ca / (ca + cb)
    za, zb = max(fz_a_n, 0.0), max(fz_b_n, 0.0)
    return za / (za + zb) if za + zb > 1e-9 else 0.5


class CanParams(Params):
    """The vehicle CAN bus."""

    enabled: bool = False
    interface: Literal["virtual", "socketcan"] = "virtual"
    channel: str = "fsd0"
    bitrate: int = param(500000, 10000, 1000000, "bit/s")
    dbc: str = "config/fsd.dbc"
    cycle_s: float = param(0.010, 0.001, 0.1, "s", "AI to VCU send cycle")
    res_node_id: int = param(1, 1, 127, "", "CANopen node id of the RES")
    heartbeat_timeout_s: float = param(0.1, 0.01, 2.0, "s", "VCU silence before an emergency stop")
    res_timeout_s: float = param(0.1, 0.04, 2.0, "s", "RES PDO silence read as an e-stop (PDO every 30 ms)")
    res_required: bool = True
    nmt_retry_s: float = param(1.0, 0.1, 10.0, "s", "resend the NMT start while the RES sends no PDO")
    logger_cycle_s: float = param(0.1, 0.01, 1.0, "s", "data logger frames 0x500-0x502 cycle")
    wheel_pulses_per_rev: int = param(20, 1, 1000, "", "wheel-speed sensor pulses per wheel revolution")

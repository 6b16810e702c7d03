"""What the tyres can still give: per-axle combined-slip force limits and the front slip-angle window.

Near the grip limit the controllers must not ask the tyres for more than they have, or the car leaves the
planned line in the worst way: braking hard into a turn unloads the rear axle (load transfer) while it carries
more than half of the lateral force, the rear saturates first and the car spins; driving hard out of a turn
takes the front axle's capacity (half of the drive force on a lightly loaded front) and the car understeers,
and a steering controller that answers with more steering only passes the front tyres' peak.

Axle forces (single-track, steady state, the simulator's and a real car's physics):

* lateral: ``F_yf = m a_y l_r / L``, ``F_yr = m a_y l_f / L`` (the yaw moment balance);
* longitudinal: a total force ``F`` is split ``sigma_f``, ``sigma_r``: either the car's fixed drive split and
  brake balance (``split="fixed"``), or by grip (``split="load"``, what the ADS-DV's separate axle torque and
  pressure requests allow): each axle gets a share of ``F`` in proportion to what its friction circle leaves
  beside its lateral force (:func:`axle_split`), so both axles reach their limit together and the car can use
  its whole friction (less the per-axle motor torque cap);
* load: ``W_f -/+ F h / L`` and ``W_r +/- F h / L`` driving / braking, ``W`` the static load plus downforce
  split like the mass;
* each axle within its friction circle scaled by a share: ``(sigma F)^2 + F_y^2 <= (share mu W_axle)^2``.

:func:`axle_force_limits` solves for the largest drive and brake force that keeps both axles inside (a
quadratic per axle, or :func:`~autonomy.vehicle.params.split_force_limit` for the grip split); with
``a_y = 0`` it equals the planner's pure-longitudinal ``traction_limits``.

The front slip angle is ``alpha_f = delta - atan((v_y + l_f r) / v_x)``. The lateral force curve is flat near
its peak (this car's tyre gives 92 % of its force at half the peak slip angle): steering beyond that adds
little force, and at the limit both axles of a neutral-steer car saturate together, so the rear lets go as
soon as the front asks for the last few per cent. :func:`front_slip_window` bounds the steering command to the
slip angle of a chosen utilisation (:func:`max_front_slip`) around the front axle's velocity direction, the
front's share lowered further when the rear is the weaker axle (load moved forward by braking or drag, or the
drive force taking its share): the car keeps a grip margin at the rear and runs slightly wide instead of
spinning.
"""

from __future__ import annotations

import math
from typing import Literal

from autonomy.estimation.tyres import inverse_magic_formula
from autonomy.vehicle.params import VehicleParams, grip_share, split_force_limit

G = 9.81

Split = Literal["fixed", "load"]


def axle_loads(vehicle: VehicleParams, v_mps: float, ax_mps2: float) -> tuple[float, float]:
    """Normal loads [N] of the front and rear axle: static share plus downforce split like the mass, minus /
    plus the longitudinal load transfer ``m a_x h / L`` (floored at 0).

    Args:
        vehicle: the car; v_mps: speed [m/s]; ax_mps2: longitudinal acceleration setting the transfer [m/s^2].

    Returns:
        ``(front_n, rear_n)``.
    """
    m = vehicle.mass_kg
    ff = vehicle.front_mass_fraction
    w = m * G + vehicle.downforce_n(max(v_mps, 0.0))
    dfz = m * ax_mps2 * vehicle.cog_height_m / vehicle.wheelbase_m
    return max(w * ff - dfz, 0.0), max(w * (1.0 - ff) + dfz, 0.0)


def axle_split(
    vehicle: VehicleParams, v_mps: float, ax_mps2: float, ay_mps2: float, force_n: float
) -> float:
    """The share of a longitudinal force for the axle that grips it best: both axles at the same utilisation.

    Driving, the rear axle's share of the drive force; braking, the front axle's share of the brake force. Each
    axle takes the force in proportion to its longitudinal capacity, ``sqrt((mu F_z)^2 - F_y^2)`` with the
    loads of :func:`axle_loads` and the lateral forces of the yaw balance (``F_yf = m a_y l_r / L``,
    ``F_yr = m a_y l_f / L``): on a straight in proportion to the loads. A drive share that asks one axle for
    more than its motor's torque moves the excess to the other axle.

    Args:
        vehicle: the car; v_mps: speed [m/s].
        ax_mps2: the longitudinal acceleration that sets the load transfer now [m/s^2] (pitch-lagged).
        ay_mps2: the lateral acceleration the tyres carry now [m/s^2] (sign ignored).
        force_n: the total longitudinal force at the tyres [N]: > 0 drive, < 0 brake.

    Returns:
        The rear share of a drive force (``force_n >= 0``) or the front share of a brake force, 0..1.
    """
    fzf, fzr = axle_loads(vehicle, v_mps, ax_mps2)
    fy = vehicle.mass_kg * abs(ay_mps2) / vehicle.wheelbase_m
    fyf, fyr = fy * vehicle.lr_m, fy * vehicle.lf_m
    mu = vehicle.tyre.mu
    if force_n < 0.0:
        return grip_share(fzf, fzr, fyf, fyr, mu)
    rear = grip_share(fzr, fzf, fyr, fyf, mu)
    cap = vehicle.axle_drive_torque_max_nm / vehicle.tyre.radius_m
    if force_n * rear > cap:
        rear = max(cap / force_n, 0.5)
    elif force_n * (1.0 - rear) > cap:
        rear = min(1.0 - cap / force_n, 0.5)
    return rear


def lateral_capacities(
    vehicle: VehicleParams,
    v_mps: float,
    ax_mps2: float,
    rear_drive_share: float | None = None,
    brake_front_share: float | None = None,
) -> tuple[float, float]:
    """Lateral force [N] each axle can still give while the car accelerates at ``ax_mps2``.

    The axle loads (static, downforce, longitudinal load transfer) times the friction, less what the
    longitudinal force takes (friction circle); the longitudinal force is ``m a_x`` plus drag and rolling
    resistance, split like the drive or the brakes.

    Args:
        vehicle: the car; v_mps: speed [m/s]; ax_mps2: longitudinal acceleration [m/s^2].
        rear_drive_share: the rear axle's share of a drive force (None: the car's ``rear_drive_fraction``).
        brake_front_share: the front axle's share of a brake force (None: ``brake_front_fraction``).

    Returns:
        ``(front_n, rear_n)``, each >= 0.
    """
    m = vehicle.mass_kg
    v = max(v_mps, 0.0)
    w = m * G + vehicle.downforce_n(v)
    fz_f, fz_r = axle_loads(vehicle, v, ax_mps2)
    f_x = m * ax_mps2 + vehicle.drag_n(v) + (vehicle.rolling_resistance * w if v > 0.05 else 0.0)
    rd = vehicle.rear_drive_fraction if rear_drive_share is None else rear_drive_share
    bf = vehicle.brake_front_fraction if brake_front_share is None else brake_front_share
    share_f = 1.0 - rd if f_x >= 0.0 else bf
    mu = vehicle.tyre.mu
    d_f = (mu * fz_f) ** 2 - (share_f * f_x) ** 2
    d_r = (mu * fz_r) ** 2 - ((1.0 - share_f) * f_x) ** 2
    return math.sqrt(max(d_f, 0.0)), math.sqrt(max(d_r, 0.0))


def magic_formula(alpha_rad: float, b: float, c: float, e: float) -> float:
    """Normalised lateral force ``sin(C atan(B a - E (B a - atan(B a))))`` at slip angle ``alpha_rad``."""
    ba = b * alpha_rad
    return math.sin(c * math.atan(ba - e * (ba - math.atan(ba))))


def max_front_slip(
    vehicle: VehicleParams,
    v_mps: float,
    ax_mps2: float,
    utilisation: float,
    rear_slip_rad: float = 0.0,
    rear_guard: tuple[float, float] = (0.8, 0.95),
    rear_drive_share: float | None = None,
    brake_front_share: float | None = None,
) -> float:
    """Largest front slip angle [rad] the steering may ask for.

    The front tyres may use ``utilisation`` of their lateral capacity. Once the rear approaches its own limit
    (its slip angle gives between ``rear_guard[0]`` and ``rear_guard[1]`` of its force), the front's force is
    brought down, linearly over that band, to what the rear can balance in steady cornering
    (``F_yf l_f = F_yr l_r`` with the rear at ``utilisation`` of its capacity): braking, or coasting against
    drag, moves load to the front and makes the rear the weaker axle. A short excess of front force only
    rotates the car into the turn; a lasting one spins it.

    Args:
        vehicle: the car; v_mps: speed [m/s]; ax_mps2: longitudinal acceleration [m/s^2].
        utilisation: share of each axle's lateral capacity to use, 0 < u < 1.
        rear_slip_rad: the rear axle's slip angle now, ``-atan((v_y - l_r r) / v_x)`` [rad].
        rear_guard: rear utilisation where the guard starts and where it is complete.
        rear_drive_share, brake_front_share: the axle shares of the drive and brake force now (None: the
            car's fixed split), see :func:`lateral_capacities`.

    Returns:
        The slip angle, on the rising side of the magic formula.
    """
    t = vehicle.tyre
    u_f = utilisation
    u_r = abs(magic_formula(abs(rear_slip_rad), t.B * t.rear_B_factor, t.C, t.E))
    lo, hi = rear_guard
    w = min(max((u_r - lo) / max(hi - lo, 1e-6), 0.0), 1.0) if abs(rear_slip_rad) < 0.5 else 1.0
    if w > 0.0:
        d_f, d_r = lateral_capacities(vehicle, v_mps, ax_mps2, rear_drive_share, brake_front_share)
        if d_f <= 1e-6:
            return 0.0
        balanced = min(utilisation, utilisation * d_r * vehicle.lr_m / (vehicle.lf_m * d_f))
        u_f = (1.0 - w) * utilisation + w * balanced
    return inverse_magic_formula(max(u_f, 0.0), t.B, t.C, t.E)[0]


def _axle_max_force(sigma: float, w_n: float, kappa: float, fy_n: float, mu: float) -> float:
    """Largest total force ``F >= 0`` with ``(sigma F)^2 + fy^2 <= (mu (w + kappa F))^2`` and ``w + kappa F >= 0``.

    Args:
        sigma: the axle's share of the total force; w_n: its load at ``F = 0`` [N]; kappa: load change per
            newton of ``F`` (``+- h / L``); fy_n: its lateral force [N]; mu: the friction coefficient used.

    Returns:
        The force [N]; ``inf`` when the axle never limits it, 0 when no ``F >= 0`` fits.
    """
    if sigma <= 0.0:
        return math.inf
    mu2 = mu * mu
    a = mu2 * kappa * kappa - sigma * sigma
    b = 2.0 * mu2 * w_n * kappa
    c = mu2 * w_n * w_n - fy_n * fy_n
    load_cap = -w_n / kappa if kappa < 0.0 else math.inf
    if abs(a) < 1e-12:
        if b > 0.0:
            return load_cap
        if b < 0.0:
            return max(0.0, min(load_cap, -c / b))
        return load_cap if c >= 0.0 else 0.0
    disc = b * b - 4.0 * a * c
    if a < 0.0:
        # concave: feasible between the roots
        if disc < 0.0:
            return 0.0
        root = (-b - math.sqrt(disc)) / (2.0 * a)  # the larger root (a < 0)
        return max(0.0, min(load_cap, root))
    # convex: feasible outside the roots; the load cap (braking side) or unbounded (growing load)
    if disc < 0.0 or kappa > 0.0:
        return load_cap
    lo_root = (-b - math.sqrt(disc)) / (2.0 * a)
    return max(0.0, min(load_cap, lo_root)) if c >= 0.0 else 0.0


def axle_force_limits(
    vehicle: VehicleParams, v_mps: float, ay_mps2: float, share: float = 1.0, split: Split = "load"
) -> tuple[float, float]:
    """Largest total drive and brake force [N] both axles transmit while cornering at ``ay_mps2``.

    Args:
        vehicle: the car (mass, CoG, split, brake balance, tyre friction, downforce).
        v_mps: speed [m/s] (for the downforce).
        ay_mps2: lateral acceleration the tyres carry at the same time [m/s^2] (sign ignored).
        share: the share of the tyres' friction to use.
        split: ``"load"``: the force split between the axles by their grip (:func:`axle_split`), each drive
            axle capped at its motor's torque and each brake axle at its full pressure; ``"fixed"``: the car's
            ``rear_drive_fraction`` and ``brake_front_fraction``.

    Returns:
        ``(drive_n, brake_n)``, each >= 0 (0: that axle is already at its limit laterally).
    """
    mu = share * vehicle.tyre.mu
    m = vehicle.mass_kg
    ff = vehicle.front_mass_fraction
    w = m * G + vehicle.downforce_n(max(v_mps, 0.0))
    wf, wr = w * ff, w * (1.0 - ff)
    k = vehicle.cog_height_m / vehicle.wheelbase_m
    fy = m * abs(ay_mps2)
    fyf = fy * vehicle.lr_m / vehicle.wheelbase_m
    fyr = fy * vehicle.lf_m / vehicle.wheelbase_m
    if split == "load":
        cap = vehicle.axle_drive_torque_max_nm / vehicle.tyre.radius_m
        bal = vehicle.brake_front_fraction
        fb = vehicle.max_brake_force_n
        drive = split_force_limit(wf, wr, k, fyf, fyr, mu, cap, cap)
        brake = split_force_limit(wf, wr, -k, fyf, fyr, mu, bal * fb, (1.0 - bal) * fb)
        return drive, brake
    if split != "fixed":
        raise ValueError(f"split must be 'fixed' or 'load', got {split!r}")
    rd = vehicle.rear_drive_fraction
    bf = vehicle.brake_front_fraction
    drive = min(_axle_max_force(1.0 - rd, wf, -k, fyf, mu), _axle_max_force(rd, wr, k, fyr, mu))
    brake = min(_axle_max_force(bf, wf, k, fyf, mu), _axle_max_force(1.0 - bf, wr, -k, fyr, mu))
    return drive, brake


def front_slip_window(
    vehicle: VehicleParams, vx_mps: float, vy_mps: float, yaw_rate_radps: float, max_slip_rad: float
) -> tuple[float, float]:
    """Steering range [rad] that keeps the front slip angle within ``+-max_slip_rad``.

    Args:
        vehicle: the car (CoG to front axle, steering limit).
        vx_mps, vy_mps: body velocity [m/s]; yaw_rate_radps: yaw rate [rad/s].
        max_slip_rad: the largest front slip angle the steering may ask for [rad].

    Returns:
        ``(lo, hi)`` within the steering limit; the full range at low speed (below 3 m/s, where the slip
        angle is not defined well).
    """
    lim = vehicle.max_steer_rad
    if vx_mps < 3.0:
        return -lim, lim
    beta_f = math.atan((vy_mps + vehicle.lf_m * yaw_rate_radps) / vx_mps)
    lo = max(-lim, beta_f - max_slip_rad)
    hi = min(lim, beta_f + max_slip_rad)
    if lo > hi:
        # the front axle moves beyond the steering limit: steer fully towards its direction
        lo = hi = lim if beta_f > 0.0 else -lim
    return lo, hi

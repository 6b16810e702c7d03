"""Vehicle dynamics of the simulator: a dynamic single-track model blended to a kinematic one at low speed.

The model, in the style of f1tenth_gym: a pure function :func:`vehicle_dynamics` ``(x, u, p) -> dx`` over
plain lists of floats, integrators chosen by name (:data:`INTEGRATORS`), and a small stateful wrapper
:class:`VehicleSim` that adds the actuators (steering dead time and rate limit, torque and brake lags, the
EBS), the command limits, the standstill hold and the sensor-like outputs (IMU accelerations, wheel rpm).

Physics
-------
* Normal load per axle: static distribution (``front_mass_fraction``) plus downforce ``ClA`` split the same
  way, plus longitudinal load transfer ``m * ax * h / L`` where ``ax`` is a pitch-lagged copy of the
  longitudinal acceleration (state ``AX_LT``, time constant ``load_transfer_time_constant_s``); the lag
  removes the algebraic loop between acceleration and load.
* Longitudinal force per axle: drive (total wheel force limited by ``P / v`` and tapered to zero at the top
  speed, split by the input's rear drive share) minus brake (split by the input's front brake share), clipped
  to the axle's friction ``mu * Fz`` (traction and brake limit). The shares are inputs, as on the ADS-DV
  (separate front and rear torque requests and hydraulic pressures); :class:`VehicleSim` defaults them to
  ``rear_drive_fraction`` and ``brake_front_fraction`` and applies the per-axle torque and pressure limits.
* Lateral force per axle: Pacejka magic formula ``D sin(C atan(B a - E (B a - atan(B a))))`` on the axle slip
  angle, with ``D = sqrt((mu Fz)^2 - Fx^2)`` (friction circle: longitudinal force takes lateral capacity);
  the rear axle's ``B`` is ``B * rear_B_factor``. With one tyre for both axles and downforce split like the
  mass, cornering stiffness is proportional to axle load and the car is neutral-steer in the linear range.
* Resistances: aerodynamic drag ``0.5 rho CdA v^2`` and rolling resistance ``c_rr * Fz``.
* Low speed: below a ground speed of ``kinematic_blend_low_mps`` a kinematic bicycle (``vy``, ``r`` relax
  within :data:`KINEMATIC_RELAX_S` to ``vx tan(delta) lr / L`` and ``vx tan(delta) / L``), above
  ``kinematic_blend_high_mps`` the dynamic model, a linear blend of the derivatives in between.
* No reversing: at standstill the brakes and rolling resistance hold the car unless the drive force beats
  them; ``vx`` never goes below zero (a car that spins slides sideways but not backwards).
* Wheel speeds (outputs only, no wheel states): each wheel's ground speed times ``1 + slip ratio``, the slip
  ratio from the inverse longitudinal magic formula ``Fx / (mu Fz) = sin(Cx atan(Bx slip))``.

State ``x`` (indices as module constants)
-----------------------------------------
=====  ==========  ======  ===========================================================
index  name        unit    meaning
=====  ==========  ======  ===========================================================
0      ``X``       m       CoG x in the map frame
1      ``Y``       m       CoG y in the map frame
2      ``YAW``     rad     heading, counter-clockwise from map x
3      ``VX``      m/s     longitudinal velocity of the CoG, base_link (>= 0)
4      ``VY``      m/s     lateral velocity of the CoG, base_link (+ left)
5      ``R``       rad/s   yaw rate (+ counter-clockwise)
6      ``S``       m       distance travelled by the CoG
7      ``AX_LT``   m/s^2   pitch-lagged longitudinal acceleration that sets the load transfer
=====  ==========  ======  ===========================================================

Input ``u``
-----------
=====  ==============  ====  ====================================================================
index  name            unit  meaning
=====  ==============  ====  ====================================================================
0      ``U_STEER``     rad   actual road-wheel steering angle (+ left), after the actuator
1      ``U_DRIVE``     N     drive force at the wheels requested, all wheels together, >= 0
2      ``U_BRAKE``     N     hydraulic brake force, all wheels together, >= 0
3      ``U_REAR``      1     share of the drive force on the rear axle, 0..1 (optional)
4      ``U_BFRONT``    1     share of the brake force on the front axle, 0..1 (optional)
=====  ==============  ====  ====================================================================

A 3-entry ``u`` takes the shares from the constants (``rear_drive``, ``brake_front``).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

from autonomy.msgs import VehicleState
from autonomy.vehicle.params import VehicleParams, brake_pressures, share_or

log = logging.getLogger(__name__)

G_MPS2 = 9.81

X, Y, YAW, VX, VY, R, S, AX_LT = range(8)
N_STATES = 8
U_STEER, U_DRIVE, U_BRAKE, U_REAR, U_BFRONT = range(5)

STATE_NAMES = ("x_m", "y_m", "yaw_rad", "vx_mps", "vy_mps", "yaw_rate_radps", "distance_m", "ax_lt_mps2")

KINEMATIC_RELAX_S = 0.02  # [s] time constant with which vy and r follow the kinematic values at low speed
TOP_SPEED_BAND_MPS = 0.5  # [m/s] drive force tapers linearly to zero over this band below the top speed
MOVING_MPS = 1e-3  # [m/s] below: standstill, brakes and rolling resistance act as static friction
SNAP_MPS = 0.01  # [m/s] below, with the car held: the sim sets the speed to exactly zero
SLIP_FLOOR_MPS = 1.0  # [m/s] slip angles use max(vx, this) (the dynamic model is blended out at low speed)
SPIN_REF_MPS = 1.0  # [m/s] a spinning driven wheel turns at least slip * this, even at standstill
MAX_SLIP_RATIO = 1.0  # fully locked (braking) or spinning at twice the ground speed (driving)
MAX_STEP_S = 0.005  # [s] longest internal integration step (200 Hz)
STABILITY = {"rk4": 2.5, "euler": 1.8}  # largest h * (stiffness estimate) per integrator (real axis)

_INV_TOP_SPEED_BAND = 1.0 / TOP_SPEED_BAND_MPS
_INV_KIN_RELAX = 1.0 / KINEMATIC_RELAX_S
_atan = math.atan
_sin = math.sin
_cos = math.cos
_sqrt = math.sqrt


class DynamicsConstants(NamedTuple):
    """Parameters of :func:`vehicle_dynamics`, precomputed from :class:`VehicleParams` as plain floats."""

    inv_m: float  # [1/kg]
    inv_iz: float  # [1/(kg m^2)]
    lf: float  # [m] CoG to front axle
    lr: float  # [m] CoG to rear axle
    inv_l: float  # [1/m] 1 / wheelbase
    mu: float  # peak friction
    b: float  # Pacejka B of the front axle [1/rad]
    b_rear: float  # Pacejka B of the rear axle [1/rad]
    c: float  # Pacejka C
    e: float  # Pacejka E
    fzf0: float  # [N] static front axle load
    fzr0: float  # [N] static rear axle load
    kaf: float  # [N s^2/m^2] front downforce per v^2
    kar: float  # [N s^2/m^2] rear downforce per v^2
    kdrag: float  # [N s^2/m^2] drag per v^2
    crr: float  # rolling resistance coefficient
    power_w: float  # [W] drive power limit
    vmax: float  # [m/s] top speed
    rear_drive: float  # default share of drive force on the rear axle (a 3-entry input)
    brake_front: float  # default share of brake force on the front axle (a 3-entry input)
    v_lo: float  # [m/s] kinematic below
    v_hi: float  # [m/s] dynamic above
    k_lt: float  # [kg] m h / L: load moved to the rear per m/s^2 of acceleration
    inv_tau_lt: float  # [1/s] load transfer lag
    fz_min: float  # [N] floor of an axle load


def dynamics_constants(vp: VehicleParams) -> DynamicsConstants:
    """Precompute the constants of :func:`vehicle_dynamics` from the car's parameters.

    Args:
        vp: the car.

    Returns:
        The constants as a NamedTuple of floats.
    """
    m = vp.mass_kg
    ff = vp.front_mass_fraction
    q = 0.5 * vp.air_density_kgpm3
    return DynamicsConstants(
        inv_m=1.0 / m,
        inv_iz=1.0 / vp.yaw_inertia_kgm2,
        lf=vp.lf_m,
        lr=vp.lr_m,
        inv_l=1.0 / vp.wheelbase_m,
        mu=vp.tyre.mu,
        b=vp.tyre.B,
        b_rear=vp.tyre.B * vp.tyre.rear_B_factor,
        c=vp.tyre.C,
        e=vp.tyre.E,
        fzf0=m * G_MPS2 * ff,
        fzr0=m * G_MPS2 * (1.0 - ff),
        kaf=q * vp.cla_m2 * ff,
        kar=q * vp.cla_m2 * (1.0 - ff),
        kdrag=q * vp.cda_m2,
        crr=vp.rolling_resistance,
        power_w=vp.power_limit_w,
        vmax=vp.max_speed_mps,
        rear_drive=vp.rear_drive_fraction,
        brake_front=vp.brake_front_fraction,
        v_lo=vp.kinematic_blend_low_mps,
        v_hi=vp.kinematic_blend_high_mps,
        k_lt=m * vp.cog_height_m / vp.wheelbase_m,
        inv_tau_lt=1.0 / vp.load_transfer_time_constant_s,
        fz_min=0.02 * m * G_MPS2,
    )


def axle_longitudinal(
    vx: float,
    ax_lt: float,
    f_drive: float,
    f_brake: float,
    p: DynamicsConstants,
    rear_drive: float | None = None,
    brake_front: float | None = None,
) -> tuple[float, float, float, float, float]:
    """Normal loads and longitudinal force requests of the two axles (before the friction limit).

    The same arithmetic as inside :func:`vehicle_dynamics` (which inlines it for speed).

    Args:
        vx: longitudinal velocity [m/s].
        ax_lt: load-transfer acceleration (state ``AX_LT``) [m/s^2].
        f_drive: requested drive force at the wheels, all together [N].
        f_brake: brake force, all wheels together [N].
        p: constants from :func:`dynamics_constants`.
        rear_drive: share of the drive force on the rear axle (None: ``p.rear_drive``).
        brake_front: share of the brake force on the front axle (None: ``p.brake_front``).

    Returns:
        ``(fz_front, fz_rear, fx_front, fx_rear, resist)`` [N]: axle loads, longitudinal force requests
        (drive after the power limit and top-speed taper, minus brake) and drag plus rolling resistance.
        At standstill with the brakes and rolling resistance holding the car all forces but the loads are 0.
    """
    v2 = vx * vx
    dfz = p.k_lt * ax_lt
    fzf = p.fzf0 + p.kaf * v2 - dfz
    fzr = p.fzr0 + p.kar * v2 + dfz
    if fzf < p.fz_min:
        fzf = p.fz_min
    if fzr < p.fz_min:
        fzr = p.fz_min
    if vx > 0.1 and f_drive * vx > p.power_w:
        f_drive = p.power_w / vx
    taper = (p.vmax - vx) * (1.0 / TOP_SPEED_BAND_MPS)
    if taper < 1.0:
        f_drive *= taper if taper > 0.0 else 0.0
    resist = p.crr * (fzf + fzr) + p.kdrag * v2
    if vx <= MOVING_MPS and f_drive <= f_brake + resist:
        return fzf, fzr, 0.0, 0.0, 0.0
    rd = p.rear_drive if rear_drive is None else rear_drive
    bf = p.brake_front if brake_front is None else brake_front
    fxf = f_drive * (1.0 - rd) - f_brake * bf
    fxr = f_drive * rd - f_brake * (1.0 - bf)
    return fzf, fzr, fxf, fxr, resist


def _rates(
    yaw: float,
    vx: float,
    vy: float,
    r: float,
    ax_lt: float,
    steer: float,
    cd: float,
    sd: float,
    f_drive: float,
    f_brake: float,
    rear_drive: float,
    brake_front: float,
    p: DynamicsConstants,
) -> tuple[float, float, float, float, float, float, float, float]:
    """The derivative on unpacked floats (``cd``, ``sd``: cosine and sine of ``steer``; ``rear_drive``,
    ``brake_front``: the axle shares of drive and brake force), the hot path."""
    (
        inv_m,
        inv_iz,
        lf,
        lr,
        inv_l,
        mu,
        b,
        b_rear,
        c,
        e,
        fzf0,
        fzr0,
        kaf,
        kar,
        kdrag,
        crr,
        power_w,
        vmax,
        _rear_drive,
        _brake_front,
        v_lo,
        v_hi,
        k_lt,
        inv_tau_lt,
        fz_min,
    ) = p
    # loads and longitudinal forces (as axle_longitudinal)
    v2 = vx * vx
    dfz = k_lt * ax_lt
    fzf = fzf0 + kaf * v2 - dfz
    fzr = fzr0 + kar * v2 + dfz
    if fzf < fz_min:
        fzf = fz_min
    if fzr < fz_min:
        fzr = fz_min
    if vx > 0.1 and f_drive * vx > power_w:
        f_drive = power_w / vx
    taper = (vmax - vx) * _INV_TOP_SPEED_BAND
    if taper < 1.0:
        f_drive *= taper if taper > 0.0 else 0.0
    resist = crr * (fzf + fzr) + kdrag * v2
    if vx <= MOVING_MPS and f_drive <= f_brake + resist:
        fxf = fxr = resist = 0.0
    else:
        fxf = f_drive * (1.0 - rear_drive) - f_brake * brake_front
        fxr = f_drive * rear_drive - f_brake * (1.0 - brake_front)
    # friction limit per axle
    fmf = mu * fzf
    fmr = mu * fzr
    if fxf > fmf:
        fxf = fmf
    elif fxf < -fmf:
        fxf = -fmf
    if fxr > fmr:
        fxr = fmr
    elif fxr < -fmr:
        fxr = -fmr
    fx_kin = fxf * cd + fxr - resist

    speed = _sqrt(v2 + vy * vy)
    if speed <= v_lo:
        lam = 0.0
    elif speed >= v_hi:
        lam = 1.0
    else:
        lam = (speed - v_lo) / (v_hi - v_lo)

    if lam < 1.0:
        ax_kin = fx_kin * inv_m
        k = sd / cd * inv_l
        r_kin = vx * k
        dvx_k = ax_kin
        dvy_k = ax_kin * k * lr + (r_kin * lr - vy) * _INV_KIN_RELAX
        dr_k = ax_kin * k + (r_kin - r) * _INV_KIN_RELAX
    if lam > 0.0:
        inv_vx = 1.0 / (vx if vx > SLIP_FLOOR_MPS else SLIP_FLOOR_MPS)
        d2 = fmf * fmf - fxf * fxf
        if d2 > 0.0:
            ba = b * (steer - _atan((vy + lf * r) * inv_vx))
            fyf = _sqrt(d2) * _sin(c * _atan(ba - e * (ba - _atan(ba))))
        else:
            fyf = 0.0
        d2 = fmr * fmr - fxr * fxr
        if d2 > 0.0:
            ba = -b_rear * _atan((vy - lr * r) * inv_vx)
            fyr = _sqrt(d2) * _sin(c * _atan(ba - e * (ba - _atan(ba))))
        else:
            fyr = 0.0
        fy_front = fxf * sd + fyf * cd
        fx_dyn = fx_kin - fyf * sd
        dvx = fx_dyn * inv_m + vy * r
        dvy = (fy_front + fyr) * inv_m - vx * r
        dr = (lf * fy_front - lr * fyr) * inv_iz
        if lam < 1.0:
            mk = 1.0 - lam
            dvx = lam * dvx + mk * dvx_k
            dvy = lam * dvy + mk * dvy_k
            dr = lam * dr + mk * dr_k
            ax_spec = (lam * fx_dyn + mk * fx_kin) * inv_m
        else:
            ax_spec = fx_dyn * inv_m
    else:
        dvx = dvx_k
        dvy = dvy_k
        dr = dr_k
        ax_spec = ax_kin

    cy = _cos(yaw)
    sy = _sin(yaw)
    return (
        vx * cy - vy * sy,
        vx * sy + vy * cy,
        r,
        dvx,
        dvy,
        dr,
        speed,
        (ax_spec - ax_lt) * inv_tau_lt,
    )


def vehicle_dynamics(x: Sequence[float], u: Sequence[float], p: DynamicsConstants) -> list[float]:
    """Time derivative of the state (see the module docstring for the indices and units).

    Args:
        x: state, 8 floats.
        u: input ``(steer_rad, drive_force_n, brake_force_n[, rear_drive_share, brake_front_share])``: actual
            road-wheel angle, requested drive force at the wheels (>= 0), brake force (>= 0), and optionally the
            rear axle's share of the drive force and the front axle's share of the brake force (0..1).
        p: constants from :func:`dynamics_constants`.

    Returns:
        ``dx/dt``, 8 floats, in the units of the state per second.
    """
    steer = u[0]
    rd, bf = (u[3], u[4]) if len(u) > 4 else (p.rear_drive, p.brake_front)
    return list(
        _rates(x[2], x[3], x[4], x[5], x[7], steer, math.cos(steer), math.sin(steer), u[1], u[2], rd, bf, p)
    )


def euler_step(x: Sequence[float], u: Sequence[float], p: DynamicsConstants, h: float) -> list[float]:
    """One explicit Euler step of :func:`vehicle_dynamics`.

    Args:
        x: state.
        u: input, held over the step.
        p: constants.
        h: step [s].

    Returns:
        The state after ``h``.
    """
    px, py, yaw, vx, vy, r, s, al = x
    if len(u) > 4:
        steer, fd, fb, rd, bf = u
    else:
        steer, fd, fb = u
        rd, bf = p.rear_drive, p.brake_front
    k = _rates(yaw, vx, vy, r, al, steer, math.cos(steer), math.sin(steer), fd, fb, rd, bf, p)
    return [
        px + h * k[0],
        py + h * k[1],
        yaw + h * k[2],
        vx + h * k[3],
        vy + h * k[4],
        r + h * k[5],
        s + h * k[6],
        al + h * k[7],
    ]


def rk4_step(x: Sequence[float], u: Sequence[float], p: DynamicsConstants, h: float) -> list[float]:
    """One classical fourth-order Runge-Kutta step of :func:`vehicle_dynamics`, the input held.

    Args:
        x: state.
        u: input, held over the step.
        p: constants.
        h: step [s].

    Returns:
        The state after ``h``.
    """
    px, py, yaw, vx, vy, r, s, al = x
    if len(u) > 4:
        steer, fd, fb, rd, bf = u
    else:
        steer, fd, fb = u
        rd, bf = p.rear_drive, p.brake_front
    cd = math.cos(steer)
    sd = math.sin(steer)
    hh = 0.5 * h
    a0, a1, a2, a3, a4, a5, a6, a7 = _rates(yaw, vx, vy, r, al, steer, cd, sd, fd, fb, rd, bf, p)
    b0, b1, b2, b3, b4, b5, b6, b7 = _rates(
        yaw + hh * a2, vx + hh * a3, vy + hh * a4, r + hh * a5, al + hh * a7, steer, cd, sd, fd, fb, rd, bf, p
    )
    c0, c1, c2, c3, c4, c5, c6, c7 = _rates(
        yaw + hh * b2, vx + hh * b3, vy + hh * b4, r + hh * b5, al + hh * b7, steer, cd, sd, fd, fb, rd, bf, p
    )
    d0, d1, d2, d3, d4, d5, d6, d7 = _rates(
        yaw + h * c2, vx + h * c3, vy + h * c4, r + h * c5, al + h * c7, steer, cd, sd, fd, fb, rd, bf, p
    )
    h6 = h / 6.0
    return [
        px + h6 * (a0 + 2.0 * (b0 + c0) + d0),
        py + h6 * (a1 + 2.0 * (b1 + c1) + d1),
        yaw + h6 * (a2 + 2.0 * (b2 + c2) + d2),
        vx + h6 * (a3 + 2.0 * (b3 + c3) + d3),
        vy + h6 * (a4 + 2.0 * (b4 + c4) + d4),
        r + h6 * (a5 + 2.0 * (b5 + c5) + d5),
        s + h6 * (a6 + 2.0 * (b6 + c6) + d6),
        al + h6 * (a7 + 2.0 * (b7 + c7) + d7),
    ]


Integrator = Callable[[Sequence[float], Sequence[float], DynamicsConstants, float], list[float]]
INTEGRATORS: dict[str, Integrator] = {"rk4": rk4_step, "euler": euler_step}


def integrate(
    x: Sequence[float], u: Sequence[float], p: DynamicsConstants, dt: float, integrator: str = "rk4"
) -> list[float]:
    """Advance the state by ``dt`` with the input held, in equal internal steps (see :func:`substeps`).

    Args:
        x: state.
        u: input ``(steer_rad, drive_force_n, brake_force_n[, rear_drive_share, brake_front_share])``.
        p: constants from :func:`dynamics_constants`.
        dt: time to advance [s], > 0.
        integrator: ``"rk4"`` or ``"euler"``.

    Returns:
        The state after ``dt`` (``vx`` floored at zero: no reversing).
    """
    try:
        step = INTEGRATORS[integrator]
    except KeyError:
        raise ValueError(f"unknown integrator {integrator!r} (one of {sorted(INTEGRATORS)})") from None
    n = substeps(x[VX], math.hypot(x[VX], x[VY]), dt, p, STABILITY[integrator])
    h = dt / n
    out = step(x, u, p, h)
    if out[VX] < 0.0:
        out[VX] = 0.0
    for _ in range(n - 1):
        out = step(out, u, p, h)
        if out[VX] < 0.0:
            out[VX] = 0.0
    return out


def substeps(vx: float, speed: float, dt: float, p: DynamicsConstants, stability: float) -> int:
    """Number of internal steps for ``dt``: each at most :data:`MAX_STEP_S` and short enough to be stable.

    The stiffness is estimated with Gershgorin's discs of the linear single-track model's lateral and yaw
    rows (``(Cf + Cr) / (m vx)`` and ``(lf^2 Cf + lr^2 Cr) / (Iz vx)`` plus their couplings, ``C = B C mu Fz``,
    ``vx`` floored at :data:`SLIP_FLOOR_MPS`), weighted by the dynamic share of the blend, plus the
    kinematic relaxation; the load-transfer lag is a separate mode.

    Args:
        vx: longitudinal velocity [m/s].
        speed: ground speed [m/s] (sets the kinematic/dynamic blend).
        dt: time to advance [s].
        p: constants.
        stability: largest stable ``h * rate`` of the integrator (:data:`STABILITY`).

    Returns:
        The number of internal steps, >= 1.
    """
    if speed <= p.v_lo:
        lam = 0.0
    elif speed >= p.v_hi:
        lam = 1.0
    else:
        lam = (speed - p.v_lo) / (p.v_hi - p.v_lo)
    rate = (1.0 - lam) * _INV_KIN_RELAX
    if lam > 0.0:
        v2 = vx * vx
        vf = vx if vx > SLIP_FLOOR_MPS else SLIP_FLOOR_MPS
        k = p.c * p.mu
        cf = k * p.b * (p.fzf0 + p.kaf * v2)
        cr = k * p.b_rear * (p.fzr0 + p.kar * v2)
        couple = abs(p.lr * cr - p.lf * cf) / vf
        row_lat = ((cf + cr) / vf + couple) * p.inv_m + vf
        row_yaw = ((p.lf * p.lf * cf + p.lr * p.lr * cr) / vf + couple) * p.inv_iz
        rate += lam * (row_lat if row_lat > row_yaw else row_yaw)
    if rate < p.inv_tau_lt:
        rate = p.inv_tau_lt
    return max(1, math.ceil(dt / MAX_STEP_S - 1e-9), math.ceil(dt * rate / stability - 1e-9))


@dataclass(frozen=True, slots=True)
class VehicleSnapshot:
    """The simulated car at one instant (ground truth).

    Pose of the CoG in the map frame; velocities, yaw rate and accelerations in base_link. ``ax``/``ay`` are
    the specific force an IMU at the CoG measures (centripetal terms included, gravity removed).
    """

    t_s: float  # [s] time since the sim was created or reset
    x: float  # [m]
    y: float  # [m]
    yaw: float  # [rad]
    vx: float  # [m/s]
    vy: float  # [m/s]
    yaw_rate: float  # [rad/s]
    steer_rad: float  # [rad] actual road-wheel angle
    ax: float  # [m/s^2]
    ay: float  # [m/s^2]
    distance_m: float  # [m]
    wheel_rpm: tuple[float, float, float, float]  # [rpm] fl, fr, rl, rr

    @property
    def speed(self) -> float:
        """Ground speed of the CoG [m/s]."""
        return math.hypot(self.vx, self.vy)

    def to_msg(self, stamp: float) -> VehicleState:
        """The snapshot as a ground-truth :class:`~autonomy.msgs.VehicleState` message.

        Args:
            stamp: message time [s].

        Returns:
            The message (frame ``map``).
        """
        return VehicleState(
            stamp, self.x, self.y, self.yaw, self.vx, self.vy, self.yaw_rate, self.ax, self.steer_rad
        )


def _finite(value: object, fallback: float) -> float:
    """``value`` as a float if it is a finite real number, else ``fallback``."""
    if type(value) is float:
        return value if -math.inf < value < math.inf else fallback
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        return fallback
    return v if math.isfinite(v) else fallback


def _slip_ratio(use: float, inv_cx: float, inv_bx: float, slip_peak: float) -> float:
    """Longitudinal slip ratio of a tyre that transmits ``use`` times its friction (signed, + driving).

    Inverse of ``use = sin(Cx atan(Bx slip))`` up to the peak; beyond it (the request exceeds the friction)
    the slip grows from the peak towards :data:`MAX_SLIP_RATIO` (locking or spinning).
    """
    mag = use if use >= 0.0 else -use
    if mag <= 1.0:
        s = math.tan(math.asin(mag) * inv_cx) * inv_bx
    else:
        s = slip_peak + (MAX_SLIP_RATIO - slip_peak) * (1.0 - math.exp(-3.0 * (mag - 1.0)))
    return s if use >= 0.0 else -s


def _wheel_surface_speed(v_ground: float, slip: float) -> float:
    """Wheel circumferential speed [m/s] (>= 0) at ground speed ``v_ground`` and slip ratio ``slip``."""
    if slip >= 0.0:
        v = v_ground + slip * (v_ground if v_ground > SPIN_REF_MPS else SPIN_REF_MPS)
    else:
        v = v_ground * (1.0 + slip)
    return v if v > 0.0 else 0.0


class VehicleSim:
    """The simulated car: dynamics, actuators, EBS and the measurements a real car would provide.

    Commands may arrive at any time and in any range: steering is clamped to ``+-max_steer_rad``, torque to
    ``[0, max_drive_torque_nm]``, brake to ``[0, 1]``; a non-finite steering or brake command keeps the last
    valid one, a non-finite torque command counts as zero. The axle shares (rear share of the torque, front
    share of the brake force) are clamped to ``[0, 1]``, a missing or non-finite one is the car's own split;
    each axle's torque is then capped at ``axle_drive_torque_max_nm`` (one motor per axle) and each axle's
    pressure at full (:func:`~autonomy.vehicle.params.brake_pressures`), so a share never adds force. ``params`` is read once, here: edits take effect
    in a new instance.

    Args:
        params: the car.
        x: initial CoG x in the map frame [m].
        y: initial CoG y [m].
        yaw: initial heading [rad].
        integrator: ``"rk4"`` (default) or ``"euler"``.
    """

    def __init__(
        self, params: VehicleParams, x: float, y: float, yaw: float, integrator: str = "rk4"
    ) -> None:
        if integrator not in INTEGRATORS:
            raise ValueError(f"unknown integrator {integrator!r} (one of {sorted(INTEGRATORS)})")
        for name, v in (("x", x), ("y", y), ("yaw", yaw)):
            if not math.isfinite(v):
                raise ValueError(f"initial pose {name} must be finite, got {v!r}")
        self.params = params
        self._p = dynamics_constants(params)
        self._integrator = integrator
        self._step_fn = INTEGRATORS[integrator]
        self._init_pose = (float(x), float(y), math.remainder(float(yaw), math.tau))
        tyre = params.tyre
        self._inv_radius = 1.0 / tyre.radius_m
        self._rpm_per_mps = 60.0 / (2.0 * math.pi * tyre.radius_m)
        self._half_track = 0.5 * params.track_m
        self._slip_peak = math.tan(0.5 * math.pi / tyre.Cx) / tyre.Bx
        self._inv_cx = 1.0 / tyre.Cx
        self._inv_bx = 1.0 / tyre.Bx
        self._max_torque = params.max_drive_torque_nm
        self._axle_torque = params.axle_drive_torque_max_nm
        self._rear_default = params.rear_drive_fraction
        self._balance = params.brake_front_fraction
        self._max_brake_n = params.max_brake_force_n
        self._ebs_force_n = params.mass_kg * params.ebs_decel_mps2
        self._max_steer = params.max_steer_rad
        self._steer_rate = params.max_steer_rate_radps
        self._steer_delay = params.steer_delay_s
        self._ebs_reaction = params.ebs_reaction_s
        self._tau_torque = params.torque_time_constant_s
        self._tau_brake = params.brake_time_constant_s
        p = self._p
        self._roll_static_n = p.crr * (p.fzf0 + p.fzr0)
        # a single integration step is stable for dt <= _dt_one at any vx <= _v_one and any speed (checked on
        # a grid of vx with the dynamic model fully blended in, the stiffest case)
        self._v_one = 1.2 * p.vmax + 5.0
        grid = [self._v_one * i / 400.0 for i in range(401)]
        worst = max(substeps(v, p.v_hi + v, MAX_STEP_S, p, STABILITY[integrator]) for v in grid)
        self._dt_one = MAX_STEP_S / worst
        self._lag_dt = -1.0
        self._a_torque = 1.0
        self._a_brake = 1.0
        self.reset()

    # ------------------------------------------------------------------------------------------ control
    def reset(self) -> None:
        """Back to the initial pose at standstill, actuators at rest, distance and time at zero."""
        x0, y0, yaw0 = self._init_pose
        self._x = [x0, y0, yaw0, 0.0, 0.0, 0.0, 0.0, 0.0]
        self._t = 0.0
        self._steer = 0.0
        self._steer_target = 0.0
        self._steer_cmd = 0.0
        self._steer_queue: deque[tuple[float, float]] = deque()
        self._torque_nm = 0.0
        self._brake = 0.0
        self._brake_cmd = 0.0
        self._ebs_since: float | None = None
        self._u = (0.0, 0.0, 0.0, self._rear_default, self._balance)
        self._ax = 0.0
        self._ay = 0.0
        self._wheel_cache: tuple[float, float, float, float] | None = (0.0, 0.0, 0.0, 0.0)

    def set_pose(self, x: float, y: float, yaw: float) -> None:
        """Move the CoG to a new pose; velocities, actuators and the distance are kept.

        Args:
            x: CoG x in the map frame [m].
            y: CoG y [m].
            yaw: heading [rad].
        """
        for name, v in (("x", x), ("y", y), ("yaw", yaw)):
            if not math.isfinite(v):
                raise ValueError(f"pose {name} must be finite, got {v!r}")
        self._x[X] = float(x)
        self._x[Y] = float(y)
        self._x[YAW] = math.remainder(float(yaw), math.tau)

    def step(
        self,
        dt: float,
        steer_cmd_rad: float,
        torque_cmd_nm: float,
        brake_cmd: float,
        ebs_active: bool,
        rear_torque_share: float | None = None,
        brake_front_share: float | None = None,
    ) -> None:
        """Advance the car by ``dt`` under the given requests.

        Args:
            dt: time step [s], > 0 (longer steps are split into internal steps of at most 5 ms).
            steer_cmd_rad: road-wheel steering request [rad], + left; reaches the wheels after
                ``steer_delay_s``, then at most ``max_steer_rate_radps``.
            torque_cmd_nm: total drive torque request at the wheels [N m], >= 0.
            brake_cmd: service brake request, fraction 0..1 of full hydraulic pressure.
            ebs_active: the emergency brake is triggered: drive torque is cut at once, after
                ``ebs_reaction_s`` the brakes decelerate the car at ``ebs_decel_mps2`` (as far as the tyres
                allow) to standstill and hold it (at the car's hydraulic balance).
            rear_torque_share: share of the torque on the rear axle, 0..1 (None: ``rear_drive_fraction``).
            brake_front_share: share of the brake force on the front axle, 0..1 (None: ``brake_front_fraction``).

        Raises:
            ValueError: ``dt`` is not a positive finite number.
        """
        if not 0.0 < dt < math.inf:
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
        t = self._t
        # ---- commands: clamp, and replace what is not a finite number
        ms = self._max_steer
        steer_cmd = _finite(steer_cmd_rad, self._steer_cmd)
        self._steer_cmd = steer_cmd = -ms if steer_cmd < -ms else ms if steer_cmd > ms else steer_cmd
        torque = _finite(torque_cmd_nm, 0.0)
        torque = 0.0 if torque < 0.0 else self._max_torque if torque > self._max_torque else torque
        brake = _finite(brake_cmd, self._brake_cmd)
        self._brake_cmd = brake = 0.0 if brake < 0.0 else 1.0 if brake > 1.0 else brake
        # ---- steering: dead time, then rate limit (the angle limit is on the command)
        q = self._steer_queue
        q.append((t + self._steer_delay, steer_cmd))
        while q and q[0][0] <= t + 1e-9:
            self._steer_target = q.popleft()[1]
        dmax = self._steer_rate * dt
        ds = self._steer_target - self._steer
        self._steer += -dmax if ds < -dmax else dmax if ds > dmax else ds
        # ---- torque and brake lags, EBS
        if dt != self._lag_dt:
            self._set_lags(dt)
        self._brake += (brake - self._brake) * self._a_brake
        balance = self._balance
        front = balance if brake_front_share is None else share_or(brake_front_share, balance)
        if front == balance:
            f_brake = self._brake * self._max_brake_n
        else:
            pf, pr = brake_pressures(self._brake, front, balance)
            ff = pf * balance
            fb = ff + pr * (1.0 - balance)
            f_brake = fb * self._max_brake_n
            front = ff / fb if fb > 0.0 else balance
        if ebs_active:
            if self._ebs_since is None:
                self._ebs_since = t
            self._torque_nm = 0.0
            if t - self._ebs_since >= self._ebs_reaction - 1e-9 and f_brake < self._ebs_force_n:
                f_brake = self._ebs_force_n
                front = balance
        else:
            self._ebs_since = None
            self._torque_nm += (torque - self._torque_nm) * self._a_torque
        rear = self._rear_default if rear_torque_share is None else share_or(rear_torque_share, self._rear_default)
        tq = self._torque_nm
        tr = tq * rear
        tf = tq - tr
        cap = self._axle_torque
        if tr > cap or tf > cap:
            tr = cap if tr > cap else tr
            tf = cap if tf > cap else tf
            tq = tr + tf
            rear = tr / tq if tq > 0.0 else rear
        f_drive = tq * self._inv_radius
        u = (self._steer, f_drive, f_brake, rear, front)
        # ---- integrate (one step when dt and the speed are inside the precomputed stable range)
        x0 = self._x
        p = self._p
        if dt <= self._dt_one and x0[VX] <= self._v_one:
            x1 = self._step_fn(x0, u, p, dt)
            if x1[VX] < 0.0:
                x1[VX] = 0.0
        else:
            x1 = integrate(x0, u, p, dt, self._integrator)
        # ---- standstill hold: no creeping, no reversing
        if (
            x1[VX] <= SNAP_MPS
            and -SNAP_MPS <= x1[VY] <= SNAP_MPS
            and -SNAP_MPS <= x1[R] <= SNAP_MPS
            and f_drive <= f_brake + self._roll_static_n
        ):
            x1[VX] = 0.0
            x1[VY] = 0.0
            x1[R] = 0.0
        if not math.isfinite(sum(x1)):
            log.warning("vehicle dynamics diverged (state %s, input %s): the car is stopped in place", x1, u)
            x1 = [x0[X], x0[Y], x0[YAW], 0.0, 0.0, 0.0, x0[S], 0.0]
        yaw = x1[YAW]
        if yaw > math.pi or yaw < -math.pi:
            x1[YAW] = math.remainder(yaw, math.tau)
        # ---- IMU-like accelerations from the mean derivative over the step
        inv_dt = 1.0 / dt
        r_m = 0.5 * (x0[R] + x1[R])
        self._ax = (x1[VX] - x0[VX]) * inv_dt - 0.5 * (x0[VY] + x1[VY]) * r_m
        self._ay = (x1[VY] - x0[VY]) * inv_dt + 0.5 * (x0[VX] + x1[VX]) * r_m
        self._x = x1
        self._u = u
        self._t = t + dt
        self._wheel_cache = None

    def _set_lags(self, dt: float) -> None:
        self._lag_dt = dt
        tt = self._tau_torque
        tb = self._tau_brake
        self._a_torque = 1.0 - math.exp(-dt / tt) if tt > 0.0 else 1.0
        self._a_brake = 1.0 - math.exp(-dt / tb) if tb > 0.0 else 1.0

    # ------------------------------------------------------------------------------------------ outputs
    @property
    def t_s(self) -> float:
        """Time since the sim was created or reset [s]."""
        return self._t

    @property
    def x(self) -> float:
        """CoG x in the map frame [m]."""
        return self._x[X]

    @property
    def y(self) -> float:
        """CoG y in the map frame [m]."""
        return self._x[Y]

    @property
    def yaw(self) -> float:
        """Heading [rad], in (-pi, pi]."""
        return self._x[YAW]

    @property
    def vx(self) -> float:
        """Longitudinal velocity of the CoG in base_link [m/s]."""
        return self._x[VX]

    @property
    def vy(self) -> float:
        """Lateral velocity of the CoG in base_link [m/s], + left."""
        return self._x[VY]

    @property
    def yaw_rate(self) -> float:
        """Yaw rate [rad/s], + counter-clockwise."""
        return self._x[R]

    @property
    def steer_rad(self) -> float:
        """Actual road-wheel steering angle [rad], + left."""
        return self._steer

    @property
    def ax(self) -> float:
        """Longitudinal specific force at the CoG in base_link [m/s^2] (what an IMU there measures)."""
        return self._ax

    @property
    def ay(self) -> float:
        """Lateral specific force at the CoG in base_link [m/s^2], centripetal term included."""
        return self._ay

    @property
    def speed(self) -> float:
        """Ground speed of the CoG [m/s]."""
        return math.hypot(self._x[VX], self._x[VY])

    @property
    def distance_m(self) -> float:
        """Distance travelled by the CoG since creation or reset [m]."""
        return self._x[S]

    @property
    def torque_nm(self) -> float:
        """Actual drive torque at the wheels, all together [N m] (after the lag; zero while the EBS is on)."""
        return self._torque_nm

    @property
    def axle_torques_nm(self) -> tuple[float, float]:
        """Drive torque applied in the last step at the front and rear wheels [N m] (after the axle caps)."""
        tq = self._u[U_DRIVE] / self._inv_radius
        return tq * (1.0 - self._u[U_REAR]), tq * self._u[U_REAR]

    @property
    def brake_front_share(self) -> float:
        """Front axle's share of the brake force applied in the last step."""
        return self._u[U_BFRONT]

    @property
    def brake_force_n(self) -> float:
        """Hydraulic brake force applied in the last step, all wheels together [N] (EBS included)."""
        return self._u[U_BRAKE]

    @property
    def wheel_rpm(self) -> tuple[float, float, float, float]:
        """Wheel rotational speeds (fl, fr, rl, rr) [rpm], >= 0.

        Each wheel's ground speed along its heading (track width and yaw rate make the inner wheels slower),
        times ``1 + slip ratio``; the slip ratio comes from the axle's share of its friction that the
        longitudinal request uses (inverse longitudinal magic formula ``sin(Cx atan(Bx slip))``), and
        grows towards locking (braking) or spinning (driving) when the request exceeds the friction.
        """
        if self._wheel_cache is None:
            self._wheel_cache = self._wheel_rpm()
        return self._wheel_cache

    def _wheel_rpm(self) -> tuple[float, float, float, float]:
        x = self._x
        vx, vy, r = x[VX], x[VY], x[R]
        steer, f_drive, f_brake, rear, front = self._u
        p = self._p
        fzf, fzr, fxf, fxr, _ = axle_longitudinal(vx, x[AX_LT], f_drive, f_brake, p, rear, front)
        inv_cx, inv_bx, peak = self._inv_cx, self._inv_bx, self._slip_peak
        sf = _slip_ratio(fxf / (p.mu * fzf), inv_cx, inv_bx, peak) if fxf != 0.0 else 0.0
        sr = _slip_ratio(fxr / (p.mu * fzr), inv_cx, inv_bx, peak) if fxr != 0.0 else 0.0
        ht = self._half_track * r
        cd = math.cos(steer)
        vyf = (vy + p.lf * r) * math.sin(steer)
        k = self._rpm_per_mps
        return (
            _wheel_surface_speed((vx - ht) * cd + vyf, sf) * k,
            _wheel_surface_speed((vx + ht) * cd + vyf, sf) * k,
            _wheel_surface_speed(vx - ht, sr) * k,
            _wheel_surface_speed(vx + ht, sr) * k,
        )

    def footprint_center(self) -> tuple[float, float]:
        """Centre of the car's footprint in the map frame [m] (``footprint_offset_m`` ahead of the CoG)."""
        off = self.params.footprint_offset_m
        yaw = self._x[YAW]
        return self._x[X] + off * math.cos(yaw), self._x[Y] + off * math.sin(yaw)

    def state(self) -> VehicleSnapshot:
        """A frozen snapshot of the ground truth."""
        x = self._x
        return VehicleSnapshot(
            self._t,
            x[X],
            x[Y],
            x[YAW],
            x[VX],
            x[VY],
            x[R],
            self._steer,
            self._ax,
            self._ay,
            x[S],
            self.wheel_rpm,
        )

"""Speed profiles under the friction circle, and the quasi-steady-state (QSS) limit lap time.

The tyres' combined force is bounded by a friction circle whose radius grows with downforce:
``F_max(v) = mu * (m g + 0.5 rho ClA v^2)``; longitudinally the axles' split and the load transfer bound it
further (:func:`traction_limits`): with the controller's split by grip (``split="load"``, the default) only the
per-axle motor torque cap is left of it, with the car's fixed drive split and brake balance
(``split="fixed"``) the weaker axle's friction. Along a path with curvature ``kappa`` the lateral force is
``m v^2 kappa``; what remains of the circle is available longitudinally. Driving force is further limited by
the motor torque and the power (``F v <= P``), and aerodynamic drag plus rolling resistance act against the
motion. The profile is the pointwise minimum of

* the lateral limit ``v^2 (m kappa - 0.5 mu rho ClA) <= mu m g`` (and the top speed),
* a forward pass that accelerates as hard as the remaining grip, the power and the torque allow, and
* a backward pass that brakes as hard as the remaining grip (plus drag) allows.

Accelerations are evaluated at the speed at the start of each segment (the backward pass solves for it with
a short fixed-point iteration), so the result satisfies the limits segment by segment. Closed loops run each
pass over two laps, so the speed where the lap closes is consistent.

``qss_lap_time`` is the limit lap time of the car on a layout: the minimum-curvature raceline and this profile
at full grip, which the benchmarks print beside every lap time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from autonomy.planning.geometry import arc_length, discrete_curvature
from autonomy.vehicle.params import VehicleParams, split_force_limit

G = 9.81  # [m/s^2]


def traction_limits(
    vehicle: VehicleParams, v_mps: float, share: float = 1.0, split: str = "load"
) -> tuple[float, float]:
    """Largest total drive and brake force the axles transmit [N], with longitudinal load transfer.

    Each axle transmits at most ``share * mu`` times its load; the load moves by ``F h / L`` towards the rear
    when driving and towards the front when braking. Downforce is split like the static weight. With
    ``split="load"`` the force is split between the axles by their load (the controller's
    ``MissionParams.torque_split``), each drive axle capped at its motor (``axle_drive_torque_max_nm``) and each
    brake axle at full pressure: the whole car's friction where the caps allow. With ``split="fixed"`` each
    axle takes the car's share (``rear_drive_fraction`` driving, ``brake_front_fraction`` braking).

    Args:
        vehicle: the car; v_mps: speed (for the downforce); share: the share of the friction to use.
        split: ``"load"`` or ``"fixed"``.

    Returns:
        ``(drive_n, brake_n)``.
    """
    mu = share * vehicle.tyre.mu
    w = vehicle.mass_kg * G + vehicle.downforce_n(v_mps)
    wf, wr = w * vehicle.front_mass_fraction, w * (1.0 - vehicle.front_mass_fraction)
    h_l = vehicle.cog_height_m / vehicle.wheelbase_m
    if split == "load":
        cap = vehicle.axle_drive_torque_max_nm / vehicle.tyre.radius_m
        bal = vehicle.brake_front_fraction
        fb = vehicle.max_brake_force_n
        drive = split_force_limit(wf, wr, h_l, 0.0, 0.0, mu, cap, cap)
        brake = split_force_limit(wf, wr, -h_l, 0.0, 0.0, mu, bal * fb, (1.0 - bal) * fb)
        return drive, brake
    if split != "fixed":
        raise ValueError(f"split must be 'fixed' or 'load', got {split!r}")
    k = mu * h_l

    def limit(share_f: float, w_f: float, w_r: float, to_rear: bool) -> float:
        # F share_f <= mu (w_f -/+ F h/L) and F share_r <= mu (w_r +/- F h/L)
        share_r = 1.0 - share_f
        sf = share_f + k if to_rear else share_f - k
        sr = share_r - k if to_rear else share_r + k
        out = math.inf
        if share_f > 0.0:
            out = min(out, mu * w_f / sf) if sf > 1e-9 else out
        if share_r > 0.0:
            out = min(out, mu * w_r / sr) if sr > 1e-9 else out
        return out

    drive = limit(1.0 - vehicle.rear_drive_fraction, wf, wr, to_rear=True)
    brake = limit(vehicle.brake_front_fraction, wf, wr, to_rear=False)
    return drive, brake


@dataclass(frozen=True, slots=True)
class AxleTable:
    """Per-axle combined-slip limits of the total drive and brake force on a (speed, lateral acceleration) grid.

    Each entry is :func:`autonomy.control.grip.axle_force_limits` at that speed and lateral acceleration: both
    axles inside their friction circles with the lateral force of the yaw balance, the load transfer of the
    force itself and the axle split. The controller caps its force with the same function, so a profile
    built on this table asks for nothing the controller would refuse (the whole-car friction circle alone
    lets the profile brake into a turn harder than the lightly loaded rear can take).

    Attributes:
        v_step_mps, ay_step_mps2: grid steps; nv, na: grid sizes (speed 0 .. (nv - 1) v_step, lateral
            acceleration 0 .. (na - 1) ay_step; beyond the last lateral row both limits are 0).
        drive_n, brake_n: flattened ``nv x na`` forces [N], row-major in speed.
    """

    v_step_mps: float
    ay_step_mps2: float
    nv: int
    na: int
    drive_n: list[float]
    brake_n: list[float]

    def lookup(self, values: list[float], v: float, ay: float) -> float:
        """Bilinear interpolation of ``values`` (``drive_n`` or ``brake_n``) at speed ``v`` and ``|ay|``."""
        return _table_lookup(values, self.v_step_mps, self.ay_step_mps2, self.nv, self.na, v, abs(ay))


def _table_lookup(values: list[float], dv: float, da: float, nv: int, na: int, v: float, ay: float) -> float:
    x = v / dv
    if x < 0.0:
        x = 0.0
    i = int(x)
    if i >= nv - 1:
        i, fx = nv - 2, 1.0
    else:
        fx = x - i
    y = ay / da
    j = int(y)
    if j >= na - 1:
        return 0.0
    fy = y - j
    r0 = i * na + j
    r1 = r0 + na
    a = values[r0] + fy * (values[r0 + 1] - values[r0])
    b = values[r1] + fy * (values[r1 + 1] - values[r1])
    return a + fx * (b - a)


_AXLE_TABLES: dict[tuple[Any, ...], AxleTable] = {}


def axle_table(vehicle: VehicleParams, grip_scale: float = 1.0, split: str = "load") -> AxleTable:
    """The :class:`AxleTable` of ``vehicle`` at ``grip_scale`` of its friction (cached per car and split).

    The grid reaches the car's top speed in 0.5 m/s steps and the largest lateral acceleration its tyres can
    carry (with downforce at top speed) in 0.25 m/s^2 steps.
    """
    from autonomy.control.grip import axle_force_limits

    key = (vehicle.model_dump_json(), grip_scale, split)
    hit = _AXLE_TABLES.get(key)
    if hit is not None:
        return hit
    dv, da = 0.5, 0.25
    v_top = float(vehicle.max_speed_mps)
    nv = int(math.ceil(v_top / dv)) + 2
    ay_top = grip_scale * vehicle.tyre.mu * (G + vehicle.downforce_n(v_top + dv) / vehicle.mass_kg)
    na = int(math.ceil(ay_top / da)) + 2
    drive: list[float] = []
    brake: list[float] = []
    for i in range(nv):
        for j in range(na):
            d, b = axle_force_limits(vehicle, i * dv, j * da, grip_scale, split)  # type: ignore[arg-type]
            drive.append(float(d))
            brake.append(float(b))
    table = AxleTable(dv, da, nv, na, drive, brake)
    if len(_AXLE_TABLES) > 32:
        _AXLE_TABLES.clear()
    _AXLE_TABLES[key] = table
    return table


@dataclass(frozen=True, slots=True)
class SpeedLimits:
    """Limits of a speed profile.

    Attributes:
        mu: friction coefficient of the circle (the tyre's peak, times a grip share for planning).
        mass_kg, cla_m2, cda_m2, rho_kgpm3, crr: car and air properties.
        power_w: drive power limit at the wheels [W]; drive_force_n: torque limit at the wheels / radius [N].
        v_max_mps: top speed; a_lat_max_mps2 / a_brake_max_mps2 / a_accel_max_mps2: optional extra
            budgets (inf for the physical limit only).
        drive_traction, brake_traction: the axles' longitudinal limit (drive split, brake balance, load
            transfer) as a multiple of the wheel load ``m g + downforce``.
        axles: per-axle combined-slip limits (None: the whole car's friction circle only).
        a_lat_per_v2: the lateral budget's growth with speed [s^2/m^2]: ``a_lat_max (1 + a_lat_per_v2 v^2)``
            (e.g. ``downforce_per_v2``: it grows as the grip does with the downforce).
    """

    mu: float
    mass_kg: float
    cla_m2: float
    cda_m2: float
    rho_kgpm3: float
    crr: float
    power_w: float
    drive_force_n: float
    v_max_mps: float
    a_lat_max_mps2: float = math.inf
    a_brake_max_mps2: float = math.inf
    a_accel_max_mps2: float = math.inf
    drive_traction: float = math.inf
    brake_traction: float = math.inf
    axles: AxleTable | None = None
    a_lat_per_v2: float = 0.0

    @staticmethod
    def from_vehicle(
        vehicle: VehicleParams,
        grip_scale: float = 1.0,
        v_max_mps: float | None = None,
        a_lat_max_mps2: float = math.inf,
        a_brake_max_mps2: float = math.inf,
        a_accel_max_mps2: float = math.inf,
        axle_limits: bool = False,
        split: str = "load",
        combined: bool = False,
        a_lat_per_v2: float = 0.0,
    ) -> SpeedLimits:
        """Limits of ``vehicle`` at ``grip_scale`` times its tyre friction, with optional budgets.

        ``axle_limits`` adds the axles' longitudinal limits (``split``: the controller's axle split, see
        :func:`traction_limits`; load transfer) to the friction circle: what the car can follow; without, the
        classic QSS limit. ``combined`` (with ``axle_limits``) also keeps each axle inside its own friction
        circle while it corners (:class:`AxleTable`): the controller's caps.
        """
        w0 = vehicle.mass_kg * G
        drive_n, brake_n = (
            traction_limits(vehicle, 0.0, grip_scale, split) if axle_limits else (math.inf, math.inf)
        )
        return SpeedLimits(
            mu=vehicle.tyre.mu * grip_scale,
            mass_kg=vehicle.mass_kg,
            cla_m2=vehicle.cla_m2,
            cda_m2=vehicle.cda_m2,
            rho_kgpm3=vehicle.air_density_kgpm3,
            crr=vehicle.rolling_resistance,
            power_w=vehicle.power_limit_w,
            drive_force_n=vehicle.max_drive_torque_nm / vehicle.tyre.radius_m,
            v_max_mps=vehicle.max_speed_mps if v_max_mps is None else min(v_max_mps, vehicle.max_speed_mps),
            a_lat_max_mps2=a_lat_max_mps2,
            a_brake_max_mps2=a_brake_max_mps2,
            a_accel_max_mps2=a_accel_max_mps2,
            drive_traction=drive_n / w0,
            brake_traction=brake_n / w0,
            axles=axle_table(vehicle, grip_scale, split) if axle_limits and combined else None,
            a_lat_per_v2=a_lat_per_v2,
        )

    def grip_n(self, v: float) -> float:
        """Radius of the friction circle at speed ``v`` [N]."""
        return self.mu * (self.mass_kg * G + 0.5 * self.rho_kgpm3 * self.cla_m2 * v * v)

    def resistance_n(self, v: float) -> float:
        """Drag plus rolling resistance at speed ``v`` [N]."""
        down = 0.5 * self.rho_kgpm3 * self.cla_m2 * v * v
        return 0.5 * self.rho_kgpm3 * self.cda_m2 * v * v + self.crr * (self.mass_kg * G + down)

    def lateral_limit(self, kappa: np.ndarray) -> np.ndarray:
        """Highest steady speed at each curvature [m/s] (friction circle with downforce, budgets, top speed)."""
        k = np.abs(np.asarray(kappa, dtype=float))
        m = self.mass_kg
        den = m * k - 0.5 * self.mu * self.rho_kgpm3 * self.cla_m2
        with np.errstate(divide="ignore", invalid="ignore"):
            v_grip = np.where(den > 1e-12, np.sqrt(self.mu * m * G / np.maximum(den, 1e-12)), np.inf)
        v_budget = budget_speed(k, self.a_lat_max_mps2, self.a_lat_per_v2)
        return np.minimum(np.minimum(v_grip, v_budget), self.v_max_mps)

    def accel(self, v: float, kappa: float) -> float:
        """Largest acceleration at speed ``v`` on curvature ``kappa`` [m/s^2] (may be negative)."""
        m = self.mass_kg
        fy = m * v * v * abs(kappa)
        fmax = self.grip_n(v)
        fx_grip = math.sqrt(max(fmax * fmax - fy * fy, 0.0))
        load = m * G + 0.5 * self.rho_kgpm3 * self.cla_m2 * v * v
        fx = min(fx_grip, self.drive_force_n, self.power_w / max(v, 0.1), self.drive_traction * load)
        if self.axles is not None:
            fx = min(fx, self.axles.lookup(self.axles.drive_n, v, v * v * kappa))
        a = (fx - self.resistance_n(v)) / m
        return min(a, self.a_accel_max_mps2)

    def decel(self, v: float, kappa: float) -> float:
        """Largest deceleration at speed ``v`` on curvature ``kappa`` [m/s^2] (>= 0)."""
        m = self.mass_kg
        fy = m * v * v * abs(kappa)
        fmax = self.grip_n(v)
        fx_grip = math.sqrt(max(fmax * fmax - fy * fy, 0.0))
        load = m * G + 0.5 * self.rho_kgpm3 * self.cla_m2 * v * v
        fx = min(fx_grip, self.brake_traction * load)
        if self.axles is not None:
            fx = min(fx, self.axles.lookup(self.axles.brake_n, v, v * v * kappa))
        d = (fx + self.resistance_n(v)) / m
        return min(d, self.a_brake_max_mps2)


def budget_speed(kappa: np.ndarray, a_lat_mps2: float, a_lat_per_v2: float = 0.0) -> np.ndarray:
    """Highest speed at each curvature under a lateral budget that grows with speed [m/s]:
    ``v^2 |kappa| = a_lat (1 + a_lat_per_v2 v^2)`` (inf where the budget grows faster than the turn asks, or
    for an infinite budget)."""
    k = np.abs(np.asarray(kappa, dtype=float))
    if not math.isfinite(a_lat_mps2):
        return np.full(k.shape, np.inf)
    den = k - a_lat_mps2 * a_lat_per_v2
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 1e-12, np.sqrt(a_lat_mps2 / np.maximum(den, 1e-12)), np.inf)


def downforce_per_v2(vehicle: VehicleParams) -> float:
    """Downforce over the weight per (m/s)^2 [s^2/m^2]: the tyres' grip, and so the lateral budget of the
    planning profiles, grows by this share times v^2 (``v^2 kappa = a_lat (1 + c v^2)``)."""
    return vehicle.downforce_n(1.0) / (vehicle.mass_kg * G)


def speed_profile(
    s: np.ndarray,
    kappa: np.ndarray,
    limits: SpeedLimits,
    v_start: float | None = None,
    v_end: float | None = None,
    closed: bool = False,
) -> np.ndarray:
    """Fastest speed at each station that respects the limits.

    Args:
        s: (M,) arc length of the stations [m], increasing (closed: M + 1 entries, the last being the loop
            length, so that the last segment returns to the first station).
        kappa: (M,) curvature at the stations [1/m].
        limits: car and budget limits.
        v_start: speed at the first station [m/s] (open paths; None: free).
        v_end: speed at the last station [m/s] (open paths; None: free, 0 to stop there).
        closed: the stations form a loop (v_start / v_end ignored).

    Returns:
        (M,) speed [m/s].
    """
    kappa = np.asarray(kappa, dtype=float)
    n = len(kappa)
    if n == 0:
        return np.zeros(0)
    ds = np.diff(np.asarray(s, dtype=float))[: n if closed else n - 1]
    v_lat = limits.lateral_limit(kappa)
    if closed:
        # start both passes at the slowest corner and run two laps, so the loop closes consistently
        shift = int(np.argmin(v_lat))
        k = np.roll(kappa, -shift).tolist()
        d = np.roll(ds, -shift).tolist()
        vl = np.roll(v_lat, -shift).tolist()
        fwd = _forward(limits, k, d, vl, vl[0], laps=2)
        bwd = _backward(limits, k, d, vl, vl[0], laps=2)
        return np.roll(np.minimum(fwd, bwd), shift)
    k, d, vl = kappa.tolist(), ds.tolist(), v_lat.tolist()
    v0 = vl[0] if v_start is None else min(vl[0], max(float(v_start), 0.0))
    v1 = vl[-1] if v_end is None else min(vl[-1], max(float(v_end), 0.0))
    fwd = _forward(limits, k, d, vl, v0, laps=1)
    bwd = _backward(limits, k, d, vl, v1, laps=1)
    return np.minimum(fwd, bwd)


def _constants(lim: SpeedLimits) -> tuple[float, float, float, float, float, float, float, float, float]:
    m = lim.mass_kg
    kd = 0.5 * lim.rho_kgpm3 * lim.cla_m2
    return (
        m,
        lim.mu,
        m * G,
        kd,
        0.5 * lim.rho_kgpm3 * lim.cda_m2,
        lim.crr,
        lim.drive_force_n,
        lim.power_w,
        lim.a_accel_max_mps2,
    )


def _forward(
    lim: SpeedLimits, k: list[float], ds: list[float], vl: list[float], v0: float, laps: int
) -> np.ndarray:
    """Accelerate as hard as allowed from ``v0`` at station 0 (loops: ``laps`` times round).

    The same physics as :meth:`SpeedLimits.accel`, inlined for speed.
    """
    m, mu, mg, kd, cd, crr, f_drive, power, a_max = _constants(lim)
    trac = lim.drive_traction
    tab = lim.axles
    sqrt = math.sqrt
    n = len(vl)
    out = list(vl)
    out[0] = v = min(v0, vl[0])
    n_seg = len(ds)
    for _lap in range(laps):
        for i in range(n_seg):
            j = i + 1 if i + 1 < n else 0
            v_sq = v * v
            fy = m * v_sq * abs(k[i])
            fmax = mu * (mg + kd * v_sq)
            g2 = fmax * fmax - fy * fy
            fx = sqrt(g2) if g2 > 0.0 else 0.0
            if fx > f_drive:
                fx = f_drive
            ft = trac * (mg + kd * v_sq)
            if fx > ft:
                fx = ft
            if tab is not None:
                ft = _table_lookup(tab.drive_n, tab.v_step_mps, tab.ay_step_mps2, tab.nv, tab.na, v, fy / m)
                if fx > ft:
                    fx = ft
            fp = power / (v if v > 0.1 else 0.1)
            if fx > fp:
                fx = fp
            a = (fx - cd * v_sq - crr * (mg + kd * v_sq)) / m
            if a > a_max:
                a = a_max
            v2 = v_sq + 2.0 * a * ds[i]
            v = sqrt(v2) if v2 > 0.0 else 0.0
            if v > vl[j]:
                v = vl[j]
            out[j] = v
    return np.asarray(out)


def _backward(
    lim: SpeedLimits, k: list[float], ds: list[float], vl: list[float], v_last: float, laps: int
) -> np.ndarray:
    """Brake as hard as allowed into ``v_last`` at the last station (loops: into station 0, ``laps`` times).

    The speed at the start of each segment is found by two fixed-point steps on the braking capability at
    that speed; the smaller of the two capabilities is used, so the segment never needs more than the
    capability at its own start speed.
    """
    m, mu, mg, kd, cd, crr, _f, _p, _a = _constants(lim)
    b_max = lim.a_brake_max_mps2
    trac = lim.brake_traction
    tab = lim.axles
    sqrt = math.sqrt

    def decel(v: float, kap: float) -> float:
        v_sq = v * v
        load = mg + kd * v_sq
        fy = m * v_sq * kap
        fmax = mu * load
        g2 = fmax * fmax - fy * fy
        fx = sqrt(g2) if g2 > 0.0 else 0.0
        if fx > trac * load:
            fx = trac * load
        if tab is not None:
            ft = _table_lookup(tab.brake_n, tab.v_step_mps, tab.ay_step_mps2, tab.nv, tab.na, v, v_sq * kap)
            if fx > ft:
                fx = ft
        d = (fx + cd * v_sq + crr * load) / m
        return d if d < b_max else b_max

    n = len(vl)
    out = list(vl)
    n_seg = len(ds)
    closed = n_seg == n
    v = min(v_last, vl[0] if closed else vl[-1])
    if closed:
        out[0] = v
    else:
        out[-1] = v
    for _lap in range(laps):
        for i in range(n_seg - 1, -1, -1):
            kap = abs(k[i])
            two_ds = 2.0 * ds[i]
            v_sq = v * v
            d1 = decel(v, kap)
            v1 = sqrt(v_sq + two_ds * d1)
            if v1 > vl[i]:
                v1 = vl[i]
            d2 = decel(v1, kap)
            vi = sqrt(v_sq + two_ds * (d1 if d1 < d2 else d2))
            v = vi if vi < vl[i] else vl[i]
            out[i] = v
    return np.asarray(out)


def lap_time_s(s: np.ndarray, v: np.ndarray) -> float:
    """Time to drive stations ``s`` (M + 1 entries on a loop, or M on an open path) at speeds ``v`` (M,) [s].

    Each segment is driven at constant acceleration between its end speeds.
    """
    ds = np.diff(s)
    v0 = v[: len(ds)]
    v1 = np.append(v[1:], v[:1])[: len(ds)] if len(s) == len(v) + 1 else v[1:]
    vm = np.maximum(0.5 * (v0 + v1), 1e-6)
    return float(np.sum(ds / vm))


def _acceleration_run(track: Any, vehicle: VehicleParams) -> tuple[float, float]:
    """(run-up [m] of the car's front from staging to the start line, start to finish line [m]) of an
    acceleration layout; (0, 75) without the staging pose and lines."""
    try:
        x, y = (float(c) for c in track.start_xy)
        yaw = float(track.start_yaw)
        start = np.asarray(track.start_line, float).mean(axis=0)
        finish = np.asarray(track.finish_line, float).mean(axis=0)
    except (AttributeError, TypeError, ValueError):
        return 0.0, 75.0
    ux, uy = math.cos(yaw), math.sin(yaw)
    front_m = float(vehicle.footprint_offset_m) + 0.5 * float(vehicle.length_m)
    s_start = (start[0] - x) * ux + (start[1] - y) * uy
    s_finish = (finish[0] - x) * ux + (finish[1] - y) * uy
    if not (math.isfinite(s_start) and math.isfinite(s_finish)) or s_finish <= s_start:
        return 0.0, 75.0
    return max(0.0, s_start - front_m), s_finish - s_start


def qss_lap_time(track_or_boundaries: Any, vehicle: VehicleParams, ds_m: float = 1.0) -> float:
    """Quasi-steady-state limit lap time of ``vehicle`` on a layout [s], at the tyres' full grip.

    * closed layouts: the minimum-curvature raceline (within the track less half the car's width and the
      raceline margin) driven with the speed profile (friction circle with downforce, power, drag, top speed);
    * a skidpad (``kind == "skidpad"``): one timed circle on the lane centre radius, ``2 pi R / v_max(R)``;
    * an acceleration lane (``kind == "acceleration"``): from the car's front crossing the start line to it
      crossing the finish line, starting at rest from the layout's staging pose (``start_xy``, ``start_yaw``,
      ``start_line``, ``finish_line`` when given: the run-up the judge's timing sees too; else 75 m from
      standstill).

    Args:
        track_or_boundaries: an object with ordered closed ``left`` and ``right`` (K, 2) boundaries and
            optionally ``kind`` (e.g. :class:`autonomy.sim.track.Track`), or a tuple ``(left, right)``.
        vehicle: the car.
        ds_m: station spacing [m].

    Returns:
        The lap time [s].
    """
    from autonomy.planning.params import RacelineParams
    from autonomy.planning.raceline import min_curvature_raceline

    limits = SpeedLimits.from_vehicle(vehicle)
    kind = getattr(track_or_boundaries, "kind", "closed")
    if kind == "skidpad":
        radii = np.asarray(getattr(track_or_boundaries, "skidpad_radii", np.zeros((0, 2))), float)
        r = float(np.mean(radii)) if radii.size else 9.125
        v_circle = float(limits.lateral_limit(np.array([1.0 / r]))[0])
        return 2.0 * math.pi * r / v_circle
    if kind == "acceleration":
        run_up, length = _acceleration_run(track_or_boundaries, vehicle)
        s = np.arange(0.0, run_up + length + 1e-9, min(ds_m, 0.05))
        v = speed_profile(s, np.zeros(len(s)), limits, v_start=0.0)
        dt = 2.0 * np.diff(s) / np.maximum(v[:-1] + v[1:], 1e-9)
        t = np.concatenate([[0.0], np.cumsum(dt)])
        return float(np.interp(run_up + length, s, t) - np.interp(run_up, s, t))
    if isinstance(track_or_boundaries, tuple | list):
        left, right = track_or_boundaries
    else:
        left, right = track_or_boundaries.left, track_or_boundaries.right
    line = min_curvature_raceline(
        np.asarray(left, float),
        np.asarray(right, float),
        vehicle,
        RacelineParams(ds_m=ds_m),
        limit_turn=False,
    )
    s = arc_length(line.xy, closed=True)
    kappa = discrete_curvature(line.xy, closed=True)
    v = speed_profile(s, kappa, limits, closed=True)
    return lap_time_s(s, v)

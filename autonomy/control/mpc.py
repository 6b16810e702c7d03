"""Linear time-varying MPC for steering, on the dynamic bicycle model, solved with OSQP.

State (path-error coordinates, base_link velocities):

    0 e_y    lateral offset of the CoG from the path, + left [m]
    1 e_psi  heading error: yaw - path heading [rad]
    2 v_y    lateral velocity [m/s]
    3 r      yaw rate [rad/s]
    4 delta  road-wheel steering angle [rad]

Input: ``u = d delta / dt`` [rad/s]. Linear tyres; their cornering stiffness (``MpcParams.tyre_stiffness``):

* ``origin`` (the default): the magic formula's at zero slip on the static loads (``C = B C D``,
  ``D = mu F_z`` per axle). Cost: lateral and heading errors, the steering's distance from the steady-state
  steering of the path's curvature, and the steering rate.
* ``operating``: each step's secant stiffness where that step corners (:func:`operating_stiffness`): the
  axle's lateral force in steady cornering on the path's curvature at the planned speed (``m v^2 kappa``,
  yaw-balanced between the axles) over the slip angle that carries it, on the axle's load (downforce, the load
  transfer of the planned speed's slope) and within what the braking or driving force leaves of its grip. The
  heading error, lateral velocity, yaw rate and steering are costed off their values in steady cornering on
  the path (side slip ``lr kappa - alpha_r``, yaw rate ``v kappa``, the kinematic steering plus the slip
  angles' difference). Near the grip limit a tyre needs far more slip than its stiffness at the origin tells:
  on an 8 m circle at 0.85 of the grip the car settles 2.5 cm wide of it with ``operating`` and 9 cm with
  ``origin`` (12 cm against 2.5 at 0.9). Measured in closed loop (trackdrive, 10 laps, the 13 closed layouts,
  seeds 0-4): best laps 0.44 % faster, but in two of the 65 runs the car slid where it braked into a turn at
  the grip's edge and hit cones (in one the origin's MPC recovers from the same slide), so it is not the
  default.

Stability envelope (after Beal and Gerdes, "Model predictive control for vehicle stabilization at the limits
of handling", 2013): at every predicted step the rear slip ``|v_y - l_r r| / v`` keeps the model's rear force
``c_r alpha_r`` within ``rear_max_utilisation`` of what the rear axle can carry there (its load with downforce
and the planned speed's load transfer, less the longitudinal force's share: :func:`lateral_capacity`). The
bound is soft: a slack per step, costed linearly (an exact penalty) by ``envelope_weight``. Without it the
linear tyres promise the rear axle any force, and to settle on a line that turns in the MPC plans a yaw-rate
overshoot the rear cannot hold at the grip's edge: measured on the raceline of fsds_default (trackdrive, seeds
1 and 2), the car spun at 19 m/s (side slip 65 degrees, 9 and 7 cones); with the envelope the largest side slip
over 39 runs (13 layouts, seeds 0-2, 3 laps) fell from 65 to 7 degrees and the cones hit from 18 to 4.
The bound is the linear tyre's: the rear slip at which the model's force reaches that share, where the real
tyre gives about 77 % of its peak at 0.95; in a hairpin at the learnt grip the measured state starts beyond it
and the MPC holds back the rotation (10 laps, Hairpin and small_track_2, seeds 0-4: 9 cones with the envelope,
1 without; see README).

The costs of the last step weigh ``terminal_weight`` more. Along the horizon the speed follows the planned
profile and the path curvature enters the heading-error dynamics (``d e_psi/dt = r - v kappa``), so each step
has its own linear model (time varying). Steps are discretised with the trapezoidal (Tustin) rule, stable at
any speed. Constraints: steering angle and rate limits, and the envelope. The QP's sparsity never changes, so each step only
updates its numbers and OSQP warm starts from the previous solution.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from autonomy.control.params import MpcParams
from autonomy.control.pure_pursuit import MAX_STEADY_UTILISATION
from autonomy.estimation.tyres import inverse_magic_formula
from autonomy.vehicle.params import VehicleParams

NX, NU = 5, 1
G = 9.81


@dataclass(frozen=True, slots=True)
class MpcResult:
    """Steering of one MPC step.

    Attributes:
        steer_rad: command for the next control period; steer_rate_radps: the first planned rate.
        ok: the QP was solved; status: OSQP's status text; predicted: (N + 1, 5) predicted states.
    """

    steer_rad: float
    steer_rate_radps: float
    ok: bool
    status: str
    predicted: np.ndarray


def cornering_stiffness(vehicle: VehicleParams) -> tuple[float, float]:
    """Front and rear axle cornering stiffness [N/rad] of the magic formula at zero slip (static loads)."""
    t = vehicle.tyre
    fz_f = vehicle.mass_kg * G * vehicle.front_mass_fraction
    fz_r = vehicle.mass_kg * G * (1.0 - vehicle.front_mass_fraction)
    return t.B * t.C * t.mu * fz_f, t.B * t.C * t.mu * fz_r


_TABLE_U = np.linspace(0.0, MAX_STEADY_UTILISATION, 96)  # the axle's lateral force as a share of its grip


def _secant_table(b: float, c: float, e: float) -> np.ndarray:
    """``(u / alpha(u)) / (B C)`` on :data:`_TABLE_U`: the secant stiffness of the normalised magic formula
    at the share ``u`` of the grip, over its slope at the origin (1 at ``u = 0``)."""
    alpha = np.array([inverse_magic_formula(float(u), b, c, e)[0] for u in _TABLE_U[1:]])
    return np.concatenate([[1.0], _TABLE_U[1:] / (alpha * b * c)])


def operating_stiffness(
    vehicle: VehicleParams,
    v_mps: np.ndarray,
    kappa_1pm: np.ndarray,
    tables: tuple[np.ndarray, np.ndarray],
    ax_mps2: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Front and rear secant cornering stiffness [N/rad] (each (n,)) cornering at ``v_mps`` on ``kappa_1pm``
    while accelerating at ``ax_mps2`` (None: 0).

    Each axle carries its yaw-balanced share of ``m v^2 |kappa|`` on its load (static share of weight and
    downforce, plus the load transfer ``m a_x h / L``); its lateral capacity is what the longitudinal force
    leaves of ``mu F_z`` (friction circle, the force split so that both axles use the same share, as the speed
    controller's load split does). The stiffness is that force over the slip angle that carries it, capped at
    ``MAX_STEADY_UTILISATION`` of the capacity (``tables``: :func:`_secant_table` of the front and rear tyre).
    """
    t = vehicle.tyre
    m, wb = vehicle.mass_kg, vehicle.wheelbase_m
    v = np.maximum(np.asarray(v_mps, dtype=float), 0.0)
    d_f, d_r = lateral_capacity(vehicle, v, ax_mps2)
    f_y = m * v * v * np.abs(np.asarray(kappa_1pm, dtype=float))
    u_f = np.minimum(f_y * vehicle.lr_m / wb / d_f, MAX_STEADY_UTILISATION)
    u_r = np.minimum(f_y * vehicle.lf_m / wb / d_r, MAX_STEADY_UTILISATION)
    cf = t.B * t.C * d_f * np.interp(u_f, _TABLE_U, tables[0])
    cr = t.B * t.rear_B_factor * t.C * d_r * np.interp(u_r, _TABLE_U, tables[1])
    return cf, cr


def lateral_capacity(
    vehicle: VehicleParams, v_mps: np.ndarray, ax_mps2: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Lateral force [N] each axle can carry (each (n,)) at ``v_mps`` while accelerating at ``ax_mps2``
    (None: 0): ``mu F_z`` on the axle's load (static share of weight and downforce, plus the load transfer
    ``m a_x h / L``), less what the longitudinal force takes of its friction circle (drag helps braking,
    costs driving; the force split so that both axles use the same share)."""
    t = vehicle.tyre
    m, wb = vehicle.mass_kg, vehicle.wheelbase_m
    v = np.maximum(np.asarray(v_mps, dtype=float), 0.0)
    ax = np.zeros(len(v)) if ax_mps2 is None else np.asarray(ax_mps2, dtype=float)
    w = m * G + 0.5 * vehicle.air_density_kgpm3 * vehicle.cla_m2 * v * v
    dfz = m * ax * vehicle.cog_height_m / wb
    fz_f = np.maximum(w * vehicle.front_mass_fraction - dfz, 0.05 * w)
    fz_r = np.maximum(w - fz_f, 0.05 * w)
    drag = 0.5 * vehicle.air_density_kgpm3 * vehicle.cda_m2 * v * v
    u_x = np.minimum(np.abs(m * ax + drag) / (t.mu * (fz_f + fz_r)), MAX_STEADY_UTILISATION)
    lat = np.sqrt(1.0 - u_x * u_x)
    return t.mu * fz_f * lat, t.mu * fz_r * lat


class LateralMpc:
    """LTV MPC steering controller; keep one instance per car (it holds the warm-started solver)."""

    def __init__(self, params: MpcParams, vehicle: VehicleParams) -> None:
        self.params = params
        self.vehicle = vehicle
        self.N = params.horizon
        self.cf, self.cr = cornering_stiffness(vehicle)
        self._build()

    @functools.cached_property
    def _tables(self) -> tuple[np.ndarray, np.ndarray]:
        """The front and rear tyre's :func:`_secant_table` (built on first use: only ``operating`` needs them)."""
        tyre = self.vehicle.tyre
        return (
            _secant_table(tyre.B, tyre.C, tyre.E),
            _secant_table(tyre.B * tyre.rear_B_factor, tyre.C, tyre.E),
        )

    # ------------------------------------------------------------------------------------- QP set-up
    def _build(self) -> None:
        N, p = self.N, self.params
        nxs = NX * (N + 1)
        self.nz = nxs + NU * N + N  # states, steering rates, the envelope's slacks
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        # x_0 = x_init
        rows.append(np.arange(NX))
        cols.append(np.arange(NX))
        # x_{k+1} - Ad_k x_k - Bd_k u_k = g_k ; Ad pattern: rows 0..3 dense, row 4 only on delta
        ad_r, ad_c = np.nonzero(self._ad_pattern())
        self._ad_idx = (ad_r, ad_c)
        for k in range(N):
            r0 = NX * (k + 1)
            rows.append(r0 + np.arange(NX))
            cols.append(NX * (k + 1) + np.arange(NX))
            rows.append(r0 + ad_r)
            cols.append(NX * k + ad_c)
            rows.append(r0 + np.arange(NX))
            cols.append(np.full(NX, nxs + k))
        m_eq = NX * (N + 1)
        # bounds: steering angle at k = 1..N, steering rate at k = 0..N-1
        rows.append(m_eq + np.arange(N))
        cols.append(NX * np.arange(1, N + 1) + 4)
        rows.append(m_eq + N + np.arange(N))
        cols.append(nxs + np.arange(N))
        # the rear slip envelope at k = 1..N: v_y - l_r r - s_k <= b_k, v_y - l_r r + s_k >= -b_k, s_k >= 0
        n_plain = sum(len(x) for x in rows)
        env = m_eq + 2 * N + np.arange(2 * N)
        ks = np.tile(np.arange(1, N + 1), 2)
        slack = nxs + NU * N + np.tile(np.arange(N), 2)
        rows += [env, env, env, m_eq + 4 * N + np.arange(N)]
        cols += [NX * ks + 2, NX * ks + 3, slack, nxs + NU * N + np.arange(N)]
        env_vals = np.concatenate(
            [
                np.ones(2 * N),
                np.full(2 * N, -self.vehicle.lr_m),
                np.concatenate([-np.ones(N), np.ones(N)]),
                np.ones(N),
            ]
        )
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        self.m = m_eq + 5 * N
        self.m_eq = m_eq
        self._n_ad = len(ad_r)
        order = sp.csc_matrix((np.arange(1, len(r) + 1, dtype=float), (r, c)), shape=(self.m, self.nz))
        perm = order.data.astype(np.int64) - 1
        # where each construction-order entry lands in the CSC data
        where = np.empty_like(perm)
        where[perm] = np.arange(len(perm))
        per_k = NX + len(ad_r) + NX
        k_off = NX + per_k * np.arange(N)[:, None]
        self._pos_ad = where[(k_off + NX + np.arange(len(ad_r))[None, :]).ravel()]
        self._pos_bd = where[(k_off + NX + len(ad_r) + np.arange(NX)[None, :]).ravel()]
        self._data = np.ones(len(perm))
        self._data[where[n_plain:]] = env_vals
        # cost: 1/2 z' P z + q' z
        w = np.zeros(self.nz)
        for k in range(N + 1):
            tw = p.terminal_weight if k == N else 1.0
            w[NX * k + 0] = p.q_lateral * tw
            w[NX * k + 1] = p.q_heading * tw
            w[NX * k + 2] = 0.1
            w[NX * k + 3] = 0.1
            w[NX * k + 4] = p.q_steer
        w[nxs : nxs + NU * N] = p.r_steer_rate
        w[nxs + NU * N :] = 1.0  # the slacks: a small quadratic term beside their linear cost (solve's q)
        self._w = w
        P = sp.diags(w, format="csc")
        vals = self._values(np.tile(np.eye(NX), (N, 1, 1)), np.full((N, NX), 1e-3))
        A = sp.csc_matrix((vals, order.indices.copy(), order.indptr.copy()), shape=(self.m, self.nz))
        lo, hi = self._bounds(np.zeros(NX), np.zeros((N, NX)), np.full(N, 1e3))
        self.solver = osqp.OSQP()
        self.solver.setup(
            sp.triu(P, format="csc"),
            np.zeros(self.nz),
            A,
            lo,
            hi,
            verbose=False,
            warm_starting=True,
            polishing=False,
            eps_abs=1e-4,
            eps_rel=1e-4,
            max_iter=4000,
            check_termination=10,
        )

    @staticmethod
    def _ad_pattern() -> np.ndarray:
        pat = np.ones((NX, NX), bool)
        pat[4, :4] = False
        return pat

    def _values(self, Ad: np.ndarray, Bd: np.ndarray) -> np.ndarray:
        """Constraint matrix entries in OSQP's (CSC) order for the models ``Ad`` (N, 5, 5), ``Bd`` (N, 5)."""
        ad_r, ad_c = self._ad_idx
        self._data[self._pos_ad] = -Ad[:, ad_r, ad_c].ravel()
        self._data[self._pos_bd] = -Bd.ravel()
        return self._data.copy()

    def _bounds(self, x0: np.ndarray, g: np.ndarray, env: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        vp = self.vehicle
        eq = np.concatenate([x0, g.reshape(-1)])
        lim = vp.max_steer_rad
        rate = vp.max_steer_rate_radps
        n = self.N
        inf = np.full(n, np.inf)
        lo = np.concatenate([eq, np.full(n, -lim), np.full(n, -rate), -inf, -env, np.zeros(n)])
        hi = np.concatenate([eq, np.full(n, lim), np.full(n, rate), env, inf, inf])
        return lo, hi

    def envelope(self, v: np.ndarray, ax: np.ndarray, cr: np.ndarray) -> np.ndarray:
        """Bound on ``|v_y - l_r r|`` [m/s] at each step (n,): the rear axle's model force ``c_r alpha_r``
        within ``rear_max_utilisation`` of what it can carry there (:func:`lateral_capacity`)."""
        _, d_r = lateral_capacity(self.vehicle, v, ax)
        alpha = self.params.rear_max_utilisation * d_r / np.maximum(cr, 1.0)
        return np.maximum(v, self.params.min_speed_mps) * alpha

    # ------------------------------------------------------------------------------------ the model
    def discretise(
        self,
        v: np.ndarray,
        kappa: np.ndarray,
        dt: float,
        stiffness: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tustin discretisation of the error model at speeds ``v`` (N,) and curvatures ``kappa`` (N,), each
        step's tyres at their cornering stiffness ``(cf, cr)`` (each (N,); None: the stiffness at the origin).

        Returns:
            ``(Ad (N, 5, 5), Bd (N, 5), g (N, 5))`` with ``x_{k+1} = Ad x_k + Bd u_k + g``.
        """
        vp = self.vehicle
        m, iz = vp.mass_kg, vp.yaw_inertia_kgm2
        lf, lr = vp.lf_m, vp.lr_m
        cf, cr = (np.full(len(v), self.cf), np.full(len(v), self.cr)) if stiffness is None else stiffness
        n = len(v)
        vm = np.maximum(v, self.params.min_speed_mps)
        A = np.zeros((n, NX, NX))
        A[:, 0, 1] = v
        A[:, 0, 2] = 1.0
        A[:, 1, 3] = 1.0
        A[:, 2, 2] = -(cf + cr) / (m * vm)
        A[:, 2, 3] = (-lf * cf + lr * cr) / (m * vm) - vm
        A[:, 2, 4] = cf / m
        A[:, 3, 2] = (-lf * cf + lr * cr) / (iz * vm)
        A[:, 3, 3] = -(lf * lf * cf + lr * lr * cr) / (iz * vm)
        A[:, 3, 4] = lf * cf / iz
        c = np.zeros((n, NX))
        c[:, 1] = -v * kappa
        eye = np.eye(NX)[None]
        M = eye - 0.5 * dt * A
        rhs = np.concatenate([eye + 0.5 * dt * A, np.zeros((n, NX, 1)), c[:, :, None]], axis=2)
        rhs[:, 4, NX] = 1.0  # B = e_delta
        sol = np.linalg.solve(M, rhs)
        Ad = sol[:, :, :NX]
        Bd = sol[:, :, NX] * dt
        g = sol[:, :, NX + 1] * dt
        return Ad, Bd, g

    # ------------------------------------------------------------------------------------- one step
    def solve(
        self,
        e_y: float,
        e_psi: float,
        v_y: float,
        yaw_rate: float,
        steer_rad: float,
        v_mps: np.ndarray,
        kappa: np.ndarray,
        control_dt_s: float,
    ) -> MpcResult:
        """Plan the steering over the horizon and return the first command.

        Args:
            e_y, e_psi: lateral [m] and heading [rad] errors to the path at the car.
            v_y, yaw_rate: lateral velocity [m/s] and yaw rate [rad/s] (base_link).
            steer_rad: the current steering angle (the last command) [rad].
            v_mps: (N,) speed along the horizon [m/s]; kappa: (N,) path curvature at the predicted stations.
            control_dt_s: period until the next command [s].

        Returns:
            The :class:`MpcResult`; with ``ok`` false the caller should fall back to another controller.
        """
        p, vp = self.params, self.vehicle
        N = self.N
        v = np.asarray(v_mps, dtype=float)
        k = np.asarray(kappa, dtype=float)
        lim = vp.max_steer_rad
        x0 = np.array([e_y, e_psi, v_y, yaw_rate, max(-lim, min(lim, steer_rad))])
        operating = p.tyre_stiffness == "operating"
        ax = np.gradient(v, p.dt_s) if len(v) > 1 else np.zeros(len(v))
        if operating:
            # each step's tyres where it corners, brakes or drives on the planned speed's slope
            cf, cr = operating_stiffness(vp, v, k, self._tables, ax)
        else:
            cf, cr = np.full(N, self.cf), np.full(N, self.cr)
        Ad, Bd, g = self.discretise(v, k, p.dt_s, (cf, cr))
        vals = self._values(Ad, Bd)
        lo, hi = self._bounds(x0, g, self.envelope(v, ax, cr))
        # the steady-state steering of each station (kinematic plus the slip angles' difference) as the
        # steering's reference; with ``operating`` the heading error, lateral velocity and yaw rate of steady
        # cornering too (the CoG's side slip ``lr kappa - alpha_r``, ``v kappa``)
        wb = vp.wheelbase_m
        k_us = vp.mass_kg / wb * (vp.lr_m / cf - vp.lf_m / cr)
        d_ss = np.clip(np.arctan(wb * k) + k_us * v * v * k, -lim, lim)
        ref = np.zeros((N, NX))
        ref[:, 4] = d_ss
        if operating:
            beta_ss = vp.lr_m * k - vp.mass_kg * vp.lf_m * v * v * k / (wb * cr)
            ref[:, 1], ref[:, 2], ref[:, 3] = -beta_ss, v * beta_ss, v * k
        q = np.zeros(self.nz)
        idx = NX * np.arange(1, N + 1)[:, None] + np.arange(NX)[None, :]
        q[idx] = -self._w[idx] * ref
        q[NX * (N + 1) + NU * N :] = p.envelope_weight
        self.solver.update(q=q, l=lo, u=hi, Ax=vals)
        res = self.solver.solve(raise_error=False)
        ok = res.info.status_val in (1, 2) and res.x is not None and bool(np.all(np.isfinite(res.x)))
        if not ok:
            return MpcResult(float(x0[4]), 0.0, False, str(res.info.status), np.zeros((N + 1, NX)))
        z = np.asarray(res.x)
        u0 = max(-vp.max_steer_rate_radps, min(vp.max_steer_rate_radps, float(z[NX * (N + 1)])))
        steer = max(-lim, min(lim, float(x0[4]) + u0 * control_dt_s))
        return MpcResult(steer, u0, True, str(res.info.status), z[: NX * (N + 1)].reshape(N + 1, NX))


def horizon_reference(
    s_path: np.ndarray,
    kappa_path: np.ndarray,
    speed_path: np.ndarray,
    s0: float,
    v0: float,
    n: int,
    dt: float,
    v_min: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Speeds and curvatures along the horizon, stepping along the path at the planned speed.

    The speed starts at the car's ``v0`` and blends into the path's profile over half a second.

    Args:
        s_path, kappa_path, speed_path: (M,) the path's arc length [m], curvature [1/m] and target speed [m/s].
        s0: the car's arc length [m]; v0: its speed [m/s]; n: steps; dt: step [s].

    Returns:
        ``(v (n,), kappa (n,))``.
    """
    w = np.minimum(1.0, np.arange(n) * dt / 0.5)
    s = s0 + v0 * dt * np.arange(n)
    for _ in range(2):
        v = np.maximum(v_min, (1.0 - w) * v0 + w * np.interp(s, s_path, speed_path))
        s = s0 + np.concatenate([[0.0], np.cumsum(v[:-1]) * dt])
    return v, np.interp(s, s_path, kappa_path)


def wrap(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi

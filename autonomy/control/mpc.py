"""Linear time-varying MPC for steering, on the dynamic bicycle model, solved with OSQP.

State (path-error coordinates, base_link velocities):

    0 e_y    lateral offset of the CoG from the path, + left [m]
    1 e_psi  heading error: yaw - path heading [rad]
    2 v_y    lateral velocity [m/s]
    3 r      yaw rate [rad/s]
    4 delta  road-wheel steering angle [rad]

Input: ``u = d delta / dt`` [rad/s]. Linear tyres with the cornering stiffness of the magic formula at the
origin (``C = B C D``, ``D = mu F_z`` per axle). Along the horizon the speed follows the planned profile and
the path curvature enters the heading-error dynamics (``d e_psi/dt = r - v kappa``), so each step has its own
linear model (time varying). Steps are discretised with the trapezoidal (Tustin) rule, stable at any speed.

Cost: lateral and heading errors, the steering's distance from the steady-state steering of the path's
curvature, and the steering rate; the last step's errors weigh ``terminal_weight`` more. Constraints: steering
angle and rate limits. The QP's sparsity never changes, so each step only updates its numbers and OSQP warm
starts from the previous solution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from autonomy.control.params import MpcParams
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
    """Front and rear axle cornering stiffness [N/rad] of the magic formula at zero slip."""
    t = vehicle.tyre
    fz_f = vehicle.mass_kg * G * vehicle.front_mass_fraction
    fz_r = vehicle.mass_kg * G * (1.0 - vehicle.front_mass_fraction)
    return t.B * t.C * t.mu * fz_f, t.B * t.C * t.mu * fz_r


class LateralMpc:
    """LTV MPC steering controller; keep one instance per car (it holds the warm-started solver)."""

    def __init__(self, params: MpcParams, vehicle: VehicleParams) -> None:
        self.params = params
        self.vehicle = vehicle
        self.N = params.horizon
        self.cf, self.cr = cornering_stiffness(vehicle)
        self._build()

    # ------------------------------------------------------------------------------------- QP set-up
    def _build(self) -> None:
        N, p = self.N, self.params
        nxs = NX * (N + 1)
        self.nz = nxs + NU * N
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
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        self.m = m_eq + 2 * N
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
        # cost: 1/2 z' P z + q' z
        w = np.zeros(self.nz)
        for k in range(N + 1):
            tw = p.terminal_weight if k == N else 1.0
            w[NX * k + 0] = p.q_lateral * tw
            w[NX * k + 1] = p.q_heading * tw
            w[NX * k + 2] = 0.1
            w[NX * k + 3] = 0.1
            w[NX * k + 4] = p.q_steer
        w[nxs:] = p.r_steer_rate
        self._w = w
        P = sp.diags(w, format="csc")
        vals = self._values(np.tile(np.eye(NX), (N, 1, 1)), np.full((N, NX), 1e-3))
        A = sp.csc_matrix((vals, order.indices.copy(), order.indptr.copy()), shape=(self.m, self.nz))
        lo, hi = self._bounds(np.zeros(NX), np.zeros((N, NX)))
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

    def _bounds(self, x0: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        vp = self.vehicle
        eq = np.concatenate([x0, g.reshape(-1)])
        lim = vp.max_steer_rad
        rate = vp.max_steer_rate_radps
        lo = np.concatenate([eq, np.full(self.N, -lim), np.full(self.N, -rate)])
        hi = np.concatenate([eq, np.full(self.N, lim), np.full(self.N, rate)])
        return lo, hi

    # ------------------------------------------------------------------------------------ the model
    def discretise(
        self, v: np.ndarray, kappa: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tustin discretisation of the error model at speeds ``v`` (N,) and curvatures ``kappa`` (N,).

        Returns:
            ``(Ad (N, 5, 5), Bd (N, 5), g (N, 5))`` with ``x_{k+1} = Ad x_k + Bd u_k + g``.
        """
        vp = self.vehicle
        m, iz = vp.mass_kg, vp.yaw_inertia_kgm2
        lf, lr = vp.lf_m, vp.lr_m
        cf, cr = self.cf, self.cr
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
        Ad, Bd, g = self.discretise(v, k, p.dt_s)
        vals = self._values(Ad, Bd)
        lo, hi = self._bounds(x0, g)
        # steady-state steering of each station (kinematic plus understeer) as the steering's reference
        k_us = vp.mass_kg / vp.wheelbase_m * (vp.lr_m / self.cf - vp.lf_m / self.cr)
        d_ss = np.clip(np.arctan(vp.wheelbase_m * k) + k_us * v * v * k, -lim, lim)
        q = np.zeros(self.nz)
        q[NX * np.arange(1, N + 1) + 4] = -self._w[NX * np.arange(1, N + 1) + 4] * d_ss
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

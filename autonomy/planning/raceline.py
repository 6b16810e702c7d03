"""Minimum-curvature raceline on a closed map, as a sequence of quadratic programmes solved with OSQP.

The raceline is a reference line shifted by ``alpha_i`` along its normals: ``r_i = p_i + alpha_i n_i``. Its
discrete (three-point) curvature ``kappa_i(alpha_{i-1}, alpha_i, alpha_{i+1})`` is linearised about the current
line, so ``sum_i kappa_i^2 ds`` becomes a quadratic form in ``alpha`` (Gauss-Newton). Each ``alpha_i`` is bounded
by the track on either side less the safety margin (half the car width plus ``margin_m``, measured to the
boundary polylines, not only along the normal) and by a trust region of ``max_step_m``. After each solve the
line is re-sampled at equal spacing and becomes the next reference, until the shifts vanish.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.spatial import cKDTree

from autonomy.planning.geometry import arc_length, discrete_curvature, normals, resample, smooth
from autonomy.planning.params import RacelineParams
from autonomy.vehicle.params import VehicleParams


class RacelineError(ValueError):
    """The boundaries do not describe a closed track the optimiser can work on."""


@dataclass(frozen=True, slots=True)
class Raceline:
    """A closed raceline.

    Attributes:
        xy: (M, 2) loop points [m] (first point not repeated), about ``ds_m`` apart.
        curvature: (M,) signed curvature [1/m].
        s: (M + 1,) arc length, the last entry being the loop length [m].
        reference: (M0, 2) the centreline it was optimised from.
        w_left, w_right: (M,) free width from the raceline to the left / right boundary [m].
        margin_m: the clearance the optimiser kept to each boundary [m].
    """

    xy: np.ndarray
    curvature: np.ndarray
    s: np.ndarray
    reference: np.ndarray
    w_left: np.ndarray
    w_right: np.ndarray
    margin_m: float

    @property
    def length_m(self) -> float:
        return float(self.s[-1])


def reference_from_boundaries(left: np.ndarray, right: np.ndarray, ds_m: float = 1.0) -> np.ndarray:
    """Closed centreline between two ordered closed boundaries.

    A first guess (midpoints from the left boundary to the nearest right boundary point, strongly smoothed)
    is re-centred three times: each point moves along its normal to the middle of the two ray crossings.

    Args:
        left, right: (K, 2) ordered boundary loops [m], in the same driving direction.
        ds_m: spacing of the result [m].

    Returns:
        (M, 2) centre loop [m].
    """
    L = resample(left, 0.5, closed=True)
    R = resample(right, 0.25, closed=True)
    _, jr = cKDTree(R).query(L)
    xy, _ = smooth(0.5 * (L + R[jr]), ds_m, smoothing_m=0.5, closed=True)
    for _ in range(3):
        nrm = normals(xy, closed=True)
        wl, wr = corridor(xy, nrm, left, right)
        xy = xy + nrm * (0.5 * (wl - wr))[:, None]
        xy, _ = smooth(xy, ds_m, smoothing_m=0.05, closed=True)
    return xy


def corridor(
    ref: np.ndarray, nrm: np.ndarray, left: np.ndarray, right: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each reference point along its left normal to ``left``, and along the right normal to
    ``right`` [m] (the nearest boundary point's distance where a ray misses)."""

    def ray(p: np.ndarray, d: np.ndarray, poly: np.ndarray) -> np.ndarray:
        a = poly
        e = np.roll(poly, -1, axis=0) - poly
        ap_x = a[None, :, 0] - p[:, None, 0]
        ap_y = a[None, :, 1] - p[:, None, 1]
        den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (ap_x * e[None, :, 1] - ap_y * e[None, :, 0]) / den
            u = (ap_x * d[:, None, 1] - ap_y * d[:, None, 0]) / den
        hit = (np.abs(den) > 1e-12) & (u >= 0.0) & (u <= 1.0) & (t > 0.0)
        t = np.where(hit, t, np.inf)
        best = np.min(t, axis=1)
        miss = ~np.isfinite(best)
        if miss.any():
            best[miss] = cKDTree(poly).query(p[miss])[0]
        return best

    return ray(ref, nrm, left), ray(ref, -nrm, right)


def shift_bounds(
    ref: np.ndarray, nrm: np.ndarray, left: np.ndarray, right: np.ndarray, margin_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Range ``[lo, hi]`` of the shift along each normal that keeps ``margin_m`` to both boundaries.

    The boundaries are sampled every 0.2 m; a sample at (along ``a``, across ``l``) from a reference point
    forbids the shifts within ``sqrt(margin^2 - a^2)`` of ``l``. Only samples between the point and the
    first crossing of its normal ray with that boundary count, so other parts of the track do not.

    Returns:
        ``(lo, hi)`` (M,) [m]; where the track is narrower than twice the margin both are its middle.
    """
    wl, wr = corridor(ref, nrm, left, right)
    tan = np.column_stack([nrm[:, 1], -nrm[:, 0]])
    out = []
    for poly, sign, w_ray in ((left, 1.0, wl), (right, -1.0, wr)):
        b = resample(poly, 0.2, closed=True)
        tree = cKDTree(b)
        reach = np.sqrt(w_ray**2 + margin_m**2) + 0.01
        lim = sign * w_ray - sign * margin_m
        cand = tree.query_ball_point(ref, reach)
        for i, idx in enumerate(cand):
            if not idx:
                continue
            rel = b[idx] - ref[i]
            a = rel @ tan[i]
            lat = sign * (rel @ nrm[i])
            ok = (np.abs(a) < margin_m) & (lat > 0.0) & (lat <= w_ray[i] + 0.01)
            if ok.any():
                bound = np.min(lat[ok] - np.sqrt(margin_m**2 - a[ok] ** 2))
                lim[i] = sign * min(sign * lim[i], bound)
        out.append(lim)
    hi, lo = out[0], out[1]
    narrow = lo > hi
    mid = 0.5 * (lo + hi)
    return np.where(narrow, mid, lo), np.where(narrow, mid, hi)


def min_curvature_raceline(
    left: np.ndarray,
    right: np.ndarray,
    vehicle: VehicleParams,
    params: RacelineParams | None = None,
    reference: np.ndarray | None = None,
    limit_turn: bool = True,
) -> Raceline:
    """Minimum-curvature raceline inside a closed track.

    Args:
        left, right: (K, 2) ordered closed boundaries [m] (blue / yellow sides, same driving direction).
        vehicle: the car (its width sets the margin).
        params: station spacing, margin and iterations.
        reference: (M, 2) closed centreline to start from (default: from the boundaries).
        limit_turn: keep the curvature within ``params.turn_share`` of the car's tightest turn (False: the
            pure minimum-curvature line, as the QSS limit lap uses).

    Returns:
        The :class:`Raceline`.

    Raises:
        RacelineError: fewer than three points per boundary, non-finite input, or a solver failure.
    """
    p = params if params is not None else RacelineParams()
    left = np.asarray(left, dtype=float)
    right = np.asarray(right, dtype=float)
    if left.ndim != 2 or right.ndim != 2 or left.shape[1] != 2 or right.shape[1] != 2:
        raise RacelineError("boundaries must be (K, 2) arrays")
    if len(left) < 3 or len(right) < 3:
        raise RacelineError(f"closed boundaries need at least 3 points each ({len(left)}, {len(right)})")
    if not (np.isfinite(left).all() and np.isfinite(right).all()):
        raise RacelineError("non-finite boundary points")
    margin = 0.5 * vehicle.width_m + p.margin_m
    kappa_max = (
        p.turn_share * math.tan(vehicle.max_steer_rad) / vehicle.wheelbase_m if limit_turn else math.inf
    )
    ref0 = (
        reference_from_boundaries(left, right, p.ds_m)
        if reference is None
        else resample(reference, p.ds_m, True)
    )
    ref = ref0
    for it in range(p.iterations):
        nrm = normals(ref, closed=True)
        lo, hi = shift_bounds(ref, nrm, left, right, margin)
        lo = np.maximum(lo, -p.max_step_m)
        hi = np.maximum(np.minimum(hi, p.max_step_m), lo)
        alpha = _solve(ref, nrm, lo, hi, kappa_max)
        line = ref + nrm * alpha[:, None]
        ref = resample(line, p.ds_m, closed=True)
        if it > 0 and float(np.max(np.abs(alpha))) < 0.01:
            break
    xy = ref
    nrm = normals(xy, closed=True)
    wl, wr = corridor(xy, nrm, left, right)
    return Raceline(
        xy=xy,
        curvature=discrete_curvature(xy, closed=True),
        s=arc_length(xy, closed=True),
        reference=ref0,
        w_left=wl,
        w_right=wr,
        margin_m=margin,
    )


_SLACK_WEIGHT = 1e3  # cost of curvature beyond the car's tightest turn, relative to the curvature itself
_TURN_ROWS = 0.6  # stations nearer the turn limit than this share of it carry the constraint


def _menger(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Signed curvature of the circle through a, b, c (each (M, 2)) [1/m]."""
    ab, bc, ca = b - a, c - b, a - c
    cross = ab[:, 0] * bc[:, 1] - ab[:, 1] * bc[:, 0]
    den = np.hypot(*ab.T) * np.hypot(*bc.T) * np.hypot(*ca.T)
    return 2.0 * cross / np.maximum(den, 1e-12)


def _curvature_jacobian(ref: np.ndarray, nrm: np.ndarray) -> tuple[np.ndarray, sp.csc_matrix]:
    """Discrete curvature of the closed line ``ref`` and its derivative w.r.t. shifts along ``nrm``.

    Curvature ``i`` depends on the points ``i - 1, i, i + 1``: three central differences per row.
    """
    m = len(ref)
    a, b, c = np.roll(ref, 1, axis=0), ref, np.roll(ref, -1, axis=0)
    na, nb, nc = np.roll(nrm, 1, axis=0), nrm, np.roll(nrm, -1, axis=0)
    k0 = _menger(a, b, c)
    eps = 1e-5
    rows = np.arange(m)
    d_prev = (_menger(a + eps * na, b, c) - _menger(a - eps * na, b, c)) / (2 * eps)
    d_self = (_menger(a, b + eps * nb, c) - _menger(a, b - eps * nb, c)) / (2 * eps)
    d_next = (_menger(a, b, c + eps * nc) - _menger(a, b, c - eps * nc)) / (2 * eps)
    J = sp.csc_matrix(
        (
            np.concatenate([d_prev, d_self, d_next]),
            (np.concatenate([rows, rows, rows]), np.concatenate([(rows - 1) % m, rows, (rows + 1) % m])),
        ),
        shape=(m, m),
    )
    return k0, J


def _solve(
    ref: np.ndarray, nrm: np.ndarray, lo: np.ndarray, hi: np.ndarray, kappa_max: float = math.inf
) -> np.ndarray:
    """Shifts ``alpha`` in ``[lo, hi]`` minimising the linearised ``sum kappa^2 ds`` of ``ref + alpha n``.

    The linearised curvature is kept within ``kappa_max`` (the car's tightest turn with a margin) by a soft
    constraint: slacks ``xi >= 0`` with ``|kappa| <= kappa_max + xi`` and a cost of ``_SLACK_WEIGHT`` times
    ``sum xi^2 ds``, so a turn tighter than the car can take (below the rules' minimum radius) still gives
    the widest line the track allows instead of no line. Only the stations whose curvature is already near
    the limit (``_TURN_ROWS`` of it; one step moves a line by at most ``max_step_m``, and the next iteration
    sees the rest) carry the constraint: a hairpin adds a few rows, not a copy of the whole problem.
    """
    m = len(ref)
    ds = np.diff(arc_length(ref, closed=True))
    w = 0.5 * (ds + np.roll(ds, 1))
    k0, J = _curvature_jacobian(ref, nrm)
    W = sp.diags(w)
    P = 2.0 * (J.T @ W @ J) + sp.identity(m) * 1e-6
    q = 2.0 * (J.T @ (w * k0))
    eye = sp.identity(m, format="csc")
    A: sp.spmatrix = eye
    lower, upper = lo, hi
    rows = (
        np.flatnonzero(np.abs(k0) > _TURN_ROWS * kappa_max) if math.isfinite(kappa_max) else np.zeros(0, int)
    )
    if len(rows):
        c = len(rows)
        P = sp.block_diag([P, sp.diags(2.0 * _SLACK_WEIGHT * w[rows])], format="csc")
        q = np.concatenate([q, np.zeros(c)])
        Jr = sp.csc_matrix(J)[rows]
        ec = sp.identity(c, format="csc")
        A = sp.vstack(
            [
                sp.hstack([eye, sp.csc_matrix((m, c))]),
                sp.hstack([Jr, -ec]),
                sp.hstack([Jr, ec]),
                sp.hstack([sp.csc_matrix((c, m)), ec]),
            ],
            format="csc",
        )
        inf = np.full(c, np.inf)
        lower = np.concatenate([lo, -inf, -kappa_max - k0[rows], np.zeros(c)])
        upper = np.concatenate([hi, kappa_max - k0[rows], inf, inf])
    solver = osqp.OSQP()
    solver.setup(
        sp.triu(P, format="csc"),
        q,
        sp.csc_matrix(A),
        lower,
        upper,
        verbose=False,
        eps_abs=1e-7,
        eps_rel=1e-7,
        max_iter=40000,
        polishing=False,
    )
    res = solver.solve(raise_error=False)
    # solved, solved inaccurately or out of iterations: the (clipped) iterate is a usable step
    if res.x is None or not np.all(np.isfinite(res.x)) or res.info.status_val not in (1, 2, 7):
        raise RacelineError(f"raceline QP failed: {res.info.status}")
    return np.clip(np.asarray(res.x)[:m], lo, hi)

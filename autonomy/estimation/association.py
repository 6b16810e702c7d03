"""Data association of cone detections with map landmarks.

One frame's detections (base_link, with covariance) are paired with landmarks (map, with covariance) under an
uncertain car pose:

1. individual compatibility: the Mahalanobis distance of every detection-landmark pair, with the pose
   uncertainty propagated through each detection (``S = C_det + C_lm + J P_pose J^T``), gated by chi-square;
2. a minimum-cost assignment (Hungarian) over the gated pairs, the cost being the distance plus a penalty
   when both colours are known and differ, each detection also having a "no landmark" option at the gate's
   cost;
3. a joint compatibility test of the whole pairing, with the pose error shared by all pairs (the test of
   JCBB for one hypothesis). The pose-correlated covariance is handled with the Woodbury identity, which
   also gives the least-squares pose correction. While the test fails, the pair with the largest residual
   after the correction is dropped;
4. a second pass at the corrected pose with the posterior pose covariance, which picks up the pairs the
   first pass's wide gates left ambiguous.

Detections outside a (wider) gate of every landmark at the final pose are reported as new.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.special import chdtri

_BIG = 1e9


@dataclass(frozen=True, slots=True)
class Association:
    """Result of :func:`associate`.

    Attributes:
        det_idx, lm_idx: (K,) int paired detection and landmark indices (landmark indices into the full
            arrays passed in).
        new_idx: (J,) int detections incompatible with every landmark (candidates for new landmarks).
        correction: (3,) pose correction (dx [m], dy [m], dyaw [rad]) in map that best aligns the pairs.
        pose_cov: (3, 3) posterior pose covariance after the pairs (the prior's when there are none).
        nis: joint chi-square cost of the first pass's pairs.
        dropped: pairs removed by the joint compatibility test.
    """

    det_idx: np.ndarray
    lm_idx: np.ndarray
    new_idx: np.ndarray
    correction: np.ndarray
    pose_cov: np.ndarray
    nis: float
    dropped: int

    def __len__(self) -> int:
        return int(self.det_idx.shape[0])


@lru_cache(maxsize=512)
def chi2_gate(prob: float, dof: int) -> float:
    """Chi-square quantile ``prob`` with ``dof`` degrees of freedom (cached)."""
    return float(chdtri(dof, 1.0 - prob))


def to_map(
    p_base: np.ndarray, cov_base: np.ndarray, pose: tuple[float, float, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Detections from base_link to map.

    Args:
        p_base: (N, 2) positions [m] in base_link; cov_base: (N, 2, 2) [m^2].
        pose: (x, y, yaw) of base_link in map.

    Returns:
        (p_map (N, 2), cov_map (N, 2, 2), rp (N, 2)) with ``rp = R(yaw) p_base`` (the lever of the heading:
        the Jacobian of p_map by the pose is [[1, 0, -rp_y], [0, 1, rp_x]]).
    """
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    bx, by = p_base[:, 0], p_base[:, 1]
    rp = np.empty((p_base.shape[0], 2))
    rp[:, 0] = c * bx - s * by
    rp[:, 1] = s * bx + c * by
    p_map = rp + (x, y)
    a, b, d = cov_base[:, 0, 0], cov_base[:, 0, 1], cov_base[:, 1, 1]
    cc, ss, cs = c * c, s * s, c * s
    cov_map = np.empty((p_base.shape[0], 2, 2))
    cov_map[:, 0, 0] = cc * a - 2.0 * cs * b + ss * d
    cov_map[:, 1, 1] = ss * a + 2.0 * cs * b + cc * d
    cov_map[:, 0, 1] = cov_map[:, 1, 0] = cs * (a - d) + (cc - ss) * b
    return p_map, cov_map, rp


def inv2(a: np.ndarray) -> np.ndarray:
    """Inverse of stacked 2x2 matrices (..., 2, 2)."""
    det = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    inv = np.empty_like(a)
    inv[..., 0, 0] = a[..., 1, 1]
    inv[..., 1, 1] = a[..., 0, 0]
    inv[..., 0, 1] = -a[..., 0, 1]
    inv[..., 1, 0] = -a[..., 1, 0]
    inv /= det[..., None, None]
    return inv


def inv3(m: np.ndarray) -> np.ndarray:
    """Inverse of a 3x3 matrix (closed form; no LAPACK call overhead)."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A + b * B + c * C
    r = 1.0 / det
    return np.array(
        [
            [A * r, (c * h - b * i) * r, (b * f - c * e) * r],
            [B * r, (a * i - c * g) * r, (c * d - a * f) * r],
            [C * r, (b * g - a * h) * r, (a * e - b * d) * r],
        ]
    )


def pairwise_d2(p_map: np.ndarray, C_det: np.ndarray, lm_xy: np.ndarray, lm_cov: np.ndarray) -> np.ndarray:
    """(N, M) squared Mahalanobis distances of detections to landmarks with ``S = C_det_i + lm_cov_j``."""
    a = p_map[:, 0:1] - lm_xy[:, 0]
    b = p_map[:, 1:2] - lm_xy[:, 1]
    s00 = C_det[:, 0, 0:1] + lm_cov[:, 0, 0]
    s01 = C_det[:, 0, 1:2] + lm_cov[:, 0, 1]
    s11 = C_det[:, 1, 1:2] + lm_cov[:, 1, 1]
    return (a * a * s11 - 2.0 * a * b * s01 + b * b * s00) / (s00 * s11 - s01 * s01)


def _gating_cov(cov_map: np.ndarray, rp: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``cov_map + J P J^T`` for J = [[1, 0, -rp_y], [0, 1, rp_x]] (componentwise)."""
    u, v = -rp[:, 1], rp[:, 0]
    C = cov_map.copy()
    C[:, 0, 0] += P[0, 0] + 2.0 * P[0, 2] * u + P[2, 2] * u * u
    C[:, 1, 1] += P[1, 1] + 2.0 * P[1, 2] * v + P[2, 2] * v * v
    off = P[0, 1] + P[0, 2] * v + P[1, 2] * u + P[2, 2] * u * v
    C[:, 0, 1] += off
    C[:, 1, 0] += off
    return C


def _joint(
    nu: np.ndarray, D: np.ndarray, lever: np.ndarray, pose_info: np.ndarray, offset: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares pose correction of a set of pairs and its joint chi-square cost.

    Minimises ``sum_k |nu_k + J_k d|^2_{D_k^-1} + |d + offset|^2_{pose_info}`` over the pose correction ``d``
    (``offset``: the correction already applied since the prior), with ``J_k = [[1, 0, u_k], [0, 1, v_k]]``
    and ``(u_k, v_k) = lever[k]``. At ``offset = 0`` the minimum equals the joint NIS
    ``nu^T (D + J P J^T)^-1 nu`` (Woodbury), chi-square with 2K degrees of freedom.

    Returns:
        (cost, d (3,), posterior pose covariance (3, 3), per-pair d2 after the correction (K,)).
    """
    det = D[:, 0, 0] * D[:, 1, 1] - D[:, 0, 1] * D[:, 1, 0]
    a, b, c = D[:, 1, 1] / det, -D[:, 0, 1] / det, D[:, 0, 0] / det  # D^-1 = [[a, b], [b, c]]
    u, v = lever[:, 0], lever[:, 1]
    n0, n1 = nu[:, 0], nu[:, 1]
    au_bv, bu_cv = a * u + b * v, b * u + c * v
    w0, w1 = a * n0 + b * n1, b * n0 + c * n1  # D^-1 nu
    sa, sb, sc = float(a.sum()), float(b.sum()), float(c.sum())
    s02, s12 = float(au_bv.sum()), float(bu_cv.sum())
    s22 = float((u * au_bv + v * bu_cv).sum())
    A = pose_info + np.array([[sa, sb, s02], [sb, sc, s12], [s02, s12, s22]])
    g = pose_info @ offset + np.array([float(w0.sum()), float(w1.sum()), float((u * w0 + v * w1).sum())])
    A_inv = inv3(A)
    delta = -(A_inv @ g)
    dx, dy, dt = delta.tolist()
    r0 = n0 + dx + u * dt
    r1 = n1 + dy + v * dt
    d2 = a * r0 * r0 + 2.0 * b * r0 * r1 + c * r1 * r1
    e = delta + offset
    return float(d2.sum() + e @ pose_info @ e), delta, A_inv, d2


def _assign(
    d2: np.ndarray, gate: float, det_col: np.ndarray, lm_col: np.ndarray, color_penalty: float
) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-cost pairing of detections (rows) and landmarks (columns) within the gate.

    Every detection also has its own "no landmark" option at the cost of the gate, so a detection is only
    paired when that is cheaper than leaving it out (a plain rectangular assignment would force a pairing
    on every row).
    """
    ok = d2 <= gate
    rows = np.nonzero(ok.any(axis=1))[0]
    if rows.size == 0:
        return np.zeros(0, int), np.zeros(0, int)
    cols = np.nonzero(ok[rows].any(axis=0))[0]
    sub = d2[np.ix_(rows, cols)]
    cost = np.where(sub <= gate, sub, _BIG)
    if color_penalty > 0.0:
        dc, lc = det_col[rows][:, None], lm_col[cols][None, :]
        cost = cost + color_penalty * ((dc > 0) & (lc > 0) & (dc != lc))
    nr = rows.size
    dummy = np.full((nr, nr), _BIG)
    np.fill_diagonal(dummy, gate)
    r, c = linear_sum_assignment(np.hstack([cost, dummy]))
    keep = (c < cols.size) & (cost[r, np.minimum(c, cols.size - 1)] < _BIG)
    return rows[r[keep]], cols[c[keep]]


def associate(
    p_base: np.ndarray,
    cov_base: np.ndarray,
    pose: tuple[float, float, float],
    pose_cov: np.ndarray,
    lm_xy: np.ndarray,
    lm_cov: np.ndarray,
    det_colors: np.ndarray | None = None,
    lm_colors: np.ndarray | None = None,
    gate_prob: float = 0.999,
    joint_prob: float = 0.999,
    new_prob: float = 0.99999,
    color_penalty: float = 2.0,
    min_pose_cov: np.ndarray | None = None,
    radius_m: float = 30.0,
    taken_min_separation_m: float | None = None,
) -> Association:
    """Pair one frame's detections with landmarks (see the module docstring).

    Args:
        p_base: (N, 2) detections [m] in base_link; cov_base: (N, 2, 2) their covariance [m^2].
        pose: (x [m], y [m], yaw [rad]) guess of base_link in map; pose_cov: (3, 3) its covariance.
        lm_xy: (M, 2) landmarks [m] in map; lm_cov: (M, 2, 2).
        det_colors, lm_colors: ConeColor values (0 unknown), or None to ignore colour.
        gate_prob: individual compatibility gate; joint_prob: joint compatibility gate.
        new_prob: a detection outside this gate of every landmark is new.
        color_penalty: assignment cost of a colour mismatch (in squared-sigma units).
        min_pose_cov: floor on the diagonal of the pose covariance used for gating in the second pass and
            for the new-detection test (None: no floor).
        radius_m: only landmarks this close to the pose are considered.
        taken_min_separation_m: a detection at least this far [m] from the landmarks paired in this frame,
            and outside the new-landmark gate of every other landmark, is new (None: only the gate decides).

    Returns:
        The Association.
    """
    n = p_base.shape[0]
    empty = np.zeros(0, dtype=int)
    if n == 0:
        return Association(empty, empty, empty, np.zeros(3), pose_cov.copy(), 0.0, 0)
    det_col = np.zeros(n, int) if det_colors is None else np.asarray(det_colors, int)
    near = (
        np.nonzero(((lm_xy - pose[:2]) ** 2).sum(axis=1) <= radius_m * radius_m)[0] if len(lm_xy) else empty
    )
    if near.size == 0:
        return Association(empty, empty, np.arange(n), np.zeros(3), pose_cov.copy(), 0.0, 0)
    L_xy, L_cov = lm_xy[near], lm_cov[near]
    L_col = np.zeros(near.size, int) if lm_colors is None else np.asarray(lm_colors, int)[near]
    gate = chi2_gate(gate_prob, 2)
    cur_pose = (float(pose[0]), float(pose[1]), float(pose[2]))
    P0 = np.asarray(pose_cov, float)
    P0_info = inv3(P0)
    wide = min_pose_cov is None or bool((np.diag(P0) > 4.0 * np.diag(min_pose_cov)).any())
    P_gate = P0
    P_post = P0
    total = np.zeros(3)
    dropped = 0
    nis0 = 0.0
    di = lj = empty
    d2 = np.zeros((n, near.size))
    for pass_no in range(2):
        n_drop_pass = 0
        p_map, cov_map, rp = to_map(p_base, cov_base, cur_pose)
        d2 = pairwise_d2(p_map, _gating_cov(cov_map, rp, P_gate), L_xy, L_cov)
        di, lj = _assign(d2, gate, det_col, L_col, color_penalty)
        if di.size == 0:
            break
        lever = np.column_stack([-rp[di, 1], rp[di, 0]])
        while True:
            nu = p_map[di] - L_xy[lj]
            D = cov_map[di] + L_cov[lj]
            cost, delta, P_post, d2_post = _joint(nu, D, lever, P0_info, total)
            if cost <= chi2_gate(joint_prob, 2 * di.size) or di.size <= 1:
                break
            worst = int(np.argmax(d2_post))
            keep = np.arange(di.size) != worst
            di, lj, lever = di[keep], lj[keep], lever[keep]
            dropped += 1
            n_drop_pass += 1
        if pass_no == 0:
            nis0 = cost
        total = total + delta
        cur_pose = (
            cur_pose[0] + float(delta[0]),
            cur_pose[1] + float(delta[1]),
            cur_pose[2] + float(delta[2]),
        )
        P_gate = P_post.copy()
        if min_pose_cov is not None:
            np.fill_diagonal(P_gate, np.maximum(np.diag(P_post), np.diag(min_pose_cov)))
        # a second pass only pays when the first one's gates were wide or it had to drop pairs
        if di.size < 2 or not (n_drop_pass or wide):
            break
    # detections incompatible with every landmark (distances of the last pass). A landmark paired with
    # another detection of this frame is taken (one cone gives one detection): a detection that is only
    # near a taken landmark, yet at least ``taken_min_separation_m`` from it, is a second cone (two cones
    # closer together than the new-landmark gate is wide), not the same one seen twice.
    new_gate = chi2_gate(new_prob, 2)
    is_new = d2.min(axis=1) > new_gate
    if di.size and taken_min_separation_m is not None:
        free = d2.copy()
        free[:, lj] = np.inf
        p_map_final = to_map(p_base, cov_base, cur_pose)[0]
        sep = np.sqrt(((p_map_final[:, None, :] - L_xy[lj][None, :, :]) ** 2).sum(axis=2)).min(axis=1)
        is_new |= (free.min(axis=1) > new_gate) & (sep >= taken_min_separation_m)
    is_new[di] = False
    P_out = P_post if di.size else P0.copy()
    return Association(di, near[lj], np.nonzero(is_new)[0], total, P_out, nis0, dropped)

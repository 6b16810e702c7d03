"""What a local planner finds: ordered centre points and the two boundaries, before smoothing."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def _empty2() -> np.ndarray:
    return np.zeros((0, 2))


@dataclass(frozen=True, slots=True)
class LaneEstimate:
    """Raw output of a local planner, in the frame of its input.

    Attributes:
        centre: (K, 2) ordered centre points [m], from the car forward.
        left, right: (L, 2) / (R, 2) ordered boundary points [m] (virtual cones included).
        width: (K,) track width [m] at each centre point.
        virtual_left, virtual_right: (L,) / (R,) bool, true for virtual cones.
        used: indices of the input cones the boundaries use; used_side: (U,) +1 left / -1 right for each.
        ok: a lane was found; otherwise ``reason`` says why.
        kind: "centerline" or "boundary".
    """

    centre: np.ndarray = field(default_factory=_empty2)
    left: np.ndarray = field(default_factory=_empty2)
    right: np.ndarray = field(default_factory=_empty2)
    width: np.ndarray = field(default_factory=lambda: np.zeros(0))
    virtual_left: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    virtual_right: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    used: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    used_side: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    ok: bool = False
    reason: str = ""
    kind: str = "centerline"

    @staticmethod
    def failed(reason: str, kind: str) -> LaneEstimate:
        return LaneEstimate(ok=False, reason=reason, kind=kind)


def walk(
    points: np.ndarray,
    tangents: np.ndarray | None,
    position: np.ndarray,
    heading: float,
    horizon_m: float,
    max_step_m: float,
    max_turn_rad: float,
    turn_weight_m: float,
    first_max_m: float,
    max_tangent_turn_rad: float | None = None,
) -> np.ndarray:
    """Order candidate centre points from the car forward: a greedy walk with heading continuity.

    Each step goes to the unvisited point that minimises ``distance + turn_weight * |turn|`` among the points
    within ``max_step_m`` whose direction from the current point turns by less than ``max_turn_rad``. A point's
    own tangent (if given) must point the same way as the walk: the first point's within ``max_turn_rad`` of the
    heading, every later one's within ``max_tangent_turn_rad`` of the walk (the crossings of a hairpin fan out
    from its apex cone, so their tangents turn faster than the walk). Points within 1 m of a visited point are
    dropped (near duplicates).

    Args:
        points: (P, 2) candidate centre points [m].
        tangents: (P, 2) unit track directions at the points, or None.
        position: (2,) start of the walk [m]; heading: its direction [rad].
        horizon_m: stop once the walk is this long [m].
        max_step_m, max_turn_rad, turn_weight_m: step limits and turn cost [m/rad].
        first_max_m: the first point must lie within this distance of the start [m].
        max_tangent_turn_rad: largest angle between a later point's tangent and the walk [rad] (None:
            ``max_turn_rad``).

    Returns:
        Indices of ``points`` in walk order (possibly empty).
    """
    n = len(points)
    if n == 0:
        return np.zeros(0, np.int64)
    px, py = float(position[0]), float(position[1])
    hx, hy = math.cos(heading), math.sin(heading)
    cos_turn = math.cos(max_turn_rad)
    cos_tan = math.cos(max_turn_rad if max_tangent_turn_rad is None else max_tangent_turn_rad)
    X, Y = points[:, 0], points[:, 1]
    # first point: any direction within 90 degrees of the heading
    vx, vy = X - px, Y - py
    dist = np.hypot(vx, vy)
    ok = (dist > 0.3) & (dist <= first_max_m) & (vx * hx + vy * hy > 0.0)
    if tangents is not None:
        ok &= tangents[:, 0] * hx + tangents[:, 1] * hy > cos_turn
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return np.zeros(0, np.int64)
    cosang = np.clip((vx[idx] * hx + vy[idx] * hy) / dist[idx], -1.0, 1.0)
    cost = dist[idx] + turn_weight_m * np.arccos(cosang)
    j = int(idx[int(np.argmin(cost))])
    dmat = np.hypot(X[:, None] - X[None, :], Y[:, None] - Y[None, :])
    # neighbour lists once (pure Python afterwards: the walk is a few dozen short steps)
    ri, ci = np.nonzero(dmat <= max_step_m)
    dd = dmat[ri, ci].tolist()
    nbrs: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    dups: list[list[int]] = [[] for _ in range(n)]
    for a, b, d in zip(ri.tolist(), ci.tolist(), dd, strict=True):
        if a != b:
            nbrs[a].append((b, d))
            if d <= 1.0:
                dups[a].append(b)
    free = [True] * n
    xs, ys = X.tolist(), Y.tolist()
    has_t = tangents is not None
    txs, tys = (tangents[:, 0].tolist(), tangents[:, 1].tolist()) if tangents is not None else (xs, ys)
    acos = math.acos
    order = [j]
    length = 0.0
    step = float(dist[j])
    while True:
        nx, ny = xs[j], ys[j]
        dx, dy = (nx - px) / max(step, 1e-9), (ny - py) / max(step, 1e-9)
        if has_t:
            dx, dy = 0.5 * (dx + txs[j]), 0.5 * (dy + tys[j])
        elif len(order) == 1:
            dx, dy = 0.5 * (dx + hx), 0.5 * (dy + hy)
        nrm = math.hypot(dx, dy)
        if nrm > 1e-9:
            hx, hy = dx / nrm, dy / nrm
        for k in dups[j]:
            free[k] = False
        free[j] = False
        px, py = nx, ny
        if length >= horizon_m:
            break
        best, best_cost, best_d = -1, math.inf, 0.0
        for k, d in nbrs[j]:
            if not free[k]:
                continue
            c = ((xs[k] - px) * hx + (ys[k] - py) * hy) / d
            if c <= cos_turn:
                continue
            cost_k = d + turn_weight_m * acos(c if c < 1.0 else 1.0)
            if has_t:
                tc = txs[k] * hx + tys[k] * hy
                if tc <= cos_tan:
                    continue
                cost_k += 0.5 * turn_weight_m * acos(tc if tc < 1.0 else 1.0)
            if cost_k < best_cost:
                best, best_cost, best_d = k, cost_k, d
        if best < 0:
            break
        order.append(best)
        length += best_d
        j, step = best, best_d
    return np.asarray(order, np.int64)

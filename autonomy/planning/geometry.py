"""Plane-curve helpers shared by the planners: arc length, resampling, spline smoothing, curvature, projection.

Every function takes (M, 2) float arrays of points [m] in one frame and returns arrays in that frame.
``closed`` means the last point joins the first (do not repeat the first point at the end).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import splev, splprep


def arc_length(xy: np.ndarray, closed: bool = False) -> np.ndarray:
    """Cumulative arc length at each point [m], starting at 0.

    Args:
        xy: (M, 2) points.
        closed: if true, the result has M + 1 entries, the last being the loop length.

    Returns:
        (M,) or (M + 1,) cumulative distances [m].
    """
    pts = np.vstack([xy, xy[:1]]) if closed else xy
    if len(pts) == 0:
        return np.zeros(0)
    seg = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample(xy: np.ndarray, ds: float, closed: bool = False) -> np.ndarray:
    """Points at (nearly) equal spacing ``ds`` [m] along the polyline, by linear interpolation.

    Args:
        xy: (M, 2) points, M >= 2.
        ds: spacing [m] (> 0); the spacing is adjusted so that the points divide the length evenly.
        closed: the polyline is a loop.

    Returns:
        (K, 2) points; an open line keeps both end points, a loop does not repeat its first point.
    """
    pts = np.vstack([xy, xy[:1]]) if closed else xy
    s = arc_length(pts)
    length = float(s[-1])
    if length <= 1e-9:
        return xy[:1].copy()
    n = max(2, int(round(length / ds)) + 1)
    s_new = np.linspace(0.0, length, n)
    if closed:
        s_new = s_new[:-1]
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    s, pts = s[keep], pts[keep]
    return np.column_stack([np.interp(s_new, s, pts[:, 0]), np.interp(s_new, s, pts[:, 1])])


def discrete_curvature(xy: np.ndarray, closed: bool = False) -> np.ndarray:
    """Signed three-point (Menger) curvature at each point [1/m], positive turning left.

    Args:
        xy: (M, 2) points.
        closed: the polyline is a loop (every point has two neighbours).

    Returns:
        (M,) curvature; the ends of an open line copy their neighbour's value.
    """
    m = len(xy)
    if m < 3:
        return np.zeros(m)
    if closed:
        a, b, c = np.roll(xy, 1, axis=0), xy, np.roll(xy, -1, axis=0)
    else:
        a, b, c = xy[:-2], xy[1:-1], xy[2:]
    ab, bc, ca = b - a, c - b, a - c
    cross = ab[:, 0] * bc[:, 1] - ab[:, 1] * bc[:, 0]
    den = np.hypot(*ab.T) * np.hypot(*bc.T) * np.hypot(*ca.T)
    k = np.where(den > 1e-12, 2.0 * cross / np.maximum(den, 1e-12), 0.0)
    if closed:
        return k
    return np.concatenate([k[:1], k, k[-1:]])


def smooth(
    xy: np.ndarray, ds: float, smoothing_m: float = 0.1, closed: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Smoothing spline through ``xy``, sampled every ``ds`` [m], with its signed curvature.

    Args:
        xy: (M, 2) ordered points, M >= 2 (straight segment for M = 2, lower spline degree for M = 3).
        ds: output spacing [m].
        smoothing_m: RMS distance [m] the spline may keep from the points.
        closed: fit a periodic spline through a loop.

    Returns:
        ``(xy_out (K, 2), curvature (K,))``.
    """
    pts = xy[np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-3])]
    if closed and len(pts) > 1 and np.hypot(*(pts[-1] - pts[0])) < 1e-3:
        pts = pts[:-1]
    m = len(pts)
    if m < 2:
        return pts.copy(), np.zeros(len(pts))
    if m == 2 and not closed:
        out = resample(pts, ds)
        return out, np.zeros(len(out))
    if closed:
        pts = np.vstack([pts, pts[:1]])
    k = min(3, len(pts) - 1)
    s = arc_length(pts)
    length = float(s[-1])
    u = s / length
    try:
        tck, _ = splprep(
            [pts[:, 0], pts[:, 1]], u=u, k=k, s=len(pts) * smoothing_m**2, per=1 if closed else 0, quiet=2
        )
    except (ValueError, TypeError):
        out = resample(xy, ds, closed)
        return out, discrete_curvature(out, closed)
    n = max(2, int(round(length / ds)) + 1)
    uu = np.linspace(0.0, 1.0, n)
    if closed:
        uu = uu[:-1]
    x, y = splev(uu, tck)
    out = np.column_stack([x, y])
    return out, discrete_curvature(out, closed)


def headings(xy: np.ndarray, closed: bool = False) -> np.ndarray:
    """Tangent direction at each point [rad] (central differences)."""
    if len(xy) < 2:
        return np.zeros(len(xy))
    d = np.roll(xy, -1, axis=0) - np.roll(xy, 1, axis=0) if closed else np.gradient(xy, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def normals(xy: np.ndarray, closed: bool = False) -> np.ndarray:
    """Unit left normals (M, 2) of the polyline."""
    h = headings(xy, closed)
    return np.column_stack([-np.sin(h), np.cos(h)])


def project(xy: np.ndarray, p: np.ndarray, closed: bool = False) -> tuple[int, float, float, float]:
    """Closest point of the polyline to ``p``.

    Args:
        xy: (M, 2) polyline, M >= 2.
        p: (2,) query point.
        closed: the polyline is a loop.

    Returns:
        ``(segment index i, fraction t in [0, 1] along segment i, arc length s [m], signed lateral
        offset [m] of p, positive left of the direction of travel)``.
    """
    a = xy
    b = np.roll(xy, -1, axis=0) if closed else xy[1:]
    if not closed:
        a = xy[:-1]
    d = b - a
    L2 = np.maximum(d[:, 0] ** 2 + d[:, 1] ** 2, 1e-12)
    t = np.clip(((p[0] - a[:, 0]) * d[:, 0] + (p[1] - a[:, 1]) * d[:, 1]) / L2, 0.0, 1.0)
    cx = a[:, 0] + t * d[:, 0]
    cy = a[:, 1] + t * d[:, 1]
    dist2 = (p[0] - cx) ** 2 + (p[1] - cy) ** 2
    i = int(np.argmin(dist2))
    seg = np.sqrt(L2)
    s = float(np.sum(seg[:i]) + t[i] * seg[i])
    cross = d[i, 0] * (p[1] - a[i, 1]) - d[i, 1] * (p[0] - a[i, 0])
    lat = math.copysign(math.sqrt(float(dist2[i])), cross) if cross != 0 else 0.0
    return i, float(t[i]), s, lat


def _segment_residuals(
    points: np.ndarray, xy: np.ndarray, closed: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each point against each segment of the polyline.

    Returns ``(dx, dy, L2)`` of the segments (M',) and ``(rx, ry, t, dist2)`` (P, M'): the point relative to
    the segment start, the clipped projection parameter and the squared distance to the segment. (P, M')
    arrays per coordinate: fewer and smaller temporaries than (P, M', 2) ones.
    """
    a = xy if closed else xy[:-1]
    b = np.roll(xy, -1, axis=0) if closed else xy[1:]
    d = b - a
    dx, dy = d[:, 0], d[:, 1]
    L2 = np.maximum(dx * dx + dy * dy, 1e-12)
    rx = points[:, 0:1] - a[:, 0]
    ry = points[:, 1:2] - a[:, 1]
    t = np.clip((rx * dx + ry * dy) / L2, 0.0, 1.0)
    cx = rx - t * dx
    cy = ry - t * dy
    return dx, dy, L2, rx, ry, t, cx * cx + cy * cy


def point_distances(points: np.ndarray, xy: np.ndarray, closed: bool = False) -> np.ndarray:
    """Distance [m] of each of ``points`` (P, 2) to the polyline ``xy`` (M, 2), vectorised."""
    if len(xy) == 1:
        return np.hypot(*(points - xy[0]).T)
    dist2 = _segment_residuals(points, xy, closed)[-1]
    return np.sqrt(np.min(dist2, axis=1))


def signed_offsets(points: np.ndarray, xy: np.ndarray, closed: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Arc length of the closest point and signed lateral offset (+ left) of each point to the polyline.

    Args:
        points: (P, 2) query points.
        xy: (M, 2) polyline, M >= 2.
        closed: the polyline is a loop.

    Returns:
        ``(s (P,) [m], offset (P,) [m])``.
    """
    dx, dy, L2, rx, ry, t, dist2 = _segment_residuals(points, xy, closed)
    i = np.argmin(dist2, axis=1)
    rows = np.arange(len(points))
    seg = np.sqrt(L2)
    s0 = np.concatenate([[0.0], np.cumsum(seg)])
    s = s0[i] + t[rows, i] * seg[i]
    cross = dx[i] * ry[rows, i] - dy[i] * rx[rows, i]
    off = np.sign(cross) * np.sqrt(dist2[rows, i])
    return s, off

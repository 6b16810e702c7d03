"""LiDAR cone detection: region of interest, ground removal, clustering, cone validation and positions.

Pipeline of :meth:`LidarConeDetector.detect`, for one scan (points in the sensor frame):

1. Clean and transform: rows with NaN / inf are dropped; points go to base_link with the sensor's mounting
   pose (``T_base_lidar``).
2. Region of interest: ``roi_x_min_m <= x <= roi_x_max_m``, ``|y| <= roi_y_abs_m``, ``roi_z_min_m <= z <=
   roi_z_max_m`` (base_link, z up from the nominal ground).
3. Ground removal, ``ground_method``:

   * ``patchworkpp`` (default): Patchwork++ (``pypatchworkpp``, concentric-zone region-wise plane fits)
     with its ``sensor_height`` set to the mount height (0.45 m, a low FS mount) and thresholds scaled down
     for cones, run on every ``patchwork_decimation``-th point (4: ~12 k points, still denser than a 64-beam
     sensor); its ground points give a plane plus a per-cell height correction, and every point of the scan
     is cut by its height above that local ground. About 4 ms of the pipeline's 8 ms per scan of the
     default sensor on the 2-core target (all 50 k points through Patchwork++: ~17 ms).
   * ``plane``: a robust least-squares plane ``z = a x + b y + c`` fitted to the points near ``z = 0``
     (every ``plane_subsample``-th, refitted ``plane_iterations`` times on the points within
     ``plane_inlier_m``), then the same per-cell height correction on a ``grid_cell_m`` grid (mean residual
     of the ground inliers of the cell), so gentle slopes and crowns stay ground. About 1.5 ms per scan; the
     same quality on the flat real tracks (bench/bench_perception.py), less robust on slopes and kerbs.

   Points between ``min_height_m`` and ``max_height_m`` above the ground are kept.
4. Clustering: the kept points are binned on an x-y occupancy grid of ``cluster_radius_m / 2`` cells and
   8-connected cells are labelled together (:func:`scipy.ndimage.label`): points closer than half the radius
   always join, gaps over ~1.4 radii always split. Linear in the points; no KD-tree pairs. A cone-high
   cluster wider than a cone (up to ``split_max_width_m``: cones touching, e.g. a big orange beside a
   yellow) is split by a 1-D k-means along its principal axis into ``extent / split_spacing_m`` parts.
5. Validation per cluster: top height in ``[min_cone_height_m, max_cone_height_m]``, x-y extent
   ``<= max_cone_width_m`` and a point count consistent with the sensor's angular resolution: a cone's
   silhouette (area ``A`` above ``min_height_m``) at range ``r`` returns about ``A / (r^2 dh dv)`` points;
   fewer than ``min_expected_fraction`` times that, or more than ``max_expected_factor`` times a big cone's,
   rejects the cluster.
6. Position: the cone's axis, from its points and its known frustum (small, or big when the cluster is
   taller than ``big_cone_height_m``): in the frame of the cluster's bearing, the axis is at the mean
   lateral offset, and each point lies ``sqrt(r(z)^2 - l^2)`` in front of it (``r(z)`` the cone's radius
   at the point's height, ``l`` its lateral offset from the axis). Covariance from a range std
   ``range_std_m + range_std_per_m r`` and a bearing std ``bearing_std_rad``, rotated into base_link.

Output: :class:`LidarCones` (positions, covariances, heights, point counts, confidence), and
``ConeDetections`` (source ``lidar``, colour UNKNOWN) through :meth:`LidarCones.to_detections`.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from autonomy.msgs import ConeColor, ConeDetections
from autonomy.perception.params import LidarConeParams
from autonomy.sim.params import LidarParams
from autonomy.sim.sensors import BIG_CONE, SMALL_CONE, ConeShape, pose_matrix

log = logging.getLogger(__name__)

_EIGHT = np.ones((3, 3), dtype=bool)


def silhouette_area_m2(shape: ConeShape, z_min_m: float) -> float:
    """Side-view area of a cone's frustum above height ``z_min_m`` [m^2].

    Args:
        shape: cone geometry.
        z_min_m: lowest height counted [m].

    Returns:
        ``integral of 2 r(z) dz`` from ``z_min_m`` to the top.
    """
    h = shape.height_m
    z0 = min(max(z_min_m, 0.0), h)
    k = (shape.base_radius_m - shape.top_radius_m) / h
    return 2.0 * (shape.base_radius_m * (h - z0) - 0.5 * k * (h * h - z0 * z0))


def _fit_plane(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[float, float, float] | None:
    """Least-squares plane ``z = a x + b y + c`` from its 3 x 3 normal equations (None if degenerate)."""
    n = x.size
    if n < 10:
        return None
    mx, my, mz = float(x.mean()), float(y.mean()), float(z.mean())
    dx, dy, dz = x - mx, y - my, z - mz
    # element-wise sums, not np.dot: a BLAS call's threads spin for ~100 ms when the cores are busy
    sxx, syy, sxy = float((dx * dx).sum()), float((dy * dy).sum()), float((dx * dy).sum())
    sxz, syz = float((dx * dz).sum()), float((dy * dz).sum())
    det = sxx * syy - sxy * sxy
    if det <= 1e-9 * max(sxx * syy, 1e-12):
        return None
    a = (sxz * syy - syz * sxy) / det
    b = (syz * sxx - sxz * sxy) / det
    return a, b, mz - a * mx - b * my


@dataclass(frozen=True, slots=True)
class _Stats:
    """Per-cluster statistics (clusters with points only, in label order)."""

    ids: np.ndarray  # cluster labels
    n: np.ndarray  # points
    h_hi: np.ndarray  # top height [m]
    cx: np.ndarray  # centroid [m]
    cy: np.ndarray
    width: np.ndarray  # larger of the x and y extents [m]


def _cluster_stats(x: np.ndarray, y: np.ndarray, h: np.ndarray, lab: np.ndarray, n_lab: int) -> _Stats:
    """Counts, extents, top heights and centroids of the labelled clusters (sorted, reduced per segment)."""
    cnt = np.bincount(lab, minlength=n_lab)
    order = np.argsort(lab, kind="stable")
    ls = lab[order]
    starts = np.flatnonzero(np.r_[True, ls[1:] != ls[:-1]])
    ids = ls[starts]
    xs, ys, hs = x[order], y[order], h[order]
    wx = np.maximum.reduceat(xs, starts) - np.minimum.reduceat(xs, starts)
    wy = np.maximum.reduceat(ys, starts) - np.minimum.reduceat(ys, starts)
    c_n = cnt[ids]
    cx = np.bincount(lab, weights=x, minlength=n_lab)[ids] / c_n
    cy = np.bincount(lab, weights=y, minlength=n_lab)[ids] / c_n
    return _Stats(ids, c_n, np.maximum.reduceat(hs, starts), cx, cy, np.maximum(wx, wy))


def _split_wide(
    x: np.ndarray, y: np.ndarray, lab: np.ndarray, n_lab: int, wide: np.ndarray, spacing_m: float
) -> tuple[np.ndarray, int]:
    """Split clusters of touching cones: 1-D k-means along each cluster's principal axis.

    The number of parts is the cluster's extent along that axis over ``spacing_m`` (2 to 4).

    Returns:
        The new labels and label count.
    """
    lab = lab.copy()
    for c in wide.tolist():
        idx = np.flatnonzero(lab == c)
        px, py = x[idx] - x[idx].mean(), y[idx] - y[idx].mean()
        sxx, syy, sxy = float((px * px).sum()), float((py * py).sum()), float((px * py).sum())
        ang = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
        t = px * math.cos(ang) + py * math.sin(ang)
        lo, hi = float(t.min()), float(t.max())
        k = int(np.clip(round((hi - lo) / spacing_m), 2, 4))
        centres = lo + (np.arange(k) + 0.5) * (hi - lo) / k
        part = np.zeros(idx.size, np.int64)
        for _ in range(8):
            part = np.argmin(np.abs(t[:, None] - centres[None, :]), axis=1)
            for q in range(k):
                if np.any(part == q):
                    centres[q] = float(t[part == q].mean())
        for q in range(1, k):
            lab[idx[part == q]] = n_lab
            n_lab += 1
    return lab, n_lab


@dataclass(frozen=True, slots=True)
class LidarCones:
    """Cones found in one scan, in base_link.

    Attributes:
        stamp: the scan's stamp [s].
        xy: (N, 2) float64 cone axis positions [m].
        cov: (N, 2, 2) float64 position covariance [m^2].
        height_m: (N,) top height of each cone's points above the ground [m].
        n_points: (N,) int points of each cone.
        big: (N,) bool: taller than a small cone (big orange).
        confidence: (N,) float 0..1 (points found over points expected, capped).
        ground_ms, total_ms: time of the ground removal and of the whole pipeline [ms].
        n_roi, n_nonground: points in the region of interest and above the ground.
    """

    stamp: float
    xy: np.ndarray
    cov: np.ndarray
    height_m: np.ndarray
    n_points: np.ndarray
    big: np.ndarray
    confidence: np.ndarray
    ground_ms: float = 0.0
    total_ms: float = 0.0
    n_roi: int = 0
    n_nonground: int = 0

    @staticmethod
    def empty(stamp: float) -> LidarCones:
        return LidarCones(
            stamp, np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0), np.zeros(0, np.int64), np.zeros(0, bool),
            np.zeros(0),
        )

    def __len__(self) -> int:
        return int(self.xy.shape[0])

    def to_detections(self) -> ConeDetections:
        """The cones as ``ConeDetections`` (source ``lidar``, colours UNKNOWN, colour probability 0)."""
        n = len(self)
        return ConeDetections(
            self.stamp,
            self.xy.astype(np.float32),
            np.full(n, int(ConeColor.UNKNOWN), np.int8),
            np.zeros(n, np.float32),
            self.cov.astype(np.float32),
            "lidar",
        )


def estimate_resolution(points: np.ndarray) -> tuple[float, float] | None:
    """Angular resolution of a scan, from its own points (for clouds of an unknown sensor).

    Elevation angles of the returns cluster on the sensor's rings (range noise is along the ray, so angles
    are exact); the median gap between occupied 0.01 deg elevation bins is the vertical resolution, and the
    median azimuth step within the most populated ring the horizontal one.

    Args:
        points: (N, 3) points [m] in the sensor frame.

    Returns:
        (h_res_deg, v_res_deg), or None when the cloud is too small or has no ring structure.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] < 200:
        return None
    p = p[np.all(np.isfinite(p[:, :3]), axis=1)]
    rxy = np.hypot(p[:, 0], p[:, 1])
    ok = rxy > 0.5
    if np.count_nonzero(ok) < 200:
        return None
    el = np.degrees(np.arctan2(p[ok, 2], rxy[ok]))
    az = np.degrees(np.arctan2(p[ok, 1], p[ok, 0]))
    bins = np.round(el / 0.01).astype(np.int64)
    uniq, inv, counts = np.unique(bins, return_inverse=True, return_counts=True)
    rings = uniq[counts >= max(5, int(0.2 * np.median(counts)))]
    if rings.size < 2:
        return None
    gaps = np.diff(rings)
    gaps = gaps[gaps > 2]  # bins split by rounding belong to one ring
    if gaps.size == 0:
        return None
    v_res = float(np.median(gaps)) * 0.01
    ring = int(np.argmax(counts))
    a = np.sort(az[inv == ring])
    da = np.diff(a)
    da = da[da > 1e-4]
    if da.size == 0:
        return None
    h_res = float(np.median(da))
    if not (0.005 <= h_res <= 10.0 and 0.005 <= v_res <= 10.0):
        return None
    return h_res, v_res


class LidarConeDetector:
    """The LiDAR cone pipeline for one sensor (its pose and angular resolution)."""

    def __init__(
        self,
        params: LidarConeParams,
        lidar: LidarParams,
        resolution_deg: tuple[float, float] | None = None,
    ) -> None:
        """Args:
        params: pipeline parameters.
        lidar: the sensor (mounting ``pose`` in base_link, ``h_res_deg`` / ``v_res_deg``).
        resolution_deg: (horizontal, vertical) resolution overriding the sensor params' [deg].

        Raises:
            ValueError: a bad pose, or ``patchworkpp`` selected without the package.
        """
        self.params = params
        self.lidar = lidar
        self.T_base_lidar = pose_matrix(lidar.pose)
        self._R = self.T_base_lidar[:3, :3].astype(np.float32)
        self._t = self.T_base_lidar[:3, 3].astype(np.float32)
        h_res, v_res = resolution_deg if resolution_deg else (lidar.h_res_deg, lidar.v_res_deg)
        self._dh = math.radians(h_res)
        self._dv = math.radians(v_res)
        self._area_small = silhouette_area_m2(SMALL_CONE, params.min_height_m)
        self._area_big = silhouette_area_m2(BIG_CONE, params.min_height_m)
        self._patchwork = None
        if params.ground_method == "patchworkpp":
            self._patchwork = self._make_patchwork()

    # ------------------------------------------------------------------------------------ pipeline
    def detect(self, points: np.ndarray, stamp: float = 0.0) -> LidarCones:
        """Cones in one scan.

        Args:
            points: (N, 3) or (N, >3) points [m] in the sensor frame (extra columns, e.g. intensity, ignored).
            stamp: the scan's stamp [s].

        Returns:
            The cones in base_link (empty for an empty or all-invalid cloud).

        Raises:
            ValueError: ``points`` is not an (N, >=3) array.
        """
        t0 = time.perf_counter()
        p = self.params
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise ValueError(f"points must have shape (N, 3) or (N, 4), got {pts.shape}")
        pts = pts[:, :3]
        if pts.dtype != np.float32:
            pts = pts.astype(np.float32)
        if pts.shape[0] == 0:
            return LidarCones.empty(stamp)
        finite = np.isfinite(pts).all(axis=1)
        if not finite.all():
            pts = pts[finite]
        # explicit rotation (no BLAS call: its threads spin when the cores are busy)
        R, t = self._R, self._t
        sx, sy, sz = pts[:, 0], pts[:, 1], pts[:, 2]
        x = R[0, 0] * sx + R[0, 1] * sy + R[0, 2] * sz + t[0]
        roi = (x >= p.roi_x_min_m) & (x <= p.roi_x_max_m)
        y = R[1, 0] * sx + R[1, 1] * sy + R[1, 2] * sz + t[1]
        roi &= np.abs(y) <= p.roi_y_abs_m
        z = R[2, 0] * sx + R[2, 1] * sy + R[2, 2] * sz + t[2]
        roi &= (z <= p.roi_z_max_m) & (z >= p.roi_z_min_m)
        x, y, z = x[roi], y[roi], z[roi]
        n_roi = int(x.shape[0])
        if n_roi == 0:
            return LidarCones.empty(stamp)
        tg = time.perf_counter()
        if self._patchwork is not None:
            keep, height = self._ground_patchwork(x, y, z)
        else:
            keep, height = self._ground_plane(x, y, z)
        ground_ms = (time.perf_counter() - tg) * 1e3
        cones = self._clusters(x[keep], y[keep], height[keep], stamp)
        total_ms = (time.perf_counter() - t0) * 1e3
        return LidarCones(
            stamp, cones.xy, cones.cov, cones.height_m, cones.n_points, cones.big, cones.confidence,
            ground_ms, total_ms, n_roi, int(np.count_nonzero(keep)),
        )

    # ---------------------------------------------------------------------------------------- ground
    def _ground_plane(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Robust plane plus per-cell correction; returns the non-ground mask and heights above ground."""
        p = self.params
        cand = np.flatnonzero(np.abs(z) < p.plane_band_m)[:: p.plane_subsample]
        coef = (0.0, 0.0, 0.0)
        if cand.size >= 10:
            cx, cy, cz = x[cand].astype(np.float64), y[cand].astype(np.float64), z[cand].astype(np.float64)
            sel = np.ones(cand.size, bool)
            for _ in range(p.plane_iterations):
                fit = _fit_plane(cx[sel], cy[sel], cz[sel])
                if fit is None:
                    break
                coef = fit
                sel = np.abs(cz - (coef[0] * cx + coef[1] * cy + coef[2])) < p.plane_inlier_m
            if math.hypot(coef[0], coef[1]) > math.tan(p.plane_max_tilt_rad):
                coef = (0.0, 0.0, 0.0)
        h = z - (np.float32(coef[0]) * x + np.float32(coef[1]) * y + np.float32(coef[2]))
        if p.grid_cell_m > 0.0:
            h = self._grid_correction(x, y, h)
        keep = (h > p.min_height_m) & (h < p.max_height_m)
        return keep, h

    def _grid_correction(
        self, x: np.ndarray, y: np.ndarray, h: np.ndarray, ground: np.ndarray | None = None
    ) -> np.ndarray:
        """Subtract each grid cell's mean ground residual (cells with enough ground points only).

        ``ground``: which points are ground (default: those within ``plane_inlier_m`` of the plane).
        """
        p = self.params
        c = p.grid_cell_m
        nx = int(math.ceil((p.roi_x_max_m - p.roi_x_min_m) / c)) + 1
        ny = int(math.ceil(2.0 * p.roi_y_abs_m / c)) + 1
        ix = np.clip(((x - p.roi_x_min_m) / c).astype(np.int64), 0, nx - 1)
        iy = np.clip(((y + p.roi_y_abs_m) / c).astype(np.int64), 0, ny - 1)
        cell = ix * ny + iy
        g = np.abs(h) < p.plane_inlier_m if ground is None else ground
        cnt = np.bincount(cell[g], minlength=nx * ny)
        s = np.bincount(cell[g], weights=h[g], minlength=nx * ny)
        off = np.where(cnt >= p.grid_min_points, s / np.maximum(cnt, 1), 0.0).astype(np.float32)
        return h - off[cell]

    def _make_patchwork(self):  # noqa: ANN202 (pypatchworkpp has no type stubs)
        try:
            import pypatchworkpp
        except ImportError as exc:  # pragma: no cover - the package is a dependency
            raise ValueError("ground_method 'patchworkpp' needs the pypatchworkpp package") from exc
        p = self.params
        pw = pypatchworkpp.Parameters()
        pw.sensor_height = float(self._t[2])
        pw.min_range = float(p.patchwork_min_range_m)
        pw.max_range = float(math.hypot(p.roi_x_max_m, p.roi_y_abs_m))
        pw.th_dist = float(p.patchwork_th_dist_m)
        pw.th_seeds = float(p.patchwork_th_seeds_m)
        pw.th_dist_v = float(p.patchwork_th_dist_m)
        pw.th_seeds_v = float(p.patchwork_th_seeds_m)
        pw.uprightness_thr = 0.9  # race tracks are flat: a patch tilted > 26 deg is not ground
        pw.enable_RNR = False  # reflected-noise removal needs intensities calibrated like an Ouster's
        pw.verbose = False
        # its constructor prints a banner to the C stdout, which would corrupt `--json -` output
        sys.stdout.flush()
        saved = os.dup(1)
        try:
            with open(os.devnull, "wb") as null:
                os.dup2(null.fileno(), 1)
                return pypatchworkpp.patchworkpp(pw)
        finally:
            os.dup2(saved, 1)
            os.close(saved)

    def _ground_patchwork(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Patchwork++ ground segmentation; heights above the local ground its ground points give.

        Patchwork++ runs on every ``patchwork_decimation``-th point (a 0.2 deg scan decimated by 4 is still
        denser than a 64-beam sensor); the ground points it finds give a plane plus the per-cell correction,
        and every point of the scan is then cut by its height above that ground. With decimation 1 the
        non-ground label of Patchwork++ is also required.
        """
        p = self.params
        pb = np.column_stack((x, y, z))
        level = pb - np.array([self._t[0], self._t[1], self._t[2]], np.float32)  # sensor origin, base axes
        pw = self._patchwork
        assert pw is not None
        dec = p.patchwork_decimation
        pw.estimateGround(np.ascontiguousarray(level[::dec]) if dec > 1 else level)
        ground_idx = pw.getGroundIndices().reshape(-1).astype(np.int64) * dec
        coef = (0.0, 0.0, 0.0)
        gi = ground_idx[:: max(1, p.plane_subsample // dec)]
        fit = _fit_plane(pb[gi, 0].astype(np.float64), pb[gi, 1].astype(np.float64), pb[gi, 2].astype(np.float64))
        if fit is not None and math.hypot(fit[0], fit[1]) <= math.tan(p.plane_max_tilt_rad):
            coef = fit
        h = pb[:, 2] - (np.float32(coef[0]) * pb[:, 0] + np.float32(coef[1]) * pb[:, 1] + np.float32(coef[2]))
        if p.grid_cell_m > 0.0:
            ground = np.zeros(pb.shape[0], bool)
            ground[ground_idx] = True
            h = self._grid_correction(x, y, h, ground & (np.abs(h) < p.plane_inlier_m))
        keep = (h > p.min_height_m) & (h < p.max_height_m)
        if dec == 1:
            non = np.zeros(pb.shape[0], bool)
            non[pw.getNongroundIndices().reshape(-1)] = True
            keep &= non
        return keep, h

    # ------------------------------------------------------------------------------------ clusters
    def _clusters(self, x: np.ndarray, y: np.ndarray, h: np.ndarray, stamp: float) -> LidarCones:
        """Cluster the non-ground points (x, y, height), validate the clusters as cones, locate each cone."""
        p = self.params
        n = x.shape[0]
        if n < p.min_points:
            return LidarCones.empty(stamp)
        cell = 0.5 * p.cluster_radius_m
        nx = int(math.ceil((p.roi_x_max_m - p.roi_x_min_m) / cell)) + 2
        ny = int(math.ceil(2.0 * p.roi_y_abs_m / cell)) + 2
        ix = np.clip(((x - p.roi_x_min_m) / cell).astype(np.int64) + 1, 0, nx - 1)
        iy = np.clip(((y + p.roi_y_abs_m) / cell).astype(np.int64) + 1, 0, ny - 1)
        occ = np.zeros((nx, ny), bool)
        occ[ix, iy] = True
        labels, n_lab = ndimage.label(occ, structure=_EIGHT)
        if n_lab == 0:
            return LidarCones.empty(stamp)
        lab = labels[ix, iy] - 1  # (n,) 0-based cluster of each point
        st = _cluster_stats(x, y, h, lab, n_lab)
        wide = np.flatnonzero(
            (st.width > p.max_cone_width_m) & (st.width <= p.split_max_width_m)
            & (st.h_hi >= p.min_cone_height_m) & (st.h_hi <= p.max_cone_height_m)
        )
        if wide.size:
            lab, n_lab = _split_wide(x, y, lab, n_lab, st.ids[wide], p.split_spacing_m)
            st = _cluster_stats(x, y, h, lab, n_lab)
        ids, c_n, h_hi, cx, cy, width = st.ids, st.n, st.h_hi, st.cx, st.cy, st.width
        ox, oy = float(self._t[0]), float(self._t[1])
        rng_m = np.hypot(cx - ox, cy - oy)
        ang = self._dh * self._dv
        r2 = np.maximum(rng_m, 0.5) ** 2
        expected = self._area_small / (r2 * ang)
        expected_big = self._area_big / (r2 * ang)
        ok = (c_n >= p.min_points) & (h_hi >= p.min_cone_height_m) & (h_hi <= p.max_cone_height_m)
        ok &= width <= p.max_cone_width_m
        ok &= c_n >= p.min_expected_fraction * expected
        ok &= c_n <= p.max_expected_factor * expected_big + 10.0
        if not np.any(ok):
            return LidarCones.empty(stamp)
        sel = ids[ok]
        big = h_hi[ok] >= p.big_cone_height_m
        # cone axis from the points of each accepted cluster
        slot = np.full(n_lab, -1, np.int64)
        slot[sel] = np.arange(sel.size)
        pt_slot = slot[lab]
        mine = pt_slot >= 0
        ps = pt_slot[mine]
        px, py, ph = x[mine], y[mine], h[mine]
        m = sel.size
        ux = (cx[ok] - ox) / np.maximum(rng_m[ok], 1e-6)
        uy = (cy[ok] - oy) / np.maximum(rng_m[ok], 1e-6)
        dx, dy = px - ox, py - oy
        along = dx * ux[ps] + dy * uy[ps]
        lat = -dx * uy[ps] + dy * ux[ps]
        npt = np.bincount(ps, minlength=m).astype(np.float64)
        lat_c = np.bincount(ps, weights=lat, minlength=m) / npt
        r0 = np.where(big, BIG_CONE.base_radius_m, SMALL_CONE.base_radius_m)
        r1 = np.where(big, BIG_CONE.top_radius_m, SMALL_CONE.top_radius_m)
        hc = np.where(big, BIG_CONE.height_m, SMALL_CONE.height_m)
        rz = r0[ps] - (r0[ps] - r1[ps]) * np.clip(ph, 0.0, hc[ps]) / hc[ps]
        dl = lat - lat_c[ps]
        depth = np.sqrt(np.maximum(rz * rz - dl * dl, 0.0))
        axis_along = np.bincount(ps, weights=along + depth, minlength=m) / npt
        xy = np.column_stack((ox + axis_along * ux - lat_c * uy, oy + axis_along * uy + lat_c * ux))
        # covariance: range / bearing std rotated into base_link
        r = np.hypot(xy[:, 0], xy[:, 1])
        sr = p.range_std_m + p.range_std_per_m * r
        sb = p.bearing_std_rad * np.maximum(r, 1.0)
        vr, vb = sr * sr, sb * sb
        cb, sbn = ux, uy
        cov = np.empty((m, 2, 2))
        cov[:, 0, 0] = vr * cb * cb + vb * sbn * sbn
        cov[:, 1, 1] = vr * sbn * sbn + vb * cb * cb
        cov[:, 0, 1] = cov[:, 1, 0] = (vr - vb) * cb * sbn
        conf = np.clip(c_n[ok] / np.maximum(expected[ok], 1.0), 0.05, 1.0)
        return LidarCones(stamp, xy, cov, h_hi[ok].astype(np.float64), c_n[ok].astype(np.int64), big, conf)

"""Colour-aware Delaunay centreline: synthetic lanes with analytic answers and the real track layouts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from autonomy.msgs import ConeColor
from autonomy.planning import plan_path
from autonomy.planning.centerline import crossing_edges, delaunay_centerline
from autonomy.planning.geometry import headings, point_distances
from autonomy.planning.params import PlanningParams

TRACKS = Path(__file__).resolve().parents[3] / "shared" / "tracks"
BLUE, YELLOW = int(ConeColor.BLUE), int(ConeColor.YELLOW)


def straight_lane(
    length_m: float = 60.0, width_m: float = 3.5, spacing_m: float = 4.0
) -> tuple[np.ndarray, np.ndarray]:
    x = np.arange(-6.0, length_m, spacing_m)
    left = np.column_stack([x, np.full(len(x), width_m / 2)])
    right = np.column_stack([x + spacing_m / 2, np.full(len(x), -width_m / 2)])
    return np.vstack([left, right]), np.array([BLUE] * len(x) + [YELLOW] * len(x))


def arc_lane(radius_m: float, width_m: float = 3.5, spacing_m: float = 3.0, sweep_rad: float = 2.5):
    """Left turn around (0, R): the car at the origin heading +x."""

    def ring(r: float, offset: float) -> np.ndarray:
        n = int(sweep_rad * r / spacing_m)
        phi = np.linspace(-0.3, sweep_rad, n) + offset / r
        return np.column_stack([r * np.sin(phi), radius_m - r * np.cos(phi)])

    inner, outer = ring(radius_m - width_m / 2, 0.0), ring(radius_m + width_m / 2, 1.0)
    return np.vstack([inner, outer]), np.array([BLUE] * len(inner) + [YELLOW] * len(outer))


def view(
    cones: np.ndarray, p: np.ndarray, yaw: float, range_m: float = 20.0, half_fov_deg: float = 60.0
) -> np.ndarray:
    """Cones an ideal sensor sees: within range and field of view, plus those right beside the car."""
    rel = cones - p
    d = np.hypot(rel[:, 0], rel[:, 1])
    ang = np.arctan2(rel[:, 1], rel[:, 0]) - yaw
    ang = (ang + np.pi) % (2 * np.pi) - np.pi
    return (d < range_m) & ((np.abs(ang) < math.radians(half_fov_deg)) | (d < 3.0))


def test_straight_lane_is_the_midline():
    cones, colors = straight_lane()
    res = plan_path(cones, colors, np.array([0.0, 0.0]), 0.0)
    assert res.valid, res.reason
    assert res.kind == "centerline"
    assert res.length_m > 30.0
    assert np.max(np.abs(res.xy[:, 1])) < 0.1
    assert np.max(np.abs(res.curvature)) < 0.01
    assert res.xy[0, 0] <= 0.0 < res.xy[-1, 0]  # starts at (behind) the car, ends ahead
    assert np.all(res.left[:, 1] > 0) and np.all(res.right[:, 1] < 0)


def test_path_is_in_the_input_frame():
    cones, colors = straight_lane()
    yaw, t = 0.7, np.array([12.0, -5.0])
    R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    res0 = plan_path(cones, colors, np.zeros(2), 0.0)
    res1 = plan_path(cones @ R.T + t, colors, t, yaw)
    assert res0.valid and res1.valid
    assert np.allclose(res0.xy @ R.T + t, res1.xy, atol=1e-6)
    assert np.allclose(res0.curvature, res1.curvature, atol=1e-6)


@pytest.mark.parametrize("radius_m", [6.0, 12.0, 30.0])
def test_arc_lane_follows_the_circle(radius_m: float):
    cones, colors = arc_lane(radius_m, spacing_m=min(3.0, radius_m / 3.0))
    res = plan_path(cones, colors, np.array([0.0, 0.0]), 0.0)
    assert res.valid, res.reason
    r = np.hypot(res.xy[:, 0], res.xy[:, 1] - radius_m)
    ahead = res.xy[:, 0] > 1.0
    assert np.max(np.abs(r[ahead] - radius_m)) < 0.25
    inner = slice(len(res.curvature) // 4, 3 * len(res.curvature) // 4)
    assert np.median(res.curvature[inner]) == pytest.approx(1.0 / radius_m, rel=0.1)


def test_crossing_edges_join_blue_and_yellow():
    cones, colors = straight_lane()
    blue, yellow = crossing_edges(cones, colors, 2.0, 7.5)
    assert len(blue) > 10
    assert np.all(colors[blue] == BLUE) and np.all(colors[yellow] == YELLOW)
    w = np.hypot(*(cones[blue] - cones[yellow]).T)
    assert np.all((w >= 2.0) & (w <= 7.5))


def test_colours_give_the_driving_direction():
    """Facing the wrong way (blue on the right) the colour-aware centreline finds no crossing ahead."""
    cones, colors = straight_lane()
    p = PlanningParams().centerline
    forward = delaunay_centerline(cones, colors, np.array([20.0, 0.0]), 0.0, 40.0, p)
    backward = delaunay_centerline(cones, colors, np.array([20.0, 0.0]), math.pi, 40.0, p)
    assert forward.ok and np.all(np.diff(forward.centre[:, 0]) > 0.0)
    assert not backward.ok and "ahead" in backward.reason


def _load(name: str):
    from autonomy.sim.track import load_track

    return load_track(TRACKS / name)


REAL = [
    "pacsim/FSG21.yaml",
    "pacsim/FSE22.yaml",
    "pacsim/FSE23.yaml",
    "pacsim/FSO20.yaml",
    "pacsim/FSS19.yaml",
    "track_database/fsds_competition_1_cones.csv",
]


@pytest.mark.skipif(not TRACKS.is_dir(), reason="shared/tracks not found")
@pytest.mark.parametrize("name", REAL)
def test_real_track_sensor_view(name: str):
    """Every 6 m along the true centreline, with the cones a 20 m / 120 degree sensor sees.

    The path near the car follows the true centreline within 0.5 m, or, where it leaves the centre to stay
    drivable in a tight turn, keeps at least 0.85 m (half the car and a cone) from every cone and 1.5 m from
    the centre."""
    tr = _load(name)
    c = tr.centerline
    h = headings(c, closed=True)
    n = ok = close = 0
    for i in range(0, len(c), 12):
        m = view(tr.cones_xy, c[i], h[i])
        res = plan_path(tr.cones_xy[m], tr.colors[m], c[i], h[i])
        n += 1
        if not res.valid:
            continue
        ok += 1
        near = res.xy[np.hypot(*(res.xy - c[i]).T) < 10.0]
        off_centre = float(np.max(point_distances(near, c, closed=True)))
        clear = float(np.min(point_distances(tr.cones_xy, near)))
        close += off_centre < 0.5 or (off_centre < 1.5 and clear >= 0.85)
    assert ok >= 0.95 * n
    assert close >= 0.97 * ok


@pytest.mark.skipif(not TRACKS.is_dir(), reason="shared/tracks not found")
def test_real_track_full_map_and_misclassified_cones():
    """The whole FSG map at once (the planner crops it), with 10 % of the colours swapped."""
    tr = _load("pacsim/FSG21.yaml")
    rng = np.random.default_rng(3)
    c = tr.centerline
    h = headings(c, closed=True)
    colors = tr.colors.copy()
    side = (colors == BLUE) | (colors == YELLOW)
    flip = side & (rng.random(len(colors)) < 0.1)
    colors[flip] = np.where(colors[flip] == BLUE, YELLOW, BLUE)
    n = good = 0
    for i in range(0, len(c), 10):
        res = plan_path(tr.cones_xy, colors, c[i], h[i])
        n += 1
        if res.valid:
            near = res.xy[np.hypot(*(res.xy - c[i]).T) < 10.0]
            good += float(np.max(point_distances(near, c, closed=True))) < 0.5
    assert good >= 0.9 * n


@pytest.mark.parametrize("radius_m", [15.0, 12.0])
def test_lane_continues_through_the_uncoloured_cones_beyond_the_colour_range(radius_m: float):
    # the camera colours the cones out to ~12 m, the LiDAR sees them out to 20 m
    cones, colors = arc_lane(radius_m, sweep_rad=1.6)
    keep = view(cones, np.zeros(2), 0.0)
    cones, colors = cones[keep], colors[keep].copy()
    far = np.hypot(cones[:, 0], cones[:, 1]) > 12.0
    colors[far] = int(ConeColor.UNKNOWN)
    coloured_only = plan_path(cones[~far], colors[~far], np.zeros(2), 0.0)
    res = plan_path(cones, colors, np.zeros(2), 0.0)
    assert coloured_only.valid and res.valid, (coloured_only.reason, res.reason)
    # the path is the coloured lane's; the lane known beyond it goes on along the arc
    assert res.kind == "centerline" and coloured_only.lane_m == 0.0
    assert abs(res.length_m - coloured_only.length_m) < 0.5
    assert res.lane_m > res.length_m + 5.0
    assert abs(res.lane_curvature_1pm - 1.0 / radius_m) < 0.3 / radius_m
    r = np.hypot(res.xy[:, 0], res.xy[:, 1] - radius_m)
    assert np.max(np.abs(r - radius_m)) < 0.3
    # the far cones seen but not yet in the map (seen_xy) give the same known lane and no other path
    seen = plan_path(cones[~far], colors[~far], np.zeros(2), 0.0, seen_xy=cones[far], seen_colors=colors[far])
    assert seen.lane_m == pytest.approx(res.lane_m, abs=0.01) and np.allclose(seen.xy, coloured_only.xy)
    # malformed seen cones are ignored
    for bad_xy, bad_cols in (
        (np.full((2, 2), np.nan), np.zeros(2)),
        (np.zeros((3, 3)), np.zeros(3)),
        ("x", None),
    ):
        bad = plan_path(cones[~far], colors[~far], np.zeros(2), 0.0, seen_xy=bad_xy, seen_colors=bad_cols)
        assert bad.valid and bad.lane_m == 0.0 and np.allclose(bad.xy, coloured_only.xy)


def test_uncoloured_cones_across_the_lane_end_it():
    # the lane runs into a wall of uncoloured cones across it: the path ends before the wall
    cones, colors = straight_lane(length_m=14.0)
    wall = np.column_stack([np.full(9, 16.0), np.linspace(-4.0, 4.0, 9)])
    beyond = np.column_stack([np.full(5, 22.0), np.linspace(-4.0, 4.0, 5)])
    res0 = plan_path(cones, colors, np.zeros(2), 0.0)
    cones2 = np.vstack([cones, wall, beyond])
    colors2 = np.concatenate([colors, np.full(len(wall) + len(beyond), int(ConeColor.UNKNOWN))])
    res = plan_path(cones2, colors2, np.zeros(2), 0.0)
    assert res0.valid and res.valid
    assert res.xy[-1, 0] < 16.0 - 1.0 and res.lane_m < 16.0 - 1.0 + 1.0  # from 1 m behind the car
    assert np.min(point_distances(cones2, res.xy)) > 0.85

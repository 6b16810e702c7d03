"""Colour-free boundary planner: missing and misclassified cones, virtual cones, real tracks without colours."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from autonomy.msgs import ConeColor
from autonomy.planning import plan_path
from autonomy.planning.boundaries import grow_boundaries
from autonomy.planning.geometry import headings, point_distances
from autonomy.planning.params import BoundaryParams

TRACKS = Path(__file__).resolve().parents[3] / "shared" / "tracks"
UNKNOWN, BLUE, YELLOW = int(ConeColor.UNKNOWN), int(ConeColor.BLUE), int(ConeColor.YELLOW)


def lane(
    width_m: float = 3.5, spacing_m: float = 4.0, length_m: float = 60.0
) -> tuple[np.ndarray, np.ndarray]:
    x = np.arange(-4.0, length_m, spacing_m)
    return np.column_stack([x, np.full(len(x), width_m / 2)]), np.column_stack(
        [x, np.full(len(x), -width_m / 2)]
    )


def test_straight_lane_without_colours():
    left, right = lane()
    cones = np.vstack([left, right])
    res = grow_boundaries(cones, np.zeros(len(cones), int), np.zeros(2), 0.0, 40.0, BoundaryParams())
    assert res.ok, res.reason
    assert np.all(res.left[:, 1] > 0) and np.all(res.right[:, 1] < 0)
    assert not res.virtual_left.any() and not res.virtual_right.any()
    assert np.max(np.abs(res.centre[:, 1])) < 0.05
    assert np.all(np.diff(res.left[:, 0]) > 0) and np.all(np.diff(res.right[:, 0]) > 0)


def test_gap_is_filled_with_virtual_cones_at_the_track_width():
    left, right = lane()
    keep = (left[:, 0] < 10.0) | (left[:, 0] > 22.0)  # three left cones missing (a 16 m gap)
    cones = np.vstack([left[keep], right])
    p = BoundaryParams()
    res = grow_boundaries(cones, np.zeros(len(cones), int), np.zeros(2), 0.0, 40.0, p)
    assert res.ok, res.reason
    virt = res.left[res.virtual_left]
    assert len(virt) >= 1
    assert np.allclose(virt[:, 1], -1.75 + p.track_width_m, atol=0.05)
    path = plan_path(cones, np.zeros(len(cones), int), np.zeros(2), 0.0)
    assert path.valid and path.length_m > 20.0
    assert np.max(np.abs(path.xy[:, 1])) < 0.2


def test_colour_is_only_a_soft_cue():
    """Misclassified cones (yellow on the left) are still used on the left."""
    left, right = lane()
    cones = np.vstack([left, right])
    colors = np.array([BLUE] * len(left) + [YELLOW] * len(right))
    colors[[2, 5]] = YELLOW  # two left cones reported yellow
    res = grow_boundaries(cones, colors, np.zeros(2), 0.0, 40.0, BoundaryParams())
    assert res.ok
    assert any(np.allclose(c, left[2]) for c in res.left)
    assert any(np.allclose(c, left[5]) for c in res.left)


def test_one_side_only_is_not_a_lane():
    left, _ = lane()
    res = grow_boundaries(left, np.zeros(len(left), int), np.zeros(2), 0.0, 40.0, BoundaryParams())
    assert not res.ok and "two cones per side" in res.reason


def _load(name: str):
    from autonomy.sim.track import load_track

    return load_track(TRACKS / name)


@pytest.mark.skipif(not TRACKS.is_dir(), reason="shared/tracks not found")
@pytest.mark.parametrize("name", ["pacsim/FSG21.yaml", "pacsim/FSO20.yaml"])
def test_real_track_without_colours_and_20_percent_cones_missing(name: str):
    """All colours removed, a fifth of the cones deleted (three draws), the cones within 30 m of the car."""
    tr = _load(name)
    c = tr.centerline
    h = headings(c, closed=True)
    n = ok = close = 0
    for seed in range(3):
        rng = np.random.default_rng(seed)
        for i in range(0, len(c), 16):
            m = (np.hypot(*(tr.cones_xy - c[i]).T) < 30.0) & (rng.random(len(tr.cones_xy)) > 0.2)
            res = plan_path(tr.cones_xy[m], np.full(int(m.sum()), UNKNOWN), c[i], h[i])
            n += 1
            if not res.valid:
                continue
            ok += 1
            near = res.xy[np.hypot(*(res.xy - c[i]).T) < 10.0]
            close += float(np.max(point_distances(near, c, closed=True))) < 0.5
    assert ok >= 0.85 * n
    assert close >= 0.85 * ok


def _arc_left(radius_m: float, length_m: float) -> np.ndarray:
    """A path from the origin along +x that turns left on a circle of ``radius_m``."""
    a = np.linspace(0.0, length_m / radius_m, 60)
    return np.column_stack([radius_m * np.sin(a), radius_m * (1.0 - np.cos(a))])


def test_a_colour_free_lane_that_leaves_the_path_the_car_is_on_is_held_back():
    # uncoloured cones: only the boundary planner finds the lane, and it goes straight on
    left, right = lane()
    cones = np.vstack([left, right])
    colors = np.zeros(len(cones), int)
    straight = np.column_stack([np.linspace(-1.0, 30.0, 40), np.zeros(40)])
    assert plan_path(cones, colors, np.zeros(2), 0.0).valid
    kept = plan_path(cones, colors, np.zeros(2), 0.0, previous=straight)
    # (beside the straight plan the cones take its sides, and the colour-aware lane finds the lane too)
    assert kept.valid and not kept.departs
    # the car is on a path that turns left (a hairpin it saw a moment ago): one frame's straight lane that
    # leaves it by metres is not taken; the result says why, and that the previous path is the one to keep
    turning = _arc_left(8.0, 20.0)
    held = plan_path(cones, colors, np.zeros(2), 0.0, previous=turning)
    assert not held.valid and held.departs
    assert "leaves the previous path" in held.reason


def test_an_uncoloured_cone_beside_the_path_the_car_is_on_keeps_the_colour_aware_lane_through_the_bend():
    """Found on thin with full perception: the camera left the inner corner cone of a bend uncoloured, the
    colour-aware lane cut the corner over it and ended there (`1 cone(s) on the lane`), the colour-free lane
    had too few cones, and the car, slowed to a crawl, met the bend past its turn-in. Beside the plan the car
    is on, the cone is on that plan's inside: the lane keeps it as its corner cone."""
    import math

    from autonomy.planning.geometry import arc_length
    from tests.planning.test_local_line import bend

    r_c, theta = 6.0, 1.6
    c, cones, colors = bend(theta, r_c, 3.5, 3.0)
    s = arc_length(c)
    apex = c[np.argmin(np.abs(s - (20.0 + 0.5 * r_c * theta)))]
    blue = np.flatnonzero(colors == BLUE)
    colors = colors.copy()
    colors[blue[np.argmin(np.hypot(*(cones[blue] - apex).T))]] = UNKNOWN
    i_car = int(np.argmin(np.abs(s - 14.0)))
    car = c[i_car]
    yaw = math.atan2(*(c[i_car + 1] - c[i_car])[::-1])
    previous = c[(s > s[i_car] - 1.0) & (s < s[i_car] + 12.0)]

    def turned(xy: np.ndarray) -> float:
        return float(np.unwrap(np.arctan2(*np.diff(xy, axis=0).T[::-1]))[-1] - yaw)

    alone = plan_path(cones, colors, car, yaw)  # no plan to go by: the lane ends at the uncoloured cone
    assert alone.valid and alone.kind == "centerline" and turned(alone.xy) < 0.7
    kept = plan_path(cones, colors, car, yaw, previous=previous)
    assert kept.valid and kept.kind == "centerline"
    assert turned(kept.xy) > 0.9 * theta and kept.length_m > 30.0
    assert float(np.min(point_distances(cones, kept.xy))) > 1.2

"""The skidpad line inside the lane: circles of a smaller radius than the lane centre, joined by
curvature-continuous transitions, clear of every cone of the real layouts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from autonomy.msgs import Mission
from autonomy.planning.geometry import arc_length, discrete_curvature
from autonomy.planning.missions import (
    SMALL_CONE_RADIUS_M,
    MissionInput,
    fit_skidpad,
    make_mission,
    skidpad_inner_radius,
    skidpad_layout_path,
    skidpad_line_radius,
)
from autonomy.planning.params import MissionParams, PlanningParams
from autonomy.planning.speed_profile import SpeedLimits
from autonomy.vehicle.params import VehicleParams

TRACKS = Path(__file__).resolve().parents[3] / "shared" / "tracks"
VP = VehicleParams()
MP = MissionParams().for_mission(Mission.SKIDPAD)
LAYOUTS = ["fssim/skidpad.yaml", "track_database/skidpad_cones.csv"]
needs_tracks = pytest.mark.skipif(not TRACKS.is_dir(), reason="shared/tracks not found")


def load(name: str):
    from autonomy.sim.track import load_track

    return load_track(TRACKS / name)


def test_line_radius_is_inner_ring_plus_half_car_cone_and_clearance():
    r = skidpad_line_radius(MP, VP)
    assert r == pytest.approx(7.625 + 0.7 + SMALL_CONE_RADIUS_M + MP.skidpad_inner_clearance_m)
    assert skidpad_line_radius(MP, VP, 7.475) == pytest.approx(r - 0.15)
    assert skidpad_line_radius(MP, VP, 9.0) == pytest.approx(9.125)  # never beyond the lane centre


def test_circles_transitions_and_timing_passes():
    r = 8.5
    xy, kappa, marks = skidpad_layout_path(MP, 18.0, 0.25, r)
    s = arc_length(xy)
    laps = np.diff([marks["origin"]] + [marks[f"circle{i}"] for i in range(1, 5)])
    # each lap between two passes of the timekeeping line is one circle of the line radius (plus a little of
    # the transitions): about 2.5 m shorter than on the lane centre
    assert np.all(np.abs(laps - 2 * math.pi * r) < 0.2)
    assert np.all(laps < 2 * math.pi * MP.skidpad_center_radius_m - 2.0)
    # never sharper than the circles, and the curvature is continuous (clothoids, no jumps)
    assert np.max(np.abs(kappa)) <= 1.0 / r + 1e-9
    assert np.max(np.abs(np.diff(kappa))) < 0.01
    # the published curvature is the line's geometric curvature
    assert np.max(np.abs(discrete_curvature(xy) - kappa)[2:-2]) < 0.005
    # right circle clockwise between the first and the third pass, left counter-clockwise after
    right = (s > marks["origin"] + 6) & (s < marks["circle2"] - 6)
    left = (s > marks["circle2"] + 6) & (s < marks["circle4"] - 6)
    assert np.allclose(np.hypot(xy[right, 0], xy[right, 1] + 9.125), r, atol=0.01)
    assert np.allclose(np.hypot(xy[left, 0], xy[left, 1] - 9.125), r, atol=0.01)
    assert np.all(kappa[right] < 0) and np.all(kappa[left] > 0)
    # the transition between the circles passes the crossing point; entry and exit run on the lane axis
    i2 = int(np.searchsorted(s, marks["circle2"]))
    assert np.hypot(*xy[i2]) < 0.3
    assert np.allclose(xy[s < 8.0, 1], 0.0, atol=1e-9)
    assert np.allclose(xy[s > marks["circle4"] + 8.0, 1], 0.0, atol=1e-9)
    assert marks["stop"] == pytest.approx(marks["circle4"] + MP.stop_after_finish_m)


def test_centre_radius_gives_the_rule_figure_eight():
    xy, kappa, marks = skidpad_layout_path(MP, 18.0, 0.5)
    circ = 2 * math.pi * MP.skidpad_center_radius_m
    laps = np.diff([marks["origin"]] + [marks[f"circle{i}"] for i in range(1, 5)])
    assert laps == pytest.approx(np.full(4, circ), abs=0.05)


def _footprint_clearance(xy: np.ndarray, heading: np.ndarray, cones: np.ndarray) -> float:
    """Smallest distance [m] from a cone centre to the car's footprint rectangle along the line."""
    half_l, half_w = 0.5 * VP.length_m, 0.5 * VP.width_m
    best = math.inf
    for (x, y), h in zip(xy, heading, strict=True):
        c, s = math.cos(h), math.sin(h)
        fx, fy = x + VP.footprint_offset_m * c, y + VP.footprint_offset_m * s
        d = cones - (fx, fy)
        along, across = d @ (c, s), d @ (-s, c)
        ex = np.maximum(np.abs(along) - half_l, 0.0)
        ey = np.maximum(np.abs(across) - half_w, 0.0)
        best = min(best, float(np.min(np.hypot(ex, ey))))
    return best


@needs_tracks
@pytest.mark.parametrize("name", LAYOUTS)
def test_line_on_the_real_layouts_clears_every_cone(name: str):
    tr = load(name)
    centres = tr.skidpad_centers
    true_o = centres.mean(axis=0)
    d = centres[1] - centres[0]
    yaw = math.atan2(-d[0], d[1])
    o, yaw_fit, _ = fit_skidpad(tr.cones_xy, true_o + np.array([0.5, -0.3]), yaw, MP)
    inner = skidpad_inner_radius(tr.cones_xy, o, yaw_fit, MP)
    assert inner == pytest.approx(float(np.mean(tr.skidpad_radii[:, 0])), abs=0.03)
    r = skidpad_line_radius(MP, VP, inner)
    xy, _, marks = skidpad_layout_path(MP, 18.0, 0.25, r)
    c, s = math.cos(yaw_fit), math.sin(yaw_fit)
    world = xy @ np.array([[c, s], [-s, c]]) + o
    keep = arc_length(world) < marks["stop"] + 2.0
    world = world[keep]
    head = np.unwrap(np.arctan2(*np.gradient(world, axis=0)[:, ::-1].T))
    # the car's heading turns into the circle by up to a few degrees of side slip: check +-3 degrees
    cones = np.asarray(tr.cones_xy, float)
    for dh in (-0.05, 0.0, 0.05):
        clear = _footprint_clearance(world, head + dh, cones)
        assert clear > SMALL_CONE_RADIUS_M + 0.05, (dh, clear)


def test_mission_plans_the_circle_at_the_skidpad_grip_share():
    mp = MissionParams()
    logic = make_mission(Mission.SKIDPAD, mp, PlanningParams(), VP)
    start = MissionInput(0.0, -15.0, 0.0, 0.0, 0.0)
    logic.update(start)
    r = logic.line_radius_m
    # the car on the right circle after the start, already past the origin
    phi = 1.0
    x, y = r * math.sin(phi), -9.125 + r * math.cos(phi)
    logic.progress_s = logic.marks["origin"] + phi * r
    logic.frozen = True
    out = logic.update(MissionInput(1.0, x, y, -phi, 5.0))
    assert out.valid and out.kind == "mission"
    limits = SpeedLimits.from_vehicle(VP, axle_limits=True, grip_scale=mp.skidpad_grip_scale)
    v_circle = float(limits.lateral_limit(np.array([1.0 / r]))[0])
    ahead = out.speed[10:40]
    # the steady circle speed from the first point (the profile does not start at the car's 5 m/s)
    assert np.allclose(ahead, v_circle, rtol=0.01)
    assert v_circle > 10.0

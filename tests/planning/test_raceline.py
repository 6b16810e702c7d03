"""Minimum-curvature raceline: inside the track less the margin, less curvature than the centreline."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from autonomy.planning.geometry import arc_length, discrete_curvature, point_distances, signed_offsets
from autonomy.planning.params import RacelineParams
from autonomy.planning.raceline import RacelineError, min_curvature_raceline, reference_from_boundaries
from autonomy.vehicle.params import VehicleParams

TRACKS = Path(__file__).resolve().parents[3] / "shared" / "tracks"
VP = VehicleParams()


def bending_energy(xy: np.ndarray) -> float:
    """Integral of curvature squared over a closed line [1/m]."""
    k = discrete_curvature(xy, closed=True)
    return float(np.sum(k**2 * np.diff(arc_length(xy, closed=True))))


def stadium(width_m: float = 5.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Counter-clockwise stadium: two 40 m straights joined by half circles of radius 15 m (centreline)."""
    pts = []
    for x in np.arange(0.0, 40.0, 0.5):
        pts.append((x, -15.0))
    for a in np.arange(-np.pi / 2, np.pi / 2, 0.5 / 15.0):
        pts.append((40.0 + 15.0 * np.cos(a), 15.0 * np.sin(a)))
    for x in np.arange(40.0, 0.0, -0.5):
        pts.append((x, 15.0))
    for a in np.arange(np.pi / 2, 3 * np.pi / 2, 0.5 / 15.0):
        pts.append((15.0 * np.cos(a), 15.0 * np.sin(a)))
    c = np.asarray(pts)
    from autonomy.planning.geometry import normals

    n = normals(c, closed=True)
    return c + n * width_m / 2, c - n * width_m / 2, c


def clearance_ok(line: np.ndarray, left: np.ndarray, right: np.ndarray, margin: float, tol: float) -> None:
    dl = point_distances(line, left, closed=True)
    dr = point_distances(line, right, closed=True)
    assert dl.min() >= margin - tol, dl.min()
    assert dr.min() >= margin - tol, dr.min()
    # and inside: left of the right boundary, right of the left boundary
    _, off_l = signed_offsets(line, left, closed=True)
    _, off_r = signed_offsets(line, right, closed=True)
    assert np.all(off_l < 0) and np.all(off_r > 0)


def test_stadium_raceline():
    left, right, centre = stadium()
    rl = min_curvature_raceline(left, right, VP)
    clearance_ok(rl.xy, left, right, rl.margin_m, 0.05)
    assert bending_energy(rl.xy) < 0.9 * bending_energy(centre)
    # stations stay evenly spaced
    assert np.all(np.diff(rl.s) == pytest.approx(rl.length_m / len(rl.xy), rel=0.05))


def test_narrow_track_keeps_the_middle():
    """A track narrower than the car plus margins: the line stays in the middle."""
    left, right, centre = stadium(width_m=1.6)
    rl = min_curvature_raceline(left, right, VP)
    d = point_distances(rl.xy, centre, closed=True)
    assert d.max() < 0.1


def test_reference_between_boundaries():
    left, right, centre = stadium()
    ref = reference_from_boundaries(left, right, 1.0)
    assert point_distances(ref, centre, closed=True).max() < 0.15


def test_bad_boundaries_raise():
    with pytest.raises(RacelineError):
        min_curvature_raceline(np.zeros((2, 2)), np.zeros((5, 2)), VP)
    left, right, _ = stadium()
    left[3, 0] = np.nan
    with pytest.raises(RacelineError):
        min_curvature_raceline(left, right, VP)


@pytest.mark.skipif(not TRACKS.is_dir(), reason="shared/tracks not found")
@pytest.mark.parametrize("name", ["pacsim/FSG21.yaml", "eufs_sim/peanut.csv", "fssim/thin.yaml"])
def test_real_track_raceline(name: str):
    from autonomy.sim.track import load_track

    tr = load_track(TRACKS / name)
    p = RacelineParams()
    rl = min_curvature_raceline(tr.left, tr.right, VP, p)
    clearance_ok(rl.xy, tr.left, tr.right, rl.margin_m, 0.1)
    assert rl.margin_m == pytest.approx(VP.width_m / 2 + p.margin_m)
    assert bending_energy(rl.xy) < 0.8 * bending_energy(tr.centerline)


@pytest.mark.skipif(not TRACKS.is_dir(), reason="shared/tracks not found")
@pytest.mark.parametrize("name", ["fssim/thin.yaml", "eufs_sim/Hairpin_02_03_2023.csv"])
def test_raceline_turns_within_the_cars_steering(name: str):
    """The pure minimum-curvature line of these hairpins needs (nearly) full steering or more, which leaves
    the steering nothing to correct with; the raceline keeps within ``turn_share`` of the tightest turn where
    the track is wide enough, and still inside the track."""
    import math

    from autonomy.sim.track import load_track

    tr = load_track(TRACKS / name)
    p = RacelineParams()
    k_car = math.tan(VP.max_steer_rad) / VP.wheelbase_m
    free = min_curvature_raceline(tr.left, tr.right, VP, p, limit_turn=False)
    assert np.max(np.abs(free.curvature)) > 0.95 * k_car
    rl = min_curvature_raceline(tr.left, tr.right, VP, p)
    assert np.max(np.abs(rl.curvature)) <= p.turn_share * k_car * 1.02
    clearance_ok(rl.xy, tr.left, tr.right, rl.margin_m, 0.1)
    # the rest of the line is still the minimum-curvature one
    assert bending_energy(rl.xy) < 1.1 * bending_energy(free.xy)

"""The curvature-limited line of tight hairpins (autonomy.planning.local_line) and its use in plan_path."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

from autonomy.msgs import ConeColor
from autonomy.planning.centerline import crossing_edges, delaunay_centerline
from autonomy.planning.geometry import arc_length, normals, point_distances, resample
from autonomy.planning.local_line import (
    _box_qp,
    _menger,
    _menger_gradient,
    curvature_limited_path,
    stitch_offsets,
)
from autonomy.planning.params import LocalLineParams, PlanningParams
from autonomy.planning.path import plan_path
from autonomy.vehicle.params import VehicleParams

BLUE, YELLOW = int(ConeColor.BLUE), int(ConeColor.YELLOW)
TRACKS = Path(__file__).resolve().parents[3] / "shared" / "tracks"
# the car's tightest turn: tan(max steer) / wheelbase [1/m]
CAR_MAX_CURVATURE = math.tan(VehicleParams().max_steer_rad) / VehicleParams().wheelbase_m


def bend(theta: float, r_c: float, width: float, spacing: float = 2.5) -> tuple[np.ndarray, ...]:
    """A left bend: straight along +x to the origin, an arc of ``theta`` about (0, r_c), a straight exit.

    Returns:
        ``(centreline (M, 2), cones (N, 2), colors (N,))``, blue on the left, yellow on the right.
    """
    a = np.linspace(0.0, theta, 60)
    arc = np.column_stack([r_c * np.sin(a), r_c - r_c * np.cos(a)])
    d = np.array([math.cos(theta), math.sin(theta)])
    entry = np.column_stack([np.linspace(-20.0, 0.0, 40), np.zeros(40)])[:-1]
    exit_ = arc[-1] + np.outer(np.linspace(0.0, 20.0, 40)[1:], d)
    c = resample(np.vstack([entry, arc, exit_]), 0.25)
    n = normals(c)
    left = resample(c + n * width / 2, spacing)
    right = resample(c - n * width / 2, spacing)
    cones = np.vstack([left, right])
    colors = np.concatenate([np.full(len(left), BLUE), np.full(len(right), YELLOW)])
    return c, cones, colors


def turned(xy: np.ndarray) -> float:
    """Heading change along a path [rad]."""
    h = np.unwrap(np.arctan2(np.diff(xy[:, 1]), np.diff(xy[:, 0])))
    return float(h[-1] - h[0])


def test_hairpin_tighter_than_the_car_is_driven_on_a_line_inside_the_lane():
    """A 120 degree bend of 2.5 m centre radius (0.4 1/m, FSG's smallest 9 m outer diameter): the centre is
    sharper than the car steers (0.28 1/m), the line through the lane is not."""
    _, cones, colors = bend(2.1, 2.5, 4.0)
    res = plan_path(cones, colors, np.array([-10.0, 0.0]), 0.0)
    assert res.valid, res.reason
    s = arc_length(res.xy)
    assert res.length_m > 30.0
    assert turned(res.xy) > 1.5
    assert float(np.max(np.abs(res.curvature[s > 1.0]))) < 0.9 * CAR_MAX_CURVATURE
    # half the car, a cone and a margin from every cone
    assert float(np.min(point_distances(cones, res.xy))) > 1.0


def test_without_the_line_the_path_ends_before_the_hairpin():
    """The same bend with the line switched off: the centre path is cut where it gets too sharp."""
    _, cones, colors = bend(2.1, 2.5, 4.0)
    p = PlanningParams()
    p.local_line.trigger_curvature_1pm = 2.0
    res = plan_path(cones, colors, np.array([-10.0, 0.0]), 0.0, p)
    assert res.length_m < 15.0 and abs(turned(res.xy)) < 0.5


def test_gentle_track_keeps_the_centre_path():
    """A 10 m radius bend is within the car's reach: no line (turns are not cut unless asked), the path is the
    one without it."""
    _, cones, colors = bend(1.5, 10.0, 3.5, spacing=4.0)
    res = plan_path(cones, colors, np.array([-10.0, 0.0]), 0.0)
    p = PlanningParams()
    p.local_line.trigger_curvature_1pm = 2.0
    centre = plan_path(cones, colors, np.array([-10.0, 0.0]), 0.0, p)
    assert res.valid and res.length_m > 30.0
    assert res.xy.shape == centre.xy.shape and np.array_equal(res.xy, centre.xy)


def test_cut_turns_lower_the_curvature_and_keep_the_race_clearance():
    """A 90 degree bend of 10 m centre radius in a 6 m lane: with ``cut_turns`` the path uses the lane's width
    (outside, apex, outside), so its sharpest curvature falls below the centre's 0.1 1/m (towards
    ``race_curvature_1pm``, 0.08), and it keeps ``race_clearance_m`` to every cone; it still starts at the car."""
    _, cones, colors = bend(math.pi / 2, 10.0, 6.0, spacing=3.0)
    car = np.array([-15.0, 0.0])
    p = PlanningParams()
    centre = plan_path(cones, colors, car, 0.0, p)
    cut = plan_path(cones, colors, car, 0.0, p, cut_turns=True)
    assert centre.valid and cut.valid, (centre.reason, cut.reason)
    assert cut.length_m > 25.0 and turned(cut.xy) > 1.0
    k_centre = float(np.max(np.abs(centre.curvature)))
    k_cut = float(np.max(np.abs(cut.curvature[arc_length(cut.xy) > 1.0])))
    assert k_centre > 0.09 and k_cut < 0.85 * k_centre
    # the apex: the cut line passes nearer the inside (left, blue) cones than the centre does
    blue = cones[colors == BLUE]
    assert float(np.min(point_distances(blue, cut.xy))) < float(np.min(point_distances(blue, centre.xy))) - 0.3
    assert float(np.min(point_distances(cones, cut.xy))) > p.local_line.race_clearance_m - 0.05
    assert float(np.min(np.hypot(*(cut.xy - car).T))) < 0.3


def test_cut_turns_keep_a_narrow_lane_in_its_middle():
    """A 2.6 m lane (narrower than ``narrow_width_m``) has no room to cut a turn: the path keeps to the middle
    of it as without ``cut_turns`` (within the shift its larger outside clearance gives), no nearer the cones."""
    _, cones, colors = bend(1.2, 12.0, 2.6, spacing=2.5)
    car = np.array([-15.0, 0.0])
    a = plan_path(cones, colors, car, 0.0)
    b = plan_path(cones, colors, car, 0.0, cut_turns=True)
    assert a.valid and b.valid
    assert float(np.max(point_distances(b.xy, a.xy))) < 0.15
    assert float(np.min(point_distances(cones, b.xy))) > float(np.min(point_distances(cones, a.xy))) - 0.05


def test_narrow_gap_is_passed_nearer_its_middle():
    """A 3 m lane with one cone 0.5 m inside it (a 2.5 m gap): the line keeps more room to that cone than the
    centre path through the crossing midpoints does."""
    x = np.arange(-5.0, 40.0, 3.0)
    left = np.column_stack([x, np.full(len(x), 1.5)])
    right = np.column_stack([x + 1.5, np.full(len(x), -1.5)])
    inside = (right[:, 0] > 14.0) & (right[:, 0] < 16.0)
    right[inside, 1] = -1.0
    cones = np.vstack([left, right])
    colors = np.concatenate([np.full(len(left), BLUE), np.full(len(right), YELLOW)])
    res = plan_path(cones, colors, np.zeros(2), 0.0)
    p = PlanningParams()
    p.local_line.narrow_width_m = 0.0
    centre = plan_path(cones, colors, np.zeros(2), 0.0, p)
    assert res.valid and centre.valid
    room = float(point_distances(right[inside], res.xy)[0])
    assert room > float(point_distances(right[inside], centre.xy)[0]) + 0.05
    assert room > 1.1  # half the car (0.7), the cone (0.114) and a margin


def test_line_continues_the_previous_plan_beside_the_car():
    """Stitching: the line beside the car lies on the previous path (here 0.3 m right of the centre)."""
    c, cones, colors = bend(2.1, 2.5, 4.0)
    ref = resample(c[c[:, 0] < 5.0], 0.5)
    previous = ref[ref[:, 0] > -14.0] - np.array([0.0, 0.3])
    car = np.array([-8.0, -0.25])
    p = PlanningParams()
    out = curvature_limited_path(
        ref[ref[:, 0] > -11.0],
        cones[colors == BLUE],
        cones[colors == YELLOW],
        cones,
        car,
        previous,
        4.0,
        0.5,
        p.local_line,
    )
    assert out is not None
    xy, _ = out
    near = xy[np.abs(xy[:, 0] - car[0]) < 0.6]
    assert len(near) >= 2 and np.allclose(near[:, 1], -0.3, atol=0.08)


def test_stitching_refuses_a_previous_path_far_from_the_car():
    stations = np.column_stack([np.arange(3.0), np.zeros(3)])
    nrm = np.tile([0.0, 1.0], (3, 1))
    previous = np.column_stack([np.arange(-5.0, 5.0), np.full(10, 2.0)])
    assert stitch_offsets(stations, nrm, previous, np.zeros(2), 0.0, 0.5) is None
    near = stitch_offsets(stations, nrm, previous - [0.0, 1.8], np.zeros(2), 0.0, 0.5)
    assert near is not None and np.allclose(near, 0.2)


def test_car_nearer_the_outside_cones_than_the_clearance_is_led_back_without_a_kink():
    """Found on small_track_2 (autocross): the car's line ran 0.85 m from the outside cones of a bend (the
    clearance there is 1.3 m); bounds closing in linearly from the car turned the new line's first metre by
    0.3 rad (0.64 1/m here, more than the car can steer), and pure pursuit, aiming short at the kink, went
    straight on. Bounds that close in along a parabola keep the car's heading: no curvature much beyond the
    bend's, and the clearance is back within a few metres."""
    r_c = 6.0
    c, cones, colors = bend(1.6, r_c, 3.5)
    n, s = normals(c), arc_length(c)
    i_car = int(np.argmin(np.hypot(*(c - [r_c * math.sin(0.3), r_c - r_c * math.cos(0.3)]).T)))
    previous = c - n * 0.9  # 0.9 m right of the centre: on the outside of the left bend
    car = previous[i_car]
    outside = cones[colors == YELLOW]
    assert float(np.min(np.hypot(*(outside - car).T))) < 0.9
    out = curvature_limited_path(
        resample(c[s > s[i_car] - 2.0], 0.5),
        cones[colors == BLUE],
        outside,
        cones,
        car,
        previous[s > s[i_car] - 4.0],
        3.5,
        0.5,
        LocalLineParams(),
    )
    assert out is not None
    xy, kappa = out
    s_line = arc_length(xy)
    s_car = float(s_line[np.argmin(np.hypot(*(xy - car).T))])
    ahead = (s_line >= s_car - 0.5) & (s_line < s_car + 5.0)
    assert float(np.max(np.abs(kappa[ahead]))) < 1.0 / r_c + 0.05
    later = (s_line > s_car + 4.0) & (s_line < s_car + 8.0)
    assert float(np.min(point_distances(xy[later], outside))) > 1.3


def test_fast_car_gets_no_sharp_swerve_right_ahead():
    """At 10 m/s the car can turn no sharper than 6 / 100 = 0.06 1/m before it has braked: the line's first
    metres respect what the speed it can have there allows."""
    c, cones, colors = bend(2.1, 2.5, 4.0)
    car = np.array([-9.0, 0.0])
    ref = resample(c[(c[:, 0] > -11.0) & ((c[:, 0] < 5.0) | (c[:, 1] > 0.5))], 0.5)
    params = LocalLineParams()
    out = curvature_limited_path(
        ref,
        cones[colors == BLUE],
        cones[colors == YELLOW],
        cones,
        car,
        None,
        4.0,
        0.5,
        params,
        speed_mps=10.0,
    )
    assert out is not None
    xy, kappa = out
    s = arc_length(xy)
    s_car = float(s[np.argmin(np.hypot(*(xy - car).T))])
    ahead = (s > s_car) & (s < s_car + 2.0)
    v2 = 100.0 - 2.0 * 6.0 * (s[ahead] - s_car)
    assert np.all(np.abs(kappa[ahead]) <= 6.0 / v2 + 0.03)


@pytest.mark.skipif(
    not (TRACKS / "eufs_sim/Hairpin_02_03_2023.csv").exists(), reason="shared/tracks not found"
)
def test_wide_hairpin_fan_crossings_are_accepted():
    """The eufs Hairpin layout, 7.6 to 8.6 m across its apex, with the car at the turn in: the crossings that
    fan out from the apex cones are longer than max_width_m; those sharing a cone with a narrower crossing
    still count, so the walk goes round the hairpin."""
    from autonomy.sim.track import load_track

    tr = load_track(TRACKS / "eufs_sim/Hairpin_02_03_2023.csv")
    car, yaw = np.array([12.1, -0.3]), -0.5
    cones, colors = tr.cones_xy, tr.colors
    p = PlanningParams().centerline
    blue, yellow = crossing_edges(cones, colors, p.min_width_m, p.max_width_m, p.fan_max_width_m)
    w = np.hypot(*(cones[blue] - cones[yellow]).T)
    assert np.any(w > p.max_width_m) and np.all(w <= p.fan_max_width_m)
    lane = delaunay_centerline(cones, colors, car, yaw, 40.0, p)
    assert lane.ok and turned(lane.centre) < -1.5
    narrow = p.model_copy(update={"fan_max_width_m": p.max_width_m})
    short = delaunay_centerline(cones, colors, car, yaw, 40.0, narrow)
    assert not short.ok or turned(short.centre) > -1.0
    res = plan_path(cones, colors, car, yaw)
    assert res.valid and res.length_m > 15.0


@pytest.mark.parametrize("seed", range(20))
def test_box_qp_matches_a_general_solver(seed: int):
    rng = np.random.default_rng(seed)
    m = 10
    a = rng.normal(size=(m, m))
    H = a @ a.T + 0.1 * np.eye(m)
    g = rng.normal(size=m) * 3.0
    lo, hi = -rng.uniform(0.0, 1.0, m), rng.uniform(0.0, 1.0, m)
    lo[rng.random(m) < 0.3] = 0.0
    hi[2] = lo[2] = 0.0
    x, (at_lo, at_hi) = _box_qp(H, g, lo, hi)
    # from any starting active set (a warm start, here a random one) the same optimum
    x_warm, _ = _box_qp(H, g, lo, hi, start=(rng.random(m) < 0.5, rng.random(m) < 0.5))
    ref = minimize(
        lambda v: 0.5 * v @ H @ v - g @ v,
        np.zeros(m),
        jac=lambda v: H @ v - g,
        bounds=list(zip(lo, hi, strict=True)),
        method="L-BFGS-B",
        options={"ftol": 1e-15, "gtol": 1e-12},
    )
    assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
    assert 0.5 * x @ H @ x - g @ x <= ref.fun + 1e-7
    assert np.all(x_warm >= lo - 1e-12) and np.all(x_warm <= hi + 1e-12)
    assert 0.5 * x_warm @ H @ x_warm - g @ x_warm <= ref.fun + 1e-7
    # the active set returned is the bounds the optimum lies on
    assert np.all(np.abs(x[at_lo] - lo[at_lo]) < 1e-9) and np.all(np.abs(x[at_hi] - hi[at_hi]) < 1e-9)


def test_short_or_bad_paths_give_no_line():
    p = LocalLineParams()
    cones = np.zeros((0, 2))
    assert (
        curvature_limited_path(np.zeros((2, 2)), cones, cones, cones, np.zeros(2), None, 3.5, 0.5, p) is None
    )


def test_cut_turns_keep_the_previous_line_for_race_stitch_m():
    """Found on FSS19 (autocross, seed 3): the cut line moved under the car as the next turn came into view, and
    the car, still turning the old way, hit the cones. With ``cut_turns`` a plan keeps the previous line up to
    ``race_stitch_m`` past the car; without it, ``stitch_m``."""
    _, cones, colors = bend(math.pi / 2, 10.0, 6.0, spacing=3.0)
    car = np.array([-15.0, 0.0])
    p = PlanningParams()
    first = plan_path(cones, colors, car, 0.0, p, cut_turns=True)
    assert first.valid
    # a previous line 0.4 m left of the first one (as the car would have if the lane ahead had looked different)
    previous = first.xy + np.column_stack([np.zeros(len(first.xy)), np.full(len(first.xy), 0.4)])
    ahead = previous[(previous[:, 0] > car[0] + 0.5) & (previous[:, 0] < car[0] + p.local_line.race_stitch_m - 0.5)]
    assert len(ahead) >= 2
    kept = plan_path(cones, colors, car + [0.0, 0.3], 0.0, p, previous=previous, cut_turns=True)
    assert kept.valid
    assert float(np.max(point_distances(ahead, kept.xy))) < 0.05
    centre = plan_path(cones, colors, car + [0.0, 0.3], 0.0, p, previous=previous)
    assert centre.valid
    # past stitch_m the centre path's line is its own again
    later = previous[(previous[:, 0] > car[0] + p.local_line.stitch_m + 1.0) & (previous[:, 0] < car[0] + 3.0)]
    assert len(later) and float(np.max(point_distances(later, centre.xy))) > 0.05


def test_menger_gradient_matches_central_differences():
    """The Gauss-Newton step's analytic curvature derivatives equal the curvature's numerical ones, on random
    triples and on a straight line (where the derivative is the second difference over the spacing squared)."""
    rng = np.random.default_rng(3)
    a, b, c = rng.normal(size=(3, 200, 2)) * 3.0
    n = rng.normal(size=(3, 200, 2))
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    got = _menger_gradient(a, b, c, n[0], n[1], n[2])
    eps = 1e-6
    moved = [(a, 0), (b, 1), (c, 2)]
    for (point, k), g in zip(moved, got, strict=True):
        plus = [a, b, c]
        minus = [a, b, c]
        plus[k] = point + eps * n[k]
        minus[k] = point - eps * n[k]
        fd = (_menger(*plus) - _menger(*minus)) / (2 * eps)
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-6)
    line = np.array([[0.0, 0.0]]), np.array([[1.5, 0.0]]), np.array([[3.0, 0.0]])
    up = np.array([[0.0, 1.0]])
    ja, jb, jc = _menger_gradient(*line, up, up, up)
    np.testing.assert_allclose([ja[0], jb[0], jc[0]], np.array([1.0, -2.0, 1.0]) / 1.5**2)

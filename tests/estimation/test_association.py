"""Data association: gating, assignment with a no-landmark option, joint compatibility, pose correction."""

from __future__ import annotations

import math

import numpy as np

from autonomy.estimation.association import associate, inv2, inv3, pairwise_d2, to_map

RNG = np.random.default_rng(7)
LM = np.array([[x, y] for x in np.arange(0.0, 40.0, 5.0) for y in (-1.75, 1.75)])  # a straight lane
LM_COV = np.tile(np.eye(2) * 0.02**2, (len(LM), 1, 1))


def observe(
    pose: tuple[float, float, float], pts: np.ndarray, noise: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    d = pts - (x, y)
    base = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
    base += RNG.normal(0.0, noise, base.shape)
    return base, np.tile(np.eye(2) * noise**2, (len(base), 1, 1))


def test_small_matrix_helpers() -> None:
    A = RNG.normal(size=(5, 2, 2))
    A = A @ A.transpose(0, 2, 1) + np.eye(2)
    np.testing.assert_allclose(inv2(A), np.linalg.inv(A), rtol=1e-12)
    B = RNG.normal(size=(3, 3))
    np.testing.assert_allclose(inv3(B), np.linalg.inv(B), rtol=1e-9, atol=1e-12)
    p, C, rp = to_map(np.array([[2.0, 0.0]]), np.array([np.diag([0.04, 0.01])]), (1.0, 1.0, math.pi / 2))
    np.testing.assert_allclose(p, [[1.0, 3.0]], atol=1e-12)
    np.testing.assert_allclose(C[0], np.diag([0.01, 0.04]), atol=1e-12)
    np.testing.assert_allclose(rp, [[0.0, 2.0]], atol=1e-12)
    d2 = pairwise_d2(
        np.array([[1.0, 0.0]]),
        np.array([np.eye(2) * 0.5]),
        np.array([[0.0, 0.0]]),
        np.array([np.eye(2) * 0.5]),
    )
    assert d2[0, 0] == 1.0


def test_pairs_and_pose_correction_from_an_offset_guess() -> None:
    true_pose = (10.0, 0.2, 0.05)
    vis = np.nonzero(np.abs(LM[:, 0] - 20.0) < 10.5)[0]
    xy, cov = observe(true_pose, LM[vis])
    guess = (10.25, 0.05, 0.03)
    a = associate(xy, cov, guess, np.diag([0.3, 0.3, 0.03]) ** 2, LM, LM_COV)
    assert len(a) == len(vis)
    np.testing.assert_array_equal(vis[a.det_idx], a.lm_idx)
    corrected = np.array(guess) + a.correction
    err = np.abs(corrected - true_pose)
    assert err[0] < 0.02 and err[1] < 0.02 and err[2] < 0.003, err
    assert a.pose_cov[0, 0] < 0.3**2 and a.new_idx.size == 0


def test_unmapped_cone_is_new_and_not_forced_onto_a_landmark() -> None:
    pose = (5.0, 0.0, 0.0)
    pts = np.vstack([LM[:8], [[12.5, 1.75]]])  # a cone between two mapped ones, 2.5 m from each
    xy, cov = observe(pose, pts)
    a = associate(xy, cov, pose, np.diag([0.15, 0.15, 0.02]) ** 2, LM, LM_COV)
    assert 8 not in a.det_idx.tolist()
    assert a.new_idx.tolist() == [8]
    assert len(a) == 8


def test_joint_compatibility_drops_the_inconsistent_pair() -> None:
    """With a wide pose prior one detection, shifted 0.9 m sideways, gates individually but not jointly."""
    pose = (5.0, 0.0, 0.0)
    pts = LM[:10].copy()
    xy, cov = observe(pose, pts, noise=0.01)
    xy[3, 1] += 0.9
    a = associate(xy, cov, pose, np.diag([1.0, 1.0, 0.05]) ** 2, LM, LM_COV)
    assert a.dropped >= 1
    assert 3 not in a.det_idx.tolist()
    assert len(a) == 9
    err = np.abs(a.correction)
    assert err[0] < 0.02 and err[1] < 0.02 and err[2] < 0.002, err


def test_colour_breaks_a_tie() -> None:
    """Two landmarks equally near a detection: the one of the detection's colour is chosen."""
    lm = np.array([[10.0, 0.3], [10.0, -0.3]])
    lm_cov = np.tile(np.eye(2) * 0.05**2, (2, 1, 1))
    xy = np.array([[10.0, 0.0]])
    cov = np.array([np.eye(2) * 0.05**2])
    pose_cov = np.diag([0.2, 0.2, 0.01]) ** 2
    a = associate(xy, cov, (0.0, 0.0, 0.0), pose_cov, lm, lm_cov, np.array([2]), np.array([1, 2]))
    assert a.lm_idx.tolist() == [1]
    b = associate(xy, cov, (0.0, 0.0, 0.0), pose_cov, lm, lm_cov, np.array([1]), np.array([1, 2]))
    assert b.lm_idx.tolist() == [0]


def test_empty_inputs() -> None:
    pose_cov = np.eye(3) * 0.01
    a = associate(np.zeros((0, 2)), np.zeros((0, 2, 2)), (0.0, 0.0, 0.0), pose_cov, LM, LM_COV)
    assert len(a) == 0 and a.new_idx.size == 0
    xy, cov = observe((0.0, 0.0, 0.0), LM[:4])
    b = associate(xy, cov, (0.0, 0.0, 0.0), pose_cov, np.zeros((0, 2)), np.zeros((0, 2, 2)))
    assert len(b) == 0 and b.new_idx.tolist() == [0, 1, 2, 3]


def test_second_cone_beside_a_paired_one_is_new() -> None:
    # two cones 1.4 m apart (FSE23 has such a pair); only the first is mapped, and the mapping gates are wide
    # enough that the second lies inside the first's new-landmark gate
    lm = np.array([[10.0, 1.75]])
    lm_cov = np.array([np.eye(2) * 0.05**2])
    pose = (0.0, 0.0, 0.0)
    pose_cov = np.diag([0.3**2, 0.3**2, 0.02**2])
    det, det_cov = observe(pose, np.array([[10.0, 1.75], [11.4, 1.75]]), noise=0.0)
    gate_only = associate(det, det_cov, pose, pose_cov, lm, lm_cov)
    assert gate_only.det_idx.tolist() == [0] and gate_only.new_idx.tolist() == []
    a = associate(det, det_cov, pose, pose_cov, lm, lm_cov, taken_min_separation_m=1.0)
    assert a.det_idx.tolist() == [0] and a.new_idx.tolist() == [1]
    # the same cone seen twice (a split detection 0.4 m off) stays one cone
    det2, cov2 = observe(pose, np.array([[10.0, 1.75], [10.4, 1.75]]), noise=0.0)
    b = associate(det2, cov2, pose, pose_cov, lm, lm_cov, taken_min_separation_m=1.0)
    assert b.new_idx.tolist() == []
    # a lone detection 1.4 m from an unpaired landmark is no second cone: the gate alone decides
    c = associate(det[1:], det_cov[1:], pose, pose_cov, lm, lm_cov, taken_min_separation_m=1.0)
    assert c.new_idx.tolist() == []

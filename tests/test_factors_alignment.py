"""Contract tests of the alignment, scene-point and ground-plane factors (factors/alignment.py,
factors/plane.py), the world-scale units of ``custom_factor``: gtsam conventions, manifold
Jacobians, scale invariance, tiny LM problems that recover a known ground truth, bad input."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from factors.alignment import log_depth_factor, scaled_between_factor, sim3_pose_factor
from factors.jacobians import FactorShapeError
from factors.plane import PlaneContactBlock, plane_from_nd, plane_normal_prior, plane_to_nd, signed_height
from tests.factor_contract import check_factor

S_ = gtsam.symbol_shorthand.S
X = gtsam.symbol_shorthand.X
A = gtsam.symbol_shorthand.A
L = gtsam.symbol_shorthand.L
P = gtsam.symbol_shorthand.P


def _rot(rng, angle=None):
    w = rng.normal(size=3)
    if angle is not None:
        w = w / np.linalg.norm(w) * angle
    return gtsam.Rot3.Expmap(w)


def _pose(rng, angle=None):
    return gtsam.Pose3(_rot(rng, angle), rng.normal(size=3))


def _sim3(rng, scale, angle=None):
    return gtsam.Similarity3(_rot(rng, angle), rng.normal(size=3), float(scale))


def _mat(p: gtsam.Pose3) -> np.ndarray:
    return p.matrix()


def _sim_inv_pose(S: gtsam.Similarity3, T: gtsam.Pose3) -> np.ndarray:
    """src_T_c of a world camera T under S: R_m = R_Sᵀ R_c, t_m = S⁻¹(t_c)."""
    R, t, s = S.rotation().matrix(), S.translation(), S.scale()
    out = np.eye(4)
    out[:3, :3] = R.T @ T.rotation().matrix()
    out[:3, 3] = R.T @ (T.translation() / s - t)
    return out


# --------------------------------------------------------------------------- gtsam conventions

def test_similarity3_conventions_match_docstrings():
    rng = np.random.default_rng(0)
    S = _sim3(rng, 2.5)
    p = rng.normal(size=3)
    R, t, s = S.rotation().matrix(), S.translation(), S.scale()
    np.testing.assert_allclose(S.transformFrom(p), s * (R @ p + t), atol=1e-12)
    xi = np.array([0.1, 0.2, -0.3, 0.4, 0.5, 0.6, 0.3])
    v = gtsam.Values()
    v.insert(0, S)
    d = gtsam.VectorValues()
    d.insert(0, xi)
    np.testing.assert_allclose(v.retract(d).atSimilarity3(0).matrix(),
                               S.compose(gtsam.Similarity3.Expmap(xi)).matrix(), atol=1e-12)
    # first-order action used by every Jacobian: ∂S(p)/∂ξ = s R [−[p]×, I, p]
    H1 = np.zeros((3, 7), order="F")
    S.transformFrom(p, H1, np.zeros((3, 3), order="F"))
    px = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
    np.testing.assert_allclose(H1, s * R @ np.hstack([-px, np.eye(3), p[:, None]]), atol=1e-12)


def test_oriented_plane_convention_is_n_dot_x_plus_d():
    # the floor z = −2 with up normal: (n, d) = (e_z, 2); moving the frame origin to z = 1 gives d' = 3
    pl = plane_from_nd([0, 0, 1.0], 2.0)
    moved = pl.transform(gtsam.Pose3(gtsam.Rot3(), np.array([0, 0, 1.0])))
    assert moved.distance() == pytest.approx(3.0)
    assert signed_height(pl, np.array([[0, 0, -2.0], [1, 2, 0.5]])) == pytest.approx([0.0, 2.5])
    n, d = plane_to_nd(plane_from_nd([0, 0, 2.0], -1.0))  # normalised
    np.testing.assert_allclose(n, [0, 0, 1])
    assert d == pytest.approx(-0.5)


# --------------------------------------------------------------------------- sim3 pose factor

@pytest.mark.parametrize("case", ["random", "big_scale", "small_scale", "near_pi", "at_solution"])
def test_sim3_pose_factor_contract(case):
    rng = np.random.default_rng({"random": 1, "big_scale": 2, "small_scale": 3, "near_pi": 4, "at_solution": 5}[case])
    scale = {"big_scale": 40.0, "small_scale": 0.03}.get(case, 1.7)
    angle = np.pi - 1e-3 if case == "near_pi" else None
    S, T = _sim3(rng, scale, angle), _pose(rng, angle)
    meas = _sim_inv_pose(S, T) if case == "at_solution" else _mat(_pose(rng, angle))
    if case == "near_pi":  # residual rotation near π too
        meas = _sim_inv_pose(S, T.compose(gtsam.Pose3(_rot(rng, np.pi - 2e-3), np.zeros(3))))
    v = gtsam.Values()
    v.insert(S_(0), S)
    v.insert(X(0), T)
    f = sim3_pose_factor(S_(0), X(0), meas, 0.01, 0.05)
    check_factor(f, v, rtol=1e-5, atol=1e-6)
    if case == "at_solution":
        assert f.error(v) < 1e-18


def test_sim3_pose_factor_recovers_similarity():
    rng = np.random.default_rng(10)
    S_true = gtsam.Similarity3(_rot(rng), np.array([0.5, -1.0, 2.0]), 3.2)
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    prior = gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)
    for i in range(4):
        T = _pose(rng)
        g.add(gtsam.PriorFactorPose3(X(i), T, prior))
        g.add(sim3_pose_factor(S_(0), X(i), _sim_inv_pose(S_true, T), 0.01, 0.01))
        v.insert(X(i), T)
    v.insert(S_(0), gtsam.Similarity3())
    out = gtsam.LevenbergMarquardtOptimizer(g, v).optimize()
    S = out.atSimilarity3(S_(0))
    assert S.scale() == pytest.approx(3.2, rel=1e-6)
    np.testing.assert_allclose(S.matrix(), S_true.matrix(), atol=1e-6)


# --------------------------------------------------------------------------- scaled between

@pytest.mark.parametrize("case", ["random", "big_scale", "small_scale", "near_pi"])
def test_scaled_between_factor_contract(case):
    rng = np.random.default_rng({"random": 11, "big_scale": 12, "small_scale": 13, "near_pi": 14}[case])
    scale = {"big_scale": 40.0, "small_scale": 0.03}.get(case, 0.6)
    angle = np.pi - 1e-3 if case == "near_pi" else None
    v = gtsam.Values()
    v.insert(S_(0), _sim3(rng, scale))
    T1 = _pose(rng)
    v.insert(X(0), T1)
    v.insert(X(1), T1.compose(_pose(rng, angle)))
    f = scaled_between_factor(S_(0), X(0), X(1), _mat(_pose(rng, angle)), 0.02, 0.03)
    J = check_factor(f, v, rtol=1e-5, atol=1e-6)
    assert np.all(J[0][:, :6] == 0)  # S's rotation and translation do not enter


def test_scaled_between_factor_recovers_scale():
    rng = np.random.default_rng(20)
    s_true = 2.7
    poses = [gtsam.Pose3()]
    for _ in range(6):
        poses.append(poses[-1].compose(gtsam.Pose3(_rot(rng, 0.2), rng.normal(size=3))))
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    # metric anchors at both ends; S's rotation/translation pinned (this factor does not see them)
    for i in (0, len(poses) - 1):
        g.add(gtsam.PriorFactorPose3(X(i), poses[i], gtsam.noiseModel.Isotropic.Sigma(6, 1e-4)))
    g.add(gtsam.PriorFactorSimilarity3(S_(0), gtsam.Similarity3(),
                                       gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3] * 6 + [1e3]))))
    for i in range(len(poses) - 1):
        rel = poses[i].between(poses[i + 1]).matrix()
        rel[:3, 3] /= s_true  # SLAM reports the relative translation in its own (source) units
        g.add(scaled_between_factor(S_(0), X(i), X(i + 1), rel, 0.01, 0.01))
    noise = [gtsam.Pose3(_rot(rng, 0.05), 0.1 * rng.normal(size=3)) for _ in poses]
    for i, p in enumerate(poses):
        v.insert(X(i), p.compose(noise[i]))
    v.insert(S_(0), gtsam.Similarity3())
    out = gtsam.LevenbergMarquardtOptimizer(g, v).optimize()
    assert out.atSimilarity3(S_(0)).scale() == pytest.approx(s_true, rel=1e-4)
    for i, p in enumerate(poses):
        np.testing.assert_allclose(out.atPose3(X(i)).matrix(), p.matrix(), atol=1e-3)


# --------------------------------------------------------------------------- scaled point

def _graph(*factors):
    g = gtsam.NonlinearFactorGraph()
    for f in factors:
        g.add(f)
    return g


def _point_evaluator(keys):
    """World points that are Point3 variables (so the evaluator Jacobian is the identity)."""
    def evaluator(values, jacobians):
        p = np.array([values.atPoint3(k) for k in keys])
        if not jacobians:
            return p, None
        J = np.zeros((len(keys), 3, 3 * len(keys)))
        for m in range(len(keys)):
            J[m, :, 3 * m:3 * m + 3] = np.eye(3)
        return p, J
    return evaluator


@pytest.mark.parametrize("case", ["mixed", "tilted", "near_boundary"])
def test_plane_contact_block_contract(case):
    rng = np.random.default_rng({"mixed": 60, "tilted": 61, "near_boundary": 62}[case])
    n = np.array([0, 0, 1.0]) if case != "tilted" else rng.normal(size=3)
    plane = plane_from_nd(n, 0.3)
    nn, d = plane_to_nd(plane)
    heights = {"mixed": [0.2, -0.1, 0.05, -0.3], "tilted": [0.5, -0.4, 0.1, -0.02],
               "near_boundary": [1e-3, -1e-3, 2e-3, -5e-3]}[case]
    base = rng.normal(size=(4, 3))
    pts = [b - (b @ nn + d) * nn + h * nn for b, h in zip(base, heights)]
    v = gtsam.Values()
    for m, p in enumerate(pts):
        v.insert(P(m), p)
    v.insert(L(9), plane)
    keys = [P(m) for m in range(4)]
    blk = PlaneContactBlock(keys, [3] * 4, _point_evaluator(keys), L(9), [1.0, 0.5, 0.0, 0.8], 0.01, 0.005)
    np.testing.assert_allclose(blk.heights(v), heights, atol=1e-12)
    f = blk.factor()
    check_factor(f, v, rtol=1e-5, atol=1e-6, h=1e-7)
    r = np.asarray(f.whitenedError(v))
    assert r[2] == 0  # weight 0: zero contact row
    np.testing.assert_allclose(r[4:], np.maximum(0, -np.array(heights)) / 0.005, atol=1e-9)


def test_plane_contact_at_the_plane_is_finite_and_one_sided():
    v = gtsam.Values()
    v.insert(P(0), np.array([0.3, 0.2, 0.0]))
    v.insert(L(9), plane_from_nd([0, 0, 1.0], 0.0))
    blk = PlaneContactBlock([P(0)], [3], _point_evaluator([P(0)]), L(9), [1.0], 0.01, 0.005)
    f = blk.factor()
    r = np.asarray(f.whitenedError(v))
    assert np.all(r == 0)
    A_ = f.linearize(v).jacobian()[0]
    assert np.all(np.isfinite(A_))
    np.testing.assert_allclose(A_[0, :3], [0, 0, 100.0])  # contact row: n/σ_c
    assert np.all(A_[1] == 0)  # penetration row inactive at h = 0 (derivative from above)


def test_plane_from_contact_points_and_gravity():
    """Planted feet on the floor z = −0.8 (noisy) plus the up prior recover the plane."""
    rng = np.random.default_rng(70)
    pts = np.column_stack([rng.uniform(-2, 2, size=(30, 2)), -0.8 + 0.002 * rng.normal(size=30)])

    def evaluator(values, jacobians):
        return pts, (np.zeros((30, 3, 0)) if jacobians else None)

    g = _graph(PlaneContactBlock([], [], evaluator, L(0), np.ones(30), 0.01, 0.005).factor(),
               plane_normal_prior(L(0), [0, 0, 1.0], 0.01))
    v = gtsam.Values()
    v.insert(L(0), plane_from_nd([0.3, -0.2, 1.0], 0.0))
    n, d = plane_to_nd(gtsam.LevenbergMarquardtOptimizer(g, v).optimize().atOrientedPlane3(L(0)))
    assert np.degrees(np.arccos(n @ [0, 0, 1])) < 0.1
    assert d == pytest.approx(0.8, abs=2e-3)


# --------------------------------------------------------------------------- normal prior

@pytest.mark.parametrize("n", [[0.3, -0.2, 1.0], [0, 0, 1.0], [0.1, 0.05, 1.0], [0.1 + 1e-8, 0.05, 1.0],
                               [1.0, 0.2, 0.0], [0.2, 0.1, -1.0]])
def test_plane_normal_prior_contract(n):
    up = np.array([0.1, 0.05, 1.0])  # n = up and n within 1e-8 of up take the series branch
    v = gtsam.Values()
    v.insert(L(0), plane_from_nd(n, 0.5))
    f = plane_normal_prior(L(0), up, 0.02)
    check_factor(f, v, rtol=1e-5, atol=1e-6)
    nn = plane_to_nd(v.atOrientedPlane3(L(0)))[0]
    angle = np.arctan2(np.linalg.norm(np.cross(nn, up)), nn @ up)
    assert np.linalg.norm(np.asarray(f.whitenedError(v))) * 0.02 == pytest.approx(angle, rel=1e-7, abs=1e-14)


def test_plane_normal_prior_is_not_zero_for_a_flipped_floor():
    v = gtsam.Values()
    v.insert(L(0), plane_from_nd([0, 0, -1.0], 0.0))
    f = plane_normal_prior(L(0), [0, 0, 1.0], 0.1)
    assert np.linalg.norm(np.asarray(f.whitenedError(v))) == pytest.approx(np.pi / 0.1)
    native = gtsam.OrientedPlane3DirectionPrior(L(0), np.array([0, 0, 1.0, 0]), gtsam.noiseModel.Isotropic.Sigma(2, 0.1))
    assert native.error(v) == 0.0  # why the native prior is not used


# --------------------------------------------------------------------------- bad input

def test_bad_input_raises_named_errors():
    T = np.eye(4)
    with pytest.raises(FactorShapeError, match="src_T_c has shape"):
        sim3_pose_factor(S_(0), X(0), np.eye(3), 0.1, 0.1)
    bad = np.eye(4)
    bad[:3, :3] *= 2.0
    with pytest.raises(FactorShapeError, match="src_T_c is not rigid"):
        sim3_pose_factor(S_(0), X(0), bad, 0.1, 0.1)
    refl = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(FactorShapeError, match="src_T_rel is not rigid"):
        scaled_between_factor(S_(0), X(0), X(1), refl, 0.1, 0.1)
    row = np.eye(4)
    row[3, 0] = 1.0
    with pytest.raises(FactorShapeError, match="last row"):
        scaled_between_factor(S_(0), X(0), X(1), row, 0.1, 0.1)
    with pytest.raises(FactorShapeError, match="sigma_rot"):
        sim3_pose_factor(S_(0), X(0), T, 0.0, 0.1)
    with pytest.raises(FactorShapeError, match="sigma_trans"):
        scaled_between_factor(S_(0), X(0), X(1), T, 0.1, -1.0)
    with pytest.raises(FactorShapeError, match="depth must be"):
        log_depth_factor(X(0), A(0), L(0), float("nan"), 0.1)
    with pytest.raises(FactorShapeError, match="sigma_rel"):
        log_depth_factor(X(0), A(0), L(0), 2.0, 0.0)
    with pytest.raises(FactorShapeError, match="contact_weights"):
        PlaneContactBlock([], [], None, L(0), [1.0, -0.5], 0.01, 0.01)
    with pytest.raises(FactorShapeError, match="sigma_penetration"):
        PlaneContactBlock([], [], None, L(0), [1.0], 0.01, 0.0)
    with pytest.raises(FactorShapeError, match="up must be"):
        plane_normal_prior(L(0), np.zeros(3), 0.1)
    with pytest.raises(FactorShapeError, match="n must be"):
        plane_from_nd([0, 0, 0], 1.0)
    assert issubclass(FactorShapeError, ValueError)


def test_contact_block_rejects_a_wrong_evaluator_shape():
    v = gtsam.Values()
    v.insert(L(0), plane_from_nd([0, 0, 1.0], 0.0))
    blk = PlaneContactBlock([], [], lambda values, j: (np.zeros((2, 3)), np.zeros((2, 3, 1))), L(0),
                            [1.0, 1.0], 0.01, 0.01)
    with pytest.raises(FactorShapeError, match="evaluator Jacobian"):
        blk.evaluate(v, True)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_log_depth_factor_contract_and_scale_invariance(seed):
    rng = np.random.default_rng(seed)
    c = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 0.5, 3)), rng.normal(0, 2, 3))
    p_c = np.array([rng.normal(0, 1), rng.normal(0, 1), rng.uniform(2, 8)])
    l = c.transformFrom(p_c)
    v = gtsam.Values()
    v.insert(1, c)
    v.insert(2, np.array([rng.normal(0, 0.3)]))
    v.insert(3, l)
    f = log_depth_factor(1, 2, 3, p_c[2] * rng.uniform(0.8, 1.2), 0.05)
    check_factor(f, v)
    # scaling the world and the view scale together leaves the residual unchanged
    k = 3.7
    w = gtsam.Values()
    w.insert(1, gtsam.Pose3(c.rotation(), k * np.asarray(c.translation())))
    w.insert(2, v.atVector(2) + np.log(k))
    w.insert(3, k * np.asarray(l))
    assert f.error(w) == pytest.approx(f.error(v), rel=1e-9)
    # zero at the truth
    g = log_depth_factor(1, 2, 3, p_c[2] * np.exp(-v.atVector(2)[0]), 0.05)
    assert g.error(v) < 1e-20
    with pytest.raises(FactorShapeError, match="depth"):
        log_depth_factor(1, 2, 3, -1.0, 0.05)


def _size_fn(y):
    """A smooth positive size u(y) with its gradient (for the units variants)."""
    u = 1.0 / (1.0 + 0.1 * y @ y + 0.2 * y[0])
    return u, -u * u * (0.2 * y + 0.2 * np.eye(len(y))[0])


def test_units_pass_the_contract_and_scale_the_rows():
    from factors.smoothness import pose_second_difference

    rng = np.random.default_rng(5)
    v = gtsam.Values()
    for k in (1, 2, 3):
        v.insert(k, gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 0.3, 3)), rng.normal(0, 1, 3)))
    v.insert(4, rng.normal(0, 0.5, 3))
    units = (4, 3, lambda values: _size_fn(values.atVector(4)))
    f = pose_second_difference(1, 2, 3, 0.01, 0.02, units=units)
    check_factor(f, v)
    raw = pose_second_difference(1, 2, 3, 0.01, 0.02)
    u = _size_fn(v.atVector(4))[0]
    r0, r1 = raw.whitenedError(v), f.whitenedError(v)
    np.testing.assert_allclose(r1[:3], r0[:3])          # rotations are scale-free
    np.testing.assert_allclose(r1[3:], u * r0[3:])
    # a block whose keys already hold the units variable: plane contact of a point y − (0,0,2)
    v.insert(5, plane_from_nd(np.array([0.1, 0.0, 1.0]), 0.3))

    def ev(values, jac):
        p = np.asarray(values.atVector(4))[None] - np.array([[0, 0, 2.0]])
        return p, (np.eye(3)[None] if jac else None)

    block = PlaneContactBlock([4], [3], ev, 5, [0.7], 0.01, 0.005)
    check_factor(block.factor(units), v)
    np.testing.assert_allclose(block.factor(units).whitenedError(v), u * block.factor().whitenedError(v))
    # a Similarity3 scale as the unit: world-scale invariance of a second difference
    from trophies_graph.graph.contact import source_units

    S = gtsam.Similarity3(gtsam.Rot3(), np.zeros(3), 2.0)
    v.insert(9, S)
    g = pose_second_difference(1, 2, 3, 0.01, 0.02, units=source_units(9, 2.0))
    check_factor(g, v)
    k = 1.7
    w = gtsam.Values()
    for key in (1, 2, 3):
        P = v.atPose3(key)
        w.insert(key, gtsam.Pose3(P.rotation(), k * np.asarray(P.translation())))
    w.insert(9, gtsam.Similarity3(gtsam.Rot3(), np.zeros(3), 2.0 * k))
    assert g.error(w) == pytest.approx(g.error(v), rel=1e-9)

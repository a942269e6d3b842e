"""Every factor of the factors/ package against the shared contract (tests/factor_contract.py)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from factors.jacobians import FactorShapeError, assign
from factors.limits import hinge
from factors.reprojection import ReprojectionBlock
from factors.robust import LOSSES, loss_value, robustify
from factors.smoothness import pose_second_difference, vector_difference, vector_second_difference
from tests.factor_contract import check_factor

X = gtsam.symbol_shorthand.X
V = gtsam.symbol_shorthand.V
L = gtsam.symbol_shorthand.L


def _pose(rng, angle=None):
    w = rng.normal(size=3)
    if angle is not None:
        w = w / np.linalg.norm(w) * angle
    return gtsam.Pose3(gtsam.Rot3.Expmap(w), rng.normal(size=3))


@pytest.mark.parametrize("case", ["random", "identical", "near_pi"])
def test_pose_second_difference_contract(case):
    rng = np.random.default_rng(1)
    vals = gtsam.Values()
    if case == "random":
        poses = [_pose(rng) for _ in range(3)]
    elif case == "identical":
        p = _pose(rng)
        poses = [p, p, p]  # zero relative rotation: Log at 0 must stay finite
    else:
        p = _pose(rng)
        step = gtsam.Pose3(gtsam.Rot3.Expmap(np.array([np.pi - 1e-3, 0, 0])), np.zeros(3))
        poses = [p, p.compose(step), p.compose(step).compose(gtsam.Pose3(gtsam.Rot3.Expmap(np.array([0.1, 0.2, 0.0])), np.ones(3)))]
    for i, p in enumerate(poses):
        vals.insert(X(i), p)
    f = pose_second_difference(X(0), X(1), X(2), 0.01, 0.02)
    check_factor(f, vals, rtol=1e-5, atol=1e-6)


def test_pose_second_difference_is_zero_for_constant_velocity():
    rng = np.random.default_rng(2)
    p0 = _pose(rng)
    step = gtsam.Pose3(gtsam.Rot3.Expmap(np.array([0.05, -0.02, 0.1])), np.zeros(3))
    vals = gtsam.Values()
    for i in range(3):
        p = p0.compose(gtsam.Pose3(gtsam.Rot3.Expmap(i * np.array([0.05, -0.02, 0.1])), np.zeros(3)))
        vals.insert(X(i), gtsam.Pose3(p.rotation(), p0.translation() + i * np.array([0.1, 0.2, 0.3])))
    del step
    f = pose_second_difference(X(0), X(1), X(2), 0.01, 0.02)
    assert f.error(vals) < 1e-20


def test_vector_differences_are_native_and_exact():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(3, 5))
    vals = gtsam.Values()
    for i in range(3):
        vals.insert(V(i), x[i])
    sigma = rng.uniform(0.1, 1.0, 5)
    f2 = vector_second_difference(V(0), V(1), V(2), sigma, 5)
    np.testing.assert_allclose(f2.error(vals), 0.5 * np.sum(((x[0] - 2 * x[1] + x[2]) / sigma) ** 2))
    f1 = vector_difference(V(0), V(1), 0.5, 5)
    np.testing.assert_allclose(f1.error(vals), 0.5 * np.sum(((x[1] - x[0]) / 0.5) ** 2))
    with pytest.raises(ValueError, match="positive"):
        vector_difference(V(0), V(1), [1.0, 0.0, 1.0, 1.0, 1.0], 5)


def test_hinge_contract_active_and_inactive():
    vals = gtsam.Values()
    vals.insert(V(0), np.array([-0.3, 0.2, 0.5, -0.1]))
    f = hinge(V(0), 4, index=[0, 1, 3], sign=[1.0, -1.0, -1.0], bound=[0.0, 0.0, 0.0], sigma=0.05)
    r = np.asarray(f.whitenedError(vals))
    np.testing.assert_allclose(r, [0.3 / 0.05, 0.2 / 0.05, 0.0])  # x0 < 0 and x1 > 0 violate
    check_factor(f, vals)
    with pytest.raises(ValueError, match="hinge"):
        hinge(V(0), 4, index=[7], sign=[1.0], bound=[0.0], sigma=1.0)


@pytest.mark.parametrize("loss", LOSSES)
def test_robust_transform_gives_the_loss_and_its_derivative(loss):
    rng = np.random.default_rng(4)
    e = np.vstack([rng.normal(size=(20, 2)) * 4, np.zeros((1, 2)), [[1e-9, 0.0]]])
    r, D = robustify(e, loss, 2.0)
    n = np.linalg.norm(e, axis=1)
    np.testing.assert_allclose(0.5 * np.sum(r * r, axis=1), loss_value(loss, 2.0, n), rtol=1e-10, atol=1e-20)
    np.testing.assert_allclose(0.5 * np.sum(r * r, axis=1)[:20],
                               {"l2": 0.5 * n**2, "huber": np.where(n <= 2, 0.5 * n**2, 2 * n - 2),
                                "cauchy": 2.0 * np.log1p(n**2 / 4),
                                "geman_mcclure": 0.5 * n**2 * 4 / (4 + n**2)}[loss][:20], rtol=1e-10)
    h = 1e-6
    for m in range(len(e)):
        num = np.column_stack([(robustify(e[m:m + 1] + h * np.eye(2)[j], loss, 2.0)[0][0]
                                - robustify(e[m:m + 1] - h * np.eye(2)[j], loss, 2.0)[0][0]) / (2 * h) for j in range(2)])
        np.testing.assert_allclose(D[m], num, rtol=1e-5, atol=1e-7)
    assert np.all(np.isfinite(D))


def _camera_projector(cal, n_cams):
    """Projector of one 3D point L(0) into cameras X(0..n-1) with gtsam's own pinhole Jacobians."""
    def projector(values, frame, jacobians):
        p = values.atPoint3(L(0))
        uv = np.zeros((n_cams, 2))
        Jp = np.zeros((n_cams, 2, 3))
        Jc = [np.zeros((n_cams, 2, 6)) for _ in range(n_cams)]
        for i in range(n_cams):
            cam = gtsam.PinholeCameraCal3_S2(values.atPose3(X(i)), cal)
            H1, H2, H3 = np.zeros((2, 6), order="F"), np.zeros((2, 3), order="F"), np.zeros((2, 5), order="F")
            uv[i] = cam.project(p, H1, H2, H3)
            Jc[i][i], Jp[i] = H1, H2
        return uv, np.ones(n_cams, bool), np.concatenate([Jp, *Jc], axis=2)
    return projector


@pytest.mark.parametrize("loss", LOSSES)
def test_reprojection_block_contract(loss):
    rng = np.random.default_rng(5)
    cal = gtsam.Cal3_S2(800, 800, 0, 320, 240)
    vals = gtsam.Values()
    vals.insert(L(0), np.array([0.1, -0.2, 5.0]))
    for i in range(3):
        vals.insert(X(i), gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 0.05, 3)), rng.normal(0, 0.3, 3)))
    proj = _camera_projector(cal, 3)
    uv, _, _ = proj(vals, 0, False)
    z = uv + rng.normal(0, 3.0, uv.shape)
    z[1] += 40.0  # an outlier
    w = np.array([1.0, 0.7, 0.0])  # the third observation is missing
    block = ReprojectionBlock([L(0), X(0), X(1), X(2)], [3, 6, 6, 6], proj, 0, z, w, 2.0, loss, 3.0)
    f = block.factor()
    A = check_factor(f, vals)
    r = np.asarray(f.whitenedError(vals))
    assert np.all(r[4:6] == 0) and np.all(A[0][4:6] == 0), "a missing observation is a zero row"
    wts = block.weights(vals)
    assert np.isnan(wts[2]) and (loss == "l2" or wts[1] < wts[0])


def test_reprojection_block_rejects_bad_shapes_before_gtsam():
    proj = lambda values, t, jac: (np.zeros((2, 2)), np.ones(2, bool), np.zeros((2, 2, 3)))  # noqa: E731
    with pytest.raises(FactorShapeError, match="weights"):
        ReprojectionBlock([L(0)], [3], proj, 0, np.zeros((2, 2)), np.ones(3), 1.0)
    with pytest.raises(FactorShapeError, match="loss"):
        ReprojectionBlock([L(0)], [3], proj, 0, np.zeros((2, 2)), np.ones(2), 1.0, loss="tukeyy")
    bad = ReprojectionBlock([L(0)], [4], proj, 0, np.zeros((2, 2)), np.ones(2), 1.0).factor()
    vals = gtsam.Values()
    vals.insert(L(0), np.zeros(3))
    with pytest.raises(FactorShapeError, match="expected"):
        bad.linearize(vals)  # a wrong column count raises instead of silently corrupting LM
    # and a right-sized Jacobian still meets the per-key check of factors.jacobians.assign
    H = [None]
    with pytest.raises(FactorShapeError, match="expected"):
        assign(H, [np.zeros((4, 2))], 4, (3,), "t")


def test_assign_checks_every_jacobian():
    H = [None, None]
    with pytest.raises(FactorShapeError, match="2 Jacobians for 1 keys"):
        assign(H, [np.zeros((2, 3)), np.zeros((2, 3))], 2, (3,), "t")
    with pytest.raises(FactorShapeError, match=r"shape \(3,\)"):
        assign(H, [np.zeros(3)], 1, (3,), "t")


def test_displacement_block_contract_and_zero_rows():
    from factors.displacement import DisplacementBlock

    def evaluator(values, jac):
        p0, p1 = values.atPoint3(L(0)), values.atPoint3(L(1))
        d = np.vstack([p1 - p0, 2.0 * (p1 - p0)])
        J = np.zeros((2, 3, 6))
        J[0, :, :3], J[0, :, 3:] = -np.eye(3), np.eye(3)
        J[1] = 2.0 * J[0]
        return d, J

    vals = gtsam.Values()
    vals.insert(L(0), np.array([0.1, 0.2, 0.3]))
    vals.insert(L(1), np.array([0.4, -0.1, 0.0]))
    block = DisplacementBlock([L(0), L(1)], [3, 3], evaluator, [1.0, 0.0], 0.01)
    f = block.factor()
    check_factor(f, vals)
    r = np.asarray(f.whitenedError(vals))
    np.testing.assert_allclose(r[:3], (np.array([0.4, -0.1, 0.0]) - [0.1, 0.2, 0.3]) / 0.01)
    assert np.all(r[3:] == 0.0), "a zero weight is a zero row"
    with pytest.raises(FactorShapeError, match="weights"):
        DisplacementBlock([L(0), L(1)], [3, 3], evaluator, [1.0, -1.0], 0.01)

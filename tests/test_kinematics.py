"""SO(3) utilities and forward kinematics: gtsam reference, manifold Jacobians, bad input."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from tests.conftest import assert_jac_close, num_jac, num_jac_pose
from trophies_graph import geometry
from trophies_graph.body.kinematics import forward_kinematics, prepare_body
from trophies_graph.body.model import upright_rotation
from trophies_graph.errors import InputError

# ------------------------------------------------------------------------------------- SO(3)


def _axis_angles(rng, n):
    """Rotation vectors covering 0, tiny, the Taylor switch, generic and near-π angles."""
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([[0.0, 1e-12, 1e-8, 1e-5, 0.19999, 0.2, 0.20001, 1.0, 2.5,
                              np.pi - 1e-3, np.pi - 1e-7, np.pi],
                             rng.uniform(0, np.pi, n - 12)])
    return axes * angles[:, None]


def test_exp_log_match_gtsam():
    w = _axis_angles(np.random.default_rng(0), 40)
    R = geometry.exp_so3(w)
    for wi, Ri in zip(w, R):
        assert np.abs(Ri - gtsam.Rot3.Expmap(wi).matrix()).max() < 1e-15
    back = geometry.log_so3(R)
    for wi, bi, Ri in zip(w, back, R):
        if np.linalg.norm(wi) < np.pi - 1e-6:
            assert np.abs(bi - wi).max() < 1e-13
        assert np.abs(geometry.exp_so3(bi) - Ri).max() < 1e-14  # same rotation (±axis at exactly π)
    assert np.isfinite(back).all() and np.abs(np.linalg.norm(back, axis=1)).max() <= np.pi + 1e-15
    assert geometry.log_so3(np.eye(3)).tolist() == [0.0, 0.0, 0.0]
    assert geometry.exp_so3(np.zeros((2, 5, 3))).shape == (2, 5, 3, 3)


def test_jacobians_of_exp():
    w = _axis_angles(np.random.default_rng(1), 20)
    for wi in w:
        Jl, Jr = geometry.left_jacobian(wi), geometry.right_jacobian(wi)
        R = geometry.exp_so3(wi)
        # Exp(w + δ) ≈ Exp(J_l δ) Exp(w) = Exp(w) Exp(J_r δ): differentiate the logs
        numl = num_jac(lambda d: geometry.log_so3(geometry.exp_so3(wi + d) @ R.T), np.zeros(3))
        numr = num_jac(lambda d: geometry.log_so3(R.T @ geometry.exp_so3(wi + d)), np.zeros(3))
        assert_jac_close(Jl, numl, what="J_l")
        assert_jac_close(Jr, numr, what="J_r")
        assert np.abs(Jr - Jl.T).max() < 1e-15
        if np.linalg.norm(wi) < np.pi - 1e-4:
            assert np.abs(geometry.left_jacobian_inv(wi) @ Jl - np.eye(3)).max() < 1e-12
            assert np.abs(geometry.right_jacobian_inv(wi) @ Jr - np.eye(3)).max() < 1e-12
    assert np.array_equal(geometry.left_jacobian(np.zeros(3)), np.eye(3))
    assert np.array_equal(geometry.left_jacobian_inv(np.zeros(3)), np.eye(3))


def test_check_poses_accepts_pose3_and_rejects_bad():
    P = gtsam.Pose3(gtsam.Rot3.Expmap([0.1, 0.2, 0.3]), [1.0, 2.0, 3.0])
    assert np.array_equal(geometry.check_poses(P, "p", ()), P.matrix())
    assert geometry.check_poses([P, P], "p", (2,)).shape == (2, 4, 4)
    bad = np.tile(np.eye(4), (3, 1, 1))
    bad[2, 3, 0] = 1.0
    with pytest.raises(InputError, match=r"my poses: last row .*\(at index \(2,\)\)"):
        geometry.check_poses(bad, "my poses", (None,))
    bad = np.eye(4)
    bad[:3, :3] = -np.eye(3)  # det −1
    with pytest.raises(InputError, match="my pose: rotation block"):
        geometry.check_poses(bad, "my pose", ())


# ---------------------------------------------------------------------- forward kinematics


def _reference(model, layout, w_T_root, theta, betas):
    """Keypoints and joints from composed gtsam.Pose3 objects (independent of the kernels)."""
    J, _ = model.rest_joints(betas)
    kmap = model.keypoints(layout)
    off, _ = model.keypoint_offsets(kmap, betas)
    parents = model.parents
    T = len(w_T_root)
    pts, joints = np.zeros((T, kmap.n_keypoints, 3)), np.zeros((T, len(parents), 3))
    for t in range(T):
        G = [gtsam.Pose3(w_T_root[t])]
        for j in range(1, len(parents)):
            p = parents[j]
            local = gtsam.Pose3(gtsam.Rot3.Expmap(theta[t, 3 * (j - 1):3 * j]), J[j] - J[p])
            G.append(G[p].compose(local))
        joints[t] = [g.translation() for g in G]
        for a in range(len(kmap.kp)):
            pts[t, kmap.kp[a]] += kmap.weight[a] * G[kmap.joint[a]].transformFrom(off[a])
    return pts, joints, G


def _roots(rng, T):
    out = np.tile(np.eye(4), (T, 1, 1))
    for t in range(T):
        out[t, :3, :3] = upright_rotation(rng.uniform(-np.pi, np.pi)) @ geometry.exp_so3(rng.normal(0, 0.2, 3))
        out[t, :3, 3] = rng.normal(0, 2, 3) + [0, 0, 0.95]
    return out


@pytest.mark.parametrize("layout", ["joints", "coco23", "mediapipe33", "body25"])
def test_fk_matches_composed_pose3(builtin_body, layout):
    rng = np.random.default_rng(5)
    T = 4
    roots, theta, betas = _roots(rng, T), rng.normal(0, 0.6, (T, 69)), rng.normal(0, 1, 10)
    theta[0] = 0.0
    fk = forward_kinematics(builtin_body, roots, theta, betas, layout=layout)
    ref_pts, ref_joints, G = _reference(builtin_body, layout, roots, theta, betas)
    assert np.abs(fk.points - ref_pts).max() <= 1e-12
    assert np.abs(fk.joints - ref_joints).max() <= 1e-12
    assert np.abs(fk.rotations[-1] - np.array([g.rotation().matrix() for g in G])).max() <= 1e-12
    assert fk.d_root is None and fk.names == builtin_body.keypoints(layout).names


def _fk_points(model, layout, betas):
    return lambda root, th, b=betas: forward_kinematics(model, root[None], th[None], b, layout).points[0]


@pytest.mark.parametrize("regime", ["generic", "zero", "near_pi"])
@pytest.mark.parametrize("layout", ["coco23", "mediapipe33"])
def test_fk_jacobians(builtin_body, regime, layout):
    rng = np.random.default_rng(6)
    root = _roots(rng, 1)[0]
    betas = rng.normal(0, 1, 10)
    if regime == "generic":
        theta = rng.normal(0, 0.5, 69)
    elif regime == "zero":
        theta = np.zeros(69)
    else:
        axes = rng.normal(size=(23, 3))
        theta = (axes / np.linalg.norm(axes, axis=1, keepdims=True) * (np.pi - 1e-3)).ravel()
    fk = forward_kinematics(builtin_body, root[None], theta[None], betas, layout, jacobians=True)
    K = fk.points.shape[1]
    assert fk.d_root.shape == (1, K, 3, 6) and fk.d_theta.shape == (1, K, 3, 69)
    assert fk.d_beta.shape == (1, K, 3, 10)
    for a in (fk.points, fk.d_root, fk.d_theta, fk.d_beta):
        assert np.isfinite(a).all()
    f = _fk_points(builtin_body, layout, betas)
    assert_jac_close(fk.d_root[0], num_jac_pose(lambda T: f(T, theta), root), what="d_root")
    assert_jac_close(fk.d_theta[0], num_jac(lambda th: f(root, th), theta), what="d_theta")
    assert_jac_close(fk.d_beta[0], num_jac(lambda b: f(root, theta, b), betas), what="d_beta")


def test_fk_zero_pose_is_rest_pose(builtin_body):
    betas = np.random.default_rng(7).normal(0, 1, 10)
    fk = forward_kinematics(builtin_body, np.eye(4)[None], np.zeros((1, 69)), betas, jacobians=True)
    J, _ = builtin_body.rest_joints(betas)
    assert np.abs(fk.joints[0] - J).max() < 1e-15
    assert np.array_equal(fk.rotations[0], np.tile(np.eye(3), (24, 1, 1)))
    assert np.isfinite(fk.d_theta).all()


def test_accepts_pose3_roots(builtin_body):
    P = gtsam.Pose3(gtsam.Rot3.Expmap([0.1, -0.2, 0.3]), [0.5, 0.1, 1.0])
    a = forward_kinematics(builtin_body, [P, P], np.zeros((2, 69)), np.zeros(10))
    b = forward_kinematics(builtin_body, np.stack([P.matrix()] * 2), np.zeros((2, 69)), np.zeros(10))
    assert np.array_equal(a.points, b.points)


def test_prepared_body_is_cached(builtin_body):
    b = np.zeros(10)
    k1 = prepare_body(builtin_body, "coco17", b)
    assert prepare_body(builtin_body, "coco17", b.copy()) is k1
    assert prepare_body(builtin_body, "coco17", b + 0.1) is not k1
    assert prepare_body(builtin_body, "coco23", b) is not k1
    fk = k1.forward_kinematics(np.eye(4)[None], np.zeros((1, 69)))
    assert fk.points.shape == (1, 17, 3)


def test_fk_bad_input(builtin_body):
    m, b, root, th = builtin_body, np.zeros(10), np.eye(4)[None], np.zeros((1, 69))
    with pytest.raises(InputError, match="w_T_root.*shape"):
        forward_kinematics(m, np.eye(4), th, b)
    with pytest.raises(InputError, match="theta.*expected shape 1×69, got 1×72"):
        forward_kinematics(m, root, np.zeros((1, 72)), b)
    with pytest.raises(InputError, match="theta.*expected shape 1×69, got 2×69"):
        forward_kinematics(m, root, np.zeros((2, 69)), b)
    bad = th.copy()
    bad[0, 5] = np.nan
    with pytest.raises(InputError, match="theta.*NaN"):
        forward_kinematics(m, root, bad, b)
    bad = root.copy()
    bad[0, 1, 3] = np.nan
    with pytest.raises(InputError, match="w_T_root.*NaN"):
        forward_kinematics(m, bad, th, b)
    bad = root.copy()
    bad[0, :3, :3] *= 1.01
    with pytest.raises(InputError, match="w_T_root.*rotation"):
        forward_kinematics(m, bad, th, b)
    with pytest.raises(InputError, match="betas.*expected shape 10, got 3"):
        forward_kinematics(m, root, th, np.zeros(3))
    with pytest.raises(InputError, match="betas.*NaN"):
        forward_kinematics(m, root, th, np.full(10, np.nan))
    with pytest.raises(InputError, match="unknown keypoint layout 'coco99'.*available:.*coco17"):
        forward_kinematics(m, root, th, b, layout="coco99")
    with pytest.raises(InputError, match="body model"):
        forward_kinematics("builtin", root, th, b)

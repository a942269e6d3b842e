"""The head-mounted camera tie (factors/head_camera.py): manifold Jacobians against numerical
differences, zero residual at the true offset, recovery of an unknown offset, bad input."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from factors.head_camera import HeadCameraFactor, head_chain, mean_offset
from factors.jacobians import FactorShapeError
from tests.factor_contract import check_factor
from trophies_graph.body.kinematics import active_theta, forward_kinematics, prepare_body
from trophies_graph.synth.scene import head_T_camera

X, Q, B, C, E = (gtsam.symbol_shorthand.X, gtsam.symbol_shorthand.Q, gtsam.symbol_shorthand.B,
                 gtsam.symbol_shorthand.C, gtsam.symbol_shorthand.E)


def _setup(body, seed, offset_error=0.0):
    rng = np.random.default_rng(seed)
    model = body
    head = list(model.joint_names).index("head")
    active = active_theta(model, "coco17")
    n_theta = 3 * (len(model.joint_names) - 1)
    theta = np.zeros(n_theta)
    theta[active] = rng.normal(0, 0.3, len(active))
    betas = rng.normal(0, 0.5, model.n_betas)
    root = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
    fk = forward_kinematics(model, root.matrix()[None], theta[None], betas)
    G = np.eye(4)
    G[:3, :3], G[:3, 3] = fk.rotations[0, head], fk.joints[0, head]
    hTc = head_T_camera()
    cam = gtsam.Pose3(G @ hTc)
    v = gtsam.Values()
    v.insert(X(0), root)
    v.insert(Q(0), theta[active])
    v.insert(B(0), betas)
    v.insert(C(0), cam)
    v.insert(E(0), gtsam.Pose3(hTc).retract(offset_error * rng.normal(size=6)))
    f = HeadCameraFactor([X(0), Q(0), B(0), C(0), E(0)], lambda b: prepare_body(model, "joints", b), head,
                         model.parents, active, n_theta, 0.02, 0.01)
    return f, v, model


def test_head_chain_walks_root_to_head(builtin_body):
    head = list(builtin_body.joint_names).index("head")
    chain = head_chain(builtin_body.parents, head)
    assert chain[-1] == head and 0 not in chain
    assert all(builtin_body.parents[b] == a for a, b in zip(chain, chain[1:]))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_head_camera_jacobians_match_numerical(builtin_body, seed):
    f, v, model = _setup(builtin_body, seed, offset_error=0.1)
    fac = f.factor(model.n_betas)
    check_factor(fac, v, rtol=1e-5, atol=1e-6, h=1e-6)


def test_head_camera_residual_zero_at_true_offset_and_units_scale_translation(builtin_body):
    f, v, model = _setup(builtin_body, 3)
    np.testing.assert_allclose(f.factor(model.n_betas).whitenedError(v), 0.0, atol=1e-9)
    v2 = gtsam.Values(v)
    v2.update(E(0), gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, 0.1])).compose(v.atPose3(E(0))))
    r = np.asarray(f.factor(model.n_betas).whitenedError(v2))
    S = gtsam.symbol_shorthand.S(0)
    v2.insert(S, np.array([2.0]))
    ru = np.asarray(f.factor(model.n_betas, units=(S, 1, lambda vals: (vals.atVector(S)[0], np.ones(1)))).whitenedError(v2))
    np.testing.assert_allclose(ru[:3], r[:3], atol=1e-12)  # rotation rows unscaled
    np.testing.assert_allclose(ru[3:], 2.0 * r[3:], atol=1e-12)


def test_head_camera_recovers_an_unknown_offset(builtin_body):
    """Body and camera held by priors, the offset starts 10 cm / several degrees off: LM finds it."""
    f, v, model = _setup(builtin_body, 4, offset_error=0.1)
    truth = v.atPose3(C(0)).compose(gtsam.Pose3())  # camera pose
    g = gtsam.NonlinearFactorGraph()
    g.add(f.factor(model.n_betas))
    tight = gtsam.noiseModel.Isotropic.Sigma
    g.add(gtsam.PriorFactorPose3(X(0), v.atPose3(X(0)), tight(6, 1e-6)))
    g.add(gtsam.PriorFactorVector(Q(0), v.atVector(Q(0)), tight(len(v.atVector(Q(0))), 1e-6)))
    g.add(gtsam.PriorFactorVector(B(0), v.atVector(B(0)), tight(model.n_betas, 1e-6)))
    g.add(gtsam.PriorFactorPose3(C(0), truth, tight(6, 1e-6)))
    out = gtsam.LevenbergMarquardtOptimizer(g, v).optimize()
    np.testing.assert_allclose(out.atPose3(E(0)).matrix(), head_T_camera(), atol=1e-6)


def test_mean_offset_recovers_a_constant_offset_and_rejects_bad_shapes():
    rng = np.random.default_rng(5)
    E0 = head_T_camera()
    G = np.stack([gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3)).matrix() for _ in range(5)])
    np.testing.assert_allclose(mean_offset(G, G @ E0), E0, atol=1e-9)
    with pytest.raises(FactorShapeError, match="mean_offset"):
        mean_offset(G, G[:3])


def test_head_camera_rejects_bad_sigma_and_keys(builtin_body):
    with pytest.raises(FactorShapeError, match="sigma_rot"):
        HeadCameraFactor([1, 2, 3, 4, 5], None, 1, builtin_body.parents, [0], 3, 0.0, 0.01)
    with pytest.raises(FactorShapeError, match="keys"):
        HeadCameraFactor([1, 2, 3], None, 1, builtin_body.parents, [0], 3, 0.02, 0.01)

"""The body model's own error in the estimator: keypoint offsets as shape entries, bounded shapes,
the decision on the initial fit, per-frame displacements, the noise model, and their bad inputs."""

from __future__ import annotations

import warnings

import gtsam
import numpy as np
import pytest

from tests.factor_contract import check_factor
from trophies_graph import keys as K
from trophies_graph import synth
from trophies_graph.bench import model_error as me
from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.estimation import EstimationBody, estimation_body
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.body.layouts import mirror_index
from trophies_graph.config import ProblemConfig
from trophies_graph.errors import InputError
from trophies_graph.estimate import Estimate
from trophies_graph.graph import groups
from trophies_graph.graph.builder import build_problem
from trophies_graph.init import initialize
from trophies_graph.init.bodyfit import fit_body
from trophies_graph.solvers.batch import SolverConfig, solve

FRAMES = 30


class BoundedBody(BuiltinBody):
    """The built-in body with every β confined to [−0.5, 0.5] (outside: InputError, like Anny)."""

    name = "bounded-builtin"

    def shape_bounds(self):
        return np.full(self.n_betas, -0.5), np.full(self.n_betas, 0.5)

    def check_betas(self, betas):
        b = super().check_betas(betas)
        if np.any(np.abs(b) > 0.5):
            raise InputError(f"bounded-builtin betas outside [-0.5, 0.5]: {b}")
        return b


class NoNose(BuiltinBody):
    name = "no-nose"

    def attachments(self):
        table = super().attachments()
        del table["nose"]
        return table


def _random_pose(T, rng):
    roots = np.tile(np.eye(4), (T, 1, 1))
    roots[:, :3, 3] = rng.normal(0.0, 0.5, (T, 3))
    return roots, rng.normal(0.0, 0.3, (T, 69))


def _take(truth_points, sc):
    s = sc.session
    return me.Take("test", s.layout, truth_points, [c.intrinsics for c in s.cameras], sc.truth.w_T_c[0],
                   tuple(s.camera_names), float(s.info["fps"]))


def _session(take, sigma=2.0, seed=0):
    uv_clean, vis = me.project_take(take)
    rng = np.random.default_rng(seed)
    uv, conf, _ = me.render_pixels(rng, uv_clean, vis, sigma, 0.05, 0.0, mirror_index(take.layout),
                                   [(k.width, k.height) for k in take.intrinsics])
    return me.make_session(take, uv, conf)


def _solve(session, model, **problem):
    cfg = ProblemConfig(cameras="frozen", camera_source="calibration", sigma_px=2.0, **problem)
    return solve(session, model, SolverConfig(cfg, progress=False))


#: constant offsets (m, offset-joint frame) of the "detector" in the offset take
OFFSETS = {"nose": (0.0, 0.02, 0.01), "left_shoulder": (0.0, -0.01, -0.025), "right_shoulder": (0.0, -0.01, -0.025),
           "left_hip": (0.02, 0.0, 0.01), "right_hip": (-0.02, 0.0, 0.01), "left_ankle": (0.0, -0.02, -0.01),
           "right_ankle": (0.0, -0.02, -0.01), "left_wrist": (0.0, 0.0, 0.02), "right_wrist": (0.0, 0.0, 0.02)}


@pytest.fixture(scope="module")
def scene():
    return synth.generate("static4", seed=3, frames=FRAMES, outlier_rate=0.0, miss_rate=0.0)


@pytest.fixture(scope="module")
def offset_take(scene):
    """Truth keypoints = the built-in body's plus constant offsets ``OFFSETS`` (known)."""
    body = EstimationBody(BuiltinBody(), "coco23")
    delta = np.zeros((len(body.keypoint_names), 3))
    for n, d in OFFSETS.items():
        delta[body.keypoint_names.index(n)] = d
    p = scene.truth.people[0]
    pts = forward_kinematics(body, p.w_T_root, p.theta, body.from_model(p.betas, delta), layout="coco23").points
    return _take(pts, scene), delta


@pytest.fixture(scope="module")
def offset_solve(offset_take):
    take, _ = offset_take
    s = _session(take)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = _solve(s, BuiltinBody())
    return s, res, caught


# ====================================================================== the estimation body
def test_offsets_are_shape_entries_that_move_keypoints_in_their_offset_joint_frame():
    base = BuiltinBody()
    body = EstimationBody(base, "body25b")
    K = len(body.keypoint_names)
    assert body.n_betas == base.n_betas + 3 * K and body.name == base.name
    neck = body.keypoint_names.index("neck")
    assert body.joint_names[body.offset_joint[neck]] == "spine3"   # the shoulders' midpoint: their ancestor
    knee = body.keypoint_names.index("left_knee")
    assert body.joint_names[body.offset_joint[knee]] == "left_knee"
    rng = np.random.default_rng(1)
    roots, theta = _random_pose(4, rng)
    bm, delta = rng.normal(0, 0.7, base.n_betas), rng.normal(0, 0.03, (K, 3))
    b0, b1 = body.from_model(bm), body.from_model(bm, delta)
    p0 = forward_kinematics(base, roots, theta, bm, layout="body25b").points
    np.testing.assert_allclose(forward_kinematics(body, roots, theta, b0, layout="body25b").points, p0, atol=1e-14)
    fk = forward_kinematics(body, roots, theta, b1, layout="body25b", jacobians=True)
    R = forward_kinematics(base, roots, theta, bm).rotations[:, body.offset_joint]
    np.testing.assert_allclose(fk.points - p0, np.einsum("tkij,kj->tki", R, delta), atol=1e-12)
    np.testing.assert_array_equal(forward_kinematics(body, roots, theta, b1).joints,
                                  forward_kinematics(base, roots, theta, bm).joints)     # joints: the model's
    np.testing.assert_array_equal(body.model_betas(b1), bm)
    np.testing.assert_array_equal(body.offsets(b1), delta)
    num = np.zeros_like(fk.d_beta)
    for i in range(body.n_betas):
        e = np.zeros(body.n_betas)
        e[i] = 1e-6
        num[..., i] = (forward_kinematics(body, roots, theta, b1 + e, layout="body25b").points
                       - forward_kinematics(body, roots, theta, b1 - e, layout="body25b").points) / 2e-6
    np.testing.assert_allclose(fk.d_beta, num, atol=1e-8)
    mean, sigma = body.shape_prior(2.0)
    assert np.all(mean == 0) and np.all(sigma[:10] == 2.0) and np.all(sigma[10:] == body.offset_sigma)


def test_bounded_shapes_never_leave_their_range():
    model = BoundedBody()
    body = EstimationBody(model, "coco23", offsets=False)
    assert body.bounded.all() and body.n_betas == model.n_betas
    u = np.linspace(-40.0, 40.0, body.n_betas)
    b = body.model_betas(u)
    assert np.all(np.abs(b) <= 0.5) and np.all(np.diff(b) >= 0)
    np.testing.assert_allclose(body.model_betas(body.from_model(np.full(10, 0.3))), 0.3, atol=1e-12)
    mean, sigma = body.shape_prior()
    np.testing.assert_allclose(mean, 0.0, atol=1e-12)                 # prior mean β = 0: the range's middle
    np.testing.assert_allclose(sigma, 1.0 / 0.25)                      # σ_β 1 ÷ dβ/du = 1 ÷ 0.25 at the middle
    assert estimation_body(BuiltinBody(), "coco23", offsets=False).__class__ is BuiltinBody
    # a body whose shape is far outside the range: the fit ends inside it (no InputError), at the edge
    rng = np.random.default_rng(4)
    roots, theta = _random_pose(6, rng)
    theta *= 0.5
    truth = forward_kinematics(BuiltinBody(), roots, theta, np.full(10, 1.5), layout="coco23").points
    fit = fit_body(model, truth, "coco23")
    assert np.all(np.abs(fit.betas) <= 0.5) and np.abs(fit.betas).max() > 0.49


def test_a_layout_the_model_cannot_place_is_a_named_error(scene):
    with pytest.raises(InputError, match="cannot place keypoints.*nose"):
        EstimationBody(NoNose(), "coco23")
    with pytest.raises(InputError, match="nose"):
        solve(scene.session, NoNose(), SolverConfig(progress=False))


# ====================================================================== the decision and the offsets
def test_the_model_s_own_people_get_no_model_error_terms(scene):
    take = _take(scene.extras["keypoints_world"][0], scene)
    res = _solve(_session(take), BuiltinBody())
    info = res.estimate.info["body"]
    me_info = info["model_error"]
    assert not me_info["keypoint_offsets"] and not me_info["displacements"] and not me_info["noise_model"]
    assert me_info["people"]["person0"]["asking"] < 0.1 and "auto" in me_info["people"]["person0"]["decided"]
    p = res.estimate.people[0]
    assert p.keypoints is None and p.keypoint_offsets is None and p.betas.shape == (10,)


def test_constant_offsets_are_found_estimated_and_reported(offset_take, offset_solve):
    take, delta = offset_take
    s, res, caught = offset_solve
    info = res.estimate.info["body"]
    plan = info["model_error"]
    assert plan["keypoint_offsets"] and plan["displacements"] and plan["people"]["person0"]["asking"] > 0.3
    p = res.estimate.people[0]
    assert p.model == "builtin" and p.betas.shape == (10,) and p.keypoint_offsets.shape == (23, 3)
    # offsets trade with the shape, the root and the pose (a constant shift of every keypoint is a
    # root translation): what is determined is the keypoints, not each offset
    mask = me.scored_mask(take, s.uv[:, :, 0])
    ours = me.errors_mm(p.keypoints, take, mask)["mean"]
    plain = _solve(s, BuiltinBody(), keypoint_offsets=False, displacements=False)
    body_only = me.errors_mm(forward_kinematics(BuiltinBody(), *(getattr(plain.estimate.people[0], a) for a in
                                                                 ("w_T_root", "theta", "betas")),
                                                layout="coco23").points, take, mask)["mean"]
    assert ours < 0.9 * body_only and ours < 6.0   # worth it where the keypoints ask for them (DLT: ≈ 10 mm)
    assert not [w for w in caught if "keypoint offsets beyond" in str(w.message)]
    assert info["people"]["person0"]["large_offsets"] == []


def test_offsets_beyond_a_plausible_size_warn_naming_the_keypoint(scene):
    body = EstimationBody(BuiltinBody(), "coco23")
    delta = np.zeros((23, 3))
    delta[body.keypoint_names.index("nose")] = (0.0, 0.0, 0.14)   # 14 cm: not a keypoint convention
    delta[body.keypoint_names.index("left_hip")] = (0.03, 0.0, 0.0)
    p = scene.truth.people[0]
    take = _take(forward_kinematics(body, p.w_T_root, p.theta, body.from_model(p.betas, delta),
                                    layout="coco23").points, scene)
    # one keypoint asking is too few for the automatic choice (it is left to the robust loss): given
    with pytest.warns(UserWarning, match=r"keypoint offsets beyond .*nose"):
        res = _solve(_session(take), BuiltinBody(), keypoint_offsets=True, displacements=False)
    assert res.estimate.info["body"]["people"]["person0"]["large_offsets"][0].startswith("nose")


def test_a_keypoint_seen_by_one_camera_is_held_by_its_prior(offset_take):
    take, _ = offset_take
    uv_clean, vis = me.project_take(take)
    names = list(EstimationBody(BuiltinBody(), "coco23").keypoint_names)
    k = names.index("left_ear")
    vis[1:, :, k] = False                                      # the left ear: camera 0 only
    rng = np.random.default_rng(0)
    uv, conf, _ = me.render_pixels(rng, uv_clean, vis, 2.0, 0.05, 0.0, mirror_index(take.layout),
                                   [(c.width, c.height) for c in take.intrinsics])
    res = _solve(me.make_session(take, uv, conf), BuiltinBody())
    info = res.estimate.info["body"]
    assert info["model_error"]["people"]["person0"]["held_by_prior"] == ["left_ear"]
    assert info["people"]["person0"]["held_by_prior"] == ["left_ear"]
    assert np.linalg.norm(res.estimate.people[0].keypoint_offsets[k]) < 0.05


def test_the_estimate_keeps_its_keypoints_and_offsets_on_disk(offset_solve, tmp_path):
    _, res, _ = offset_solve
    path = res.estimate.save(tmp_path / "e.npz")
    back = Estimate.load(path)
    a, b = res.estimate.people[0], back.people[0]
    np.testing.assert_array_equal(a.keypoints, b.keypoints)
    np.testing.assert_array_equal(a.keypoint_offsets, b.keypoint_offsets)
    assert back.info["body"]["model_error"]["keypoint_offsets"] is True


# ====================================================================== displacements and the noise model
def test_displaced_keypoint_blocks_have_exact_jacobians(offset_take):
    take, _ = offset_take
    s = _session(take)
    body = estimation_body(BuiltinBody(), s.layout, offsets=True)
    for cameras in ("frozen", "variable"):
        cfg = ProblemConfig(cameras=cameras, camera_source="calibration", sigma_px=2.0, displacements=True,
                            keypoint_offsets=True)
        init = initialize(s, body, cfg)
        assert init.model_error.displacements
        prob = build_problem(s, init.body, init, cfg)
        values = gtsam.Values(prob.values)
        rng = np.random.default_rng(5)
        values.update(K.displacement(0, 7), values.atVector(K.displacement(0, 7)) + rng.normal(0, 0.01, 69))
        check_factor(prob.blocks[(0, 7)].factor(), values, rtol=1e-4, atol=1e-5)
        T = s.n_frames
        # AR(1) prior: stationary, ρ = exp(−Δt/τ)
        f = groups.displacement_prior(0, 1, 0, 3, 0.012, 0.9)
        v = gtsam.Values()
        v.insert(K.displacement(0, 0), np.array([0.01, 0.0, 0.0]))
        v.insert(K.displacement(0, 1), np.array([0.01, 0.0, 0.0]))
        assert f.error(v) == pytest.approx(0.5 * (0.001 / (0.012 * np.sqrt(1 - 0.81))) ** 2)
        assert T == FRAMES


def test_the_noise_model_adds_the_model_error_at_the_keypoint_s_depth():
    conf = np.array([1.0, 0.5, 0.9])
    f_over_z = np.array([500.0, 250.0, 0.0])
    w = groups.noise_model_weights(conf, f_over_z, 2.0, 0.012)
    sigma2 = 4.0 + (f_over_z * 0.012) ** 2                       # px²: 40, 13, 4
    np.testing.assert_allclose(w, conf * 4.0 / sigma2)


def test_the_model_error_options_are_checked():
    with pytest.raises(InputError, match="offset_fraction"):
        ProblemConfig(offset_fraction=1.5)
    with pytest.raises(InputError, match="offset_sigma"):
        ProblemConfig(offset_sigma=0.0)
    with pytest.raises(InputError, match="keypoint_offsets"):
        ProblemConfig(keypoint_offsets="yes")

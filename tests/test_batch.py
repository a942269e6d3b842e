"""Batch smoothing: a well-posed graph, accuracy against ground truth, the projector cache, bad input."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest

from trophies_graph import keys as K
from trophies_graph import synth
from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.kinematics import active_theta
from trophies_graph.config import ProblemConfig
from trophies_graph.errors import InputError
from trophies_graph.evaluate import evaluate
from trophies_graph.graph.builder import build_problem
from trophies_graph.graph.projector import PersonProjector
from trophies_graph.init import initial_estimate, initialize
from trophies_graph.solvers.batch import SolverConfig, solve


@pytest.fixture(scope="module")
def scene():
    return synth.generate("static4", seed=5, frames=60)


@pytest.fixture(scope="module")
def model():
    return BuiltinBody()


@pytest.fixture(scope="module")
def init(scene, model):
    return initialize(scene.session, model)


def _quiet(**kw):
    return SolverConfig(problem=ProblemConfig(**kw), progress=False)


@pytest.mark.parametrize("cfg", [dict(), dict(cameras="frozen"), dict(per_frame=True), dict(temporal=False)])
def test_graph_is_well_posed(scene, model, init, cfg):
    """Gauss–Newton (unlike LM) fails on an indeterminate system: every variant must pass it,
    and the marginals must exist."""
    prob = build_problem(scene.session, model, init, ProblemConfig(**cfg))
    params = gtsam.GaussNewtonParams()
    params.setMaxIterations(1)
    gtsam.GaussNewtonOptimizer(prob.graph, prob.values, params).optimize()
    marg = gtsam.Marginals(prob.graph, prob.values)
    cov = marg.marginalCovariance(K.root(0, 30))
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_full_beats_init_and_per_frame(scene, model):
    truth = scene.truth
    m_init = evaluate(initial_estimate(scene.session, model), truth)
    full = solve(scene.session, model, _quiet())
    m_full = evaluate(full.estimate, truth)
    pf = solve(scene.session, model, _quiet(per_frame=True))
    m_pf = evaluate(pf.estimate, truth)
    # per frame holds the initialisation's cameras (refined with the people, as the joint solve starts)
    np.testing.assert_allclose(pf.estimate.w_T_c, np.broadcast_to(initialize(scene.session, model, ProblemConfig()).cameras.w_T_c, pf.estimate.w_T_c.shape),
                               atol=1e-12)
    assert m_pf["w_mpjpe_se3_mm"] < 1.5 * m_init["w_mpjpe_se3_mm"]
    assert m_full["w_mpjpe_se3_mm"] < 20.0 and m_full["pa_mpjpe_mm"] < 10.0  # 60 frames: looser than the bench
    assert m_full["w_mpjpe_se3_mm"] < m_init["w_mpjpe_se3_mm"]
    assert m_full["w_mpjpe_se3_mm"] < 0.8 * m_pf["w_mpjpe_se3_mm"]
    assert m_full["accel_mm"] < 0.5 * m_pf["accel_mm"]
    assert m_full["rot_err_deg"] < 0.3 and m_full["rra_5"] == 1.0
    # the robust loss rejects about the outlier fraction of the detections
    assert 0.05 < full.residuals["rejected_fraction"] < 0.2
    assert 1.0 < full.residuals["median_px"] < 3.5
    assert set(full.residuals["per_camera"]) == set(scene.session.camera_names)
    assert full.iterations >= 1 and full.final_error < full.initial_error


def test_reduced_theta_holds_every_entry_that_moves_a_keypoint(scene, model):
    active = active_theta(model, scene.session.layout)
    assert 40 < len(active) < 69  # wrist and hand rotations move no COCO keypoint
    est = solve(scene.session, model, _quiet()).estimate
    inactive = np.setdiff1d(np.arange(69), active)
    assert np.all(est.people[0].theta[:, inactive] == 0.0)


def test_projector_cache_never_serves_stale_values(scene, model, init):
    prob = build_problem(scene.session, model, init, ProblemConfig())
    proj = prob.projectors[0]
    uv0, _, J0 = proj(prob.values, 10, True)
    moved = gtsam.Values(prob.values)
    pose = moved.atPose3(K.root(0, 10))
    moved.update(K.root(0, 10), pose.compose(gtsam.Pose3(gtsam.Rot3.Expmap(np.array([0.0, 0.05, 0.0])), np.zeros(3))))
    uv1, _, J1 = proj(moved, 10, True)
    fresh = PersonProjector(model, scene.session.layout, [c.intrinsics for c in scene.session.cameras],
                            prob.frames, prob.active, lambda t: K.root(0, t), lambda t: K.theta(0, t),
                            lambda t: K.shape(0), lambda t: [K.camera(i) for i in range(4)])
    uv2, _, J2 = fresh(moved, 10, True)
    np.testing.assert_array_equal(uv1, uv2)
    np.testing.assert_array_equal(J1, J2)
    assert np.abs(uv1 - uv0).max() > 1.0
    # a moved camera invalidates every frame
    moved.update(K.camera(2), moved.atPose3(K.camera(2)).compose(gtsam.Pose3(gtsam.Rot3(), np.array([0.05, 0, 0]))))
    uv3, _, _ = proj(moved, 40, False)
    uv4, _, _ = fresh(moved, 40, False)
    np.testing.assert_array_equal(uv3, uv4)


def test_bad_sessions_get_clear_errors_or_documented_skips(scene, model):
    s = scene.session
    # a camera with no detections at all: solved, that camera held by its prior
    uv, conf = s.uv.copy(), s.conf.copy()
    uv[1], conf[1] = np.nan, 0.0
    # a burst of frames with nobody: carried by smoothness and priors
    uv[:, 20:26], conf[:, 20:26] = np.nan, 0.0
    holes = dataclasses.replace(s, uv=uv, conf=conf)
    res = solve(holes, model, _quiet())
    m = evaluate(res.estimate, scene.truth)
    assert m["pa_mpjpe_mm"] < 10.0 and np.all(np.isfinite(res.estimate.people[0].joints))
    assert np.isnan(res.residuals["per_camera"][s.camera_names[1]]["median_px"])
    # the unobserved camera is held by its prior: it stays at its measured (rig) pose
    np.testing.assert_allclose(res.estimate.w_T_c[0, 1], s.cameras[1].pose("rig").w_T_c, atol=1e-6)
    # the empty frames are bridged smoothly: no jump larger than the motion around them
    step = np.linalg.norm(np.diff(res.estimate.people[0].joints[15:32, 0], axis=0), axis=-1)
    assert step.max() < 0.1
    # a pose source the cameras lack is refused with the reason
    ego = synth.generate("ego4", seed=0, frames=10).session
    with pytest.raises(InputError, match="no 'rig' pose"):
        solve(ego, model, _quiet(camera_source="rig"))
    with pytest.raises(InputError, match="no 'nope' pose"):
        solve(s, model, _quiet(camera_source="nope"))
    with pytest.raises(InputError, match="cameras"):
        ProblemConfig(cameras="sometimes")


def test_a_person_seen_by_one_camera_only_is_still_well_posed(model):
    """mono: nobody is seen by two cameras; the per-view bodies start it, priors keep it posed."""
    mono = synth.generate("mono", seed=1, frames=30)
    res = solve(mono.session, model, _quiet())
    m = evaluate(res.estimate, mono.truth)
    assert np.all(np.isfinite(res.estimate.people[0].joints))
    assert m["pa_mpjpe_mm"] < 60.0  # depth along the ray is weakly observed from one view
    gtsam.GaussNewtonOptimizer(res.problem.graph, res.problem.values, gtsam.GaussNewtonParams()).iterate()


def test_stationary_contact_factor_contract_and_effect(scene, model, init):
    """The body-level contact factor passes the factor contract (FK Jacobians of two frames and
    the shape), and with it planted feet slide less than without."""
    from tests.factor_contract import check_factor
    from trophies_graph.body.layouts import foot_keypoints
    from trophies_graph.graph.contact import stationary_contact_blocks

    prob = build_problem(scene.session, model, init, ProblemConfig())
    blocks = stationary_contact_blocks(scene.session, model, 0, prob.frames, prob.active,
                                       lambda t: (K.root(0, t), K.theta(0, t), K.shape(0)), model.n_betas)
    assert len(blocks) > 10 and len(foot_keypoints(scene.session.keypoint_names)) == 8
    check_factor(blocks[len(blocks) // 2].factor(), prob.values, rtol=1e-5, atol=1e-7)
    slide = {}
    for contact in (True, False):
        est = solve(scene.session, model, _quiet(contact=contact)).estimate
        J = est.people[0].joints
        c = scene.truth.people[0].contact
        both = c[1:] & c[:-1]
        slide[contact] = np.linalg.norm(np.diff(J, axis=0), axis=-1)[both].mean()
    assert slide[True] < 0.7 * slide[False]


def test_frozen_cameras_are_the_given_calibration(scene, model):
    """cameras="frozen" keeps the session's calibration exactly (no refinement in the
    initialisation); refining it is a separate option, under the source's stated σ."""
    rig = np.stack([c.pose("rig").w_T_c for c in scene.session.cameras])
    res = solve(scene.session, model, _quiet(cameras="frozen", camera_source="rig"))
    assert np.abs(res.estimate.w_T_c - rig[None]).max() <= 1e-12
    refined = initialize(scene.session, model, ProblemConfig(cameras="frozen", camera_source="rig",
                                                             refine_cameras=True))
    assert refined.cameras.refined and np.abs(refined.cameras.w_T_c - rig).max() > 1e-4
    assert not initialize(scene.session, model, ProblemConfig(camera_source="rig", refine_cameras=False)).cameras.refined


def test_a_person_without_detections_is_named_and_a_take_without_any_is_refused(model):
    """One person never detected: the others are solved and that one is named (warning and
    ``info["refused_people"]``); nobody detected: the take is refused, naming each person."""
    s = synth.generate("static4-2p", seed=0, frames=12).session
    uv, conf = s.uv.copy(), s.conf.copy()                     # (C,T,H,K,2), (C,T,H,K)
    uv[:, :, 1], conf[:, :, 1] = np.nan, 0.0
    one_blank = dataclasses.replace(s, uv=uv, conf=conf)
    with pytest.warns(UserWarning, match=r"not reconstructed: person 'person1': no usable detection"):
        est = solve(one_blank, model, SolverConfig(ProblemConfig(), progress=False)).estimate
    assert [p.person_id for p in est.people] == ["person0"] and set(est.info["refused_people"]) == {"person1"}
    assert np.isfinite(est.people[0].joints).all()
    uv[:], conf[:] = np.nan, 0.0
    with pytest.raises(InputError, match=r"nothing to reconstruct: person 'person0': .*person 'person1'"):
        solve(dataclasses.replace(s, uv=uv, conf=conf), model, SolverConfig(ProblemConfig(), progress=False))

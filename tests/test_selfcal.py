"""init.selfcal: camera poses, floor and metric scale from the people alone (no checkerboard).

Synthetic static4 (100 frames, the rig poses discarded) against its ground truth, and the real
Pose2Sim balancing trial (vendored in tests/data/pose2sim_demo, BSD-3-Clause) against
``Calib_scene.toml`` (whose intrinsics are the only calibration input).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.body.layouts import LIMBS, layout_names
from trophies_graph.config import ProblemConfig
from trophies_graph.errors import InputError
from trophies_graph.init.bodyfit import rest_keypoints
from trophies_graph.init.floor import floor_from_keypoints
from trophies_graph.init.selfcal import (
    SelfCalibration,
    SelfCalibrationWarning,
    calibrated_session,
    compare_to_calibration,
    self_calibrate,
)
from trophies_graph.init.world import model_bone_scale, stature
from trophies_graph.metrics import align_cameras
from trophies_graph.solvers.batch import SolverConfig, solve
from trophies_graph.synth import generate

DEMO = Path(__file__).parent / "data" / "pose2sim_demo"
TRIAL = DEMO / "S00_P00_SingleParticipant" / "S00_P00_T01_BalancingTrial"


def _without_poses(session):
    """The session with every camera's pose records dropped (only intrinsics remain)."""
    cams = tuple(dataclasses.replace(c, poses=()) for c in session.cameras)
    return dataclasses.replace(session, cameras=cams)


def _edit(session, uv, conf, cameras=None):
    """The session with new keypoints (per-view body estimates and contacts dropped)."""
    conf = np.where(np.isnan(uv[..., 0]), 0.0, conf)
    return dataclasses.replace(session, uv=uv, conf=conf, body_init=None, contact=None, masks=(), depth=(),
                               cameras=session.cameras if cameras is None else cameras)


def _rest_limb_lengths(model, layout, betas=None) -> dict:
    names = layout_names(layout)
    p = rest_keypoints(model, layout, np.zeros(model.n_betas) if betas is None else betas)
    return {(a, c): float(np.linalg.norm(p[names.index(a)] - p[names.index(c)]))
            for a, c in LIMBS if a in names and c in names}


def _aligned(cal: SelfCalibration, ref: np.ndarray, with_scale: bool):
    S = align_cameras(cal.w_T_c, ref, with_scale=with_scale)
    R = S.R @ cal.w_T_c[:, :3, :3]
    rot = np.degrees([np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1)) for a, b in zip(R, ref[:, :3, :3])])
    centres = S.s * cal.w_T_c[:, :3, 3] @ S.R.T + S.t
    return S, rot, np.linalg.norm(centres - ref[:, :3, 3], axis=1)


@pytest.fixture(scope="module")
def scene():
    return generate("static4", 0, frames=100)


@pytest.fixture(scope="module")
def synth_cal(scene, builtin_body):
    height = stature(builtin_body, scene.truth.people[0].betas)
    return self_calibrate(_without_poses(scene.session), builtin_body, height_m=height)


# ====================================================================== synthetic recovery
def test_synthetic_cameras_floor_and_metric_scale(scene, synth_cal, builtin_body):
    ref = scene.truth.w_T_c[0]
    figs = compare_to_calibration(synth_cal, ref)
    assert set(figs) == {"selfcal_rot_err_deg", "selfcal_center_err_cm", "selfcal_floor_normal_err_deg"}
    assert figs["selfcal_rot_err_deg"] < 0.5
    assert figs["selfcal_center_err_cm"] < 2.0
    assert figs["selfcal_floor_normal_err_deg"] < 0.5
    _, rot, cen = _aligned(synth_cal, ref, with_scale=True)
    assert rot.max() < 1.0 and cen.max() < 0.03  # every camera, not only on average
    # metric and gravity-aligned without any scale alignment: the truth's floor is z = 0, z up
    S, _, cen_se3 = _aligned(synth_cal, ref, with_scale=False)
    assert cen_se3.max() < 0.04
    assert np.degrees(np.arccos(S.R[2, 2])) < 0.5
    assert np.abs(synth_cal.w_T_c[:, 2, 3] - ref[:, 2, 3]).max() < 0.04  # camera heights above the floor
    iu = np.triu_indices(4, 1)
    d_ours = np.linalg.norm(synth_cal.w_T_c[:, None, :3, 3] - synth_cal.w_T_c[None, :, :3, 3], axis=-1)[iu]
    d_true = np.linalg.norm(ref[:, None, :3, 3] - ref[None, :, :3, 3], axis=-1)[iu]
    assert abs(np.median(d_ours / d_true) - 1.0) < 0.02
    assert synth_cal.scale_source == "height"
    np.testing.assert_allclose(synth_cal.floor, [0.0, 0.0, 1.0, 0.0])
    assert abs(synth_cal.info["stature_m"] - stature(builtin_body, scene.truth.people[0].betas)) < 0.02
    # every pair was measured; the free-point bundle adjustment fits the detections (σ = 2 px)
    assert len(synth_cal.info["pairs"]) + len(synth_cal.info["pairs_dropped"]) == 6
    assert synth_cal.info["bundle_adjustment"][-1]["median_px"] < 3.0
    assert synth_cal.info["warnings"] == []  # the person walks: the planted feet span the floor


def test_synthetic_people_init_matches_truth(scene, synth_cal, builtin_body):
    """The body initialisation comes back in the calibrated world."""
    person = synth_cal.people[0]
    T = scene.session.n_frames
    assert person.w_T_root.shape == (T, 4, 4) and person.theta.shape == (T, 69)
    joints = forward_kinematics(builtin_body, person.w_T_root, person.theta, person.betas).joints
    S = align_cameras(synth_cal.w_T_c, scene.truth.w_T_c[0], with_scale=False)
    err = np.linalg.norm(joints @ S.R.T + S.t - scene.truth.people[0].joints, axis=-1)
    assert err.mean() < 0.03  # m, world MPJPE through the cameras' SE(3) alignment only


def test_body_bundle_adjustment_keeps_the_cameras(scene, synth_cal, builtin_body):
    """The self-calibrated cameras as a session's pose source: a batch solve with the cameras as
    variables under a loose prior (the bodies as the calibration object) keeps the targets."""
    sess = calibrated_session(_without_poses(scene.session), synth_cal.w_T_c, sigma_rot=0.05, sigma_trans=0.1)
    res = solve(sess, builtin_body, SolverConfig(ProblemConfig(camera_source="selfcal", sigma_px=3.0),
                                                 max_iterations=5, progress=False))
    assert res.residuals["median_px"] < 3.0 and res.residuals["rejected_fraction"] < 0.3  # σ = 2 px, 10 % outliers
    moved = [np.degrees(np.arccos(np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1, 1)))
             for a, b in zip(synth_cal.w_T_c, res.estimate.w_T_c[0])]
    assert max(moved) < 0.5
    cal = dataclasses.replace(synth_cal, w_T_c=res.estimate.w_T_c[0])
    figs = compare_to_calibration(cal, scene.truth.w_T_c[0])
    assert figs["selfcal_rot_err_deg"] < 0.5 and figs["selfcal_center_err_cm"] < 2.0
    assert figs["selfcal_floor_normal_err_deg"] < 0.5


def test_bone_prior_gives_the_mean_adult_scale(scene, builtin_body):
    cal = self_calibrate(_without_poses(scene.session), builtin_body)
    assert cal.scale_source == "bone_prior"
    # the world is scaled so that this person's limbs are as long as the mean adult's (β = 0) ...
    layout = scene.session.layout
    true_limbs = _rest_limb_lengths(builtin_body, layout, scene.truth.people[0].betas)
    mean_limbs = _rest_limb_lengths(builtin_body, layout)
    expected = np.median([mean_limbs[k] / true_limbs[k] for k in true_limbs])
    ref = scene.truth.w_T_c[0]
    S, rot, cen = _aligned(cal, ref, with_scale=True)
    assert abs(1.0 / S.s - expected) < 0.02 * expected
    assert abs(expected - 1.0) > 0.05  # this person is not the mean adult: the test can tell
    assert rot.mean() < 0.5 and cen.mean() < 0.02


# ====================================================================== real data
def test_real_balancing_trial_targets():
    """Targets: rotation ≤ 2°, centre ≤ 5 cm after Sim(3), floor normal ≤ 3° vs
    Calib_scene.toml; the person balances on one foot on a beam, so the feet alone do not span
    the floor and the documented warning is raised."""
    from trophies_graph.io import read_calibration, read_pose2sim_trial, to_session

    calib = read_calibration(DEMO / "calibration" / "Calib_scene.toml")
    trial = read_pose2sim_trial(TRIAL, calib)
    session = _without_poses(to_session(trial.detections, trial.calibration, fps=60.0))
    with pytest.warns(SelfCalibrationWarning, match="planted feet span only"):
        cal = self_calibrate(session)
    figs = compare_to_calibration(cal, trial.calibration.w_T_c)
    assert figs["selfcal_rot_err_deg"] <= 2.0
    assert figs["selfcal_center_err_cm"] <= 5.0
    assert figs["selfcal_floor_normal_err_deg"] <= 3.0
    _, rot, cen = _aligned(cal, trial.calibration.w_T_c, with_scale=True)
    assert rot.max() < 2.5 and cen.max() < 0.07
    assert max(cal.info["bundle_adjustment"][-1]["median_px_per_camera"]) < 8.0
    assert len(cal.info["pairs"]) >= 3 and cal.info["warnings"]


# ====================================================================== bad input
def test_fewer_than_two_cameras(scene):
    s = scene.session
    one = _edit(s, s.uv[:1], s.conf[:1], cameras=s.cameras[:1])
    with pytest.raises(InputError, match=r"at least 2 cameras .* has 1 \(\['cam0'\]\)"):
        self_calibrate(one)


def test_camera_sharing_too_few_keypoints_is_named(scene):
    s = scene.session
    uv = np.array(s.uv)
    uv[2, 2:] = np.nan  # cam2 sees the person in two frames only
    with pytest.raises(InputError, match=r"camera 'cam2' shares too few keypoints with every other camera: "
                                         r"at most \d+ distinct correspondences"):
        self_calibrate(_edit(s, uv, s.conf))


def test_person_standing_still_is_refused(scene):
    s = scene.session
    rng = np.random.default_rng(1)
    uv = np.repeat(np.asarray(s.uv)[:, :1], s.n_frames, axis=1) + rng.normal(0.0, 2.0, s.uv.shape)
    conf = np.repeat(np.asarray(s.conf)[:, :1], s.n_frames, axis=1)
    with pytest.raises(InputError, match="standing still gives the same few correspondences"):
        self_calibrate(_edit(s, uv, conf))


def test_cameras_in_separate_groups(scene):
    s = scene.session
    uv = np.array(s.uv)
    uv[:2, 50:] = np.nan  # cam0, cam1 see the first half, cam2, cam3 the second
    uv[2:, :50] = np.nan
    with pytest.raises(InputError, match=r"separate groups .*\['cam0', 'cam1'\]"):
        self_calibrate(_edit(s, uv, s.conf))


def test_bad_arguments(scene, synth_cal):
    s = scene.session
    with pytest.raises(InputError, match=r"height_m: expected the first person's stature in metres \(0.5–2.6\), "
                                         r"got 175"):
        self_calibrate(s, height_m=175.0)
    moving = dataclasses.replace(s, cameras=(dataclasses.replace(s.cameras[0], static=False, poses=()),)
                                 + s.cameras[1:])
    with pytest.raises(InputError, match=r"static cameras only; cameras \['cam0'\] are moving"):
        self_calibrate(moving)
    with pytest.raises(InputError, match="session: expected a trophies_graph Session"):
        self_calibrate({"uv": None})
    with pytest.raises(InputError, match=r"w_T_c_ref \(4×4×4\): expected shape 4×4×4, got 3×4×4"):
        compare_to_calibration(synth_cal, scene.truth.w_T_c[0, :3])
    with pytest.raises(InputError, match="min_confidence: expected a detector confidence"):
        self_calibrate(s, min_confidence=1.5)
    with pytest.raises(InputError, match="threshold_px: expected a threshold in pixels"):
        self_calibrate(s, threshold_px="wide")


def test_floor_needs_a_planted_foot():
    rng = np.random.default_rng(0)
    jumping = rng.normal(0.0, 1.0, (40, 1, 23, 3))  # nothing stays in place
    with pytest.raises(InputError, match="no planted foot found"):
        floor_from_keypoints(jumping, "coco23")
    with pytest.raises(InputError, match=r"points \(T×H×K×3\): expected shape N×N×N×3"):
        floor_from_keypoints(jumping[0], "coco23")


def test_calibrated_session_and_bone_scale_helpers(scene, synth_cal, builtin_body):
    s = calibrated_session(scene.session, synth_cal.w_T_c, sigma_rot=0.02, sigma_trans=0.05)
    assert all(c.pose_sources == ("selfcal",) for c in s.cameras)
    np.testing.assert_allclose(s.cameras[1].pose("selfcal").w_T_c, synth_cal.w_T_c[1])
    assert s.cameras[1].pose("selfcal").sigma_trans == 0.05
    # the scale-1 truth: limbs of the mean adult give factor 1, twice as long give ½
    kp = forward_kinematics(builtin_body, np.eye(4)[None], np.zeros((1, 69)), np.zeros(builtin_body.n_betas),
                            layout="coco23").points[:, None]
    assert model_bone_scale(kp, "coco23", builtin_body, min_frames=1) == pytest.approx(1.0, rel=1e-9)
    assert model_bone_scale(2.0 * kp, "coco23", builtin_body, min_frames=1) == pytest.approx(0.5, rel=1e-9)
    with pytest.raises(InputError, match="bone prior: no limb"):
        model_bone_scale(np.full((5, 1, 23, 3), np.nan), "coco23", builtin_body)

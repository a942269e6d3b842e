"""Person association (trophies_graph.init.association) on real and synthetic detections.

Real: the vendored Pose2Sim balancing trial (tests/data/pose2sim_demo, BSD-3-Clause), where cam01
sees a bystander and splits the person into two detections in one frame. Synthetic: static4 /
static4-2p scenes with injected bystanders and false positives of higher confidence.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trophies_graph import synth
from trophies_graph.camera import project, undistort_pixels
from trophies_graph.errors import InputError
from trophies_graph.init.association import associate, associated_session, reprojection_errors, triangulate_views
from trophies_graph.io import read_pose2sim_trial, to_session

DEMO = Path(__file__).parent / "data" / "pose2sim_demo"
TRIAL = DEMO / "S00_P00_SingleParticipant" / "S00_P00_T01_BalancingTrial"


@pytest.fixture(scope="module")
def trial():
    return read_pose2sim_trial(TRIAL, DEMO / "calibration" / "Calib_scene.toml")


@pytest.fixture(scope="module")
def real_association(trial):
    cal = trial.calibration
    return associate(trial.detections, cal.intrinsics, cal.w_T_c, min_confidence=0.3)


def _points_from_other_views(intr, w_T_c, uv, conf, skip):
    """(K, 3) keypoints triangulated from every camera but ``skip`` (uv (C, K, 2), conf (C, K))."""
    C, K = conf.shape
    d, w = np.zeros((C, K, 3)), np.zeros((C, K))
    for i in range(C):
        m = (conf[i] > 0) & np.isfinite(uv[i, :, 0])
        if i == skip or not m.any():
            continue
        und = undistort_pixels(intr[i], uv[i][m])
        d[i][m] = und.rays @ w_T_c[i, :3, :3].T
        w[i][m] = conf[i][m]
    return triangulate_views(d, w, w_T_c[:, :3, 3])


# ====================================================================== geometry helpers
def test_triangulate_views_recovers_points_and_flags_degenerate():
    rng = np.random.default_rng(0)
    centres = np.array([[4.0, 0, 1.5], [0, 4.0, 1.5], [-4.0, 0, 2.0]])
    X = rng.uniform(-0.5, 0.5, (7, 3)) + [0, 0, 1]
    d = X[None] - centres[:, None]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    w = np.ones((3, 7))
    np.testing.assert_allclose(triangulate_views(d, w, centres), X, atol=1e-9)
    w[1:, 3] = 0.0   # one ray only
    d[1, 5] = d[0, 5]  # two parallel rays for keypoint 5 …
    w[2, 5] = 0.0      # … and nothing else
    P = triangulate_views(d, w, centres)
    assert np.isnan(P[[3, 5]]).all() and np.isfinite(P[[0, 1, 2, 4, 6]]).all()


def test_reprojection_errors_zero_on_own_projection_nan_behind(trial):
    cal = trial.calibration
    k, T = cal.intrinsics[0], cal.w_T_c[0]
    X = T[:3, 3] + np.array([[0.1, 0.2, 3.0], [0.0, 0.0, -2.0]]) @ T[:3, :3].T  # camera frame → world
    uv = project(k, T, X).uv
    e = reprojection_errors(k, T, X, uv)
    assert e[0] < 1e-9 and np.isnan(e[1])  # the second point is behind the camera
    assert np.isnan(reprojection_errors(k, T, [[np.nan] * 3], uv[:1])).all()


# ====================================================================== the real trial
def test_real_trial_association_beats_best_where_they_differ(trial, real_association):
    d, cal, a = trial.detections, trial.calibration, real_association
    best = d.select("best")
    assert a.present[:, 0].all() and (a.index[:, :, 0] >= 0).all()  # the person in every view and frame
    diff = a.differs_from(best)
    # cam01 frame 37: three detections — the person split in two (upper / lower body) and a
    # bystander at the image edge whose summed confidence is the highest.
    assert diff.sum() >= 1 and diff[0, 37]
    for i, t in np.argwhere(diff):
        X = _points_from_other_views(cal.intrinsics, cal.w_T_c, a.uv[:, t, 0], a.conf[:, t, 0], skip=i)
        e_best = np.nanmedian(reprojection_errors(cal.intrinsics[i], cal.w_T_c[i], X, d.uv[i, t, best[i, t]]))
        e_ours = np.nanmedian(reprojection_errors(cal.intrinsics[i], cal.w_T_c[i], X, a.uv[i, t, 0]))
        assert e_ours < 20.0 < 100.0 < e_best, (i, t, e_ours, e_best)
    # the two fragments of frame 37 are merged into one detection
    assert a.merged[0, 37, 0] >= 5
    assert set(np.unique(a.keypoint_index[0, 37, 0])) - {-1} == {0, 1}
    # everywhere else the association keeps the detection "best" keeps
    same = ~diff
    np.testing.assert_array_equal(a.index[:, :, 0][same], best[same])
    s = a.summary()[0]
    assert s["frames_present"] == 100 and s["detections_per_camera"] == [100] * 4


def test_real_trial_bystander_is_a_second_person_seen_by_two_cameras(trial):
    cal = trial.calibration
    a = associate(trial.detections, cal.intrinsics, cal.w_T_c, n_people=None, min_confidence=0.3)
    assert a.n_people >= 2
    s = a.summary()
    assert s[0]["frames_present"] == 100 and s[0]["views_per_frame_median"] == 4
    # the bystander: cam01 and cam02 only, most frames, never one of the person's detections
    assert s[1]["detections_per_camera"][2:] == [0, 0] and s[1]["frames_present"] > 50
    both = (a.index[:, :, 0] >= 0) & (a.index[:, :, 1] >= 0)
    assert not (a.index[:, :, 0] == a.index[:, :, 1])[both].any()


def test_to_session_associate_on_real_trial(trial, real_association):
    d, cal = trial.detections, trial.calibration
    s_best = to_session(d, cal, person="best", min_confidence=0.3)
    s_assoc = associated_session(d, cal, min_confidence=0.3)
    s_pre = to_session(d, cal, person=real_association, min_confidence=0.3)
    assert s_assoc.info["person_policy"] == "associate" and s_assoc.people == ("p0",)
    np.testing.assert_array_equal(s_assoc.uv, s_pre.uv)
    diff = ~np.all(np.isclose(s_best.uv, s_assoc.uv, equal_nan=True), axis=(2, 3, 4))  # (C, T)
    assert np.argwhere(diff).tolist() == [[0, 37]]
    multi = associate(d, cal.intrinsics, cal.w_T_c, n_people=2, min_confidence=0.3)
    s2 = to_session(d, cal, person=multi, min_confidence=0.3)
    assert s2.people == ("p0", "p1") and s2.uv.shape[2] == 2
    with pytest.raises(InputError, match="person_id: 1 ids for 2"):
        to_session(d, cal, person=multi, person_id=("only",))


# ====================================================================== synthetic
def _detections(scene, rng, person=0):
    """(C, T, 1, K, 3) detections of one true person of a synthetic scene (NaN = missed)."""
    s = scene.session
    kp = np.concatenate([s.uv[:, :, person], s.conf[:, :, person][..., None]], axis=-1)
    kp[s.conf[:, :, person] <= 0] = np.nan
    return kp[:, :, None]


def _bystander(scene, cams, shift=(1.6, 0.4, 0.0)):
    """(C, T, K, 3) a fake person — the true one moved by ``shift`` m in the world — seen by
    ``cams`` only, every keypoint at confidence 1."""
    s, X = scene.session, scene.extras["keypoints_world"][0]
    C, T, K = s.n_cameras, s.n_frames, s.n_keypoints
    out = np.full((C, T, K, 3), np.nan)
    for i in cams:
        for t in range(T):
            pr = project(s.cameras[i].intrinsics, scene.truth.w_T_c[t, i], X[t] + shift)
            out[i, t, :, :2] = np.where(pr.valid[:, None], pr.uv, np.nan)
            out[i, t, :, 2] = 1.0
    return out


def _shuffle(kp, rng):
    """Random slot order per camera and frame; returns the permuted array and where slot 0 went."""
    C, T, P = kp.shape[:3]
    perm = np.argsort(rng.random((C, T, P)), axis=-1)
    out = np.take_along_axis(kp, perm[..., None, None], axis=2)
    where = np.argsort(perm, axis=-1)  # where[c, t, p] = slot holding original p
    return out, where


def _rig(scene):
    s = scene.session
    return [c.intrinsics for c in s.cameras], np.stack([c.pose("rig").w_T_c for c in s.cameras])


@pytest.fixture(scope="module")
def static4():
    return synth.generate("static4", seed=3, frames=60)


def test_synthetic_bystander_and_false_positives_with_higher_confidence(static4):
    rng = np.random.default_rng(0)
    true = _detections(static4, rng)[:, :, 0]
    fake = _bystander(static4, cams=(0, 1))
    fp = true.copy()                  # 2D false positives in cams 2, 3: the person shifted ≈ 360 px
    fp[..., 0] -= 200.0
    fp[..., 1] += 300.0
    fp[..., 2] = 1.0
    fake[2:] = fp[2:]
    kp, where = _shuffle(np.stack([true, fake], axis=2), rng)
    intr, w_T_c = _rig(static4)  # the rig calibration: 1–2° and 5–10 cm off
    a = associate(kp, intr, w_T_c)
    has_true = np.isfinite(true[..., 0]).sum(-1) >= 5
    truth_slot = where[:, :, 0]
    hit = a.index[:, :, 0] == truth_slot
    assert hit[has_true].mean() >= 0.99
    best = np.nan_to_num(kp[..., 2]).sum(-1).argmax(-1)
    assert (best == truth_slot)[has_true].mean() < 0.05  # "best" takes the fakes
    # several people: the bystander (cams 0, 1) is found as a second person, the false positives are not
    a2 = associate(kp, intr, w_T_c, n_people=None)
    s = a2.summary()
    assert s[1]["detections_per_camera"][2:] == [0, 0] and s[1]["frames_present"] >= 55
    assert ((a2.index[:2, :, 1] == where[:2, :, 1]) | (a2.index[:2, :, 1] < 0)).all()


def test_synthetic_view_without_the_true_person_is_left_out(static4):
    rng = np.random.default_rng(1)
    true = _detections(static4, rng)[:, :, 0]
    fake = _bystander(static4, cams=(0, 1, 2, 3), shift=(-1.5, 1.0, 0.0))
    fake[:2] = np.nan                 # the bystander in cams 2 and 3 only …
    true[3, 10:30] = np.nan           # … and the person missed by cam 3 in frames 10–29
    kp, where = _shuffle(np.stack([true, fake], axis=2), rng)
    intr, w_T_c = _rig(static4)
    a = associate(kp, intr, w_T_c)
    assert (a.index[3, 10:30, 0] == -1).all()  # the bystander alone there is not taken for the person
    has_true = np.isfinite(true[..., 0]).sum(-1) >= 5
    assert (a.index[:, :, 0] == where[:, :, 0])[has_true].mean() >= 0.99


def test_synthetic_temporal_continuity_keeps_the_track():
    """Frames 20–25: the tracked person A is seen by two cameras only while B, far away, is
    seen by all four. Per frame, B explains more views; over time A is the person tracked."""
    scene = synth.generate("static4-2p", seed=1, frames=60)
    rng = np.random.default_rng(2)
    A = _detections(scene, rng, 0)[:, :, 0]
    B = _detections(scene, rng, 1)[:, :, 0]
    gap = slice(20, 26)
    A[2:, gap] = np.nan
    B[:, :20] = np.nan
    B[:, 26:] = np.nan
    d = np.linalg.norm(np.median(scene.extras["keypoints_world"][0, gap] - scene.extras["keypoints_world"][1, gap],
                                 axis=1), axis=-1)
    assert d.min() > 1.0  # B is far from A
    kp, where = _shuffle(np.stack([A, B], axis=2), rng)
    intr, w_T_c = _rig(scene)
    a = associate(kp, intr, w_T_c)
    np.testing.assert_array_equal(a.index[:2, gap, 0], where[:2, gap, 0])  # A kept in cams 0, 1
    assert (a.index[2:, gap, 0] == -1).all()
    free = associate(kp, intr, w_T_c, sigma_move=1e4)  # motion costs nothing: frame by frame
    assert (free.index[:, gap, 0] == where[:, gap, 1]).all()  # B taken


def test_synthetic_two_people_keep_their_identities():
    scene = synth.generate("static4-2p", seed=0, frames=60)
    rng = np.random.default_rng(3)
    both = np.concatenate([_detections(scene, rng, 0), _detections(scene, rng, 1)], axis=2)
    kp, where = _shuffle(both, rng)
    intr, w_T_c = _rig(scene)
    a = associate(kp, intr, w_T_c, n_people=2)
    seen = np.isfinite(both[..., 0]).sum(-1) >= 5  # (C, T, 2)
    for h in range(2):
        # each associated person is one true person throughout
        match = [(a.index[:, :, h] == where[:, :, p])[seen[:, :, p]].mean() for p in range(2)]
        assert max(match) >= 0.99, match
    assert {int(np.argmax([(a.index[:, :, h] == where[:, :, p]).mean() for p in range(2)])) for h in range(2)} == {0, 1}
    assert np.isfinite(a.points[:, :, :, 0]).mean() > 0.9


# ====================================================================== bad input
def test_bad_input_names_the_input(trial):
    d, cal = trial.detections, trial.calibration
    with pytest.raises(InputError, match="detections keypoints"):
        associate(d.keypoints[..., :2], cal.intrinsics, cal.w_T_c)
    with pytest.raises(InputError, match="intrinsics: expected 4"):
        associate(d, cal.intrinsics[:3], cal.w_T_c)
    with pytest.raises(InputError, match=r"camera poses w_T_c \(4×4×4"):
        associate(d, cal.intrinsics, cal.w_T_c[:3])
    with pytest.raises(InputError, match="at least 2 calibrated cameras"):
        associate(d.keypoints[:1], cal.intrinsics[:1], cal.w_T_c[:1])
    with pytest.raises(InputError, match="n_people"):
        associate(d, cal.intrinsics, cal.w_T_c, n_people=0)
    with pytest.raises(InputError, match="threshold_px"):
        associate(d, cal.intrinsics, cal.w_T_c, threshold_px=-1.0)

"""Body initialisation: robust triangulation, skeleton IK, gap filling (trophies_graph.init).

Figures on synth ``static4`` (seed 0) are printed (``pytest -s``) so a run doubles as a report.
Thresholds sit a margin above the measured values (see each test).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trophies_graph import synth
from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.errors import InputError
from trophies_graph.init import SOURCES, initialize_people
from trophies_graph.init.bodyfit import fit_body, theta_observed
from trophies_graph.init.cameras import metric_cameras
from trophies_graph.init.people import _slerp_fill
from trophies_graph.init.triangulation import refine_static_cameras, triangulate
from trophies_graph.metrics import mpjpe, pa_mpjpe  # both in millimetres

T_FRAMES = 80


@pytest.fixture(scope="module")
def model():
    return BuiltinBody()


@pytest.fixture(scope="module")
def scene():
    return synth.generate("static4", seed=0, frames=T_FRAMES)


@pytest.fixture(scope="module")
def intr(scene):
    return [c.intrinsics for c in scene.session.cameras]


@pytest.fixture(scope="module")
def true_cams(scene):
    return scene.truth.w_T_c[0]


@pytest.fixture(scope="module")
def rig(scene):
    return metric_cameras(scene.session.cameras, "rig")[0]


@pytest.fixture(scope="module")
def init_true(scene, model, true_cams):
    return initialize_people(scene.session, model, true_cams)[0]


def _joints(model, r):
    return forward_kinematics(model, r.w_T_root, r.theta, r.betas, "joints").points


def _frame_mpjpe(model, scene, r, h=0):
    """(T,) per-frame MPJPE (m) of an InitResult against the truth."""
    return np.linalg.norm(_joints(model, r) - scene.truth.people[h].joints, axis=-1).mean(1)


def _with(session, frames_cams=(), body_init_frames=None, drop_body_init=False):
    """A copy of ``session`` with detections removed at (cameras, frames) and per-view bodies
    removed at ``body_init_frames`` (or dropped altogether)."""
    uv, conf = np.array(session.uv), np.array(session.conf)
    for cams, frames in frames_cams:
        uv[np.ix_(cams, frames)] = np.nan
        conf[np.ix_(cams, frames)] = 0.0
    bi = session.body_init
    if drop_body_init:
        bi = None
    elif body_init_frames is not None:
        arrs = {}
        for f in ("c_T_root", "theta", "betas", "rot_sigma", "trans_sigma", "theta_sigma", "betas_sigma"):
            a = np.array(getattr(bi, f))
            a[:, body_init_frames] = np.nan
            arrs[f] = a
        bi = dataclasses.replace(bi, **arrs)
    return dataclasses.replace(session, uv=uv, conf=conf, body_init=bi)


# ============================================================================ triangulation


def test_triangulation_true_cameras_is_at_the_noise_floor(scene, intr, true_cams):
    S = scene.session
    tri = triangulate(S, true_cams, intr, "person0")
    kw = scene.extras["keypoints_world"][0]
    err = np.linalg.norm(tri.points - kw, axis=-1)
    outlier = scene.extras["outlier"][:, :, 0]
    good_obs = S.observed[:, :, 0] & ~outlier
    flagged = (~tri.inliers[outlier]).mean()
    rejected = (~tri.inliers[good_obs]).mean()
    print(f"\ntriangulation, true cameras: median {np.nanmedian(err) * 1e3:.1f} mm, "
          f"p95 {np.nanpercentile(err, 95) * 1e3:.1f} mm, outliers flagged {flagged:.1%}, "
          f"good observations rejected {rejected:.2%}, median reprojection {np.nanmedian(tri.reproj_px):.2f} px")
    # σ = 2 px at 4–6 m with f ≈ 1000 px is ≈ 1 cm per view: measured 9.7 mm median (T=300)
    assert np.nanmedian(err) < 0.012
    assert np.nanpercentile(err, 95) < 0.05
    assert np.isfinite(tri.points[..., 0]).sum() >= 0.97 * (tri.n_views >= 2).sum()
    assert flagged > 0.85  # the rest are swaps/random pixels within ~15 px of the truth
    assert rejected < 0.02
    assert np.nanmedian(tri.reproj_px) < 3.0
    assert tri.points.shape == (T_FRAMES, S.n_keypoints, 3) and tri.inliers.shape == (4, T_FRAMES, S.n_keypoints)
    assert (tri.weights[~np.isfinite(tri.points[..., 0])] == 0).all()


def test_triangulation_rig_cameras_is_bounded_by_the_calibration(scene, intr, rig):
    """Rig cameras are 1–2° / 5–10 cm off: even noise-free pixels triangulate 7–9 cm from the
    truth. The oracle — noise-free pixels at exactly the good observations (outliers and misses
    removed by someone who knows) — sets the bound; with noise and 10 % outliers we must reach
    it, and the per-camera consistency correction must keep good detections (15–35 px systematic
    errors) as inliers."""
    S = scene.session
    kw = scene.extras["keypoints_world"][0]
    outlier = scene.extras["outlier"][:, :, 0]
    good_all = S.observed & ~scene.extras["outlier"]
    oracle = dataclasses.replace(S, uv=np.where(good_all[..., None], scene.extras["uv_clean"], np.nan),
                                 conf=np.where(good_all, S.conf, 0.0))
    bound = np.nanmedian(np.linalg.norm(triangulate(oracle, rig, intr, 0).points - kw, axis=-1))
    tri = triangulate(S, rig, intr, 0)
    err = np.nanmedian(np.linalg.norm(tri.points - kw, axis=-1))
    good_obs = S.observed[:, :, 0] & ~outlier
    plain = triangulate(S, rig, intr, 0, self_calibrate=False)
    print(f"\ntriangulation, rig cameras: median {err * 1e3:.1f} mm (oracle: {bound * 1e3:.1f} mm); "
          f"outliers flagged {(~tri.inliers[outlier]).mean():.1%}; good observations rejected "
          f"{(~tri.inliers[good_obs]).mean():.2%} (without the consistency correction "
          f"{(~plain.inliers[good_obs]).mean():.1%})")
    assert err < bound + 0.005
    assert (~tri.inliers[outlier]).mean() > 0.85
    assert (~tri.inliers[good_obs]).mean() < 0.02
    assert (~plain.inliers[good_obs]).mean() > 0.2  # why the correction exists


def test_static_and_moving_camera_paths_agree(scene, intr, true_cams):
    S = scene.session
    moving = np.broadcast_to(true_cams, (T_FRAMES, 4, 4, 4))
    a = triangulate(S, true_cams, intr, 0).points
    b = triangulate(S, moving, intr, 0).points  # (T,C,4,4) path, no consistency correction
    both = np.isfinite(a[..., 0]) & np.isfinite(b[..., 0])
    assert both.mean() > 0.95
    assert np.median(np.linalg.norm(a[both] - b[both], axis=-1)) < 1e-3


def test_two_view_ties_and_far_points_are_rejected(scene, intr, true_cams):
    """A random pixel that happens to agree with one good view gives a 2-view point metres away;
    the body-spread and temporal checks must remove those."""
    tri = triangulate(scene.session, true_cams, intr, 0)
    err = np.linalg.norm(tri.points - scene.extras["keypoints_world"][0], axis=-1)
    assert np.nanmax(err) < 0.3
    loose = triangulate(scene.session, true_cams, intr, 0, max_spread=np.inf, max_jump=np.inf)
    err_loose = np.linalg.norm(loose.points - scene.extras["keypoints_world"][0], axis=-1)
    assert (err_loose > 0.1).sum() >= (err > 0.1).sum()


# ============================================================================ body fit


def test_fit_body_recovers_pose_and_shape_from_exact_points(scene, model):
    p = scene.truth.people[0]
    kw = scene.extras["keypoints_world"][0]
    fit = fit_body(model, kw, "coco23")
    assert fit.valid.all() and fit.w_T_root.shape == (T_FRAMES, 4, 4) and fit.theta.shape == (T_FRAMES, 69)
    J = forward_kinematics(model, fit.w_T_root, fit.theta, fit.betas, "joints").points
    e = mpjpe(J, p.joints)
    print(f"\nfit_body on exact keypoints: MPJPE {e:.1f} mm, keypoint residual "
          f"{np.nanmedian(fit.residual) * 1e3:.1f} mm, |β − β_true| max {np.abs(fit.betas - p.betas).max():.2f}")
    # spine / neck / collars are unobservable from COCO keypoints; their priors bound the error
    assert e < 5.0
    assert np.nanmedian(fit.residual) < 0.002
    assert np.abs(fit.betas - p.betas).max() < 0.5


def test_fit_body_is_robust_to_missing_points_and_outliers(scene, model):
    """Residual outliers after triangulation are ≈ 2 % (30 % outlier detections: 2.5 % of points
    > 10 cm off). A leaf keypoint (wrist, toe) that is wrong in one frame cannot be told from a
    bent limb, so the bound is loose; the temporal checks of :func:`triangulate` remove most."""
    rng = np.random.default_rng(1)
    p = scene.truth.people[0]
    kw = scene.extras["keypoints_world"][0].copy()
    kw += rng.normal(0.0, 0.008, kw.shape)
    missing = rng.random(kw.shape[:2]) < 0.10
    wild = ~missing & (rng.random(kw.shape[:2]) < 0.02)
    kw[missing] = np.nan
    kw[wild] += rng.normal(0.0, 0.3, (int(wild.sum()), 3))
    fit = fit_body(model, kw, "coco23")
    J = forward_kinematics(model, fit.w_T_root, fit.theta, fit.betas, "joints").points
    e = mpjpe(J, p.joints)
    plain = fit_body(model, kw, "coco23", rounds=1, robust_scale=10.0)  # ≈ least squares
    Jp = forward_kinematics(model, plain.w_T_root, plain.theta, plain.betas, "joints").points
    print(f"\nfit_body, 8 mm noise + 10 % missing + 2 % 30-cm outliers: MPJPE {e:.1f} mm "
          f"(non-robust: {mpjpe(Jp, p.joints):.1f} mm)")
    assert e < 25.0  # measured 20.0 mm; 8 mm noise alone gives ≈ 8 mm
    assert e < 0.7 * mpjpe(Jp, p.joints)


def test_fit_body_skips_frames_without_points_and_checks_input(model, scene):
    kw = scene.extras["keypoints_world"][0][:10].copy()
    kw[3] = np.nan
    kw[4, 5:] = np.nan  # 5 points < min_points
    fit = fit_body(model, kw, "coco23")
    assert list(np.flatnonzero(~fit.valid)) == [3, 4]
    assert np.isnan(fit.w_T_root[3]).all() and np.isnan(fit.theta[4]).all()
    assert np.isfinite(fit.w_T_root[fit.valid]).all()
    with pytest.raises(InputError, match="points"):
        fit_body(model, kw[:, :10], "coco23")
    with pytest.raises(InputError, match="weights"):
        fit_body(model, kw, "coco23", weights=-np.ones(kw.shape[:2]))
    with pytest.raises(InputError, match="sigma_theta"):
        fit_body(model, kw, "coco23", sigma_theta=np.ones(5))
    with pytest.raises(InputError, match="layout"):
        fit_body(model, kw, "no_such_layout")


def test_theta_observed_marks_unseen_legs(model):
    w = np.ones((2, 23))
    w[1, 13:] = 0.0  # knees, ankles and feet missing
    obs = theta_observed(model, "coco23", w)
    left_hip = 3 * (model.joint_names.index("left_hip") - 1)
    left_elbow = 3 * (model.joint_names.index("left_shoulder") - 1)
    assert obs[0, left_hip:left_hip + 3].all() and not obs[1, left_hip:left_hip + 3].any()
    assert obs[1, left_elbow:left_elbow + 3].all()


# ============================================================================ entry point


def test_initialize_people_true_and_rig_cameras(scene, model, init_true, rig):
    p = scene.truth.people[0]
    r_rig = initialize_people(scene.session, model, rig)[0]  # the session's rig cameras
    for name, r in (("true", init_true), ("rig", r_rig)):
        assert r.person_id == "person0"
        assert r.w_T_root.shape == (T_FRAMES, 4, 4) and r.theta.shape == (T_FRAMES, 69)
        assert r.betas.shape == (model.n_betas,) and np.isfinite(r.w_T_root).all() and np.isfinite(r.theta).all()
        assert set(r.source) <= set(SOURCES) and r.present.all()
        J = _joints(model, r)
        print(f"\ninitialize_people, {name} cameras: MPJPE {mpjpe(J, p.joints):.1f} mm, PA-MPJPE "
              f"{pa_mpjpe(J, p.joints):.1f} mm, frames {r.summary['frames']}, "
              f"{r.summary['time_s']['total'] * 1e3:.0f} ms")
    J = _joints(model, init_true)
    assert (init_true.source == "triangulated").all()
    assert mpjpe(J, p.joints) < 15.0  # measured 8.8 mm (T=300)
    Jr = _joints(model, r_rig)
    assert mpjpe(Jr, p.joints) < 130.0  # bounded by the rig (≈ 9 cm, see the triangulation test)
    # the inconsistent rig also distorts the skeleton (measured PA 26 mm at T=300, 40 mm here)
    assert pa_mpjpe(Jr, p.joints) < 50.0
    s = init_true.summary
    assert s["inlier_fraction"] > 0.85 and s["median_reproj_px"] < 3.0 and s["fit_iterations"] > 0


def test_refine_cameras_makes_the_rig_consistent(scene, model, intr, rig, true_cams):
    from trophies_graph.metrics import rotation_angle_deg

    cc, info = refine_static_cameras(scene.session, rig, intr)
    before = rotation_angle_deg(rig[:, :3, :3], true_cams[:, :3, :3])
    after = rotation_angle_deg(cc[:, :3, :3], true_cams[:, :3, :3])
    p = scene.truth.people[0]
    r = initialize_people(scene.session, model, rig, refine_cameras=True)[0]
    J = _joints(model, r)
    print(f"\nrefine_static_cameras: rotation error {np.round(before, 2)} → {np.round(after, 2)} deg, "
          f"median reprojection {info['median_reproj_px_before']:.1f} → {info['median_reproj_px_after']:.1f} px; "
          f"init MPJPE {mpjpe(J, p.joints):.1f} mm, PA-MPJPE {pa_mpjpe(J, p.joints):.1f} mm")
    assert (after < before).all() and after.max() < 1.0
    assert info["median_reproj_px_after"] < 3.0
    assert np.allclose(r.w_T_c, cc)
    assert mpjpe(J, p.joints) < 60.0 and pa_mpjpe(J, p.joints) < 15.0
    with pytest.raises(InputError, match="static"):
        refine_static_cameras(scene.session, np.broadcast_to(rig, (T_FRAMES, 4, 4, 4)), intr)


def test_one_camera_missing_for_a_burst_stays_triangulated(scene, model, true_cams, init_true):
    burst = np.arange(20, 45)
    S = _with(scene.session, [([1], burst)])
    r = initialize_people(S, model, true_cams)[0]
    assert (r.source[burst] == "triangulated").all()
    assert not r.inliers[1][burst].any()
    e = _frame_mpjpe(model, scene, r)[burst].mean()
    assert e < _frame_mpjpe(model, scene, init_true)[burst].mean() + 0.005


def test_single_view_frames_use_refined_body_init(scene, model, true_cams):
    gap = np.arange(30, 46)
    S = _with(scene.session, [([1, 2, 3], gap)])
    r = initialize_people(S, model, true_cams)[0]
    assert (r.source[gap] == "body_init").all() and r.refined[gap].all() and (r.view[gap] == 0).all()
    e = _frame_mpjpe(model, scene, r)[gap].mean()
    # the raw per-view estimate (≈ 10 % depth error) for comparison
    S_raw = _with(S, body_init_frames=None)
    raw = initialize_people(S_raw, model, true_cams, refine_min_keypoints=10_000, max_interp_gap=0)[0]
    e_raw = _frame_mpjpe(model, scene, raw)[gap].mean()
    print(f"\nsingle-view frames: body_init refined {e * 1e3:.0f} mm, raw body_init {e_raw * 1e3:.0f} mm")
    assert e < 0.06 and e < e_raw
    # without per-view bodies the same frames are interpolated and refined against the one view
    r2 = initialize_people(_with(S, drop_body_init=True), model, true_cams)[0]
    assert (r2.source[gap] == "interpolated").all() and r2.refined[gap].all()
    assert _frame_mpjpe(model, scene, r2)[gap].mean() < 0.1


def test_frames_with_no_detections_are_filled(scene, model, true_cams):
    gap = np.arange(40, 50)
    S = _with(scene.session, [([0, 1, 2, 3], gap)])
    r = initialize_people(S, model, true_cams)[0]
    # no 2D to refine a regressor's depth: a short gap is interpolated (documented policy)
    assert (r.source[gap] == "interpolated").all() and not r.refined[gap].any()
    e_interp = _frame_mpjpe(model, scene, r)[gap].mean()
    long = initialize_people(S, model, true_cams, max_interp_gap=5)[0]
    assert (long.source[gap] == "body_init").all() and (long.view[gap] >= 0).all()
    e_bi = _frame_mpjpe(model, scene, long)[gap].mean()
    none_bi = initialize_people(_with(S, body_init_frames=gap), model, true_cams, max_interp_gap=5)[0]
    assert (none_bi.source[gap] == "interpolated").all()
    print(f"\n10 frames without detections: interpolated {e_interp * 1e3:.0f} mm, "
          f"body_init (fused with interpolation) {e_bi * 1e3:.0f} mm")
    assert e_interp < 0.08 and e_bi < 0.15
    # the interpolated root lies between its neighbours
    t = r.w_T_root[:, :3, 3]
    mid = t[gap]
    lo, hi = np.minimum(t[39], t[50]) - 1e-9, np.maximum(t[39], t[50]) + 1e-9
    assert ((mid >= lo) & (mid <= hi)).all()


def test_frames_before_the_first_detection_are_held(scene, model, true_cams):
    head = np.arange(0, 6)
    S = _with(scene.session, [([0, 1, 2, 3], head)], body_init_frames=head)
    r = initialize_people(S, model, true_cams)[0]
    assert (r.source[head] == "none").all() and not r.present[head].any() and r.present[6:].all()
    assert np.allclose(r.w_T_root[head], r.w_T_root[6]) and np.allclose(r.theta[head], r.theta[6])


def test_two_people(model):
    sc = synth.generate("static4-2p", seed=1, frames=40)
    res = initialize_people(sc.session, model, sc.truth.w_T_c[0])
    assert [r.person_id for r in res] == ["person0", "person1"]
    for h, r in enumerate(res):
        J = _joints(model, r)
        assert mpjpe(J, sc.truth.people[h].joints) < 20.0


# ============================================================================ bad input


def test_bad_input(scene, model, true_cams, intr):
    S = scene.session
    with pytest.raises(InputError, match="w_T_c"):
        initialize_people(S, model, true_cams[:3])
    with pytest.raises(InputError, match="w_T_c"):
        triangulate(S, np.zeros((4, 4, 4)), intr, 0)
    with pytest.raises(InputError, match="intrinsics"):
        initialize_people(S, model, true_cams, intr[:2])
    with pytest.raises(InputError, match="session"):
        initialize_people("not a session", model, true_cams)
    with pytest.raises(InputError, match="person"):
        triangulate(S, true_cams, intr, "nobody")
    with pytest.raises(InputError, match="threshold_px"):
        triangulate(S, true_cams, intr, 0, threshold_px=-1)
    with pytest.raises(InputError, match="up to scale"):
        metric_cameras(S.cameras, "dust3r")


def test_person_never_seen_by_two_cameras(scene, model, true_cams):
    S = _with(scene.session, [([1, 2, 3], np.arange(T_FRAMES))])
    # documented fallback: per-view bodies (refined against the one view), β from their median
    r = initialize_people(S, model, true_cams)[0]
    assert (r.source == "body_init").all() and r.refined.all()
    assert np.abs(r.betas - scene.truth.people[0].betas).max() < 0.5
    assert _frame_mpjpe(model, scene, r).mean() < 0.1
    # without them: a clear error naming the person
    with pytest.raises(InputError, match="person0.*never seen by two cameras"):
        initialize_people(_with(S, drop_body_init=True), model, true_cams)


def test_slerp_fill_interpolates_on_the_manifold():
    from trophies_graph.geometry import exp_so3

    T = 5
    roots = np.tile(np.eye(4), (T, 1, 1))
    axis = np.array([0.0, 0.0, 1.0])
    for t in (0, 4):
        roots[t, :3, :3] = exp_so3(axis * 0.4 * t)
        roots[t, :3, 3] = (t, 2.0 * t, 0.0)
    theta = np.zeros((T, 69))
    theta[4] = 1.0
    good = np.array([True, False, False, False, True])
    r, th, kind = _slerp_fill(roots, theta, good)
    assert list(kind) == [0, 1, 1, 1, 0]
    for t in (1, 2, 3):
        assert np.allclose(r[t, :3, :3], exp_so3(axis * 0.4 * t), atol=1e-12)
        assert np.allclose(r[t, :3, 3], (t, 2.0 * t, 0.0)) and np.allclose(th[t], t / 4)
    r, th, kind = _slerp_fill(roots, theta, np.array([False, True, False, False, False]))
    assert list(kind) == [2, 0, 2, 2, 2] and np.allclose(r[0], roots[1]) and np.allclose(r[4], roots[1])

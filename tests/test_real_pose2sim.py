"""The pieces of ``bench real-pose2sim`` on the vendored Pose2Sim balancing trial (few frames).

tests/data/pose2sim_demo is Pose2Sim's demo data (BSD-3-Clause, licence beside it).
"""

from __future__ import annotations

import numpy as np
import pytest

from trophies_graph.bench import real_pose2sim as rp
from trophies_graph.camera import project
from trophies_graph.errors import InputError

FRAMES = 30


@pytest.fixture(scope="module")
def trial():
    return rp.load_trial(FRAMES)


@pytest.fixture(scope="module")
def ours(trial):
    return rp.solve_ours(trial.session, trial.calibration)


# ====================================================================== the same-observations rule
def test_observations_are_thresholded_associated_detections_seen_twice(trial):
    s, uv = trial.session, trial.uv
    assert s.n_frames == FRAMES and s.layout == "body25b" and s.people == ("p0",)
    mask = rp.observation_mask(uv)
    conf = s.conf[:, :, 0]
    assert (conf[mask] > rp.THRESHOLD).all()                      # the shared threshold
    assert (np.isfinite(uv).all(-1).sum(0)[mask.any(0)] >= 2).all()  # two views at least
    # cam01: the tracked person, not the bystander at the left edge (x < 120 px)
    assert (np.nanmedian(uv[0, :, :, 0], axis=1) > 200).all()
    # a hand case: keypoint 0 seen by one camera only is no observation, NaN is none
    hand = np.full((3, 2, 2, 2), np.nan)
    hand[0, 0, 0] = hand[0, 1, 1] = hand[1, 1, 1] = hand[2, 0, 1] = [10.0, 20.0]
    m = rp.observation_mask(hand)
    assert m.tolist() == [[[False, False], [False, True]], [[False, False], [False, True]],
                          [[False, False], [False, False]]]


def test_reprojection_median_hand_case_and_missing_point_raises(trial):
    cal = trial.calibration
    rng = np.random.default_rng(0)
    T, K, C = 4, 3, len(cal.names)
    centre = cal.centres.mean(0)
    P = centre + rng.uniform(-0.3, 0.3, (T, K, 3))
    P[..., 2] = rng.uniform(0.2, 1.6, (T, K))
    uv = np.stack([project(cal.intrinsics[i], cal.w_T_c[i], P.reshape(-1, 3)).uv.reshape(T, K, 2) for i in range(C)])
    shift = np.zeros_like(uv)
    shift[..., 0] = np.arange(C * T * K).reshape(C, T, K) % 5          # errors 0, 1, 2, 3, 4 px
    mask = np.ones((C, T, K), bool)
    med, err = rp.reprojection(P, uv + shift, cal.intrinsics, cal.w_T_c, mask)
    np.testing.assert_allclose(err, shift[..., 0], atol=1e-6)
    assert med == pytest.approx(np.median(shift[..., 0]), abs=1e-6)
    P[1, 2] = np.nan
    with pytest.raises(InputError, match="no 3D keypoint 2 in frame 1"):
        rp.reprojection(P, uv, cal.intrinsics, cal.w_T_c, mask)


def test_accel_definition_hand_case():
    t = np.arange(6, dtype=float)
    lin = np.stack([np.stack([0.1 * t, 0 * t, 1 + 0 * t], -1)] * 2, axis=1)      # (T, 2, 3), constant velocity
    assert rp.accel_mm(lin) == pytest.approx(0.0, abs=1e-9)
    quad = lin.copy()
    quad[:, 0, 2] += 0.5 * 0.004 * t ** 2                                        # 4 mm/frame² on keypoint 0
    quad[:, 1, 0] += 0.5 * 0.002 * t ** 2                                        # 2 mm/frame² on keypoint 1
    assert rp.accel_mm(quad) == pytest.approx(3.0, abs=1e-9)                     # median of {4, 2} × 4 frames
    quad[2, 1] = np.nan                                                           # drops 3 second differences
    assert rp.accel_mm(quad) == pytest.approx(4.0, abs=1e-9)
    with pytest.raises(InputError, match="at least 3 frames"):
        rp.accel_mm(lin[:2])


# ====================================================================== ours and aniposelib, same inputs
def test_ours_on_the_real_trial_with_calibration_given(trial, ours):
    s, cal, uv = trial.session, trial.calibration, trial.uv
    mask = rp.observation_mask(uv)
    med, err = rp.reprojection(ours.points, uv, [c.intrinsics for c in s.cameras], cal.w_T_c, mask)
    np.testing.assert_allclose(ours.w_T_c, cal.w_T_c, atol=1e-12)  # calibration given: untouched
    assert med < 9.0                                                # the target (100 frames): ≤ 8.5 px
    assert rp.accel_mm(ours.points) < 4.0
    neck = s.keypoint_names.index("neck")
    assert ours.delta[neck, 1] > 0.02  # BODY_25B's neck sits above the shoulders' midpoint
    per_kp = np.array([np.median(err[:, :, k][mask[:, :, k]]) for k in range(s.n_keypoints)])
    assert per_kp[neck] < 15.0       # 22 px without keypoint offsets


@pytest.mark.slow  # aniposelib's first triangulate_optim compiles with numba and jax (≈ 5–20 s)
def test_aniposelib_on_the_same_cameras_and_observations(trial, ours):
    pytest.importorskip("aniposelib")
    s, cal, uv = trial.session, trial.calibration, trial.uv
    intr = [c.intrinsics for c in s.cameras]
    cg = rp.anipose_camera_group(cal)
    # the same cameras: aniposelib projects a point where we do
    X = cal.centres.mean(0) + np.array([[0.1, -0.2, 1.0], [-0.3, 0.2, 0.5]])
    for i, cam in enumerate(cg.cameras):
        np.testing.assert_allclose(cam.project(X).reshape(-1, 2), project(intr[i], cal.w_T_c[i], X).uv, atol=1e-6)
    mask = rp.observation_mask(uv)
    p_dlt = rp.anipose_dlt(cg, uv)
    p_opt = rp.anipose_optim(cg, uv)
    assert np.isfinite(p_dlt[mask.any(0)]).all()  # every observation has a DLT point
    e_dlt, _ = rp.reprojection(p_dlt, uv, intr, cal.w_T_c, mask)
    e_opt, _ = rp.reprojection(p_opt, uv, intr, cal.w_T_c, mask)
    e_ours, _ = rp.reprojection(ours.points, uv, intr, cal.w_T_c, mask)
    assert e_opt < e_dlt                            # optim smooths and re-fits
    assert e_ours < e_dlt and e_ours < e_opt + 0.5  # a body with one shape competes with free points
    assert rp.accel_mm(ours.points) < rp.accel_mm(p_opt) < rp.accel_mm(p_dlt)


def test_format_table_marks_targets():
    r = {"frames": 100, "cameras": 4, "layout": "body25b", "fps": 60.0, "confidence_threshold": 0.3,
         "n_observations": 9000, "ours_reproj_median_px": 8.2, "ours_accel_mm": 4.5, "ours_wall_s": 0.6,
         "ours_ba_reproj_median_px": 6.6, "ours_ba_accel_mm": 3.0, "anipose_dlt_reproj_median_px": 9.1,
         "anipose_dlt_accel_mm": 12.0, "anipose_optim_reproj_median_px": 8.6, "anipose_optim_accel_mm": 4.2,
         "anipose_optim_wall_s_warm": 0.7, "anipose_optim_wall_s_cold": 4.0, "association_changed_views": 1,
         "association_fragment_keypoints": 13, "association_wall_s": 0.5, "ours_iterations": 4,
         "ours_keypoint_offset_cm_median": 1.2, "timing_repeats": 3, "load_average_1min": 1.0,
         "wall_ratio_ours_over_anipose_warm": 0.6 / 0.7, "notes": ["video: not installed"]}
    text = rp.format_table(r)
    lines = {ln.split("  ")[1].strip(): ln for ln in text.splitlines() if ln.startswith("  ")}
    assert lines["ours, calibration given: median reprojection (px)"].endswith("met")
    assert lines["ours: accel of 3D keypoints (mm/frame²)"].endswith("MISSED")
    assert lines["videos → MediaPipe → ours: median reprojection (px)"].endswith("n/a")
    assert "note: video: not installed" in text

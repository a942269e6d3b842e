"""Synthetic scenes: determinism, exact ground truth, physical consistency, front-end error models."""

from __future__ import annotations

import filecmp
from pathlib import Path

import numpy as np
import pytest

from trophies_graph import synth
from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.body.model import SMPL24_JOINTS
from trophies_graph.camera import project
from trophies_graph.errors import InputError
from trophies_graph.evaluate import evaluate
from trophies_graph.metrics import umeyama


@pytest.fixture(scope="module")
def static4():
    return synth.generate("static4", seed=3)


@pytest.fixture(scope="module")
def ego4():
    return synth.generate("ego4", seed=1, frames=120)


def _files(folder: Path):
    return sorted(p.relative_to(folder) for p in folder.rglob("*") if p.is_file())


def test_same_seed_gives_byte_identical_files(tmp_path):
    a = synth.generate("static4-2p", seed=7, frames=40).save(tmp_path / "a")
    b = synth.generate("static4-2p", seed=7, frames=40).save(tmp_path / "b")
    files = _files(a)
    assert files == _files(b) and len(files) >= 5
    for f in files:
        assert filecmp.cmp(a / f, b / f, shallow=False), f"{f} differs between two runs of one seed"
    c = synth.generate("static4-2p", seed=8, frames=40).save(tmp_path / "c")
    assert not filecmp.cmp(a / "truth.npz", c / "truth.npz", shallow=False)


def test_reprojected_ground_truth_is_the_noise_free_measurement(static4):
    s, truth, ex = static4.session, static4.truth, static4.extras
    model = BuiltinBody()
    for h, person in enumerate(truth.people):
        fk = forward_kinematics(model, person.w_T_root, person.theta, person.betas, layout=s.layout)
        np.testing.assert_allclose(fk.points, ex["keypoints_world"][h], atol=1e-12)
        for i, cam in enumerate(s.cameras):
            vis = ex["visible"][i, :, h]
            for t in range(0, s.n_frames, 37):
                uv = project(cam.intrinsics, truth.w_T_c[t, i], fk.points[t]).uv
                np.testing.assert_allclose(uv[vis[t]], ex["uv_clean"][i, t, h][vis[t]], atol=1e-9)
    # measured = clean + noise for inliers: residuals have the preset's scale (σ = 2 px)
    inl = np.isfinite(s.uv[..., 0]) & ~ex["outlier"]
    r = np.linalg.norm(s.uv - ex["uv_clean"], axis=-1)[inl]
    assert 1.5 < np.median(r) < 3.5
    out = np.linalg.norm(s.uv - ex["uv_clean"], axis=-1)[ex["outlier"]]
    assert np.median(out) > 20.0
    # detection statistics follow the preset: ~10 % outliers, ~5 % missed, conf 0 where missing
    vis = ex["visible"]
    assert 0.07 < ex["outlier"][vis].mean() < 0.13
    assert 0.03 < (~np.isfinite(s.uv[..., 0]))[vis].mean() < 0.08
    assert np.all(s.conf[~np.isfinite(s.uv[..., 0])] == 0.0)
    # confidence correlates with the noise of inliers
    rho = np.corrcoef(s.conf[inl], r)[0, 1]
    assert rho < -0.2


def test_ground_truth_scores_perfectly_against_itself(static4):
    m = evaluate(static4.truth, static4.truth)
    for key in ("w_mpjpe_mm", "w_mpjpe_se3_mm", "wa_mpjpe_mm", "pa_mpjpe_mm", "accel_mm", "te_m",
                "s_te_m", "rot_err_deg", "foot_skate_mm", "penetration_p95_mm", "gravity_err_deg"):
        assert abs(m[key]) < 1e-6, key
    assert m["rra_5"] == 1.0 and m["cca_10"] == 1.0


@pytest.mark.parametrize("preset", ["static4", "ego4"])
def test_planted_feet_do_not_slide(preset, static4, ego4):
    scene = static4 if preset == "static4" else ego4
    idx = [SMPL24_JOINTS.index(n) for n in synth.CONTACT_JOINTS]
    for p in scene.truth.people:
        c = p.contact[:, idx]
        assert 0.3 < c.mean() < 0.9, "walking people are in contact about half to 3/4 of the time"
        both = c[1:] & c[:-1]
        step = np.linalg.norm(np.diff(p.joints[:, idx, :2], axis=0), axis=-1)
        assert step[both].max() <= 1e-3, "a foot in ground-truth contact slides by more than 1 mm/frame"
        # contact feet are on the floor: ankles stay at their standing height
        z = p.joints[:, idx[:2], 2][c[:, :2]]
        assert np.all(np.abs(z - np.median(z)) < 0.02)


def test_motion_is_anatomically_plausible(static4):
    th = static4.truth.people[0].theta.reshape(-1, 23, 3)
    ang = np.degrees(np.linalg.norm(th, axis=-1))
    assert ang.max() < 120.0
    d2 = np.linalg.norm(th[2:] - 2 * th[1:-1] + th[:-2], axis=-1)
    assert d2.max() < 0.5, "joint rotations are smooth (no axis-angle flips, no impossible twists)"
    for side in ("left", "right"):
        knee = th[:, SMPL24_JOINTS.index(f"{side}_knee") - 1]
        assert np.all(knee[:, 0] >= -1e-6), "knees never hyperextend (flexion about +x is positive)"
        assert np.abs(knee[:, 1:]).max() < 1e-6, "the knee is a hinge"
    # no teleporting: joint speeds stay human (< 6 m/s)
    v = np.linalg.norm(np.diff(static4.truth.people[0].joints, axis=0), axis=-1) * 30.0
    assert v.max() < 6.0
    # the person stays in the capture area and the cameras see every keypoint most of the time
    assert np.abs(static4.truth.people[0].joints[..., :2]).max() < 4.0
    assert static4.extras["visible"].mean() > 0.9


def test_front_end_frames_are_arbitrary_similarities_of_the_world(static4):
    s, truth = static4.session, static4.truth
    gt_c = truth.w_T_c[0, :, :3, 3]
    d3 = np.stack([cam.pose("dust3r").w_T_c[:3, 3] for cam in s.cameras])
    sim = umeyama(d3, gt_c, with_scale=True)
    resid = np.linalg.norm(sim.apply(d3) - gt_c, axis=1)
    assert resid.max() < 0.5 and abs(np.log(sim.s)) > 1e-3
    rig = np.stack([cam.pose("rig").w_T_c[:3, 3] for cam in s.cameras])
    err = np.linalg.norm(rig - gt_c, axis=1)
    assert np.all((err > 0.049) & (err < 0.101)), "rig calibration is off by 5–10 cm"


def test_depth_sources_match_the_scene_up_to_their_scale(static4):
    s, truth, ex = static4.session, static4.truth, static4.extras
    for i, cam in enumerate(s.cameras):
        pm = next(d for d in s.depth if d.camera == cam.name and d.kind == "pointmap")
        md = next(d for d in s.depth if d.camera == cam.name and d.kind == "depth")
        z_pm = pm.values[0, ..., 2] / ex["depth_scale"][i, 0]
        z_md = md.values[0] / ex["metric_depth_scale"][i, 0]
        ok = np.isfinite(z_pm)
        assert ok.mean() > 0.5
        np.testing.assert_allclose(z_pm[ok], z_md[ok], rtol=0.08)
        # the depth map's points really lie on the floor / walls / boxes: floor pixels have z = 0
        c_T_w = np.linalg.inv(truth.w_T_c[0, i])
        pts_c = pm.values[0][ok] / ex["depth_scale"][i, 0]
        pts_w = pts_c @ np.linalg.inv(c_T_w)[:3, :3].T + truth.w_T_c[0, i, :3, 3]
        assert np.mean(np.abs(pts_w[:, 2]) < 0.1) > 0.2
        assert not md.scale_known or abs(ex["metric_depth_scale"][i, 0] - 1) < 0.2


def test_ego_cameras_ride_on_their_wearers_heads(ego4):
    s, truth = ego4.session, ego4.truth
    head = SMPL24_JOINTS.index("head")
    for i, cam in enumerate(s.cameras):
        assert not cam.static and cam.worn_by == truth.people[i].person_id
        d = np.linalg.norm(truth.w_T_c[:, i, :3, 3] - truth.people[i].joints[:, head], axis=1)
        np.testing.assert_allclose(d, d[0], atol=1e-9)  # rigid head-to-camera offset
        assert np.all(np.isnan(s.uv[i, :, i])), "a head camera never sees its wearer"
        slam = cam.pose("slam")
        assert slam.up_to_scale and slam.w_T_c.shape == (s.n_frames, 4, 4)
    seen = (ego4.extras["visible"].sum(-1) >= 6).mean(axis=1)
    assert (seen.sum(axis=0) > 0.3).all(), "every person is seen by the other cameras"


def test_every_preset_generates_and_round_trips(tmp_path):
    for preset, (C, H) in {"mono": (1, 1), "crowd": (6, 3)}.items():
        sc = synth.generate(preset, seed=0, frames=20)
        assert (sc.session.n_cameras, sc.session.n_people) == (C, H)
        back = synth.SyntheticScene.load(sc.save(tmp_path / preset))
        assert back.session == sc.session
        np.testing.assert_array_equal(back.truth.w_T_c, sc.truth.w_T_c)
        np.testing.assert_array_equal(back.extras["uv_clean"], sc.extras["uv_clean"])


def test_slope_and_distortion_options():
    sc = synth.generate("static4", seed=0, frames=60, slope=0.05, distortion=True)
    n = sc.truth.floor[:3]
    assert np.degrees(np.arccos(n[2])) > 2.0
    assert any(abs(cam.intrinsics.dist[0]) > 0 for cam in sc.session.cameras)
    idx = [SMPL24_JOINTS.index(n) for n in synth.CONTACT_JOINTS]
    c = sc.truth.people[0].contact[:, idx]
    assert c.mean() > 0.3


def test_bad_arguments_name_the_problem():
    with pytest.raises(InputError, match="unknown synthetic preset 'nope'.*static4"):
        synth.generate("nope")
    with pytest.raises(InputError, match="unknown override.*'sigma'"):
        synth.generate("static4", sigma=3)
    with pytest.raises(InputError, match="frames"):
        synth.generate("static4", frames=2)

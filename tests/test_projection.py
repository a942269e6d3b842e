"""Fused body projection: consistency with FK + camera projection, Jacobians, paths, bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.conftest import assert_jac_close, look_at, num_jac, num_jac_pose
from trophies_graph import geometry
from trophies_graph.body.kinematics import forward_kinematics, prepare_body
from trophies_graph.body.model import upright_rotation
from trophies_graph.body.projection import BodyProjection, project_body, project_prepared
from trophies_graph.camera import intrinsics_array, project, w_T_c_to_opencv
from trophies_graph.errors import InputError


def _state(rng, T, regime="generic"):
    roots = np.tile(np.eye(4), (T, 1, 1))
    for t in range(T):
        roots[t, :3, :3] = upright_rotation(rng.uniform(-np.pi, np.pi)) @ geometry.exp_so3(rng.normal(0, 0.1, 3))
        roots[t, :3, 3] = rng.normal(0, 0.3, 3) + [0, 0, 0.95]
    if regime == "zero":
        theta = np.zeros((T, 69))
    elif regime == "near_pi":
        axes = rng.normal(size=(T, 23, 3))
        theta = (axes / np.linalg.norm(axes, axis=2, keepdims=True) * (np.pi - 1e-3)).reshape(T, 69)
    else:
        theta = rng.normal(0, 0.4, (T, 69))
    return roots, theta, rng.normal(0, 1, 10)


def test_matches_fk_and_camera_projection(builtin_body, rig):
    intr, cams = rig
    roots, theta, betas = _state(np.random.default_rng(0), 3)
    pr = project_body(builtin_body, roots, theta, betas, "coco23", intr, cams, jacobians=False)
    assert pr.uv.shape == (3, 4, 23, 2) and pr.valid.all() and pr.d_theta is None
    fk = forward_kinematics(builtin_body, roots, theta, betas, "coco23")
    assert np.abs(pr.points - fk.points).max() < 1e-15
    for t in range(3):
        for c in range(4):
            ref = project(intr[c], cams[c], fk.points[t]).uv
            assert np.abs(pr.uv[t, c] - ref).max() <= 1e-9
            rvec, tvec = w_T_c_to_opencv(cams[c])
            cv, _ = cv2.projectPoints(fk.points[t], rvec, tvec, intr[c].K, np.array(intr[c].dist))
            assert np.abs(pr.uv[t, c] - cv[:, 0]).max() <= 1e-9


@pytest.mark.parametrize("regime", ["generic", "zero", "near_pi"])
def test_jacobians_on_the_manifold(builtin_body, rig, regime):
    intr, cams = rig
    rng = np.random.default_rng(1)
    roots, theta, betas = _state(rng, 1, regime)
    root, th = roots[0], theta[0]
    layout = "coco23"
    pr = project_body(builtin_body, roots, theta, betas, layout, intr, cams)
    for a in (pr.uv, pr.d_root, pr.d_theta, pr.d_beta, pr.d_cam):
        assert np.isfinite(a).all()
    assert pr.valid.all()

    def uv(root=root, th=th, b=betas, cams=cams):
        return project_body(builtin_body, root[None], th[None], b, layout, intr, cams, jacobians=False).uv[0]

    assert_jac_close(pr.d_root[0], num_jac_pose(lambda T: uv(root=T), root), what="d_root")
    assert_jac_close(pr.d_theta[0], num_jac(lambda x: uv(th=x), th), what="d_theta")
    assert_jac_close(pr.d_beta[0], num_jac(lambda x: uv(b=x), betas), what="d_beta")
    for c in range(len(cams)):
        def moved(T, c=c):
            cc = cams.copy()
            cc[c] = T
            return uv(cams=cc)[c]
        assert_jac_close(pr.d_cam[0, c], num_jac_pose(moved, cams[c]), what=f"d_cam[{c}]")


def test_moving_cameras_equal_static_per_frame(builtin_body, rig):
    intr, cams = rig
    rng = np.random.default_rng(2)
    roots, theta, betas = _state(rng, 3)
    moving = np.stack([cams, cams[::-1], cams])  # (T, C, 4, 4)
    pm = project_body(builtin_body, roots, theta, betas, "coco17", intr, moving)
    for t in range(3):
        ps = project_body(builtin_body, roots[t:t + 1], theta[t:t + 1], betas, "coco17", intr, moving[t])
        for name in ("uv", "d_root", "d_theta", "d_beta", "d_cam"):
            assert np.array_equal(getattr(pm, name)[t], getattr(ps, name)[0]), name
    # a moving camera's Jacobian is w.r.t. that frame's pose
    def uv1(T):
        mv = moving.copy()
        mv[1, 2] = T
        return project_body(builtin_body, roots, theta, betas, "coco17", intr, mv, jacobians=False).uv[1, 2]
    assert_jac_close(pm.d_cam[1, 2], num_jac_pose(uv1, moving[1, 2]), what="moving d_cam")


def test_keypoints_behind_a_camera_are_invalid_with_zero_rows(builtin_body, rig):
    intr, cams = rig
    roots, theta, betas = _state(np.random.default_rng(3), 1)
    away = cams.copy()
    away[1] = look_at(cams[1][:3, 3], 2 * cams[1][:3, 3])  # looks away from the person
    close = look_at([0.0, 0.1, 0.9], [0.0, 5.0, 0.9])  # inside the body: some points behind
    away[3] = close
    pr = project_body(builtin_body, roots, theta, betas, "coco23", intr, away)
    assert not pr.valid[0, 1].any() and pr.valid[0, 0].all() and pr.valid[0, 2].all()
    assert 0 < pr.valid[0, 3].sum() < 23
    bad = ~pr.valid
    for a in (pr.uv, pr.d_root, pr.d_theta, pr.d_beta, pr.d_cam):
        assert np.isfinite(a).all() and not a[bad].any()


def test_prepared_paths_agree(builtin_body, rig):
    """Default, out= reuse, two threads and the streaming path (large T) give identical results."""
    intr, cams = rig
    rng = np.random.default_rng(4)
    T = 64  # large enough (> 4 MB of Jacobians) for the streaming-store path
    roots, theta, betas = _state(rng, T)
    body = prepare_body(builtin_body, "coco23", betas)
    ia = intrinsics_array(intr)
    ref = [project_prepared(body, roots[t:t + 1], theta[t:t + 1], ia, cams) for t in range(T)]
    big = project_prepared(body, roots, theta, ia, cams)
    two = project_prepared(body, roots, theta, intr, list(cams), threads=2)
    small = project_prepared(body, roots[:2], theta[:2], ia, cams)
    again = project_prepared(body, roots[1:3], theta[1:3], ia, cams, out=small)
    assert again is small
    short = project_prepared(body, roots[1:3], theta[1:3], ia, cams)
    for name in ("uv", "valid", "d_root", "d_theta", "d_beta", "d_cam"):
        stacked = np.concatenate([getattr(r, name) for r in ref])
        assert np.array_equal(getattr(big, name), stacked), name
        assert np.array_equal(getattr(two, name), stacked), name
        assert np.array_equal(getattr(again, name), stacked[1:3]), name
        assert np.array_equal(getattr(short, name), stacked[1:3]), name


def test_d_theta_sparsity_is_the_kinematic_tree(builtin_body, rig):
    intr, cams = rig
    roots, theta, betas = _state(np.random.default_rng(5), 1)
    pr = project_body(builtin_body, roots, theta, betas, "coco23", intr, cams)
    names = pr.names
    cols = np.abs(pr.d_theta[0]).sum(axis=(0, 2)).reshape(23, 23, 3).sum(axis=2) > 0  # (K, joints 1..23)
    joints = builtin_body.joint_names
    wrist = cols[names.index("left_wrist")]
    moving = {joints[j + 1] for j in np.flatnonzero(wrist)}
    assert moving == {"spine1", "spine2", "spine3", "left_collar", "left_shoulder", "left_elbow"}
    # attached (with a small offset) to the hip joint: only that joint's rotation moves it
    assert {joints[j + 1] for j in np.flatnonzero(cols[names.index("left_hip")])} == {"left_hip"}
    assert not cols[names.index("left_knee")][joints.index("right_hip") - 1]


def test_bad_input(builtin_body, rig):
    intr, cams = rig
    roots, theta, betas = _state(np.random.default_rng(6), 2)
    m = builtin_body
    with pytest.raises(InputError, match="w_T_c.*expected 4×4×4 \\(static\\) or 2×4×4×4"):
        project_body(m, roots, theta, betas, "coco17", intr, cams[0])
    with pytest.raises(InputError, match="w_T_c \\(static.*expected shape 4×4×4, got 3×4×4"):
        project_body(m, roots, theta, betas, "coco17", intr, cams[:3])
    with pytest.raises(InputError, match="w_T_c \\(moving.*expected shape 2×4×4×4, got 3×4×4×4"):
        project_body(m, roots, theta, betas, "coco17", intr, np.stack([cams] * 3))
    bad = cams.copy()
    bad[2, 0, 0] = np.nan
    with pytest.raises(InputError, match="w_T_c.*NaN or inf \\(at index \\(2,\\)\\)"):
        project_body(m, roots, theta, betas, "coco17", intr, bad)
    with pytest.raises(InputError, match="w_T_c.*NaN"):
        project_prepared(prepare_body(m, "coco17", betas), roots, theta, intrinsics_array(intr), bad)
    with pytest.raises(InputError, match="intrinsics\\[0\\]"):
        project_body(m, roots, theta, betas, "coco17", [None] * 4, cams)
    with pytest.raises(InputError, match="intrinsics array"):
        project_body(m, roots, theta, betas, "coco17", np.zeros((4, 8)), cams)
    with pytest.raises(InputError, match="theta"):
        project_body(m, roots, theta[:, :60], betas, "coco17", intr, cams)
    with pytest.raises(InputError, match="betas"):
        project_body(m, roots, theta, betas[:4], "coco17", intr, cams)
    with pytest.raises(InputError, match="unknown keypoint layout 'openpose'"):
        project_body(m, roots, theta, betas, "openpose", intr, cams)
    with pytest.raises(InputError, match="out.uv: expected .* shape 2×4×17×2"):
        pr = project_body(m, roots[:1], theta[:1], betas, "coco17", intr, cams)
        project_prepared(prepare_body(m, "coco17", betas), roots, theta, intr, cams, out=pr)
    with pytest.raises(InputError, match="body"):
        project_prepared(m, roots, theta, intr, cams)
    assert isinstance(project_body(m, roots, theta, betas, "coco17", intr, cams), BodyProjection)


def test_recycled_outputs_never_overwrite_live_results(builtin_body, rig):
    intr, cams = rig
    rng = np.random.default_rng(7)
    T = 40  # > 1 MB of Jacobians: the block is recycled between calls
    roots, theta, betas = _state(rng, T)
    body = prepare_body(builtin_body, "coco23", betas)
    first = project_prepared(body, roots, theta, intr, cams)
    keep, view = first.d_theta.copy(), first.d_beta[3]
    kept_beta = view.copy()
    second = project_prepared(body, roots[::-1].copy(), theta[::-1].copy(), intr, cams)
    assert np.array_equal(first.d_theta, keep) and np.array_equal(view, kept_beta)
    del first
    third = project_prepared(body, roots, theta, intr, cams)  # may reuse first's (now free) block
    assert np.array_equal(third.d_theta, keep) and np.array_equal(view, kept_beta)
    assert np.array_equal(second.d_theta, keep[::-1])
    with pytest.raises(InputError, match="threads"):
        project_prepared(body, roots, theta, intr, cams, threads=0)

"""Cameras: projection vs OpenCV, Jacobians on the manifold, undistortion, extrinsics, bad input."""

from __future__ import annotations

import cv2
import gtsam
import numpy as np
import pytest

from tests.conftest import assert_jac_close, num_jac, num_jac_pose
from trophies_graph.camera import (
    Intrinsics,
    intrinsics_array,
    opencv_to_w_T_c,
    project,
    undistort_pixels,
    w_T_c_to_opencv,
)
from trophies_graph.errors import InputError

DISTORTIONS = [
    (0.0, 0.0, 0.0, 0.0, 0.0),
    (-0.28, 0.09, 0.0012, -0.0009, -0.012),
    (0.12, -0.05, -0.002, 0.0015, 0.03),
]


def _scene(rng, n=60):
    rvec = rng.normal(size=3)
    tvec = rng.normal(size=3) + [0.0, 0.0, 4.0]
    w_T_c = opencv_to_w_T_c(rvec, tvec)
    # points within ±0.6 normalised units of the axis, 2–6 m deep
    pc = np.column_stack([rng.uniform(-0.6, 0.6, (n, 2)), np.ones(n)]) * rng.uniform(2, 6, (n, 1))
    pw = pc @ w_T_c[:3, :3].T + w_T_c[:3, 3]
    return rvec, tvec, w_T_c, pw


@pytest.mark.parametrize("dist", DISTORTIONS)
def test_project_matches_opencv(dist):
    rng = np.random.default_rng(1)
    K = Intrinsics(1234.5, 1201.25, 955.5, 541.0, 1920, 1080, dist)
    rvec, tvec, w_T_c, pw = _scene(rng)
    res = project(K, w_T_c, pw)
    ref, _ = cv2.projectPoints(pw, rvec, tvec, K.K, np.array(K.dist))
    assert res.valid.all()
    assert np.abs(res.uv - ref[:, 0]).max() <= 1e-9
    assert res.d_point is None and res.d_pose is None


@pytest.mark.parametrize("dist", DISTORTIONS[1:])
def test_project_jacobians(dist):
    rng = np.random.default_rng(2)
    K = Intrinsics(1100.0, 1080.0, 960.0, 540.0, 1920, 1080, dist)
    _, _, w_T_c, pw = _scene(rng, n=12)
    res = project(K, w_T_c, pw, jacobians=True)
    assert res.d_point.shape == (12, 2, 3) and res.d_pose.shape == (12, 2, 6)
    for n in range(len(pw)):
        dp = num_jac(lambda p: project(K, w_T_c, p[None]).uv[0], pw[n])
        assert_jac_close(res.d_point[n], dp, what="d_point")
        dT = num_jac_pose(lambda T: project(K, T, pw[n:n + 1]).uv[0], w_T_c)
        assert_jac_close(res.d_pose[n], dT, what="d_pose")


def test_points_behind_camera_are_invalid_not_nan():
    K = Intrinsics(1000.0, 1000.0, 500.0, 500.0, 1000, 1000, DISTORTIONS[1])
    pts = np.array([[0.1, 0.2, 3.0], [0.1, 0.2, -3.0], [0.0, 0.0, 0.0], [1.0, 1.0, 1e-9]])
    res = project(K, np.eye(4), pts, jacobians=True)
    assert res.valid.tolist() == [True, False, False, False]
    for a in (res.uv, res.d_point, res.d_pose):
        assert np.isfinite(a).all()
        assert not a[1:].any()


@pytest.mark.parametrize("dist", DISTORTIONS)
def test_undistort_round_trip(dist):
    rng = np.random.default_rng(3)
    K = Intrinsics(1100.0, 1090.0, 960.0, 540.0, 1920, 1080, dist)
    uv = rng.uniform([0, 0], [1920, 1080], (200, 2))
    und = undistort_pixels(K, uv)
    assert und.converged.all()
    assert np.allclose(np.linalg.norm(und.rays, axis=1), 1.0) and (und.rays[:, 2] > 0).all()
    # re-projecting the rays through the distorted camera gives the pixels back
    back = project(K, np.eye(4), und.rays * 3.0).uv
    assert np.abs(back - uv).max() <= 1e-9
    # undistorted pixels are the pinhole projection of the rays
    pin = und.rays[:, :2] / und.rays[:, 2:] * [K.fx, K.fy] + [K.cx, K.cy]
    assert np.abs(und.uv - pin).max() <= 1e-9
    # and agree with OpenCV's (approximate, fixed-iteration) undistortion
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), K.K, np.array(K.dist), None, None, K.K, crit)[:, 0]
    assert np.abs(und.uv - ref).max() < 1e-3


def test_opencv_extrinsics_round_trip():
    rng = np.random.default_rng(4)
    axes = rng.normal(size=(20, 3))
    rvecs = axes / np.linalg.norm(axes, axis=1, keepdims=True) * rng.uniform(0.0, 3.1, (20, 1))
    rvecs[0] = 0.0
    rvecs[1] = [0.0, 0.0, np.pi - 1e-9]
    rvecs[2] = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5]) * (np.pi - 1e-3)
    tvecs = rng.normal(size=(20, 3))
    W = opencv_to_w_T_c(rvecs, tvecs)
    assert W.shape == (20, 4, 4)
    for r, t, T in zip(rvecs, tvecs, W):
        R_cv, _ = cv2.Rodrigues(r)
        X = rng.normal(size=3)
        x_c = R_cv @ X + t
        # w_T_c maps camera coordinates to world coordinates
        assert np.allclose(T[:3, :3] @ x_c + T[:3, 3], X, atol=1e-12)
        assert np.allclose(opencv_to_w_T_c(r.reshape(3, 1), t.reshape(3, 1)), T, atol=0)
    r2, t2 = w_T_c_to_opencv(W)
    assert np.abs(t2 - tvecs).max() < 1e-12
    # rotation vectors agree up to the 2π ambiguity (compare rotations)
    for a, b in zip(r2, rvecs):
        assert np.abs(cv2.Rodrigues(a)[0] - cv2.Rodrigues(b)[0]).max() < 1e-12
    assert np.abs(r2[2:] - rvecs[2:]).max() < 1e-12  # |r| < π: the same vector
    r1, t1 = w_T_c_to_opencv(gtsam.Pose3(W[5]))
    assert np.allclose(r1, rvecs[5]) and np.allclose(t1, tvecs[5])


def test_intrinsics_array_layout():
    K = Intrinsics(1.0, 2.0, 3.0, 4.0, 10, 20, (0.1, 0.2, 0.3, 0.4, 0.5))
    a = intrinsics_array([K, K])
    assert a.shape == (2, 9) and a[1].tolist() == [1, 2, 3, 4, 0.1, 0.2, 0.3, 0.4, 0.5]


def test_bad_input_names_the_input():
    K = Intrinsics(1000.0, 1000.0, 500.0, 500.0, 1000, 1000)
    P = np.ones((3, 3))
    with pytest.raises(InputError, match="points_w"):
        project(K, np.eye(4), np.ones((3, 2)))
    with pytest.raises(InputError, match="points_w.*NaN"):
        project(K, np.eye(4), np.array([[0.0, np.nan, 1.0]]))
    bad = np.eye(4)
    bad[0, 3] = np.inf
    with pytest.raises(InputError, match="w_T_c.*NaN or inf"):
        project(K, bad, P)
    with pytest.raises(InputError, match="w_T_c.*rotation"):
        project(K, np.diag([2.0, 1.0, 1.0, 1.0]), P)
    with pytest.raises(InputError, match="w_T_c.*shape"):
        project(K, np.eye(3), P)
    with pytest.raises(InputError, match="intrinsics"):
        project("K", np.eye(4), P)
    with pytest.raises(InputError, match="pixels uv"):
        undistort_pixels(K, np.ones((4, 3)))
    with pytest.raises(InputError, match="tvec"):
        opencv_to_w_T_c(np.zeros(3), np.zeros(4))
    with pytest.raises(InputError, match="rvec"):
        opencv_to_w_T_c(np.array([0.0, np.nan, 0.0]), np.zeros(3))
    with pytest.raises(InputError, match="intrinsics\\[1\\]"):
        intrinsics_array([K, "not a camera"])

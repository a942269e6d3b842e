"""Small shared fixtures: the built-in body, a 4-camera rig, numerical-Jacobian helpers."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest


@pytest.fixture(scope="session")
def builtin_body():
    from trophies_graph.body.builtin import BuiltinBody

    return BuiltinBody()


def look_at(centre, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """w_T_c (4×4) of an OpenCV camera at ``centre`` looking at ``target`` (world z up)."""
    centre, target = np.asarray(centre, float), np.asarray(target, float)
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = centre
    return T


@pytest.fixture(scope="session")
def rig():
    """(intrinsics list, w_T_c (4,4,4)): four distorted cameras 3.5 m around a person at the origin."""
    from trophies_graph.camera import Intrinsics

    cams, intr = [], []
    for i in range(4):
        a = 2 * np.pi * i / 4 + 0.3
        cams.append(look_at([3.5 * np.cos(a), 3.5 * np.sin(a), 1.4 + 0.2 * i], [0.0, 0.0, 0.9]))
        intr.append(Intrinsics(1100.0 + 40 * i, 1090.0 + 30 * i, 960.0 + 5 * i, 540.0 - 3 * i, 1920, 1080,
                               (-0.12 + 0.02 * i, 0.05, 0.0008, -0.0005, -0.01)))
    return intr, np.array(cams)


def num_jac(f, x0, h=1e-6) -> np.ndarray:
    """Central differences of f (array-valued) w.r.t. the vector x0: shape f.shape + (n,)."""
    x0 = np.asarray(x0, dtype=float)
    cols = []
    for i in range(x0.size):
        d = np.zeros_like(x0)
        d.flat[i] = h
        cols.append((np.asarray(f(x0 + d)) - np.asarray(f(x0 - d))) / (2 * h))
    return np.stack(cols, axis=-1)


def num_jac_pose(f, T0, h=1e-6) -> np.ndarray:
    """Central differences of f(4×4 pose) w.r.t. gtsam's right perturbation Pose3.retract(ξ)."""
    P = gtsam.Pose3(np.asarray(T0, dtype=float))
    return num_jac(lambda xi: f(P.retract(xi).matrix()), np.zeros(6), h)


def assert_jac_close(analytic, numeric, rtol=1e-6, what="Jacobian"):
    """max |analytic − numeric| ≤ rtol · max(|numeric|) (both finite)."""
    analytic, numeric = np.asarray(analytic), np.asarray(numeric)
    assert analytic.shape == numeric.shape, (what, analytic.shape, numeric.shape)
    assert np.isfinite(analytic).all(), f"{what}: non-finite entries"
    scale = max(np.abs(numeric).max(), 1e-12)
    err = np.abs(analytic - numeric).max()
    assert err <= rtol * scale, f"{what}: max error {err:.3e} vs scale {scale:.3e}"

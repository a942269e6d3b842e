"""Helpers every initialisation stage shares: camera and person arguments, observations.

Cameras: ``w_T_c`` (C,4,4) static or (T,C,4,4) moving (camera → world, OpenCV axes, metres) with
C :class:`~trophies_graph.camera.Intrinsics`. Observations: session pixels (C,T,K,2), NaN = missing.
"""

from __future__ import annotations

import contextlib
import functools

import numpy as np

from trophies_graph.camera import Intrinsics, undistort_pixels
from trophies_graph.errors import InputError
from trophies_graph.geometry import as_pose_array, check_poses


def one_blas_thread(fn):
    """Run ``fn`` with BLAS limited to one thread when threadpoolctl is installed: the hot loops
    are thousands of tiny (≈ 60×60) matrix products and solves, where OpenBLAS threads only add
    overhead when the cores are busy (docs/DECISIONS.md; no difference on an idle machine)."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            from threadpoolctl import threadpool_limits
        except ImportError:
            ctx = contextlib.nullcontext()
        else:
            ctx = threadpool_limits(1, "blas")
        with ctx:
            return fn(*args, **kwargs)
    return wrapper


def person_index(session, person) -> int:
    if isinstance(person, str):
        return session.person_index(person)
    if isinstance(person, (int, np.integer)) and not isinstance(person, bool):
        if not 0 <= int(person) < session.n_people:
            raise InputError(f"person: index {int(person)} out of range (session has {session.n_people} people: "
                             f"{list(session.people)})")
        return int(person)
    raise InputError(f"person: expected a person id (str) or index (int), got {type(person).__name__}")


def check_cameras(w_T_c, intrinsics, C: int, T: int) -> tuple[np.ndarray, list[Intrinsics]]:
    """(C, Tc, 4, 4) camera poses (Tc = 1 static or T) and the list of C intrinsics."""
    a = np.asarray(as_pose_array(w_T_c))
    if a.ndim == 3:
        cams = check_poses(a, "camera poses w_T_c (C×4×4 static)", (C,))[:, None]
    elif a.ndim == 4:
        cams = check_poses(a, "camera poses w_T_c (T×C×4×4 moving)", (T, C)).transpose(1, 0, 2, 3)
    else:
        raise InputError(f"camera poses w_T_c: expected shape {C}×4×4 (static) or {T}×{C}×4×4 (moving), "
                         f"got {'×'.join(map(str, a.shape))}")
    if isinstance(intrinsics, Intrinsics):
        intrinsics = [intrinsics]
    intr = list(intrinsics)
    if len(intr) != C:
        raise InputError(f"intrinsics: expected {C} (one per camera), got {len(intr)}")
    for i, k in enumerate(intr):
        if not isinstance(k, Intrinsics):
            raise InputError(f"intrinsics[{i}]: expected an Intrinsics, got {type(k).__name__}")
    return np.ascontiguousarray(cams), intr


def to_camera(X: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera-frame coordinates of world points: p_c = Rᵀ (X − t), elementwise broadcasting.

    X (..., 3); R (..., 3, 3) and t (..., 3) broadcastable against X's leading dims.
    """
    d0, d1, d2 = X[..., 0] - t[..., 0], X[..., 1] - t[..., 1], X[..., 2] - t[..., 2]
    xc = d0 * R[..., 0, 0] + d1 * R[..., 1, 0] + d2 * R[..., 2, 0]
    yc = d0 * R[..., 0, 1] + d1 * R[..., 1, 1] + d2 * R[..., 2, 1]
    zc = d0 * R[..., 0, 2] + d1 * R[..., 1, 2] + d2 * R[..., 2, 2]
    return xc, yc, zc


def undistort_observations(uv: np.ndarray, obs: np.ndarray, intr: list[Intrinsics]) -> tuple[np.ndarray, np.ndarray]:
    """Normalised undistorted coordinates (C,T,K,2) (NaN where missing / not invertible)."""
    xy = np.full(uv.shape, np.nan)
    ok = obs.copy()
    for i, k in enumerate(intr):
        m = obs[i]
        if not m.any():
            continue
        und = undistort_pixels(k, uv[i][m])
        good = und.converged
        xyi = np.empty((int(m.sum()), 2))
        xyi[:, 0] = (und.uv[:, 0] - k.cx) / k.fx
        xyi[:, 1] = (und.uv[:, 1] - k.cy) / k.fy
        xyi[~good] = np.nan
        xy[i][m] = xyi
        sub = ok[i]
        sub[m] = good
    return xy, ok


__all__ = ["check_cameras", "one_blas_thread", "person_index", "to_camera", "undistort_observations"]

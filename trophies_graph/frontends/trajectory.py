"""Monocular SLAM / visual-odometry trajectories (DROID-SLAM, DPVO, MonST3R's pred_traj) →
one camera's up-to-scale :class:`~trophies_graph.session.CameraPoses`.

Fields read:

- rows ``tx ty tz qx qy qz qw`` (N, 7): DROID-SLAM's ``traj_est`` (``Droid.terminate``, every
  streamed image, camera → world, lietorch's order) and TUM files ``timestamp tx ty tz qx qy qz
  qw`` (N, 8; ``#`` comments); ``quat_order="wxyz"`` for MonST3R / CUT3R's ``pred_traj.txt``
  (``t x y z qw qx qy qz``);
- a DROID-SLAM reconstruction folder (``--reconstruction_path``): ``poses.npy`` (N, 7)
  **world → camera** keyframe poses and ``tstamps.npy`` (N,) their stream indices;
- (N, 4, 4) matrices.

``convention``: "c2w" (camera → world; default except the reconstruction folder's poses) or
"w2c". Quaternions are normalised (an error when their norm is off by more than 1 %, a sign of
the wrong column order). Frames: ``frames`` (N,) session frame indices; or ``timestamps`` (the
TUM column by default) matched to the session ``times`` (nearest within ``tol``, default half a
frame period); or ``stride``/``t0`` for a strided stream (DROID's demo ``--stride``); else one pose
per session frame (then N must equal ``n_frames``). The result is up to scale (monocular SLAM)
in its own frame ``slam/<camera>``; σ: ``sigma_rot`` (0.5°) and ``sigma_trans`` (default 1 % of
the trajectory's extent, in its units).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from trophies_graph.frontends._common import FrontendError, as_float, as_int, load_file
from trophies_graph.frontends.pointmaps import orthonormal_pose
from trophies_graph.session import CameraPoses

_DEG = np.pi / 180.0


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One camera's trajectory: ``poses`` (CameraPoses, per frame or with ``frames``)."""

    frontend: str
    camera: str
    poses: CameraPoses


def pose_rows_to_matrices(rows: np.ndarray, quat_order: str, fe: str, fld: str = "trajectory") -> np.ndarray:
    """(N, 7) [t, q] rows → (N, 4, 4), quaternion in ``quat_order`` ("xyzw" or "wxyz")."""
    t, q = rows[:, :3], rows[:, 3:7]
    if quat_order == "wxyz":
        q = q[:, [1, 2, 3, 0]]
    elif quat_order != "xyzw":
        raise FrontendError(fe, "quat_order", f"unknown quaternion order {quat_order!r}", "pass 'xyzw' or 'wxyz'")
    norm = np.linalg.norm(q, axis=1)
    bad = np.abs(norm - 1.0) > 0.01
    if bad.any():
        n = int(np.argmax(bad))
        raise FrontendError(fe, fld, f"row {n}: quaternion norm {norm[n]:.4g}, not a unit quaternion",
                            "check the column order (tx ty tz qx qy qz qw; timestamps first for TUM files)")
    out = np.tile(np.eye(4), (len(rows), 1, 1))
    out[:, :3, :3] = Rotation.from_quat(q / norm[:, None]).as_matrix()
    out[:, :3, 3] = t
    return out


def read_trajectory(traj, *, camera: str, frontend: str = "droid", quat_order: str = "xyzw",
                    convention: str | None = None, frames=None, timestamps=None, times=None,
                    n_frames: int | None = None, stride: int | None = None, t0: int = 0, tol: float | None = None,
                    sigma_rot: float = 0.5 * _DEG, sigma_trans: float | None = None, source: str = "slam",
                    frame: str | None = None) -> Trajectory:
    """A trajectory (array, tensor, file or DROID-SLAM reconstruction folder) → :class:`Trajectory`."""
    fe = frontend
    ts_col = None
    if isinstance(traj, (str, Path)) and Path(traj).is_dir():
        folder = Path(traj)
        if not (folder / "poses.npy").is_file():
            raise FrontendError(fe, str(folder), "folder without poses.npy", "pass DROID-SLAM's reconstruction folder")
        traj = load_file(folder / "poses.npy", fe)
        if (folder / "tstamps.npy").is_file() and frames is None and timestamps is None:
            stamps = np.asarray(load_file(folder / "tstamps.npy", fe), dtype=np.float64)
            if not np.allclose(stamps, np.round(stamps)):
                raise FrontendError(fe, "tstamps.npy", "non-integer stream indices", "pass frames= explicitly")
            frames = t0 + (stride or 1) * np.round(stamps).astype(np.int64)
        convention = convention or "w2c"
    elif isinstance(traj, (str, Path)):
        traj = load_file(traj, fe)
    convention = convention or "c2w"
    if convention not in ("c2w", "w2c"):
        raise FrontendError(fe, "convention", f"expected 'c2w' or 'w2c', got {convention!r}",
                            "say whether poses map camera → world (c2w) or world → camera (w2c)")
    a = as_float(traj, fe, "trajectory", finite=True, fix="pass N×7 [tx ty tz qx qy qz qw], N×8 with timestamps, or N×4×4")
    if a.ndim == 3 and a.shape[1:] == (4, 4):
        M = a
    elif a.ndim == 2 and a.shape[1] in (7, 8):
        if a.shape[1] == 8:
            ts_col, a = a[:, 0], a[:, 1:]
        M = pose_rows_to_matrices(a, quat_order, fe)
    else:
        raise FrontendError(fe, "trajectory", f"expected N×7, N×8 or N×4×4, got {'×'.join(map(str, a.shape))}",
                            "pass tx ty tz qx qy qz qw rows (timestamps first for TUM files) or 4×4 poses")
    R = M[:, :3, :3]
    if (np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2)) > 1e-4).any() or (np.linalg.det(R) <= 0).any():
        raise FrontendError(fe, "trajectory", "a pose's rotation block is not a rotation",
                            "pass rigid camera poses")
    M = orthonormal_pose(M)
    if convention == "w2c":
        M = np.linalg.inv(M)
    N = len(M)
    if N == 0:
        raise FrontendError(fe, "trajectory", "no poses", "pass at least one pose")

    if frames is not None:
        fr = as_int(frames, fe, "frames", (N,), fix=f"pass one frame index per pose ({N})")
    elif timestamps is not None or (ts_col is not None and times is not None):
        ts = as_float(timestamps if timestamps is not None else ts_col, fe, "timestamps", (N,), finite=True, ints_ok=True)
        if times is None:
            raise FrontendError(fe, "times", "timestamps given without the session's frame times",
                                "pass times=(T,) seconds of the session frames, or frames=")
        tm = as_float(times, fe, "times", (None,), finite=True, ints_ok=True)
        period = float(np.median(np.diff(tm))) if len(tm) > 1 else 1.0
        tol_ = 0.5 * period if tol is None else tol
        j = np.clip(np.searchsorted(tm, ts), 1, len(tm) - 1) if len(tm) > 1 else np.zeros(N, int)
        if len(tm) > 1:
            j = np.where(np.abs(tm[j - 1] - ts) <= np.abs(tm[j] - ts), j - 1, j)
        off = np.abs(tm[j] - ts)
        if (off > tol_).any():
            n = int(np.argmax(off > tol_))
            raise FrontendError(fe, "timestamps", f"pose {n} at t = {ts[n]:.6g} s is {off[n]:.3g} s from the nearest "
                                f"frame (tolerance {tol_:.3g} s)", "pass timestamps on the session's clock, or frames=")
        fr = j.astype(np.int64)
    elif stride is not None:
        fr = t0 + int(stride) * np.arange(N)
    else:
        if n_frames is not None and N != n_frames:
            raise FrontendError(fe, "trajectory", f"{N} poses for {n_frames} frames",
                                "pass frames= (keyframe indices), timestamps= with times=, or stride= for a "
                                "keyframe or strided trajectory")
        fr = None
    if fr is not None:
        if (np.diff(fr) <= 0).any() or fr[0] < 0:
            raise FrontendError(fe, "frames", "frame indices must be non-negative and strictly increasing",
                                "sort the poses by time; drop duplicates")
        if n_frames is not None and fr[-1] >= n_frames:
            raise FrontendError(fe, "frames", f"frame {int(fr[-1])} beyond the session's {n_frames} frames",
                                "pass frames of the session")
        if n_frames is not None and len(fr) == n_frames:
            fr = None
    if sigma_trans is None:
        extent = float(np.linalg.norm(M[:, :3, 3] - M[0, :3, 3], axis=1).max())
        sigma_trans = max(0.01 * extent, 1e-6)
    poses = CameraPoses(source, M, sigma_rot, sigma_trans, up_to_scale=True, frame=frame or f"{source}/{camera}",
                        frames=fr)
    return Trajectory(fe, camera, poses)

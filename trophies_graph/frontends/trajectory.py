"""Monocular SLAM / visual-odometry trajectories (DROID-SLAM, DPVO, MonST3R's pred_traj) →
one camera's up-to-scale :class:`~trophies_graph.session.CameraPoses`.

Fields read:

- rows ``tx ty tz qx qy qz qw`` (N, 7): DROID-SLAM's ``traj_est`` (``Droid.terminate``, every
  streamed image, camera → world, lietorch's order) and TUM files ``timestamp tx ty tz qx qy qz
  qw`` (N, 8; ``#`` comments); ``quat_order="wxyz"`` for MonST3R / CUT3R's ``pred_traj.txt``
  (``t x y z qw qx qy qz``);
- KITTI odometry pose files: rows of 12 values, the top 3 × 4 block of camera → world
  (row-major; ``devkit/readme.txt`` of the odometry benchmark), one pose per image;
- DROID-SLAM's saved reconstruction (``demo.py --reconstruction_path``, ``save_reconstruction``
  in princeton-vl/DROID-SLAM): ``poses`` (N, 7) **world → camera** keyframe poses (lietorch SE3
  ``video.poses``, ``tx ty tz qx qy qz qw``) and ``tstamps`` (N,) their stream indices — a folder
  of ``poses.npy`` / ``tstamps.npy`` (``np.save``, up to commit 8016d2b9b72b101a3e9ac804ebf20b4c654dc291)
  or one ``torch.save`` file of that dict (from commit 82130cbaa58b9a591f2c49834aa6f3fa7a38413d;
  snapshot 2dfd39f0dcad44012ca7bbb8aa70b55edbfa9c99); ``traj_est`` = ``Droid.terminate`` is
  ``camera_trajectory.inv().data`` (camera → world, every streamed image);
- (N, 4, 4) matrices.

``convention``: "c2w" (camera → world; default except the reconstruction folder's poses) or
"w2c". Quaternions are normalised (an error when their norm is off by more than 1 %, a sign of
the wrong column order). Frames: ``frames`` (N,) session frame indices; or ``timestamps`` (the
TUM column by default) matched to the session ``times`` (nearest within ``tol``, default half a
frame period; ``time_offset`` seconds, or "first", are subtracted from the timestamps first); or
``stride``/``t0`` for a strided stream (DROID's demo ``--stride``); else one pose
per session frame (then N must equal ``n_frames``). The result is up to scale (monocular SLAM)
in its own frame ``slam/<camera>``; σ: ``sigma_rot`` (0.5°) and ``sigma_trans`` (default 1 % of
the trajectory's extent, in its units). Timestamps that repeat or decrease are an error naming
the rows. Poses that are NaN / inf (a tracker that lost the camera writes NaN rows, e.g. in KITTI
files) are dropped and their frames left without a pose; the kept poses keep their own frames.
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
#: max |RᵀR − I| of an accepted pose rotation; closer ones are projected onto SO(3). Chained
#: float32 network poses drift (a real KITTI-format VIO output reaches 3e-4 within 7 poses).
ROT_TOL_TRAJECTORY = 1e-2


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


def _stream_frames(stamps: np.ndarray, fe: str, fld: str, t0: int, stride: int | None) -> np.ndarray:
    """DROID-SLAM's keyframe stream indices ``tstamps`` (N,) float → session frames (N,) int64:
    ``t0 + stride · tstamp``."""
    if not np.allclose(stamps, np.round(stamps)):
        raise FrontendError(fe, fld, "non-integer stream indices", "pass frames= explicitly")
    return t0 + (stride or 1) * np.round(stamps).astype(np.int64)


def _load_trajectory(traj, fe: str, convention: str | None, frames, timestamps, t0: int,
                     stride: int | None, allow_pickle: bool):
    """A path, reconstruction folder, dict or array → ``(poses, convention, frames)``: the raw pose
    array (not yet checked), "c2w" / "w2c", and the frames of DROID-SLAM's ``tstamps`` when the
    caller gave neither ``frames`` nor ``timestamps`` (else ``frames`` unchanged)."""
    if isinstance(traj, (str, Path)) and Path(traj).is_dir():
        folder = Path(traj)
        if not (folder / "poses.npy").is_file():
            raise FrontendError(fe, str(folder), "folder without poses.npy", "pass DROID-SLAM's reconstruction folder")
        traj = load_file(folder / "poses.npy", fe)
        if (folder / "tstamps.npy").is_file() and frames is None and timestamps is None:
            stamps = np.asarray(load_file(folder / "tstamps.npy", fe), dtype=np.float64)
            frames = _stream_frames(stamps, fe, "tstamps.npy", t0, stride)
        convention = convention or "w2c"
    elif isinstance(traj, (str, Path)):
        traj = load_file(traj, fe, allow_pickle)
    if isinstance(traj, dict):  # DROID-SLAM's saved reconstruction (torch.save of a dict)
        if "poses" not in traj:
            raise FrontendError(fe, "trajectory", f"a dict without 'poses' (keys: {sorted(map(str, traj))})",
                                "pass DROID-SLAM's reconstruction (poses, tstamps) or an N×7 trajectory")
        if traj.get("tstamps") is not None and frames is None and timestamps is None:
            stamps = as_float(traj["tstamps"], fe, "tstamps", (None,), finite=True, ints_ok=True)
            frames = _stream_frames(stamps, fe, "tstamps", t0, stride)
        traj = traj["poses"]
        convention = convention or "w2c"
    convention = convention or "c2w"
    if convention not in ("c2w", "w2c"):
        raise FrontendError(fe, "convention", f"expected 'c2w' or 'w2c', got {convention!r}",
                            "say whether poses map camera → world (c2w) or world → camera (w2c)")
    return traj, convention, frames


def _drop_nonfinite(a: np.ndarray, fe: str, frames, timestamps, stride: int | None, t0: int):
    """Drop NaN / inf poses (a tracker that lost the camera writes NaN rows) from ``a`` (N, …) →
    ``(a, frames, timestamps, stride)`` for the kept poses, each kept pose keeping its own frame
    (a stride becomes explicit frames). Arrays that are all finite pass unchanged."""
    if not (a.ndim in (2, 3) and len(a) and not np.isfinite(a).all()):
        return a, frames, timestamps, stride
    keep = np.isfinite(a.reshape(len(a), -1)).all(axis=1)
    if a.ndim == 2 and a.shape[1] == 8 and not np.isfinite(a[:, 0]).all():
        n = int(np.argmax(~np.isfinite(a[:, 0])))
        raise FrontendError(fe, "timestamps", f"row {n}: the timestamp is not a number", "fix the file's time column")
    if not keep.any():
        raise FrontendError(fe, "trajectory", f"all {len(a)} poses are NaN or inf (the tracker lost the camera)",
                            "pass a trajectory with valid poses")
    if frames is None and timestamps is None and stride is None and not (a.ndim == 2 and a.shape[1] == 8):
        frames = np.flatnonzero(keep)
    elif frames is not None:
        frames = as_int(frames, fe, "frames", (len(a),), fix=f"pass one frame index per pose ({len(a)})")[keep]
    elif timestamps is not None:
        timestamps = as_float(timestamps, fe, "timestamps", (len(a),), ints_ok=True)[keep]
    elif stride is not None:
        frames, stride = t0 + int(stride) * np.flatnonzero(keep), None
    return a[keep], frames, timestamps, stride


def _pose_matrices(a: np.ndarray, quat_order: str, fe: str):
    """Finite pose rows → ``(M, ts_col)``: (N, 4, 4) poses as given (not yet checked or inverted)
    from (N, 4, 4), KITTI (N, 12), (N, 7) or TUM (N, 8) rows; ``ts_col`` (N,) the TUM time column
    (strictly increasing) or None."""
    ts_col = None
    if a.ndim == 3 and a.shape[1:] == (4, 4):
        M = a
    elif a.ndim == 2 and a.shape[1] == 12:  # KITTI: [R | t] row-major
        M = np.tile(np.eye(4), (len(a), 1, 1))
        M[:, :3, :] = a.reshape(-1, 3, 4)
    elif a.ndim == 2 and a.shape[1] in (7, 8):
        if a.shape[1] == 8:
            ts_col, a = a[:, 0], a[:, 1:]
            d = np.diff(ts_col)
            if (d <= 0).any():
                n = int(np.argmax(d <= 0))
                kind = "duplicate" if d[n] == 0 else "decreasing"
                raise FrontendError(fe, "timestamps", f"{kind} timestamps at rows {n} and {n + 1} "
                                    f"(t = {ts_col[n]!r}, {ts_col[n + 1]!r})",
                                    "sort the poses by time and drop the repeated ones (one pose per timestamp)")
        M = pose_rows_to_matrices(a, quat_order, fe)
    else:
        raise FrontendError(fe, "trajectory", f"expected N×7, N×8, N×12 or N×4×4, got {'×'.join(map(str, a.shape))}",
                            "pass tx ty tz qx qy qz qw rows (timestamps first for TUM files), KITTI 3×4 rows, or "
                            "4×4 poses")
    return M, ts_col


def _rigid_poses(M: np.ndarray, fe: str) -> np.ndarray:
    """(N, 4, 4) poses whose rotation blocks lie within ``ROT_TOL_TRAJECTORY`` of SO(3) (else an
    error naming the pose) → the same poses with exact rotations."""
    R = M[:, :3, :3]
    err = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
    if (err > ROT_TOL_TRAJECTORY).any() or (np.linalg.det(R) <= 0).any():
        n = int(np.argmax((err > ROT_TOL_TRAJECTORY) | (np.linalg.det(R) <= 0)))
        raise FrontendError(fe, "trajectory", f"pose {n}: the rotation block is not a rotation (|RᵀR − I| = "
                            f"{err[n]:.2e}, det = {np.linalg.det(R[n]):.4g}; tolerance {ROT_TOL_TRAJECTORY:g})",
                            "pass rigid camera poses (check the column order: KITTI rows are r11 r12 r13 tx r21 …)")
    return orthonormal_pose(M)


def _frames_at_times(ts, fe: str, N: int, times, tol: float | None, time_offset) -> np.ndarray:
    """Pose timestamps (N,) s → session frames (N,) int64: the nearest of the session ``times``
    (T,) s within ``tol`` (default half the median frame period), after subtracting
    ``time_offset`` (seconds, or "first": the first timestamp)."""
    ts = as_float(ts, fe, "timestamps", (N,), finite=True, ints_ok=True)
    if isinstance(time_offset, str):
        if time_offset != "first":
            raise FrontendError(fe, "time_offset", f"unknown {time_offset!r}", "pass seconds or 'first'")
        ts = ts - ts[0]
    else:
        ts = ts - float(time_offset)
    if (np.diff(ts) <= 0).any():
        n = int(np.argmax(np.diff(ts) <= 0))
        raise FrontendError(fe, "timestamps", f"timestamps not strictly increasing at rows {n} and {n + 1} "
                            f"({ts[n]!r}, {ts[n + 1]!r})", "sort the poses by time and drop the repeated ones")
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
    return j.astype(np.int64)


def _pose_frames(fe: str, N: int, frames, timestamps, ts_col, times, n_frames: int | None,
                 stride: int | None, t0: int, tol: float | None, time_offset):
    """Session frame (N,) int64 of each of the N poses from ``frames``, timestamps (given, or the
    TUM column ``ts_col`` when ``times`` is known), or ``stride``/``t0``; None when the poses are
    one per session frame. Frames are checked non-negative, strictly increasing, in the session."""
    if frames is not None:
        fr = as_int(frames, fe, "frames", (N,), fix=f"pass one frame index per pose ({N})")
    elif timestamps is not None or (ts_col is not None and times is not None):
        fr = _frames_at_times(timestamps if timestamps is not None else ts_col, fe, N, times, tol, time_offset)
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
    return fr


def read_trajectory(traj, *, camera: str, frontend: str = "droid", quat_order: str = "xyzw",
                    convention: str | None = None, frames=None, timestamps=None, times=None,
                    n_frames: int | None = None, stride: int | None = None, t0: int = 0, tol: float | None = None,
                    sigma_rot: float = 0.5 * _DEG, sigma_trans: float | None = None, source: str = "slam",
                    frame: str | None = None, time_offset=0.0, allow_pickle: bool = False) -> Trajectory:
    """A trajectory (array, tensor, file or DROID-SLAM reconstruction folder) → :class:`Trajectory`."""
    fe = frontend
    traj, convention, frames = _load_trajectory(traj, fe, convention, frames, timestamps, t0, stride, allow_pickle)
    a = as_float(traj, fe, "trajectory",
                 fix="pass N×7 [tx ty tz qx qy qz qw], N×8 with timestamps (TUM), N×12 (KITTI) or N×4×4")
    a, frames, timestamps, stride = _drop_nonfinite(a, fe, frames, timestamps, stride, t0)
    M, ts_col = _pose_matrices(a, quat_order, fe)
    M = _rigid_poses(M, fe)
    if convention == "w2c":
        M = np.linalg.inv(M)
    N = len(M)
    if N == 0:
        raise FrontendError(fe, "trajectory", "no poses", "pass at least one pose")
    fr = _pose_frames(fe, N, frames, timestamps, ts_col, times, n_frames, stride, t0, tol, time_offset)
    if sigma_trans is None:
        extent = float(np.linalg.norm(M[:, :3, 3] - M[0, :3, 3], axis=1).max())
        sigma_trans = max(0.01 * extent, 1e-6)
    poses = CameraPoses(source, M, sigma_rot, sigma_trans, up_to_scale=True, frame=frame or f"{source}/{camera}",
                        frames=fr)
    return Trajectory(fe, camera, poses)

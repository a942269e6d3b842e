"""Camera sources: which poses the session's cameras start from, metric or up to scale.

A session camera carries one :class:`~trophies_graph.session.CameraPoses` record per pose source
(``rig``, ``calibration``, ``dust3r``, ``slam``, ``selfcal``, …). Metric sources give the
initial cameras and the centre of the graph's camera prior with the source's stated σ
(:func:`metric_cameras`); up-to-scale sources go through the alignment stage
(:mod:`trophies_graph.init.world`), which needs every camera's poses in the source's frame
(:func:`source_poses`; moving cameras per frame from their own trajectory aligned to the
keyframes, :func:`moving_in_source`). Poses ``w_T_c`` (camera → world, OpenCV axes).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from trophies_graph.errors import InputError, check_array
from trophies_graph.geometry import Similarity
from trophies_graph.session import CameraPoses


def shared_sources(cameras) -> tuple[str, ...]:
    """Pose sources every camera (``CameraInfo`` records, e.g. ``session.cameras``) has, in the
    first camera's order."""
    cameras = tuple(cameras)
    if not cameras:
        return ()
    return tuple(s for s in cameras[0].pose_sources if all(c.has_pose(s) for c in cameras))


def resolve_source(cameras, source: str | None) -> str:
    """The pose source to start from: ``source`` when every camera has it; None → the session's
    own: the one metric source all cameras share, else the one up-to-scale source whose records
    share one frame (a joint reconstruction such as DUSt3R's; per-camera trajectories do not).
    Raises :class:`InputError` naming the cameras and the sources there are."""
    cameras = tuple(cameras)
    if source is not None:
        for cam in cameras:
            if not cam.has_pose(source):
                raise InputError(f"camera {cam.name!r} has no {source!r} pose; sources: {cam.pose_sources}")
        return source
    shared = shared_sources(cameras)
    if not shared:
        have = {c.name: list(c.pose_sources) for c in cameras}
        raise InputError(f"the cameras share no pose source ({have}); give poses (a calibration) or "
                         "estimate them from the people (self-calibration)")
    metric = [s for s in shared if not any(c.pose(s).up_to_scale for c in cameras)]
    joint = [s for s in shared if s not in metric and len({c.pose(s).frame for c in cameras}) == 1]
    for group in (metric, joint):
        if len(group) == 1:
            return group[0]
        if len(group) > 1:
            raise InputError(f"the cameras have several pose sources {group}; choose one (camera_source, or "
                             "--camera-source on the command line)")
    raise InputError(f"the cameras' shared pose sources {list(shared)} are per-camera trajectories only; a "
                     "metric source or one joint up-to-scale reconstruction is needed to place the cameras")


def is_up_to_scale(cameras, source: str) -> bool:
    """True when ``source`` gives the cameras (``CameraInfo`` records) up to scale: the alignment
    stage is needed."""
    return any(c.has_pose(source) and c.pose(source).up_to_scale for c in cameras)


def metric_cameras(cameras, source: str, n_frames: int | None = None):
    """Metric initial poses of ``source`` and its stated σ: ((C,4,4) when every camera is static,
    else (T,C,4,4) with static cameras repeated (``n_frames`` = T), (σ_rot rad, σ_trans m) the
    medians over the cameras). Raises :class:`InputError` for a camera without that source, an
    up-to-scale source or a partial (keyframe) trajectory."""
    poses, s_rot, s_tr = [], [], []
    for cam in cameras:
        if not cam.has_pose(source):
            raise InputError(f"camera {cam.name!r} has no {source!r} pose; sources: {cam.pose_sources}")
        rec = cam.pose(source)
        if rec.up_to_scale:
            raise InputError(f"camera {cam.name!r}: pose source {source!r} is up to scale; this needs metric "
                             "cameras (the alignment stage handles up-to-scale sources)")
        if rec.per_frame and rec.frames is not None:
            raise InputError(f"camera {cam.name!r}: pose source {source!r} covers only {len(rec.frames)} "
                             "frames; interpolate the trajectory first")
        poses.append(np.asarray(rec.w_T_c, dtype=np.float64))
        s_rot.append(rec.sigma_rot)
        s_tr.append(rec.sigma_trans)
    sigmas = (float(np.median(s_rot)), float(np.median(s_tr)))
    if all(p.ndim == 2 for p in poses):
        return np.stack(poses), sigmas
    if n_frames is None:
        raise InputError(f"pose source {source!r}: moving cameras need the number of frames")
    return np.stack([np.broadcast_to(p, (n_frames, 4, 4)) for p in poses], axis=1), sigmas


def with_poses(session, w_T_c, source: str, sigma_rot: float, sigma_trans: float):
    """A copy of ``session`` whose cameras carry ``w_T_c`` (C,4,4) as their only pose source
    ``source`` (metric, stated σ ``sigma_rot`` rad / ``sigma_trans`` m)."""
    W = check_array(w_T_c, f"camera poses w_T_c ({session.n_cameras}×4×4)", (session.n_cameras, 4, 4))
    cams = tuple(dataclasses.replace(cam, poses=(CameraPoses(source, W[i], sigma_rot, sigma_trans),))
                 for i, cam in enumerate(session.cameras))
    return dataclasses.replace(session, cameras=cams)


def source_poses(session, source: str):
    """(frame id, records) of an up-to-scale camera source: every camera must have it and the
    records must share one frame (one joint reconstruction places them)."""
    recs = []
    for cam in session.cameras:
        if not cam.has_pose(source):
            raise InputError(f"camera {cam.name!r} has no {source!r} pose; sources: {cam.pose_sources}")
        recs.append(cam.pose(source))
    frames = {r.frame for r in recs}
    if len(frames) != 1:
        raise InputError(f"camera source {source!r}: the cameras are in {len(frames)} frames "
                         f"({sorted(frames)}); one joint reconstruction is needed to place them")
    return frames.pop(), recs


def align_trajectory(traj_T_c: np.ndarray, key_frames: np.ndarray, d_T_c_key: np.ndarray) -> Similarity:
    """Similarity mapping a per-camera trajectory (T,4,4, up to scale) onto keyframe poses of the
    source ``d``: rotation from the pose rotations (chordal mean), scale and translation from the
    camera centres (least squares); a warning when the centres cannot fix the scale."""
    key_frames = np.asarray(key_frames)
    if key_frames.max() >= len(traj_T_c):
        raise InputError(f"trajectory has {len(traj_T_c)} poses but keyframe {key_frames.max()} is needed")
    a = traj_T_c[key_frames, :3, 3]
    b = d_T_c_key[:, :3, 3]
    # rotation from the pose rotations (robust when the centres barely move)
    Rs = d_T_c_key[:, :3, :3] @ np.transpose(traj_T_c[key_frames, :3, :3], (0, 2, 1))
    U, _, Vt = np.linalg.svd(Rs.sum(0))
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    a0, b0 = a - a.mean(0), b - b.mean(0)
    den = (a0 ** 2).sum()
    s = float(np.sum(b0 * (a0 @ R.T)) / den) if den > 1e-12 else np.nan
    if not s > 0:
        warnings.warn(f"trajectory: its keyframe centres ({len(key_frames)}) do not move enough to fix its "
                      "scale against the camera source; scale 1 assumed (the graph refines it)", stacklevel=2)
        s = 1.0
    t = b.mean(0) - s * R @ a.mean(0)
    return Similarity(s, R, t)


def moving_in_source(session, i: int, rec, T: int):
    """Per-frame poses (T,4,4) of moving camera i in the camera source's frame, from its own
    trajectory (any other up-to-scale per-frame source, e.g. SLAM) aligned to the keyframes; and
    that trajectory's record (None when ``rec`` itself has every frame)."""
    cam = session.cameras[i]
    keys = rec.frames if rec.frames is not None else np.arange(len(rec.w_T_c))
    for other in cam.poses:
        if other is rec or not other.per_frame or other.frames is not None:
            continue
        traj = other.w_T_c  # one pose per frame (the Session checks it)
        return align_trajectory(traj, keys, rec.w_T_c).apply_poses(traj[:T]), other
    if len(keys) == T:
        return rec.w_T_c, None
    raise InputError(f"moving camera {cam.name!r}: {rec.source!r} gives {len(keys)} keyframes of {T} "
                     "frames and there is no per-frame trajectory (e.g. 'slam') to fill the others")


__all__ = ["align_trajectory", "is_up_to_scale", "metric_cameras", "moving_in_source",
           "resolve_source", "shared_sources", "source_poses", "with_poses"]

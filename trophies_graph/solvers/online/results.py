"""The online estimator's outputs as :class:`~trophies_graph.estimate.Estimate` records: the
per-frame estimates as returned, iSAM2's smoothed values, and the batch pass over the log.

Shapes: T frames (from the stream's first), H people, C cameras, J joints, K keypoints; roots
``w_T_root`` (T,H,4,4) and cameras ``w_T_c`` (C,4,4) or per frame (T,C,4,4), metres; full θ
(T,H,69) radians; ``present`` (T,H). A person's absent frames hold the identity root and zero θ.
"""

from __future__ import annotations

import numpy as np

from trophies_graph.body.model import N_THETA
from trophies_graph.estimate import Estimate, PersonTrack
from trophies_graph.init import CameraInit, Initialization, PersonInit
from trophies_graph.solvers.batch import SolverConfig, solve


def stream_estimate(model, cameras, people, roster, world, first: int, roots, thetas_full, present, w_T_c,
                    skipped: dict, times=None, info=None) -> Estimate:
    """An Estimate of the stream's frames: bodies from ``roots`` / ``thetas_full`` where
    ``present`` (NaN read as 0), joints by the roster's kernels and shapes, the world's floor and
    ``info`` (with the world's and the skipped cues' counts); ``times`` default the frame indices."""
    T, H, C = len(roots), len(people), len(cameras)
    J = len(model.joint_names)
    tracks = []
    for h in range(H):
        p = present[:, h]
        r = np.where(p[:, None, None], np.nan_to_num(roots[:, h]), np.eye(4))
        th = np.where(p[:, None], np.nan_to_num(thetas_full[:, h]), 0.0)
        joints = np.zeros((T, J, 3))
        kern = roster.joint_kernels[h]
        if kern is not None:
            joints = kern.forward_kinematics(np.ascontiguousarray(r), np.ascontiguousarray(th)).joints
        tracks.append(PersonTrack(people[h], model.name, r, th, roster.betas[h], joints, p))
    times = np.arange(first, first + T, dtype=float) if times is None else np.asarray(times, float)
    info = {**(info or {}), **world.estimate_info(), "skipped": skipped}
    floor = None if world.plane is None else np.r_[world.plane[0], world.plane[1]]
    return Estimate(tuple(c.name for c in cameras), w_T_c, np.ones(C, bool), tracks, times, floor=floor, info=info)


def stream_info(camera_track, cameras_mode: str, moving: bool, idx, self_check, warnings) -> dict:
    """What an estimate says about the stream: the camera sets (S,C,4,4) and which one each frame
    used (``idx`` (T,)), the self-check and its warnings."""
    check = {"self_check": self_check, "warnings": list(warnings)}
    if moving:
        return {"cameras": "moving: one pose per frame", **check}
    return {"camera_sets": np.stack(camera_track.sets), "frame_camera_set": np.asarray(idx, np.int64),
            "cameras": cameras_mode, **check}


def warm_start_initialization(session, people, betas, roots, thetas, present, cams, Kp: int, source, measured, cam_sigmas,
               world, up_to_scale: bool) -> Initialization:
    """The batch solve's initialisation from the online estimate: cameras ``cams`` (C,4,4), per
    person its roots and full θ (frames without variables take the nearest estimated frame) and
    β ``betas`` (H,B); up to scale also the world (Sim(3), depth scales, floor; the scene patches
    sampled again from ``session``'s depth views at the online cameras)."""
    T, C = len(roots), len(cams)
    pinit = []
    for h in range(len(people)):
        p = present[:, h]
        if not p.any():
            r, th = np.tile(np.eye(4), (T, 1, 1)), np.zeros((T, N_THETA))
        else:  # frames without variables take the nearest estimated frame
            idx = np.flatnonzero(p)
            near = idx[np.clip(np.searchsorted(idx, np.arange(T)), 0, len(idx) - 1)]
            r, th = np.nan_to_num(roots[near, h]), thetas[near, h]
        pinit.append(PersonInit(people[h], r, th, betas[h].copy(), np.full((T, Kp, 3), np.nan),
                                np.zeros((T, Kp)), np.zeros((C, T, Kp), bool),
                                np.where(p, "triangulated", "none"), np.full(T, -1), np.zeros(T, bool), cams))
    if up_to_scale and world.sim3 is not None:
        return Initialization(CameraInit(np.repeat(cams[None], T, axis=0), None, None, source), pinit,
                              world.batch_world(session, cams, pinit, T))
    return Initialization(CameraInit(cams, measured, cam_sigmas, source), pinit)


def batch_estimate(session, model, problem, max_iterations: int, present, times, info: dict,
                   init: Initialization | None = None) -> Estimate:
    """:func:`trophies_graph.solvers.batch.solve` of the log's ``session`` (from its own
    initialisation, or ``init``) as the stream's estimate: the people's ``present`` (T,H) frames,
    ``times``, ``info`` (the stream's: skipped cues, self-check, warnings) added."""
    config = SolverConfig(problem=problem, max_iterations=max_iterations, progress=False)
    res = solve(session, model, config) if init is None else solve(session, model, config, init=init)
    est = res.estimate
    if times is not None:
        est.times = np.asarray(times, dtype=float)
    for h, p in enumerate(est.people):
        p.present = present[:, h].copy()
    est.info.update({"kind": "online + batch", "iterations": res.iterations, **info})
    return est


__all__ = ["batch_estimate", "stream_estimate", "stream_info", "warm_start_initialization"]

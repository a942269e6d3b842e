"""Reprojection videos: one mp4 per camera (OpenCV), to check a take by eye.

Each frame t of camera i shows, on the camera's video frame t (``videos``) or on a blank
image of the calibrated size:

- every detection of person p (the session's keypoints, image pixels) as a ring in p's colour
  (:mod:`trophies_graph.io.colors`);
- p's skeleton (the model's joints, projected with the estimate's camera i at frame t,
  distortion included) as lines and filled dots in p's colour;
- in the top-left corner, the frame's median reprojection error (px) over every detected
  keypoint of every present person: |detection − projection of the estimated keypoint|.

Video: ``mp4v`` (MPEG-4 part 2) in an ``.mp4`` container at the estimate's frame rate, one
frame per estimate frame, the calibrated image size (a video given must have that size).
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Sequence

import numpy as np

from trophies_graph.errors import InputError
from trophies_graph.io.colors import person_color_bgr
from trophies_graph.io.motion import project_track
from trophies_graph.io.video import open_videos
from trophies_graph.storage import atomic_path

__all__ = ["BLANK_LEVEL", "draw_frame", "frame_errors", "write_reprojection_videos"]

#: Grey level (0–255) of the blank background drawn without videos.
BLANK_LEVEL = 24
_FOURCC = "mp4v"


def frame_errors(session, camera: int, people, projected) -> np.ndarray:
    """(T,) median reprojection error (px) of camera ``camera`` per frame (NaN: no detection).

    ``projected`` {person index h in the session: (uv (T,K,2), valid (T,K))} of the layout's
    keypoints (the session's keypoints, not the joints)."""
    T = session.n_frames
    errs: list[np.ndarray] = []
    for m in people:
        h = session.person_index(m.person_id)
        uv, valid = projected[h]
        det = session.uv[camera, :, h]
        e = np.linalg.norm(det - uv, axis=-1)
        e[~valid | np.isnan(e) | ~m.present[:, None]] = np.nan
        errs.append(e)
    E = np.concatenate(errs, axis=1) if errs else np.full((T, 1), np.nan)
    out = np.full(T, np.nan)
    ok = np.isfinite(E).any(axis=1)
    out[ok] = np.nanmedian(E[ok], axis=1)
    return out


def draw_frame(img: np.ndarray, detections: Sequence, skeletons: Sequence, error_px: float) -> np.ndarray:
    """Draw on ``img`` (H,W,3 BGR uint8, in place): ``detections`` [(uv (K,2) NaN = missing,
    colour BGR)], ``skeletons`` [(uv (J,2), valid (J,), parents (J,), colour BGR)], and the
    median error text."""
    import cv2

    H, W = img.shape[:2]
    scale = max(1.0, max(H, W) / 1000.0)
    lw = max(2, int(round(2 * scale)))
    for uv, (valid, parents), color in skeletons:
        pts = np.round(uv).astype(np.int64)
        for j in range(1, len(parents)):
            p = parents[j]
            if valid[j] and valid[p]:
                cv2.line(img, tuple(pts[p]), tuple(pts[j]), color, lw, cv2.LINE_AA)
        for j in np.flatnonzero(valid):
            cv2.circle(img, tuple(pts[j]), lw + 2, color, -1, cv2.LINE_AA)
    for uv, color in detections:
        for u, v in uv[~np.isnan(uv[:, 0])]:
            cv2.circle(img, (int(round(u)), int(round(v))), lw + 5, color, max(1, lw - 1), cv2.LINE_AA)
    text = "median error: -" if not np.isfinite(error_px) else f"median error {error_px:.1f} px"
    org = (int(12 * scale), int(34 * scale))
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.9 * scale, (0, 0, 0), int(4 * scale), cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.9 * scale, (255, 255, 255), int(2 * scale), cv2.LINE_AA)
    return img


def write_reprojection_videos(paths: Sequence, estimate, session, people, rate: float, videos=None) -> list[Path]:
    """One mp4 per session camera at ``paths`` (same order), atomically each.

    ``people``: :class:`~trophies_graph.io.motion.PersonMotion` list (keypoints in the session
    layout); ``videos``: one video per camera (the calibrated image size, ≥ T frames) or None
    for blank images."""
    import cv2

    paths = [Path(p) for p in paths]
    C, T = session.n_cameras, session.n_frames
    if len(paths) != C:
        raise InputError(f"video export: {len(paths)} output paths for {C} cameras")
    synced = None
    if videos:
        videos = list(videos)
        if len(videos) != C:
            raise InputError(f"videos: {len(videos)} given, the session has {C} cameras {list(session.camera_names)} "
                             "(one video per camera, in that order)")
        synced = open_videos(videos, frames=range(T))
        for v, cam in zip(synced.infos, session.cameras):
            k = cam.intrinsics
            if (v.width, v.height) != (k.width, k.height):
                raise InputError(f"{v.path}: video is {v.width}×{v.height} px, camera {cam.name}'s image is "
                                 f"{k.width}×{k.height} px (the video must be the calibrated image)")
    proj, skel, err = [], [], []
    for i, cam in enumerate(session.cameras):
        k, w_T_c = cam.intrinsics, estimate.w_T_c[:, i]
        pk = {session.person_index(m.person_id): project_track(k, w_T_c, m.keypoints) for m in people}
        proj.append(pk)
        skel.append({session.person_index(m.person_id): project_track(k, w_T_c, m.joints) for m in people})
        err.append(frame_errors(session, i, people, pk))
    frames = synced.read(np.arange(T)) if synced is not None else None
    with contextlib.ExitStack() as stack:
        writers = []
        for cam, path in zip(session.cameras, paths):
            tmp = stack.enter_context(atomic_path(path))
            k = cam.intrinsics
            writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*_FOURCC), float(rate), (k.width, k.height))
            if not writer.isOpened():
                raise InputError(f"{path}: OpenCV cannot write an {_FOURCC} mp4 here")
            stack.callback(writer.release)
            writers.append(writer)
        for t in range(T):
            imgs = next(frames)[1] if frames is not None else None
            for i, cam in enumerate(session.cameras):
                k = cam.intrinsics
                img = imgs[i] if imgs is not None else np.full((k.height, k.width, 3), BLANK_LEVEL, np.uint8)
                dets, skels = [], []
                for m in people:
                    h = session.person_index(m.person_id)
                    col = person_color_bgr(m.index)
                    dets.append((session.uv[i, t, h], col))
                    if m.present[t]:
                        uv, valid = skel[i][h]
                        skels.append((uv[t], (valid[t], m.parents), col))
                writers[i].write(draw_frame(img, dets, skels, err[i][t]))
        for w in writers:  # finish the files before atomic_path renames them
            w.release()
    return paths

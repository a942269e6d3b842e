"""Videos → detector → batch solve with the calibration given, and its reprojection figure.

:func:`run_video_pipeline` is what the real-data benchmark calls: detect (:func:`.frontend.detect_videos`),
initialise the bodies in the *given* cameras (no camera refinement), batch-solve with the cameras
frozen at the calibration (``ProblemConfig(cameras="frozen", refine_cameras=False,
camera_source="calibration")``;
"calibration" is the pose source ``Calibration.camera_infos`` writes), and measure:

- ``video_reproj_median_px``: median over every (camera, frame, keypoint) detection with
  confidence ≥ :data:`REPROJ_MIN_CONFIDENCE` of the distance (calibrated image pixels) between the
  detection and the solved body's keypoint projected through the calibrated camera. All such
  detections count, including those the robust loss down-weights.
- ``video_frontend_ms_per_frame``: mean detector time per frame and camera (ms; the model's
  first, slower frames included; video decoding excluded, reported as ``video_decode_ms_per_frame``).
"""

from __future__ import annotations

import time

import numpy as np

from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.projection import project_body
from trophies_graph.camera import project
from trophies_graph.config import ProblemConfig
from trophies_graph.detect.frontend import REPROJ_MIN_CONFIDENCE, detect_videos
from trophies_graph.errors import InputError
from trophies_graph.solvers.batch import SolverConfig, solve

__all__ = ["CALIBRATION_SOURCE", "REPROJ_MIN_CONFIDENCE", "reprojection_errors", "run_video_pipeline"]

#: Pose source name of calibrated cameras in a session built from a Calibration.
CALIBRATION_SOURCE = "calibration"


def projected_keypoints(session, estimate, model) -> np.ndarray:
    """(C, T, H, K, 2) ``estimate``'s keypoints of ``session``'s layout in every camera (the person
    track's own ``keypoints`` when it carries them — keypoint offsets and displacements included —,
    else the body's), through the estimate's static cameras; NaN behind a camera."""
    if not np.all(estimate.camera_static):
        raise InputError("reprojection_errors: only static cameras")
    intr = [c.intrinsics for c in session.cameras]
    out = np.full(session.uv.shape, np.nan)
    for h, pid in enumerate(session.people):
        p = estimate.person(pid)
        if p.keypoints is not None and p.keypoints.shape[1] == session.n_keypoints:
            T, K = p.keypoints.shape[:2]
            prs = [project(intr[i], estimate.w_T_c[0, i], p.keypoints.reshape(-1, 3)) for i in range(len(intr))]
            uv = np.stack([pr.uv.reshape(T, K, 2) for pr in prs])
            valid = np.stack([pr.valid.reshape(T, K) for pr in prs])
        else:
            bp = project_body(model, p.w_T_root, p.theta, p.betas, session.layout, intr, estimate.w_T_c[0],
                              jacobians=False)
            uv = np.transpose(bp.uv, (1, 0, 2, 3))              # (C, T, K, 2)
            valid = np.transpose(bp.valid, (1, 0, 2))
        out[:, :, h] = np.where(valid[..., None], uv, np.nan)
    return out


def reprojection_errors(session, estimate, model) -> np.ndarray:
    """(C, T, H, K) pixel distance between ``session``'s detections and :func:`projected_keypoints`;
    NaN where no detection or the keypoint is behind the camera. Static cameras only."""
    return np.linalg.norm(projected_keypoints(session, estimate, model) - session.uv, axis=-1)


def run_video_pipeline(videos, calibration, frames=None, *, detector="mediapipe", fit: str = "letterbox",
                       model=None, sigma_px: float = 5.0, progress: bool = False,
                       detector_options: dict | None = None) -> dict:
    """Detect on ``videos``, solve with ``calibration`` frozen, and return the figures (module
    docstring) with the objects: ``session``, ``estimate``, ``result`` (BatchResult),
    ``detection`` (DetectionResult).

    ``fit="letterbox"`` maps letterboxed videos to the calibrated image (identity where sizes
    agree; the demo's cam01/cam02 are 1080 wide for a 1088 calibration). ``sigma_px``: keypoint
    noise of the detector (MediaPipe on 1920-px frames of the demo: 8.6 px median reprojection
    at 5 px, 8.9 at 2, 9.4 at 10). ``model``: a body model (default the built-in one).
    """
    if calibration is None:
        raise InputError("run_video_pipeline: a calibration is required (the cameras are frozen at it)")
    det = detect_videos(videos, detector, calibration, frames=frames, fit=fit, progress=progress,
                        detector_options=detector_options)
    session = det.session
    model = model or BuiltinBody()
    t0 = time.perf_counter()
    cfg = SolverConfig(ProblemConfig(cameras="frozen", refine_cameras=False, camera_source=CALIBRATION_SOURCE,
                                     sigma_px=sigma_px), progress=progress)
    res = solve(session, model, cfg)
    solve_s = time.perf_counter() - t0
    err = reprojection_errors(session, res.estimate, model)
    use = (session.conf >= REPROJ_MIN_CONFIDENCE) & np.isfinite(err)
    if not use.any():
        raise InputError(f"{videos}: no detection with confidence ≥ {REPROJ_MIN_CONFIDENCE}; nothing to measure")
    per_cam = {n: float(np.median(err[i][use[i]])) if use[i].any() else float("nan")
               for i, n in enumerate(session.camera_names)}
    return {
        "video_reproj_median_px": float(np.median(err[use])),
        "video_reproj_min_confidence": REPROJ_MIN_CONFIDENCE,
        "video_reproj_observations": int(use.sum()),
        "video_reproj_per_camera_px": per_cam,
        "video_detected_fraction": float((session.conf >= REPROJ_MIN_CONFIDENCE).mean()),
        "video_frontend_ms_per_frame": det.ms_per_frame,
        "video_frontend_ms_per_frame_median": float(np.median(det.detect_ms)),
        "video_decode_ms_per_frame": float(det.decode_ms.sum() / det.detect_ms.size),
        "video_solve_wall_s": solve_s,
        "video_frames": int(session.n_frames),
        "video_cameras": int(session.n_cameras),
        "session": session,
        "estimate": res.estimate,
        "result": res,
        "detection": det,
    }

"""Videos → detector → batch solve with the calibration given, and its reprojection figure.

:func:`run_video_pipeline` is what the real-data benchmark calls: detect (:func:`.frontend.detect_videos`),
batch-solve through the solver's own initialisation with the cameras frozen at the calibration
(``ProblemConfig(cameras="frozen", camera_source="calibration")``, ``SolverConfig(refine_cameras=False)``;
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

from trophies_graph.errors import InputError

__all__ = ["CALIBRATION_SOURCE", "REPROJ_MIN_CONFIDENCE", "reprojection_errors", "run_video_pipeline"]

#: Confidence (MediaPipe visibility) a detection needs to enter the reprojection median.
REPROJ_MIN_CONFIDENCE = 0.5
#: Pose source name of calibrated cameras in a session built from a Calibration.
CALIBRATION_SOURCE = "calibration"


def reprojection_errors(session, estimate, model) -> np.ndarray:
    """(C, T, H, K) pixel distance between ``session``'s detections and ``estimate``'s keypoints
    (layout of the session) projected through the estimate's cameras; NaN where no detection or
    the keypoint is behind the camera. Static cameras only."""
    from trophies_graph.body.projection import project_body

    if not np.all(estimate.camera_static):
        raise InputError("reprojection_errors: only static cameras")
    intr = [c.intrinsics for c in session.cameras]
    err = np.full(session.conf.shape, np.nan)
    for h, pid in enumerate(session.people):
        p = estimate.person(pid)
        bp = project_body(model, p.w_T_root, p.theta, p.betas, session.layout, intr, estimate.w_T_c[0],
                          jacobians=False)
        uv = np.transpose(bp.uv, (1, 0, 2, 3))              # (C, T, K, 2)
        valid = np.transpose(bp.valid, (1, 0, 2))
        e = np.linalg.norm(uv - session.uv[:, :, h], axis=-1)
        err[:, :, h] = np.where(valid, e, np.nan)
    return err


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
    from trophies_graph.body.builtin import BuiltinBody
    from trophies_graph.detect.frontend import detect_videos
    from trophies_graph.graph.builder import ProblemConfig
    from trophies_graph.solvers.batch import SolverConfig, solve

    if calibration is None:
        raise InputError("run_video_pipeline: a calibration is required (the cameras are frozen at it)")
    det = detect_videos(videos, detector, calibration, frames=frames, fit=fit, progress=progress,
                        detector_options=detector_options)
    session = det.session
    model = model or BuiltinBody()
    t0 = time.perf_counter()
    # the solver's own initialisation, the cameras kept at the calibration (not refined) and frozen
    cfg = SolverConfig(ProblemConfig(cameras="frozen", camera_source=CALIBRATION_SOURCE, sigma_px=sigma_px),
                       progress=progress, refine_cameras=False)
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

"""The warm-up: the batch solve of the first window, and moving cameras' first iSAM2 variables.

The window is the ``warmup`` log rows from ``start`` (the first row where somebody is seen by two
views); the people with ``entry_frames`` triangulable frames in it take part and are solved as
the batch solve would (:func:`.people.solve_window`: cameras variables with their prior, or up
to scale through the alignment stage). A failed solve keeps the rig's metric cameras (people then
enter one by one); up-to-scale cameras that cannot be placed from the window start it again at
the next good row. Shapes: C cameras, W window frames, H people; world z up, metres.
"""

from __future__ import annotations

import logging

import gtsam
import numpy as np

from trophies_graph import keys as K
from trophies_graph.solvers.online.log import triangulable_people
from trophies_graph.solvers.online.people import SOLVE_ERRORS, WarmUp, solve_window

log = logging.getLogger(__name__)


def solve_warmup(stream_log, start: int, cfg, model, measured, up_to_scale: bool, H: int, A: int,
                 window_session) -> tuple[WarmUp | None, int | None]:
    """Batch solve of the warm-up window (the stream log's rows ``start … start+W−1``: cameras,
    shapes, bodies of the people with enough good frames in it); the others enter later.
    ``measured``: the rig's metric cameras (C,4,4) or None (up to scale); ``window_session``: log
    rows, people → Session. Returns (the warm-up, ``start``), or (None, the next start: None until
    a good row) when up-to-scale cameras cannot be placed from this window."""
    W, ws = cfg.warmup, start
    # who takes part: enough frames where a body can be triangulated
    part = np.stack([triangulable_people(c) for c in stream_log.conf[ws:ws + W]]).sum(0) >= min(cfg.entry_frames, W)
    w = WarmUp.empty(ws, part, None if measured is None else measured.copy(), H, W, model.n_betas, A)
    idx = np.flatnonzero(part)
    if len(idx):
        try:
            sol = solve_window(window_session(slice(ws, ws + W), idx), model, cfg)
        except SOLVE_ERRORS as exc:
            if up_to_scale:
                return None, next_start(stream_log, ws, f"the warm-up's alignment stage failed ({exc})")
            log.warning("online: warm-up batch failed (%s); rig cameras kept, people enter one by one", exc)
            w.part = np.zeros(H, bool)
        else:
            w.cams = sol["cams"]
            for k in ("betas", "roots", "thetas", "prior"):
                getattr(w, k)[idx] = sol[k]
            w.world = sol.get("world")
            for k in ("cam_frames", "slam_scale", "head_offset", "src_R", "src_t", "src_s"):
                if k in sol:
                    setattr(w, k, sol[k])
    elif up_to_scale:
        return None, next_start(stream_log, ws, "nobody was seen well enough in the warm-up window to place the cameras")
    return w, ws


def next_start(stream_log, start: int, why: str) -> int | None:
    """Up-to-scale cameras cannot be placed from the window at ``start``: the warm-up starts again
    at the next row with a good detection (None: none yet); a warning says ``why``."""
    log.warning("online: %s; the warm-up starts again from the next good frame", why)
    good = [n for n in range(start + 1, len(stream_log)) if stream_log.good[n].any()]
    return good[0] if good else None


def start_moving_cameras(rig, problem, stream_log, w: WarmUp, frames, graph, values, gravity) -> list:
    """Moving cameras: the warm-up frames' camera variables at the warm-up's solution and their
    factors (SLAM, gravity — ``gravity(t)`` (C,3) —, keyframes; a weak prior — the alignment
    stage's gauge σ — on the first frame's, in case no keyframe places them), into ``graph`` and
    ``values``. Returns the camera history (per log row (C,4,4)) of the logged frames."""
    C = rig.C
    rig.start(w.slam_scale, w.head_offset, w.src_R, w.src_t, w.src_s)
    gauge = gtsam.noiseModel.Diagonal.Sigmas(np.array([problem.gauge_sigma_rot] * 3 + [problem.gauge_sigma_trans] * 3))
    for i in range(C):
        values.insert(K.trajectory_scale(i), np.array([rig.log_scale_lin[i]]))
        graph.add(gtsam.PriorFactorVector(K.trajectory_scale(i), np.array([rig.log_scale_lin[i]]),
                                          gtsam.noiseModel.Isotropic.Sigma(1, 1.0)))
    for n, t in enumerate(frames):
        row = stream_log.row(t)
        for i in range(C):
            values.insert(K.camera(i, t), gtsam.Pose3(w.cam_frames[n, i]))
            if n == 0:
                graph.add(gtsam.PriorFactorPose3(K.camera(i, t), gtsam.Pose3(w.cam_frames[0, i]), gauge))
        rel = rig.predict(stream_log.slam[row - 1], stream_log.slam[row], w.cam_frames[n - 1], None)[1] if n else None
        rig.camera_factors(t, rel, gravity(t), w.cam_frames[n - 1] if n else None, w.cam_frames[n], graph)
    return [w.cam_frames[0].copy() for _ in range(stream_log.row(frames[0]))] + \
        [w.cam_frames[n].copy() for n in range(len(frames))]


__all__ = ["next_start", "solve_warmup", "start_moving_cameras"]

"""The online self-check: is the estimate drifting away from the detections?

Each person-frame's reprojection errors (pixels, at its linearisation point) are collected as it
is linearised; a frame's median is taken once (a person entering later does not rewrite its past
frames). The check compares the median over the last ``check_frames`` frames with the warm-up
window's, and warns (log and :attr:`ReprojectionCheck.warnings`) when their ratio exceeds
``check_ratio`` (:class:`.config.OnlineConfig`).
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)


class ReprojectionCheck:
    """Per-frame median reprojection (``reprojection_px``: frame → pixels) and the self-check's
    warnings (``warnings``: {"frame", "recent_px", "warmup_px", "ratio"})."""

    def __init__(self, config):
        self.cfg = config
        self.pending: dict[int, list] = {}       # frame → per-keypoint pixel errors at the linearisation point
        self.reprojection_px: dict[int, float] = {}
        self.warnings: list[dict] = []
        self.warned = False
        self.warm_px: list | None = None           # the warm-up frames' reprojection (the reference)

    def record(self, t: int, blocks, point, z, w) -> None:
        """Pixel errors of person-frame t's detections ``z`` (C,K,2) with weights ``w`` (C,K) at
        its linearisation point ``point`` (the keypoint block's cached projection: no kernel call)."""
        if not blocks:
            return
        uv, valid, _ = blocks[0].projector(point, t, False)
        zz, ww = z.reshape(-1, 2), w.reshape(-1)
        ok = np.isfinite(zz).all(-1) & (ww > 0) & np.asarray(valid, bool)
        self.pending.setdefault(t, []).append(np.linalg.norm(uv[ok] - zz[ok], axis=1))

    def close(self, t: int) -> None:
        """Frame t's median (once: a person entering later does not rewrite its past frames)."""
        errs = self.pending.pop(t, None)
        if errs is not None and t not in self.reprojection_px and sum(len(e) for e in errs):
            self.reprojection_px[t] = float(np.median(np.concatenate(errs)))

    def close_all(self) -> None:
        for s in list(self.pending):
            self.close(s)

    def check(self, t: int, warm_first: int, last: int) -> None:
        """After frame t: warn when the median reprojection of the last ``check_frames`` frames
        exceeds ``check_ratio`` × the warm-up window's (its first frame ``warm_first``)."""
        self.close_all()
        c = self.summary(warm_first, last)
        if c is None:
            return
        if c["ratio"] > self.cfg.check_ratio and not self.warned:
            self.warned = True
            self.warnings.append({"frame": t, **c})
            log.warning("online self-check at frame %d: the last %d frames' median reprojection %.1f px is %.1f× "
                        "the warm-up's %.1f px; the estimate is drifting away from the detections", t,
                        self.cfg.check_frames, c["recent_px"], c["ratio"], c["warmup_px"])
        elif c["ratio"] <= self.cfg.check_ratio:
            self.warned = False

    def summary(self, warm_first: int, last: int) -> dict | None:
        """{"warmup_px", "recent_px", "ratio"}: median reprojection (pixels) of the warm-up
        window's frames (from ``warm_first``) and of the last ``check_frames`` frames after it up
        to ``last``, and their ratio; None before there are both."""
        w0 = warm_first
        if self.warm_px is None:   # the warm-up frames' values are final once it has run
            self.warm_px = [self.reprojection_px[s] for s in range(w0, w0 + self.cfg.warmup)
                            if s in self.reprojection_px]
        warm = self.warm_px
        lo = max(w0 + self.cfg.warmup, last - self.cfg.check_frames + 1)
        recent = [self.reprojection_px[s] for s in range(lo, last + 1) if s in self.reprojection_px]
        if not warm or len(recent) < min(self.cfg.check_frames, 10):
            return None
        a, b = float(np.median(warm)), float(np.median(recent))
        return {"warmup_px": a, "recent_px": b, "ratio": b / a if a > 0 else float("inf")}


__all__ = ["ReprojectionCheck"]

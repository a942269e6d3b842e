"""The stream's record: every frame's measurements since the first one, and what was returned.

Plain numpy, so that a checkpoint is the log itself (iSAM2's state depends on the whole sequence
of updates; resuming replays it). Frames are the stream's frame indices t ≥ ``first``; row
n = t − first. Shapes: C cameras, H people, K keypoints, J joints.
"""

from __future__ import annotations

import numpy as np

from trophies_graph.body.model import N_THETA
from trophies_graph.solvers.online.config import MIN_VIEW_KEYPOINTS, FrameEstimate


def good_people(conf) -> np.ndarray:
    """(H,) bool from conf (C,H,K): ≥ 2 views with ≥ ``MIN_VIEW_KEYPOINTS`` detected keypoints."""
    return ((np.asarray(conf) > 0).sum(-1) >= MIN_VIEW_KEYPOINTS).sum(0) >= 2


def triangulable_people(conf) -> np.ndarray:
    """(H,) bool from conf (C,H,K): ≥ ``MIN_VIEW_KEYPOINTS`` keypoints each detected in ≥ 2 views
    (what the initialisation needs to triangulate a body in a frame)."""
    return ((np.asarray(conf) > 0).sum(0) >= 2).sum(-1) >= MIN_VIEW_KEYPOINTS


class StreamLog:
    """Measurements (uv (C,H,K,2) px, conf (C,H,K); moving cameras (``C`` given) also their
    trajectory poses slam (C,4,4) and gravity (C,3), NaN = none) of every frame since the first,
    which people were seen well in each, and the per-frame history of returned estimates."""

    def __init__(self, H: int, J: int, C: int | None = None):
        self.H, self.J, self.C = H, J, C
        self.first: int | None = None
        self.last = -1
        self.uv, self.conf, self.good = [], [], []
        self.slam, self.gravity = [], []
        self.root, self.theta, self.joints, self.present = [], [], [], []

    # ------------------------------------------------------------------ measurements
    def append(self, t: int, uv, conf, slam=None, gravity=None) -> None:
        self.last = t
        self.uv.append(uv)
        self.conf.append(conf)
        self.good.append(good_people(conf))
        if self.C is not None:
            self.slam.append(slam)
            self.gravity.append(gravity)

    def __len__(self) -> int:
        return len(self.uv)

    def row(self, t: int) -> int:
        return t - self.first

    def meas(self, t: int, h: int):
        """Person h's (uv (C,K,2), conf (C,K)) of frame t."""
        n = t - self.first
        return self.uv[n][:, h], self.conf[n][:, h]

    def window(self, rows: slice, people) -> tuple[np.ndarray, np.ndarray]:
        """(uv (C,L,P,K,2), conf (C,L,P,K)) of the log rows ``rows`` for the person indices ``people``."""
        uv = np.stack(self.uv[rows], axis=1)[:, :, people]
        conf = np.stack(self.conf[rows], axis=1)[:, :, people]
        return uv, conf

    def seen(self, h: int, t: int) -> bool:
        return bool((self.conf[t - self.first][:, h] > 0).any())

    def frame_count(self) -> int:
        return 0 if self.first is None else self.last - self.first + 1

    # ------------------------------------------------------------------ history of returned estimates
    def append_history(self) -> None:
        self.root.append(np.full((self.H, 4, 4), np.nan))
        self.theta.append(np.full((self.H, N_THETA), np.nan))
        self.joints.append(np.full((self.H, self.J, 3), np.nan))
        self.present.append(np.zeros(self.H, bool))

    def set_history(self, h: int, frames, roots, thetas_full, joints) -> None:
        for n, t in enumerate(frames):
            row = t - self.first
            self.root[row][h] = roots[n]
            self.theta[row][h] = thetas_full[n]
            self.joints[row][h] = joints[n]
            self.present[row][h] = True

    def history(self) -> dict:
        """``w_T_root`` (T,H,4,4), ``theta`` (T,H,69), ``joints`` (T,H,J,3) (NaN where absent),
        ``present`` (T,H), for the frames with a history row."""
        if not self.root:
            return {"w_T_root": np.zeros((0, self.H, 4, 4)), "theta": np.zeros((0, self.H, N_THETA)),
                    "joints": np.zeros((0, self.H, self.J, 3)), "present": np.zeros((0, self.H), bool)}
        return {"w_T_root": np.stack(self.root), "theta": np.stack(self.theta),
                "joints": np.stack(self.joints), "present": np.stack(self.present)}

    def frame_estimate(self, t: int) -> FrameEstimate:
        n = t - self.first
        return FrameEstimate(t, self.root[n].copy(), self.theta[n].copy(), self.joints[n].copy(),
                             self.present[n].copy())

    # ------------------------------------------------------------------ checkpoint arrays
    def arrays(self, C: int, K: int) -> dict:
        """The measurement log as arrays (``uv`` (N,C,H,K,2), ``conf`` (N,C,H,K))."""
        out = {"uv": np.stack(self.uv) if self.uv else np.zeros((0, C, self.H, K, 2)),
               "conf": np.stack(self.conf) if self.conf else np.zeros((0, C, self.H, K))}
        if self.C is not None:
            out["slam"] = np.stack(self.slam) if self.slam else np.zeros((0, C, 4, 4))
            out["gravity"] = np.stack(self.gravity) if self.gravity else np.zeros((0, C, 3))
        return out


__all__ = ["StreamLog", "good_people", "triangulable_people"]

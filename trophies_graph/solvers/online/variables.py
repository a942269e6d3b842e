"""Which person-frames and cameras have variables in the online estimator's iSAM2, and the
values of those a restart left behind.

A person-frame is ``(h, t)``: person index h (the H axis), frame t. Each holds the centre of its
root prior ``w_T_root`` (4,4, metres) and the index of the camera set it was linearised with
(:class:`.cameras.CameraTrack`), and the index of the global constants (β, floor, Sim(3)) it used
(:class:`.world.GlobalVariables`). Moving cameras: per log row the cameras (C,4,4) ``w_T_c`` as
returned and their linearisation point. Values of variables no longer in iSAM2 after a restart
(:mod:`.smoother`) are kept by key: poses (4,4), vectors (n,).
"""

from __future__ import annotations

import numpy as np

from trophies_graph import keys as K


class FrameVariables:
    """The stream's variables: ``priors`` (h, t) → (root prior centre (4,4), camera set index)
    in insertion order, ``globals_index`` (h, t) → global constants' index, ``live`` the
    person-frames with a variable in the current ISAM2, ``final`` key → value of a variable a
    restart left behind, ``restart_at`` the last restart's frame; moving cameras ``cam_hist`` and
    ``cam_lin`` (per log row, (C,4,4))."""

    def __init__(self):
        self.priors: dict[tuple[int, int], tuple[np.ndarray, int]] = {}
        self.globals_index: dict[tuple[int, int], int] = {}
        self.live: list[tuple[int, int]] = []
        self.final: dict[int, np.ndarray] = {}
        self.restart_at = 0
        self.cam_hist: list[np.ndarray] = []   # moving: per log row the cameras (C,4,4) as returned
        self.cam_lin: list[np.ndarray] = []    # moving: per log row their linearisation point (C,4,4)

    def add(self, h: int, t: int, prior: np.ndarray, camera_set: int, globals_index: int) -> None:
        """Person h gets variables in frame t (root prior centred on ``prior`` (4,4))."""
        self.priors[(h, t)] = (prior, camera_set)
        self.globals_index[(h, t)] = globals_index

    def has(self, h: int, t: int) -> bool:
        return (h, t) in self.priors

    def camera_sets(self, T: int, first: int, latest: int) -> np.ndarray:
        """(T,) index of the camera set each frame was linearised with (``latest`` for frames
        without people)."""
        idx = np.full(T, latest)
        for (h, t), (_, c) in self.priors.items():
            idx[t - first] = c
        return idx

    def camera_set_of(self, t: int) -> int:
        """Index of the camera set frame t's person-frames used (−1, the latest, without any)."""
        idx = [c for (h, s), (_, c) in self.priors.items() if s == t]
        return idx[0] if idx else -1

    def retire(self, est, moved: set, first: int, t: int, C: int, moving: bool) -> None:
        """After a restart at frame t: keep the estimate ``est`` (the old ISAM2's Values) of every
        variable not carried into the new ISAM2 (``moved``: the keys carried) in :attr:`final`."""
        if moving:
            for s in range(max(first, self.restart_at - 1), t):
                for i in range(C):
                    k = K.camera(i, s)
                    if k not in moved and est.exists(k):
                        self.final[k] = est.atPose3(k).matrix()
        for (h, s) in self.live:
            rk, qk = K.root(h, s), K.theta(h, s)
            if rk not in moved and est.exists(rk):
                self.final[rk] = est.atPose3(rk).matrix()
            if qk not in moved and est.exists(qk):
                self.final[qk] = np.asarray(est.atVector(qk))
        self.live = [(h, s) for (h, s) in self.live if K.root(h, s) in moved or K.theta(h, s) in moved]
        self.restart_at = t

    def values(self, est, T: int, first: int, H: int, A: int, C: int, moving: bool) -> dict:
        """Every frame's values — ``est`` (the ISAM2's estimate) or, for variables a restart left
        behind, :attr:`final`: ``w_T_root`` (T,H,4,4), reduced ``theta`` (T,H,A), NaN where a
        person has no variable; moving cameras also ``w_T_c`` (T,C,4,4) (frames before the
        warm-up: as logged)."""
        roots = np.full((T, H, 4, 4), np.nan)
        thetas = np.full((T, H, A), np.nan)
        out = {"w_T_root": roots, "theta": thetas}
        if T == 0:
            return out
        for (h, t) in self.priors:
            n, rk, qk = t - first, K.root(h, t), K.theta(h, t)
            roots[n, h] = est.atPose3(rk).matrix() if est.exists(rk) else self.final[rk]
            thetas[n, h] = est.atVector(qk) if est.exists(qk) else self.final[qk]
        if moving:
            cams = np.stack(self.cam_hist).copy()
            for n in range(T):
                for i in range(C):
                    k = K.camera(i, first + n)
                    if est.exists(k):
                        cams[n, i] = est.atPose3(k).matrix()
                    elif k in self.final:
                        cams[n, i] = self.final[k]
            out["w_T_c"] = cams
        return out


__all__ = ["FrameVariables"]

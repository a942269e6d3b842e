"""Person-frames into iSAM2: one streamed frame's prediction, pre-fit and linearisation, and a
segment of frames (the warm-up's, an entry's) inserted at given values.

Frames: world (z up, metres), roots ``w_T_root`` (4,4), cameras ``w_T_c`` (C,4,4); θ reduced
to the A active entries (radians); keypoints ``z`` (C,K,2) pixels with weights ``w`` (C,K).

A streamed person-frame: root and θ predicted at constant velocity from the two frames before
(:meth:`FrameUpdate.predict`: ``R = Π_SO(3)(R₁R₂ᵀR₁)``, ``p = 2p₁ − p₂``, ``θ = 2θ₁ − θ₂``),
re-fitted to the detections by LM when the prediction is ``reinit_px`` off, one Gauss–Newton
pre-fit, then the frame's factors linearised there into native factors (:mod:`.frames`). The
frame's information on the global variables (the body marginalised) goes to the camera step
(:mod:`.world`); moving cameras' to the frame's own camera keys, summed over people
``(S, s, f)`` into one HessianFactor.
"""

from __future__ import annotations

import logging
import time

import gtsam
import numpy as np

from trophies_graph import keys as K
from trophies_graph.body.model import N_THETA
from trophies_graph.solvers.lm import levenberg_marquardt
from trophies_graph.solvers.online.config import MIN_VIEW_KEYPOINTS, PREFIT_LOSS, REINIT_ITERATIONS
from trophies_graph.solvers.online.frames import hessian_factor, segment_information

log = logging.getLogger(__name__)


class FrameUpdate:
    """Variables and linearised factors of person-frames for iSAM2: ``cfg`` (OnlineConfig),
    ``person_factors`` (:class:`.person_factors.PersonFactors`), ``factors``
    (:class:`.frames.FrameFactors`), the stream's ``log``, ``roster``, ``world``, ``variables``,
    ``camera_track``, ``rig`` (None: static cameras), the self-check's ``reprojection``
    (:class:`.selfcheck.ReprojectionCheck`) and the estimator's ``counter``."""

    def __init__(self, cfg, person_factors, factors, log, roster, world, variables, camera_track, rig,
                 reprojection, counter, C: int, Kp: int, active):
        self.cfg, self.pf, self.factors = cfg, person_factors, factors
        self.log, self.roster, self.world, self.variables = log, roster, world, variables
        self.camera_track, self.rig, self.reprojection, self.counter = camera_track, rig, reprojection, counter
        self.C, self.Kp, self.active = C, Kp, active

    def insert_segment(self, h, frames, roots, thetas, priors, graph, values, acc=None):
        """Person h's variables and linearised factors of consecutive ``frames`` at the given
        values (root (L,4,4), reduced θ (L,A)), root priors centred on ``priors`` (L,4,4).
        Moving cameras: each frame with its cameras, the camera information into ``acc`` (frame →
        sum; None: not given to the cameras — an entry's frames)."""
        cam = self.camera_track.index
        frames = list(frames)
        point = self.pf.point(h)
        for n, t in enumerate(frames):
            point.insert(K.root(h, t), gtsam.Pose3(roots[n]))
            point.insert(K.theta(h, t), np.asarray(thetas[n], dtype=np.float64))
        pieces = [] if self.world.variable else None
        with_globals = self.world.variable or acc is not None
        for n, t in enumerate(frames):
            self.variables.add(h, t, np.asarray(priors[n], dtype=np.float64), cam, self.world.index)
            cams = self.pf.frame_cams(t)
            z, w = self.log.meas(t, h)
            prev = (roots[n - 1], thetas[n - 1]) if n else None
            terms = self.pf.terms(h, t, priors[n], lambda s: self.variables.has(h, s), point, prev)
            blocks = []
            if np.isfinite(z).any():
                blocks = self.pf.blocks(h, t, cams, z, w, self.cfg.problem.loss, with_globals)
            # moving cameras: each frame's own information, without the root prior (as a streamed frame's)
            info, _ = self.factors.linear(point, terms, blocks, [K.root(h, t), K.theta(h, t)], graph, h,
                                          anchored=self.rig is None, collect=pieces,
                                          extra=self.pf.head_rows(h, t, point, cams))
            if acc is not None:
                self.accumulate(acc, t, info)
            self.reprojection.record(t, blocks, point, z, w)
            values.insert(K.root(h, t), gtsam.Pose3(roots[n]))
            values.insert(K.theta(h, t), np.asarray(thetas[n], dtype=np.float64))
            self.variables.live.append((h, t))
        self.roster.seg_end[h] = frames[-1]
        if pieces:  # the segment's bodies marginalised together, as its batch solve had them
            self.world.accumulate(h, segment_information(pieces, [k for t in frames
                                                                  for k in (K.root(h, t), K.theta(h, t))]))

    def person_step(self, h, t, z, w, cams, graph, values, tp, acc=None):
        """Predict, pre-fit and linearise person h's frame t; add its factors and values (moving
        cameras: its camera information into ``acc``; the detections of cameras whose tracking is
        lost left out, a wearer's head tie given to its lost camera only). ``tp``: seconds in
        (predict, pre-fit, linearise), added to."""
        c0 = time.perf_counter()
        xk, qk = K.root(h, t), K.theta(h, t)
        prior_root, theta = self.predict(h, t)
        self.variables.add(h, t, prior_root, self.camera_track.index, self.world.index)
        point = self.pf.point(h)
        prev = None
        if self.variables.has(h, t - 1):
            row = self.log.row(t - 1)
            prev = (self.log.root[row][h], self.log.theta[row][h][self.active])
        terms = self.pf.terms(h, t, prior_root, lambda s: self.variables.has(h, s), point, prev)
        for s in [s for s, f in ((t - 1, terms.step), (t - 2, terms.pose2)) if f is not None]:
            row = self.log.row(s)
            point.insert(K.root(h, s), gtsam.Pose3(self.log.root[row][h]))
            point.insert(K.theta(h, s), self.log.theta[row][h][self.active])
        point.insert(xk, gtsam.Pose3(prior_root))
        point.insert(qk, theta)
        lost_wearer = False
        if self.rig is not None and self.rig.lost.any():
            z, w = z.copy(), w.copy()
            z[self.rig.lost], w[self.rig.lost] = np.nan, 0.0
            lost_wearer = h in self.rig.worn and bool(self.rig.lost[self.rig.worn[h]])
        blocks = []
        if np.isfinite(z).any():
            blocks = self.pf.blocks(h, t, cams, z, w, PREFIT_LOSS, self.world.variable or self.rig is not None)
            if self.cfg.reinit_px > 0:
                self.maybe_reinit(blocks[0].projector, h, t, point, z, w, cams)
        c1 = time.perf_counter()
        self.factors.prefit(point, terms, blocks[:1], (xk, qk), h)   # the head tie enters the linearisation
        c2 = time.perf_counter()
        for b in blocks:
            b.loss = self.cfg.problem.loss   # the same residual models with the graph's loss
        extra = self.pf.head_rows(h, t, point, cams)
        infos = self.factors.linear(point, terms, blocks, [xk, qk], graph, h, extra=None if lost_wearer else extra)
        if acc is None:
            self.world.accumulate(h, infos)
        else:
            if lost_wearer:
                infos = self.factors.information(point, terms, blocks, h, extra)
            self.accumulate(acc, t, infos[0])
        self.reprojection.record(t, blocks, point, z, w)
        values.insert(xk, point.atPose3(xk))
        values.insert(qk, point.atVector(qk))
        self.variables.live.append((h, t))
        self.roster.seg_end[h] = t
        tp[0] += c1 - c0
        tp[1] += c2 - c1
        tp[2] += time.perf_counter() - c2

    def predict(self, h: int, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Constant-velocity prediction of frame t (root (4,4), reduced θ (A,)) from the estimates
        of t−1 and t−2 as returned (filtered; deterministic and free of iSAM2 queries)."""
        n = self.log.row(t)
        p1, q1 = self.log.root[n - 1][h], self.log.theta[n - 1][h][self.active]
        if not self.variables.has(h, t - 2):
            return p1.copy(), q1.copy()
        p2, q2 = self.log.root[n - 2][h], self.log.theta[n - 2][h][self.active]
        R1, R2 = p1[:3, :3], p2[:3, :3]
        T = np.eye(4)
        # project onto SO(3): the error of R1·R2ᵀ·R1 would otherwise grow geometrically frame to frame
        T[:3, :3] = gtsam.Rot3.ClosestTo(R1 @ R2.T @ R1).matrix()
        T[:3, 3] = 2.0 * p1[:3, 3] - p2[:3, 3]
        return T, 2.0 * q1 - q2

    def maybe_reinit(self, proj, h, t, point, z, w, cams):
        """Re-fit frame t of person h to its own detections when the prediction is far off
        (see ``OnlineConfig.reinit_px``); updates ``point`` in place."""
        xk, qk = K.root(h, t), K.theta(h, t)
        uvp, valid, _ = proj(point, t, True)  # with Jacobians: the cache then serves the pre-fit
        zz, ww = z.reshape(-1, 2), w.reshape(-1)
        seen = np.isfinite(zz).all(-1) & (ww > 0) & np.asarray(valid, bool)
        views = (seen.reshape(self.C, self.Kp).sum(1) >= MIN_VIEW_KEYPOINTS).sum()
        if views < 2 or np.median(np.linalg.norm(uvp[seen] - zz[seen], axis=1)) <= self.cfg.reinit_px:
            return
        root = point.atPose3(xk).matrix()
        g = gtsam.NonlinearFactorGraph()
        for f in self.pf.nonlinear(h, t, root, cams, z, w, PREFIT_LOSS, has=lambda s: False):
            g.add(f)
        v0 = gtsam.Values()
        v0.insert(xk, point.atPose3(xk))
        v0.insert(qk, point.atVector(qk))
        order = gtsam.Ordering()
        order.push_back(xk)
        order.push_back(qk)
        fit, _ = levenberg_marquardt(g, v0, order, REINIT_ITERATIONS, 1e-4)
        self.counter["reinit"] += 1
        log.info("online: frame %d person %d re-fitted to its detections (prediction off)", t, h)
        point.update(xk, fit.atPose3(xk))
        point.update(qk, fit.atVector(qk))

    def camera_information(self, t: int, acc, cams, graph) -> None:
        """The people's camera information of frame t (their sum (S, s, f) at cameras ``cams``
        (C,4,4)) as one HessianFactor over the frame's camera keys."""
        if acc is None:
            return
        keys = [K.camera(i, t) for i in range(self.C)]
        point = gtsam.Values()
        for i, k in enumerate(keys):
            point.insert(k, gtsam.Pose3(cams[i]))
        graph.add(gtsam.LinearContainerFactor(hessian_factor(keys, [6] * self.C, *acc), point))

    @staticmethod
    def accumulate(acc: dict, t: int, info) -> None:
        """Add one person's camera information ``info`` (S, s, f) of frame t to ``acc``."""
        if info is None:
            return
        if t not in acc:
            acc[t] = [info[0].copy(), info[1].copy(), info[2]]
        else:
            acc[t][0] += info[0]
            acc[t][1] += info[1]
            acc[t][2] += info[2]

    def gravity(self, t: int) -> np.ndarray:
        """(C,3) frame t's IMU gravity readings (NaN rows: none)."""
        g = self.log.cue(t).gravity
        return np.full((self.C, 3), np.nan) if g is None else g

    def set_history(self, h, frames, roots, thetas_reduced) -> None:
        """Person h's returned estimates of ``frames``: roots (L,4,4), reduced θ (L,A), and their
        joints (forward kinematics) into the log."""
        frames = list(frames)
        full = np.zeros((len(frames), N_THETA))
        full[:, self.active] = thetas_reduced
        roots = np.ascontiguousarray(roots, dtype=np.float64)
        joints = self.roster.joint_kernels[h].forward_kinematics(roots, full).joints
        self.log.set_history(h, frames, roots, full, joints)


__all__ = ["FrameUpdate"]

"""One person-frame's factors with the frame's cues, at the current global constants.

Person h in frame t (world z up, metres; poses ``w_T_root``, cameras ``w_T_c`` (C,4,4); θ
reduced to the A active entries, radians; keypoints in pixels): the groups of
:meth:`.frames.FrameFactors.terms` — root prior, smoothness, the body regressor's θ (the views'
mean), contact of t and t−1, the floor, the world's units — and the keypoint block over every
camera. The global variables (β, floor, Sim(3)) enter at the constants frame t was linearised
with (:meth:`.world.GlobalVariables.constants`); moving cameras add a wearer's head tie
(:meth:`.moving.MovingRig.head_rows`).
"""

from __future__ import annotations

import gtsam
import numpy as np

from trophies_graph import keys as K
from trophies_graph.body.kinematics import prepare_body
from trophies_graph.graph.groups import view_mean_theta
from trophies_graph.solvers.online.frames import held


class PersonFactors:
    """Person-frames' factors of a stream: ``problem`` (ProblemConfig), ``model`` and ``layout``,
    ``active`` θ indices, ``factors`` (:class:`.frames.FrameFactors`) and the stream's state they
    read — ``log``, ``roster``, ``world``, ``variables`` (:class:`.variables.FrameVariables`),
    ``camera_track``, ``rig`` (moving cameras, else None)."""

    def __init__(self, problem, model, layout: str, active, factors, log, roster, world, variables,
                 camera_track, rig, C: int):
        self.problem, self.model, self.layout, self.active = problem, model, layout, active
        self.factors, self.log, self.roster, self.world = factors, log, roster, world
        self.variables, self.camera_track, self.rig, self.C = variables, camera_track, rig, C

    def frame_cams(self, t: int) -> np.ndarray:
        """(C,4,4) the cameras person-frames of frame t are linearised with: the current set
        (static), or that frame's in the camera history (moving)."""
        if self.rig is None:
            return self.camera_track.current
        return self.variables.cam_hist[self.log.row(t)]

    def point(self, h: int, t: int | None = None) -> gtsam.Values:
        """A linearisation point holding person h's global constants (β, floor, Sim(3)): those
        frame ``t`` was linearised with, default the current ones."""
        return self.world.constants(h, self.variables.globals_index.get((h, t)) if t is not None else None)

    def blocks(self, h, t, cams, z, w, loss: str, with_globals: bool, betas=None) -> list:
        """Person h's keypoint blocks of frame t at cameras ``cams`` (C,4,4), detections ``z``
        (C,K,2) with weights ``w`` (C,K); β the roster's, or ``betas``."""
        body = self.roster.bodies[h] if betas is None else prepare_body(self.model, self.layout, betas)
        proj = self.factors.projector(body, h, t, cams)
        return self.factors.blocks(h, t, proj, z, w, loss, with_globals)

    def terms(self, h: int, t: int, prior_root, has, point=None, prev=None):
        """Person h's terms of frame t (:meth:`FrameFactors.terms`) with the frame's cues: the
        regressor's θ views, contact of t and t−1, the floor and the units of the world (their
        values at ``point``, default the current constants); ``prev``: frame t−1's (root, reduced
        θ) the planted feet are held at."""
        cue = self.log.cue(t)
        regressed = None
        if cue.body is not None and self.problem.body_prior:
            present = cue.body_present()[:, h]
            if present.any():
                regressed = view_mean_theta(cue.body["theta"][:, h], cue.body["theta_sigma"][:, h], present)
        contact = None if cue.contact is None else cue.contact[h]
        cue_prev = self.log.cue(t - 1) if t - 1 >= self.log.first else None
        contact_prev = None if cue_prev is None or cue_prev.contact is None else cue_prev.contact[h]
        detected = bool(np.isfinite(self.log.meas(t, h)[0]).any())
        return self.factors.terms(h, t, prior_root, has, regressed, contact, contact_prev, detected,
                                  self.world.plane is not None, self.world.units(h), self.roster.bodies[h], prev,
                                  self.point(h, t) if point is None else point)

    def nonlinear(self, h: int, t: int, prior_root, cams, z=None, w=None, loss=None, has=None,
                  hold_past: bool = False) -> list:
        """Person h's factors of frame t as a gtsam graph holds them (the estimator's
        ``nonlinear_factors``), the global variables held at their constants (cameras ``cams``
        (C,4,4) and β in the projector; β, floor and Sim(3) held, :func:`.frames.held`).
        ``has(s)``: frame s has variables (default: those of the stream). ``hold_past``: the
        planted feet with frame t−1 held at its returned estimate, as the stream linearises them."""
        terms = self.terms(h, t, prior_root, has or (lambda s: self.variables.has(h, s)))
        constants = self.point(h, t)
        block = None
        if z is not None and np.isfinite(z).any():
            block = self.blocks(h, t, cams, z, w, loss or self.problem.loss, False,
                                np.asarray(constants.atVector(K.shape(h))))[0]
        out = [held(f, constants, self.factors.dims) for f in self.factors.nonlinear(terms, block)]
        if hold_past and "pair" in terms.exact:
            past = self.point(h, t)
            row = self.log.row(t - 1)
            past.insert(K.root(h, t - 1), gtsam.Pose3(self.log.root[row][h]))
            past.insert(K.theta(h, t - 1), self.log.theta[row][h][self.active])
            pair = held(terms.exact["pair"](), past, self.factors.dims)
            out = [f for f in out if not (K.theta(h, t - 1) in f.keys() and K.root(h, t - 1) in f.keys()
                                          and K.theta(h, t) in f.keys())] + [pair]
        return out

    def head_rows(self, h: int, t: int, point, cams):
        """Person h's head tie in frame t (moving cameras it wears): (Jb, Jc (6, 6C), r), or None."""
        if self.rig is None:
            return None
        rows = self.rig.head_rows(h, t, self.roster.joint_kernels[h], point, cams[self.rig.worn[h]]
                                  if h in self.rig.worn else None)
        if rows is None:
            return None
        Jb, Jc1, r, i = rows
        Jc = np.zeros((6, 6 * self.C))
        Jc[:, 6 * i:6 * i + 6] = Jc1
        return Jb, Jc, r


__all__ = ["PersonFactors"]

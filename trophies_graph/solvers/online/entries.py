"""People entering and leaving the stream after the warm-up.

An untracked person with ``entry_frames`` good frames among the last 3 × ``entry_frames`` enters:
a new one is solved like the warm-up over those frames (:func:`.people.solve_window`, cameras
constants, β a variable); a returning one (or any new one with moving cameras) keeps its β — a
skeleton fit, then LM over the online graph's factors of the frames — and the frames are
inserted into iSAM2 at the solution. A person undetected for more than ``lost_frames`` gets no
more variables and its coasted frames are marked absent. A failed entry solve is logged and
retried ``entry_frames`` later. Shapes: L entry frames, C cameras, A active θ entries; world z
up, metres.
"""

from __future__ import annotations

import logging

import gtsam
import numpy as np

from trophies_graph import keys as K
from trophies_graph.body.model import N_THETA
from trophies_graph.init import initialize_people
from trophies_graph.session import Session
from trophies_graph.solvers.lm import levenberg_marquardt
from trophies_graph.solvers.online.config import ENTRY_ITERATIONS
from trophies_graph.solvers.online.moving import window_cameras
from trophies_graph.solvers.online.people import SOLVE_ERRORS, solve_window

log = logging.getLogger(__name__)


class PeopleEntries:
    """Entries and losses of the stream's people: ``cfg`` (OnlineConfig), ``model``, the
    stream's ``cameras`` (CameraInfo tuple), ``people`` (ids) and ``layout``; the state it
    changes — ``log``, ``roster``, ``counter`` —, the ``active`` θ indices and the collaborators it calls:
    ``person_factors``, ``update`` (:class:`.update.FrameUpdate`), ``window_session`` (log rows,
    people → Session)."""

    def __init__(self, cfg, model, cameras, people, layout: str, active, log, roster, camera_track, rig,
                 person_factors, update, counter, window_session):
        self.cfg, self.model, self.cameras, self.people, self.layout = cfg, model, cameras, people, layout
        self.active = active
        self.log, self.roster, self.camera_track, self.rig = log, roster, camera_track, rig
        self.pf, self.update, self.counter, self.window_session = person_factors, update, counter, window_session

    def lose(self, h: int, t: int):
        """Person h undetected for more than ``lost_frames``: no variables from frame t on; its
        coasted frames since the last detection are marked absent."""
        ro, first = self.roster, self.log.first
        ro.tracked[h] = False
        for s in range(int(ro.last_seen[h]) + 1, min(t, first + len(self.log.present))):
            self.log.present[s - first][h] = False
        self.counter["lost"] += 1
        log.info("online: person %d lost at frame %d (undetected since frame %d)", h, t, ro.last_seen[h])

    def enter_people(self, t: int, smoother):
        """Initialise every untracked person with ``entry_frames`` good frames in the recent window."""
        E, ro, first = self.cfg.entry_frames, self.roster, self.log.first
        for h in np.flatnonzero(~ro.tracked):
            if not self.log.good[t - first][h] or t < ro.retry[h]:
                continue
            lo = max(first, t - 3 * E + 1, int(ro.seg_end[h]) + 2)
            good = [s for s in range(lo, t + 1) if self.log.good[s - first][h]]
            if len(good) >= E:
                self.enter(h, range(good[0], t + 1), smoother)

    def enter(self, h: int, frames: range, smoother):
        """Person h's entry over ``frames`` (cameras constants): a new person is solved like the
        warm-up (β a variable); a returning one keeps its β. The frames are then inserted into
        iSAM2 (``smoother``) at the solution."""
        ro = self.roster
        frames = list(frames)
        n0 = frames[0] - self.log.first
        uv, conf = self.log.window(slice(n0, n0 + len(frames)), [h])
        cams = self.camera_track.current if self.rig is None else np.stack([self.pf.frame_cams(s) for s in frames])
        try:
            if ro.shape_known[h] or self.rig is not None:
                roots, thetas, prior = self.refit_known_shape(h, frames, uv, conf, cams)
            else:
                sol = solve_window(self.window_session(slice(n0, n0 + len(frames)), [h]), self.model, self.cfg, cams)
                ro.set_shape(h, sol["betas"][0])
                roots, thetas, prior = sol["roots"][0], sol["thetas"][0], sol["prior"][0]
        except SOLVE_ERRORS as exc:
            ro.retry[h] = frames[-1] + self.cfg.entry_frames
            log.warning("online: person %d could not be initialised over frames %d–%d (%s); retrying later",
                        h, frames[0], frames[-1], exc)
            return
        if self.rig is not None and h in self.rig.worn:
            self.learn_offset(h, frames, roots, thetas, cams[:, self.rig.worn[h]])
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        self.update.insert_segment(h, frames, roots, thetas, prior, graph, values)
        smoother.update(graph, values)
        self.update.set_history(h, frames, roots, thetas)
        ro.tracked[h] = True
        ro.last_seen[h] = max(s for s in frames if self.log.seen(h, s))
        self.counter["entries"] += 1
        log.info("online: person %d entered at frame %d (initialised over frames %d–%d)", h, frames[-1],
                 frames[0], frames[-1])

    def learn_offset(self, h, frames, roots, thetas, cams):
        """The head-to-camera offset of the camera h wears from its entry frames (if not known):
        roots (L,4,4), reduced θ (L,A), the worn camera's poses ``cams`` (L,4,4)."""
        if self.rig.head is None:
            return
        full = np.zeros((len(frames), N_THETA))
        full[:, self.active] = thetas
        fk = self.roster.joint_kernels[h].forward_kinematics(np.ascontiguousarray(roots), full)
        G = np.tile(np.eye(4), (len(frames), 1, 1))
        G[:, :3, :3], G[:, :3, 3] = fk.rotations[:, self.rig.head], fk.joints[:, self.rig.head]
        self.rig.learn_offset(h, G, cams)

    def refit_known_shape(self, h, frames, uv, conf, cams):
        """Returning person h (or any new one with moving cameras, ``cams`` (L,C,4,4)): skeleton
        fit with its β fixed (a new person's fitted), then LM over the online graph's factors of
        ``frames``; (roots (L,4,4), reduced θ (L,A), root prior centres (L,4,4))."""
        known = self.roster.shape_known[h]
        cameras = self.cameras
        if self.rig is not None:
            n0 = self.log.row(frames[0])
            cameras = window_cameras(self.cameras, frames[0], len(frames), np.stack(self.log.slam[n0:n0 + len(frames)]),
                                     self.log.gravity_rows(slice(n0, n0 + len(frames))), [self.people[h]])
        sub = Session(cameras, (self.people[h],), self.layout, uv, conf)
        opts = {"betas": self.roster.betas[h], "fit_betas": False} if known else None
        person = initialize_people(sub, self.model, cams, fit_options=opts)[0]
        if not known:
            self.roster.set_shape(h, person.betas)
        roots0, th0 = np.asarray(person.w_T_root), np.asarray(person.theta)[:, self.active]
        g, v, order = gtsam.NonlinearFactorGraph(), gtsam.Values(), gtsam.Ordering()
        for n, t in enumerate(frames):
            z, w = self.log.meas(t, h)
            cam_t = cams if cams.ndim == 3 else cams[n]
            for f in self.pf.nonlinear(h, t, roots0[n], cam_t, z, w, has=lambda s: s >= frames[0]):
                g.add(f)
            v.insert(K.root(h, t), gtsam.Pose3(roots0[n]))
            v.insert(K.theta(h, t), th0[n])
            order.push_back(K.root(h, t))
            order.push_back(K.theta(h, t))
        fit, _ = levenberg_marquardt(g, v, order, ENTRY_ITERATIONS)
        roots = np.stack([fit.atPose3(K.root(h, t)).matrix() for t in frames])
        thetas = np.stack([np.asarray(fit.atVector(K.theta(h, t))) for t in frames])
        return roots, thetas, roots0


__all__ = ["PeopleEntries"]

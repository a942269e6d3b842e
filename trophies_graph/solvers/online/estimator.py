"""Online estimation with iSAM2: one update per frame, static camera rigs or moving cameras.

Frames: world (z up, metres), poses ``w_T_root`` / ``w_T_c``; θ in rad (axis-angle per joint,
parent frame); pixels for keypoints. Shapes: C cameras, H people, K keypoints, J joints, A the
active θ entries. The measurements behind each choice are in ``docs/ONLINE.md``.

Life of a stream (:class:`OnlineEstimator`):

1. **Warm-up**: the first ``warmup`` frames from the first one where somebody is seen by two
   views are buffered (``add_frame`` returns None) and solved as the batch solve would
   (:func:`.people.solve_window`: the log's rows as a session with every cue), for the people
   with ``entry_frames`` good frames in it.
2. **Global variables** (:mod:`.world`): static cameras "variable" (a periodic camera step,
   their information re-expressed at one point by the adjoint, :mod:`.cameras`) or "frozen"
   (the warm-up's); every person's β (``shapes`` "variable": with the body regressor's β prior
   over every view so far; or "frozen"); up to scale the world's Sim(3), depth scales and scene
   points (the batch's world groups) and the floor, whose height follows its own evidence.
   Frames use their current estimate as constants and hand their information (the body
   marginalised) to the camera step. Moving cameras: one pose per camera and frame in iSAM2
   (:mod:`.moving`: SLAM, IMU gravity, keyframes, the people's camera information, a wearer's
   head tie), β frozen.
3. **Per frame**, per tracked person: root and θ predicted at constant velocity, re-fitted to the
   detections when the prediction is ``reinit_px`` off, one Gauss–Newton pre-fit, the frame's
   factors (the batch graph's groups with the frame's cues — the regressor's θ, contact, the
   floor —, :mod:`.frames`) linearised there into native factors, one ``ISAM2.update`` without
   relinearisation; the newest root, θ and joints are returned.
4. **People entering and leaving**: an untracked person with ``entry_frames`` good frames among
   the last 3 × ``entry_frames`` is initialised from its own detections (cameras constants; a
   returning person keeps its β); one undetected for more than ``lost_frames`` gets no more
   variables and its coasted frames are marked absent.
5. **Results**: the returned estimates are a filter; ``finalize()`` gives iSAM2's smoothed
   values (each frame with the cameras it was estimated with), ``finalize(batch=True)`` the
   batch solve of the streamed measurements (every cue); a self-check warns when the recent
   frames' reprojection grows against the warm-up's (:meth:`OnlineEstimator.self_check`,
   ``info`` of the estimates).
6. **Bounded tree**: every ``window`` frames iSAM2 restarts from the exact marginal of what the
   next frames connect to (:mod:`.smoother`).

Faults (no exception escapes ``add_frame`` for these; keypoint arrays of the wrong shape are
an :class:`InputError`): a bad cue (:mod:`.cues`) is skipped for its frame and counted in the
estimates' ``info["skipped"]``; a frame index ≤ the last one is rejected with a warning and the latest
estimate returned with ``accepted=False``; a jump forward inserts the missing frames with no
detections; a missing detection (NaN uv, conf ≤ 0 or NaN) gives zero rows, a frame with nobody no
block at all; a failed warm-up or entry solve (the project's own errors) is logged and retried
later (rig cameras kept for a failed warm-up); a moving camera whose SLAM pose is NaN (tracking
lost) keeps streaming (:mod:`.moving`). Checkpoints: :mod:`.checkpoint` (replayed on resume). A
rig with static and moving cameras together is refused (the batch solve handles it).

This module holds the stream itself (ingest, the order of one frame's steps, restarts, the
public API); the jobs it hands out: :mod:`.warmup` (the warm-up window's solve),
:mod:`.update` (person-frames predicted, pre-fitted, linearised into iSAM2),
:mod:`.person_factors` (one person-frame's factors), :mod:`.entries` (people entering and
leaving), :mod:`.variables` (which person-frames have variables), :mod:`.selfcheck` (the
reprojection self-check), :mod:`.results` (the estimates), :mod:`.windows` (log rows as a
session).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import Iterator, Sequence

import gtsam
import numpy as np

from trophies_graph import keys as K
from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.kinematics import active_theta
from trophies_graph.body.model import N_THETA, BodyModel
from trophies_graph.camera import intrinsics_array
from trophies_graph.errors import InputError
from trophies_graph.estimate import Estimate
from trophies_graph.init.cameras import is_up_to_scale, metric_cameras, resolve_source
from trophies_graph.solvers.online.cameras import CameraTrack
from trophies_graph.solvers.online.checkpoint import load_checkpoint, save_checkpoint
from trophies_graph.solvers.online.config import FrameEstimate, OnlineConfig
from trophies_graph.solvers.online.cues import CueChecker, frame_cues
from trophies_graph.solvers.online.entries import PeopleEntries
from trophies_graph.solvers.online.frames import FrameFactors
from trophies_graph.solvers.online.log import StreamLog
from trophies_graph.solvers.online.moving import MovingRig, frame_inputs
from trophies_graph.solvers.online.people import Roster, WarmUp, check_depth
from trophies_graph.solvers.online.person_factors import PersonFactors
from trophies_graph.solvers.online.results import (
    batch_estimate,
    stream_estimate,
    stream_info,
    warm_start_initialization,
)
from trophies_graph.solvers.online.selfcheck import ReprojectionCheck
from trophies_graph.solvers.online.smoother import Smoother
from trophies_graph.solvers.online.update import FrameUpdate
from trophies_graph.solvers.online.variables import FrameVariables
from trophies_graph.solvers.online.warmup import solve_warmup, start_moving_cameras
from trophies_graph.solvers.online.windows import window_session
from trophies_graph.solvers.online.world import GlobalVariables

log = logging.getLogger(__name__)

class OnlineEstimator:
    """iSAM2 estimate of H people seen by C cameras (all static, or all moving), one frame at a time
    (module docstring).

    ``cameras``: the session's :class:`CameraInfo` tuple (intrinsics, static poses of
    ``config.problem.camera_source``); ``layout``: keypoint layout name; ``people``: person ids
    (the H axis of the measurements, as in the session); ``model``: body model (default built-in).

    Besides the keypoints every frame may bring the front-ends' other cues (:mod:`.cues`: the
    body regressor's views, contact probabilities, IMU gravity, depth views), each entering as
    the batch graph's group of the same name. Up-to-scale cameras (``camera_source`` e.g.
    ``"dust3r"``): the warm-up runs the batch's alignment stage on its window (IMU gravity, the
    bones', the regressor's and the depth's metric scale, the floor from planted feet) and its
    solution — the camera source's Sim(3), the scene, the floor — stays in iSAM2 with the cameras
    and the shapes, refined at every camera step (:mod:`.world`). ``depth``: depth sources known
    up front (the session's ``depth``); each view enters when the stream reaches its frame, as
    if given to ``add_frame`` then (moving cameras: the warm-up window's views only).

    Moving cameras (every camera moving, poses from an up-to-scale source with per-frame
    trajectories, e.g. ``camera_source="dust3r"`` with SLAM): ``add_frame`` also takes each
    frame's trajectory poses ``slam`` (default: the cameras' records), :attr:`rig` is their
    :class:`~.moving.MovingRig` and every returned estimate holds the frame's cameras.
    """

    def __init__(self, cameras, layout: str, people: Sequence[str], model: BodyModel | None = None,
                 config: OnlineConfig | None = None, depth: Sequence = ()):
        self.cameras = tuple(cameras)
        self.layout, self.people = layout, tuple(people)
        self.model = model or BuiltinBody()
        self.cfg = config or OnlineConfig()
        moving = not all(bool(c.static) for c in self.cameras)
        # moving cameras' depth: the warm-up window's views (the stream's depth cues are static cameras')
        self.moving_depth = tuple(depth) if moving else ()
        self.depth = () if moving else check_depth(depth, self.cameras)
        self.C, self.H = len(self.cameras), len(self.people)
        self.Kp = len(self.model.keypoints(layout).names)
        self.J = len(self.model.joint_names)
        self.intr = np.ascontiguousarray(intrinsics_array([c.intrinsics for c in self.cameras]))
        self.active = active_theta(self.model, layout)
        self.A = len(self.active)
        self.source = resolve_source(self.cameras, self.cfg.problem.camera_source)
        self.up_to_scale = is_up_to_scale(self.cameras, self.source)
        self.rig = None
        if moving:
            if not self.up_to_scale:
                raise InputError("online with moving cameras: their poses come from an up-to-scale camera source "
                                 "with per-frame trajectories (e.g. camera_source='dust3r' and 'slam'), placed by "
                                 "the warm-up's alignment stage")
            if self.cfg.cameras != "variable":
                raise InputError("online with moving cameras: they are variables per frame; cameras='frozen' is "
                                 "for static rigs")
            self.rig = MovingRig(self.cameras, self.people, self.model, self.cfg.problem, self.active)
        if self.up_to_scale:  # placed in the metric world by the warm-up's alignment stage
            self.measured, self.cam_sigmas = None, None
        else:
            self.measured, self.cam_sigmas = metric_cameras(self.cameras, self.source)
        self.counter = {"kernel_calls": 0, "factors_added": 0, "updates": 0, "reinit": 0, "entries": 0,
                        "lost": 0, "camera_steps": 0, "restarts": 0}
        self.factors = FrameFactors(self.cfg.problem, self.model, layout, self.intr, self.active, self.counter)
        self.log = StreamLog(self.H, self.J, self.C if moving else None)
        self.roster = Roster(self.H, self.model, layout)
        self.camera_track = CameraTrack(self.C, self.cfg.cameras == "variable" and self.rig is None)
        # moving cameras: β held (the frames' information goes to their own cameras, module docstring)
        self.world = GlobalVariables(dataclasses.replace(self.cfg, shapes="frozen") if moving else self.cfg,
                                     self.model, self.cameras, self.H, self.camera_track)
        self.checker = CueChecker(self.cameras, self.people, self.Kp, self.model)
        for n, d in enumerate(self.depth):
            self.checker.source_index(-1, d)
        self.smoother: Smoother | None = None
        self.warm: WarmUp | None = None
        self._ws: int | None = None    # log row of the warm-up window's first frame (first good detection)
        self._latest: FrameEstimate | None = None
        self.variables = FrameVariables()
        self.reprojection = ReprojectionCheck(self.cfg)
        # per frame after warm-up: seconds in (predict, prefit, linearise, iSAM2 update, cameras, estimate)
        self.timing: list[tuple[float, ...]] = []
        self.person_factors = PersonFactors(self.cfg.problem, self.model, layout, self.active, self.factors, self.log,
                                            self.roster, self.world, self.variables, self.camera_track, self.rig,
                                            self.C)
        self.frame_update = FrameUpdate(self.cfg, self.person_factors, self.factors, self.log, self.roster, self.world,
                                        self.variables, self.camera_track, self.rig, self.reprojection, self.counter,
                                        self.C, self.Kp, self.active)
        self.entries = PeopleEntries(self.cfg, self.model, self.cameras, self.people, layout, self.active, self.log,
                                     self.roster, self.camera_track, self.rig, self.person_factors, self.frame_update,
                                     self.counter, self._window_session)

    @classmethod
    def from_session(cls, session, model: BodyModel | None = None, config: OnlineConfig | None = None):
        """An estimator for the cameras, layout and people of ``session``."""
        return cls(session.cameras, session.layout, session.people, model, config, depth=session.depth)

    # ------------------------------------------------------------------ public API
    @property
    def warmed_up(self) -> bool:
        return self.warm is not None

    @property
    def isam(self) -> gtsam.ISAM2:
        """The current ISAM2 (replaced at every restart); None before the warm-up."""
        return None if self.smoother is None else self.smoother.isam

    @property
    def first(self) -> int | None:
        return self.log.first

    @property
    def last(self) -> int:
        return self.log.last

    @property
    def reprojection_px(self) -> dict[int, float]:
        """Frame → median reprojection (pixels) at its linearisation point (the self-check's input)."""
        return self.reprojection.reprojection_px

    @property
    def warnings(self) -> list[dict]:
        """The self-check's warnings: {"frame", "recent_px", "warmup_px", "ratio"}."""
        return self.reprojection.warnings

    @property
    def _vars(self) -> dict:
        """Person-frame (h, t) → (root prior centre (4,4), camera set index) (:mod:`.variables`)."""
        return self.variables.priors

    def add_frame(self, t: int, uv, conf, body=None, contact=None, gravity=None, depth=None,
                  slam=None) -> FrameEstimate | None:
        """Feed frame ``t``: ``uv`` (C,H,K,2) pixels (NaN = missing), ``conf`` (C,H,K) in [0,1]
        and optionally the frame's other cues as the session holds them (:mod:`.cues`): ``body``
        the body regressor's views (person id → per-view arrays), ``contact`` (H,K)
        probabilities, ``gravity`` (C,3) IMU readings, ``depth`` DepthSource records with a view of
        frame t. A bad cue is skipped for the frame and counted (``skipped``), never raised.
        Moving cameras also ``slam`` (C,4,4): their trajectory poses of frame t (each in its own
        frame, up to scale; NaN = tracking lost; a wrong shape is an :class:`InputError`); None
        takes them — and a missing ``gravity`` — from the cameras' records (:func:`.moving.frame_inputs`).

        Returns the estimate of frame t right after its update, ``None`` while the warm-up
        buffer is filling, or the latest estimate with ``accepted=False`` for a rejected frame.
        """
        t0 = time.perf_counter()
        uv, conf = self._sanitize(uv, conf)
        slam = self._sanitize_slam(int(t), slam)
        t = int(t)
        if self.log.first is None:
            self.log.first = t
        if t <= self.last:
            log.warning("online: frame %d rejected (last frame is %d): out of order or repeated", t, self.last)
            if self._latest is None:
                return None
            return dataclasses.replace(self._latest, accepted=False, update_ms=1e3 * (time.perf_counter() - t0))
        if t > self.last + 1 and self.last >= 0:
            log.warning("online: frames %d–%d missing; inserted with no detections", self.last + 1, t - 1)
            for s in range(self.last + 1, t):
                self._ingest(s, np.full_like(uv, np.nan), np.zeros_like(conf), self._cues(s),
                             self._sanitize_slam(s, None))
        est = self._ingest(t, uv, conf, self._cues(t, body, contact, gravity, depth), slam)
        if est is not None:
            est.update_ms = 1e3 * (time.perf_counter() - t0)
            self._latest = est
        return est

    def _cues(self, t: int, body=None, contact=None, gravity=None, depth=None):
        """Frame t's checked cues, with the views of the depth sources given up front (moving
        cameras: the IMU gravity of the cameras' records when none is given)."""
        if self.rig is not None and gravity is None:
            gravity = frame_inputs(self.cameras, t)[1]
            gravity = None if np.isnan(gravity).all() else gravity
        cues = self.checker.check(t, body, contact, gravity, depth)
        have = {v.source for v in cues.depth}
        for rec in self.depth:
            v = self.checker.depth_view(t, rec)
            if v is not None and v.source not in have:
                cues.depth.append(v)
        return cues

    @property
    def skipped(self) -> dict:
        """Counts of the cues skipped so far, per reason (:mod:`.cues`)."""
        return dict(self.checker.skipped)

    def stream(self, session, frames=None) -> Iterator[FrameEstimate | None]:
        """Feed the frames of ``session`` (default all, in order) with their cues
        (:func:`.cues.frame_cues`; the session's depth is the estimator's own when made by
        :meth:`from_session`); yields each add_frame result."""
        frames = range(session.n_frames) if frames is None else frames
        for t in frames:
            slam = frame_inputs(session.cameras, t)[0] if self.rig is not None else None
            yield self.add_frame(t, session.uv[:, t], session.conf[:, t], **frame_cues(session, t), slam=slam)

    def frame_count(self) -> int:
        return self.log.frame_count()

    def history(self) -> dict:
        """Per-frame estimates as returned, for the frames after warm-up (warm-up frames and a
        person's entry frames: their batch values; coasted frames of a person then declared lost:
        absent): ``w_T_root`` (T,H,4,4), ``theta`` (T,H,69), ``joints`` (T,H,J,3) (NaN where
        absent), ``present`` (T,H)."""
        return self.log.history()

    def frozen_cameras(self) -> np.ndarray:
        """(C,4,4) cameras used by new frames (the latest camera step's estimate when variable)."""
        if self.camera_track.sets:
            return self.camera_track.current.copy()
        if self.measured is None:
            raise InputError("online: the cameras come from an up-to-scale source and are placed by the "
                             "warm-up; there are no metric cameras before it")
        return self.measured.copy()

    def frame_cameras(self, t: int) -> np.ndarray:
        """(C,4,4) the cameras frame ``t``'s factors were linearised with (the latest for frames
        without people; moving cameras: frame t's prediction, as returned after its update)."""
        if self.rig is not None:
            return self.variables.cam_hist[self.log.row(t)].copy()
        return self.camera_track.sets[self.variables.camera_set_of(t)].copy()

    # ------------------------------------------------------------------ ingest
    def _sanitize(self, uv, conf):
        uv = np.array(uv, dtype=np.float64)
        conf = np.array(conf, dtype=np.float64)
        if uv.shape != (self.C, self.H, self.Kp, 2):
            raise InputError(f"add_frame uv: expected shape (C,H,K,2) = {(self.C, self.H, self.Kp, 2)}, got {uv.shape}")
        if conf.shape != (self.C, self.H, self.Kp):
            raise InputError(f"add_frame conf: expected shape (C,H,K) = {(self.C, self.H, self.Kp)}, got {conf.shape}")
        bad = ~np.isfinite(uv).all(-1) | ~np.isfinite(conf) | (conf <= 0)
        uv[bad] = np.nan
        conf = np.where(bad, 0.0, np.clip(conf, 0.0, 1.0))
        return uv, conf

    def _sanitize_slam(self, t: int, slam):
        """Frame t's trajectory poses (C,4,4) for moving cameras (NaN rows: lost), None for static."""
        if self.rig is None:
            return None
        slam = frame_inputs(self.cameras, t)[0] if slam is None else np.array(slam, dtype=np.float64)
        if slam.shape != (self.C, 4, 4):
            raise InputError(f"add_frame slam: expected shape (C,4,4) = {(self.C, 4, 4)}, got {slam.shape}")
        slam[~np.isfinite(slam).all(axis=(1, 2))] = np.nan
        return slam

    def _ingest(self, t: int, uv, conf, cues=None, slam=None):
        self.log.append(t, uv, conf, cues, slam)
        if self.warm is None:
            if self._ws is None and self.log.good[-1].any():
                self._ws = len(self.log) - 1
            if self._ws is None or len(self.log) - self._ws < self.cfg.warmup:
                return None
            self.warm, self._ws = solve_warmup(self.log, self._ws, self.cfg, self.model, self.measured,
                                               self.up_to_scale, self.H, self.A, self._window_session)
            if self.warm is None:
                return None
            self._start()
            self.entries.enter_people(t, self.smoother)
            return self._frame_estimate(t)
        return self._step(t, uv, conf)

    def _window_session(self, rows: slice, people):
        """Log rows ``rows`` of the people ``people`` (indices) as a session with every cue
        (:func:`.windows.window_session`)."""
        return window_session(self.log, rows, people, self.cameras, self.layout, self.people, self.checker.sources,
                              self.model.name, self.rig is not None, self.moving_depth)

    # ------------------------------------------------------------------ warm-up result → iSAM2
    def _start(self):
        """Make iSAM2 from the warm-up result (deterministic in ``self.warm`` and the log): the
        cameras, the global component (:mod:`.world`: shapes, floor, world) and the warm-up frames."""
        w, up = self.warm, self.frame_update
        self.smoother = Smoother(self.counter)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        self.camera_track.start(w.cams, self.measured, self.cam_sigmas, graph, values)
        W = self.cfg.warmup
        window = None
        if w.world is not None and self.rig is None:
            window = self._window_session(slice(w.start, w.start + W), np.flatnonzero(w.part))
        self.world.start(graph, values, w, window, self.log, w.betas)
        self.factors.parts = self.world.person_parts()
        if self.rig is not None:   # a person-frame's global columns: the frame's own cameras
            self.factors.parts = (True, False, False, False)
        self.factors.floor_plane = self.world.plane is not None
        frames = range(self.first + w.start, self.first + w.start + W)
        acc = None
        if self.rig is not None:   # the accumulators of the people's camera information per frame
            self.variables.cam_hist = start_moving_cameras(self.rig, self.cfg.problem, self.log, w, frames, graph,
                                                           values, up.gravity)
            self.variables.cam_lin = [c.copy() for c in self.variables.cam_hist]
            acc = {}
        for h in np.flatnonzero(w.part):
            self.roster.set_shape(h, w.betas[h])
            up.insert_segment(h, frames, w.roots[h], w.thetas[h], w.prior[h], graph, values, acc)
        if acc is not None:
            for n, t in enumerate(frames):
                up.camera_information(t, acc.get(t), w.cam_frames[n], graph)
        for _ in range(len(self.log)):
            self.log.append_history()
        for h in np.flatnonzero(w.part):
            up.set_history(h, frames, w.roots[h], w.thetas[h])
        self.smoother.update(graph, values)
        self.reprojection.close_all()
        self.variables.restart_at = self.last
        if self.world.variable:
            self._camera_step(self.last, force=True)
        ro = self.roster
        for h in np.flatnonzero(w.part):
            ro.tracked[h] = True
            seen = [s for s in frames if self.log.seen(h, s)]
            ro.last_seen[h] = seen[-1]
            for s in range(frames[0], seen[0]):
                self.log.present[s - self.first][h] = False
            if self.last - ro.last_seen[h] > self.cfg.lost_frames:
                self.entries.lose(h, self.last + 1)

    # ------------------------------------------------------------------ per frame
    def _step(self, t: int, uv, conf) -> FrameEstimate:
        """One frame after the warm-up: (moving cameras: predicted from SLAM) every tracked
        person's factors (:meth:`.update.FrameUpdate.person_step`), one iSAM2 update, the camera
        step when due, the returned estimates, entries, the self-check, a restart when due."""
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        tp = [0.0, 0.0, 0.0]
        acc = None
        var, up = self.variables, self.frame_update
        if self.rig is None:
            cams = self.camera_track.current
        else:   # the predicted cameras: constants of the bodies' factors, initial values of the frame's
            n = self.log.row(t)
            cams, rel = self.rig.predict(self.log.slam[n - 1], self.log.slam[n], var.cam_hist[n - 1],
                                         var.cam_hist[n - 2] if n >= 2 else None)
            self.rig.track_status(t, rel)
            var.cam_hist.append(cams)
            var.cam_lin.append(cams)
            acc = {}
        ro = self.roster
        for h in np.flatnonzero(ro.tracked):
            if self.log.seen(h, t):
                ro.last_seen[h] = t
            elif t - ro.last_seen[h] > self.cfg.lost_frames:
                self.entries.lose(h, t)
                continue
            up.person_step(h, t, uv[:, h], conf[:, h], cams, graph, values, tp, acc)
        if self.rig is not None:
            for i in range(self.C):
                values.insert(K.camera(i, t), gtsam.Pose3(cams[i]))
            self.rig.camera_factors(t, rel, up.gravity(t), var.cam_lin[n - 1], cams, graph)
            up.camera_information(t, acc.get(t), cams, graph)
        c1 = time.perf_counter()
        self.smoother.update(graph, values)
        c2 = time.perf_counter()
        if self.world.variable and t - self.camera_track.step_at >= self.cfg.camera_every:
            self._camera_step(t)
        c3 = time.perf_counter()
        self.log.append_history()
        if self.rig is not None:
            var.cam_hist[-1] = np.stack([self.isam.calculateEstimatePose3(K.camera(i, t)).matrix()
                                         for i in range(self.C)])
            self.rig.scale = np.exp([float(self.isam.calculateEstimateVector(K.trajectory_scale(i))[0])
                                     for i in range(self.C)])
        for h in np.flatnonzero(ro.tracked):
            root = self.isam.calculateEstimatePose3(K.root(h, t)).matrix()
            theta = np.asarray(self.isam.calculateEstimateVector(K.theta(h, t)))
            up.set_history(h, [t], root[None], theta[None])
        self.entries.enter_people(t, self.smoother)
        self.reprojection.check(t, self.first + self.warm.start, self.last)
        if self.cfg.window is not None and t - var.restart_at >= self.cfg.window:
            self._restart()
        out = self._frame_estimate(t)
        self.timing.append((tp[0], tp[1], tp[2], c2 - c1, c3 - c2, time.perf_counter() - c3))
        return out

    def _restart(self):
        """A new ISAM2 holding only what the next frames connect to — per tracked person the
        roots of the last two frames and θ of the last one; moving cameras those of the last frame
        and the trajectories' scales — with the old one's exact marginal on them, and the global
        component (static cameras, shapes, world) carried as it is; the other variables keep
        their current estimate (:meth:`current_values`)."""
        t = self.last
        lp = self.isam.getLinearizationPoint()
        groups = [[K.root(h, s) for s in (t - 1, t) if lp.exists(K.root(h, s))] + [K.theta(h, t)]
                  for h in np.flatnonzero(self.roster.tracked) if lp.exists(K.theta(h, t))]
        if self.rig is not None:
            groups.append([K.camera(i, t) for i in range(self.C)] + [K.trajectory_scale(i) for i in range(self.C)])
        moved = {k for keys in groups for k in keys}
        # the global component as it is (its exact marginal); moving cameras are frame variables
        carried = self.world.carry(self.isam, moving=self.rig is not None)
        est = self.smoother.restart(groups)
        self.smoother.update(*carried)
        self.variables.retire(est, moved, self.first, t, self.C, self.rig is not None)

    def _camera_step(self, t: int, force: bool = False):
        if self.world.step(self.smoother, t, self.log, self.roster, force):
            self.counter["camera_steps"] += 1

    def self_check(self) -> dict | None:
        """{"warmup_px", "recent_px", "ratio"}: median reprojection (pixels, each frame at its
        linearisation point) of the warm-up window's frames and of the last ``check_frames``
        frames after it, and their ratio; None before there are both (:mod:`.selfcheck`)."""
        if self.warm is None:
            return None
        return self.reprojection.summary(self.first + self.warm.start, self.last)

    def nonlinear_factors(self, h: int, t: int, prior_root, cams, z=None, w=None, loss=None, has=None,
                          hold_past: bool = False) -> list:
        """Person h's factors of frame t as a gtsam graph holds them, the global variables held
        at their current estimate (cameras ``cams`` (C,4,4) and β in the projector; β, floor and
        Sim(3) held, :func:`.frames.held`): the groups of :meth:`FrameFactors.terms` and the
        keypoint block over all cameras when ``z`` has a detection. ``has(s)``: frame s has
        variables (default: those in the estimator). ``hold_past``: the planted feet with frame
        t−1 held at its returned estimate, as the stream linearises them
        (:meth:`.person_factors.PersonFactors.nonlinear`)."""
        return self.person_factors.nonlinear(h, t, prior_root, cams, z, w, loss, has, hold_past)

    # ------------------------------------------------------------------ results
    def _frame_estimate(self, t: int) -> FrameEstimate:
        out = self.log.frame_estimate(t)
        if self.rig is not None:
            out.w_T_c = self.variables.cam_hist[self.log.row(t)].copy()
        return out

    def current_values(self) -> dict:
        """Current (smoothed) values of every frame's variables: ``w_T_root`` (T,H,4,4),
        ``theta`` (T,H,A) reduced, NaN where a person has no variable; variables left behind by a
        restart (``window``) keep their estimate at that restart."""
        T = self.frame_count() if self.warm is not None else 0
        est = self.isam.calculateEstimate() if T else None
        return self.variables.values(est, T, self.first, self.H, self.A, self.C, self.rig is not None)

    def _estimate(self, roots, thetas_full, present, w_T_c, times=None, info=None) -> Estimate:
        return stream_estimate(self.model, self.cameras, self.people, self.roster, self.world, self.first, roots,
                               thetas_full, present, w_T_c, self.skipped, times, info)

    def _frame_camera_sets(self) -> np.ndarray:
        """(T,) index of the camera set each frame was linearised with (the latest for frames
        without people)."""
        return self.variables.camera_sets(self.frame_count(), self.first, self.camera_track.index)

    def online_estimate(self, times=None) -> Estimate:
        """The per-frame estimates as returned right after each update, as one :class:`Estimate`
        (each frame with the cameras it was estimated with)."""
        hist = self.history()
        idx = self._frame_camera_sets()
        cams = np.stack(self.variables.cam_hist) if self.rig is not None else np.stack(self.camera_track.sets)[idx]
        return self._estimate(hist["w_T_root"], hist["theta"], hist["present"], cams, times,
                              {"kind": "online, as returned", **self._info(idx)})

    def _info(self, idx) -> dict:
        """What an estimate says about the stream (:func:`.results.stream_info`)."""
        return stream_info(self.camera_track, self.cfg.cameras, self.rig is not None, idx, self.self_check(),
                           self.warnings)

    def nonlinear_graph(self, cams: np.ndarray | None = None) -> gtsam.NonlinearFactorGraph:
        """The nonlinear factors behind every person-frame with variables (rebuilt from the log),
        cameras constant: ``cams`` (C,4,4), or those each frame was linearised with."""
        graph = gtsam.NonlinearFactorGraph()
        for (h, t), (prior, c) in sorted(self.variables.priors.items(), key=lambda kv: (kv[0][1], kv[0][0])):
            z, w = self.log.meas(t, h)
            if cams is None:
                cam_t = self.person_factors.frame_cams(t) if self.rig is not None else self.camera_track.sets[c]
            else:
                cam_t = cams if cams.ndim == 3 else cams[t - self.first]
            for f in self.nonlinear_factors(h, t, prior, cam_t, z, w):
                graph.add(f)
        return graph

    def finalize(self, batch: bool = False, max_iterations: int = 30, times=None, warm_start: bool = False) -> Estimate:
        """The whole-session estimate: iSAM2's smoothed values (the latest shapes and floor), each
        frame with the cameras it was linearised with — those its bodies were estimated with (a
        static rig's camera set, moving cameras their smoothed poses) —, or (``batch``) the batch
        solve of the streamed measurements — the log as a session with every cue, the batch
        graph's groups over all its frames, every variable free, at most ``max_iterations`` LM
        iterations — from the batch's own initialisation, or with ``warm_start`` from the online
        estimate (static cameras; measured on static4 seed 2, 60 frames: LM then stops in a worse
        optimum, 10.6 against 4.6 mm W-MPJPE). ``info``: for a static rig ``camera_sets``
        (S,C,4,4) and ``frame_camera_set`` (T,) (which set each frame has), the self-check and its
        warnings."""
        if self.warm is None:
            raise InputError(f"finalize: the warm-up needs {self.cfg.warmup} frames, got {len(self.log)}")
        if batch and warm_start and self.rig is not None:
            raise InputError("finalize(batch=True, warm_start=True): the warm start is for static cameras; "
                             "moving cameras' batch starts from its own initialisation")
        cur = self.current_values()
        roots, red = cur["w_T_root"], cur["theta"]
        present = self.history()["present"]
        full = np.zeros(red.shape[:-1] + (N_THETA,))
        full[..., self.active] = np.nan_to_num(red)
        idx = self._frame_camera_sets()
        if batch and self.variables.priors:
            return self._batch_pass(roots, full, present, self.frozen_cameras(), max_iterations, times, warm_start)
        w_T_c = cur["w_T_c"] if self.rig is not None else np.stack(self.camera_track.sets)[idx]
        return self._estimate(roots, full, present, w_T_c, times, {"kind": "online, smoothed", **self._info(idx)})

    def _batch_pass(self, roots, thetas, present, cams, max_iterations: int, times, warm_start: bool) -> Estimate:
        """:func:`trophies_graph.solvers.batch.solve` of the whole log, from its own initialisation
        or (``warm_start``) from the online estimate (:func:`.results.warm_start_initialization`)."""
        session = self._window_session(slice(0, len(self.log)), list(range(self.H)))
        init = None
        if warm_start:
            init = warm_start_initialization(session, self.people, self.roster.betas, roots, thetas, present, cams,
                                             self.Kp, self.source, self.measured, self.cam_sigmas, self.world,
                                             self.up_to_scale)
        return batch_estimate(session, self.model, self.cfg.problem, max_iterations, present, times,
                              {"skipped": self.skipped, "self_check": self.self_check(),
                               "warnings": list(self.warnings)}, init)

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, path) -> None:
        """Write the online state to ``path`` (.npz, plain arrays + JSON) atomically."""
        save_checkpoint(self, path)

    @classmethod
    def resume(cls, path, cameras, model: BodyModel | None = None, check: bool = True,
               depth: Sequence = ()) -> "OnlineEstimator":
        """Rebuild the estimator of a checkpoint (``cameras``: the same CameraInfo tuple): the
        warm-up result and then every logged frame replayed through the same updates. With
        ``check``, the replayed values must equal the stored ones (else InputError)."""
        return load_checkpoint(cls, path, cameras, model, check, depth)

    def _replay(self, frames, warm: WarmUp | None, W: int) -> None:
        """Rebuild the state of a checkpoint: the first ``W`` logged frames (uv, conf, cues, slam)
        (the warm-up window's and those before it), the warm-up result, then every later frame
        through ``_ingest``."""
        for n, (uv, conf, cues, slam) in enumerate(frames[:W]):
            self.log.append(self.first + n, uv, conf, cues, slam)
        self.log.last = self.first + W - 1 if W else -1
        good = [n for n, g in enumerate(self.log.good) if g.any()]
        self._ws = good[0] if good else None
        if warm is None:
            return
        self.warm = warm
        self._start()
        self.entries.enter_people(self.last, self.smoother)
        for n, (uv, conf, cues, slam) in enumerate(frames[W:]):
            self._ingest(self.first + W + n, uv, conf, cues, slam)
        self._latest = self._frame_estimate(self.last)


def run_session(session, model: BodyModel | None = None, config: OnlineConfig | None = None,
                frames=None) -> tuple[OnlineEstimator, list[FrameEstimate | None]]:
    """Stream ``session`` through a new :class:`OnlineEstimator`; (estimator, per-frame results)."""
    est = OnlineEstimator.from_session(session, model, config)
    return est, list(est.stream(session, frames))


__all__ = ["OnlineEstimator", "run_session"]

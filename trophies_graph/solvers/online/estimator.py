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
from trophies_graph.body.kinematics import active_theta, prepare_body
from trophies_graph.body.model import N_THETA, BodyModel
from trophies_graph.camera import intrinsics_array
from trophies_graph.errors import InputError, TrophiesGraphError
from trophies_graph.estimate import Estimate, PersonTrack
from trophies_graph.graph.groups import view_mean_theta
from trophies_graph.init import CameraInit, Initialization, PersonInit, initialize_people
from trophies_graph.init.cameras import is_up_to_scale, metric_cameras, resolve_source
from trophies_graph.session import Session
from trophies_graph.solvers.batch import SolverConfig, solve
from trophies_graph.solvers.lm import levenberg_marquardt
from trophies_graph.solvers.online.cameras import CameraTrack
from trophies_graph.solvers.online.checkpoint import load_checkpoint, save_checkpoint
from trophies_graph.solvers.online.config import (
    ENTRY_ITERATIONS,
    MIN_VIEW_KEYPOINTS,
    PREFIT_LOSS,
    REINIT_ITERATIONS,
    FrameEstimate,
    OnlineConfig,
)
from trophies_graph.solvers.online.cues import CueChecker, frame_cues
from trophies_graph.solvers.online.frames import FrameFactors, hessian_factor, held, segment_information
from trophies_graph.solvers.online.log import StreamLog, triangulable_people
from trophies_graph.solvers.online.moving import MovingRig, frame_inputs, window_cameras, window_depth
from trophies_graph.solvers.online.people import Roster, WarmUp, check_depth, solve_window
from trophies_graph.solvers.online.smoother import Smoother
from trophies_graph.solvers.online.world import GlobalVariables

log = logging.getLogger(__name__)

# failures of a warm-up or a person's initialisation that must not escape add_frame (logged):
# the project's own errors and the numerical ones of an ill-conditioned window
_SOLVE_ERRORS = (TrophiesGraphError, np.linalg.LinAlgError)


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
        # per person-frame with variables: (root prior centre (4,4), index of the camera set it used)
        self._vars: dict[tuple[int, int], tuple[np.ndarray, int]] = {}
        self._live: list[tuple[int, int]] = []   # person-frames with a variable in the current ISAM2
        self._gindex: dict[tuple[int, int], int] = {}  # person-frame → index of the global constants it used
        self._final: dict[int, np.ndarray] = {}   # values of variables no longer in it (after a restart)
        self._restart_at = 0
        self._px: dict[int, list] = {}            # frame → per-keypoint pixel errors at the linearisation point
        self.reprojection_px: dict[int, float] = {}   # frame → median of those (the self-check's input)
        self.warnings: list[dict] = []            # self-check warnings: {"frame", "recent_px", "warmup_px", "ratio"}
        self._warned = False
        self._warm_px: list | None = None            # the warm-up frames' reprojection (self-check reference)
        self._cam_hist: list[np.ndarray] = []       # moving: per log row the cameras (C,4,4) as returned
        self._cam_lin: list[np.ndarray] = []        # moving: per log row their linearisation point (C,4,4)
        # per frame after warm-up: seconds in (predict, prefit, linearise, iSAM2 update, cameras, estimate)
        self.timing: list[tuple[float, ...]] = []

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
            return self._cam_hist[self.log.row(t)].copy()
        idx = [c for (h, s), (_, c) in self._vars.items() if s == t]
        return self.camera_track.sets[idx[0] if idx else -1].copy()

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
            if not self._warmup():
                return None
            self._start()
            self._enter_people(t)
            return self._frame_estimate(t)
        return self._step(t, uv, conf)

    # ------------------------------------------------------------------ warm-up (batch)
    def _warmup(self) -> bool:
        """Batch solve of the warm-up window (cameras, shapes, bodies of the people with enough
        good frames in it); the others enter later. On failure the rig cameras are kept."""
        W, ws = self.cfg.warmup, self._ws
        # who takes part: enough frames where a body can be triangulated
        part = np.stack([triangulable_people(c) for c in self.log.conf[ws:ws + W]]).sum(0) >= \
            min(self.cfg.entry_frames, W)
        w = WarmUp.empty(ws, part, None if self.measured is None else self.measured.copy(), self.H, W,
                         self.model.n_betas, self.A)
        idx = np.flatnonzero(part)
        if len(idx):
            try:
                sol = solve_window(self._window_session(slice(ws, ws + W), idx), self.model, self.cfg)
            except _SOLVE_ERRORS as exc:
                if self.up_to_scale:
                    return self._retry_warmup(f"the warm-up's alignment stage failed ({exc})")
                log.warning("online: warm-up batch failed (%s); rig cameras kept, people enter one by one", exc)
                w.part = np.zeros(self.H, bool)
            else:
                w.cams = sol["cams"]
                for k in ("betas", "roots", "thetas", "prior"):
                    getattr(w, k)[idx] = sol[k]
                w.world = sol.get("world")
                for k in ("cam_frames", "slam_scale", "head_offset", "src_R", "src_t", "src_s"):
                    if k in sol:
                        setattr(w, k, sol[k])
        elif self.up_to_scale:
            return self._retry_warmup("nobody was seen well enough in the warm-up window to place the cameras")
        self.warm = w
        return True

    def _retry_warmup(self, why: str) -> bool:
        """Up-to-scale cameras cannot be placed from this window: start the warm-up again at the
        next frame with a good detection (a warning; nothing is estimated until then)."""
        log.warning("online: %s; the warm-up starts again from the next good frame", why)
        good = [n for n in range(self._ws + 1, len(self.log)) if self.log.good[n].any()]
        self._ws = good[0] if good else None
        return False

    def _window_session(self, rows: slice, people):
        """Log rows ``rows`` of the people ``people`` (indices) as a session with every cue (moving
        cameras: their records of those frames, :func:`.moving.window_cameras`, and the depth
        sources' views of them)."""
        ids = [self.people[h] for h in people]
        if self.rig is None:
            return self.log.session(rows, list(people), self.cameras, self.layout, ids, self.checker.sources,
                                    self.model.name)
        n0, n1 = rows.start or 0, rows.stop if rows.stop is not None else len(self.log)
        t0 = self.first + n0
        cameras = window_cameras(self.cameras, t0, n1 - n0, np.stack(self.log.slam[n0:n1]),
                                 self.log.gravity_rows(slice(n0, n1)), ids)
        session = self.log.session(rows, list(people), cameras, self.layout, ids, self.checker.sources,
                                   self.model.name)
        return dataclasses.replace(session, depth=window_depth(self.moving_depth, cameras, t0, n1 - n0))

    def _start(self):
        """Make iSAM2 from the warm-up result (deterministic in ``self.warm`` and the log): the
        cameras, the global component (:mod:`.world`: shapes, floor, world) and the warm-up frames."""
        w = self.warm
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
        if self.rig is not None:
            acc = self._start_moving(w, frames, graph, values)
        for h in np.flatnonzero(w.part):
            self.roster.set_shape(h, w.betas[h])
            self._insert_segment(h, frames, w.roots[h], w.thetas[h], w.prior[h], graph, values, acc)
        if acc is not None:
            for n, t in enumerate(frames):
                self._add_camera_information(t, acc.get(t), w.cam_frames[n], graph)
        for _ in range(len(self.log)):
            self.log.append_history()
        for h in np.flatnonzero(w.part):
            self._set_history(h, frames, w.roots[h], w.thetas[h])
        self.smoother.update(graph, values)
        for s in list(self._px):
            self._close_px(s)
        self._restart_at = self.last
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
                self._lose(h, self.last + 1)

    def _start_moving(self, w, frames, graph, values) -> dict:
        """Moving cameras: the warm-up frames' camera variables at the warm-up's solution and their
        factors (SLAM, gravity, keyframes; a weak prior — the alignment stage's gauge σ — on the
        first frame's, in case no keyframe places them); the camera history of the logged frames.
        Returns the (empty) accumulators of the people's camera information per frame."""
        rig, pc = self.rig, self.cfg.problem
        rig.start(w.slam_scale, w.head_offset, w.src_R, w.src_t, w.src_s)
        gauge = gtsam.noiseModel.Diagonal.Sigmas(np.array([pc.gauge_sigma_rot] * 3 + [pc.gauge_sigma_trans] * 3))
        for i in range(self.C):
            values.insert(K.trajectory_scale(i), np.array([rig.log_scale_lin[i]]))
            graph.add(gtsam.PriorFactorVector(K.trajectory_scale(i), np.array([rig.log_scale_lin[i]]),
                                              gtsam.noiseModel.Isotropic.Sigma(1, 1.0)))
        for n, t in enumerate(frames):
            row = self.log.row(t)
            for i in range(self.C):
                values.insert(K.camera(i, t), gtsam.Pose3(w.cam_frames[n, i]))
                if n == 0:
                    graph.add(gtsam.PriorFactorPose3(K.camera(i, t), gtsam.Pose3(w.cam_frames[0, i]), gauge))
            rel = rig.predict(self.log.slam[row - 1], self.log.slam[row], w.cam_frames[n - 1], None)[1] if n else None
            rig.camera_factors(t, rel, self._gravity(t), w.cam_frames[n - 1] if n else None, w.cam_frames[n],
                               graph)
        self._cam_hist = [w.cam_frames[0].copy() for _ in range(self.log.row(frames[0]))] + \
            [w.cam_frames[n].copy() for n in range(len(frames))]
        self._cam_lin = [c.copy() for c in self._cam_hist]
        return {}

    def _add_camera_information(self, t: int, acc, cams, graph) -> None:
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
    def _accumulate(acc: dict, t: int, info) -> None:
        if info is None:
            return
        if t not in acc:
            acc[t] = [info[0].copy(), info[1].copy(), info[2]]
        else:
            acc[t][0] += info[0]
            acc[t][1] += info[1]
            acc[t][2] += info[2]

    def _gravity(self, t: int) -> np.ndarray:
        """(C,3) frame t's IMU gravity readings (NaN rows: none)."""
        g = self.log.cue(t).gravity
        return np.full((self.C, 3), np.nan) if g is None else g

    def _frame_cams(self, t: int) -> np.ndarray:
        """(C,4,4) the cameras person-frames of frame t are linearised with: the current set
        (static), or that frame's in the camera history (moving)."""
        if self.rig is None:
            return self.camera_track.current
        return self._cam_hist[self.log.row(t)]

    def _head_rows(self, h: int, t: int, point, cams):
        """Person h's head tie in frame t (moving cameras it wears), or None."""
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

    # ------------------------------------------------------------------ factors of one person and frame
    def _has(self, h: int, t: int) -> bool:
        return (h, t) in self._vars

    def _blocks(self, h, t, cams, z, w, loss: str, with_globals: bool, betas=None) -> list:
        body = self.roster.bodies[h] if betas is None else prepare_body(self.model, self.layout, betas)
        proj = self.factors.projector(body, h, t, cams)
        return self.factors.blocks(h, t, proj, z, w, loss, with_globals)

    def _terms(self, h: int, t: int, prior_root, has, point=None, prev=None):
        """Person h's terms of frame t (:meth:`FrameFactors.terms`) with the frame's cues: the
        regressor's θ views, contact of t and t−1, the floor and the units of the world (their
        values at ``point``, default the current constants); ``prev``: frame t−1's (root, reduced
        θ) the planted feet are held at."""
        cue = self.log.cue(t)
        regressed = None
        if cue.body is not None and self.cfg.problem.body_prior:
            present = cue.body_present()[:, h]
            if present.any():
                regressed = view_mean_theta(cue.body["theta"][:, h], cue.body["theta_sigma"][:, h], present)
        contact = None if cue.contact is None else cue.contact[h]
        cue_prev = self.log.cue(t - 1) if t - 1 >= self.first else None
        contact_prev = None if cue_prev is None or cue_prev.contact is None else cue_prev.contact[h]
        detected = bool(np.isfinite(self.log.meas(t, h)[0]).any())
        return self.factors.terms(h, t, prior_root, has, regressed, contact, contact_prev, detected,
                                  self.world.plane is not None, self.world.units(h), self.roster.bodies[h], prev,
                                  self._point(h, t) if point is None else point)

    def _point(self, h: int, t: int | None = None) -> gtsam.Values:
        """A linearisation point holding person h's global constants (β, floor, Sim(3)): those
        frame ``t`` was linearised with, default the current ones."""
        return self.world.constants(h, self._gindex.get((h, t)) if t is not None else None)

    def nonlinear_factors(self, h: int, t: int, prior_root, cams, z=None, w=None, loss=None, has=None,
                          hold_past: bool = False) -> list:
        """Person h's factors of frame t as a gtsam graph holds them, the global variables held
        at their current estimate (cameras ``cams`` (C,4,4) and β in the projector; β, floor and
        Sim(3) held, :func:`.frames.held`): the groups of :meth:`FrameFactors.terms` and the
        keypoint block over all cameras when ``z`` has a detection. ``has(s)``: frame s has
        variables (default: those in the estimator). ``hold_past``: the planted feet with frame
        t−1 held at its returned estimate, as the stream linearises them."""
        terms = self._terms(h, t, prior_root, has or (lambda s: self._has(h, s)))
        constants = self._point(h, t)
        block = None
        if z is not None and np.isfinite(z).any():
            block = self._blocks(h, t, cams, z, w, loss or self.cfg.problem.loss, False,
                                 np.asarray(constants.atVector(K.shape(h))))[0]
        out = [held(f, constants, self.factors.dims) for f in self.factors.nonlinear(terms, block)]
        if hold_past and "pair" in terms.exact:
            past = self._point(h, t)
            row = self.log.row(t - 1)
            past.insert(K.root(h, t - 1), gtsam.Pose3(self.log.root[row][h]))
            past.insert(K.theta(h, t - 1), self.log.theta[row][h][self.active])
            pair = held(terms.exact["pair"](), past, self.factors.dims)
            out = [f for f in out if not (K.theta(h, t - 1) in f.keys() and K.root(h, t - 1) in f.keys()
                                          and K.theta(h, t) in f.keys())] + [pair]
        return out

    def _insert_segment(self, h, frames, roots, thetas, priors, graph, values, acc=None):
        """Person h's variables and linearised factors of consecutive ``frames`` at the given
        values (root (L,4,4), reduced θ (L,A)), root priors centred on ``priors`` (L,4,4).
        Moving cameras: each frame with its cameras, the camera information into ``acc`` (frame →
        sum; None: not given to the cameras — an entry's frames)."""
        cam = self.camera_track.index
        frames = list(frames)
        point = self._point(h)
        for n, t in enumerate(frames):
            point.insert(K.root(h, t), gtsam.Pose3(roots[n]))
            point.insert(K.theta(h, t), np.asarray(thetas[n], dtype=np.float64))
        pieces = [] if self.world.variable else None
        with_globals = self.world.variable or acc is not None
        for n, t in enumerate(frames):
            self._vars[(h, t)] = (np.asarray(priors[n], dtype=np.float64), cam)
            self._gindex[(h, t)] = self.world.index
            cams = self._frame_cams(t)
            z, w = self.log.meas(t, h)
            prev = (roots[n - 1], thetas[n - 1]) if n else None
            terms = self._terms(h, t, priors[n], lambda s: self._has(h, s), point, prev)
            blocks = []
            if np.isfinite(z).any():
                blocks = self._blocks(h, t, cams, z, w, self.cfg.problem.loss, with_globals)
            # moving cameras: each frame's own information, without the root prior (as a streamed frame's)
            info, _ = self.factors.linear(point, terms, blocks, [K.root(h, t), K.theta(h, t)], graph, h,
                                          anchored=self.rig is None, collect=pieces,
                                          extra=self._head_rows(h, t, point, cams))
            if acc is not None:
                self._accumulate(acc, t, info)
            self._record_px(t, blocks, point, z, w)
            values.insert(K.root(h, t), gtsam.Pose3(roots[n]))
            values.insert(K.theta(h, t), np.asarray(thetas[n], dtype=np.float64))
            self._live.append((h, t))
        self.roster.seg_end[h] = frames[-1]
        if pieces:  # the segment's bodies marginalised together, as its batch solve had them
            self.world.accumulate(h, segment_information(pieces, [k for t in frames
                                                                  for k in (K.root(h, t), K.theta(h, t))]))

    # ------------------------------------------------------------------ per frame
    def _step(self, t: int, uv, conf) -> FrameEstimate:
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        tp = [0.0, 0.0, 0.0]
        acc = None
        if self.rig is None:
            cams = self.camera_track.current
        else:   # the predicted cameras: constants of the bodies' factors, initial values of the frame's
            n = self.log.row(t)
            cams, rel = self.rig.predict(self.log.slam[n - 1], self.log.slam[n], self._cam_hist[n - 1],
                                         self._cam_hist[n - 2] if n >= 2 else None)
            self.rig.track_status(t, rel)
            self._cam_hist.append(cams)
            self._cam_lin.append(cams)
            acc = {}
        ro = self.roster
        for h in np.flatnonzero(ro.tracked):
            if self.log.seen(h, t):
                ro.last_seen[h] = t
            elif t - ro.last_seen[h] > self.cfg.lost_frames:
                self._lose(h, t)
                continue
            self._person_step(h, t, uv[:, h], conf[:, h], cams, graph, values, tp, acc)
        if self.rig is not None:
            for i in range(self.C):
                values.insert(K.camera(i, t), gtsam.Pose3(cams[i]))
            self.rig.camera_factors(t, rel, self._gravity(t), self._cam_lin[n - 1], cams, graph)
            self._add_camera_information(t, acc.get(t), cams, graph)
        c1 = time.perf_counter()
        self.smoother.update(graph, values)
        c2 = time.perf_counter()
        if self.world.variable and t - self.camera_track.step_at >= self.cfg.camera_every:
            self._camera_step(t)
        c3 = time.perf_counter()
        self.log.append_history()
        if self.rig is not None:
            self._cam_hist[-1] = np.stack([self.isam.calculateEstimatePose3(K.camera(i, t)).matrix()
                                           for i in range(self.C)])
            self.rig.scale = np.exp([float(self.isam.calculateEstimateVector(K.trajectory_scale(i))[0])
                                     for i in range(self.C)])
        for h in np.flatnonzero(ro.tracked):
            root = self.isam.calculateEstimatePose3(K.root(h, t)).matrix()
            theta = np.asarray(self.isam.calculateEstimateVector(K.theta(h, t)))
            self._set_history(h, [t], root[None], theta[None])
        self._enter_people(t)
        self._self_check(t)
        if self.cfg.window is not None and t - self._restart_at >= self.cfg.window:
            self._restart()
        out = self._frame_estimate(t)
        self.timing.append((tp[0], tp[1], tp[2], c2 - c1, c3 - c2, time.perf_counter() - c3))
        return out

    def _person_step(self, h, t, z, w, cams, graph, values, tp, acc=None):
        """Predict, pre-fit and linearise person h's frame t; add its factors and values (moving
        cameras: its camera information into ``acc``; the detections of cameras whose tracking is
        lost left out, a wearer's head tie given to its lost camera only)."""
        c0 = time.perf_counter()
        xk, qk = K.root(h, t), K.theta(h, t)
        prior_root, theta = self._predict(h, t)
        self._vars[(h, t)] = (prior_root, self.camera_track.index)
        self._gindex[(h, t)] = self.world.index
        point = self._point(h)
        prev = None
        if self._has(h, t - 1):
            row = self.log.row(t - 1)
            prev = (self.log.root[row][h], self.log.theta[row][h][self.active])
        terms = self._terms(h, t, prior_root, lambda s: self._has(h, s), point, prev)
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
            blocks = self._blocks(h, t, cams, z, w, PREFIT_LOSS, self.world.variable or self.rig is not None)
            if self.cfg.reinit_px > 0:
                self._maybe_reinit(blocks[0].projector, h, t, point, z, w, cams)
        c1 = time.perf_counter()
        self.factors.prefit(point, terms, blocks[:1], (xk, qk), h)   # the head tie enters the linearisation
        c2 = time.perf_counter()
        for b in blocks:
            b.loss = self.cfg.problem.loss   # the same residual models with the graph's loss
        extra = self._head_rows(h, t, point, cams)
        infos = self.factors.linear(point, terms, blocks, [xk, qk], graph, h, extra=None if lost_wearer else extra)
        if acc is None:
            self.world.accumulate(h, infos)
        else:
            if lost_wearer:
                infos = self.factors.information(point, terms, blocks, h, extra)
            self._accumulate(acc, t, infos[0])
        self._record_px(t, blocks, point, z, w)
        values.insert(xk, point.atPose3(xk))
        values.insert(qk, point.atVector(qk))
        self._live.append((h, t))
        self.roster.seg_end[h] = t
        tp[0] += c1 - c0
        tp[1] += c2 - c1
        tp[2] += time.perf_counter() - c2

    def _predict(self, h: int, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Constant-velocity prediction of frame t (root (4,4), reduced θ (A,)) from the estimates
        of t−1 and t−2 as returned (filtered; deterministic and free of iSAM2 queries)."""
        n = self.log.row(t)
        p1, q1 = self.log.root[n - 1][h], self.log.theta[n - 1][h][self.active]
        if not self._has(h, t - 2):
            return p1.copy(), q1.copy()
        p2, q2 = self.log.root[n - 2][h], self.log.theta[n - 2][h][self.active]
        R1, R2 = p1[:3, :3], p2[:3, :3]
        T = np.eye(4)
        # project onto SO(3): the error of R1·R2ᵀ·R1 would otherwise grow geometrically frame to frame
        T[:3, :3] = gtsam.Rot3.ClosestTo(R1 @ R2.T @ R1).matrix()
        T[:3, 3] = 2.0 * p1[:3, 3] - p2[:3, 3]
        return T, 2.0 * q1 - q2

    def _maybe_reinit(self, proj, h, t, point, z, w, cams):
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
        for f in self.nonlinear_factors(h, t, root, cams, z, w, PREFIT_LOSS, has=lambda s: False):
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
        if self.rig is not None:
            for s in range(max(self.first, self._restart_at - 1), t):
                for i in range(self.C):
                    k = K.camera(i, s)
                    if k not in moved and est.exists(k):
                        self._final[k] = est.atPose3(k).matrix()
        for (h, s) in self._live:
            rk, qk = K.root(h, s), K.theta(h, s)
            if rk not in moved and est.exists(rk):
                self._final[rk] = est.atPose3(rk).matrix()
            if qk not in moved and est.exists(qk):
                self._final[qk] = np.asarray(est.atVector(qk))
        self._live = [(h, s) for (h, s) in self._live if K.root(h, s) in moved or K.theta(h, s) in moved]
        self._restart_at = t

    def _camera_step(self, t: int, force: bool = False):
        if self.world.step(self.smoother, t, self.log, self.roster, force):
            self.counter["camera_steps"] += 1

    # ------------------------------------------------------------------ self-check
    def _record_px(self, t: int, blocks, point, z, w) -> None:
        """Pixel errors of person-frame t's detections at its linearisation point (the keypoint
        block's cached projection: no kernel call)."""
        if not blocks:
            return
        uv, valid, _ = blocks[0].projector(point, t, False)
        zz, ww = z.reshape(-1, 2), w.reshape(-1)
        ok = np.isfinite(zz).all(-1) & (ww > 0) & np.asarray(valid, bool)
        self._px.setdefault(t, []).append(np.linalg.norm(uv[ok] - zz[ok], axis=1))

    def _close_px(self, t: int) -> None:
        """Frame t's median (once: a person entering later does not rewrite its past frames)."""
        errs = self._px.pop(t, None)
        if errs is not None and t not in self.reprojection_px and sum(len(e) for e in errs):
            self.reprojection_px[t] = float(np.median(np.concatenate(errs)))

    def _self_check(self, t: int) -> None:
        """Warn (log and :attr:`warnings`) when the median reprojection of the last
        ``check_frames`` frames exceeds ``check_ratio`` × the warm-up window's."""
        for s in list(self._px):
            self._close_px(s)
        c = self.self_check()
        if c is None:
            return
        if c["ratio"] > self.cfg.check_ratio and not self._warned:
            self._warned = True
            self.warnings.append({"frame": t, **c})
            log.warning("online self-check at frame %d: the last %d frames' median reprojection %.1f px is %.1f× "
                        "the warm-up's %.1f px; the estimate is drifting away from the detections", t,
                        self.cfg.check_frames, c["recent_px"], c["ratio"], c["warmup_px"])
        elif c["ratio"] <= self.cfg.check_ratio:
            self._warned = False

    def self_check(self) -> dict | None:
        """{"warmup_px", "recent_px", "ratio"}: median reprojection (pixels, each frame at its
        linearisation point) of the warm-up window's frames and of the last ``check_frames``
        frames after it, and their ratio; None before there are both."""
        if self.warm is None:
            return None
        w0 = self.first + self.warm.start
        if self._warm_px is None:   # the warm-up frames' values are final once it has run
            self._warm_px = [self.reprojection_px[s] for s in range(w0, w0 + self.cfg.warmup)
                             if s in self.reprojection_px]
        warm = self._warm_px
        lo = max(w0 + self.cfg.warmup, self.last - self.cfg.check_frames + 1)
        recent = [self.reprojection_px[s] for s in range(lo, self.last + 1) if s in self.reprojection_px]
        if not warm or len(recent) < min(self.cfg.check_frames, 10):
            return None
        a, b = float(np.median(warm)), float(np.median(recent))
        return {"warmup_px": a, "recent_px": b, "ratio": b / a if a > 0 else float("inf")}

    # ------------------------------------------------------------------ people entering and leaving
    def _lose(self, h: int, t: int):
        """Person h undetected for more than ``lost_frames``: no variables from frame t on; its
        coasted frames since the last detection are marked absent."""
        ro = self.roster
        ro.tracked[h] = False
        for s in range(int(ro.last_seen[h]) + 1, min(t, self.first + len(self.log.present))):
            self.log.present[s - self.first][h] = False
        self.counter["lost"] += 1
        log.info("online: person %d lost at frame %d (undetected since frame %d)", h, t, ro.last_seen[h])

    def _enter_people(self, t: int):
        """Initialise every untracked person with ``entry_frames`` good frames in the recent window."""
        E, ro = self.cfg.entry_frames, self.roster
        for h in np.flatnonzero(~ro.tracked):
            if not self.log.good[t - self.first][h] or t < ro.retry[h]:
                continue
            lo = max(self.first, t - 3 * E + 1, int(ro.seg_end[h]) + 2)
            good = [s for s in range(lo, t + 1) if self.log.good[s - self.first][h]]
            if len(good) >= E:
                self._enter(h, range(good[0], t + 1))

    def _enter(self, h: int, frames: range):
        """Person h's entry over ``frames`` (cameras constants): a new person is solved like the
        warm-up (β a variable); a returning one keeps its β. The frames are then inserted into
        iSAM2 at the solution."""
        ro = self.roster
        frames = list(frames)
        n0 = frames[0] - self.first
        uv, conf = self.log.window(slice(n0, n0 + len(frames)), [h])
        cams = self.camera_track.current if self.rig is None else np.stack([self._frame_cams(s) for s in frames])
        try:
            if ro.shape_known[h] or self.rig is not None:
                roots, thetas, prior = self._refit_known_shape(h, frames, uv, conf, cams)
            else:
                sol = solve_window(self._window_session(slice(n0, n0 + len(frames)), [h]), self.model, self.cfg, cams)
                ro.set_shape(h, sol["betas"][0])
                roots, thetas, prior = sol["roots"][0], sol["thetas"][0], sol["prior"][0]
        except _SOLVE_ERRORS as exc:
            ro.retry[h] = frames[-1] + self.cfg.entry_frames
            log.warning("online: person %d could not be initialised over frames %d–%d (%s); retrying later",
                        h, frames[0], frames[-1], exc)
            return
        if self.rig is not None and h in self.rig.worn:
            self._learn_offset(h, frames, roots, thetas, cams[:, self.rig.worn[h]])
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        self._insert_segment(h, frames, roots, thetas, prior, graph, values)
        self.smoother.update(graph, values)
        self._set_history(h, frames, roots, thetas)
        ro.tracked[h] = True
        ro.last_seen[h] = max(s for s in frames if self.log.seen(h, s))
        self.counter["entries"] += 1
        log.info("online: person %d entered at frame %d (initialised over frames %d–%d)", h, frames[-1],
                 frames[0], frames[-1])

    def _learn_offset(self, h, frames, roots, thetas, cams):
        """The head-to-camera offset of the camera h wears from its entry frames (if not known)."""
        if self.rig.head is None:
            return
        full = np.zeros((len(frames), N_THETA))
        full[:, self.active] = thetas
        fk = self.roster.joint_kernels[h].forward_kinematics(np.ascontiguousarray(roots), full)
        G = np.tile(np.eye(4), (len(frames), 1, 1))
        G[:, :3, :3], G[:, :3, 3] = fk.rotations[:, self.rig.head], fk.joints[:, self.rig.head]
        self.rig.learn_offset(h, G, cams)

    def _refit_known_shape(self, h, frames, uv, conf, cams):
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
            for f in self.nonlinear_factors(h, t, roots0[n], cam_t, z, w, has=lambda s: s >= frames[0]):
                g.add(f)
            v.insert(K.root(h, t), gtsam.Pose3(roots0[n]))
            v.insert(K.theta(h, t), th0[n])
            order.push_back(K.root(h, t))
            order.push_back(K.theta(h, t))
        fit, _ = levenberg_marquardt(g, v, order, ENTRY_ITERATIONS)
        roots = np.stack([fit.atPose3(K.root(h, t)).matrix() for t in frames])
        thetas = np.stack([np.asarray(fit.atVector(K.theta(h, t))) for t in frames])
        return roots, thetas, roots0

    # ------------------------------------------------------------------ history
    def _frame_estimate(self, t: int) -> FrameEstimate:
        out = self.log.frame_estimate(t)
        if self.rig is not None:
            out.w_T_c = self._cam_hist[self.log.row(t)].copy()
        return out

    def _set_history(self, h, frames, roots, thetas_reduced):
        frames = list(frames)
        full = np.zeros((len(frames), N_THETA))
        full[:, self.active] = thetas_reduced
        roots = np.ascontiguousarray(roots, dtype=np.float64)
        joints = self.roster.joint_kernels[h].forward_kinematics(roots, full).joints
        self.log.set_history(h, frames, roots, full, joints)

    # ------------------------------------------------------------------ results
    def current_values(self) -> dict:
        """Current (smoothed) values of every frame's variables: ``w_T_root`` (T,H,4,4),
        ``theta`` (T,H,A) reduced, NaN where a person has no variable; variables left behind by a
        restart (``window``) keep their estimate at that restart."""
        T = self.frame_count() if self.warm is not None else 0
        roots = np.full((T, self.H, 4, 4), np.nan)
        thetas = np.full((T, self.H, self.A), np.nan)
        out = {"w_T_root": roots, "theta": thetas}
        if T == 0:
            return out
        est = self.isam.calculateEstimate()
        for (h, t) in self._vars:
            n, rk, qk = t - self.first, K.root(h, t), K.theta(h, t)
            roots[n, h] = est.atPose3(rk).matrix() if est.exists(rk) else self._final[rk]
            thetas[n, h] = est.atVector(qk) if est.exists(qk) else self._final[qk]
        if self.rig is not None:   # the cameras' smoothed values (frames before the warm-up: as logged)
            cams = np.stack(self._cam_hist).copy()
            for n in range(T):
                for i in range(self.C):
                    k = K.camera(i, self.first + n)
                    if est.exists(k):
                        cams[n, i] = est.atPose3(k).matrix()
                    elif k in self._final:
                        cams[n, i] = self._final[k]
            out["w_T_c"] = cams
        return out

    def _estimate(self, roots, thetas_full, present, w_T_c, times=None, info=None) -> Estimate:
        T = len(roots)
        people = []
        for h in range(self.H):
            p = present[:, h]
            r = np.where(p[:, None, None], np.nan_to_num(roots[:, h]), np.eye(4))
            th = np.where(p[:, None], np.nan_to_num(thetas_full[:, h]), 0.0)
            joints = np.zeros((T, self.J, 3))
            kern = self.roster.joint_kernels[h]
            if kern is not None:
                joints = kern.forward_kinematics(np.ascontiguousarray(r), np.ascontiguousarray(th)).joints
            people.append(PersonTrack(self.people[h], self.model.name, r, th, self.roster.betas[h], joints, p))
        times = np.arange(self.first, self.first + T, dtype=float) if times is None else np.asarray(times, float)
        info = {**(info or {}), **self.world.estimate_info(), "skipped": self.skipped}
        floor = None if self.world.plane is None else np.r_[self.world.plane[0], self.world.plane[1]]
        return Estimate(tuple(c.name for c in self.cameras), w_T_c, np.ones(self.C, bool), people, times,
                        floor=floor, info=info)

    def _frame_camera_sets(self) -> np.ndarray:
        """(T,) index of the camera set each frame was linearised with (the latest for frames
        without people)."""
        idx = np.full(self.frame_count(), self.camera_track.index)
        for (h, t), (_, c) in self._vars.items():
            idx[t - self.first] = c
        return idx

    def online_estimate(self, times=None) -> Estimate:
        """The per-frame estimates as returned right after each update, as one :class:`Estimate`
        (each frame with the cameras it was estimated with)."""
        hist = self.history()
        idx = self._frame_camera_sets()
        cams = np.stack(self._cam_hist) if self.rig is not None else np.stack(self.camera_track.sets)[idx]
        return self._estimate(hist["w_T_root"], hist["theta"], hist["present"], cams, times,
                              {"kind": "online, as returned", **self._info(idx)})

    def _info(self, idx) -> dict:
        """What an estimate says about the stream: the camera sets and which one each frame used,
        the self-check and its warnings."""
        check = {"self_check": self.self_check(), "warnings": list(self.warnings)}
        if self.rig is not None:
            return {"cameras": "moving: one pose per frame", **check}
        return {"camera_sets": np.stack(self.camera_track.sets), "frame_camera_set": np.asarray(idx, np.int64),
                "cameras": self.cfg.cameras, **check}

    def nonlinear_graph(self, cams: np.ndarray | None = None) -> gtsam.NonlinearFactorGraph:
        """The nonlinear factors behind every person-frame with variables (rebuilt from the log),
        cameras constant: ``cams`` (C,4,4), or those each frame was linearised with."""
        graph = gtsam.NonlinearFactorGraph()
        for (h, t), (prior, c) in sorted(self._vars.items(), key=lambda kv: (kv[0][1], kv[0][0])):
            z, w = self.log.meas(t, h)
            if cams is None:
                cam_t = self._frame_cams(t) if self.rig is not None else self.camera_track.sets[c]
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
        if batch and self._vars:
            return self._batch_pass(roots, full, present, self.frozen_cameras(), max_iterations, times, warm_start)
        w_T_c = cur["w_T_c"] if self.rig is not None else np.stack(self.camera_track.sets)[idx]
        return self._estimate(roots, full, present, w_T_c, times, {"kind": "online, smoothed", **self._info(idx)})

    def _batch_pass(self, roots, thetas, present, cams, max_iterations: int, times, warm_start: bool) -> Estimate:
        """:func:`trophies_graph.solvers.batch.solve` of the whole log, from its own initialisation
        or (``warm_start``) from the online estimate (cameras, bodies, shapes and, up to scale, the
        world: Sim(3), depth scales, floor; the scene patches sampled again from the log's depth
        views at the online cameras)."""
        people = list(range(self.H))
        session = self._window_session(slice(0, len(self.log)), people)
        if not warm_start:
            res = solve(session, self.model, SolverConfig(problem=self.cfg.problem, max_iterations=max_iterations,
                                                          progress=False))
            return self._batch_estimate(res, present, times)
        T = len(roots)
        pinit = []
        for h in people:
            p = present[:, h]
            if not p.any():
                r, th = np.tile(np.eye(4), (T, 1, 1)), np.zeros((T, N_THETA))
            else:  # frames without variables take the nearest estimated frame
                idx = np.flatnonzero(p)
                near = idx[np.clip(np.searchsorted(idx, np.arange(T)), 0, len(idx) - 1)]
                r, th = np.nan_to_num(roots[near, h]), thetas[near, h]
            pinit.append(PersonInit(self.people[h], r, th, self.roster.betas[h].copy(), np.full((T, self.Kp, 3), np.nan),
                                    np.zeros((T, self.Kp)), np.zeros((self.C, T, self.Kp), bool),
                                    np.where(p, "triangulated", "none"), np.full(T, -1), np.zeros(T, bool), cams))
        pc = self.cfg.problem
        if self.up_to_scale and self.world.sim3 is not None:
            init = Initialization(CameraInit(np.repeat(cams[None], T, axis=0), None, None, self.source), pinit,
                                  self.world.batch_world(session, cams, pinit, T))
        else:
            init = Initialization(CameraInit(cams, self.measured, self.cam_sigmas, self.source), pinit)
        res = solve(session, self.model, SolverConfig(problem=pc, max_iterations=max_iterations, progress=False),
                    init=init)
        return self._batch_estimate(res, present, times)

    def _batch_estimate(self, res, present, times) -> Estimate:
        est = res.estimate
        if times is not None:
            est.times = np.asarray(times, dtype=float)
        for h, p in enumerate(est.people):
            p.present = present[:, h].copy()
        est.info.update({"kind": "online + batch", "iterations": res.iterations, "skipped": self.skipped,
                         "self_check": self.self_check(), "warnings": list(self.warnings)})
        return est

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
        self._enter_people(self.last)
        for n, (uv, conf, cues, slam) in enumerate(frames[W:]):
            self._ingest(self.first + W + n, uv, conf, cues, slam)
        self._latest = self._frame_estimate(self.last)


def run_session(session, model: BodyModel | None = None, config: OnlineConfig | None = None,
                frames=None) -> tuple[OnlineEstimator, list[FrameEstimate | None]]:
    """Stream ``session`` through a new :class:`OnlineEstimator`; (estimator, per-frame results)."""
    est = OnlineEstimator.from_session(session, model, config)
    return est, list(est.stream(session, frames))


__all__ = ["OnlineEstimator", "run_session"]

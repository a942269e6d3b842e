"""Online estimation with iSAM2: one update per frame, static camera rigs.

Frames: world (z up, metres), poses ``w_T_root`` / ``w_T_c``; θ in rad (axis-angle per joint,
parent frame); pixels for keypoints. Shapes: C cameras, H people, K keypoints, J joints, A the
active θ entries (those moving a keypoint of the layout).

Figures below: static4 (4 cameras, 1 person) and static4-2p, T=1000, on 2 shared cores at load
1.3–1.7 (``trophies-graph bench online``, two runs); they move with the load, ratios much less.

Life of a stream (:class:`OnlineEstimator`):

1. **Warm-up**: the first ``config.warmup`` frames from the first one where somebody is seen by
   two views are buffered (``add_frame`` returns ``None`` until then) and solved in batch as
   :func:`trophies_graph.solvers.batch.solve` would (rig cameras, triangulation and skeleton fit,
   cameras and shapes as variables), for the people with ``entry_frames`` good frames in the
   window; the others enter later (4). Those frames go into iSAM2 at the batch values.
2. **Global variables.** A person's shape β is frozen after its warm-up or entry solve (a
   constant of its projector). The cameras (``config.cameras``):

   - "variable" (default): iSAM2 variables in a component of their own (rig prior + camera
     steps), never in a frame's clique. Each frame's keypoint block treats the current camera
     estimate as constants and adds its camera information, its body marginalised (Schur
     complement of the frame's own terms), to an accumulator; every ``camera_every`` (10) frames
     a camera step folds it into iSAM2 as one HessianFactor on the C camera keys and the new
     estimate becomes the constants of the following frames (past frames keep the cameras they
     were linearised with). Cost: ≈ 0.3 ms per frame (median 2.48–2.56 against 2.16–2.25 ms) and
     0.5 ms per step. Worth it: the 30-frame warm-up's cameras are what limits the accuracy when
     frozen (W-MPJPE, HSfM convention: 16.9 mm frozen, 12.6 mm variable; the batch solve of the
     same session gave 13.1 mm with the batch code of this writing, 11.4 mm earlier the same day;
     with that batch's own cameras frozen in place of the warm-up's: 13.4 mm).
   - "frozen": the warm-up's cameras, constants.
   - Measured and dropped: the cameras in every frame's keypoint factor (cameras join every
     clique: p95 34 ms and growing with T).

3. **Per frame t** (one :meth:`OnlineEstimator.add_frame`), per tracked person: θ and root
   predicted at constant velocity from the returned estimates of t−1 and t−2; the frame's
   factors are the batch graph's (root prior centred on the prediction, θ prior, hinge limits,
   root second difference over (t−2, t−1, t), one keypoint block over all cameras, absent when
   nobody is detected) except θ's temporal prior: a random walk θ_t − θ_{t−1} with σ =
   ``THETA_STEP_SCALE`` (7) × the batch's second-difference σ instead of the second difference
   (measured, frozen cameras, T=300, 4 seeds: 11.7 / 12.7 / 10.5 / 26.3 mm against 12.5 / 13.9 /
   13.1 / 26.3; cliques of two frames instead of three: iSAM2 update 0.47 against 0.93 ms). If
   the prediction's median reprojection error exceeds ``reinit_px`` the frame is first re-fitted
   to its detections. Then one Gauss–Newton pre-fit of the new frame alone (Huber loss, t−1, t−2
   held); the frame is linearised there into native factors — one HessianFactor over (root, θ),
   the root second difference as a HessianFactor, the linear θ step (measured: Cholesky
   elimination of Jacobian factors costs iSAM2 1.6–1.9× more; a Python factor in iSAM2 would be
   called with all its Values, which the binding copies: cost ∝ T) — and one ``ISAM2.update``
   without relinearisation; the newest root, θ and world joints are returned
   (:class:`FrameEstimate`). Where the time goes (1 person, cameras frozen, median ms): predict
   + re-init check 0.41–0.43, pre-fit 0.42, linearisation 0.43–0.44, iSAM2 update 0.58–0.60,
   estimate + joints 0.16; total 2.16–2.25 (p95 2.67–3.85; 2 people 4.13 / 4.74–5.18;
   newest-frame covariance query 0.59–0.61).
4. **People entering and leaving**: an untracked person with ``entry_frames`` good frames (≥ 2
   views with ≥ 6 keypoints) among the last 3 × ``entry_frames`` frames is initialised from its
   own detections over those frames, with the cameras as constants: the first time like the
   warm-up (triangulation, skeleton fit, batch LM, β estimated there), when it comes back with
   its known β (skeleton fit with β fixed, LM over the online factors); those frames then enter
   iSAM2 and their history gets the solution (measured: 85–120 ms, once per entry). Until then
   it is absent (NaN rows, ``present`` False). A person undetected for more than
   ``lost_frames`` gets no more variables; its coasted frames since the last detection are
   marked absent in the history.
5. **Accuracy policy**: every online frame is linearised once, at its pre-fitted point, and
   never again (relinearising old frames re-eliminates the chain up to the newest frame:
   measured 5.4 ms median / 16 ms p95 per frame at threshold 0.1, 30 ms at 0.01). The returned
   estimates are a filter (W-MPJPE as returned 12.6 mm); ``finalize()`` gives iSAM2's smoothed
   values (12.1) and ``finalize(batch=True)`` a batch LM pass over the same nonlinear factors,
   rebuilt from the log, with the latest cameras (11.6; 2.7 s).
6. **Bounded tree** (``config.window``, default 200 frames): gtsam 4.3's ``~BayesTree`` walks the
   whole tree in every ``ISAM2.update`` (+0.25 ms per 1000 frames per person, linear in T), and
   ``ISAM2.marginalizeLeaves`` segfaults from Python; so every ``window`` frames iSAM2 restarts
   from the exact marginal of what the next frames connect to (≈ 10 ms once per window). With
   no relinearisation the estimates that follow are those of one tree (tested to 1e-6); older
   variables keep their values at the restart. p95 of the last 100 frames ÷ frames 100–200:
   1.17 and 0.58 (two runs; 1.57 with one tree). ``window=None`` keeps one tree. The
   plain-numpy log, history and per-frame values still grow (≈ 5 kB per frame and person).

Faults (no exception escapes ``add_frame`` for these; measurement arrays of the wrong shape are
an :class:`InputError`): a frame index ≤ the last one (out of order, repeated) is rejected with
a warning and the latest estimate returned with ``accepted=False``; a jump forward inserts the
missing frames with no detections; a frame, camera or keypoint with no detection (NaN uv, conf ≤
0 or NaN) gives zero rows, a frame with nobody no block at all (carried by priors and
smoothness, time advances); one view only is a block with one camera's rows; a failed warm-up or
entry solve is logged and retried later (rig cameras kept for a failed warm-up).

Checkpoints (:meth:`save_checkpoint` / :meth:`resume`) are plain numpy + JSON, written
atomically: the warm-up result and every frame's measurements since the first. iSAM2's state
depends on the whole sequence of updates, so resuming *replays* it — the same factors and
updates in the same order, entries and restarts included — which reproduces the uninterrupted
run (checked against the stored values on load). Cost of a resume: one update per frame seen.

Removed options, measured useless: relinearisation (above), forced relinearisation after a
re-fit (worse, spikes of 0.5–2.7 s), 2 pre-fit steps (+0.5 ms, no gain), nonlinear online
frames (1.9 → 4.5 ms from frame 150 to 1000), gtsam's ``IncrementalFixedLagSmoother`` (≈ 31 ms
per update; replaced by the restarts of 6).

Not yet: moving cameras (InputError; needs the alignment stage, issue 6), relinearising β
during the stream.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass, field
from typing import Iterator, Sequence

import gtsam
import numpy as np

from factors.limits import hinge
from factors.reprojection import ReprojectionBlock
from factors.smoothness import pose_second_difference
from trophies_graph.body.kinematics import active_theta, prepare_body
from trophies_graph.body.model import BodyModel
from trophies_graph.body.projection import project_prepared
from trophies_graph.camera import intrinsics_array
from trophies_graph.errors import InputError
from trophies_graph.estimate import Estimate, PersonTrack
from trophies_graph.graph import keys as K
from trophies_graph.graph.builder import N_THETA, ProblemConfig, build_problem, reduced_hinge_spec
from trophies_graph.solvers.batch import initial_cameras, is_up_to_scale
from trophies_graph.storage import load_npz, save_npz

log = logging.getLogger(__name__)

CHECKPOINT_VERSION = 2
WILDFIRE_THRESHOLD = 0.01   # iSAM2 back-substitution threshold: halves the newest estimate's cost vs 0.001
PREFIT_LOSS = "huber"       # the pre-fit's keypoint loss (does not vanish far out, unlike Geman–McClure)
REINIT_ITERATIONS = 8
ENTRY_ITERATIONS = 10
THETA_STEP_SCALE = 7.0     # online θ prior: random walk with σ = this × the batch's second-difference σ
HINGE_SIGMA = 0.02          # rad, the batch graph's joint-limit σ
MIN_VIEW_KEYPOINTS = 6      # a "good" frame of a person: ≥ 2 views with this many detected keypoints
# failures of a warm-up or a person's initialisation that must not escape add_frame (logged)
_SOLVE_ERRORS = (InputError, ValueError, ArithmeticError, np.linalg.LinAlgError, RuntimeError)


@dataclass
class OnlineConfig:
    """Online estimator settings (defaults are the measured choice; see the module docstring).

    - ``problem``: the factor settings (σ, loss, priors) shared with the batch graph;
    - ``warmup`` frames solved in batch (``warmup_iterations`` LM iterations at most);
    - ``cameras`` after warm-up: "variable" (re-estimated every ``camera_every`` frames from
      every frame's keypoints, module docstring) or "frozen" (the warm-up's, constants);
    - ``reinit_px``: when the prediction's median reprojection error exceeds it (pixels; normal
      frames measured ≤ 9 px) and ≥ 2 views see ≥ 6 keypoints, the frame is first re-fitted to
      its own detections (0 disables): after a gap the coasting prediction is so far off that the
      robust loss would reject every detection;
    - ``entry_frames``: a person not yet tracked is initialised once it has this many good frames
      (≥ 2 views with ≥ 6 keypoints) within the last 3 × ``entry_frames`` frames;
    - ``lost_frames``: a tracked person undetected for more than this many frames is dropped
      (its coasted frames are marked absent); it re-enters like a new person, shape kept;
    - ``window`` (frames): every ``window`` frames iSAM2 restarts from the exact marginal of the
      variables the next frames connect to (bounded iSAM2 tree, flat cost; older frames keep
      their values at the restart); None keeps one tree for the whole stream.
    """

    problem: ProblemConfig = field(default_factory=ProblemConfig)
    warmup: int = 30
    warmup_iterations: int = 30
    cameras: str = "variable"
    camera_every: int = 10
    window: int | None = 200
    reinit_px: float = 15.0
    entry_frames: int = 10
    lost_frames: int = 15

    def __post_init__(self):
        if self.cameras not in ("frozen", "variable"):
            raise InputError(f"online config cameras: 'frozen' or 'variable', got {self.cameras!r}")
        if int(self.warmup) < 3:
            raise InputError(f"online config warmup: need at least 3 frames, got {self.warmup}")
        if self.window is not None and int(self.window) < 3:
            raise InputError(f"online config window: need at least 3 frames (or None), got {self.window}")
        for name, low in (("camera_every", 1), ("entry_frames", 3), ("lost_frames", 1)):
            if int(getattr(self, name)) < low:
                raise InputError(f"online config {name}: need at least {low}, got {getattr(self, name)}")

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["problem"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d["problem"].items()}
        return d

    @classmethod
    def from_json(cls, d: dict) -> "OnlineConfig":
        d = dict(d)
        p = {k: (np.asarray(v, dtype=np.float64) if isinstance(v, list) else v) for k, v in d.pop("problem").items()}
        return cls(problem=ProblemConfig(**p), **d)


@dataclass
class FrameEstimate:
    """The estimate of frame ``t`` right after its update: ``w_T_root`` (H,4,4), ``theta``
    (H,69) rad, ``joints`` (H,J,3) world metres, ``present`` (H,) bool (NaN rows for people not
    tracked in this frame); ``accepted`` False for a rejected frame (the latest accepted frame's
    estimate is returned); ``update_ms`` wall time of the call."""

    t: int
    w_T_root: np.ndarray
    theta: np.ndarray
    joints: np.ndarray
    present: np.ndarray
    accepted: bool = True
    update_ms: float = 0.0


class _FrameProjector:
    """Projects one person's keypoints of one frame into all cameras (one kernel call, cached on
    the inputs). Cameras ``w_T_c`` (C,4,4) and β (in ``body``) are constants; Jacobian columns:
    root (6), reduced θ (A). :attr:`cameras` is the same projection with the Jacobian columns of
    the cameras' right perturbations (6C) instead."""

    def __init__(self, body, intr, active, n_theta, root_key, theta_key, w_T_c, counter):
        self.body, self.intr, self.active, self.n_theta = body, intr, active, n_theta
        self.rk, self.qk, self.cams = root_key, theta_key, w_T_c
        self.C = len(intr)
        self.counter = counter
        self._key = None
        self._out = None

    def __call__(self, values: gtsam.Values, t: int, jacobians: bool):
        root = values.atPose3(self.rk).matrix()
        theta = values.atVector(self.qk)
        key = (root.tobytes(), theta.tobytes())
        if self._key != key or (jacobians and self._out[2] is None):
            self._out = self._compute(root, theta, jacobians)
            self._key = key
        uv, valid, J, _ = self._out
        return uv, valid, (J if jacobians else None)

    def cameras(self, values: gtsam.Values, t: int, jacobians: bool):
        uv, valid, _ = self(values, t, jacobians)
        return uv, valid, (self._out[3] if jacobians else None)

    def _compute(self, root, theta, jacobians):
        full = np.zeros((1, self.n_theta))
        full[0, self.active] = theta
        self.counter["kernel_calls"] += 1
        p = project_prepared(self.body, root[None], full, self.intr, self.cams, jacobians)
        C, Kp = self.C, p.uv.shape[2]
        uv, valid = p.uv[0].reshape(C * Kp, 2), p.valid[0].reshape(C * Kp)
        if not jacobians:
            return uv, valid, None, None
        A = len(self.active)
        J = np.empty((C, Kp, 2, 6 + A))
        J[..., :6] = p.d_root[0]
        J[..., 6:] = p.d_theta[0][..., self.active]
        Jc = np.zeros((C, Kp, 2, 6 * C))
        for i in range(C):
            Jc[i, :, :, 6 * i:6 * i + 6] = p.d_cam[0, i]
        return uv, valid, J.reshape(C * Kp, 2, -1), Jc.reshape(C * Kp, 2, -1)


def _rows(factor, point: gtsam.Values) -> tuple[np.ndarray, np.ndarray]:
    """Whitened (A, r) of ``factor`` linearised at ``point``: r ≈ A δ + r0 with r0 = −b."""
    A, b = factor.linearize(point).jacobian()
    return np.asarray(A), -np.asarray(b).reshape(-1)


def _hessian(keys, dims, G, g, f) -> gtsam.HessianFactor:
    """One HessianFactor ½(f − 2δᵀg + δᵀGδ) over any number of keys (blocks summed by gtsam)."""
    if len(keys) == 1:
        return gtsam.HessianFactor(keys[0], G, g, f)
    if len(keys) == 2:
        a, b = dims
        return gtsam.HessianFactor(keys[0], keys[1], G[:a, :a], G[:a, a:], g[:a], G[a:, a:], g[a:], f)
    o = np.concatenate([[0], np.cumsum(dims)])
    gfg = gtsam.GaussianFactorGraph()
    for i, k in enumerate(keys):
        gfg.push_back(gtsam.HessianFactor(k, G[o[i]:o[i + 1], o[i]:o[i + 1]], g[o[i]:o[i + 1]], f if i == 0 else 0.0))
        for j in range(i + 1, len(keys)):
            Z = np.zeros((dims[i], dims[i]))
            gfg.push_back(gtsam.HessianFactor(k, keys[j], Z, G[o[i]:o[i + 1], o[j]:o[j + 1]], np.zeros(dims[i]),
                                              np.zeros((dims[j], dims[j])), np.zeros(dims[j]), 0.0))
    return gtsam.HessianFactor(gfg)


class OnlineEstimator:
    """iSAM2 estimate of H people seen by C static cameras, one frame at a time (module docstring).

    ``cameras``: the session's :class:`CameraInfo` tuple (intrinsics, static rig poses of
    ``config.problem.camera_source``); ``layout``: keypoint layout name; ``people``: person ids
    (the H axis of the measurements, as in the session); ``model``: body model (default built-in).

    Up-to-scale cameras (``camera_source`` e.g. ``"dust3r"``): the warm-up runs the batch's
    alignment stage on its window (IMU gravity, the bones' and ``depth``'s metric scale; no floor
    — contact is not streamed) and the later camera steps use the front-end poses through the
    solved Sim(3) as their prior. ``depth``: the static cameras' depth sources (the session's
    ``depth``; each source's first view is used), the metric cue of the warm-up.
    """

    def __init__(self, cameras, layout: str, people: Sequence[str], model: BodyModel | None = None,
                 config: OnlineConfig | None = None, depth: Sequence = ()):
        from trophies_graph.body.builtin import BuiltinBody

        self.cameras = tuple(cameras)
        if not all(bool(c.static) for c in self.cameras):
            raise InputError("online estimation handles static cameras only (metric, or up to scale and "
                             "placed by the warm-up's alignment stage); for moving cameras use the batch solve")
        self.depth = _warmup_depth(depth, self.cameras)
        self.layout, self.people = layout, tuple(people)
        self.model = model or BuiltinBody()
        self.cfg = config or OnlineConfig()
        self.C, self.H = len(self.cameras), len(self.people)
        self.Kp = len(self.model.keypoints(layout).names)
        self.J = len(self.model.joint_names)
        self.intr = np.ascontiguousarray(intrinsics_array([c.intrinsics for c in self.cameras]))
        self.active = active_theta(self.model, layout)
        self.A = len(self.active)
        self.n_theta = 3 * (self.J - 1)
        src = self.cfg.problem.camera_source
        self.up_to_scale = is_up_to_scale(self.cameras, src)
        if self.up_to_scale:  # placed in the metric world by the warm-up's alignment stage
            self.measured, self.cam_sigmas = None, None
        else:
            self.measured, self.cam_sigmas = initial_cameras(self.cameras, src)
        pc = self.cfg.problem
        self._theta_w = 1.0 / np.asarray(pc.theta_sigmas, dtype=np.float64)[self.active]
        self._theta_prior = gtsam.noiseModel.Diagonal.Sigmas(1.0 / self._theta_w)
        self._root_prior = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([pc.root_prior_rot] * 3 + [pc.root_prior_trans] * 3))
        self._hinge = reduced_hinge_spec(self.active)
        self._diag_q = (np.arange(6, 6 + self.A), np.arange(6, 6 + self.A))
        self._step_w = 1.0 / (THETA_STEP_SCALE * np.broadcast_to(pc.smooth_theta, (N_THETA,))[self.active])
        self._theta_step = gtsam.noiseModel.Diagonal.Precisions(self._step_w ** 2)
        self._zero_q = np.zeros(self.A)
        self.counter = {"kernel_calls": 0, "factors_added": 0, "updates": 0, "reinit": 0, "entries": 0,
                        "lost": 0, "camera_steps": 0, "restarts": 0}
        self.first: int | None = None
        self.last = -1
        self._uv, self._conf, self._good = [], [], []   # every frame since the first (replay log)
        self._hist_root, self._hist_theta, self._hist_joints, self._hist_present = [], [], [], []
        self.warm: dict | None = None
        self._ws: int | None = None    # index of the warm-up window's first frame (first good detection)
        self.isam = None
        self._latest: FrameEstimate | None = None
        # per person: shape, body kernels, tracking state
        self.betas = np.zeros((self.H, self.model.n_betas))
        self.shape_known = np.zeros(self.H, bool)
        self.bodies: list = [None] * self.H
        self.joint_kernels: list = [None] * self.H
        self.tracked = np.zeros(self.H, bool)
        self.last_seen = np.full(self.H, -(10 ** 9))
        self.seg_end = np.full(self.H, -(10 ** 9))      # last frame with variables of the previous segment
        self._retry = np.full(self.H, -(10 ** 9))       # first frame a failed entry may be retried
        # per person-frame with variables: (root prior centre (4,4), index of the cameras it used)
        self._vars: dict[tuple[int, int], tuple[np.ndarray, int]] = {}
        self._cam_sets: list[np.ndarray] = []
        self.cam_keys = [K.camera(i) for i in range(self.C)] if self.cfg.cameras == "variable" else None
        self._cam_info = None     # accumulated camera information (G, g, f) since the last camera step
        self._live: list[tuple[int, int]] = []   # person-frames with a variable in the current ISAM2
        self._final: dict[int, np.ndarray] = {}   # values of variables no longer in it (after a restart)
        self._restart_at = 0
        self._cam_step_at = 0
        # per frame after warm-up: seconds in (predict, prefit, linearise, iSAM2 update, estimate)
        self.timing: list[tuple[float, float, float, float, float]] = []

    @classmethod
    def from_session(cls, session, model: BodyModel | None = None, config: OnlineConfig | None = None):
        """An estimator for the cameras, layout and people of ``session``."""
        return cls(session.cameras, session.layout, session.people, model, config, depth=session.depth)

    # ------------------------------------------------------------------ public API
    @property
    def warmed_up(self) -> bool:
        return self.warm is not None

    def add_frame(self, t: int, uv, conf) -> FrameEstimate | None:
        """Feed frame ``t``: ``uv`` (C,H,K,2) pixels (NaN = missing), ``conf`` (C,H,K) in [0,1].

        Returns the estimate of frame t right after its update, ``None`` while the warm-up
        buffer is filling, or the latest estimate with ``accepted=False`` for a rejected frame.
        """
        t0 = time.perf_counter()
        uv, conf = self._sanitize(uv, conf)
        t = int(t)
        if self.first is None:
            self.first = t
        if t <= self.last:
            log.warning("online: frame %d rejected (last frame is %d): out of order or repeated", t, self.last)
            if self._latest is None:
                return None
            return dataclasses.replace(self._latest, accepted=False, update_ms=1e3 * (time.perf_counter() - t0))
        if t > self.last + 1 and self.last >= 0:
            log.warning("online: frames %d–%d missing; inserted with no detections", self.last + 1, t - 1)
            for s in range(self.last + 1, t):
                self._ingest(s, np.full_like(uv, np.nan), np.zeros_like(conf))
        est = self._ingest(t, uv, conf)
        if est is not None:
            est.update_ms = 1e3 * (time.perf_counter() - t0)
            self._latest = est
        return est

    def stream(self, session, frames=None) -> Iterator[FrameEstimate | None]:
        """Feed the frames of ``session`` (default all, in order); yields each add_frame result."""
        frames = range(session.n_frames) if frames is None else frames
        for t in frames:
            yield self.add_frame(t, session.uv[:, t], session.conf[:, t])

    def frame_count(self) -> int:
        return 0 if self.first is None else self.last - self.first + 1

    def history(self) -> dict:
        """Per-frame estimates as returned, for the frames after warm-up (warm-up frames and a
        person's entry frames: their batch values; coasted frames of a person then declared lost:
        absent): ``w_T_root`` (T,H,4,4), ``theta`` (T,H,69), ``joints`` (T,H,J,3) (NaN where
        absent), ``present`` (T,H)."""
        if not self._hist_root:
            return {"w_T_root": np.zeros((0, self.H, 4, 4)), "theta": np.zeros((0, self.H, N_THETA)),
                    "joints": np.zeros((0, self.H, self.J, 3)), "present": np.zeros((0, self.H), bool)}
        return {"w_T_root": np.stack(self._hist_root), "theta": np.stack(self._hist_theta),
                "joints": np.stack(self._hist_joints), "present": np.stack(self._hist_present)}

    def frozen_cameras(self) -> np.ndarray:
        """(C,4,4) cameras used by new frames (the latest camera step's estimate when variable)."""
        if self._cam_sets:
            return self._cam_sets[-1].copy()
        if self.measured is None:
            raise InputError("online: the cameras come from an up-to-scale source and are placed by the "
                             "warm-up; there are no metric cameras before it")
        return self.measured.copy()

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

    def _ingest(self, t: int, uv, conf):
        self.last = t
        self._uv.append(uv)
        self._conf.append(conf)
        self._good.append(_good_people(conf))
        if self.warm is None:
            if self._ws is None and self._good[-1].any():
                self._ws = len(self._uv) - 1
            if self._ws is None or len(self._uv) - self._ws < self.cfg.warmup:
                return None
            if not self._warmup():
                return None
            self._start()
            self._enter_people(t)
            return self._frame_estimate(t)
        return self._step(t, uv, conf)

    def _meas(self, t: int, h: int):
        n = t - self.first
        return self._uv[n][:, h], self._conf[n][:, h]

    # ------------------------------------------------------------------ warm-up (batch)
    def _warmup(self):
        """Batch solve of the warm-up window (cameras, shapes, bodies of the people with enough
        good frames in it); the others enter later. On failure the rig cameras are kept."""
        W, ws = self.cfg.warmup, self._ws
        uv = np.stack(self._uv[ws:ws + W], axis=1)   # (C, W, H, K, 2)
        conf = np.stack(self._conf[ws:ws + W], axis=1)
        part = np.stack(self._good[ws:ws + W]).sum(0) >= min(self.cfg.entry_frames, W)
        w = {"start": np.array(ws), "part": part, "cams": None if self.measured is None else self.measured.copy(),
             "betas": np.zeros((self.H, self.model.n_betas)),
             "roots": np.tile(np.eye(4), (self.H, W, 1, 1)), "thetas": np.zeros((self.H, W, self.A)),
             "prior": np.tile(np.eye(4), (self.H, W, 1, 1))}
        idx = np.flatnonzero(part)
        if len(idx):
            try:
                sol = self._batch_window(uv[:, :, idx], conf[:, :, idx], [self.people[h] for h in idx], None)
            except _SOLVE_ERRORS as exc:
                if self.up_to_scale:
                    return self._retry_warmup(f"the warm-up's alignment stage failed ({exc})")
                log.warning("online: warm-up batch failed (%s); rig cameras kept, people enter one by one", exc)
                w["part"] = np.zeros(self.H, bool)
            else:
                w["cams"] = sol["cams"]
                for k in ("betas", "roots", "thetas", "prior"):
                    w[k][idx] = sol[k]
                if self.up_to_scale:
                    w["measured"], w["cam_sigmas"] = sol["measured"], sol["cam_sigmas"]
        elif self.up_to_scale:
            return self._retry_warmup("nobody was seen well enough in the warm-up window to place the cameras")
        self.warm = w
        return True

    def _retry_warmup(self, why: str) -> bool:
        """Up-to-scale cameras cannot be placed from this window: start the warm-up again at the
        next frame with a good detection (a warning; nothing is estimated until then)."""
        log.warning("online: %s; the warm-up starts again from the next good frame", why)
        good = [n for n in range(self._ws + 1, len(self._good)) if self._good[n].any()]
        self._ws = good[0] if good else None
        return False

    def _batch_window(self, uv, conf, people, cams):
        """Batch smoothing of a window (uv (C,L,P,K,2), conf (C,L,P,K)) of the P ``people``
        exactly as :func:`trophies_graph.solvers.batch.solve` would solve that session: cameras
        variables with the rig prior (``cams`` None) or the constants ``cams`` (C,4,4). Returns
        cams (C,4,4), betas (P,B), roots (P,L,4,4), thetas (P,L,A), prior (P,L,4,4) (the
        initialisation the root priors are centred on)."""
        from trophies_graph.graph.init import initialize_people
        from trophies_graph.session import Session
        from trophies_graph.solvers.batch import SolverConfig, _initialize_any, initialize, optimize

        session = Session(self.cameras, tuple(people), self.layout, uv, conf,
                          depth=self.depth if cams is None and self.up_to_scale else ())
        pc = dataclasses.replace(self.cfg.problem, cameras="variable" if cams is None else "frozen",
                                 per_frame=False, temporal=True)
        world = None
        if cams is None and self.up_to_scale:  # the alignment stage, as the batch solve would run it
            w_T_c0, _, _, init, world = _initialize_any(session, self.model, pc.camera_source)
            prob = build_problem(session, self.model, w_T_c0, init, pc, world=world)
        elif cams is None:
            w_T_c0, measured, sig, init = initialize(session, self.model, pc.camera_source)
            prob = build_problem(session, self.model, w_T_c0, init, pc, sig, camera_prior=measured)
        else:
            res = initialize_people(session, self.model, cams, [c.intrinsics for c in self.cameras])
            init = {n: {"w_T_root": r.w_T_root, "theta": r.theta, "betas": r.betas} for n, r in enumerate(res)}
            prob = build_problem(session, self.model, cams, init, pc)
        values, *_ = optimize(prob, SolverConfig(problem=pc, max_iterations=self.cfg.warmup_iterations,
                                                 progress=False))
        L, P = uv.shape[1], len(people)
        out = {"cams": cams if cams is not None else
               np.stack([values.atPose3(K.camera(i, 0)).matrix() for i in range(self.C)]),
               "betas": np.stack([values.atVector(K.shape(n)) for n in range(P)]),
               "roots": np.stack([[values.atPose3(K.root(n, s)).matrix() for s in range(L)] for n in range(P)]),
               "thetas": np.stack([[values.atVector(K.theta(n, s)) for s in range(L)] for n in range(P)]),
               "prior": np.stack([np.asarray(init[n]["w_T_root"][:L], dtype=np.float64) for n in range(P)])}
        if world is not None:
            # the camera prior of the later camera steps: the front-end poses through the solved
            # Sim(3) of their source, with the source's σ (translation × its scale)
            S = values.atSimilarity3(prob.world["sim3"][world.cameras_frame])
            recs = [c.pose(pc.camera_source) for c in self.cameras]
            out["measured"] = np.stack([S.transformFrom(gtsam.Pose3(r.w_T_c)).matrix() for r in recs])
            out["cam_sigmas"] = np.array([np.median([r.sigma_rot for r in recs]),
                                          S.scale() * np.median([r.sigma_trans for r in recs])])
        return out

    @staticmethod
    def _new_isam():
        params = gtsam.ISAM2Params()
        params.enableRelinearization = False   # each frame is linearised once (module docstring)
        params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(WILDFIRE_THRESHOLD))
        return gtsam.ISAM2(params)

    def _start(self):
        """Make iSAM2 from the warm-up result (deterministic in ``self.warm`` and the frames)."""
        w = self.warm
        if self.up_to_scale:  # the warm-up placed the cameras (also when resuming a checkpoint)
            self.measured = np.asarray(w["measured"], dtype=np.float64)
            self.cam_sigmas = tuple(float(x) for x in w["cam_sigmas"])
        self.isam = self._new_isam()
        self._cam_sets = [np.ascontiguousarray(w["cams"])]
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if self.cam_keys is not None:
            s_rot, s_tr = self.cam_sigmas
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([s_rot] * 3 + [s_tr] * 3))
            for i, k in enumerate(self.cam_keys):
                values.insert(k, gtsam.Pose3(w["cams"][i]))
                graph.add(gtsam.PriorFactorPose3(k, gtsam.Pose3(self.measured[i]), noise))
        W = self.cfg.warmup
        frames = range(self.first + int(w["start"]), self.first + int(w["start"]) + W)
        for h in np.flatnonzero(w["part"]):
            self._set_shape(h, w["betas"][h])
            self._insert_segment(h, frames, w["roots"][h], w["thetas"][h], w["prior"][h], graph, values)
        for _ in self._uv:
            self._append_history()
        for h in np.flatnonzero(w["part"]):
            self._set_history(h, frames, w["roots"][h], w["thetas"][h])
        self._update(graph, values)
        self._restart_at = self.last
        if self.cam_keys is not None:
            self._camera_step(self.last, force=True)
        for h in np.flatnonzero(w["part"]):
            self.tracked[h] = True
            seen = [s for s in frames if self._seen(h, s)]
            self.last_seen[h] = seen[-1]
            for s in range(frames[0], seen[0]):
                self._hist_present[s - self.first][h] = False
            if self.last - self.last_seen[h] > self.cfg.lost_frames:
                self._lose(h, self.last + 1)

    def _seen(self, h: int, t: int) -> bool:
        return bool((self._conf[t - self.first][:, h] > 0).any())

    def _set_shape(self, h: int, betas):
        self.betas[h] = betas
        self.shape_known[h] = True
        self.bodies[h] = prepare_body(self.model, self.layout, self.betas[h])
        self.joint_kernels[h] = prepare_body(self.model, "joints", self.betas[h])

    # ------------------------------------------------------------------ factors of one person and frame
    def _projector(self, h: int, t: int, cams: np.ndarray) -> _FrameProjector:
        return _FrameProjector(self.bodies[h], self.intr, self.active, self.n_theta, K.root(h, t), K.theta(h, t),
                               cams, self.counter)

    def _blocks(self, h, t, proj, z, w, loss: str, cameras: bool) -> list[ReprojectionBlock]:
        """Person h's keypoint block of frame t over (root, θ); with ``cameras`` also the same
        residuals over the camera keys (their whitened Jacobian, for the camera information)."""
        pc = self.cfg.problem
        out = [ReprojectionBlock([K.root(h, t), K.theta(h, t)], [6, self.A], proj, t, z, w, pc.sigma_px, loss,
                                 pc.loss_c, name=f"keypoints person {h} frame {t}")]
        if cameras:
            out.append(ReprojectionBlock(self.cam_keys, [6] * self.C, proj.cameras, t, z, w, pc.sigma_px, loss,
                                         pc.loss_c, name=f"keypoints person {h} frame {t} (cameras)"))
        return out

    def _has(self, h: int, t: int) -> bool:
        return (h, t) in self._vars

    def _terms(self, h: int, t: int, prior_root, has=None):
        """Person h's nonlinear factors of frame t except the keypoint block and the (linear)
        θ prior: root prior, hinge limits or None, root second difference over (t−2, t−1, t) or
        None, θ random-walk step θ_t − θ_{t−1} (``BetweenFactorVector``) or None. ``has(s)``: frame
        s of person h has variables (default: those in the estimator)."""
        pc = self.cfg.problem
        has = has or (lambda s: self._has(h, s))
        xk, qk = K.root(h, t), K.theta(h, t)
        prior_f = gtsam.PriorFactorPose3(xk, gtsam.Pose3(prior_root), self._root_prior)
        h_index, h_sign, h_bound = self._hinge
        hinge_f = hinge(qk, self.A, h_index, h_sign, h_bound, HINGE_SIGMA) if pc.joint_limits and len(h_index) else None
        pose2_f = step_f = None
        if pc.temporal and has(t - 1):
            step_f = gtsam.BetweenFactorVector(K.theta(h, t - 1), qk, self._zero_q, self._theta_step)
            if has(t - 2):
                pose2_f = pose_second_difference(K.root(h, t - 2), K.root(h, t - 1), xk, pc.smooth_root_rot,
                                                 pc.smooth_root_trans)
        return prior_f, hinge_f, pose2_f, step_f

    def _nonlinear(self, h: int, t: int, prior_root, cams, z=None, w=None, loss=None, has=None) -> list:
        """Person h's factors of frame t as a gtsam graph holds them (cameras and β constants):
        :meth:`_terms`, the θ prior, and the keypoint block over all cameras when ``z`` has a
        detection."""
        out = [f for f in self._terms(h, t, prior_root, has) if f is not None]
        out.append(gtsam.PriorFactorVector(K.theta(h, t), self._zero_q, self._theta_prior))
        if z is not None and np.isfinite(z).any():
            proj = self._projector(h, t, cams)
            out.append(self._blocks(h, t, proj, z, w, loss or self.cfg.problem.loss, False)[0].factor())
        return out

    def _frame_system(self, h, t, point, prior_f, hinge_f, blocks):
        """Gauss–Newton system of person h's single-frame terms (keypoint block, root prior,
        θ prior, hinge limits) at ``point`` over [root (6), θ (A)]: G (n,n), g (n,) and f with
        error ≈ ½(f − 2δᵀg + δᵀGδ); with a camera block also (J_body, J_cam, r) of the keypoints."""
        n = 6 + self.A
        G, g, f = np.zeros((n, n)), np.zeros(n), 0.0
        cam = None
        if blocks:
            r, Jb = blocks[0].evaluate(point, True)
            J = np.hstack(Jb)
            G = J.T @ J
            g = -(J.T @ r)
            f = float(r @ r)
            if len(blocks) > 1:
                cam = (J, np.hstack(blocks[1].evaluate(point, True)[1]), r)
        A, r = _rows(prior_f, point)
        G[:6, :6] += A.T @ A
        g[:6] -= A.T @ r
        f += float(r @ r)
        q = point.atVector(K.theta(h, t))
        rq = self._theta_w * q
        G[self._diag_q] += self._theta_w ** 2
        g[6:] -= self._theta_w * rq
        f += float(rq @ rq)
        if hinge_f is not None:
            # factors.limits.hinge in closed form (one-sided, diagonal): r_n = max(0, b_n − s_n·q_i)/σ
            idx, sign, bound = self._hinge
            gap = bound - sign * q[idx]
            on = gap > 0
            rh = np.where(on, gap, 0.0) / HINGE_SIGMA
            dh = np.where(on, -sign / HINGE_SIGMA, 0.0)
            ii = idx + 6
            np.add.at(G, (ii, ii), dh * dh)
            np.add.at(g, ii, -dh * rh)
            f += float(rh @ rh)
        return G, g, f, cam

    def _linear(self, h, t, point, terms, blocks, graph):
        """Add person h's frame-t factors linearised at ``point`` to ``graph`` as native factors:
        one HessianFactor over (root, θ) of the single-frame terms (measured: iSAM2 eliminates
        Hessian factors ≈ 1.6× faster than the same Jacobian factors), the root second
        difference as a HessianFactor, the θ step (native, linear); accumulate the frame's camera
        information (its body marginalised) when the cameras are variable."""
        xk, qk = K.root(h, t), K.theta(h, t)
        prior_f, hinge_f, pose2_f, step_f = terms
        G, g, f, cam = self._frame_system(h, t, point, prior_f, hinge_f, blocks)
        graph.add(gtsam.LinearContainerFactor(_hessian([xk, qk], [6, self.A], G, g, f), point))
        n = 1
        if pose2_f is not None:
            graph.add(gtsam.LinearContainerFactor(gtsam.HessianFactor(pose2_f.linearize(point)), point))
            n += 1
        if step_f is not None:
            graph.add(step_f)
            n += 1
        self.counter["factors_added"] += n
        if cam is not None:
            J, Jc, r = cam
            Hbc = J.T @ Jc
            X = np.linalg.solve(G, np.column_stack([Hbc, g]))
            S = Jc.T @ Jc - Hbc.T @ X[:, :-1]
            s = -(Jc.T @ r) - Hbc.T @ X[:, -1]
            fc = f - float(g @ X[:, -1])
            if self._cam_info is None:
                self._cam_info = [S, s, fc]
            else:
                self._cam_info[0] += S
                self._cam_info[1] += s
                self._cam_info[2] += fc

    def _insert_segment(self, h, frames, roots, thetas, priors, graph, values):
        """Person h's variables and linearised factors of consecutive ``frames`` at the given
        values (root (L,4,4), reduced θ (L,A)), root priors centred on ``priors`` (L,4,4)."""
        cam = len(self._cam_sets) - 1
        cams = self._cam_sets[cam]
        frames = list(frames)
        point = gtsam.Values()
        for n, t in enumerate(frames):
            point.insert(K.root(h, t), gtsam.Pose3(roots[n]))
            point.insert(K.theta(h, t), np.asarray(thetas[n], dtype=np.float64))
        for n, t in enumerate(frames):
            self._vars[(h, t)] = (np.asarray(priors[n], dtype=np.float64), cam)
            z, w = self._meas(t, h)
            terms = self._terms(h, t, priors[n])
            blocks = []
            if np.isfinite(z).any():
                blocks = self._blocks(h, t, self._projector(h, t, cams), z, w, self.cfg.problem.loss,
                                      self.cam_keys is not None)
            self._linear(h, t, point, terms, blocks, graph)
            values.insert(K.root(h, t), gtsam.Pose3(roots[n]))
            values.insert(K.theta(h, t), np.asarray(thetas[n], dtype=np.float64))
            self._live.append((h, t))
        self.seg_end[h] = frames[-1]

    # ------------------------------------------------------------------ per frame
    def _step(self, t: int, uv, conf) -> FrameEstimate:
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        tp = [0.0, 0.0, 0.0]
        cams = self._cam_sets[-1]
        for h in np.flatnonzero(self.tracked):
            if self._seen(h, t):
                self.last_seen[h] = t
            elif t - self.last_seen[h] > self.cfg.lost_frames:
                self._lose(h, t)
                continue
            self._person_step(h, t, uv[:, h], conf[:, h], cams, graph, values, tp)
        c1 = time.perf_counter()
        self._update(graph, values)
        if self.cam_keys is not None and t - self._cam_step_at >= self.cfg.camera_every:
            self._camera_step(t)
        c2 = time.perf_counter()
        self._append_history()
        for h in np.flatnonzero(self.tracked):
            root = self.isam.calculateEstimatePose3(K.root(h, t)).matrix()
            theta = np.asarray(self.isam.calculateEstimateVector(K.theta(h, t)))
            self._set_history(h, [t], root[None], theta[None])
        self._enter_people(t)
        if self.cfg.window is not None and t - self._restart_at >= self.cfg.window:
            self._restart()
        out = self._frame_estimate(t)
        c3 = time.perf_counter()
        self.timing.append((tp[0], tp[1], tp[2], c2 - c1, c3 - c2))
        return out

    def _person_step(self, h, t, z, w, cams, graph, values, tp):
        """Predict, pre-fit and linearise person h's frame t; add its factors and values."""
        c0 = time.perf_counter()
        xk, qk = K.root(h, t), K.theta(h, t)
        prior_root, theta = self._predict(h, t)
        self._vars[(h, t)] = (prior_root, len(self._cam_sets) - 1)
        terms = self._terms(h, t, prior_root)
        point = gtsam.Values()
        for s in [s for s, f in ((t - 1, terms[3]), (t - 2, terms[2])) if f is not None]:
            row = s - self.first
            point.insert(K.root(h, s), gtsam.Pose3(self._hist_root[row][h]))
            point.insert(K.theta(h, s), self._hist_theta[row][h][self.active])
        point.insert(xk, gtsam.Pose3(prior_root))
        point.insert(qk, theta)
        blocks = []
        if np.isfinite(z).any():
            proj = self._projector(h, t, cams)
            if self.cfg.reinit_px > 0:
                self._maybe_reinit(proj, h, t, point, z, w, cams)
            blocks = self._blocks(h, t, proj, z, w, PREFIT_LOSS, self.cam_keys is not None)
        c1 = time.perf_counter()
        self._prefit(h, t, point, terms, blocks[:1])
        c2 = time.perf_counter()
        for b in blocks:
            b.loss = self.cfg.problem.loss   # the same residual models with the graph's loss
        self._linear(h, t, point, terms, blocks, graph)
        values.insert(xk, point.atPose3(xk))
        values.insert(qk, point.atVector(qk))
        self._live.append((h, t))
        self.seg_end[h] = t
        tp[0] += c1 - c0
        tp[1] += c2 - c1
        tp[2] += time.perf_counter() - c2

    def _prefit(self, h, t, point, terms, blocks):
        """One Gauss–Newton step on person h's frame-t variables with frames t−1, t−2 held at
        their returned estimates (a better linearisation point for iSAM2; the pre-fit's keypoint
        loss is Huber: at the prediction a limb may be 3σ off, where Geman–McClure would already
        ignore its keypoints). Updates ``point`` in place."""
        xk, qk = K.root(h, t), K.theta(h, t)
        prior_f, hinge_f, pose2_f, step_f = terms
        Lam, eta, _, _ = self._frame_system(h, t, point, prior_f, hinge_f, blocks)
        if pose2_f is not None:
            A, r2 = _rows(pose2_f, point)
            A3 = A[:, 12:18]   # columns of x_t (keys t−2, t−1, t)
            Lam[:6, :6] += A3.T @ A3
            eta[:6] -= A3.T @ r2
        if step_f is not None:
            rq = self._step_w * (point.atVector(qk) - point.atVector(K.theta(h, t - 1)))
            Lam[self._diag_q] += self._step_w ** 2
            eta[6:] -= self._step_w * rq
        # numpy's LAPACK, not scipy's: scipy's OpenBLAS wakes its own threads, whose spinning on 2
        # shared cores measured 16 ms per frame
        delta = np.linalg.solve(Lam, eta)
        point.update(xk, point.atPose3(xk).retract(delta[:6]))
        point.update(qk, point.atVector(qk) + delta[6:])

    def _predict(self, h: int, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Constant-velocity prediction of frame t (root (4,4), reduced θ (A,)) from the estimates
        of t−1 and t−2 as returned (filtered; deterministic and free of iSAM2 queries)."""
        n = t - self.first
        p1, q1 = self._hist_root[n - 1][h], self._hist_theta[n - 1][h][self.active]
        if not self._has(h, t - 2):
            return p1.copy(), q1.copy()
        p2, q2 = self._hist_root[n - 2][h], self._hist_theta[n - 2][h][self.active]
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
        from trophies_graph.solvers.lm import levenberg_marquardt

        root = point.atPose3(xk).matrix()
        g = gtsam.NonlinearFactorGraph()
        for f in self._nonlinear(h, t, root, cams, z, w, PREFIT_LOSS, has=lambda s: False):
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

    def _update(self, graph, values):
        res = self.isam.update(graph, values)
        self.counter["reeliminated_last"] = res.getVariablesReeliminated()
        self.counter["updates"] += 1

    def _restart(self):
        """A new ISAM2 holding only what the next frames connect to — per tracked person the
        roots of the last two frames and θ of the last one, and the cameras — with the old one's
        exact marginal on them (one HessianFactor per group, at the same linearisation points;
        nothing is ever relinearised, so the following estimates are those of the old tree). The
        other variables keep their current estimate (:meth:`current_values`). gtsam 4.3's
        ``~BayesTree`` walks the whole tree in every ``ISAM2.update`` (measured +0.25 ms per 1000
        frames per person), and ``ISAM2.marginalizeLeaves`` segfaults from Python: this bounds both
        the tree and its cost."""
        t = self.last
        old, est, lp = self.isam, self.isam.calculateEstimate(), self.isam.getLinearizationPoint()
        groups = [[K.root(h, s) for s in (t - 1, t) if lp.exists(K.root(h, s))] + [K.theta(h, t)]
                  for h in np.flatnonzero(self.tracked) if lp.exists(K.theta(h, t))]
        if self.cam_keys is not None:
            groups.append(list(self.cam_keys))
        moved = {k for keys in groups for k in keys}
        for (h, s) in self._live:
            rk, qk = K.root(h, s), K.theta(h, s)
            if rk not in moved and est.exists(rk):
                self._final[rk] = est.atPose3(rk).matrix()
            if qk not in moved and est.exists(qk):
                self._final[qk] = np.asarray(est.atVector(qk))
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for keys in groups:
            info = np.asarray(old.jointMarginalInformation(keys).fullMatrix())
            point, dims, delta = gtsam.Values(), [], []
            for k in keys:
                if gtsam.Symbol(k).chr() in (ord("x"), ord("c")):
                    p = lp.atPose3(k)
                    point.insert(k, p)
                    delta.append(p.localCoordinates(est.atPose3(k)))
                else:
                    v = np.asarray(lp.atVector(k))
                    point.insert(k, v)
                    delta.append(np.asarray(est.atVector(k)) - v)
                dims.append(len(delta[-1]))
            delta = np.concatenate(delta)
            g = info @ delta
            graph.add(gtsam.LinearContainerFactor(_hessian(keys, dims, info, g, float(delta @ g)), point))
            values.insert(point)
        self.isam = self._new_isam()
        self._update(graph, values)
        self._live = [(h, s) for (h, s) in self._live if K.root(h, s) in moved or K.theta(h, s) in moved]
        self._restart_at = t
        self.counter["restarts"] += 1

    def _camera_step(self, t: int, force: bool = False):
        """Fold the camera information accumulated since the last step into iSAM2's camera
        variables (one HessianFactor on the C camera keys, linearised at the cameras the frames
        used) and take their new estimate as the constants of the following frames."""
        self._cam_step_at = t
        if self._cam_info is None and not force:
            return
        graph = gtsam.NonlinearFactorGraph()
        if self._cam_info is not None:
            S, s, f = self._cam_info
            point = gtsam.Values()
            for i, k in enumerate(self.cam_keys):
                point.insert(k, gtsam.Pose3(self._cam_sets[-1][i]))
            graph.add(gtsam.LinearContainerFactor(_hessian(self.cam_keys, [6] * self.C, S, s, f), point))
        self._cam_info = None
        self._update(graph, gtsam.Values())
        cams = np.stack([self.isam.calculateEstimatePose3(k).matrix() for k in self.cam_keys])
        self._cam_sets.append(np.ascontiguousarray(cams))
        self.counter["camera_steps"] += 1

    # ------------------------------------------------------------------ people entering and leaving
    def _lose(self, h: int, t: int):
        """Person h undetected for more than ``lost_frames``: no variables from frame t on; its
        coasted frames since the last detection are marked absent."""
        self.tracked[h] = False
        for s in range(int(self.last_seen[h]) + 1, min(t, self.first + len(self._hist_present))):
            self._hist_present[s - self.first][h] = False
        self.counter["lost"] += 1
        log.info("online: person %d lost at frame %d (undetected since frame %d)", h, t, self.last_seen[h])

    def _enter_people(self, t: int):
        """Initialise every untracked person with ``entry_frames`` good frames in the recent window."""
        E = self.cfg.entry_frames
        for h in np.flatnonzero(~self.tracked):
            if not self._good[t - self.first][h] or t < self._retry[h]:
                continue
            lo = max(self.first, t - 3 * E + 1, int(self.seg_end[h]) + 2)
            good = [s for s in range(lo, t + 1) if self._good[s - self.first][h]]
            if len(good) >= E:
                self._enter(h, range(good[0], t + 1))

    def _enter(self, h: int, frames: range):
        """Person h's entry over ``frames`` (cameras constants): a new person is solved like the
        warm-up (triangulation, skeleton fit, batch LM with its shape β as a variable); a
        returning one keeps its β (skeleton fit with β fixed, then LM over the online graph's
        factors). The frames are then inserted into iSAM2 at the solution."""
        cams = self._cam_sets[-1]
        frames = list(frames)
        n0 = frames[0] - self.first
        sl = slice(n0, n0 + len(frames))
        uv = np.stack([u[:, h] for u in self._uv[sl]], axis=1)[:, :, None]
        conf = np.stack([c[:, h] for c in self._conf[sl]], axis=1)[:, :, None]
        try:
            if self.shape_known[h]:
                roots, thetas, prior = self._refit_known_shape(h, frames, uv, conf, cams)
            else:
                sol = self._batch_window(uv, conf, [self.people[h]], cams)
                self._set_shape(h, sol["betas"][0])
                roots, thetas, prior = sol["roots"][0], sol["thetas"][0], sol["prior"][0]
        except _SOLVE_ERRORS as exc:
            self._retry[h] = frames[-1] + self.cfg.entry_frames
            log.warning("online: person %d could not be initialised over frames %d–%d (%s); retrying later",
                        h, frames[0], frames[-1], exc)
            return
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        self._insert_segment(h, frames, roots, thetas, prior, graph, values)
        self._update(graph, values)
        self._set_history(h, frames, roots, thetas)
        self.tracked[h] = True
        self.last_seen[h] = max(s for s in frames if self._seen(h, s))
        self.counter["entries"] += 1
        log.info("online: person %d entered at frame %d (initialised over frames %d–%d)", h, frames[-1],
                 frames[0], frames[-1])

    def _refit_known_shape(self, h, frames, uv, conf, cams):
        """Returning person h: skeleton fit with its β fixed, then LM over the online graph's
        factors of ``frames``; (roots (L,4,4), reduced θ (L,A), root prior centres (L,4,4))."""
        from trophies_graph.graph.init import initialize_people
        from trophies_graph.session import Session
        from trophies_graph.solvers.lm import levenberg_marquardt

        sub = Session(self.cameras, (self.people[h],), self.layout, uv, conf)
        init = initialize_people(sub, self.model, cams, [c.intrinsics for c in self.cameras],
                                 fit_options={"betas": self.betas[h], "fit_betas": False})[0]
        roots0, th0 = np.asarray(init.w_T_root), np.asarray(init.theta)[:, self.active]
        g, v, order = gtsam.NonlinearFactorGraph(), gtsam.Values(), gtsam.Ordering()
        for n, t in enumerate(frames):
            z, w = self._meas(t, h)
            for f in self._nonlinear(h, t, roots0[n], cams, z, w, has=lambda s: s >= frames[0]):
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
    def _append_history(self):
        self._hist_root.append(np.full((self.H, 4, 4), np.nan))
        self._hist_theta.append(np.full((self.H, self.n_theta), np.nan))
        self._hist_joints.append(np.full((self.H, self.J, 3), np.nan))
        self._hist_present.append(np.zeros(self.H, bool))

    def _set_history(self, h, frames, roots, thetas_reduced):
        frames = list(frames)
        full = np.zeros((len(frames), self.n_theta))
        full[:, self.active] = thetas_reduced
        roots = np.ascontiguousarray(roots, dtype=np.float64)
        joints = self.joint_kernels[h].forward_kinematics(roots, full).joints
        for n, t in enumerate(frames):
            row = t - self.first
            self._hist_root[row][h] = roots[n]
            self._hist_theta[row][h] = full[n]
            self._hist_joints[row][h] = joints[n]
            self._hist_present[row][h] = True

    def _frame_estimate(self, t) -> FrameEstimate:
        n = t - self.first
        return FrameEstimate(t, self._hist_root[n].copy(), self._hist_theta[n].copy(), self._hist_joints[n].copy(),
                             self._hist_present[n].copy())

    # ------------------------------------------------------------------ results
    def current_values(self) -> dict:
        """Current (smoothed) values of every frame's variables: ``w_T_root`` (T,H,4,4),
        ``theta`` (T,H,A) reduced, NaN where a person has no variable; variables left behind by a
        restart (``window``) keep their estimate at that restart."""
        T = self.frame_count() if self.warm is not None else 0
        roots = np.full((T, self.H, 4, 4), np.nan)
        thetas = np.full((T, self.H, self.A), np.nan)
        if T == 0:
            return {"w_T_root": roots, "theta": thetas}
        est = self.isam.calculateEstimate()
        for (h, t) in self._vars:
            n, rk, qk = t - self.first, K.root(h, t), K.theta(h, t)
            roots[n, h] = est.atPose3(rk).matrix() if est.exists(rk) else self._final[rk]
            thetas[n, h] = est.atVector(qk) if est.exists(qk) else self._final[qk]
        return {"w_T_root": roots, "theta": thetas}

    def _estimate(self, roots, thetas_full, present, w_T_c, times=None, info=None) -> Estimate:
        T = len(roots)
        people = []
        for h in range(self.H):
            p = present[:, h]
            r = np.where(p[:, None, None], np.nan_to_num(roots[:, h]), np.eye(4))
            th = np.where(p[:, None], np.nan_to_num(thetas_full[:, h]), 0.0)
            joints = np.zeros((T, self.J, 3))
            if self.joint_kernels[h] is not None:
                joints = self.joint_kernels[h].forward_kinematics(np.ascontiguousarray(r),
                                                                  np.ascontiguousarray(th)).joints
            people.append(PersonTrack(self.people[h], self.model.name, r, th, self.betas[h], joints, p))
        times = np.arange(self.first, self.first + T, dtype=float) if times is None else np.asarray(times, float)
        return Estimate(tuple(c.name for c in self.cameras), w_T_c, np.ones(self.C, bool), people, times,
                        info=info or {})

    def _frame_cameras(self) -> np.ndarray:
        """(T,C,4,4) the cameras each frame was linearised with (the latest for frames without people)."""
        T = self.frame_count()
        idx = np.full(T, len(self._cam_sets) - 1)
        for (h, t), (_, c) in self._vars.items():
            idx[t - self.first] = c
        return np.stack(self._cam_sets)[idx]

    def online_estimate(self, times=None) -> Estimate:
        """The per-frame estimates as returned right after each update, as one :class:`Estimate`
        (each frame with the cameras it was estimated with)."""
        hist = self.history()
        return self._estimate(hist["w_T_root"], hist["theta"], hist["present"], self._frame_cameras(), times,
                              {"kind": "online, as returned"})

    def nonlinear_graph(self, cams: np.ndarray | None = None) -> gtsam.NonlinearFactorGraph:
        """The nonlinear factors behind every person-frame with variables (rebuilt from the log),
        cameras constant: ``cams`` (C,4,4), or those each frame was linearised with."""
        graph = gtsam.NonlinearFactorGraph()
        for (h, t), (prior, c) in sorted(self._vars.items(), key=lambda kv: (kv[0][1], kv[0][0])):
            z, w = self._meas(t, h)
            for f in self._nonlinear(h, t, prior, self._cam_sets[c] if cams is None else cams, z, w):
                graph.add(f)
        return graph

    def finalize(self, batch: bool = False, max_iterations: int = 10, times=None) -> Estimate:
        """The whole-session estimate: iSAM2's smoothed values, or (``batch``) those refined by
        our LM over the same nonlinear factors (shapes frozen; cameras the latest estimate)."""
        if self.warm is None:
            raise InputError(f"finalize: the warm-up needs {self.cfg.warmup} frames, got {len(self._uv)}")
        cur = self.current_values()
        roots, red = cur["w_T_root"], cur["theta"]
        present = self.history()["present"]
        T = len(roots)
        cams = self.frozen_cameras()
        info = {"kind": "online, smoothed"}
        if batch and self._vars:
            from trophies_graph.solvers.lm import levenberg_marquardt

            values, ordering = gtsam.Values(), gtsam.Ordering()
            for (h, t) in sorted(self._vars, key=lambda k: (k[1], k[0])):
                n = t - self.first
                values.insert(K.root(h, t), gtsam.Pose3(roots[n, h]))
                values.insert(K.theta(h, t), red[n, h])
                ordering.push_back(K.root(h, t))
                ordering.push_back(K.theta(h, t))
            values, rep = levenberg_marquardt(self.nonlinear_graph(cams), values, ordering, max_iterations)
            for (h, t) in self._vars:
                roots[t - self.first, h] = values.atPose3(K.root(h, t)).matrix()
                red[t - self.first, h] = values.atVector(K.theta(h, t))
            info = {"kind": "online + batch LM", "iterations": rep.iterations}
        full = np.zeros(red.shape[:-1] + (self.n_theta,))
        full[..., self.active] = np.nan_to_num(red)
        return self._estimate(roots, full, present, np.repeat(cams[None], T, axis=0), times, info)

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, path) -> None:
        """Write the online state to ``path`` (.npz, plain arrays + JSON) atomically."""
        meta = {
            "version": CHECKPOINT_VERSION, "config": self.cfg.to_json(), "layout": self.layout,
            "people": list(self.people), "cameras": [c.name for c in self.cameras], "model": self.model.name,
            "first": self.first, "last": self.last, "warmed_up": self.warm is not None,
        }
        a = {"meta_json": np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8),
             "uv": np.stack(self._uv) if self._uv else np.zeros((0, self.C, self.H, self.Kp, 2)),
             "conf": np.stack(self._conf) if self._conf else np.zeros((0, self.C, self.H, self.Kp))}
        if self.warm is not None:
            a.update({f"warm_{k}": v for k, v in self.warm.items()})
            for k, v in self.history().items():
                a[f"history_{k}"] = v
            for k, v in self.current_values().items():
                a[f"values_{k}"] = v
        save_npz(path, a)

    @classmethod
    def resume(cls, path, cameras, model: BodyModel | None = None, check: bool = True,
               depth: Sequence = ()) -> "OnlineEstimator":
        """Rebuild the estimator of a checkpoint (``cameras``: the same CameraInfo tuple): the
        warm-up result and then every logged frame replayed through the same updates. With
        ``check``, the replayed values must equal the stored ones (else InputError)."""
        a = load_npz(path, "online checkpoint")
        try:
            meta = json.loads(a["meta_json"].tobytes().decode())
        except (KeyError, ValueError) as exc:
            raise InputError(f"{path}: online checkpoint has no readable metadata ({exc})") from None
        if meta.get("version") != CHECKPOINT_VERSION:
            raise InputError(f"{path}: online checkpoint version {meta.get('version')}, expected {CHECKPOINT_VERSION}")
        names = [c.name for c in cameras]
        if names != meta["cameras"]:
            raise InputError(f"{path}: checkpoint cameras {meta['cameras']}, given {names}")
        est = cls(cameras, meta["layout"], meta["people"], model, OnlineConfig.from_json(meta["config"]), depth)
        if est.model.name != meta["model"]:
            raise InputError(f"{path}: checkpoint body model {meta['model']!r}, given {est.model.name!r}")
        est.first = meta["first"]
        frames = list(zip(a["uv"], a["conf"]))
        W = int(a["warm_start"]) + est.cfg.warmup if meta["warmed_up"] else len(frames)
        for uv, conf in frames[:W]:
            est._uv.append(uv)
            est._conf.append(conf)
            est._good.append(_good_people(conf))
        est.last = est.first + W - 1 if W else -1
        good = [n for n, g in enumerate(est._good) if g.any()]
        est._ws = good[0] if good else None
        if meta["warmed_up"]:
            est.warm = {k[5:]: a[k] for k in a if k.startswith("warm_")}
            est.warm["part"] = est.warm["part"].astype(bool)
            est._start()
            est._enter_people(est.last)
            for n, (uv, conf) in enumerate(frames[W:]):
                est._ingest(est.first + W + n, uv, conf)
            if check:
                cur, h = est.current_values(), est.history()
                err = max(_max_diff(cur["w_T_root"], a["values_w_T_root"]), _max_diff(cur["theta"], a["values_theta"]),
                          _max_diff(h["joints"], a["history_joints"]),
                          0.0 if np.array_equal(h["present"], a["history_present"]) else np.inf)
                if err > 1e-9:
                    raise InputError(f"{path}: replaying the checkpoint gives values {err:.3g} away from the "
                                     "stored ones (different library versions?)")
            est._latest = est._frame_estimate(est.last)
        if est.last != meta["last"]:
            raise InputError(f"{path}: checkpoint holds frames up to {est.last}, its metadata says {meta['last']}")
        return est


def _warmup_depth(depth, cameras) -> tuple:
    """The depth sources the warm-up of an up-to-scale estimator uses: the first view of each,
    placed at the window's first frame (a static camera's depth holds for every frame)."""
    names = {c.name: c for c in cameras}
    out = []
    for n, d in enumerate(depth):
        cam = names.get(getattr(d, "camera", None))
        if cam is None:
            raise InputError(f"online depth[{n}]: camera {getattr(d, 'camera', None)!r} is not one of {list(names)}")
        if not cam.static:
            raise InputError(f"online depth[{n}]: camera {cam.name!r} moves; the warm-up uses static cameras' depth")
        out.append(dataclasses.replace(d, frames=np.zeros(1, np.int64), values=d.values[:1], conf=d.conf[:1]))
    return tuple(out)


def _good_people(conf) -> np.ndarray:
    """(H,) bool from conf (C,H,K): ≥ 2 views with ≥ ``MIN_VIEW_KEYPOINTS`` detected keypoints."""
    return ((np.asarray(conf) > 0).sum(-1) >= MIN_VIEW_KEYPOINTS).sum(0) >= 2


def _max_diff(a, b) -> float:
    """Largest |a − b| over the finite entries; inf if shapes or NaN positions differ."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or not np.array_equal(np.isnan(a), np.isnan(b)):
        return np.inf
    m = ~np.isnan(a)
    return float(np.abs(a[m] - b[m]).max(initial=0.0))


def run_session(session, model: BodyModel | None = None, config: OnlineConfig | None = None,
                frames=None) -> tuple[OnlineEstimator, list[FrameEstimate | None]]:
    """Stream ``session`` through a new :class:`OnlineEstimator`; (estimator, per-frame results)."""
    est = OnlineEstimator.from_session(session, model, config)
    return est, list(est.stream(session, frames))

"""Online estimation with iSAM2: one update per frame, static camera rigs.

Frames: world (z up, metres), poses ``w_T_root`` / ``w_T_c``; θ in rad (axis-angle per joint,
parent frame); pixels for keypoints. Shapes: C cameras, H people, K keypoints, J joints.

Life of a stream (:class:`OnlineEstimator`):

1. **Warm-up** (the first ``config.warmup`` frames): buffered; when full they are solved in batch
   exactly as :func:`trophies_graph.solvers.batch.solve` would solve a session of those frames
   (rig cameras + triangulation / skeleton fit, :func:`build_problem` with cameras and shapes as
   variables, our linear-cost LM). ``add_frame`` returns ``None`` for frames 0…W−2 and, at frame
   W−1, the estimate of frame W−1; the warm-up frames' per-frame estimates are the batch ones.
2. **Freezing policy**: the warm-up's cameras and shapes β are then *frozen*: they enter the
   iSAM2 graph as constants of each frame's keypoint factor (a per-frame projector with fixed
   cameras and fixed β), so no global variable joins the cliques and the update cost stays flat.
   ``config.cameras="variable"`` keeps the cameras as iSAM2 variables instead (β stays frozen),
   with the rig prior; it is measured by ``bench online`` as ``update_ms_p95_cams_variable``.
   The warm-up frames' factors are re-made with the frozen globals and inserted with the batch
   values in one iSAM2 update.
3. **Per frame t** (one :meth:`OnlineEstimator.add_frame`): θ and root are predicted at constant
   velocity from the returned estimates of t−1 and t−2; the frame gets the batch graph's factors:
   root prior (σ 0.5 m / 0.5 rad, centred on the prediction), θ prior, hinge limits, one
   keypoint block over all cameras (skipped when nobody is detected), second differences of
   root and θ over (t−2, t−1, t). If the prediction's median reprojection error exceeds
   ``reinit_px`` (re-acquisition after a gap) the frame is first re-fitted to its detections.
   Then ``prefit_iterations`` Gauss–Newton steps on the new frame alone (t−1, t−2 held); the
   Python factors are linearised there and handed to iSAM2 as native ``LinearContainerFactor``
   (iSAM2 would otherwise call each ``CustomFactor`` with all its Values, which the binding
   copies: cost ∝ T); one ``ISAM2.update`` without relinearisation; the newest root, θ and world
   joints are returned (:class:`FrameEstimate`).
4. **Accuracy policy**: every online frame is linearised once, at its pre-fitted point, and
   never again (relinearising old frames re-eliminates the chain up to the newest frame: measured
   5–40 ms per update). The returned estimates are therefore a filter with a one-step lag of
   smoothing; ``finalize()`` gives iSAM2's smoothed values and ``finalize(batch=True)`` a batch
   LM pass over the same (nonlinear) factors from them, with cameras and shapes still frozen.

Where the time goes (static4, 1 person, T=1000, median ms per frame): prediction + factors 0.6,
pre-fit 0.9, linearisation + iSAM2 update 2.0, newest estimate + joints 0.25.

Faults (no exception escapes ``add_frame`` for these; measurement arrays of the wrong shape are
an :class:`InputError`):

- a frame index ≤ the last one (out of order, repeated): rejected, logged as a warning; the
  returned estimate is the latest frame's, with ``accepted=False``;
- a jump forward (frames skipped): the missing frames are inserted with no detections;
- a frame, camera or keypoint with no detection (NaN uv, or conf ≤ 0 / NaN): zero rows of the
  keypoint block; a frame with nobody has no block at all and is carried by priors and
  smoothness; one view only is just a block with one camera's rows.

Memory: the iSAM2 tree, the Python factor list kept for ``finalize(batch=True)`` and the replay
log grow with T (≈ 3 kB of measurements per frame for
4 cameras, 1 person). ``config.lag`` (frames) uses gtsam's ``IncrementalFixedLagSmoother``
instead: variables older than the lag are marginalised, so the tree is bounded (measured: flat
but ≈ 31 ms per update, the smoother's marginalisation dominates); the per-frame history
(returned estimates) and the replay log are still kept (small, plain numpy).

Checkpoints (:meth:`save_checkpoint` / :meth:`resume`) are plain numpy + JSON, written
atomically: the warm-up result (frozen cameras and shapes, the batch values of the warm-up
frames), every frame's measurements since, the per-frame history and the current values of all
variables. iSAM2's state depends on the whole sequence of updates (relinearisation points,
ordering), so resuming *replays* that sequence: the same factors and the same updates in the
same order, which reproduces the uninterrupted run bit for bit (checked against the stored
values on load). Cost of a resume: one update per frame seen (≈ 3–4 ms each).

Not yet: moving cameras (InputError), people who enter after the warm-up (every person of the
session must be seen in the warm-up window: its initialisation needs them), relinearising the
frozen globals during the stream.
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
from factors.smoothness import pose_second_difference, vector_second_difference
from trophies_graph.body.kinematics import active_theta, prepare_body
from trophies_graph.body.model import BodyModel
from trophies_graph.body.projection import project_prepared
from trophies_graph.camera import intrinsics_array
from trophies_graph.errors import InputError
from trophies_graph.estimate import Estimate, PersonTrack
from trophies_graph.graph import keys as K
from trophies_graph.graph.builder import N_THETA, ProblemConfig, build_problem, reduced_hinge_spec
from trophies_graph.solvers.batch import initial_cameras
from trophies_graph.storage import load_npz, save_npz

log = logging.getLogger(__name__)

CHECKPOINT_VERSION = 1


@dataclass
class OnlineConfig:
    """Online estimator settings (defaults are the measured choice; see the module docstring).

    - ``problem``: the factor settings (σ, loss, priors) shared with the batch graph;
    - ``warmup`` frames solved in batch (``warmup_iterations`` LM iterations at most);
    - ``cameras`` after warm-up: "frozen" (constants) or "variable" (iSAM2 variables, rig prior);
    - ``prefit_iterations``: Gauss–Newton steps on the new frame alone before the update (1;
      without it the robust loss is linearised at the constant-velocity prediction, where a
      typical 4–9 px error already down-weights good detections, and on static4 T=1000 the track
      drifted to 150–200 mm; 2 steps cost ≈ 0.5 ms more for no gain);
    - ``prefit_loss``: the keypoint loss of the pre-fit ("huber"; None: the graph's own);
    - ``reinit_px``: when the prediction's median reprojection error exceeds it (pixels; normal
      frames measured ≤ 9 px) and ≥ 2 views see ≥ 6 keypoints, the frame is first re-fitted to
      its own detections (Huber loss, ``reinit_iterations`` LM steps; 0 disables): after a gap
      the coasting prediction is so far off that the robust loss would reject every detection;
    - ``linear_frames``: hand iSAM2 each online frame's Python factors already linearised
      (native ``LinearContainerFactor``; flat cost in T);
    - ``relinearize`` (off): let iSAM2 relinearise, with ``relinearize_threshold`` (tangent
      units), ``relinearize_skip`` and ``extra_updates`` empty updates per frame; measured on
      static4 T=200: threshold 0.1 costs 5.4 ms median / 16 ms p95 per frame, 0.01 costs 30 ms,
      because relinearising an old frame re-eliminates every clique up to the newest;
      implies nonlinear online factors;
    - ``recover_frames``: after a re-fit, this many updates are followed by one with
      ``force_relinearize`` (off by default: measured worse, and spikes of 0.5–2.7 s);
    - ``wildfire_threshold``: iSAM2's back-substitution threshold (0.01: halves the newest
      estimate's cost against gtsam's 0.001); ``cache_linearized``: iSAM2's cache (keep on);
    - ``lag`` (frames): gtsam's ``IncrementalFixedLagSmoother`` instead of ISAM2 (bounded tree,
      ≈ 31 ms per update), or None.
    """

    problem: ProblemConfig = field(default_factory=ProblemConfig)
    warmup: int = 30
    warmup_iterations: int = 30
    cameras: str = "frozen"
    relinearize_threshold: float = 0.1
    relinearize_skip: int = 1
    extra_updates: int = 0
    lag: int | None = None
    relinearize: bool = False
    prefit_iterations: int = 1
    reinit_px: float = 15.0
    reinit_iterations: int = 8
    recover_frames: int = 0
    wildfire_threshold: float = 0.01
    cache_linearized: bool = True
    linear_frames: bool = True
    prefit_loss: str | None = "huber"

    def __post_init__(self):
        if self.cameras not in ("frozen", "variable"):
            raise InputError(f"online config cameras: 'frozen' or 'variable', got {self.cameras!r}")
        if int(self.warmup) < 3:
            raise InputError(f"online config warmup: need at least 3 frames, got {self.warmup}")
        if self.lag is not None and int(self.lag) < 3:
            raise InputError(f"online config lag: need at least 3 frames (or None), got {self.lag}")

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
    (H,69) rad, ``joints`` (H,J,3) world metres; ``accepted`` False for a rejected frame (the
    latest accepted frame's estimate is returned); ``update_ms`` wall time of the call."""

    t: int
    w_T_root: np.ndarray
    theta: np.ndarray
    joints: np.ndarray
    accepted: bool = True
    update_ms: float = 0.0


class _FrameProjector:
    """Projects one person's keypoints of one frame into all cameras (one kernel call for one
    frame, cached on the inputs). Cameras fixed (``fixed_w_T_c`` (C,4,4)) or the variables
    ``cam_keys``; β fixed (in ``body``). Jacobian columns: root (6), reduced θ (A), cameras (6C)."""

    def __init__(self, body, intr, active, n_theta, root_key, theta_key, fixed_w_T_c=None, cam_keys=None,
                 counter=None):
        self.body, self.intr, self.active, self.n_theta = body, intr, active, n_theta
        self.rk, self.qk = root_key, theta_key
        self.fixed, self.cam_keys = fixed_w_T_c, cam_keys
        self.C = len(intr)
        self.counter = counter if counter is not None else {"kernel_calls": 0}
        self._key = None
        self._out = None

    def __call__(self, values: gtsam.Values, t: int, jacobians: bool):
        root = values.atPose3(self.rk).matrix()
        theta = values.atVector(self.qk)
        cams = self.fixed if self.cam_keys is None else np.stack([values.atPose3(k).matrix() for k in self.cam_keys])
        key = (root.tobytes(), theta.tobytes(), None if self.cam_keys is None else cams.tobytes())
        if self._key != key or (jacobians and self._out[2] is None):
            self._out = self._compute(root, theta, cams, jacobians)
            self._key = key
        uv, valid, J = self._out
        return uv, valid, (J if jacobians else None)

    def _compute(self, root, theta, cams, jacobians):
        full = np.zeros((1, self.n_theta))
        full[0, self.active] = theta
        self.counter["kernel_calls"] += 1
        p = project_prepared(self.body, root[None], full, self.intr, np.ascontiguousarray(cams), jacobians)
        C, Kp = self.C, p.uv.shape[2]
        uv, valid = p.uv[0].reshape(C * Kp, 2), p.valid[0].reshape(C * Kp)
        if not jacobians:
            return uv, valid, None
        A = len(self.active)
        ncam = 0 if self.cam_keys is None else 6 * C
        J = np.zeros((C, Kp, 2, 6 + A + ncam))
        J[..., :6] = p.d_root[0]
        J[..., 6:6 + A] = p.d_theta[0][..., self.active]
        if ncam:
            for i in range(C):
                J[i, :, :, 6 + A + 6 * i:12 + A + 6 * i] = p.d_cam[0, i]
        return uv, valid, J.reshape(C * Kp, 2, -1)


class OnlineEstimator:
    """iSAM2 estimate of H people seen by C static cameras, one frame at a time (module docstring).

    ``cameras``: the session's :class:`CameraInfo` tuple (intrinsics, static rig poses of
    ``config.problem.camera_source``); ``layout``: keypoint layout name; ``people``: person ids
    (the H axis of the measurements, as in the session); ``model``: body model (default built-in).
    """

    def __init__(self, cameras, layout: str, people: Sequence[str], model: BodyModel | None = None,
                 config: OnlineConfig | None = None):
        from trophies_graph.body.builtin import BuiltinBody

        self.cameras = tuple(cameras)
        if not all(bool(c.static) for c in self.cameras):
            raise InputError("online estimation with moving cameras is not yet supported (needs the alignment "
                             "stage, issue 6); every camera must be static")
        self.layout, self.people = layout, tuple(people)
        self.model = model or BuiltinBody()
        self.cfg = config or OnlineConfig()
        self.C, self.H = len(self.cameras), len(self.people)
        self.Kp = len(self.model.keypoints(layout).names)
        self.intr = np.ascontiguousarray(intrinsics_array([c.intrinsics for c in self.cameras]))
        self.active = active_theta(self.model, layout)
        self.A = len(self.active)
        self.n_theta = 3 * (len(self.model.joint_names) - 1)
        self.measured, self.cam_sigmas = initial_cameras(self.cameras, self.cfg.problem.camera_source)
        pc = self.cfg.problem
        self._theta_prior = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(pc.theta_sigmas)[self.active])
        self._root_prior = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([pc.root_prior_rot] * 3 + [pc.root_prior_trans] * 3))
        self._hinge = reduced_hinge_spec(self.active)
        self._smooth_theta = np.broadcast_to(pc.smooth_theta, (N_THETA,))[self.active].copy()
        self.counter = {"kernel_calls": 0, "factors_added": 0, "updates": 0}
        self.first: int | None = None
        self.last = -1
        self._buf_uv, self._buf_conf = [], []       # warm-up buffer
        self._log_uv, self._log_conf = [], []       # frames after warm-up (replay log)
        self._hist_root, self._hist_theta, self._hist_joints = [], [], []
        self.warm: dict | None = None
        self.isam = None
        self.graph_all = None
        self._latest: FrameEstimate | None = None
        self._recover = 0
        self._pending_blocks: list = []   # (index in the new graph, ReprojectionBlock) of the frame being added
        # per frame after warm-up: seconds in (predict + factors, prefit, iSAM2 update, estimate)
        self.timing: list[tuple[float, float, float, float]] = []

    @classmethod
    def from_session(cls, session, model: BodyModel | None = None, config: OnlineConfig | None = None):
        """An estimator for the cameras, layout and people of ``session``."""
        return cls(session.cameras, session.layout, session.people, model, config)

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
        empty_uv = np.full_like(uv, np.nan)
        empty_conf = np.zeros_like(conf)
        if t > self.last + 1 and self.last >= 0:
            log.warning("online: frames %d–%d missing; inserted with no detections", self.last + 1, t - 1)
        for s in range(self.last + 1 if self.last >= 0 else t, t):
            self._ingest(s, empty_uv, empty_conf)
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
        """Per-frame estimates as returned (warm-up frames: the batch ones): ``w_T_root``
        (T,H,4,4), ``theta`` (T,H,69), ``joints`` (T,H,J,3) for frames first…last seen so far
        after warm-up."""
        if not self._hist_root:
            return {"w_T_root": np.zeros((0, self.H, 4, 4)), "theta": np.zeros((0, self.H, N_THETA)),
                    "joints": np.zeros((0, self.H, len(self.model.joint_names), 3))}
        return {"w_T_root": np.stack(self._hist_root), "theta": np.stack(self._hist_theta),
                "joints": np.stack(self._hist_joints)}

    def frozen_cameras(self) -> np.ndarray:
        """(C,4,4) cameras used by new frames (current estimate when cameras are variables)."""
        if self.warm is None:
            return self.measured.copy()
        if self.cfg.cameras == "variable":
            return np.stack([self._estimate_pose(K.camera(i)).matrix() for i in range(self.C)])
        return self.warm["cams"].copy()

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
        if self.warm is None:
            self._buf_uv.append(uv)
            self._buf_conf.append(conf)
            if len(self._buf_uv) < self.cfg.warmup:
                return None
            self._warmup()
            return self._latest_from_history(t)
        self._log_uv.append(uv)
        self._log_conf.append(conf)
        return self._step(t, uv, conf)

    # ------------------------------------------------------------------ warm-up (batch)
    def _warmup(self):
        from trophies_graph.session import Session
        from trophies_graph.solvers.batch import SolverConfig, initialize, optimize

        uv = np.stack(self._buf_uv, axis=1)      # (C, W, H, K, 2)
        conf = np.stack(self._buf_conf, axis=1)
        session = Session(self.cameras, self.people, self.layout, uv, conf)
        pc = dataclasses.replace(self.cfg.problem, cameras="variable", per_frame=False, temporal=True)
        w_T_c0, measured, sig, people_init = initialize(session, self.model, pc.camera_source)
        prob = build_problem(session, self.model, w_T_c0, people_init, pc, sig, camera_prior=measured)
        values, *_ = optimize(prob, SolverConfig(problem=pc, max_iterations=self.cfg.warmup_iterations,
                                                 progress=False))
        W = uv.shape[1]
        self.warm = {
            "uv": uv, "conf": conf,
            "cams": np.stack([values.atPose3(K.camera(i)).matrix() for i in range(self.C)]),
            "betas": np.stack([values.atVector(K.shape(h)) for h in range(self.H)]),
            "roots": np.stack([[values.atPose3(K.root(h, n)).matrix() for n in range(W)] for h in range(self.H)]),
            "thetas": np.stack([[values.atVector(K.theta(h, n)) for n in range(W)] for h in range(self.H)]),
            "prior": np.stack([np.asarray(people_init[h]["w_T_root"][:W], dtype=np.float64) for h in range(self.H)]),
        }
        self._buf_uv, self._buf_conf = [], []
        self._start()

    def _start(self):
        """Make iSAM2 from the warm-up result (deterministic in ``self.warm``)."""
        w = self.warm
        cfg = self.cfg
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(cfg.relinearize_threshold)
        params.relinearizeSkip = int(cfg.relinearize_skip)
        params.enablePartialRelinearizationCheck = True
        params.enableRelinearization = bool(cfg.relinearize)
        params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(float(cfg.wildfire_threshold)))
        params.cacheLinearizedFactors = bool(cfg.cache_linearized)
        if cfg.lag is not None:
            params.findUnusedFactorSlots = True
            self.isam = gtsam.IncrementalFixedLagSmoother(float(cfg.lag), params)
            self.graph_all = None
        else:
            self.isam = gtsam.ISAM2(params)
            self.graph_all = gtsam.NonlinearFactorGraph()
        self.bodies = [prepare_body(self.model, self.layout, w["betas"][h]) for h in range(self.H)]
        self.joint_kernels = [prepare_body(self.model, "joints", w["betas"][h]) for h in range(self.H)]
        self.cam_keys = [K.camera(i) for i in range(self.C)] if cfg.cameras == "variable" else None
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        if self.cam_keys is not None:
            s_rot, s_tr = self.cam_sigmas
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([s_rot] * 3 + [s_tr] * 3))
            for i, k in enumerate(self.cam_keys):
                values.insert(k, gtsam.Pose3(w["cams"][i]))
                graph.add(gtsam.PriorFactorPose3(k, gtsam.Pose3(self.measured[i]), noise))
                stamps[k] = 1e12  # never marginalised
        W = w["uv"].shape[1]
        for n in range(W):
            t = self.first + n
            for h in range(self.H):
                self._frame_factors(graph, h, t, w["prior"][h, n], w["uv"][:, n, h], w["conf"][:, n, h])
                values.insert(K.root(h, t), gtsam.Pose3(w["roots"][h, n]))
                values.insert(K.theta(h, t), np.asarray(w["thetas"][h, n]))
                stamps[K.root(h, t)] = stamps[K.theta(h, t)] = float(t)
        self._update(graph, values, stamps)
        self._pending_blocks = []
        self._hist_root, self._hist_theta, self._hist_joints = [], [], []
        for n in range(W):
            self._record(self.first + n, w["roots"][:, n], w["thetas"][:, n])

    # ------------------------------------------------------------------ per frame
    def _frame_factors(self, graph, h: int, t: int, prior_root: np.ndarray, z, wts):
        """Add person h's factors of frame t to ``graph`` (the batch graph's groups, globals frozen)."""
        xk, qk = K.root(h, t), K.theta(h, t)
        pc = self.cfg.problem
        n0 = graph.size()
        graph.add(gtsam.PriorFactorPose3(xk, gtsam.Pose3(prior_root), self._root_prior))
        graph.add(gtsam.PriorFactorVector(qk, np.zeros(self.A), self._theta_prior))
        h_index, h_sign, h_bound = self._hinge
        if pc.joint_limits and len(h_index):
            graph.add(hinge(qk, self.A, h_index, h_sign, h_bound, 0.02))
        if pc.temporal and t - 2 >= self.first:
            graph.add(pose_second_difference(K.root(h, t - 2), K.root(h, t - 1), xk,
                                             pc.smooth_root_rot, pc.smooth_root_trans))
            graph.add(vector_second_difference(K.theta(h, t - 2), K.theta(h, t - 1), qk, self._smooth_theta, self.A))
        if np.isfinite(z).any():
            proj = _FrameProjector(self.bodies[h], self.intr, self.active, self.n_theta, xk, qk,
                                   fixed_w_T_c=None if self.cam_keys else np.ascontiguousarray(self.warm["cams"]),
                                   cam_keys=self.cam_keys, counter=self.counter)
            keys, dims = [xk, qk], [6, self.A]
            if self.cam_keys:
                keys += self.cam_keys
                dims += [6] * self.C
            block = ReprojectionBlock(keys, dims, proj, t, z, wts, pc.sigma_px, pc.loss, pc.loss_c,
                                      name=f"keypoints person {h} frame {t}")
            self._pending_blocks.append((graph.size(), block))
            graph.add(block.factor())
            self.counter["factors_added"] += graph.size() - n0
            return proj
        self.counter["factors_added"] += graph.size() - n0
        return None

    def _estimate_pose(self, key) -> gtsam.Pose3:
        return self.isam.calculateEstimatePose3(key)

    def _estimate_vector(self, key) -> np.ndarray:
        return np.asarray(self.isam.calculateEstimateVector(key))

    def _predict(self, h: int, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Constant-velocity prediction of frame t (root (4,4), reduced θ (A,)) from the estimates
        of t−1 and t−2 as returned (filtered; deterministic and free of iSAM2 queries)."""
        p1, q1 = self._hist_root[-1][h], self._hist_theta[-1][h][self.active]
        if t - 2 < self.first:
            return p1.copy(), q1.copy()
        p2, q2 = self._hist_root[-2][h], self._hist_theta[-2][h][self.active]
        R1, R2 = p1[:3, :3], p2[:3, :3]
        T = np.eye(4)
        # project onto SO(3): the error of R1·R2ᵀ·R1 would otherwise grow geometrically frame to frame
        T[:3, :3] = gtsam.Rot3.ClosestTo(R1 @ R2.T @ R1).matrix()
        T[:3, 3] = 2.0 * p1[:3, 3] - p2[:3, 3]
        return T, 2.0 * q1 - q2

    def _maybe_reinit(self, proj, h, t, root, theta, z, w):
        """Re-fit frame t of person h to its own detections when the prediction is far off
        (see ``OnlineConfig.reinit_px``); returns (root (4,4), reduced θ (A,))."""
        vals = gtsam.Values()
        vals.insert(K.root(h, t), gtsam.Pose3(root))
        vals.insert(K.theta(h, t), theta)
        cams = None
        if self.cam_keys:
            for k in self.cam_keys:
                vals.insert(k, self._estimate_pose(k))
        uvp, valid, _ = proj(vals, t, True)  # with Jacobians: the cache then serves the linearisation
        zz, ww = z.reshape(-1, 2), w.reshape(-1)
        seen = np.isfinite(zz).all(-1) & (ww > 0) & np.asarray(valid, bool)
        views = (seen.reshape(self.C, self.Kp).sum(1) >= 6).sum()
        if views < 2 or np.median(np.linalg.norm(uvp[seen] - zz[seen], axis=1)) <= self.cfg.reinit_px:
            return root, theta
        from trophies_graph.solvers.lm import levenberg_marquardt

        pc = self.cfg.problem
        xk, qk = K.root(h, t), K.theta(h, t)
        cams = self.frozen_cameras() if self.cam_keys else np.ascontiguousarray(self.warm["cams"])
        fit_proj = _FrameProjector(self.bodies[h], self.intr, self.active, self.n_theta, xk, qk,
                                   fixed_w_T_c=np.ascontiguousarray(cams), counter=self.counter)
        g = gtsam.NonlinearFactorGraph()
        g.add(ReprojectionBlock([xk, qk], [6, self.A], fit_proj, t, z, w, pc.sigma_px, "huber", pc.loss_c).factor())
        g.add(gtsam.PriorFactorPose3(xk, gtsam.Pose3(root), self._root_prior))
        g.add(gtsam.PriorFactorVector(qk, np.zeros(self.A), self._theta_prior))
        h_index, h_sign, h_bound = self._hinge
        if pc.joint_limits and len(h_index):
            g.add(hinge(qk, self.A, h_index, h_sign, h_bound, 0.02))
        v0 = gtsam.Values()
        v0.insert(xk, gtsam.Pose3(root))
        v0.insert(qk, theta)
        order = gtsam.Ordering()
        order.push_back(xk)
        order.push_back(qk)
        fit, _ = levenberg_marquardt(g, v0, order, self.cfg.reinit_iterations, 1e-4)
        self.counter["reinit"] = self.counter.get("reinit", 0) + 1
        self._recover = self.cfg.recover_frames
        log.info("online: frame %d person %d re-fitted to its detections (prediction off)", t, h)
        return fit.atPose3(xk).matrix(), np.asarray(fit.atVector(qk))

    def _prefit(self, graph, values, t: int):
        """Gauss–Newton on frame t's variables alone (frames t−1, t−2 held at their returned
        estimates): a better linearisation point for iSAM2. Updates ``values`` in place."""
        if self.cfg.prefit_iterations <= 0:
            return
        work = gtsam.Values(values)
        fixed = []
        for s in (t - 1, t - 2):
            if s < self.first:
                continue
            row = s - self.first
            for h in range(self.H):
                work.insert(K.root(h, s), gtsam.Pose3(self._hist_root[row][h]))
                work.insert(K.theta(h, s), self._hist_theta[row][h][self.active])
                fixed += [(K.root(h, s), 6), (K.theta(h, s), self.A)]
        if self.cam_keys:
            for i, k in enumerate(self.cam_keys):
                work.insert(k, self._estimate_pose(k))
                fixed.append((k, 6))
        order = gtsam.Ordering()
        for h in range(self.H):
            order.push_back(K.root(h, t))
            order.push_back(K.theta(h, t))
        for k, _ in fixed:
            order.push_back(k)
        n = 6 + self.A
        if self.cfg.prefit_loss:
            # the keypoint blocks with a loss that does not vanish far out: at the prediction a
            # limb may be 3σ off, where Geman–McClure would already ignore its keypoints
            pre = gtsam.NonlinearFactorGraph()
            swap = {i: b for i, b in self._pending_blocks}
            for i in range(graph.size()):
                b = swap.get(i)
                if b is None:
                    pre.add(graph.at(i))
                else:
                    blk = ReprojectionBlock(b.keys, b.dims, b.projector, t, np.zeros((len(b.z), 2)), np.ones(len(b.z)),
                                            self.cfg.problem.sigma_px, self.cfg.prefit_loss, b.loss_c, name=b.name)
                    blk.z, blk.sw = b.z, b.sw
                    pre.add(blk.factor())
            graph = pre
        for _ in range(self.cfg.prefit_iterations):
            # Gauss–Newton on the new keys with the others held: the diagonal blocks of the
            # information matrix (Λ_h δ_h = η_h, dense, 6 + A unknowns per person; people share
            # no factor). One small solve per person: a large LAPACK call would wake OpenBLAS's
            # threads, whose spinning on a 2-core machine measured 120 ms per frame for 2 people.
            Lam, eta = graph.linearize(work).hessian(order)
            eta = np.asarray(eta).reshape(-1)
            for h in range(self.H):
                sl = slice(h * n, (h + 1) * n)
                delta = np.linalg.solve(Lam[sl, sl], eta[sl])
                xk, qk = K.root(h, t), K.theta(h, t)
                work.update(xk, work.atPose3(xk).retract(delta[:6]))
                work.update(qk, work.atVector(qk) + delta[6:])
        for h in range(self.H):
            values.update(K.root(h, t), work.atPose3(K.root(h, t)))
            values.update(K.theta(h, t), work.atVector(K.theta(h, t)))

    def _step(self, t: int, uv, conf) -> FrameEstimate:
        c0 = time.perf_counter()
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        self._pending_blocks = []
        for h in range(self.H):
            root, theta = self._predict(h, t)
            proj = self._frame_factors(graph, h, t, root, uv[:, h], conf[:, h])
            if proj is not None and self.cfg.reinit_px > 0:
                root, theta = self._maybe_reinit(proj, h, t, root, theta, uv[:, h], conf[:, h])
            values.insert(K.root(h, t), gtsam.Pose3(root))
            values.insert(K.theta(h, t), theta)
            stamps[K.root(h, t)] = stamps[K.theta(h, t)] = float(t)
        c1 = time.perf_counter()
        self._prefit(graph, values, t)
        c2 = time.perf_counter()
        self._update(graph, values, stamps, self._linearized(graph, values, t))
        c3 = time.perf_counter()
        roots = np.stack([self._estimate_pose(K.root(h, t)).matrix() for h in range(self.H)])
        thetas = np.stack([self._estimate_vector(K.theta(h, t)) for h in range(self.H)])
        out = self._record(t, roots, thetas)
        self.timing.append((c1 - c0, c2 - c1, c3 - c2, time.perf_counter() - c3))
        return out

    def _linearized(self, graph, values, t: int):
        """``graph`` with every Python factor replaced by its linearisation (a native
        ``LinearContainerFactor``) at the new frame's values and the returned estimates of
        t−1, t−2: iSAM2 would call a ``CustomFactor`` with its *whole* Values, which the Python
        binding copies (cost ∝ T; measured 1.9 → 4.5 ms per update from frame 150 to 1000).
        None when frames stay nonlinear (``linear_frames`` off, or relinearisation on)."""
        if not self.cfg.linear_frames or self.cfg.relinearize:
            return None
        lin = gtsam.Values(values)
        for s in (t - 1, t - 2):
            if s >= self.first:
                row = s - self.first
                for h in range(self.H):
                    lin.insert(K.root(h, s), gtsam.Pose3(self._hist_root[row][h]))
                    lin.insert(K.theta(h, s), self._hist_theta[row][h][self.active])
        if self.cam_keys:
            for k in self.cam_keys:
                lin.insert(k, self._estimate_pose(k))
        out = gtsam.NonlinearFactorGraph()
        for i in range(graph.size()):
            f = graph.at(i)
            if isinstance(f, gtsam.CustomFactor):
                point = gtsam.Values()
                for k in f.keys():
                    point.insert(k, lin.atPose3(k) if gtsam.Symbol(k).chr() in (ord("x"), ord("c"))
                                 else lin.atVector(k))
                out.add(gtsam.LinearContainerFactor(f.linearize(point), point))
            else:
                out.add(f)
        return out

    def _update(self, graph, values, stamps, linear=None):
        if self.graph_all is not None:
            self.graph_all.push_back(graph)
        graph = graph if linear is None else linear
        if self.cfg.lag is not None:
            self.isam.update(graph, values, stamps)
            for _ in range(self.cfg.extra_updates):
                self.isam.update()
        else:
            res = self.isam.update(graph, values)
            n = res.getVariablesReeliminated()
            for _ in range(self.cfg.extra_updates):
                n += self.isam.update().getVariablesReeliminated()
            if self._recover > 0:
                self._recover -= 1
                p = gtsam.ISAM2UpdateParams()
                p.force_relinearize = True
                n += self.isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), p).getVariablesReeliminated()
            self.counter["reeliminated_last"] = n
        self.counter["updates"] += 1

    def _record(self, t, roots, thetas_reduced) -> FrameEstimate:
        full = np.zeros((self.H, self.n_theta))
        full[:, self.active] = thetas_reduced
        joints = np.stack([self.joint_kernels[h].forward_kinematics(roots[h:h + 1], full[h:h + 1]).joints[0]
                           for h in range(self.H)])
        self._hist_root.append(np.asarray(roots))
        self._hist_theta.append(full)
        self._hist_joints.append(joints)
        return FrameEstimate(t, np.asarray(roots), full, joints)

    def _latest_from_history(self, t):
        return FrameEstimate(t, self._hist_root[-1], self._hist_theta[-1], self._hist_joints[-1])

    # ------------------------------------------------------------------ results
    def current_values(self) -> dict:
        """Current (smoothed) values of every frame's variables: ``w_T_root`` (T,H,4,4),
        ``theta`` (T,H,A) reduced; frames the fixed-lag smoother has marginalised keep their
        last returned estimate."""
        T = self.frame_count() if self.warm is not None else 0
        roots = np.zeros((T, self.H, 4, 4))
        thetas = np.zeros((T, self.H, self.A))
        if T == 0:
            return {"w_T_root": roots, "theta": thetas}
        est = self.isam.calculateEstimate()
        hist = self.history()
        for n in range(T):
            t = self.first + n
            for h in range(self.H):
                if est.exists(K.root(h, t)):
                    roots[n, h] = est.atPose3(K.root(h, t)).matrix()
                    thetas[n, h] = est.atVector(K.theta(h, t))
                else:
                    roots[n, h] = hist["w_T_root"][n, h]
                    thetas[n, h] = hist["theta"][n, h][self.active]
        return {"w_T_root": roots, "theta": thetas}

    def _estimate(self, roots, thetas_full, times=None, info=None) -> Estimate:
        T = len(roots)
        cams = self.frozen_cameras()
        betas = self.warm["betas"] if self.warm is not None else np.zeros((self.H, self.model.n_betas))
        people = []
        for h in range(self.H):
            joints = self.joint_kernels[h].forward_kinematics(np.ascontiguousarray(roots[:, h]),
                                                              np.ascontiguousarray(thetas_full[:, h])).joints
            people.append(PersonTrack(self.people[h], self.model.name, roots[:, h], thetas_full[:, h], betas[h],
                                      joints, np.ones(T, bool)))
        times = np.arange(self.first, self.first + T, dtype=float) if times is None else np.asarray(times, float)
        return Estimate(tuple(c.name for c in self.cameras), np.repeat(cams[None], T, axis=0),
                        np.ones(self.C, bool), people, times, info=info or {})

    def online_estimate(self, times=None) -> Estimate:
        """The per-frame estimates as returned right after each update, as one :class:`Estimate`."""
        hist = self.history()
        return self._estimate(hist["w_T_root"], hist["theta"], times, {"kind": "online, as returned"})

    def finalize(self, batch: bool = False, max_iterations: int = 10, times=None) -> Estimate:
        """The whole-session estimate: iSAM2's smoothed values, or (``batch``) those refined by
        our LM over the same graph (cameras and shapes as frozen online; needs ``lag=None``)."""
        if self.warm is None:
            raise InputError(f"finalize: the warm-up needs {self.cfg.warmup} frames, got {len(self._buf_uv)}")
        cur = self.current_values()
        roots, red = cur["w_T_root"], cur["theta"]
        info = {"kind": "online, smoothed"}
        if batch:
            if self.graph_all is None:
                raise InputError("finalize(batch=True) needs the whole graph; not kept with a fixed lag")
            from trophies_graph.solvers.lm import levenberg_marquardt

            values = self.isam.calculateEstimate()
            ordering = gtsam.Ordering()
            for n in range(len(roots)):
                for h in range(self.H):
                    ordering.push_back(K.root(h, self.first + n))
                    ordering.push_back(K.theta(h, self.first + n))
            if self.cam_keys:
                for k in self.cam_keys:
                    ordering.push_back(k)
            values, rep = levenberg_marquardt(self.graph_all, values, ordering, max_iterations)
            for n in range(len(roots)):
                for h in range(self.H):
                    roots[n, h] = values.atPose3(K.root(h, self.first + n)).matrix()
                    red[n, h] = values.atVector(K.theta(h, self.first + n))
            info = {"kind": "online + batch LM", "iterations": rep.iterations}
        full = np.zeros(red.shape[:-1] + (self.n_theta,))
        full[..., self.active] = red
        return self._estimate(roots, full, times, info)

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, path) -> None:
        """Write the online state to ``path`` (.npz, plain arrays + JSON) atomically."""
        meta = {
            "version": CHECKPOINT_VERSION, "config": self.cfg.to_json(), "layout": self.layout,
            "people": list(self.people), "cameras": [c.name for c in self.cameras], "model": self.model.name,
            "first": self.first, "last": self.last, "warmed_up": self.warm is not None,
        }
        a = {"meta_json": np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8),
             "measured_cameras": self.measured}
        shp_uv, shp_c = (0, self.C, self.H, self.Kp, 2), (0, self.C, self.H, self.Kp)
        a["buffer_uv"] = np.stack(self._buf_uv) if self._buf_uv else np.zeros(shp_uv)
        a["buffer_conf"] = np.stack(self._buf_conf) if self._buf_conf else np.zeros(shp_c)
        a["log_uv"] = np.stack(self._log_uv) if self._log_uv else np.zeros(shp_uv)
        a["log_conf"] = np.stack(self._log_conf) if self._log_conf else np.zeros(shp_c)
        if self.warm is not None:
            a.update({f"warm_{k}": v for k, v in self.warm.items()})
            for k, v in self.history().items():
                a[f"history_{k}"] = v
            for k, v in self.current_values().items():
                a[f"values_{k}"] = v
            a["values_cameras"] = self.frozen_cameras()
        save_npz(path, a)

    @classmethod
    def resume(cls, path, cameras, model: BodyModel | None = None, check: bool = True) -> "OnlineEstimator":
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
        est = cls(cameras, meta["layout"], meta["people"], model, OnlineConfig.from_json(meta["config"]))
        if est.model.name != meta["model"]:
            raise InputError(f"{path}: checkpoint body model {meta['model']!r}, given {est.model.name!r}")
        est.first, est.last = meta["first"], meta["last"]
        est._buf_uv, est._buf_conf = list(a["buffer_uv"]), list(a["buffer_conf"])
        if meta["warmed_up"]:
            est.warm = {k[5:]: a[k] for k in a if k.startswith("warm_")}
            est._start()
            last = est.last
            for n, (uv, conf) in enumerate(zip(a["log_uv"], a["log_conf"])):
                t = est.first + est.warm["uv"].shape[1] + n
                est.last = t
                est._log_uv.append(uv)
                est._log_conf.append(conf)
                est._step(t, uv, conf)
            est.last = last
            if check:
                cur = est.current_values()
                err = max(float(np.abs(cur["w_T_root"] - a["values_w_T_root"]).max(initial=0)),
                          float(np.abs(cur["theta"] - a["values_theta"]).max(initial=0)),
                          float(np.abs(est.history()["joints"] - a["history_joints"]).max(initial=0)))
                if err > 1e-9:
                    raise InputError(f"{path}: replaying the checkpoint gives values {err:.3g} away from the "
                                     "stored ones (different library versions?)")
            h = est.history()
            est._latest = FrameEstimate(est.last, h["w_T_root"][-1], h["theta"][-1], h["joints"][-1])
        return est


def run_session(session, model: BodyModel | None = None, config: OnlineConfig | None = None,
                frames=None) -> tuple[OnlineEstimator, list[FrameEstimate | None]]:
    """Stream ``session`` through a new :class:`OnlineEstimator`; (estimator, per-frame results)."""
    est = OnlineEstimator.from_session(session, model, config)
    return est, list(est.stream(session, frames))

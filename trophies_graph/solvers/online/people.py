"""People in the stream: the warm-up's batch solve, and who is tracked, entering or lost.

- :func:`solve_window`: a window of frames solved exactly as the batch solve would solve that
  session (:func:`trophies_graph.init.initialize`, :func:`trophies_graph.graph.builder.build_problem`,
  :func:`trophies_graph.solvers.batch.optimize`) — the warm-up (cameras variables with their
  prior, or up to scale through the alignment stage) and a new person's entry (cameras given);
- :class:`WarmUp`: the warm-up's result, plain arrays (it is part of a checkpoint);
- :class:`Roster`: per person the shape β (frozen after its warm-up or entry solve, a constant
  of its projector), the prepared body kernels, and the tracking state (tracked, last frame seen,
  last frame with variables, when a failed entry may be retried).

Shapes: C cameras, L window frames, P people in the window, A active θ entries, B shape
parameters. World z up, metres, radians.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import gtsam
import numpy as np

from trophies_graph import keys as K
from trophies_graph.body.kinematics import prepare_body
from trophies_graph.errors import InputError
from trophies_graph.graph.builder import build_problem
from trophies_graph.init import initialize
from trophies_graph.session import Session
from trophies_graph.solvers.batch import SolverConfig, optimize


@dataclass
class WarmUp:
    """The warm-up: its first log row ``start``, who took part (``part`` (H,) bool), the cameras
    (C,4,4) (None before a failed warm-up of metric cameras: the rig's are kept), per person β
    (H,B), roots (H,W,4,4), reduced θ (H,W,A) and the root priors' centres (H,W,4,4); for
    up-to-scale cameras also the camera prior of the later camera steps (``measured`` (C,4,4),
    ``cam_sigmas`` (2,)); for moving cameras the window's cameras ``cam_frames`` (W,C,4,4), each
    trajectory's scale ``slam_scale`` (C,), the head-to-camera offsets ``head_offset`` (C,4,4)
    and the camera source's Sim(3) (``src_R`` (3,3), ``src_t`` (3,), ``src_s`` (1,))."""

    start: int
    part: np.ndarray
    cams: np.ndarray | None
    betas: np.ndarray
    roots: np.ndarray
    thetas: np.ndarray
    prior: np.ndarray
    measured: np.ndarray | None = None
    cam_sigmas: np.ndarray | None = None
    cam_frames: np.ndarray | None = None
    slam_scale: np.ndarray | None = None
    head_offset: np.ndarray | None = None
    src_R: np.ndarray | None = None
    src_t: np.ndarray | None = None
    src_s: np.ndarray | None = None

    @classmethod
    def empty(cls, start: int, part, cams, H: int, W: int, B: int, A: int) -> "WarmUp":
        return cls(int(start), np.asarray(part, bool), cams, np.zeros((H, B)), np.tile(np.eye(4), (H, W, 1, 1)),
                   np.zeros((H, W, A)), np.tile(np.eye(4), (H, W, 1, 1)))

    def arrays(self) -> dict:
        return {k: (np.array(v) if not isinstance(v, np.ndarray) else v)
                for k, v in dataclasses.asdict(self).items() if v is not None}

    @classmethod
    def from_arrays(cls, a: dict) -> "WarmUp":
        kw = {f.name: a.get(f.name) for f in dataclasses.fields(cls)}
        kw["start"] = int(kw["start"])
        kw["part"] = np.asarray(kw["part"]).astype(bool)
        return cls(**kw)


def solve_window(cameras, layout, people, model, config, uv, conf, cams=None, depth=()) -> dict:
    """Batch smoothing of a window (uv (C,L,P,K,2), conf (C,L,P,K)) of the P ``people`` exactly
    as :func:`trophies_graph.solvers.batch.solve` would solve that session: cameras variables with
    their source's prior (``cams`` None; up to scale: the alignment stage, with ``depth``) or the
    constants ``cams`` (C,4,4). ``config``: the :class:`~trophies_graph.solvers.online.config.OnlineConfig`.

    Returns cams (C,4,4), betas (P,B), roots (P,L,4,4), thetas (P,L,A), prior (P,L,4,4) (the
    initialisation the root priors are centred on) and, uncalibrated, ``measured`` / ``cam_sigmas``:
    the front-end poses through the solved Sim(3) of their source with the source's σ (translation
    × its scale), the prior of the later camera steps."""
    session = Session(cameras, tuple(people), layout, uv, conf, depth=depth if cams is None else ())
    pc = dataclasses.replace(config.problem, cameras="variable" if cams is None else "frozen", per_frame=False,
                             temporal=True)
    init = initialize(session, model, pc) if cams is None else initialize(session, model, pc, cameras=cams)
    prob = build_problem(session, model, init, pc)
    values, *_ = optimize(prob, SolverConfig(problem=pc, max_iterations=config.warmup_iterations, progress=False))
    L, P, C = uv.shape[1], len(people), len(cameras)
    if cams is None and not all(c.static for c in cameras):
        return {**_people(values, init, L, P), **_moving(values, prob, init, session)}
    out = {"cams": cams if cams is not None else np.stack([values.atPose3(K.camera(i, 0)).matrix() for i in range(C)]),
           **_people(values, init, L, P)}
    if init.world is not None:
        S = values.atSimilarity3(prob.world.sim3[init.world.cameras_frame])
        recs = [c.pose(init.cameras.source) for c in cameras]
        out["measured"] = np.stack([S.transformFrom(gtsam.Pose3(r.w_T_c)).matrix() for r in recs])
        out["cam_sigmas"] = np.array([np.median([r.sigma_rot for r in recs]),
                                      S.scale() * np.median([r.sigma_trans for r in recs])])
    return out


class Roster:
    """Per-person state of the stream (H people, ``model`` with B shape parameters, ``layout``)."""

    def __init__(self, H: int, model, layout: str):
        self.model, self.layout = model, layout
        self.betas = np.zeros((H, model.n_betas))
        self.shape_known = np.zeros(H, bool)
        self.bodies: list = [None] * H           # prepared kernels of the layout (projection)
        self.joint_kernels: list = [None] * H    # prepared kernels of the joints (history, estimate)
        self.tracked = np.zeros(H, bool)
        self.last_seen = np.full(H, -(10 ** 9))
        self.seg_end = np.full(H, -(10 ** 9))   # last frame with variables of the previous segment
        self.retry = np.full(H, -(10 ** 9))     # first frame a failed entry may be retried

    def set_shape(self, h: int, betas) -> None:
        self.betas[h] = betas
        self.shape_known[h] = True
        self.bodies[h] = prepare_body(self.model, self.layout, self.betas[h])
        self.joint_kernels[h] = prepare_body(self.model, "joints", self.betas[h])


def _people(values, init, L: int, P: int) -> dict:
    return {"betas": np.stack([values.atVector(K.shape(n)) for n in range(P)]),
            "roots": np.stack([[values.atPose3(K.root(n, s)).matrix() for s in range(L)] for n in range(P)]),
            "thetas": np.stack([[values.atVector(K.theta(n, s)) for s in range(L)] for n in range(P)]),
            "prior": np.stack([np.asarray(init.people[n].w_T_root[:L], dtype=np.float64) for n in range(P)])}


def _moving(values, prob, init, session) -> dict:
    """The window's moving cameras as the stream continues them (:class:`WarmUp` fields)."""
    C, L = session.n_cameras, session.n_frames
    cams = np.stack([[values.atPose3(K.camera(i, s)).matrix() for i in range(C)] for s in range(L)])
    scale = np.ones(C)
    for i, cam in enumerate(session.cameras):
        traj = [p for p in cam.poses if p.per_frame and p.frames is None]
        if traj and traj[-1].frame in prob.world.sim3:
            scale[i] = values.atSimilarity3(prob.world.sim3[traj[-1].frame]).scale()
    offset = np.full((C, 4, 4), np.nan)     # a camera whose wearer is not in the window: not known
    for i, k in prob.world.head_camera.items():
        offset[i] = values.atPose3(k).matrix()
    S = values.atSimilarity3(prob.world.sim3[init.world.cameras_frame])
    return {"cams": cams[-1], "cam_frames": cams, "slam_scale": scale, "head_offset": offset,
            "src_R": S.rotation().matrix(), "src_t": np.asarray(S.translation()), "src_s": np.array([S.scale()])}


def warmup_depth(depth, cameras) -> tuple:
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


__all__ = ["Roster", "WarmUp", "solve_window", "warmup_depth"]

"""People in the stream: the warm-up's batch solve, and who is tracked, entering or lost.

- :func:`solve_window`: a window of frames (a session made of log rows, with every cue) solved
  exactly as the batch solve would solve that session (:func:`trophies_graph.init.initialize`,
  :func:`trophies_graph.graph.builder.build_problem`, :func:`trophies_graph.solvers.batch.optimize`)
  — the warm-up (cameras variables with their prior, or up to scale through the alignment
  stage) and a new person's entry (cameras given);
- :class:`WarmUp`: the warm-up's result, plain arrays (it is part of a checkpoint);
- :class:`Roster`: per person the current shape β (a constant of the frames' projectors,
  refined by every global step, :mod:`.world`), the prepared body kernels, and the tracking
  state (tracked, last frame seen, last frame with variables, when a failed entry may be retried).

Shapes: C cameras, L window frames, P people in the window, A active θ entries, B shape
parameters. World z up, metres, radians.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from factors.plane import plane_to_nd
from trophies_graph import keys as K
from trophies_graph.body.kinematics import prepare_body
from trophies_graph.errors import InputError, TrophiesGraphError, check_array
from trophies_graph.geometry import check_poses
from trophies_graph.graph.builder import build_problem
from trophies_graph.init import initialize
from trophies_graph.solvers.batch import SolverConfig, optimize


#: failures of a window solve (the warm-up, an entry) that must not escape ``add_frame`` (logged):
#: the project's own errors and the numerical ones of an ill-conditioned window
SOLVE_ERRORS = (TrophiesGraphError, np.linalg.LinAlgError)

#: the warm-up fields of moving cameras (:class:`WarmUp`)
_MOVING = ("cam_frames", "slam_scale", "head_offset", "src_R", "src_t", "src_s")


@dataclass
class WarmUp:
    """The warm-up: its first log row ``start``, who took part (``part`` (H,) bool), the cameras
    (C,4,4) (None before a failed warm-up of metric cameras: the rig's are kept), per person β
    (H,B), roots (H,W,4,4), reduced θ (H,W,A) and the root priors' centres (H,W,4,4); for
    up-to-scale cameras also ``world``: the alignment stage's solution (:func:`world_arrays`);
    for moving cameras the window's cameras ``cam_frames`` (W,C,4,4), each trajectory's scale
    ``slam_scale`` (C,), the head-to-camera offsets ``head_offset`` (C,4,4; NaN: wearer not in
    the window) and the camera source's Sim(3) (``src_R`` (3,3), ``src_t`` (3,), ``src_s`` (1,))."""

    start: int
    part: np.ndarray
    cams: np.ndarray | None
    betas: np.ndarray
    roots: np.ndarray
    thetas: np.ndarray
    prior: np.ndarray
    world: dict | None = None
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
        out = {k: (np.array(v) if not isinstance(v, np.ndarray) else v)
               for k, v in dataclasses.asdict(self).items() if v is not None and k != "world"}
        for k, v in (self.world or {}).items():
            out[f"world_{k}"] = v
        return out

    @classmethod
    def from_arrays(cls, a: dict, H: int, W: int, B: int, A: int, C: int, where: str) -> "WarmUp":
        """The warm-up of a checkpoint's arrays, every shape checked (``where`` names the file)."""
        def get(name, shape, dtype=np.float64, finite=True):
            if name not in a:
                raise InputError(f"{where}: online checkpoint has no warm-up array {name!r}")
            return check_array(a[name], f"{where}: warm-up {name}", shape, dtype=dtype, finite=finite)

        start = np.asarray(a.get("start"))
        if start.shape != () or start.dtype.kind not in "iu":
            raise InputError(f"{where}: warm-up start: expected one integer, got {start.dtype.name} {start.shape}")
        cams = get("cams", (C, 4, 4))   # every warm-up places or keeps the cameras
        out = cls(int(start), get("part", (H,), bool), cams, get("betas", (H, B)), get("roots", (H, W, 4, 4)),
                  get("thetas", (H, W, A)), get("prior", (H, W, 4, 4)),
                  world={k[6:]: v for k, v in a.items() if k.startswith("world_")} or None)
        moving = [k for k in _MOVING if k in a]
        if moving and len(moving) != len(_MOVING):
            raise InputError(f"{where}: online checkpoint has the moving cameras' warm-up arrays {moving}, "
                             f"not all of {list(_MOVING)}")
        if moving:
            out.cam_frames = get("cam_frames", (W, C, 4, 4))
            out.slam_scale = get("slam_scale", (C,))
            if not (out.slam_scale > 0).all():
                raise InputError(f"{where}: warm-up slam_scale: trajectory scales must be > 0")
            out.head_offset = get("head_offset", (C, 4, 4), finite=False)
            known = np.isfinite(out.head_offset).all(axis=(1, 2))
            if not (known | np.isnan(out.head_offset).all(axis=(1, 2))).all():
                raise InputError(f"{where}: warm-up head_offset: each offset is a pose or all NaN (not known)")
            check_poses(out.head_offset[known], f"{where}: warm-up head_offset", (int(known.sum()),))
            out.src_R, out.src_t, out.src_s = get("src_R", (3, 3)), get("src_t", (3,)), get("src_s", (1,))
            if not out.src_s[0] > 0:
                raise InputError(f"{where}: warm-up src_s: the camera source's scale must be > 0")
            R = np.eye(4)
            R[:3, :3] = out.src_R
            check_poses(R, f"{where}: warm-up src_R", ())
        for name in ("cams", "roots", "prior", "cam_frames"):
            if getattr(out, name) is not None:
                check_poses(getattr(out, name), f"{where}: warm-up {name}", getattr(out, name).shape[:-2])
        if out.start < 0:
            raise InputError(f"{where}: warm-up start {out.start} is negative")
        return out


def solve_window(session, model, config, cams=None) -> dict:
    """Batch smoothing of a window ``session`` (the log's rows, :meth:`.log.StreamLog.session`:
    keypoints, the regressor's views, contact, depth, IMU gravity) exactly as
    :func:`trophies_graph.solvers.batch.solve` would solve it: cameras variables with their
    source's prior (``cams`` None; up to scale: the alignment stage) or the constants ``cams``
    (C,4,4). ``config``: the :class:`~trophies_graph.solvers.online.config.OnlineConfig`.

    Returns cams (C,4,4), betas (P,B), roots (P,L,4,4), thetas (P,L,A), prior (P,L,4,4) (the
    initialisation the root priors are centred on) and, uncalibrated, ``world``
    (:func:`world_arrays`); moving cameras (``cams`` None) also the :class:`WarmUp`'s moving
    fields (cams then those of the window's last frame)."""
    if cams is not None:
        session = dataclasses.replace(session, depth=())
    pc = dataclasses.replace(config.problem, cameras="variable" if cams is None else "frozen", per_frame=False,
                             temporal=True)
    init = initialize(session, model, pc) if cams is None else initialize(session, model, pc, cameras=cams)
    prob = build_problem(session, model, init, pc)
    values, *_ = optimize(prob, SolverConfig(problem=pc, max_iterations=config.warmup_iterations, progress=False))
    L, P, C = session.n_frames, session.n_people, session.n_cameras
    moving = cams is None and not all(c.static for c in session.cameras)
    if moving:
        out = {**_people(values, init, L, P), **_moving(values, prob, init, session)}
    else:
        out = {"cams": cams if cams is not None else
               np.stack([values.atPose3(K.camera(i, 0)).matrix() for i in range(C)]), **_people(values, init, L, P)}
    if init.world is not None:
        out["world"] = world_arrays(init.world, prob.world, values)
    return out


def world_arrays(world, keys, values) -> dict:
    """The alignment stage's solution as plain arrays (part of a checkpoint): the camera source
    (``source``, ``frame``) and its solved Sim(3) (``sim3`` (13,): s, R row-major, t); the depth
    views' log-scales (``depth_keys`` (V,) gtsam keys, ``depth_values`` (V,)) and the initial
    per-view scales of each source (``depth_init`` concatenated, ``depth_init_len`` per source);
    the scene patches (``scene_*``, :class:`~trophies_graph.init.scene.ScenePatches`) with the
    solved points (``scene_solved``); the floor solved and initial (``plane``, ``plane_init``
    (4,): n, d)."""
    fid = world.cameras_frame
    S = values.atSimilarity3(keys.sim3[fid])
    out = {"source": np.array(world.camera_source), "frame": np.array(fid),
           "sim3": np.r_[S.scale(), S.rotation().matrix().ravel(), np.asarray(S.translation())]}
    dk = list(keys.depth_scale.values())
    out["depth_keys"] = np.array(sorted(set(dk)), np.uint64)
    out["depth_values"] = np.array([values.atVector(int(k))[0] for k in out["depth_keys"]])
    inits = [np.asarray(world.depth_scale[s], dtype=np.float64) for s in sorted(world.depth_scale)]
    out["depth_init"] = np.concatenate(inits) if inits else np.zeros(0)
    out["depth_init_len"] = np.array([len(a) for a in inits], np.int64)
    sc = world.scene
    if sc is not None:
        out.update({"scene_points": sc.points, "scene_view": sc.view, "scene_point": sc.point,
                    "scene_centroid": sc.centroid, "scene_pixel": sc.pixel,
                    "scene_views": np.array(sc.views, np.int64).reshape(-1, 3)})
        solved = np.array(sc.points, dtype=np.float64)
        for k in keys.point_keys:
            solved[K.describe(k)[2]] = values.atPoint3(k)
        out["scene_solved"] = solved
    if keys.plane:
        n, d = plane_to_nd(values.atOrientedPlane3(K.plane(0)))
        out["plane"] = np.r_[n, d]
        out["plane_init"] = np.r_[np.asarray(world.floor[0], dtype=np.float64), float(world.floor[1])]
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


def check_depth(depth, cameras) -> tuple:
    """The depth sources an estimator is given up front (each view enters at its frame): every
    source's camera must be one of ``cameras`` and static (else :class:`InputError`)."""
    names = {c.name: c for c in cameras}
    for n, d in enumerate(depth):
        cam = names.get(getattr(d, "camera", None))
        if cam is None:
            raise InputError(f"online depth[{n}]: camera {getattr(d, 'camera', None)!r} is not one of {list(names)}")
        if not cam.static:
            raise InputError(f"online depth[{n}]: camera {cam.name!r} moves; the stream uses static cameras' depth")
    return tuple(depth)


__all__ = ["SOLVE_ERRORS", "Roster", "WarmUp", "check_depth", "solve_window", "world_arrays"]

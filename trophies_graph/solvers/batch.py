"""Batch smoothing of a recorded session: initialise, build the graph, Levenberg–Marquardt.

``solve(session, config)`` returns a :class:`BatchResult`: the :class:`Estimate` (plain numpy),
convergence information and residual statistics per camera and keypoint (median pixel error of
the detections the robust loss kept, fraction it rejected). ``config.per_frame`` is the
HSfM-style ablation: every frame solved on its own (no temporal terms, per-frame shape) against
the initial cameras, frozen.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import gtsam
import numpy as np

from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.body.model import BodyModel
from trophies_graph.errors import InputError
from trophies_graph.estimate import Estimate, PersonTrack
from trophies_graph.graph import keys as K
from trophies_graph.graph.builder import Problem, ProblemConfig, build_problem
from trophies_graph.solvers.lm import dogleg, levenberg_marquardt
from factors.plane import plane_to_nd


@dataclass
class SolverConfig:
    problem: ProblemConfig = field(default_factory=ProblemConfig)
    optimizer: str = "dogleg"      # one of OPTIMIZERS (see optimize)
    max_iterations: int = 30
    relative_tol: float = 1e-3      # stop when an iteration lowers the cost by less than 0.1 %
    progress: bool = True


@dataclass
class BatchResult:
    estimate: Estimate
    iterations: int
    initial_error: float
    final_error: float
    wall_s: float
    init_wall_s: float
    residuals: dict          # per_camera / per_keypoint statistics (see residual_stats)
    problem: Problem


def initial_cameras(cameras, source: str = "rig") -> tuple[np.ndarray, tuple[float, float]]:
    """(C,4,4) static poses of ``source`` for ``cameras`` (a session's ``CameraInfo`` records)
    and the source's stated (σ_rot rad, σ_trans m); metric sources only."""
    poses, s_rot, s_tr = [], [], []
    for cam in cameras:
        if not cam.has_pose(source):
            raise InputError(f"camera {cam.name!r} has no {source!r} pose; sources: {cam.pose_sources}")
        rec = cam.pose(source)
        if rec.up_to_scale:
            raise InputError(f"camera {cam.name!r}: pose source {source!r} is up to scale; this "
                             "estimator needs metric cameras (the Sim(3) alignment stage handles it)")
        poses.append(np.asarray(rec.w_T_c, dtype=np.float64))
        s_rot.append(rec.sigma_rot)
        s_tr.append(rec.sigma_trans)
    return np.stack(poses), (float(np.median(s_rot)), float(np.median(s_tr)))


def elimination_ordering(problem: Problem) -> gtsam.Ordering:
    """The elimination order of the problem's linear systems.

    Static cameras: scene points, then frames in time order (each person's root and θ), then the
    global variables (shapes, static cameras, Sim(3)s, plane): the chain is banded, so eliminating
    along it keeps cliques small (measured ~15 % faster than COLAMD on static4).

    Moving cameras: COLAMD. Scene points seen from moving cameras tie the cameras of all their
    keyframes together, so the time order carries every keyframe camera and depth scale in its
    separators (ego4, 300 frames: 102 GFLOP per factorisation against COLAMD's 56; see
    docs/PERFORMANCE.md).
    """
    values = problem.values
    n_cams = problem.w_T_c_fixed.shape[-3]
    moving = any(values.exists(K.camera(i, 1)) for i in range(n_cams))
    if moving:
        return gtsam.Ordering.ColamdNonlinearFactorGraph(problem.graph)
    ordering, seen = gtsam.Ordering(), set()
    frame_keys = [k for k in values.keys() if K.describe(k)[0] == "point"]
    for t in problem.frames:
        for h in problem.people:
            frame_keys += [K.root(h, int(t)), K.theta(h, int(t))]
            if problem.config.per_frame:
                frame_keys.append(K.shape(h, int(t)))
    for k in frame_keys:
        ordering.push_back(k)
        seen.add(k)
    for k in problem.values.keys():
        if k not in seen:
            ordering.push_back(k)
    return ordering


#: ``SolverConfig.optimizer`` values: our loops (:mod:`trophies_graph.solvers.lm`) and gtsam's dogleg.
OPTIMIZERS = ("lm", "dogleg", "lm_x10", "gtsam_dogleg")


def optimize(problem: Problem, cfg: SolverConfig) -> tuple[gtsam.Values, int, float, float]:
    """Run the optimiser (one line of progress per iteration on stderr when ``cfg.progress``).

    ``lm``: :func:`trophies_graph.solvers.lm.levenberg_marquardt` with Nielsen's gain-ratio
    damping; ``dogleg``: :func:`trophies_graph.solvers.lm.dogleg` (Powell's trust region, one
    elimination per iteration); ``lm_x10``: the classic λ ÷ 10 / × 10 schedule; ``gtsam_dogleg``:
    gtsam's ``DoglegOptimizer``. The report of our loops (timings per phase, message when the solve
    stopped early — also a :class:`~trophies_graph.solvers.lm.SolverWarning`) is kept as
    ``problem.solver_report``.
    """
    if cfg.optimizer not in OPTIMIZERS:
        raise InputError(f"optimizer: one of {', '.join(OPTIMIZERS)}, got {cfg.optimizer!r}")
    ordering = elimination_ordering(problem)
    if cfg.optimizer in ("lm", "lm_x10", "dogleg"):
        if cfg.optimizer == "dogleg":
            values, rep = dogleg(problem.graph, problem.values, ordering, cfg.max_iterations, cfg.relative_tol,
                                 progress=cfg.progress)
        else:
            values, rep = levenberg_marquardt(problem.graph, problem.values, ordering, cfg.max_iterations,
                                              cfg.relative_tol, progress=cfg.progress,
                                              schedule="nielsen" if cfg.optimizer == "lm" else "x10")
        problem.solver_report = rep
        return values, rep.iterations, rep.initial_error, rep.final_error
    params = gtsam.DoglegParams()
    params.setOrdering(ordering)
    params.setMaxIterations(cfg.max_iterations)
    params.setRelativeErrorTol(cfg.relative_tol)
    params.setAbsoluteErrorTol(0.0)
    opt = gtsam.DoglegOptimizer(problem.graph, problem.values, params)
    e0 = prev = opt.error()
    t0, it = time.perf_counter(), 0
    for it in range(1, cfg.max_iterations + 1):
        opt.iterate()
        e = opt.error()
        if cfg.progress:
            print(f"  iteration {it:2d}  cost {e:14.2f}  ({time.perf_counter() - t0:5.2f} s)", file=sys.stderr)
        if prev - e <= cfg.relative_tol * max(prev, 1e-12):
            break
        prev = e
    return opt.values(), it, e0, opt.error()


def to_estimate(problem: Problem, values: gtsam.Values, session, model: BodyModel) -> Estimate:
    T, C = session.n_frames, session.n_cameras
    if problem.config.cameras == "variable":
        cams = np.empty((T, C, 4, 4))
        for i in range(C):
            if session.static[i]:
                cams[:, i] = values.atPose3(K.camera(i)).matrix()
            else:
                cams[:, i] = [values.atPose3(K.camera(i, t)).matrix() for t in range(T)]
    elif problem.w_T_c_fixed.ndim == 4:
        cams = problem.w_T_c_fixed.copy()
    else:
        cams = np.repeat(problem.w_T_c_fixed[None], T, axis=0)
    people = []
    for h in problem.people:
        roots = np.stack([values.atPose3(K.root(h, t)).matrix() for t in range(T)])
        theta = problem.theta_full(np.stack([values.atVector(K.theta(h, t)) for t in range(T)]))
        if problem.config.per_frame:
            betas_t = np.stack([values.atVector(K.shape(h, t)) for t in range(T)])
            joints = np.concatenate([forward_kinematics(model, roots[t:t + 1], theta[t:t + 1], betas_t[t]).joints
                                     for t in range(T)])
            betas = np.median(betas_t, axis=0)
        else:
            betas = values.atVector(K.shape(h))
            joints = forward_kinematics(model, roots, theta, betas).joints
        present = np.isfinite(session.uv[:, :, h, :, 0]).any(axis=(0, 2))
        people.append(PersonTrack(session.people[h], model.name, roots, theta, betas, joints, present))
    times = session.times if session.times is not None else np.arange(T, dtype=float)
    floor, info = None, {}
    w = problem.world
    if w is not None:
        if w["plane"]:
            n, d = plane_to_nd(values.atOrientedPlane3(K.plane(0)))
            floor = np.r_[n, d]
        info["source_scales"] = {fid: float(values.atSimilarity3(k).scale()) for fid, k in w["sim3"].items()}
        info["depth_scales"] = {f"{s}/{t}": float(np.exp(values.atVector(k)[0]))
                                for (s, t), k in w["depth_scale"].items()}
        info["scene_points"] = np.stack([np.asarray(values.atPoint3(k)) for k in w.get("point_keys", [])]) \
            if w.get("point_keys") else np.zeros((0, 3))
        info["head_camera"] = {session.camera_names[i]: values.atPose3(k).matrix()
                               for i, k in w.get("head_camera", {}).items()}
    est = Estimate(session.camera_names, cams, np.asarray(session.static, bool), people,
                   np.asarray(times, dtype=float), floor=floor)
    est.info.update(info)
    return est


def residual_stats(problem: Problem, values: gtsam.Values, session) -> dict:
    """Pixel residuals of every detection at ``values``: per camera and per keypoint the median
    error of kept detections (robust weight ≥ 0.5) and the fraction rejected (weight < 0.5)."""
    C, Kp = session.n_cameras, session.n_keypoints
    err = np.full((C, session.n_frames, len(session.people), Kp), np.nan)
    wts = np.full_like(err, np.nan)
    for (h, t), block in problem.blocks.items():
        uv, valid, _ = block.projector(values, t, False)
        z = session.uv[:, t, h].reshape(-1, 2)
        e = np.linalg.norm(uv - z, axis=1)
        e[~np.asarray(valid)] = np.nan
        err[:, t, h] = e.reshape(C, Kp)
        wts[:, t, h] = block.weights(values).reshape(C, Kp)
    kept = wts >= 0.5
    seen = np.isfinite(wts)

    def stats(axis):
        med = [float(np.nanmedian(np.where(kept, err, np.nan)[idx])) if kept[idx].any() else float("nan")
               for idx in axis]
        rej = [float((seen[idx] & ~kept[idx]).sum() / max(1, seen[idx].sum())) for idx in axis]
        return med, rej

    cam_idx = [(i,) for i in range(C)]
    kp_idx = [(slice(None), slice(None), slice(None), k) for k in range(Kp)]
    cm, cr = stats(cam_idx)
    km, kr = stats(kp_idx)
    all_kept = np.where(kept, err, np.nan)
    return {
        "median_px": float(np.nanmedian(all_kept)) if kept.any() else float("nan"),
        "rejected_fraction": float((seen & ~kept).sum() / max(1, seen.sum())),
        "per_camera": {session.camera_names[i]: {"median_px": cm[i], "rejected": cr[i]} for i in range(C)},
        "per_keypoint": {session.keypoint_names[k]: {"median_px": km[k], "rejected": kr[k]} for k in range(Kp)},
    }


def initialize(session, model: BodyModel, source: str = "rig"):
    """Initial cameras, the measured ones with their stated σ, and the initial bodies.

    Returns (w_T_c_init (C,4,4), w_T_c_measured (C,4,4), (σ_rot, σ_trans), people: h → arrays).
    A metric source only; an up-to-scale one goes through :func:`_initialize_any`.
    The initial cameras are the measured ones made consistent with the people by the
    initialisation's small bundle adjustment (``refine_cameras``); the graph's camera prior stays
    centred on the measured poses.
    """
    from trophies_graph.graph.init import initialize_people

    measured, cam_sigmas = initial_cameras(session.cameras, source)
    inits = initialize_people(session, model, measured, [c.intrinsics for c in session.cameras],
                              refine_cameras=session.n_cameras >= 2)
    people = {h: {"w_T_root": r.w_T_root, "theta": r.theta, "betas": r.betas} for h, r in enumerate(inits)}
    w_T_c = np.asarray(inits[0].w_T_c) if inits else measured
    if w_T_c.ndim == 4:
        w_T_c = w_T_c[0]
    return w_T_c, measured, cam_sigmas, people


def _initialize_any(session, model, source, gravity: bool = True, contact_threshold: float = 0.5):
    """:func:`initialize` plus the world: for an up-to-scale ``source`` (the uncalibrated setting)
    the alignment stage's :class:`~trophies_graph.graph.align.WorldInit` (cameras (T,C,4,4)),
    else None."""
    if is_up_to_scale(session.cameras, source):
        from trophies_graph.graph.align import initialize_world

        world = initialize_world(session, model, source, use_imu=gravity, contact_threshold=contact_threshold)
        return world.w_T_c, world.w_T_c, (np.nan, np.nan), world.people, world
    return (*initialize(session, model, source), None)


def is_up_to_scale(cameras, source: str) -> bool:
    """True when ``source`` gives the cameras (``CameraInfo`` records, e.g. ``session.cameras``)
    up to scale: the alignment stage is needed."""
    return any(c.has_pose(source) and c.pose(source).up_to_scale for c in cameras)


def initial_estimate(session, model: BodyModel | None = None, source: str = "rig") -> Estimate:
    """What the front-ends and the initialisation give before any optimisation, as an Estimate.

    Uncalibrated (up-to-scale ``source``): the cameras are the front-end's poses through the
    closed-form Sim(3) (``WorldInit.w_T_c_frontend``), the bodies the initialisation's fit."""
    from trophies_graph.body.builtin import BuiltinBody

    model = model or BuiltinBody()
    w_T_c0, _, _, people_init, world = _initialize_any(session, model, source)
    T = session.n_frames
    if world is not None:  # the front-end's cameras, not the initialisation's refined ones
        w_T_c0 = world.w_T_c_frontend
    cams = w_T_c0 if w_T_c0.ndim == 4 else np.repeat(w_T_c0[None], T, axis=0)
    people = []
    for h, init in people_init.items():
        joints = forward_kinematics(model, init["w_T_root"], init["theta"], init["betas"]).joints
        present = np.isfinite(session.uv[:, :, h, :, 0]).any(axis=(0, 2))
        people.append(PersonTrack(session.people[h], model.name, init["w_T_root"], init["theta"],
                                  init["betas"], joints, present))
    times = session.times if session.times is not None else np.arange(T, dtype=float)
    floor = None if world is None or world.floor is None else np.r_[world.floor[0], world.floor[1]]
    return Estimate(session.camera_names, cams, np.asarray(session.static, bool), people,
                    np.asarray(times, dtype=float), floor=floor)


def _solve_frames(session, model, w_T_c0, people_init, cfg: SolverConfig, cam_sigmas, measured, world=None):
    """Every frame its own problem and its own LM run (the per-frame baseline); merged result."""
    quiet = SolverConfig(cfg.problem, cfg.optimizer, cfg.max_iterations, cfg.relative_tol, progress=False)
    values, merged = gtsam.Values(), None
    iters, e0, e1 = [], 0.0, 0.0
    for t in range(session.n_frames):
        prob = build_problem(session, model, w_T_c0, people_init, cfg.problem, cam_sigmas, frames=[t],
                             camera_prior=measured, world=world)
        v, n, a, b = optimize(prob, quiet)
        values.insert(v)
        iters.append(n)
        e0, e1 = e0 + a, e1 + b
        if merged is None:
            merged = prob  # the first frame's problem carries the merged blocks (residual stats)
        else:
            merged.blocks.update(prob.blocks)
    if cfg.progress:
        print(f"  per-frame: {session.n_frames} problems, {np.median(iters):.0f} iterations (median), "
              f"cost {e0:.1f} → {e1:.1f}", file=sys.stderr)
    merged.frames = np.arange(session.n_frames)
    return merged, values, int(np.max(iters)), e0, e1


def solve(session, model: BodyModel | None = None, config: SolverConfig | None = None,
          people_init: dict | None = None) -> BatchResult:
    """Batch estimate of every camera and person of ``session``: metric cameras (a rig; static)
    or, with an up-to-scale ``camera_source``, the alignment stage (static and moving cameras)."""
    from trophies_graph.body.builtin import BuiltinBody

    model = model or BuiltinBody()
    cfg = config or SolverConfig()
    t0 = time.perf_counter()
    world = None
    if people_init is None:
        w_T_c0, measured, cam_sigmas, people_init, world = _initialize_any(session, model, cfg.problem.camera_source,
                                                                              cfg.problem.gravity,
                                                                              cfg.problem.contact_threshold)
    elif is_up_to_scale(session.cameras, cfg.problem.camera_source):
        raise InputError("people_init with an up-to-scale camera source: the alignment stage initialises "
                         "the people itself (leave people_init None)")
    else:
        measured, cam_sigmas = initial_cameras(session.cameras, cfg.problem.camera_source)
        w_T_c0 = measured
    t_init = time.perf_counter() - t0
    if cfg.problem.per_frame:
        problem, values, iters, e0, e1 = _solve_frames(session, model, w_T_c0, people_init, cfg, cam_sigmas,
                                                       measured, world)
    else:
        problem = build_problem(session, model, w_T_c0, people_init, cfg.problem, cam_sigmas,
                                camera_prior=measured, world=world)
        values, iters, e0, e1 = optimize(problem, cfg)
    estimate = to_estimate(problem, values, session, model)
    wall = time.perf_counter() - t0
    estimate.info.update({"iterations": iters, "wall_s": wall, "per_frame": cfg.problem.per_frame})
    return BatchResult(estimate, iters, e0, e1, wall, t_init, residual_stats(problem, values, session), problem)

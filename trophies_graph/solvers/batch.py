"""Batch smoothing of a recorded session: initialise, build the graph, Levenberg–Marquardt.

``solve(session, model, config)`` starts from :func:`trophies_graph.init.initialize` and returns a :class:`BatchResult`: the :class:`Estimate` (plain numpy),
convergence information and residual statistics per camera and keypoint (median pixel error of
the detections the robust loss kept, fraction it rejected). ``config.per_frame`` is the
HSfM-style ablation: every frame solved on its own (no temporal terms, per-frame shape) against
the initial cameras, frozen.
"""

from __future__ import annotations

import dataclasses
import sys
import time
import warnings
from dataclasses import dataclass, field

import gtsam
import numpy as np

from factors.plane import plane_to_nd
from trophies_graph import keys as K
from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.estimation import EstimationBody, estimation_body
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.body.model import BodyModel
from trophies_graph.config import ProblemConfig
from trophies_graph.errors import InputError
from trophies_graph.estimate import Estimate, PersonTrack
from trophies_graph.graph.builder import Problem, build_problem
from trophies_graph.init import Initialization, initialize, usable_people
from trophies_graph.solvers.lm import dogleg, levenberg_marquardt

#: ``SolverConfig.optimizer`` values (the default first): our loops (:mod:`trophies_graph.solvers.lm`)
#: and gtsam's dogleg.
OPTIMIZERS = ("dogleg", "lm", "lm_x10", "gtsam_dogleg")


@dataclass
class SolverConfig:
    problem: ProblemConfig = field(default_factory=ProblemConfig)
    optimizer: str = "dogleg"      # one of OPTIMIZERS (see optimize)
    max_iterations: int = 30
    relative_tol: float = 1e-3      # stop when an iteration lowers the cost by less than 0.1 %
    progress: bool = True

    def __post_init__(self):
        if not isinstance(self.problem, ProblemConfig):
            raise InputError(f"solver config problem: a ProblemConfig, got {type(self.problem).__name__}")
        if self.optimizer not in OPTIMIZERS:
            raise InputError(f"solver config optimizer: one of {', '.join(map(repr, OPTIMIZERS))}, got {self.optimizer!r}")
        if isinstance(self.max_iterations, bool) or not isinstance(self.max_iterations, (int, np.integer)) \
                or self.max_iterations < 1:
            raise InputError(f"solver config max_iterations: a positive integer, got {self.max_iterations!r}")
        if not (isinstance(self.relative_tol, (int, float)) and 0 < self.relative_tol < 1):
            raise InputError(f"solver config relative_tol: a number in (0, 1), got {self.relative_tol!r}")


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
    values: gtsam.Values | None = None   # the optimised variables (displacements and per-frame shapes too)


def elimination_ordering(problem: Problem) -> gtsam.Ordering:
    """The elimination order of the problem's linear systems.

    Static cameras: scene points, then frames in time order (each person's root, θ and
    displacements), then the global variables (shapes, static cameras, Sim(3)s, plane): the chain
    is banded, so eliminating along it keeps cliques small (measured ~15 % faster than COLAMD on static4).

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
            if values.exists(K.displacement(h, int(t))):
                frame_keys.append(K.displacement(h, int(t)))
    for k in frame_keys:
        ordering.push_back(k)
        seen.add(k)
    for k in problem.values.keys():
        if k not in seen:
            ordering.push_back(k)
    return ordering


def optimize(problem: Problem, cfg: SolverConfig, lambda_initial: float = 1e-5) -> tuple[gtsam.Values, int, float,
                                                                                       float]:
    """Run the optimiser (one line of progress per iteration on stderr when ``cfg.progress``).

    ``lm``: :func:`trophies_graph.solvers.lm.levenberg_marquardt` with Nielsen's gain-ratio
    damping (from ``lambda_initial``); ``dogleg``: :func:`trophies_graph.solvers.lm.dogleg`
    (Powell's trust region, one elimination per iteration; the full Gauss–Newton step first);
    ``lm_x10``: the classic λ ÷ 10 / × 10 schedule; ``gtsam_dogleg``: gtsam's
    ``DoglegOptimizer``. The report of our loops (timings per phase, message when the solve
    stopped early — also a :class:`~trophies_graph.solvers.lm.SolverWarning`) is kept as
    ``problem.solver_report``.
    """
    ordering = elimination_ordering(problem)
    if cfg.optimizer in ("lm", "lm_x10", "dogleg"):
        if cfg.optimizer == "dogleg":
            values, rep = dogleg(problem.graph, problem.values, ordering, cfg.max_iterations, cfg.relative_tol,
                                 progress=cfg.progress)
        else:
            values, rep = levenberg_marquardt(problem.graph, problem.values, ordering, cfg.max_iterations,
                                              cfg.relative_tol, lambda_initial=lambda_initial, progress=cfg.progress,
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


#: The body-only first stage (a warm start) stops at this many times the relative tolerance, or
#: after ``STAGE1_ITERATIONS``.
STAGE1_TOL = 10.0
STAGE1_ITERATIONS = 5
#: LM's initial damping in the second stage (its first Gauss–Newton steps overshoot: measured).
STAGE2_LAMBDA = 1e-2


def optimize_staged(session, body, init: Initialization, cfg: SolverConfig) -> tuple[Problem, gtsam.Values, int,
                                                                                     float, float]:
    """Build and optimise the problem of ``init``; with keypoint displacements in two stages:
    first the body alone (offsets and the noise model instead of the displacements: a frame's
    system is half as wide, and the model error it widens each detection's σ by keeps the robust
    loss from rejecting correct detections of fast limbs while the body settles), then the whole
    model from that body, the displacements starting at the triangulation's residuals to it
    (measured on the Pose2Sim markers: docs/model_error.md). Returns (problem, values,
    iterations, initial cost, final cost)."""
    plan = init.model_error
    pc = cfg.problem
    if plan is None or not plan.displacements:
        problem = build_problem(session, body, init, pc)
        values, iters, e0, e1 = optimize(problem, cfg)
        return problem, values, iters, e0, e1
    first = dataclasses.replace(init, model_error=dataclasses.replace(plan, displacements=False, noise_model=True))
    p1 = build_problem(session, body, first, pc)
    v1, it1, e0, _ = optimize(p1, dataclasses.replace(cfg, relative_tol=min(STAGE1_TOL * cfg.relative_tol, 0.5),
                                                      max_iterations=min(STAGE1_ITERATIONS, cfg.max_iterations)))
    init2 = dataclasses.replace(init, people=people_at(p1, v1, init.people))
    problem = build_problem(session, body, init2, pc)
    values, it2, _, e1 = optimize(problem, cfg, lambda_initial=STAGE2_LAMBDA)
    return problem, values, it1 + it2, e0, e1


def people_at(problem: Problem, values: gtsam.Values, people) -> list:
    """``people`` (PersonInit) with the roots, θ and shape of ``values`` (one shape per person)."""
    out = []
    for h, p in zip(problem.people, people):
        roots = np.stack([values.atPose3(K.root(h, int(t))).matrix() for t in problem.frames])
        theta = problem.theta_full(np.stack([values.atVector(K.theta(h, int(t))) for t in problem.frames]))
        w_T_root, th = p.w_T_root.copy(), p.theta.copy()
        w_T_root[problem.frames], th[problem.frames] = roots, theta
        out.append(dataclasses.replace(p, w_T_root=w_T_root, theta=th, betas=values.atVector(K.shape(h))))
    return out


def to_estimate(problem: Problem, values: gtsam.Values, session, model: BodyModel) -> Estimate:
    """The :class:`Estimate` of ``values``: cameras, and per person the model's own β
    (an estimation body's shape mapped back) with, when the body carries keypoint offsets or the
    graph displacements, the estimate's keypoints of the session layout (``PersonTrack.keypoints``)
    and the offsets (``keypoint_offsets``)."""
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
    wrapped = isinstance(model, EstimationBody)
    for h in problem.people:
        roots = np.stack([values.atPose3(K.root(h, t)).matrix() for t in range(T)])
        theta = problem.theta_full(np.stack([values.atVector(K.theta(h, t)) for t in range(T)]))
        keypoints = offsets = None
        if problem.config.per_frame:
            betas_t = np.stack([values.atVector(K.shape(h, t)) for t in range(T)])
            joints = np.concatenate([forward_kinematics(model, roots[t:t + 1], theta[t:t + 1], betas_t[t]).joints
                                     for t in range(T)])
            if wrapped:
                betas_t = np.stack([model.model_betas(b) for b in betas_t])
            betas = np.median(betas_t, axis=0)
        else:
            betas = values.atVector(K.shape(h))
            joints = forward_kinematics(model, roots, theta, betas).joints
            displaced = values.exists(K.displacement(h, 0))
            if (wrapped and model.has_offsets) or displaced:
                keypoints = forward_kinematics(model, roots, theta, betas, layout=session.layout).points
                if displaced:
                    moved = problem.projectors[h].moved
                    keypoints[:, moved] += np.stack([values.atVector(K.displacement(h, t)) for t in range(T)]
                                                    ).reshape(T, len(moved), 3)
            if wrapped:
                offsets = model.offsets(betas) if model.has_offsets else None
                betas = model.model_betas(betas)
        present = np.isfinite(session.uv[:, :, h, :, 0]).any(axis=(0, 2))
        people.append(PersonTrack(session.people[h], model.name, roots, theta, betas, joints, present,
                                  keypoints=keypoints, keypoint_offsets=offsets))
    times = session.times if session.times is not None else np.arange(T, dtype=float)
    floor, info = None, {}
    w = problem.world
    if w is not None:
        if w.plane:
            n, d = plane_to_nd(values.atOrientedPlane3(K.plane(0)))
            floor = np.r_[n, d]
        info["source_scales"] = {fid: float(values.atSimilarity3(k).scale()) for fid, k in w.sim3.items()}
        info["depth_scales"] = {f"{s}/{t}": float(np.exp(values.atVector(k)[0])) for (s, t), k in w.depth_scale.items()}
        info["scene_points"] = np.stack([np.asarray(values.atPoint3(k)) for k in w.point_keys]) \
            if w.point_keys else np.zeros((0, 3))
        info["head_camera"] = {session.camera_names[i]: values.atPose3(k).matrix() for i, k in w.head_camera.items()}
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


def bridged_frames(estimate: Estimate) -> dict[str, int]:
    """Per person the frames between its first and last measured frame that had no measurement
    (``present`` False there: the values come from smoothness and priors)."""
    out = {}
    for p in estimate.people:
        idx = np.flatnonzero(p.present)
        out[p.person_id] = int((~p.present[idx[0]:idx[-1] + 1]).sum()) if len(idx) else 0
    return out


def _solve_frames(session, model, init: Initialization, cfg: SolverConfig):
    """Every frame its own problem and its own LM run (the per-frame baseline); merged result."""
    quiet = dataclasses.replace(cfg, progress=False)
    values, merged = gtsam.Values(), None
    iters, e0, e1 = [], 0.0, 0.0
    for t in range(session.n_frames):
        prob = build_problem(session, model, init, cfg.problem, frames=[t])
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
          init: Initialization | None = None) -> BatchResult:
    """Batch estimate of every camera and person of ``session``: metric cameras (a rig; static)
    or, with an up-to-scale camera source, the alignment stage (static and moving cameras).
    ``init``: an :class:`~trophies_graph.init.result.Initialization` to start from (default
    :func:`trophies_graph.init.initialize` with ``config.problem``)."""
    model = model or BuiltinBody()
    cfg = config or SolverConfig()
    t0 = time.perf_counter()
    kept, refused = usable_people(session)
    if refused and init is None:
        if not kept:
            raise InputError("nothing to reconstruct: " + "; ".join(f"person {p!r}: {w}" for p, w in refused.items()))
        warnings.warn("not reconstructed: " + "; ".join(f"person {p!r}: {w}" for p, w in refused.items()),
                      stacklevel=2)
        session = session.subset(people=kept)
    pc = cfg.problem
    if init is None:
        body = estimation_body(model, session.layout, offsets=pc.keypoint_offsets is not False and not pc.per_frame,
                               offset_sigma=pc.offset_sigma)
        init = initialize(session, body, pc)
    body = init.body or model
    t_init = time.perf_counter() - t0
    if pc.per_frame:
        problem, values, iters, e0, e1 = _solve_frames(session, body, init, cfg)
    else:
        problem, values, iters, e0, e1 = optimize_staged(session, body, init, cfg)
    estimate = to_estimate(problem, values, session, body)
    wall = time.perf_counter() - t0
    estimate.info.update({"iterations": iters, "wall_s": wall, "per_frame": pc.per_frame,
                          "refused_people": refused, "bridged_frames": bridged_frames(estimate),
                          "body": body_info(body, init, estimate, pc)})
    return BatchResult(estimate, iters, e0, e1, wall, t_init, residual_stats(problem, values, session), problem,
                       values)


#: An estimated keypoint offset longer than this many prior σ is implausible (a warning names it).
PLAUSIBLE_OFFSET_SIGMAS = 4.0


def body_info(body, init: Initialization, estimate: Estimate, config: ProblemConfig) -> dict:
    """What the estimate's body estimated (``Estimate.info["body"]``): the model, whether its shape
    was bounded (logistic coordinates), the model-error terms
    (:class:`~trophies_graph.init.model_error.ModelErrorPlan`) and per person the final keypoint
    offsets (``offsets_median_cm``, ``offsets_max_cm``, ``large_offsets``: keypoints beyond
    ``PLAUSIBLE_OFFSET_SIGMAS`` × the prior σ, with a warning naming them) and the keypoints
    whose offsets only their prior holds (detected, never by two cameras at once)."""
    plan = init.model_error
    wrapped = isinstance(body, EstimationBody)
    out = {"model": body.name, "bounded_shape": bool(wrapped and body.bounded.any()),
           "model_error": None if plan is None else plan.as_info()}
    if not (wrapped and body.has_offsets):
        return out
    limit = PLAUSIBLE_OFFSET_SIGMAS * body.offset_sigma
    people = {}
    for p in estimate.people:
        d = np.linalg.norm(p.keypoint_offsets, axis=1)
        big = [f"{body.keypoint_names[k]} ({100 * d[k]:.1f} cm)" for k in np.flatnonzero(d > limit)]
        people[p.person_id] = {"offsets_median_cm": 100 * float(np.median(d)), "offsets_max_cm": 100 * float(d.max()),
                               "large_offsets": big,
                               "held_by_prior": (plan.summary.get(p.person_id, {}).get("held_by_prior", [])
                                                 if plan is not None else [])}
        if big:
            warnings.warn(f"person {p.person_id!r}: keypoint offsets beyond {100 * limit:.0f} cm "
                          f"({PLAUSIBLE_OFFSET_SIGMAS:g} × their prior σ): {', '.join(big)} — a keypoint "
                          "convention far from the body model's, or wrong detections", stacklevel=3)
    out["offset_sigma_m"] = body.offset_sigma
    out["people"] = people
    return out

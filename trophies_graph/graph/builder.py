"""From a Session, its Initialization and a config to a gtsam graph, initial values and key map.

Variables (keys from :mod:`trophies_graph.keys`): per person h and frame t a root pose
``x(h,t)`` (Pose3, canonical root frame → world) and joint rotations ``q(h,t)`` (the active
entries of the 69-vector θ, rad); per person one shape ``b(h)`` (or one per frame with
``per_frame``); per static camera a pose ``c(i)`` (``w_T_c``) unless cameras are frozen;
``per_frame`` gives every frame its own shape ``b(h,t)``, freezes the cameras at their initial
poses and drops the temporal terms, so frames are independent problems (the HSfM-style per-frame
baseline).

The graph composes the factor groups (each switchable in :class:`~trophies_graph.config.ProblemConfig`):
per person the groups of :mod:`trophies_graph.graph.groups` — shape priors, per frame the root
prior (at the initial value, σ 0.5 m / 0.5 rad), θ priors (zero-mean and the body regressor's),
joint limits, constant velocity of root (uncalibrated: in units of the world's scale,
``graph.contact.source_units``, so it cannot pull the metric scale) and θ, one keypoint block
over all cameras; planted feet do not slide (:mod:`trophies_graph.graph.contact`); camera priors
from the session's pose source with its stated σ (the gauge: the rig fixes the world frame,
metric); in the uncalibrated setting the alignment-stage groups of :mod:`trophies_graph.graph.world`.

Nothing here is a stub: every group is exercised by the tests with a Gauss–Newton step
(which, unlike LM, fails on an indeterminate system).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from factors.reprojection import ReprojectionBlock
from trophies_graph import keys as K
from trophies_graph.body.kinematics import active_theta, forward_kinematics
from trophies_graph.body.model import N_THETA, BodyModel
from trophies_graph.config import ProblemConfig
from trophies_graph.errors import InputError
from trophies_graph.graph import groups
from trophies_graph.graph.contact import BodySize, source_units, stationary_contact_blocks
from trophies_graph.graph.displaced import DisplacedProjector
from trophies_graph.graph.projector import PersonProjector, expand_theta
from trophies_graph.graph.world import add_world, camera_key_fn
from trophies_graph.init.result import Initialization


@dataclass
class Problem:
    graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    config: ProblemConfig
    frames: np.ndarray                 # (T,) frame indices of the session in the graph
    people: list[int]                  # person indices h
    blocks: dict[tuple[int, int], ReprojectionBlock]  # (h, t) → keypoint block
    projectors: dict[int, PersonProjector | DisplacedProjector]
    w_T_c_fixed: np.ndarray            # (C,4,4) or (T,C,4,4) cameras used when frozen (the initial ones)
    active: np.ndarray                 # indices of the 69 θ entries that are variables
    world: dict | None = None          # alignment-stage keys (graph.world.add_world) or None

    def theta_full(self, reduced: np.ndarray) -> np.ndarray:
        """(…, 69) θ from the graph's reduced θ (…, n_active); inactive entries are 0."""
        return expand_theta(reduced, self.active, N_THETA)


def _add_cameras(graph, values, session, init: Initialization, config: ProblemConfig, frames) -> None:
    """Camera variables: static metric cameras with the source's prior (the gauge), or (world)
    one pose per static camera and per frame of a moving one, tied by the world's groups."""
    if config.cameras != "variable":
        return
    cams = init.cameras
    w_T_c0 = np.asarray(cams.w_T_c)
    if init.world is None:
        s_rot, s_tr = cams.sigmas
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([s_rot] * 3 + [s_tr] * 3))
        for i in range(session.n_cameras):
            values.insert(K.camera(i), gtsam.Pose3(w_T_c0[i]))
            graph.add(gtsam.PriorFactorPose3(K.camera(i), gtsam.Pose3(np.asarray(cams.prior)[i]), noise))
        return
    cam_key = camera_key_fn(session)
    for i in range(session.n_cameras):
        for t in (frames[:1] if session.static[i] else frames):
            values.insert(cam_key(i, t), gtsam.Pose3(w_T_c0[t, i]))


def _add_person(graph, values, session, model, h, person, config, frames, shape_key, active, reg_theta,
                reg_shape, units):
    """Person h's variables and factor groups except the keypoint blocks."""
    B = model.n_betas
    betas = np.asarray(person.betas, dtype=np.float64)
    for t in (frames if config.per_frame else frames[:1]):
        b = betas[t] if betas.ndim == 2 else (betas if config.per_frame or betas.ndim == 1 else betas.mean(0))
        values.insert(shape_key(h, t), b)
        for f in groups.shape_priors(shape_key(h, t), model, config, (reg_shape or {}).get(h)):
            graph.add(f)
    for t in frames:
        root = np.asarray(person.w_T_root[t])
        values.insert(K.root(h, t), gtsam.Pose3(root))
        values.insert(K.theta(h, t), np.asarray(person.theta[t], dtype=np.float64)[active])
        graph.add(groups.root_prior(h, t, root, config))
        reg = None if reg_theta is None else (reg_theta[0][h, t], reg_theta[1][h, t])
        for f in groups.theta_priors(h, t, active, config, reg):
            graph.add(f)
        limits = groups.joint_limits(h, t, active, config)
        if limits is not None:
            graph.add(limits)
    if config.temporal:
        for t in frames[1:-1]:
            graph.add(groups.root_smoothness(h, t, config, units=units["world"] or units["body"].units(K.shape(h))))
            graph.add(groups.theta_smoothness(h, t, active, config))
    if config.contact and len(frames) > 1:
        for block in stationary_contact_blocks(
                session, model, h, frames, active, lambda t, h=h: (K.root(h, t), K.theta(h, t), shape_key(h, t)),
                B, config.contact_threshold, config.contact_sigma):
            graph.add(block.factor(units["world"] or units["body"].units(block.keys[-1])))


def _px_per_m(session, model, person, w_T_c0) -> np.ndarray:
    """(C, T, K) f/z: pixels per metre at the depth of each initial keypoint in each camera."""
    betas = np.asarray(person.betas, dtype=np.float64)
    P = forward_kinematics(model, person.w_T_root, person.theta, betas if betas.ndim == 1 else betas.mean(0),
                           layout=session.layout).points                           # (T, K, 3)
    cams = np.asarray(w_T_c0)
    cams = np.broadcast_to(cams, (P.shape[0],) + cams.shape) if cams.ndim == 3 else cams   # (T, C, 4, 4)
    out = np.empty((session.n_cameras,) + P.shape[:2])
    for i, cam in enumerate(session.cameras):
        f = 0.5 * (cam.intrinsics.fx + cam.intrinsics.fy)
        R, c = cams[:, i, :3, :3], cams[:, i, :3, 3]                               # (T, 3, 3), (T, 3)
        z = np.einsum("tj,tkj->tk", R[:, :, 2], P) - np.einsum("tj,tj->t", R[:, :, 2], c)[:, None]
        out[i] = f / np.maximum(z, 0.1)
    return out


#: Initial displacements longer than this (m) start at 0 (a triangulation outlier, not the body's error).
MAX_INITIAL_DISPLACEMENT = 0.1


def _initial_displacements(session, model, person) -> np.ndarray:
    """(T, K, 3) δ to start from: the triangulated keypoints minus the initial body's (0 where
    there is no triangulated point or the difference exceeds ``MAX_INITIAL_DISPLACEMENT``), so
    the keypoint blocks start at the triangulation's residuals, not at the body's misfit."""
    P = forward_kinematics(model, person.w_T_root, person.theta, person.betas, layout=session.layout).points
    d = np.asarray(person.points) - P
    ok = np.isfinite(d).all(-1) & (np.linalg.norm(np.nan_to_num(d), axis=-1) <= MAX_INITIAL_DISPLACEMENT)
    return np.where(ok[..., None], d, 0.0)


def _add_displacements(graph, values, session, model, h, person, frames, moved, plan) -> None:
    """Person h's displacement variables δ(h, t) of the keypoints ``moved`` (3M; from
    :func:`_initial_displacements`) and their AR(1) prior over ``frames``."""
    times = session.times if session.times is not None else np.arange(session.n_frames, dtype=float)
    start = _initial_displacements(session, model, person)[:, moved]
    dim = start.shape[1] * 3
    prev = None
    for t in frames:
        values.insert(K.displacement(h, int(t)), start[t].reshape(-1))
        rho = 0.0 if prev is None else float(np.exp(-abs(times[t] - times[prev]) / plan.tau))
        graph.add(groups.displacement_prior(h, int(t), None if prev is None else int(prev), dim, plan.sigma_m, rho))
        prev = t


def _add_keypoints(graph, values, session, model, h, person, config, frames, shape_key, active, variable_cams,
                   w_T_c0, blocks, plan):
    """Person h's projector and one keypoint block per frame with a detection (displaced
    keypoints and their variables with ``plan.displacements``; noise-model weights with
    ``plan.noise_model``)."""
    C, B, A = session.n_cameras, model.n_betas, len(active)
    cam_key = camera_key_fn(session)
    intr = [cam.intrinsics for cam in session.cameras]
    cam_keys = (lambda t: [cam_key(i, t) for i in range(C)]) if variable_cams else None
    fixed = None if variable_cams else np.asarray(w_T_c0)
    displaced = plan is not None and plan.displacements and not config.per_frame
    if displaced:  # δ for the keypoints some detection shows
        moved = np.flatnonzero((np.isfinite(session.uv[:, :, h, :, 0]) & (session.conf[:, :, h] > 0)).any(axis=(0, 1)))
        proj = DisplacedProjector(model, session.layout, intr, frames, active, root_key=lambda t, h=h: K.root(h, t),
                                  theta_key=lambda t, h=h: K.theta(h, t), shape_key=lambda t, h=h: shape_key(h, t),
                                  displacement_key=lambda t, h=h: K.displacement(h, t), camera_keys=cam_keys,
                                  fixed_w_T_c=fixed, moved=moved)
        _add_displacements(graph, values, session, model, h, person, frames, moved, plan)
    else:
        proj = PersonProjector(
            model, session.layout, intr, frames, active,
            root_key=lambda t, h=h: K.root(h, t), theta_key=lambda t, h=h: K.theta(h, t),
            shape_key=lambda t, h=h: shape_key(h, t), camera_keys=cam_keys, fixed_w_T_c=fixed,
            per_frame_shape=config.per_frame)
    uv, conf = session.uv[:, :, h], np.asarray(session.conf[:, :, h])  # (C, T, K, 2), (C, T, K)
    if plan is not None and plan.noise_model:
        conf = groups.noise_model_weights(conf, _px_per_m(session, model, person, w_T_c0), config.sigma_px,
                                          plan.sigma_m)
    for t in frames:
        keys = [K.root(h, t), K.theta(h, t), shape_key(h, t)]
        dims = [6, A, B]
        if displaced:
            keys.append(K.displacement(h, t))
            dims.append(proj.dim)
        if variable_cams:
            keys += [cam_key(i, t) for i in range(C)]
            dims += [6] * C
        block = groups.keypoint_block(h, t, keys, dims, proj, uv[:, t], conf[:, t], config)
        if block is None:
            continue  # nobody seen in this frame: the priors (and smoothness) carry it
        blocks[(h, int(t))] = block
        graph.add(block.factor())
    return proj


def build_problem(session, model: BodyModel, init: Initialization, config: ProblemConfig, frames=None) -> Problem:
    """Graph + initial values for ``session`` (all frames, or the session frame indices ``frames``)
    from its :class:`~trophies_graph.init.result.Initialization` (module docstring).

    Metric cameras: variables at ``init.cameras.w_T_c`` with the prior centred on the measured
    poses (``init.cameras.prior``, σ ``init.cameras.sigmas``), or constants when frozen. With a
    world (an up-to-scale source) the cameras are (T,C,4,4), there is no camera prior and the
    alignment-stage groups of :mod:`trophies_graph.graph.world` are added (moving cameras: one pose
    per frame).

    The θ variables hold only the entries that move some keypoint of the session's layout
    (``active_theta``); the others would be held at their prior mean (0) by priors alone, so
    leaving them out gives the same optimum with a smaller system to eliminate.
    """
    world = init.world
    if world is None and not np.all(session.static):
        raise InputError("moving cameras need the alignment stage: give a per-frame camera source "
                         "(e.g. camera_source='dust3r' with SLAM trajectories)")
    if len(init.people) != session.n_people:
        raise InputError(f"initialisation has {len(init.people)} people, the session {session.n_people}")
    T = session.n_frames
    w_T_c0 = np.asarray(init.cameras.w_T_c)
    if world is not None and w_T_c0.ndim == 3:
        w_T_c0 = np.repeat(w_T_c0[None], T, axis=0)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    frames = np.arange(T) if frames is None else np.asarray(frames, dtype=np.int64)
    if config.temporal and len(frames) != T:
        raise InputError("temporal terms need every frame of the session in one problem")
    variable_cams = config.cameras == "variable"
    active = active_theta(model, session.layout)
    _add_cameras(graph, values, session, init, config, frames)
    shape_key = (lambda h, t: K.shape(h, t)) if config.per_frame else (lambda h, t: K.shape(h))
    reg_theta = groups.regressed_theta(session, model) if config.body_prior else None
    reg_shape = groups.regressed_shape(session, model) if config.body_prior and not config.per_frame else None
    # metric "less motion" residuals in units of the world's scale (graph.contact docstring)
    units = {"body": BodySize(model), "world": None}
    if world is not None and variable_cams:
        fid = world.cameras_frame
        units["world"] = source_units(K.sim3(list(world.alignments).index(fid)), world.alignments[fid].s)
    blocks, projectors = {}, {}
    plan = init.model_error
    for h, person in enumerate(init.people):
        _add_person(graph, values, session, model, h, person, config, frames, shape_key, active, reg_theta,
                    reg_shape, units)
        projectors[h] = _add_keypoints(graph, values, session, model, h, person, config, frames, shape_key, active,
                                       variable_cams, w_T_c0, blocks, plan)
    world_keys = None
    if world is not None and not config.per_frame:
        world_keys = add_world(graph, values, session, model, world, config, frames, shape_key, active,
                               units["world"])
    return Problem(graph, values, config, frames, list(range(len(init.people))), blocks, projectors,
                   w_T_c0, active, world_keys)


__all__ = ["Problem", "build_problem"]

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
from trophies_graph.body.kinematics import active_theta
from trophies_graph.body.model import N_THETA, BodyModel
from trophies_graph.config import ProblemConfig
from trophies_graph.errors import InputError
from trophies_graph.graph import groups
from trophies_graph.graph.contact import BodySize, source_units, stationary_contact_blocks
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
    projectors: dict[int, PersonProjector]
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
        for f in groups.shape_priors(shape_key(h, t), B, config, (reg_shape or {}).get(h)):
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


def _add_keypoints(graph, session, model, h, config, frames, shape_key, active, variable_cams, w_T_c0, blocks):
    """Person h's projector and one keypoint block per frame with a detection."""
    C, B, A = session.n_cameras, model.n_betas, len(active)
    cam_key = camera_key_fn(session)
    proj = PersonProjector(
        model, session.layout, [cam.intrinsics for cam in session.cameras], frames, active,
        root_key=lambda t, h=h: K.root(h, t), theta_key=lambda t, h=h: K.theta(h, t),
        shape_key=lambda t, h=h: shape_key(h, t),
        camera_keys=(lambda t: [cam_key(i, t) for i in range(C)]) if variable_cams else None,
        fixed_w_T_c=None if variable_cams else np.asarray(w_T_c0), per_frame_shape=config.per_frame)
    uv, conf = session.uv[:, :, h], session.conf[:, :, h]  # (C, T, K, 2), (C, T, K)
    for t in frames:
        keys = [K.root(h, t), K.theta(h, t), shape_key(h, t)]
        dims = [6, A, B]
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
    reg_theta = groups.regressed_theta(session) if config.body_prior else None
    reg_shape = groups.regressed_shape(session, model) if config.body_prior and not config.per_frame else None
    # metric "less motion" residuals in units of the world's scale (graph.contact docstring)
    units = {"body": BodySize(model), "world": None}
    if world is not None and variable_cams:
        fid = world.cameras_frame
        units["world"] = source_units(K.sim3(list(world.alignments).index(fid)), world.alignments[fid].s)
    blocks, projectors = {}, {}
    for h, person in enumerate(init.people):
        _add_person(graph, values, session, model, h, person, config, frames, shape_key, active, reg_theta,
                    reg_shape, units)
        projectors[h] = _add_keypoints(graph, session, model, h, config, frames, shape_key, active, variable_cams,
                                       w_T_c0, blocks)
    world_keys = None
    if world is not None and not config.per_frame:
        world_keys = add_world(graph, values, session, model, world, config, frames, shape_key, active,
                               units["world"])
    return Problem(graph, values, config, frames, list(range(len(init.people))), blocks, projectors,
                   w_T_c0, active, world_keys)


__all__ = ["Problem", "build_problem"]

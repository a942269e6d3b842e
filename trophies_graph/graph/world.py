"""The alignment-stage factor groups of the graph: Sim(3) sources, gravity, scene, floor, contact.

Added by :func:`trophies_graph.graph.builder.build_problem` when the cameras come from an
up-to-scale source (the uncalibrated setting, :func:`trophies_graph.init.world.initialize_world`).
Variables (keys from :mod:`trophies_graph.keys`):

- ``s(k)`` Similarity3 of source frame k (source → world): the camera source's frame (DUSt3R)
  and every per-camera trajectory frame (SLAM). Camera-source poses enter through
  ``factors.alignment.sim3_pose_factor`` (static cameras: once; moving cameras: at their
  keyframes), trajectories through ``scaled_between_factor`` on consecutive frames (only the
  trajectory's scale enters; a weak prior holds its rotation and origin) with σ =
  ``trajectory_step`` × the trajectory's stated per-pose σ: a tracker's frame-to-frame motion
  is far more accurate than its drifting absolute pose. The camera source's
  Sim(3) has a weak prior at its closed-form value: the gauge (yaw and origin of the world;
  gravity, metric depth and the bodies fix the rest).
- ``a(v)`` log-scale of depth view v (a depth source's camera and frame) — the view's Sim(3) is
  its camera's pose with scale e^a. Metric depth sources (one per camera): prior N(0, rel_error)
  on a — one ``a`` per source over all its frames with ``depth_scale="global"`` (one scale per
  video), one per frame with ``"per_frame"`` (the per-frame α_t; the same for a static camera,
  whose depth has one frame); unknown-scale sources (pointmaps): one per view, weak prior at the
  initial value.
- ``p(j)`` scene points: a native projection factor in every camera that has a patch of it
  (pixel = the patch's mean pixel, σ ``scene_sigma_px``) and, per patch, a depth factor
  (``log_depth_factor``: log depth of the point in the camera vs the patch centroid's depth
  times e^a, relative σ ``scene_sigma_depth``; scale-free, so modelling error — a patch is not a
  point — cannot shrink the world, which a residual in metres would).
- ``g(0)`` the floor (OrientedPlane3, initialised by RANSAC over the planted feet, else the scene
  points; a weak prior on its height keeps it determined without contact):
  per (person, frame) a :class:`factors.plane.PlaneContactBlock` on the foot keypoints (soles —
  heels, toes — at height 0 weighted by contact probability; penetration of soles and ankles
  always), heights in units of the world's scale (no pull on the metric scale); the normal tied to
  up (−gravity) with ``plane_normal_prior``.
- ``e(i)`` the head-to-camera offset of a worn camera (Pose3, camera → the wearer's head joint
  frame; ``Camera.worn_by``), one per camera for the session, initialised as the mean of G⁻¹·C
  over the initial frames: per frame the wearer is in the graph a
  :class:`factors.head_camera.HeadCameraFactor` (σ ``head_camera_sigma_rot`` /
  ``head_camera_sigma_trans``, translation in units of the world's scale). The wearer is not
  seen by its own camera; the tie makes the camera trajectory and the wearer's head motion
  constrain each other.
- gravity: ``gtsam.AttitudeFactorPose3`` on every camera with IMU gravity (camera frame; a static
  camera's readings averaged, frames without a reading skipped), σ the camera's stated
  ``gravity_sigma``; a camera with distortion k3 ≠ 0 has no scene projection factors (gtsam's
  Cal3DS2 has no k3; its depth factors remain); the closed-form initialisation already puts the world within
  a few degrees of up, far from the factor's 90° saddle and its antipode.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import gtsam
import numpy as np

from factors.alignment import log_depth_factor, scaled_between_factor, sim3_pose_factor
from factors.head_camera import HeadCameraFactor, mean_offset
from factors.jacobians import custom_factor
from factors.plane import PlaneContactBlock, plane_from_nd, plane_normal_prior
from trophies_graph import keys as K
from trophies_graph.body.kinematics import forward_kinematics, prepare_body
from trophies_graph.body.layouts import LAYOUTS, foot_keypoints, sole_keypoints
from trophies_graph.graph.projector import WorldPoints, expand_theta


def _plane_height_prior(key, d0: float, sigma: float):
    """r = (d − d₀)/σ for the plane's offset d (∂d/∂δ = [0, 0, 1] in its local coordinates)."""
    def evaluate(values, jacobians):
        d = float(values.atOrientedPlane3(key).distance())
        return np.array([(d - d0) / sigma]), ([np.array([[0.0, 0.0, 1.0 / sigma]])] if jacobians else None)
    return evaluate


@dataclass
class WorldKeys:
    """The alignment-stage variables of a graph: source frame id → Similarity3 key (``sim3``),
    (depth source, frame) → log-scale key (``depth_scale``), the scene point keys, whether there
    is a floor plane ``K.plane(0)``, worn camera index → head-to-camera offset key."""

    sim3: dict = field(default_factory=dict)
    depth_scale: dict = field(default_factory=dict)
    point_keys: list = field(default_factory=list)
    plane: bool = False
    head_camera: dict = field(default_factory=dict)


def camera_key_fn(session):
    """Key of camera i in frame t: one per static camera, one per frame for a moving one."""
    static = session.static
    return lambda i, t: K.camera(i, 0 if static[i] else int(t))


def add_world(graph, values, session, model, world, config, frames, shape_key, active, units) -> WorldKeys:
    """Add the alignment-stage variables and factors (module docstring) for ``frames``; returns
    their keys (:class:`WorldKeys`) for the estimate. ``units``: the world-scale units of the
    metric contact residuals (``graph.contact.source_units``)."""
    cam_key = camera_key_fn(session)
    B = model.n_betas
    out = WorldKeys()
    if config.cameras == "variable":
        add_sources_and_scene(graph, values, session, world, config, frames, cam_key, out)
        if config.head_camera:
            _add_head_cameras(graph, values, session, model, config, frames, cam_key, shape_key, active, units, out)
    # ---------------------------------------------------------------- floor and contact
    if config.plane and world.floor is not None:
        gk = add_floor_plane(graph, values, world.floor, config)
        out.plane = True
        names = session.keypoint_names
        sel, n_sole = floor_keypoints(names)
        if len(sel):
            for h in range(session.n_people):
                for t in frames:
                    probs = session.contact[t, h] if session.contact is not None else None
                    block = floor_contact_block(model, session.layout, h, int(t), [K.root(h, t), K.theta(h, t),
                                                shape_key(h, t)], active, B, gk,
                                                floor_contact_weights(probs, sel, n_sole, config),
                                                np.isfinite(session.uv[:, t, h]).any(), config)
                    if block is not None:
                        graph.add(block.factor(units))
    return out


def add_floor_plane(graph, values, floor, config, up=np.array([0.0, 0.0, 1.0])) -> int:
    """The floor variable ``K.plane(0)`` at ``floor`` = (n (3,), d) and its priors: the normal tied
    to ``up`` (−gravity) with ``floor_normal_sigma`` (without gravity: a weak prior at its initial
    value, so it stays determined) and a weak prior (σ 0.5 m) on its height at its initial value,
    which contact then overrides (no planted feet, ``contact`` off). Returns the key."""
    gk = K.plane(0)
    n, d = floor
    values.insert(gk, plane_from_nd(n, d))
    if config.gravity:
        graph.add(plane_normal_prior(gk, up, config.floor_normal_sigma))
    else:
        graph.add(plane_normal_prior(gk, np.asarray(n), 0.2))
    graph.add(custom_factor([gk], 1, (3,), _plane_height_prior(gk, d, 0.5), "floor height prior"))
    return gk


def floor_keypoints(names) -> tuple[np.ndarray, int]:
    """The layout keypoints of the floor block: the soles first, then the other foot keypoints
    (ankles: penetration only); (indices (M,), number of soles)."""
    sole, feet = sole_keypoints(names or ()), foot_keypoints(names or ())
    if not len(feet):
        return np.zeros(0, np.int64), 0
    return np.concatenate([sole, np.setdiff1d(feet, sole)]), len(sole)


def floor_contact_weights(probs, sel, n_sole: int, config) -> np.ndarray:
    """Contact weights (M,) of the floor block's keypoints ``sel`` from one frame's contact
    probabilities ``probs`` (K,) of the layout (None or NaN = unknown): the soles' probabilities
    where ≥ ``contact_threshold`` (``contact`` on), else 0 (penetration only)."""
    w = np.zeros(len(sel))
    if probs is not None and config.contact:
        p = np.nan_to_num(np.asarray(probs, dtype=np.float64)[sel[:n_sole]], nan=0.0)
        w[:n_sole] = np.where(p >= config.contact_threshold, p, 0.0)
    return w


def floor_contact_block(model, layout: str, h: int, t: int, keys, active, B: int, plane_key: int, weights,
                        detected: bool, config, evaluator=None):
    """Person h's floor block of frame t (:class:`factors.plane.PlaneContactBlock` over ``keys`` =
    root, θ, β and the plane: sole heights 0 weighted by ``weights``, penetration of every foot
    keypoint), or None when the frame has neither a detection nor a planted sole. ``evaluator``:
    the points' geometry (:func:`floor_keypoints` order) when not this module's forward kinematics."""
    w = np.asarray(weights, dtype=np.float64)
    if not len(w) or (not detected and not w.any()):
        return None
    sel, _ = floor_keypoints(LAYOUTS.get(layout))
    if evaluator is None:
        points = WorldPoints(model, layout, list(keys)[:3], active, sel)

        def evaluator(values, jacobians):
            p, J = points(values, jacobians)
            return p[0], (None if J is None else J[0])
    ev = evaluator
    return PlaneContactBlock(list(keys), [6, len(active), B], ev, plane_key, w, config.plane_contact_sigma,
                             config.penetration_sigma, name=f"floor contact person {h} frame {t}")


def _add_head_cameras(graph, values, session, model, config, frames, cam_key, shape_key, active, units, out):
    """Per worn camera: the offset E = ``K.head_camera(i)`` (initialised as the mean of G⁻¹·C over
    the frames, a weak prior σ 0.5 rad / 0.5 m keeps it determined if the wearer is never seen) and a
    :class:`factors.head_camera.HeadCameraFactor` per frame the wearer is in the graph. A body model
    without a ``head`` joint gets no tie (a warning)."""
    worn = [(i, session.person_index(c.worn_by)) for i, c in enumerate(session.cameras)
            if c.worn_by is not None and not session.static[i]]
    if not worn:
        return
    names = list(model.joint_names)
    if "head" not in names:
        warnings.warn(f"body model {getattr(model, 'name', model)!r} has no 'head' joint: worn cameras are not "
                      "tied to their wearers", stacklevel=3)
        return
    head, n_theta, B = names.index("head"), 3 * (len(names) - 1), model.n_betas
    kernel = lambda b: prepare_body(model, "joints", b)  # noqa: E731
    for i, h in worn:
        ts = [int(t) for t in frames if values.exists(K.root(h, t)) and values.exists(cam_key(i, t))]
        if not ts:
            continue
        theta = expand_theta(np.stack([values.atVector(K.theta(h, t)) for t in ts]), active, n_theta)
        roots = np.stack([values.atPose3(K.root(h, t)).matrix() for t in ts])
        fk = forward_kinematics(model, roots, theta, values.atVector(shape_key(h, ts[0])))
        G = np.tile(np.eye(4), (len(ts), 1, 1))
        G[:, :3, :3], G[:, :3, 3] = fk.rotations[:, head], fk.joints[:, head]
        cams = np.stack([values.atPose3(cam_key(i, t)).matrix() for t in ts])
        ek = K.head_camera(i)
        E0 = gtsam.Pose3(mean_offset(G, cams))
        values.insert(ek, E0)
        graph.add(gtsam.PriorFactorPose3(ek, E0, gtsam.noiseModel.Isotropic.Sigma(6, 0.5)))
        for t in ts:
            f = HeadCameraFactor([K.root(h, t), K.theta(h, t), shape_key(h, t), cam_key(i, t), ek], kernel, head,
                                 model.parents, active, n_theta, config.head_camera_sigma_rot,
                                 config.head_camera_sigma_trans, name=f"head camera {i} person {h} frame {t}")
            graph.add(f.factor(B, units))
        out.head_camera[i] = ek


def add_sources_and_scene(graph, values, session, world, config, frames, cam_key, out):
    """Sim(3) sources, camera-source and trajectory factors, gravity, depth scales and scene
    points (camera variables only; the online estimator's world component too); fills ``out``."""
    T = session.n_frames
    # ---------------------------------------------------------------- Sim(3) of the sources
    src_index = {fid: n for n, fid in enumerate(world.alignments)}
    for fid, al in world.alignments.items():
        R, t, s = al.gtsam_parts()
        values.insert(K.sim3(src_index[fid]), gtsam.Similarity3(gtsam.Rot3(R), t, s))
        out.sim3[fid] = K.sim3(src_index[fid])
    cam_fid = None
    for n, cam in enumerate(session.cameras):
        rec = cam.pose(world.camera_source)
        cam_fid = rec.frame
        S = K.sim3(src_index[rec.frame])
        if not rec.per_frame:
            graph.add(sim3_pose_factor(S, cam_key(n, 0), rec.w_T_c, rec.sigma_rot, rec.sigma_trans))
        else:
            kf = rec.frames if rec.frames is not None else np.arange(len(rec.w_T_c))
            for m, t in enumerate(kf):
                if t < T:
                    graph.add(sim3_pose_factor(S, cam_key(n, t), rec.w_T_c[m], rec.sigma_rot, rec.sigma_trans))
        if n in world.trajectories:
            traj = world.trajectories[n]
            tr_rec = next(p for p in cam.poses if p.per_frame and p.frames is None and p is not rec)
            St = K.sim3(src_index[tr_rec.frame])
            for t in frames[:-1]:
                rel = np.linalg.inv(traj[t]) @ traj[t + 1]
                graph.add(scaled_between_factor(St, cam_key(n, t), cam_key(n, t + 1), rel,
                                                config.trajectory_step * tr_rec.sigma_rot,
                                                config.trajectory_step * tr_rec.sigma_trans))
            # rotation and origin of a trajectory frame enter no factor: hold them
            graph.add(gtsam.PriorFactorSimilarity3(St, values.atSimilarity3(St),
                                                   gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.ones(6), 10.0])))
    S0 = K.sim3(src_index[cam_fid])
    graph.add(gtsam.PriorFactorSimilarity3(S0, values.atSimilarity3(S0), gtsam.noiseModel.Diagonal.Sigmas(
        np.r_[np.full(3, config.gauge_sigma_rot), np.full(3, config.gauge_sigma_trans), config.gauge_sigma_logs])))
    if config.gravity:
        _add_gravity(graph, session, frames, cam_key)
    if config.scene and world.scene is not None:
        _add_scene(graph, values, session, world, config, frames, cam_key, out)


def gravity_factor(cam_key: int, gravity_c, sigma: float | None) -> gtsam.AttitudeFactorPose3:
    """IMU gravity ``gravity_c`` (3,) (camera frame, pointing down) of the camera ``cam_key``:
    world −z seen along it, σ ``sigma`` rad (1° when not stated)."""
    g = np.asarray(gravity_c, dtype=np.float64)
    noise = gtsam.noiseModel.Isotropic.Sigma(2, float(sigma or np.radians(1.0)))
    return gtsam.AttitudeFactorPose3(cam_key, gtsam.Unit3(np.array([0.0, 0.0, -1.0])), noise,
                                     gtsam.Unit3(g / np.linalg.norm(g)))


def mean_gravity(gravity) -> np.ndarray | None:
    """A static camera's gravity: the mean of its readings (3,) or (T,3) (NaN rows: no reading),
    or None without any."""
    if gravity is None:
        return None
    g = np.atleast_2d(np.asarray(gravity, dtype=np.float64))
    ok = np.isfinite(g).all(1)
    return g[ok].mean(0) if ok.any() else None


def _add_gravity(graph, session, frames, cam_key):
    """An attitude factor per camera with IMU gravity (a static camera's readings averaged,
    frames without a reading skipped), σ the camera's stated ``gravity_sigma``."""
    for i, cam in enumerate(session.cameras):
        if cam.gravity is None:
            continue
        if session.static[i]:
            m = mean_gravity(cam.gravity)
            if m is not None:
                graph.add(gravity_factor(cam_key(i, 0), m, cam.gravity_sigma))
            continue
        g = np.atleast_2d(np.asarray(cam.gravity, dtype=np.float64))
        ok = np.isfinite(g).all(1)  # NaN: no IMU reading in that frame
        for t in frames:
            r = 0 if len(g) == 1 else int(t)
            if r < len(g) and ok[r]:
                graph.add(gravity_factor(cam_key(i, t), g[r], cam.gravity_sigma))


def _add_scene(graph, values, session, world, config, frames, cam_key, out):
    """Depth-view log-scales with their priors, and the scene points with their log-depth and
    projection factors (patches of ``frames`` only); fills ``out``."""
    scene = world.scene
    frame_set = set(int(t) for t in frames)
    view_key = {}
    for v, (s_idx, i, t) in enumerate(scene.views):
        src = session.depth[s_idx]
        if src.scale_known and config.depth_scale == "global":
            k = K.depth_scale(s_idx, 0)
            view_key[v] = k
            if not values.exists(k):
                values.insert(k, np.zeros(1))
                graph.add(gtsam.PriorFactorVector(k, np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(1, src.rel_error)))
        else:
            k = K.depth_scale(s_idx, int(t))
            view_key[v] = k
            if not values.exists(k):
                n = int(np.where(src.frames == t)[0][0])
                a0 = np.log(world.depth_scale[s_idx][n])
                values.insert(k, np.array([a0]))
                sig = src.rel_error if src.scale_known else config.unknown_scale_sigma
                graph.add(gtsam.PriorFactorVector(k, np.array([a0]), gtsam.noiseModel.Isotropic.Sigma(1, sig)))
        out.depth_scale[(s_idx, int(t))] = k
    used = np.zeros(len(scene.points), bool)
    projected = set()
    for m in range(len(scene.view)):
        v, j = int(scene.view[m]), int(scene.point[m])
        s_idx, i, t = scene.views[v]
        if t not in frame_set:
            continue
        lk = K.point(j)
        if not values.exists(lk):
            values.insert(lk, gtsam.Point3(*scene.points[j]))
        used[j] = True
        graph.add(log_depth_factor(cam_key(i, t), view_key[v], lk, float(scene.centroid[m, 2]),
                                   config.scene_sigma_depth))
        if (i, t, j) not in projected:
            projected.add((i, t, j))
            intr = session.cameras[i].intrinsics
            noise = gtsam.noiseModel.Isotropic.Sigma(2, config.scene_sigma_px)
            z = gtsam.Point2(*scene.pixel[m])
            if intr.dist[4] != 0:  # gtsam's Cal3DS2 has no k3: the depth factor alone
                continue
            if np.any(np.asarray(intr.dist) != 0):
                cal = gtsam.Cal3DS2(intr.fx, intr.fy, 0.0, intr.cx, intr.cy, *intr.dist[:4])
                graph.add(gtsam.GenericProjectionFactorCal3DS2(z, noise, cam_key(i, t), lk, cal))
            else:
                cal = gtsam.Cal3_S2(intr.fx, intr.fy, 0.0, intr.cx, intr.cy)
                graph.add(gtsam.GenericProjectionFactorCal3_S2(z, noise, cam_key(i, t), lk, cal))
    out.point_keys = [K.point(j) for j in np.where(used)[0]]

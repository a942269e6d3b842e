"""From a Session and a config to a gtsam graph, initial values and the key map.

Variables (keys from :mod:`trophies_graph.graph.keys`): per person h and frame t a root pose
``x(h,t)`` (Pose3, canonical root frame → world) and joint rotations ``q(h,t)`` (69-vector,
rad); per person one shape ``b(h)`` (or one per frame with ``per_frame``); per static camera a
pose ``c(i)`` (``w_T_c``) unless cameras are frozen; ``per_frame`` gives every frame its own
shape ``b(h,t)``, freezes the cameras at their initial poses and drops the temporal terms, so
frames are independent problems (the HSfM-style per-frame baseline).

Factor groups (each switchable in :class:`ProblemConfig`):

- keypoints (always): one :class:`factors.reprojection.ReprojectionBlock` per (person, frame) over all
  cameras, weights = detector confidence, pixel σ ``sigma_px``, robust loss per keypoint;
- temporal: constant-velocity priors on roots (``pose_second_difference``; uncalibrated: the
  translation in units of the world's scale, ``graph.contact.source_units``, so it cannot pull
  the metric scale) and on θ (native linear second differences);
- contact: planted feet do not slide — foot keypoints whose contact probability (session) is
  high in two consecutive frames keep their world position (``graph.contact``);
- priors: β ~ N(0, σ_β² I); θ ~ N(0, diag σ_θ²) (keeps unobservable twists well posed: tight on
  the hinge joints' off-axis components); θ ~ N(θ_reg, σ_reg²) from the session's per-view
  body regressor (``body_init``: mean over views, stated σ / √views; ``body_prior``) — what
  keeps a person seen by one or two close views from bending limbs along the rays — and
  β ~ N(β_reg, σ_reg²) from the same regressor when it speaks of this body model (mean over views
  and frames, σ / √views: the body's size, hence a metric scale cue); hinge limits against knee and elbow hyperextension; a
  weak prior on every root at its initial value (σ 0.5 m / 0.5 rad) so a frame nobody sees stays
  determined; camera priors from the session's pose source with its stated σ (the gauge:
  the rig fixes the world frame, metric).

Nothing here is a stub: every group is exercised by the tests with a Gauss–Newton step
(which, unlike LM, fails on an indeterminate system).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

from factors.limits import hinge
from factors.reprojection import ReprojectionBlock
from factors.smoothness import pose_second_difference, vector_second_difference
from trophies_graph.body.kinematics import active_theta
from trophies_graph.body.model import SMPL24_JOINTS, BodyModel
from trophies_graph.errors import InputError
from trophies_graph.graph import keys as K
from trophies_graph.graph.contact import BodySize, source_units, stationary_contact_blocks
from trophies_graph.graph.projector import PersonProjector
from trophies_graph.graph.world import add_world, camera_key_fn

N_THETA = 69


def _theta_sigmas() -> np.ndarray:
    """Prior σ (rad) of each θ component: loose on ball joints, tight off-axis on hinges."""
    s = np.full((23, 3), 0.8)
    idx = {n: i - 1 for i, n in enumerate(SMPL24_JOINTS) if i > 0}
    for side in ("left", "right"):
        s[idx[f"{side}_knee"], 1:] = 0.08      # knee: flexion about x only
        s[idx[f"{side}_elbow"], [0, 2]] = 0.15  # elbow: flexion about y only
        s[idx[f"{side}_foot"]] = 0.3
        s[idx[f"{side}_hand"]] = 0.4
        s[idx[f"{side}_collar"]] = 0.3
        s[idx[f"{side}_wrist"]] = 0.6
    for n in ("spine1", "spine2", "spine3", "neck"):
        s[idx[n]] = 0.4
    return s.reshape(-1)


def _theta_smoothing_sigmas() -> np.ndarray:
    """Constant-velocity σ (rad/frame²) per θ component: legs swing fast in gait (0.03), the
    rest of the body moves more slowly (0.005; arm swing at walking pace is ≈ 0.006)."""
    s = np.full((23, 3), 0.005)
    for i, n in enumerate(SMPL24_JOINTS[1:]):
        if n.endswith(("_hip", "_knee", "_ankle")):
            s[i] = 0.03
    return s.reshape(-1)


def _hinge_spec():
    """(index, sign, bound): knee flexion θx ≥ 0; elbow flexion −θy ≥ 0 (left), θy ≥ 0 (right)."""
    idx = {n: i - 1 for i, n in enumerate(SMPL24_JOINTS) if i > 0}
    index, sign = [], []
    for side, s_el in (("left", -1.0), ("right", 1.0)):
        index += [3 * idx[f"{side}_knee"] + 0, 3 * idx[f"{side}_elbow"] + 1]
        sign += [1.0, s_el]
    return np.array(index), np.array(sign), np.full(len(index), -0.05)


def reduced_hinge_spec(active: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hinge limits of :func:`_hinge_spec` on the reduced θ vector (entries ``active``):
    (index into the reduced vector, sign, bound rad); limits on inactive entries are dropped."""
    h_index, h_sign, h_bound = _hinge_spec()
    pos = {int(a): n for n, a in enumerate(active)}
    keep = [n for n, a in enumerate(h_index) if int(a) in pos]
    return (np.array([pos[int(h_index[n])] for n in keep], dtype=np.int64), h_sign[keep], h_bound[keep])


def regressed_theta(session):
    """(mean θ (H,T,69), σ (H,T) rad; 0 = no estimate) of the session's per-view body
    regressor (``session.body_init``): the mean over the views that have one, σ = the stated
    per-view σ / √views (independent views), or None without body_init."""
    bi = session.body_init
    if bi is None:
        return None
    ok = bi.present  # (C, T, H)
    n = ok.sum(0)
    th = np.where(ok[..., None], bi.theta, 0.0).sum(0) / np.maximum(n, 1)[..., None]
    var = np.where(ok, bi.theta_sigma, 0.0) ** 2
    sig = np.sqrt(var.sum(0) / np.maximum(n, 1) ** 2)
    return np.transpose(th, (1, 0, 2)), np.where(n > 0, sig, 0.0).T


def regressed_shape(session, model) -> dict | None:
    """h → (mean β (B,), σ) of the session's body regressor for people of ``model``: the mean
    over every view and frame, σ = the stated per-view σ / √(views per frame) — views are
    independent, frames of one person are not (a regressor's shape error persists over time)."""
    bi = session.body_init
    if bi is None or bi.model != model.name or bi.betas.shape[-1] != model.n_betas:
        return None
    out = {}
    for h in range(bi.betas.shape[2]):
        ok = bi.present[:, :, h]
        if not ok.any():
            continue
        views = max(1.0, float(np.mean(ok.sum(0)[ok.any(0)])))
        out[h] = (bi.betas[:, :, h][ok].mean(0), float(np.median(bi.betas_sigma[:, :, h][ok])) / np.sqrt(views))
    return out


@dataclass
class ProblemConfig:
    """What the graph contains. Units: pixels, metres, radians (per frame² for the smoothness σ)."""

    temporal: bool = True
    contact: bool = True               # planted feet do not slide (session contact probabilities)
    contact_sigma: float = 0.005       # m/frame
    contact_threshold: float = 0.5
    per_frame: bool = False            # frames independent: own shape, cameras frozen, no temporal
    cameras: str = "variable"          # "variable" | "frozen"
    camera_source: str = "rig"
    sigma_px: float = 2.0
    loss: str = "geman_mcclure"
    loss_c: float = 3.0                # in units of σ_px (whitened)
    smooth_root_rot: float = 0.005
    smooth_root_trans: float = 0.005   # m/frame²; much tighter and the prior pulls the scale down
    smooth_theta: np.ndarray = field(default_factory=_theta_smoothing_sigmas)
    shape_sigma: float = 1.0
    root_prior_rot: float = 0.5
    root_prior_trans: float = 0.5
    joint_limits: bool = True
    body_prior: bool = True            # θ prior from the session's body regressor (body_init)
    theta_sigmas: np.ndarray = field(default_factory=_theta_sigmas)
    # alignment stage (cameras from an up-to-scale source; see graph.world)
    gravity: bool = True               # IMU attitude factors, floor normal tied to up
    scene: bool = True                 # scene points + depth factors (session depth sources)
    plane: bool = True                 # floor plane: sole contact, penetration
    depth_scale: str = "global"        # metric depth: one scale per source (video) | "per_frame"
    scene_sigma_px: float = 12.0       # patch mean pixel vs the point's projection
    scene_sigma_depth: float = 0.03    # relative depth error of a patch (a patch is not a point)
    unknown_scale_sigma: float = 1.0   # log-scale prior of unknown-scale views (pointmaps)
    floor_normal_sigma: float = 0.005  # rad: floor normal vs up
    plane_contact_sigma: float = 0.01  # m: sole keypoint height when in contact
    penetration_sigma: float = 0.005   # m
    trajectory_step: float = 0.1      # SLAM relative-pose σ ÷ its stated per-pose σ
    head_camera: bool = True           # a worn camera tied to its wearer's head (one offset each)
    head_camera_sigma_rot: float = 0.02   # rad: the headset's wobble about its fixed offset
    head_camera_sigma_trans: float = 0.01  # m
    gauge_sigma_rot: float = 0.3       # weak prior on the camera source's Sim(3) (the gauge)
    gauge_sigma_trans: float = 1.0
    gauge_sigma_logs: float = 1.0

    def __post_init__(self):
        if self.cameras not in ("variable", "frozen"):
            raise InputError(f"config cameras: 'variable' or 'frozen', got {self.cameras!r}")
        if self.depth_scale not in ("global", "per_frame"):
            raise InputError(f"config depth_scale: 'global' or 'per_frame', got {self.depth_scale!r}")
        if self.per_frame:
            self.temporal = False
            self.contact = False
            self.cameras = "frozen"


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
        out = np.zeros(reduced.shape[:-1] + (N_THETA,))
        out[..., self.active] = reduced
        return out


def build_problem(session, model: BodyModel, w_T_c0: np.ndarray, people_init: dict, config: ProblemConfig,
                  camera_sigmas: tuple[float, float] = (0.026, 0.075), frames=None,
                  camera_prior: np.ndarray | None = None, world=None) -> Problem:
    """Graph + initial values for ``session`` (all frames, or the session frame indices ``frames``).

    ``w_T_c0`` (C,4,4): initial static camera poses (world). ``camera_prior`` (C,4,4): the
    measured poses the camera prior is centred on (default ``w_T_c0``), with ``camera_sigmas``
    (rotation rad, translation m). ``people_init``: h → dict with ``w_T_root`` (T,4,4),
    ``theta`` (T,69), ``betas`` (B,) or (T,B).

    ``world`` (:class:`trophies_graph.graph.align.WorldInit`): cameras from an up-to-scale
    source; then ``w_T_c0`` is (T,C,4,4), there is no camera prior and the alignment-stage groups
    of :mod:`trophies_graph.graph.world` are added (moving cameras: one pose per frame).

    The θ variables hold only the entries that move some keypoint of the session's layout
    (``active_theta``); the others would be held at their prior mean (0) by priors alone, so
    leaving them out gives the same optimum with a smaller system to eliminate.
    """
    if world is None and not np.all(session.static):
        raise InputError("moving cameras need the alignment stage: give a per-frame camera source "
                         "(e.g. camera_source='dust3r' with SLAM trajectories)")
    T, C, B = session.n_frames, session.n_cameras, model.n_betas
    w_T_c0 = np.asarray(w_T_c0)
    if world is not None and w_T_c0.ndim == 3:
        w_T_c0 = np.repeat(w_T_c0[None], T, axis=0)
    camera_prior = np.asarray(w_T_c0 if camera_prior is None else camera_prior)
    intr = [cam.intrinsics for cam in session.cameras]
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    frames = np.arange(T) if frames is None else np.asarray(frames, dtype=np.int64)
    if config.temporal and len(frames) != T:
        raise InputError("temporal terms need every frame of the session in one problem")
    variable_cams = config.cameras == "variable"
    per_frame = config.per_frame
    active = active_theta(model, session.layout)
    A = len(active)
    cam_key = camera_key_fn(session)
    if variable_cams and world is None:
        s_rot, s_tr = camera_sigmas
        cam_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([s_rot] * 3 + [s_tr] * 3))
        for i in range(C):
            values.insert(K.camera(i), gtsam.Pose3(np.asarray(w_T_c0[i])))
            graph.add(gtsam.PriorFactorPose3(K.camera(i), gtsam.Pose3(camera_prior[i]), cam_noise))
    elif variable_cams:
        for i in range(C):
            for t in (frames[:1] if session.static[i] else frames):
                values.insert(cam_key(i, t), gtsam.Pose3(np.asarray(w_T_c0[t, i])))
    theta_prior = gtsam.noiseModel.Diagonal.Sigmas(config.theta_sigmas[active])
    root_prior = gtsam.noiseModel.Diagonal.Sigmas(
        np.array([config.root_prior_rot] * 3 + [config.root_prior_trans] * 3))
    shape_noise = gtsam.noiseModel.Isotropic.Sigma(B, config.shape_sigma)
    h_index, h_sign, h_bound = reduced_hinge_spec(active)
    smooth_theta = np.broadcast_to(config.smooth_theta, (N_THETA,))[active]
    shape_key = (lambda h, t: K.shape(h, t)) if per_frame else (lambda h, t: K.shape(h))
    regressed = regressed_theta(session) if config.body_prior else None
    reg_shape = regressed_shape(session, model) if config.body_prior and not per_frame else None
    blocks, projectors = {}, {}
    # metric "less motion" residuals in units of the world's scale (graph.contact docstring)
    body_units = BodySize(model)
    world_units = None
    if world is not None and variable_cams:
        fid = world.cameras_frame
        world_units = source_units(K.sim3(list(world.alignments).index(fid)), world.alignments[fid].scale)
    for h, init in people_init.items():
        betas = np.asarray(init["betas"], dtype=np.float64)
        for t in (frames if per_frame else frames[:1]):
            b = betas[t] if betas.ndim == 2 else (betas if per_frame or betas.ndim == 1 else betas.mean(0))
            values.insert(shape_key(h, t), b)
            graph.add(gtsam.PriorFactorVector(shape_key(h, t), np.zeros(B), shape_noise))
            if reg_shape is not None and h in reg_shape:
                mean, sig = reg_shape[h]
                graph.add(gtsam.PriorFactorVector(shape_key(h, t), mean, gtsam.noiseModel.Isotropic.Sigma(B, sig)))
        for t in frames:
            root = gtsam.Pose3(np.asarray(init["w_T_root"][t]))
            values.insert(K.root(h, t), root)
            values.insert(K.theta(h, t), np.asarray(init["theta"][t], dtype=np.float64)[active])
            graph.add(gtsam.PriorFactorPose3(K.root(h, t), root, root_prior))
            graph.add(gtsam.PriorFactorVector(K.theta(h, t), np.zeros(A), theta_prior))
            if regressed is not None and regressed[1][h, t] > 0:
                graph.add(gtsam.PriorFactorVector(K.theta(h, t), regressed[0][h, t][active],
                                                  gtsam.noiseModel.Isotropic.Sigma(A, regressed[1][h, t])))
            if config.joint_limits and len(h_index):
                graph.add(hinge(K.theta(h, t), A, h_index, h_sign, h_bound, 0.02))
        if config.temporal:
            for t in frames[1:-1]:
                graph.add(pose_second_difference(K.root(h, t - 1), K.root(h, t), K.root(h, t + 1),
                                                 config.smooth_root_rot, config.smooth_root_trans,
                                                 units=world_units))
                graph.add(vector_second_difference(K.theta(h, t - 1), K.theta(h, t), K.theta(h, t + 1),
                                                   smooth_theta, A))
        if config.contact and len(frames) > 1:
            for block in stationary_contact_blocks(
                    session, model, h, frames, active, lambda t, h=h: (K.root(h, t), K.theta(h, t), shape_key(h, t)),
                    B, config.contact_threshold, config.contact_sigma):
                graph.add(block.factor(world_units or body_units.units(block.keys[-1])))
        proj = PersonProjector(
            model, session.layout, intr, frames, active,
            root_key=lambda t, h=h: K.root(h, t), theta_key=lambda t, h=h: K.theta(h, t),
            shape_key=lambda t, h=h: shape_key(h, t),
            camera_keys=(lambda t: [cam_key(i, t) for i in range(C)]) if variable_cams else None,
            fixed_w_T_c=None if variable_cams else np.asarray(w_T_c0), per_frame_shape=per_frame)
        projectors[h] = proj
        uv, conf = session.uv[:, :, h], session.conf[:, :, h]  # (C, T, K, 2), (C, T, K)
        for t in frames:
            z, w = uv[:, t], conf[:, t]
            if not np.isfinite(z).any():
                continue  # nobody seen in this frame: the priors (and smoothness) carry it
            keys = [K.root(h, t), K.theta(h, t), shape_key(h, t)]
            dims = [6, A, B]
            if variable_cams:
                keys += [cam_key(i, t) for i in range(C)]
                dims += [6] * C
            block = ReprojectionBlock(keys, dims, proj, int(t), z, w, config.sigma_px, config.loss,
                                      config.loss_c, name=f"keypoints person {h} frame {t}")
            blocks[(h, int(t))] = block
            graph.add(block.factor())
    world_keys = None
    if world is not None and not per_frame:
        world_keys = add_world(graph, values, session, model, world, config, frames, shape_key, active,
                               world_units)
    return Problem(graph, values, config, frames, list(people_init), blocks, projectors,
                   np.asarray(w_T_c0), active, world_keys)

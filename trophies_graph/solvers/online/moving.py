"""Moving cameras in the stream (head-mounted, SLAM-tracked): one pose variable per camera and frame.

Camera i in frame t is ``c(i,t)`` = ``K.camera(i, t)`` (``w_T_c``), in a component of iSAM2 of its
own (the cameras of a frame and the next), never in a body's clique:

- **SLAM**: c(i,t−1)⁻¹·c(i,t) = the trajectory's relative pose (R_rel, s_i·t_rel) with its
  scale s_i = e^λ_i a variable (``K.trajectory_scale(i)``, from the warm-up's alignment stage, a
  weak prior σ_λ = 1 there), σ = ``trajectory_step`` × the trajectory's stated σ (the batch's
  ``factors.alignment.scaled_between_factor``, linearised at the variables' linearisation
  points into a HessianFactor on (λ_i, c(i,t−1), c(i,t)): a scale fixed after the warm-up walks
  every camera off by its error times the distance walked);
- **gravity**: the frame's IMU reading, ``AttitudeFactorPose3`` (σ the camera's ``gravity_sigma``);
- **keyframes** of the camera source (DUSt3R): its pose through the warm-up's Sim(3) of that
  source, σ the source's (translation × the Sim(3)'s scale): ``PriorFactorPose3``;
- **the people**: each person-frame's camera information over the frame's C cameras (its body
  marginalised, the Schur complement of its keypoints and, for a wearer, its head tie), one
  HessianFactor per frame at the predicted cameras.

The bodies see the predicted cameras — the last estimate moved by the SLAM relative pose — as
constants: their keypoint blocks, and a wearer's head tie r = Log(E⁻¹·G⁻¹·C) (E the warm-up's
head-to-camera offset, G the head joint's pose) as a HessianFactor on (root, θ).

**Tracking lost** (a NaN SLAM pose for t−1 or t): no SLAM factor; the prediction is constant
velocity and a weak tie (σ ``LOST_SIGMA`` per frame) holds c(t) near c(t−1); the camera then follows its
wearer's head and the people it sees; its own detections leave the bodies' blocks (they would
pull them towards a camera that is only predicted) but inform the camera. A warning names the
camera and the frame, another when tracking is back.
"""

from __future__ import annotations

import dataclasses
import logging

import gtsam
import numpy as np

from factors.alignment import scaled_between_factor
from factors.head_camera import HeadCameraFactor, mean_offset
from trophies_graph import keys as K
from trophies_graph.errors import InputError
from trophies_graph.solvers.online.frames import hessian_factor

log = logging.getLogger(__name__)

#: (rad, m) per frame: how far a camera whose tracking is lost may move from constant velocity.
LOST_SIGMA = (0.05, 0.05)


def window_cameras(cameras, t0: int, n: int, slam, gravity, people) -> tuple:
    """The CameraInfo records of frames ``t0 … t0+n−1`` as a session of n frames of ``people``
    would hold them: per-frame trajectories (``slam`` (n,C,4,4) of the streamed poses), the camera
    source's keyframes in the window (re-indexed), gravity ``gravity`` (n,C,3) (NaN rows: none),
    no wearer who is not one of ``people``."""
    out = []
    for i, cam in enumerate(cameras):
        if cam.static:
            out.append(cam)
            continue
        if cam.worn_by is not None and cam.worn_by not in people:
            cam = dataclasses.replace(cam, worn_by=None)
        poses = []
        for p in cam.poses:
            if p.frames is None:   # a per-frame trajectory: the streamed poses
                poses.append(dataclasses.replace(p, w_T_c=np.ascontiguousarray(slam[:, i])))
            else:
                keep = (p.frames >= t0) & (p.frames < t0 + n)
                if keep.any():
                    poses.append(dataclasses.replace(p, w_T_c=p.w_T_c[keep], frames=p.frames[keep] - t0))
        g = None if cam.gravity is None else np.ascontiguousarray(gravity[:, i])
        out.append(dataclasses.replace(cam, poses=tuple(poses), gravity=g,
                                       gravity_sigma=cam.gravity_sigma if g is not None else None))
    return tuple(out)


def window_depth(depth, cameras, t0: int, n: int) -> tuple:
    """The depth sources' views of frames t0 … t0+n−1, re-indexed to the window (sources of
    cameras not in ``cameras`` or without a view in it are left out)."""
    names = {c.name for c in cameras}
    out = []
    for d in depth:
        keep = (d.frames >= t0) & (d.frames < t0 + n)
        if d.camera in names and keep.any():
            out.append(dataclasses.replace(d, frames=d.frames[keep] - t0, values=d.values[keep], conf=d.conf[keep]))
    return tuple(out)


def frame_inputs(cameras, t: int) -> tuple[np.ndarray, np.ndarray]:
    """(slam (C,4,4), gravity (C,3)) of frame t from the cameras' records (NaN where none): the
    per-frame trajectory of each moving camera and its IMU gravity."""
    C = len(cameras)
    slam, grav = np.full((C, 4, 4), np.nan), np.full((C, 3), np.nan)
    for i, cam in enumerate(cameras):
        if cam.static:
            continue
        traj = [p for p in cam.poses if p.per_frame and p.frames is None]
        if traj and t < len(traj[-1].w_T_c):
            slam[i] = traj[-1].w_T_c[t]
        if cam.gravity is not None:
            g = np.atleast_2d(cam.gravity)
            r = 0 if len(g) == 1 else t
            if r < len(g):
                grav[i] = g[r]
    return slam, grav


class MovingRig:
    """The moving cameras of an estimator: their per-frame factors, predictions and the head ties.

    ``cameras``: CameraInfo tuple (every camera moving); ``people``: person ids (wearers);
    ``model``: body model (its ``head`` joint); ``config``: the ProblemConfig (σ's)."""

    def __init__(self, cameras, people, model, config, active):
        if any(c.static for c in cameras):
            raise InputError("online estimation takes static cameras or moving ones, not both; the batch "
                             "solve handles a mixed rig")
        self.cameras, self.C, self.pc = tuple(cameras), len(cameras), config
        self.wearer = np.array([people.index(c.worn_by) if c.worn_by in people else -1 for c in cameras])
        self.worn = {int(h): i for i, h in enumerate(self.wearer) if h >= 0}   # person → camera
        names = list(model.joint_names)
        self.head = names.index("head") if "head" in names else None
        self.parents, self.active = model.parents, np.asarray(active)
        self.n_theta = 3 * (len(names) - 1)
        self.scale = np.ones(self.C)          # trajectory scale s_i (source units → m)
        self.offset = np.full((self.C, 4, 4), np.nan)      # head-to-camera offsets E_i (NaN: not known yet)
        self.src = None                       # (R (3,3), t (3,), s): the camera source's Sim(3)
        self.lost = np.zeros(self.C, bool)
        self._ties: dict = {}                 # person → (HeadCameraFactor, its body kernel)
        self._traj_sigma = []
        for cam in cameras:
            traj = [p for p in cam.poses if p.per_frame and p.frames is None]
            if not traj:
                raise InputError(f"moving camera {cam.name!r}: no per-frame trajectory (e.g. 'slam') to stream with")
            self._traj_sigma.append((traj[-1].sigma_rot, traj[-1].sigma_trans))

    # ------------------------------------------------------------------ warm-up result
    def start(self, scale, offset, src_R, src_t, src_s) -> None:
        self.scale = np.asarray(scale, dtype=np.float64)
        self.log_scale_lin = np.log(self.scale)     # the log-scale variables' linearisation point
        self.offset = np.asarray(offset, dtype=np.float64)
        self.src = (np.asarray(src_R, dtype=np.float64), np.asarray(src_t, dtype=np.float64),
                    float(np.asarray(src_s).reshape(-1)[0]))

    # ------------------------------------------------------------------ per frame
    def predict(self, slam_prev, slam, c1, c2) -> tuple[np.ndarray, np.ndarray]:
        """Cameras of frame t (C,4,4) from the returned ones of t−1 (``c1``) and t−2 (``c2``, or
        None): moved by the SLAM relative pose (metric with the current scales ``scale``), or at
        constant velocity where tracking is lost. Returns (cameras, the trajectories' relative
        poses in their own units (C,4,4), NaN where lost)."""
        out, rel = np.empty((self.C, 4, 4)), np.full((self.C, 4, 4), np.nan)
        for i in range(self.C):
            if np.isfinite(slam[i]).all() and np.isfinite(slam_prev[i]).all():
                rel[i] = np.linalg.inv(slam_prev[i]) @ slam[i]
                r = rel[i].copy()
                r[:3, 3] *= self.scale[i]
                out[i] = c1[i] @ r
            elif c2 is not None:
                out[i] = c1[i] @ (np.linalg.inv(c2[i]) @ c1[i])
                out[i][:3, :3] = gtsam.Rot3.ClosestTo(out[i][:3, :3]).matrix()
            else:
                out[i] = c1[i]
        return out, rel

    def track_status(self, t: int, rel) -> None:
        """Warn when a camera's tracking is lost or back (``rel`` NaN = lost)."""
        lost = ~np.isfinite(rel).all(axis=(1, 2))
        for i in np.flatnonzero(lost & ~self.lost):
            log.warning("online: camera %r: SLAM tracking lost at frame %d; it follows its wearer's head and the "
                        "people it sees", self.cameras[i].name, t)
        for i in np.flatnonzero(~lost & self.lost):
            log.warning("online: camera %r: SLAM tracking back at frame %d", self.cameras[i].name, t)
        self.lost = lost

    def camera_factors(self, t: int, slam_rel, gravity, lin_prev, lin, graph) -> None:
        """Frame t's camera factors (module docstring) except the people's information;
        ``slam_rel`` (C,4,4) the trajectories' relative poses t−1 → t in their own units (NaN:
        lost; None: no frame t−1), ``lin_prev`` / ``lin`` (C,4,4) the linearisation points of the
        cameras of t−1 and t."""
        pc = self.pc
        for i in range(self.C):
            k = K.camera(i, t)
            if slam_rel is not None:
                if np.isfinite(slam_rel[i]).all():
                    graph.add(self._scaled_between(i, t, slam_rel[i], lin_prev[i], lin[i]))
                else:
                    sig = np.array([LOST_SIGMA[0]] * 3 + [LOST_SIGMA[1]] * 3)
                    graph.add(gtsam.BetweenFactorPose3(K.camera(i, t - 1), k, gtsam.Pose3(),
                                                       gtsam.noiseModel.Diagonal.Sigmas(sig)))
            cam = self.cameras[i]
            if pc.gravity and cam.gravity is not None and np.isfinite(gravity[i]).all():
                noise = gtsam.noiseModel.Isotropic.Sigma(2, float(cam.gravity_sigma or np.radians(1.0)))
                graph.add(gtsam.AttitudeFactorPose3(k, gtsam.Unit3(np.array([0.0, 0.0, -1.0])), noise,
                                                    gtsam.Unit3(gravity[i] / np.linalg.norm(gravity[i]))))
            key = self.keyframe(i, t)
            if key is not None:
                graph.add(gtsam.PriorFactorPose3(k, gtsam.Pose3(key[0]), gtsam.noiseModel.Diagonal.Sigmas(key[1])))

    def _scaled_between(self, i: int, t: int, rel, c1, c2):
        """The SLAM relative pose of camera i, t−1 → t, linearised at (λ_i, c1, c2) as a
        LinearContainerFactor on (λ_i, c(i,t−1), c(i,t))."""
        s_rot, s_tr = self._traj_sigma[i]
        S, k1, k2, kl = K.sim3(0), K.camera(i, t - 1), K.camera(i, t), K.trajectory_scale(i)
        f = scaled_between_factor(S, k1, k2, rel, self.pc.trajectory_step * s_rot, self.pc.trajectory_step * s_tr)
        v = gtsam.Values()
        v.insert(S, gtsam.Similarity3(gtsam.Rot3(), np.zeros(3), float(np.exp(self.log_scale_lin[i]))))
        v.insert(k1, gtsam.Pose3(c1))
        v.insert(k2, gtsam.Pose3(c2))
        A, b = f.linearize(v).jacobian()
        A, b = np.asarray(A), np.asarray(b).reshape(-1)
        A = np.hstack([A[:, 6:7], A[:, 7:]])      # the Sim(3)'s log-scale column, then c1, c2
        point = gtsam.Values()
        point.insert(kl, np.array([self.log_scale_lin[i]]))
        point.insert(k1, gtsam.Pose3(c1))
        point.insert(k2, gtsam.Pose3(c2))
        G, g = A.T @ A, A.T @ b
        return gtsam.LinearContainerFactor(hessian_factor([kl, k1, k2], [1, 6, 6], G, g, float(b @ b)), point)

    def keyframe(self, i: int, t: int):
        """(world pose (4,4), σ (6,)) of camera i's camera-source keyframe at frame t, or None."""
        if self.src is None:
            return None
        R, tr, s = self.src
        for p in self.cameras[i].poses:
            if p.frames is None or not p.up_to_scale:
                continue
            m = np.flatnonzero(p.frames == t)
            if len(m):
                S = gtsam.Similarity3(gtsam.Rot3(R), tr, s)
                pose = S.transformFrom(gtsam.Pose3(p.w_T_c[m[0]])).matrix()
                return pose, np.array([p.sigma_rot] * 3 + [s * p.sigma_trans] * 3)
        return None

    # ------------------------------------------------------------------ head tie
    def learn_offset(self, h: int, heads, cams) -> None:
        """The offset of the camera person h wears, when the warm-up did not have it (h entered
        later): the mean of G⁻¹·C over the frames of its entry (head poses (L,4,4), the worn
        camera's poses (L,4,4))."""
        i = self.worn.get(int(h))
        if i is not None and not np.isfinite(self.offset[i]).all() and len(heads):
            self.offset[i] = mean_offset(heads, cams)

    def head_rows(self, h: int, t: int, kernel, point, cam: np.ndarray):
        """Person h's head tie to the camera it wears in frame t, at ``point`` (root, θ of h) and
        camera pose ``cam`` (4,4): whitened (J_body (6, 6+A), J_camera (6,6), r (6,)), or None
        (h wears no camera, or the model has no head)."""
        i = self.worn.get(int(h))
        if i is None or self.head is None or not self.pc.head_camera or not np.isfinite(self.offset[i]).all():
            return None
        f = self._ties.get(h)
        if f is None or f[1] is not kernel:   # one factor per wearer (and kernel), evaluated with its keys of frame t
            f = (HeadCameraFactor([K.root(h, 0), K.theta(h, 0), K.shape(h), K.camera(i, 0), K.head_camera(i)],
                                  lambda b: kernel, self.head, self.parents, self.active, self.n_theta,
                                  self.pc.head_camera_sigma_rot, self.pc.head_camera_sigma_trans), kernel)
            self._ties[h] = f
        f = f[0]
        v = gtsam.Values()
        v.insert(f.keys[0], point.atPose3(K.root(h, t)))
        v.insert(f.keys[1], point.atVector(K.theta(h, t)))
        v.insert(f.keys[2], np.zeros(1))
        v.insert(f.keys[3], gtsam.Pose3(cam))
        v.insert(f.keys[4], gtsam.Pose3(self.offset[i]))
        r, J = f.evaluate(v, True)
        return np.hstack([J[0], J[1]]), J[3], r, i


__all__ = ["LOST_SIGMA", "MovingRig", "frame_inputs", "window_cameras", "window_depth"]

"""The static cameras of the stream: the sets new frames use, and the periodic camera step.

With cameras "variable" the C static cameras are iSAM2 variables in a component of their own
(rig prior, the world's groups up to scale, camera steps: :mod:`.world`), never in a frame's
clique. Each person-frame's keypoint block treats the current camera set as constants (its body
factor in iSAM2) and also gives its camera information, the body marginalised: the Schur
complement (S, s, f) of the frame's terms over the cameras' right perturbations ξ (6C, and the
other global variables after them), cost ≈ ½(f − 2ξᵀs + ξᵀSξ). The root prior of a streamed
frame (a regulariser centred on the estimator's own prediction) is left out of it
(:meth:`.frames.FrameFactors.linear`), so a frame's information says nothing about moving the
whole world: S·V = 0 and Vᵀs = 0 for the rigid motions V of the world at the frame's cameras.

Every ``camera_every`` frames a camera step folds the information accumulated since the last one
into iSAM2 as one HessianFactor, re-expressed at the cameras' linearisation point in iSAM2 (the
warm-up's cameras: relinearisation is off, and restarts carry the component as it is) by
:func:`transport`, which maps those rigid motions exactly. With the identity instead (what a
``LinearContainerFactor`` made at the frames' cameras does when gtsam re-expresses it) every
frame linearised at cameras that have moved leaks information into them and the rig walks as a
whole (measured on real detections: 3.8° and 41 cm over 100 frames with a least-squares loss).
The new estimate becomes the set the following frames use (past frames keep the set they were
linearised with). With "frozen" the warm-up's cameras stay constants. Poses ``w_T_c`` (C,4,4);
tangent order [rotation, translation] per camera.
"""

from __future__ import annotations

import gtsam
import numpy as np

from trophies_graph import keys as K
from trophies_graph.solvers.online.frames import hessian_factor


def transport(S, s, f, at, to):
    """The quadratic ½(f − 2ξᵀs + ξᵀSξ) in the cameras' right perturbations ξ at ``at`` (C,4,4)
    re-expressed in those x at ``to``: ξ = ξ₀ + A·x per camera with ξ₀ = Log(at⁻¹·to) and
    A = Ad(at⁻¹·to) (at·Exp(ξ) = to·Exp(x) to first order). A maps the world's rigid motions at
    ``to`` onto those at ``at`` exactly (Ad(at⁻¹·to)·Ad(to⁻¹) = Ad(at⁻¹)), so information without
    any about them keeps none. Coordinates after the 6C cameras' (other global
    variables: vectors, or groups whose information the world's motion does not touch) are kept
    as they are. Returns (S', s', f')."""
    if at is to or np.array_equal(at, to):
        return S, s, f
    C, n = len(at), len(s)
    A = np.eye(n)
    xi0 = np.zeros(n)
    for i in range(C):
        D = gtsam.Pose3(at[i]).between(gtsam.Pose3(to[i]))
        A[6 * i:6 * i + 6, 6 * i:6 * i + 6] = D.AdjointMap()
        xi0[6 * i:6 * i + 6] = gtsam.Pose3.Logmap(D)
    Sx = S @ xi0
    return A.T @ S @ A, A.T @ (s - Sx), f - 2.0 * float(xi0 @ s) + float(xi0 @ Sx)


class CameraTrack:
    """``sets``: the camera estimates so far (index = camera step; frames record which they used);
    ``keys``: the C camera keys when the cameras are variables, else None; ``ref``: the cameras'
    linearisation point in iSAM2 (the first set)."""

    def __init__(self, C: int, variable: bool):
        self.C = C
        self.keys = [K.camera(i) for i in range(C)] if variable else None
        self.sets: list[np.ndarray] = []
        self.ref = None           # (C,4,4) where iSAM2 holds the camera information
        self.info = None          # accumulated (S, s, f) at the current set since the last step
        self.step_at = 0          # frame of the last step
        self.measured = self.noise = None   # the camera prior (centres (C,4,4), σ) of metric cameras
        self.prior_in = None      # the prior's quadratic in iSAM2 (at ref): its latest linearisation

    @property
    def current(self) -> np.ndarray:
        return self.sets[-1]

    @property
    def index(self) -> int:
        """Index of the current set (what a frame linearised now records)."""
        return len(self.sets) - 1

    def start(self, cams: np.ndarray, measured, sigmas, graph, values) -> None:
        """The first set (the warm-up's cameras); variables with the source's prior when variable
        (centres ``measured`` (C,4,4), σ ``sigmas`` = (rot, trans); ``measured`` None: up to
        scale, the world's Sim(3) factors tie them, :mod:`.world`). The prior is held as its
        linearisation at the current set, re-expressed at ``ref`` (:meth:`prior_at`) and brought
        up to date at every step: in effect the exact prior, as Gauss–Newton would relinearise it
        (iSAM2's relinearisation is off)."""
        self.sets = [np.ascontiguousarray(cams)]
        self.ref = self.sets[0]
        if self.keys is None:
            return
        for i, k in enumerate(self.keys):
            values.insert(k, gtsam.Pose3(cams[i]))
        if measured is None:
            return
        s_rot, s_tr = sigmas
        self.measured = np.asarray(measured, dtype=np.float64)
        self.noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([s_rot] * 3 + [s_tr] * 3))
        self.prior_in = self.prior_at(self.ref)
        graph.add(gtsam.LinearContainerFactor(hessian_factor(self.keys, [6] * self.C, *self.prior_in),
                                              self._point(self.ref)))

    def _point(self, cams) -> gtsam.Values:
        point = gtsam.Values()
        for i, k in enumerate(self.keys):
            point.insert(k, gtsam.Pose3(cams[i]))
        return point

    def prior_at(self, cams) -> tuple:
        """The camera prior ½Σ‖Log(m_i⁻¹·c_i)‖²_Σ linearised at ``cams`` (C,4,4) and re-expressed at
        ``ref``: (S (6C,6C), s (6C,), f)."""
        n = 6 * self.C
        S, s, f = np.zeros((n, n)), np.zeros(n), 0.0
        point = self._point(cams)
        for i, k in enumerate(self.keys):
            A, b = gtsam.PriorFactorPose3(k, gtsam.Pose3(self.measured[i]), self.noise).linearize(point).jacobian()
            A, b = np.asarray(A), np.asarray(b).reshape(-1)
            S[6 * i:6 * i + 6, 6 * i:6 * i + 6] = A.T @ A
            s[6 * i:6 * i + 6] = A.T @ b
            f += float(b @ b)
        return transport(S, s, f, cams, self.ref)

    def add(self, info) -> None:
        """Accumulate one frame's camera information (S, s, f), linearised at the current set
        (None: nothing)."""
        if info is None:
            return
        if self.info is None:
            self.info = [info[0].copy(), info[1].copy(), info[2]]
        else:
            self.info[0] += info[0]
            self.info[1] += info[1]
            self.info[2] += info[2]

    def step(self, smoother, t: int, force: bool = False, extra=None) -> bool:
        """Fold the information accumulated since the last step into the camera variables (one
        HessianFactor over the layout, re-expressed from the set the frames used to the cameras'
        linearisation point ``ref`` by :func:`transport`) and take their new estimate as the next
        set. ``extra`` = (keys, dims, point, factors): the other global variables whose
        information follows the cameras' in the accumulated (S, s, f) (shapes, world:
        :class:`.world.GlobalVariables`), at the values ``point``, and factors of theirs for the
        same update. Returns whether a step was taken."""
        self.step_at = t
        if self.info is None and not force:
            return False
        keys = list(self.keys or [])
        dims = [6] * len(keys)
        point = gtsam.Values()
        for i, k in enumerate(keys):
            point.insert(k, gtsam.Pose3(self.ref[i]))
        graph = gtsam.NonlinearFactorGraph()
        if extra is not None:
            keys, dims = keys + list(extra[0]), dims + list(extra[1])
            point.insert(extra[2])
            graph.push_back(extra[3])
        if self.info is not None:
            S, s, f = self.info
            if self.keys is not None:
                S, s, f = transport(S, s, f, self.current, self.ref)
            if self.prior_in is not None:   # the prior relinearised at the set the frames used
                new = self.prior_at(self.current)
                n = 6 * self.C
                S, s = S.copy(), s.copy()
                S[:n, :n] += new[0] - self.prior_in[0]
                s[:n] += new[1] - self.prior_in[1]
                f += new[2] - self.prior_in[2]
                self.prior_in = new
            graph.add(gtsam.LinearContainerFactor(hessian_factor(keys, dims, S, s, f), point))
        self.info = None
        smoother.update(graph, gtsam.Values(), full=True)
        if self.keys is not None:
            cams = np.stack([smoother.isam.calculateEstimatePose3(k).matrix() for k in self.keys])
            self.sets.append(np.ascontiguousarray(cams))
        return True

    def covariance(self, isam) -> np.ndarray:
        """(6C,6C) covariance of the current cameras in ``isam`` (right perturbations at its
        linearisation point, [rotation, translation] per camera; the other global variables
        marginalised)."""
        if self.keys is None:
            raise ValueError("the cameras are not variables")
        return np.asarray(isam.jointMarginalCovariance(self.keys).fullMatrix())


__all__ = ["CameraTrack", "transport"]

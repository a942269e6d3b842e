"""The static cameras of the stream: the sets new frames use, and the camera step.

With cameras "variable" the C static cameras are estimated beside iSAM2, never in a frame's
clique. Each person-frame's keypoint block treats the current camera set as constants (its
body factor in iSAM2) and also gives its camera information, the body marginalised: the Schur
complement (S, s, f) of the frame's keypoint terms over the cameras' right perturbations ξ (6C),
cost ≈ ½(f − 2ξᵀs + ξᵀSξ). The root prior (a regulariser centred on the estimator's own
prediction) is left out of it, so a frame's information says nothing about moving the whole
world: S·V = 0 and Vᵀs = 0 for the rigid motions V of the world at the frame's cameras.

:class:`CameraTrack` keeps every frame's information re-expressed at one reference point (the
warm-up's cameras) by :func:`transport`, which maps those rigid motions exactly; with the
identity instead (a ``LinearContainerFactor`` re-expressed by gtsam) every frame linearised at
cameras that have moved leaks information into them and the rig walks as a whole (measured on
real detections: 3.8° and 41 cm over 100 frames with a least-squares loss).

Every ``camera_every`` frames a camera step folds the frames since the last one into the sum
and solves the camera prior (the session source's poses and σ: exact, in every step and across
iSAM2's restarts, which do not touch the cameras) plus the summed information by Gauss–Newton;
the solution is the set the following frames use (past frames keep the set they were
linearised with). Poses ``w_T_c`` (C,4,4); tangent order [rotation, translation] per camera.
"""

from __future__ import annotations

import gtsam
import numpy as np

from trophies_graph import keys as K


def transport(S, s, f, at, to):
    """The quadratic ½(f − 2ξᵀs + ξᵀSξ) in the cameras' right perturbations ξ at ``at`` (C,4,4)
    re-expressed in those x at ``to``: ξ = ξ₀ + A·x per camera with ξ₀ = Log(at⁻¹·to) and
    A = Ad(at⁻¹·to). A maps the world's rigid motions at ``to`` onto those at ``at`` exactly
    (Ad(at⁻¹·to)·Ad(to⁻¹) = Ad(at⁻¹)), so information without any about them keeps none.
    Returns (S', s', f')."""
    if at is to or np.array_equal(at, to):
        return S, s, f
    C = len(at)
    A = np.zeros((6 * C, 6 * C))
    xi0 = np.zeros(6 * C)
    for i in range(C):
        D = gtsam.Pose3(at[i]).between(gtsam.Pose3(to[i]))
        A[6 * i:6 * i + 6, 6 * i:6 * i + 6] = D.AdjointMap()
        xi0[6 * i:6 * i + 6] = gtsam.Pose3.Logmap(D)
    Sx = S @ xi0
    return A.T @ S @ A, A.T @ (s - Sx), f - 2.0 * float(xi0 @ s) + float(xi0 @ Sx)


class CameraTrack:
    """``sets``: the camera estimates so far (index = camera step; frames record which they used);
    ``keys``: the C camera keys (labels of the cameras' Jacobian columns) when the cameras are
    variables, else None."""

    def __init__(self, C: int, variable: bool):
        self.C = C
        self.keys = [K.camera(i) for i in range(C)] if variable else None
        self.sets: list[np.ndarray] = []
        self.ref = None               # (C,4,4) the point the summed information is expressed at
        self.measured = None          # (C,4,4) the prior's centre
        self.sigmas = None            # (σ_rot rad, σ_trans m) of the prior
        self.pending = None           # information (S, s, f) at the current set since the last step
        self.total = None             # information (S, s, f) of the earlier frames, at ref
        self.hessian = None           # (6C,6C) information of the latest step's solution
        self.step_at = 0              # frame of the last step

    @property
    def current(self) -> np.ndarray:
        return self.sets[-1]

    @property
    def index(self) -> int:
        """Index of the current set (what a frame linearised now records)."""
        return len(self.sets) - 1

    def start(self, cams: np.ndarray, measured, sigmas) -> None:
        """The first set (the warm-up's cameras) and, when variable, the prior (centre
        ``measured`` (C,4,4), σ ``sigmas`` = (rot, trans))."""
        self.sets = [np.ascontiguousarray(cams)]
        self.ref = self.sets[0]
        if self.keys is None:
            return
        self.measured = np.asarray(measured, dtype=np.float64)
        self.sigmas = (float(sigmas[0]), float(sigmas[1]))
        n = 6 * self.C
        self.total = [np.zeros((n, n)), np.zeros(n), 0.0]

    def add(self, info) -> None:
        """Accumulate one frame's camera information (S, s, f), linearised at the current set
        (None: nothing)."""
        if info is None:
            return
        if self.pending is None:
            self.pending = [info[0].copy(), info[1].copy(), info[2]]
        else:
            self.pending[0] += info[0]
            self.pending[1] += info[1]
            self.pending[2] += info[2]

    def step(self, t: int, force: bool = False, iterations: int = 3) -> bool:
        """Fold the information accumulated since the last step into the sum (re-expressed at
        ``ref``), solve prior + sum for the cameras (Gauss–Newton from the current set) and take
        the solution as the next set. Returns whether a step was taken."""
        self.step_at = t
        if self.keys is None or (self.pending is None and not force):
            return False
        if self.pending is not None:
            S, s, f = transport(*self.pending, self.current, self.ref)
            self.total = [self.total[0] + S, self.total[1] + s, self.total[2] + f]
            self.pending = None
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([self.sigmas[0]] * 3 + [self.sigmas[1]] * 3))
        cams = self.current.copy()
        for _ in range(iterations):
            H, g, _ = transport(*self.total, self.ref, cams)
            H, g = H.copy(), g.copy()
            point = gtsam.Values()
            for i, k in enumerate(self.keys):
                point.insert(k, gtsam.Pose3(cams[i]))
            for i, k in enumerate(self.keys):
                A, b = gtsam.PriorFactorPose3(k, gtsam.Pose3(self.measured[i]), noise).linearize(point).jacobian()
                A, b = np.asarray(A), np.asarray(b).reshape(-1)
                H[6 * i:6 * i + 6, 6 * i:6 * i + 6] += A.T @ A
                g[6 * i:6 * i + 6] += A.T @ b
            dx = np.linalg.solve(H, g)
            cams = np.stack([gtsam.Pose3(cams[i]).retract(dx[6 * i:6 * i + 6]).matrix() for i in range(self.C)])
            if np.abs(dx).max() < 1e-10:
                break
        self.hessian = H
        self.sets.append(np.ascontiguousarray(cams))
        return True

    def covariance(self) -> np.ndarray:
        """(6C,6C) covariance of the latest set (right perturbations, [rotation, translation]
        per camera): the inverse of the last step's information."""
        if self.hessian is None:
            raise ValueError("no camera step yet")
        return np.linalg.inv(self.hessian)


__all__ = ["CameraTrack", "transport"]

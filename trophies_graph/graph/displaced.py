"""Keypoints displaced from the body: the projector behind keypoint blocks with displacements δ.

A body model does not generate a real person's keypoints: beyond constant offsets (shape, see
:mod:`trophies_graph.body.estimation`) markers and detector keypoints move against the skeleton
by a centimetre or so, correlated over a fraction of a second (docs/model_error.md). With
displacements, person h's keypoint k in frame t is

    X_tk = p_tk(root_t, θ_t, β) + δ_tk        (world frame, metres; δ_t = variable d(h, t))

for the keypoints k the person's detections ever show (``moved``, M of them: δ_t is (3M,); the
others have no measurement to move them and are the body's);
and its pixel in camera i is uv = π_i(X_tk). :class:`DisplacedProjector` answers the keypoint
blocks (:class:`factors.reprojection.ReprojectionBlock`) of one person like
:class:`~trophies_graph.graph.projector.PersonProjector` does — all frames computed at once at a
``Values`` and cached, a frame served from the cache while its inputs are unchanged — with the
exact Jacobians of the displaced point:

    ∂uv/∂x = D_i · ∂p/∂x  (x = root [ω, v], θ, β),   ∂uv/∂δ_k = D_i,   ∂uv/∂ξ_cam (camera.project)

with D_i = ∂uv/∂X (2×3) at X = p + δ (:func:`trophies_graph.camera.project`) and ∂p/∂x from the
body's forward kinematics, packed by :class:`~trophies_graph.graph.projector.BodyVariables`. Observation
rows camera-major (m = i·K + k); Jacobian columns (= factor key order): root (6), θ (the active
entries), β (B), δ (3M), then each variable camera (6).
"""

from __future__ import annotations

from typing import Callable, Sequence

import gtsam
import numpy as np

from trophies_graph.body.kinematics import prepare_body
from trophies_graph.camera import Intrinsics, project
from trophies_graph.graph.projector import BodyVariables


class DisplacedProjector:
    """Projects one person's displaced keypoints into all cameras for the frames ``frames``
    (keys as :class:`~trophies_graph.graph.projector.PersonProjector`, plus ``displacement_key(t)``
    the (3M,) displacement of frame t of the keypoints ``moved`` (default all K))."""

    def __init__(self, model, layout: str, intrinsics: Sequence[Intrinsics], frames: Sequence[int],
                 active: np.ndarray, root_key: Callable[[int], int], theta_key: Callable[[int], int],
                 shape_key: Callable[[int], int], displacement_key: Callable[[int], int],
                 camera_keys: Callable[[int], list[int]] | None = None, fixed_w_T_c: np.ndarray | None = None,
                 moved: Sequence[int] | None = None):
        if camera_keys is None and fixed_w_T_c is None:
            raise ValueError("DisplacedProjector: give camera keys (variable cameras) or fixed camera poses")
        self.model, self.layout = model, layout
        self.intrinsics = list(intrinsics)
        self.C = len(self.intrinsics)
        self.K = model.keypoints(layout).n_keypoints
        self.moved = np.arange(self.K) if moved is None else np.asarray(moved, dtype=np.int64)
        self.frames = np.asarray(frames, dtype=np.int64)
        self.vars = BodyVariables(model, active)
        self.active = self.vars.active
        self.slot = {int(t): n for n, t in enumerate(self.frames)}
        self.root_keys = [root_key(int(t)) for t in self.frames]
        self.theta_keys = [theta_key(int(t)) for t in self.frames]
        self.shape_key = shape_key(int(self.frames[0]))
        if any(shape_key(int(t)) != self.shape_key for t in self.frames):
            raise ValueError("DisplacedProjector: one shape for all frames (no per-frame shape)")
        self.disp_keys = [displacement_key(int(t)) for t in self.frames]
        self.cam_keys = None if camera_keys is None else [camera_keys(int(t)) for t in self.frames]
        self.fixed = None if fixed_w_T_c is None else np.ascontiguousarray(fixed_w_T_c, dtype=np.float64)
        self._inputs = None
        self._out = None
        self._has_jac = False
        self.kernel_calls = 0

    # ------------------------------------------------------------------ reading Values
    def _read_frame(self, values: gtsam.Values, n: int):
        cams = None if self.cam_keys is None else np.array([values.atPose3(k).matrix() for k in self.cam_keys[n]])
        root, theta = self.vars.read(values, self.root_keys[n], self.theta_keys[n])
        return root, theta, values.atVector(self.disp_keys[n]), cams

    def _read_all(self, values: gtsam.Values):
        rows = [self._read_frame(values, n) for n in range(len(self.frames))]
        roots = np.ascontiguousarray(np.stack([r[0] for r in rows]))
        thetas = np.stack([r[1] for r in rows])
        disp = np.stack([r[2] for r in rows]).reshape(len(rows), len(self.moved), 3)
        cams = None if self.cam_keys is None else np.stack([r[3] for r in rows])
        return roots, thetas, values.atVector(self.shape_key), disp, cams

    def _cached(self, n, frame, beta, jacobians) -> bool:
        if self._inputs is None or (jacobians and not self._has_jac):
            return False
        roots, thetas, b, disp, cams = self._inputs
        root, theta, d, cam = frame
        return (np.array_equal(b, beta) and np.array_equal(roots[n], root) and np.array_equal(thetas[n], theta)
                and np.array_equal(disp[n].reshape(-1), d) and (cam is None or np.array_equal(cams[n], cam)))

    # ------------------------------------------------------------------ computing
    def _cameras(self, cams) -> np.ndarray:
        """(N, C, 4, 4) camera poses of every frame."""
        N = len(self.frames)
        if cams is not None:
            return cams
        if self.fixed.ndim == 3:
            return np.broadcast_to(self.fixed, (N,) + self.fixed.shape)
        return self.fixed[self.frames]

    def _compute(self, inputs, jacobians: bool) -> dict:
        roots, reduced, beta, disp, cams = inputs
        N, C, K = len(roots), self.C, self.K
        self.kernel_calls += 1
        P, d_body = self.vars.points(prepare_body(self.model, self.layout, beta), roots, reduced, jacobians)
        X = P.copy()
        X[:, self.moved] += disp
        w_T_c = self._cameras(cams)
        uv, valid = np.zeros((N, C, K, 2)), np.zeros((N, C, K), bool)
        D = np.zeros((N, C, K, 2, 3)) if jacobians else None
        Dc = np.zeros((N, C, K, 2, 6)) if jacobians else None
        same = bool(np.array_equal(w_T_c, np.broadcast_to(w_T_c[:1], w_T_c.shape)))  # static cameras
        for i in range(C):
            for n in ([slice(None)] if same else range(N)):
                P = X[n].reshape(-1, 3)
                pose = w_T_c[0, i] if same else w_T_c[n, i]
                pr = project(self.intrinsics[i], pose, P, jacobians=jacobians)
                uv[n, i] = pr.uv.reshape(uv[n, i].shape)
                valid[n, i] = pr.valid.reshape(valid[n, i].shape)
                if jacobians:
                    D[n, i] = pr.d_point.reshape(D[n, i].shape)
                    Dc[n, i] = pr.d_pose.reshape(Dc[n, i].shape)
        out = {"uv": uv, "valid": valid, "points": X}
        if jacobians:  # ∂p/∂[root, θ (active), β] side by side: (N, K, 3, 6 + A + B)
            out.update(D=D, Dc=Dc, d_body=d_body)
        return out

    def _refresh(self, values, jacobians):
        inputs = self._read_all(values)
        self._out = self._compute(inputs, jacobians)
        self._inputs, self._has_jac = inputs, jacobians

    @property
    def dim(self) -> int:
        """Dimension of a frame's displacement variable: 3M."""
        return 3 * len(self.moved)

    def points(self, values: gtsam.Values) -> np.ndarray:
        """(N, K, 3) the displaced keypoints X = p + δ of every frame at ``values`` (world, m)."""
        self._refresh(values, False)
        return self._out["points"]

    def __call__(self, values: gtsam.Values, t: int, jacobians: bool):
        """(uv (C·K, 2), valid (C·K,), ∂uv/∂[root, θ, β, δ, cam_0 … cam_C−1] (C·K, 2, D)) of frame t."""
        n = self.slot[int(t)]
        beta = values.atVector(self.shape_key)
        if not self._cached(n, self._read_frame(values, n), beta, jacobians):
            self._refresh(values, jacobians)
        o = self._out
        C, K = self.C, self.K
        uv = o["uv"][n].reshape(C * K, 2)
        valid = o["valid"][n].reshape(C * K)
        if not jacobians:
            return uv, valid, None
        base = o["d_body"].shape[-1]
        ncam = 6 * C if self.cam_keys is not None else 0
        M = len(self.moved)
        J = np.zeros((C, K, 2, base + 3 * M + ncam))
        D = o["D"][n]                                                       # (C, K, 2, 3)
        J[..., :base] = np.matmul(D, o["d_body"][n][None])
        for m, k in enumerate(self.moved):
            J[:, k, :, base + 3 * m:base + 3 * m + 3] = D[:, k]
        if ncam:
            cb = base + 3 * M
            for i in range(C):
                J[i, :, :, cb + 6 * i:cb + 6 * i + 6] = o["Dc"][n, i]
        return uv, valid, J.reshape(C * K, 2, -1)


__all__ = ["DisplacedProjector"]

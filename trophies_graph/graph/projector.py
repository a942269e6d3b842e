"""A person's variables as the graph holds them, and the batched projection behind its keypoint factors.

:class:`BodyVariables` is the one place that knows how a person's graph variables map to the body
kernels and back: per frame a root ``x`` (Pose3; tangent [ω, v], right perturbation), a reduced
θ ``q`` (the ``active`` entries of the model's 3(J−1) axis-angle θ; the others are 0) and the
shape ``b`` (β, B); every factor on them has the Jacobian columns [root (6), θ (A), β (B)].

gtsam linearises factors one at a time, but projecting a body is ~4× cheaper per frame when all
frames go through the compiled kernel at once. A :class:`PersonProjector` therefore answers a
factor's request for frame t from a cache computed for *all* frames of its person at the same
``Values``: on a request it reads frame t's inputs (root, θ, β, cameras) from the Values; if they
equal what the cache was computed from, it returns the cached slice, otherwise it reads every
frame and recomputes them all in one kernel call. Correct for any call order and any Values;
fast for the way LM calls (all factors at one Values, then all at the next).

Observation rows of a frame are camera-major: m = i·K + k for camera i, keypoint k.
Jacobian order (= factor key order): root (6), θ (3(J−1)), β (B), then each variable camera (6).
"""

from __future__ import annotations

from typing import Callable, Sequence

import gtsam
import numpy as np

from trophies_graph.body.kinematics import prepare_body
from trophies_graph.body.projection import project_prepared
from trophies_graph.camera import Intrinsics, intrinsics_array


def expand_theta(reduced: np.ndarray, active: np.ndarray, n_theta: int) -> np.ndarray:
    """(…, n_theta) θ from the reduced θ (…, A) held by the graph; entries not in ``active`` are 0."""
    reduced = np.asarray(reduced, dtype=np.float64)
    out = np.zeros(reduced.shape[:-1] + (n_theta,))
    out[..., active] = reduced
    return out


class BodyVariables:
    """One person's variables (module docstring) for body model ``model``: expands reduced θ for
    the kernels, reads the variables from ``Values`` and packs the kernels' Jacobians into factor
    columns [root (6), θ (A), β (B)]."""

    def __init__(self, model, active):
        self.model = model
        self.active = np.asarray(active, dtype=np.int64)
        self.n_theta = 3 * (len(model.joint_names) - 1)
        self.A = len(self.active)

    def full_theta(self, reduced) -> np.ndarray:
        """(…, 3(J−1)) θ of reduced θ (…, A)."""
        return expand_theta(reduced, self.active, self.n_theta)

    def columns(self, d_root, d_theta, d_beta) -> np.ndarray:
        """(…, 6 + A + B): ∂/∂[root, reduced θ, β] from the kernel's ∂/∂root (…, 6), ∂/∂θ
        (…, 3(J−1)), ∂/∂β (…, B)."""
        return np.concatenate([d_root, d_theta[..., self.active], d_beta], axis=-1)

    def read(self, values: gtsam.Values, root_key: int, theta_key: int) -> tuple[np.ndarray, np.ndarray]:
        """(root (4,4), reduced θ (A,)) of one frame."""
        return values.atPose3(root_key).matrix(), values.atVector(theta_key)

    def points(self, body, roots, reduced, jacobians: bool):
        """World keypoints of the prepared kernel ``body`` (:func:`~trophies_graph.body.kinematics.prepare_body`)
        at roots (N,4,4) and reduced θ (N,A): (points (N,K,3) m, ∂points/∂[root, θ, β] (N,K,3,6+A+B)
        or None)."""
        fk = body.forward_kinematics(np.asarray(roots), self.full_theta(reduced), jacobians)
        if not jacobians:
            return fk.points, None
        return fk.points, self.columns(fk.d_root, fk.d_theta, fk.d_beta)


class WorldPoints:
    """Selected layout keypoints ``idx`` of one person in the world over the frames of ``keys``
    = [(root, θ) of each frame …, β]: an evaluator ``(values, jacobians) → (p (N,M,3), J (N,M,3,
    6+A+B) per frame's own columns)`` for blocks over those variables (contact, floor)."""

    def __init__(self, model, layout: str, keys, active, idx):
        self.vars = BodyVariables(model, active)
        self.layout, self.keys, self.idx = layout, list(keys), np.asarray(idx, dtype=np.int64)

    def __call__(self, values: gtsam.Values, jacobians: bool):
        *frames, b = self.keys
        pairs = [self.vars.read(values, frames[i], frames[i + 1]) for i in range(0, len(frames), 2)]
        body = prepare_body(self.vars.model, self.layout, values.atVector(b))
        p, J = self.vars.points(body, np.stack([r for r, _ in pairs]), np.stack([q for _, q in pairs]), jacobians)
        return p[:, self.idx], (None if J is None else J[:, self.idx])


class PersonProjector:
    """Projects one person's keypoints into all cameras for the frames ``frames``.

    ``active``: indices of the 69 θ entries held by the θ variables (the rest are 0);
    ``root_key(t)``, ``theta_key(t)``, ``shape_key(t)`` give the person's keys of frame t;
    ``camera_keys(t)`` the keys of the C cameras in frame t when cameras are variables, or None;
    then ``fixed_w_T_c`` ((C,4,4) or (T,C,4,4)) holds the frozen cameras. ``per_frame_shape``:
    each frame has its own β (no batching over frames then: one kernel call per frame).
    """

    def __init__(self, model, layout: str, intrinsics: Sequence[Intrinsics], frames: Sequence[int],
                 active: np.ndarray, root_key: Callable[[int], int], theta_key: Callable[[int], int],
                 shape_key: Callable[[int], int], camera_keys: Callable[[int], list[int]] | None = None,
                 fixed_w_T_c: np.ndarray | None = None, per_frame_shape: bool = False):
        if camera_keys is None and fixed_w_T_c is None:
            raise ValueError("PersonProjector: give camera keys (variable cameras) or fixed camera poses")
        self.model, self.layout = model, layout
        self.intr = intrinsics_array(intrinsics)
        self.C = len(intrinsics)
        self.frames = np.asarray(frames, dtype=np.int64)
        self.vars = BodyVariables(model, active)
        self.active = self.vars.active
        self.slot = {int(t): n for n, t in enumerate(self.frames)}
        # keys per slot, computed once (key construction is not free on the hot path)
        self.root_keys = [root_key(int(t)) for t in self.frames]
        self.theta_keys = [theta_key(int(t)) for t in self.frames]
        self.shape_keys = [shape_key(int(t)) for t in self.frames]
        self.cam_keys = None if camera_keys is None else [camera_keys(int(t)) for t in self.frames]
        self.camera_keys = camera_keys
        self.fixed = None if fixed_w_T_c is None else np.ascontiguousarray(fixed_w_T_c, dtype=np.float64)
        self.per_frame_shape = per_frame_shape
        self._inputs = None  # (roots (N,4,4), thetas (N,n), betas (N,B), cams (N,C,4,4) or None)
        self._proj = None
        self._has_jac = False
        self.kernel_calls = 0
        self.version = 0       # increments at every recomputation (``batch`` consumers key on it)

    # ------------------------------------------------------------------ reading Values
    def _read_frame(self, values: gtsam.Values, n: int):
        root = values.atPose3(self.root_keys[n]).matrix()
        theta = values.atVector(self.theta_keys[n])
        beta = values.atVector(self.shape_keys[n])
        cams = None
        if self.cam_keys is not None:
            cams = np.array([values.atPose3(k).matrix() for k in self.cam_keys[n]])
        return root, theta, beta, cams

    def _read_all(self, values: gtsam.Values):
        rows = [self._read_frame(values, n) for n in range(len(self.frames))]
        roots = np.ascontiguousarray(np.stack([r[0] for r in rows]))
        thetas = np.ascontiguousarray(np.stack([r[1] for r in rows]))
        betas = np.stack([r[2] for r in rows])
        cams = None if self.camera_keys is None else np.ascontiguousarray(np.stack([r[3] for r in rows]))
        return roots, thetas, betas, cams

    def _cached(self, n: int, frame_inputs, jacobians: bool) -> bool:
        if self._inputs is None or (jacobians and not self._has_jac):
            return False
        roots, thetas, betas, cams = self._inputs
        root, theta, beta, cam = frame_inputs
        return (np.array_equal(roots[n], root) and np.array_equal(thetas[n], theta)
                and np.array_equal(betas[n], beta) and (cam is None or np.array_equal(cams[n], cam)))

    # ------------------------------------------------------------------ projecting
    def _cameras_for(self, cams, idx):
        if cams is not None:
            return cams[idx]
        if self.fixed.ndim == 3:
            return self.fixed
        return np.ascontiguousarray(self.fixed[self.frames[idx]])

    def _compute(self, inputs, jacobians: bool):
        roots, reduced, betas, cams = inputs
        thetas = self.vars.full_theta(reduced)
        self.kernel_calls += 1
        if not self.per_frame_shape:
            body = prepare_body(self.model, self.layout, betas[0])
            w_T_c = self._cameras_for(cams, slice(None))
            return project_prepared(body, roots, thetas, self.intr, w_T_c, jacobians)
        parts = []
        for n in range(len(roots)):
            body = prepare_body(self.model, self.layout, betas[n])
            w_T_c = self._cameras_for(cams, slice(n, n + 1))
            parts.append(project_prepared(body, roots[n:n + 1], thetas[n:n + 1], self.intr, w_T_c, jacobians))
        out = parts[0]
        for name in ("uv", "valid", "points", "d_root", "d_theta", "d_beta", "d_cam"):
            if getattr(out, name) is not None:
                setattr(out, name, np.concatenate([getattr(p, name) for p in parts]))
        return out

    def _refresh(self, values: gtsam.Values, n: int, jacobians: bool) -> None:
        if not self._cached(n, self._read_frame(values, n), jacobians):
            inputs = self._read_all(values)
            self._proj = self._compute(inputs, jacobians)
            self._inputs, self._has_jac = inputs, jacobians
            self.version += 1

    def batch_slot(self, t: int) -> int:
        """The slot (row of the batched arrays) of frame t."""
        return self.slot[int(t)]

    def batch(self, values: gtsam.Values, t: int, jacobians: bool, parts: bool = True):
        """Every frame at once, for :class:`factors.reprojection.BlockSet`: (version, slot of frame t,
        uv (N, C·K, 2), valid (N, C·K), parts) with parts, in factor key order, (rows, ∂uv/∂x
        (N, R, 2, d)): root, θ, β over all rows, then camera i over its rows i·K … (i+1)·K − 1
        (variable cameras); None without ``jacobians`` or ``parts`` (a caller that only checks the
        version; the parts are built on request, not kept). Recomputed (all frames) only if frame
        t's inputs differ from the cached ones, as in :meth:`__call__`."""
        n = self.slot[int(t)]
        self._refresh(values, n, jacobians)
        p = self._proj
        N, C, K = p.uv.shape[0], self.C, p.uv.shape[2]
        uv, valid = p.uv.reshape(N, C * K, 2), p.valid.reshape(N, C * K)
        if not (jacobians and parts):
            return self.version, n, uv, valid, None
        out = [(None, p.d_root.reshape(N, C * K, 2, 6)),
               (None, p.d_theta[..., self.active].reshape(N, C * K, 2, len(self.active))),
               (None, p.d_beta.reshape(N, C * K, 2, -1))]
        if self.camera_keys is not None:
            out += [(slice(i * K, (i + 1) * K), p.d_cam[:, i]) for i in range(C)]
        return self.version, n, uv, valid, out

    def projection(self, values: gtsam.Values, jacobians: bool = False):
        """The :class:`BodyProjection` of all frames at ``values`` (recomputed if stale)."""
        inputs = self._read_all(values)
        if not (self._inputs is not None and all(
                (a is None and b is None) or np.array_equal(a, b) for a, b in zip(inputs, self._inputs))
                and (self._has_jac or not jacobians)):
            self._proj = self._compute(inputs, jacobians)
            self._inputs, self._has_jac = inputs, jacobians
            self.version += 1
        return self._proj

    def __call__(self, values: gtsam.Values, t: int, jacobians: bool):
        """(uv (C·K, 2), valid (C·K,), ∂uv/∂[root, θ, β, cam_0 … cam_C−1] (C·K, 2, D)) of frame t."""
        n = self.slot[int(t)]
        self._refresh(values, n, jacobians)
        p = self._proj
        C, K = self.C, p.uv.shape[2]
        uv = p.uv[n].reshape(C * K, 2)
        valid = p.valid[n].reshape(C * K)
        if not jacobians:
            return uv, valid, None
        body = self.vars.columns(p.d_root[n], p.d_theta[n], p.d_beta[n])        # (C, K, 2, 6 + A + B)
        ncam = 6 * C if self.camera_keys is not None else 0
        J = np.zeros(body.shape[:-1] + (body.shape[-1] + ncam,))
        J[..., :body.shape[-1]] = body
        if ncam:
            base = body.shape[-1]
            for i in range(C):
                J[i, :, :, base + 6 * i:base + 6 * i + 6] = p.d_cam[n, i]
        return uv, valid, J.reshape(C * K, 2, -1)

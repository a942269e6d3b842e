"""One streamed frame of one person: its factors (the batch graph's groups) and their linearisation.

The factors are those of :mod:`trophies_graph.graph.groups` — the root prior (centred on the
prediction), the θ priors, the joint limits, the root's constant velocity over (t−2, t−1, t) and
one keypoint block over all cameras — with the cameras and β as constants of the frame's
projector; θ's temporal prior is a random walk θ_t − θ_{t−1} (σ = ``THETA_STEP_SCALE`` × the
batch's second-difference σ) instead of the second difference: cliques of two frames instead of
three. :class:`FrameFactors` also gives the Gauss–Newton system of a frame's single-frame terms
over [root (6), θ (A)], its pre-fit step, and the native linear factors iSAM2 receives (one
HessianFactor over (root, θ), the root second difference as a HessianFactor, the θ step), with
the frame's camera information (its body marginalised) when the cameras are variables.

Frames: world z up, metres; θ rad (reduced: the ``active`` entries of the 69); pixels.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.reprojection import ReprojectionBlock
from trophies_graph import keys as K
from trophies_graph.body.model import N_THETA
from trophies_graph.body.projection import project_prepared
from trophies_graph.config import ProblemConfig
from trophies_graph.graph import groups
from trophies_graph.solvers.online.config import THETA_STEP_SCALE


class FrameProjector:
    """Projects one person's keypoints of one frame into all cameras (one kernel call, cached on
    the inputs). Cameras ``w_T_c`` (C,4,4) and β (in ``body``) are constants; Jacobian columns:
    root (6), reduced θ (A). :attr:`cameras` is the same projection with the Jacobian columns of
    the cameras' right perturbations (6C) instead."""

    def __init__(self, body, intr, active, root_key, theta_key, w_T_c, counter):
        self.body, self.intr, self.active = body, intr, active
        self.rk, self.qk, self.cams = root_key, theta_key, w_T_c
        self.C = len(intr)
        self.counter = counter
        self._key = None
        self._out = None

    def __call__(self, values: gtsam.Values, t: int, jacobians: bool):
        root = values.atPose3(self.rk).matrix()
        theta = values.atVector(self.qk)
        key = (root.tobytes(), theta.tobytes())
        if self._key != key or (jacobians and self._out[2] is None):
            self._out = self._compute(root, theta, jacobians)
            self._key = key
        uv, valid, J, _ = self._out
        return uv, valid, (J if jacobians else None)

    def cameras(self, values: gtsam.Values, t: int, jacobians: bool):
        uv, valid, _ = self(values, t, jacobians)
        return uv, valid, (self._out[3] if jacobians else None)

    def _compute(self, root, theta, jacobians):
        full = np.zeros((1, N_THETA))
        full[0, self.active] = theta
        self.counter["kernel_calls"] += 1
        p = project_prepared(self.body, root[None], full, self.intr, self.cams, jacobians)
        C, Kp = self.C, p.uv.shape[2]
        uv, valid = p.uv[0].reshape(C * Kp, 2), p.valid[0].reshape(C * Kp)
        if not jacobians:
            return uv, valid, None, None
        A = len(self.active)
        J = np.empty((C, Kp, 2, 6 + A))
        J[..., :6] = p.d_root[0]
        J[..., 6:] = p.d_theta[0][..., self.active]
        Jc = np.zeros((C, Kp, 2, 6 * C))
        for i in range(C):
            Jc[i, :, :, 6 * i:6 * i + 6] = p.d_cam[0, i]
        return uv, valid, J.reshape(C * Kp, 2, -1), Jc.reshape(C * Kp, 2, -1)


def rows(factor, point: gtsam.Values) -> tuple[np.ndarray, np.ndarray]:
    """Whitened (A, r) of ``factor`` linearised at ``point``: r ≈ A δ + r0 with r0 = −b."""
    A, b = factor.linearize(point).jacobian()
    return np.asarray(A), -np.asarray(b).reshape(-1)


def hessian_factor(keys, dims, G, g, f) -> gtsam.HessianFactor:
    """One HessianFactor ½(f − 2δᵀg + δᵀGδ) over any number of keys (blocks summed by gtsam)."""
    if len(keys) == 1:
        return gtsam.HessianFactor(keys[0], G, g, f)
    if len(keys) == 2:
        a, b = dims
        return gtsam.HessianFactor(keys[0], keys[1], G[:a, :a], G[:a, a:], g[:a], G[a:, a:], g[a:], f)
    o = np.concatenate([[0], np.cumsum(dims)])
    gfg = gtsam.GaussianFactorGraph()
    for i, k in enumerate(keys):
        gfg.push_back(gtsam.HessianFactor(k, G[o[i]:o[i + 1], o[i]:o[i + 1]], g[o[i]:o[i + 1]], f if i == 0 else 0.0))
        for j in range(i + 1, len(keys)):
            Z = np.zeros((dims[i], dims[i]))
            gfg.push_back(gtsam.HessianFactor(k, keys[j], Z, G[o[i]:o[i + 1], o[j]:o[j + 1]], np.zeros(dims[i]),
                                              np.zeros((dims[j], dims[j])), np.zeros(dims[j]), 0.0))
    return gtsam.HessianFactor(gfg)


class FrameFactors:
    """The factors of one person in one streamed frame and their Gauss–Newton forms.

    ``config``: the model; ``intr`` (C,9) intrinsics array; ``active``: the θ entries that are
    variables; ``counter``: the estimator's counters (kernel calls, factors added)."""

    def __init__(self, config: ProblemConfig, intr, active, counter):
        self.pc, self.intr, self.active, self.counter = config, intr, np.asarray(active), counter
        self.A = len(self.active)
        self.C = len(intr)
        self._step_w = 1.0 / (THETA_STEP_SCALE * np.broadcast_to(config.smooth_theta, (N_THETA,))[self.active])
        self._theta_step = gtsam.noiseModel.Diagonal.Precisions(self._step_w ** 2)
        self._zero_q = np.zeros(self.A)
        self._diag_q = (np.arange(6, 6 + self.A), np.arange(6, 6 + self.A))

    def projector(self, body, h: int, t: int, cams: np.ndarray) -> FrameProjector:
        return FrameProjector(body, self.intr, self.active, K.root(h, t), K.theta(h, t), cams, self.counter)

    def blocks(self, h, t, proj, z, w, loss: str, cam_keys=None) -> list[ReprojectionBlock]:
        """Person h's keypoint block of frame t over (root, θ); with ``cam_keys`` also the same
        residuals over the camera keys (their whitened Jacobian, for the camera information)."""
        out = [groups.keypoint_block(h, t, [K.root(h, t), K.theta(h, t)], [6, self.A], proj, z, w, self.pc, loss)]
        if cam_keys is not None:
            cam = groups.keypoint_block(h, t, cam_keys, [6] * self.C, proj.cameras, z, w, self.pc, loss)
            cam.name += " (cameras)"
            out.append(cam)
        return out

    def terms(self, h: int, t: int, prior_root, has) -> tuple:
        """Person h's factors of frame t except the keypoint block: root prior, θ priors (list),
        joint limits or None, root second difference over (t−2, t−1, t) or None, θ random-walk
        step θ_t − θ_{t−1} or None. ``has(s)``: frame s of person h has variables."""
        pc = self.pc
        prior_f = groups.root_prior(h, t, prior_root, pc)
        theta_fs = groups.theta_priors(h, t, self.active, pc)
        hinge_f = groups.joint_limits(h, t, self.active, pc)
        pose2_f = step_f = None
        if pc.temporal and has(t - 1):
            step_f = gtsam.BetweenFactorVector(K.theta(h, t - 1), K.theta(h, t), self._zero_q, self._theta_step)
            if has(t - 2):
                pose2_f = groups.root_smoothness(h, t - 1, pc)
        return prior_f, theta_fs, hinge_f, pose2_f, step_f

    def nonlinear(self, terms, block=None) -> list:
        """The frame's factors as a gtsam graph holds them: :meth:`terms` and the keypoint block."""
        prior_f, theta_fs, hinge_f, pose2_f, step_f = terms
        out = [f for f in (prior_f, hinge_f, pose2_f, step_f) if f is not None] + list(theta_fs)
        if block is not None:
            out.append(block.factor())
        return out

    def system(self, point, terms, blocks, extra=None):
        """Gauss–Newton system of the single-frame terms (keypoint block, root prior, θ priors,
        joint limits, ``extra``) at ``point`` over [root (6), θ (A)]: G (n,n), g (n,) and f with
        error ≈ ½(f − 2δᵀg + δᵀGδ); with a camera block also (J_body, J_cam, r) of the keypoints
        (and ``extra``). ``extra``: whitened rows (J_body (m,n), J_cam (m,6C), r (m,)) of another
        single-frame term over the body and the cameras (a worn camera's head tie)."""
        prior_f, theta_fs, hinge_f, _, _ = terms
        n = 6 + self.A
        G, g, f = np.zeros((n, n)), np.zeros(n), 0.0
        cam = None
        if blocks:
            r, Jb = blocks[0].evaluate(point, True)
            J = np.hstack(Jb)
            G = J.T @ J
            g = -(J.T @ r)
            f = float(r @ r)
            if len(blocks) > 1:
                cam = (J, np.hstack(blocks[1].evaluate(point, True)[1]), r)
        if extra is not None:
            Jx, Jxc, rx = extra
            G, g, f = G + Jx.T @ Jx, g - Jx.T @ rx, f + float(rx @ rx)
            if cam is not None:
                cam = (np.vstack([cam[0], Jx]), np.vstack([cam[1], Jxc]), np.concatenate([cam[2], rx]))
            elif len(blocks) > 1 or not blocks:
                cam = (Jx, Jxc, rx)
        for fac, cols in [(prior_f, slice(0, 6))] + [(q, slice(6, n)) for q in theta_fs] + \
                ([(hinge_f, slice(6, n))] if hinge_f is not None else []):
            A, r = rows(fac, point)
            G[cols, cols] += A.T @ A
            g[cols] -= A.T @ r
            f += float(r @ r)
        return G, g, f, cam

    def linear(self, point, terms, blocks, keys, graph, extra=None):
        """Add the frame's factors linearised at ``point`` to ``graph`` as native factors: one
        HessianFactor over (root, θ) of the single-frame terms (measured: iSAM2 eliminates Hessian
        factors ≈ 1.6× faster than the same Jacobian factors), the root second difference as a
        HessianFactor, the θ step (native, linear). Returns the frame's camera information (its
        body marginalised: (S, s, f) over the 6C camera coordinates) or None."""
        _, _, _, pose2_f, step_f = terms
        G, g, f, cam = self.system(point, terms, blocks, extra)
        graph.add(gtsam.LinearContainerFactor(hessian_factor(keys, [6, self.A], G, g, f), point))
        n = 1
        if pose2_f is not None:
            graph.add(gtsam.LinearContainerFactor(gtsam.HessianFactor(pose2_f.linearize(point)), point))
            n += 1
        if step_f is not None:
            graph.add(step_f)
            n += 1
        self.counter["factors_added"] += n
        return None if cam is None else self._camera_schur(point, terms, G, g, f, cam)

    def camera_information(self, point, terms, blocks, extra=None):
        """The frame's camera information at ``point`` (the cameras of ``blocks``' projector):
        (S, s, f) over the 6C camera coordinates, or None without a camera block."""
        G, g, f, cam = self.system(point, terms, blocks, extra)
        return None if cam is None else self._camera_schur(point, terms, G, g, f, cam)

    def _camera_schur(self, point, terms, G, g, f, cam):
        """Schur complement of the body in the single-frame system without the root prior (a
        regulariser centred on the prediction, no measurement of where the world is)."""
        A, r0 = rows(terms[0], point)
        G = G.copy()
        G[:6, :6] += 1e-6 * np.eye(6) - A.T @ A
        g = g.copy()
        g[:6] += A.T @ r0
        f -= float(r0 @ r0)
        J, Jc, r = cam
        Hbc = J.T @ Jc
        X = np.linalg.solve(G, np.column_stack([Hbc, g]))
        S = Jc.T @ Jc - Hbc.T @ X[:, :-1]
        s = -(Jc.T @ r) - Hbc.T @ X[:, -1]
        return S, s, f - float(g @ X[:, -1])

    def prefit(self, point, terms, blocks, keys, extra=None) -> None:
        """One Gauss–Newton step on the frame's variables ``keys`` (root, θ) with frames t−1, t−2
        held at their returned estimates (a better linearisation point for iSAM2; the caller's
        keypoint loss is the pre-fit's). Updates ``point`` in place."""
        xk, qk = keys
        _, _, _, pose2_f, step_f = terms
        Lam, eta, _, _ = self.system(point, terms, blocks, extra)
        if pose2_f is not None:
            A, r2 = rows(pose2_f, point)
            A3 = A[:, 12:18]   # columns of x_t (keys t−2, t−1, t)
            Lam[:6, :6] += A3.T @ A3
            eta[:6] -= A3.T @ r2
        if step_f is not None:
            q_prev = point.atVector(step_f.keys()[0])
            rq = self._step_w * (point.atVector(qk) - q_prev)
            Lam[self._diag_q] += self._step_w ** 2
            eta[6:] -= self._step_w * rq
        # numpy's LAPACK, not scipy's: scipy's OpenBLAS wakes its own threads, whose spinning on 2
        # shared cores measured 16 ms per frame
        delta = np.linalg.solve(Lam, eta)
        point.update(xk, point.atPose3(xk).retract(delta[:6]))
        point.update(qk, point.atVector(qk) + delta[6:])


__all__ = ["FrameFactors", "FrameProjector", "hessian_factor", "rows"]

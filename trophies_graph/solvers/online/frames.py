"""One streamed frame of one person: its factors (the batch graph's groups) and their linearisation.

The factors are those of :mod:`trophies_graph.graph.groups`, :mod:`trophies_graph.graph.contact`
and :mod:`trophies_graph.graph.world` — the root prior (centred on the prediction), the θ priors
(zero-mean and the body regressor's views of the frame), the joint limits, the floor block (sole
heights in contact, penetration), the root's constant velocity over (t−2, t−1, t), the planted
feet over (t−1, t) (frame t−1 held at its returned estimate: a single-frame term, so that the
frame's cliques stay those of two frames) and one keypoint block over all cameras — with the global variables as
constants: the cameras and β in the frame's projector, β, the floor and the world's Sim(3) (the
units of the metric residuals) in its linearisation point. θ's temporal prior is a random walk
θ_t − θ_{t−1} (σ = ``THETA_STEP_SCALE`` × the batch's second-difference σ) instead of the second
difference: cliques of two frames instead of three. :class:`FrameFactors` also gives the
Gauss–Newton system of a frame's single-frame terms over [root (6), θ (A)], its pre-fit step,
and the native linear factors iSAM2 receives (one HessianFactor over (root, θ), the root second
difference as a HessianFactor over the frame variables, the θ step), with
the frame's information on the global variables (its body marginalised) when they are variables.

Frames: world z up, metres; θ rad (reduced: the ``active`` entries of the 69); pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

from factors.jacobians import custom_factor
from factors.reprojection import ReprojectionBlock
from trophies_graph import keys as K
from trophies_graph.body.layouts import LAYOUTS, foot_keypoints
from trophies_graph.body.model import N_THETA
from trophies_graph.body.projection import project_prepared
from trophies_graph.config import ProblemConfig
from trophies_graph.graph import groups
from trophies_graph.graph.contact import stationary_contact_block, stationary_weights
from trophies_graph.graph.world import floor_contact_block, floor_contact_weights, floor_keypoints
from trophies_graph.solvers.online.config import THETA_STEP_SCALE


class FrameProjector:
    """Projects one person's keypoints of one frame into all cameras (one kernel call, cached on
    the inputs). Cameras ``w_T_c`` (C,4,4) and β (in ``body``) are constants; Jacobian columns:
    root (6), reduced θ (A). :attr:`globals` is the same projection with the Jacobian columns of
    the global variables instead: the cameras' right perturbations (6C, ``cameras``) and β (B,
    ``shape``)."""

    def __init__(self, body, intr, active, root_key, theta_key, w_T_c, counter, cameras=True, shape=False):
        self.body, self.intr, self.active = body, intr, active
        self.rk, self.qk, self.cams = root_key, theta_key, w_T_c
        self.C = len(intr)
        self.counter = counter
        self.with_cams, self.with_shape = cameras, shape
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

    def globals(self, values: gtsam.Values, t: int, jacobians: bool):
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
        parts = []
        if self.with_cams:
            Jc = np.zeros((C, Kp, 2, 6 * C))
            for i in range(C):
                Jc[i, :, :, 6 * i:6 * i + 6] = p.d_cam[0, i]
            parts.append(Jc.reshape(C * Kp, 2, -1))
        if self.with_shape:
            parts.append(p.d_beta[0].reshape(C * Kp, 2, -1))
        Jg = np.concatenate(parts, axis=-1) if parts else None
        return uv, valid, J.reshape(C * Kp, 2, -1), Jg


def rows(factor, point: gtsam.Values) -> tuple[np.ndarray, np.ndarray]:
    """Whitened (A, r) of ``factor`` linearised at ``point``: r ≈ A δ + r0 with r0 = −b."""
    A, b = factor.linearize(point).jacobian()
    return np.asarray(A), -np.asarray(b).reshape(-1)


def _unit(units, point):
    """(u, ∂u/∂y) at ``point`` of a ``units`` spec (:func:`factors.jacobians.custom_factor`; (1, None)
    for None)."""
    if units is None:
        return 1.0, None
    u, du = units[2](point)
    return float(u), np.asarray(du, dtype=np.float64)


def hessian_factor(keys, dims, G, g, f) -> gtsam.HessianFactor:
    """One HessianFactor ½(f − 2δᵀg + δᵀGδ) over any number of keys (blocks summed by gtsam)."""
    o = np.concatenate([[0], np.cumsum(dims)]).astype(int)
    blk = lambda i, j: G[o[i]:o[i + 1], o[j]:o[j + 1]]  # noqa: E731
    vec = lambda i: g[o[i]:o[i + 1]]  # noqa: E731
    n = len(keys)
    if n == 1:
        return gtsam.HessianFactor(keys[0], G, g, f)
    if n == 2:
        return gtsam.HessianFactor(keys[0], keys[1], blk(0, 0), blk(0, 1), vec(0), blk(1, 1), vec(1), f)
    if n == 3:
        return gtsam.HessianFactor(keys[0], keys[1], keys[2], blk(0, 0), blk(0, 1), blk(0, 2), vec(0), blk(1, 1),
                                   blk(1, 2), vec(1), blk(2, 2), vec(2), f)
    gfg = gtsam.GaussianFactorGraph()
    if n == 4:  # the pairs of 4 keys in three factors: (0,1,2), (0,1,3), (2,3)
        z = [np.zeros((d, d)) for d in dims]
        zg = [np.zeros(d) for d in dims]
        gfg.push_back(gtsam.HessianFactor(keys[0], keys[1], keys[2], blk(0, 0), blk(0, 1), blk(0, 2), vec(0),
                                          blk(1, 1), blk(1, 2), vec(1), blk(2, 2), vec(2), f))
        gfg.push_back(gtsam.HessianFactor(keys[0], keys[1], keys[3], z[0], np.zeros((dims[0], dims[1])), blk(0, 3),
                                          zg[0], z[1], blk(1, 3), zg[1], blk(3, 3), vec(3), 0.0))
        gfg.push_back(gtsam.HessianFactor(keys[2], keys[3], z[2], blk(2, 3), zg[2], z[3], zg[3], 0.0))
        return gtsam.HessianFactor(gfg)
    for i, k in enumerate(keys):
        gfg.push_back(gtsam.HessianFactor(k, blk(i, i), vec(i), f if i == 0 else 0.0))
        for j in range(i + 1, len(keys)):
            Z = np.zeros((dims[i], dims[i]))
            gfg.push_back(gtsam.HessianFactor(k, keys[j], Z, blk(i, j), np.zeros(dims[i]),
                                              np.zeros((dims[j], dims[j])), np.zeros(dims[j]), 0.0))
    return gtsam.HessianFactor(gfg)


def split(factor, point: gtsam.Values, dims: dict) -> tuple[np.ndarray, dict]:
    """Whitened r (rows,) and {key: A_k} of ``factor`` linearised at ``point`` (r ≈ Σ A_k δ_k + r0,
    r0 = −b); ``dims``: key kind → tangent dimension."""
    jf = factor.linearize(point)
    A, b = jf.jacobian()
    A = np.asarray(A)
    out, o = {}, 0
    for k in jf.keys():
        d = dims[gtsam.Symbol(k).chr()]
        out[k] = A[:, o:o + d]
        o += d
    return -np.asarray(b).reshape(-1), out


def restricted(factor, point: gtsam.Values, keys, dims: dict):
    """The HessianFactor of ``factor`` linearised at ``point`` over ``keys`` only (at most 3; the
    factor's other keys held at ``point``: global constants); None when it has none of them."""
    r, A = split(factor, point, dims)
    keys = [k for k in keys if k in A]
    if not keys:
        return None
    if len(keys) > 3:
        J = np.hstack([A[k] for k in keys])
        return hessian_factor(keys, [A[k].shape[1] for k in keys], J.T @ J, -(J.T @ r), float(r @ r))
    args = [x for k in keys for x in (k, A[k])]
    return gtsam.HessianFactor(gtsam.JacobianFactor(*args, -r, gtsam.noiseModel.Unit.Create(len(r))))


#: the key standing for all of a person's global variables in a segment's joint marginal
_Z = gtsam.symbol("z", 0)


def segment_information(pieces: list, body_keys: list):
    """The information on a person's global variables (S, s, f) of a segment of frames, their
    bodies marginalised jointly: ``pieces`` the linear factors of :meth:`FrameFactors.linear`
    with ``collect`` (the frames' systems over (root, θ, globals) and their temporal terms),
    ``body_keys`` the segment's root and θ keys (eliminated). None without global information."""
    gfg = gtsam.GaussianFactorGraph()
    for f in pieces:
        gfg.push_back(f)
    if not any(_Z in f.keys() for f in pieces):
        return None
    order = gtsam.Ordering()
    for k in body_keys:
        order.push_back(k)
    _, rest = gfg.eliminatePartialSequential(order)
    oz = gtsam.Ordering()
    oz.push_back(_Z)
    S, s = rest.hessian(oz)
    zero = gtsam.VectorValues()
    zero.insert(_Z, np.zeros(len(s)))
    return np.asarray(S), np.asarray(s), 2.0 * rest.error(zero)


class FrameFeet:
    """Layout keypoints of one person in one frame in the world, with Jacobians wrt [root (6),
    reduced θ (A), β (B)]: one forward-kinematics call of the person's prepared kernel ``body``
    per linearisation point (cached), shared by the frame's floor and planted-feet blocks (β is
    the kernel's: a constant of the frame)."""

    def __init__(self, body, active, root_key, theta_key):
        self.body, self.active, self.rk, self.qk = body, active, root_key, theta_key
        self._key, self._p, self._J = None, None, None

    def points(self, values: gtsam.Values, jacobians: bool):
        root = values.atPose3(self.rk).matrix()
        theta = values.atVector(self.qk)
        key = (root.tobytes(), theta.tobytes())
        if key != self._key or (jacobians and self._J is None):
            full = np.zeros((1, N_THETA))
            full[0, self.active] = theta
            fk = self.body.forward_kinematics(root[None], full, jacobians)
            self._p = fk.points[0]
            self._J = np.concatenate([fk.d_root[0], fk.d_theta[0][..., self.active], fk.d_beta[0]], -1) \
                if jacobians else None
            self._key = key
        return self._p, self._J

    def floor(self, idx):
        """Evaluator of the floor block (keypoints ``idx``; columns root, θ, β)."""
        def evaluate(values, jacobians):
            p, J = self.points(values, jacobians)
            return p[idx], (J[idx] if jacobians else None)
        return evaluate

    def pair(self, idx, prev):
        """Evaluator of the planted feet (keypoints ``idx``) since frame t−1, held at ``prev``
        (M,3): d = p_t − prev; columns root_t−1, θ_t−1 (zero: held), root_t, θ_t, β."""
        def evaluate(values, jacobians):
            p, J = self.points(values, jacobians)
            d = p[idx] - prev
            if not jacobians:
                return d, None
            Jt = J[idx]
            return d, np.concatenate([np.zeros(Jt.shape[:2] + (6 + len(self.active),)), Jt], -1)
        return evaluate


_READERS = {ord("x"): "atPose3", ord("c"): "atPose3", ord("q"): "atVector", ord("b"): "atVector",
            ord("a"): "atVector", ord("g"): "atOrientedPlane3", ord("s"): "atSimilarity3", ord("p"): "atPoint3"}


def held(factor, constants: gtsam.Values, dims: dict):
    """``factor`` with the keys in ``constants`` held at their values there: a factor over its
    other keys with the same whitened residual (for a Gaussian factor, the same error), or
    ``factor`` itself when it has none of them. For fits of a few frames with the global
    variables constant (re-fits, a returning person's entry)."""
    keys = list(factor.keys())
    free = [k for k in keys if not constants.exists(k)]
    if len(free) == len(keys):
        return factor
    fdims = [dims[gtsam.Symbol(k).chr()] for k in free]

    def evaluate(values, jacobians):
        v = gtsam.Values()
        v.insert(constants)
        for k in free:
            v.insert(k, getattr(values, _READERS[gtsam.Symbol(k).chr()])(k))
        r, A = split(factor, v, dims)
        return r, ([A[k] for k in free] if jacobians else None)

    return custom_factor(free, factor.dim(), fdims, evaluate, "held factor")


@dataclass
class Terms:
    """Person h's factors of frame t besides the keypoint block: single-frame (root prior, θ
    priors, joint limits, the floor block, the planted feet over (t−1, t) with frame t−1 held at
    its returned estimate) and temporal (root second difference over (t−2, t−1, t), θ random-walk
    step); None where a group is absent. ``floor`` / ``pair`` are the blocks (residual models)
    with their constant units ``u_floor`` / ``u_pair``; ``exact`` makes their factors as the
    batch graph holds them (both frames variables for the planted feet)."""

    prior: object
    theta: list
    limits: object = None
    floor: object = None
    pair: object = None
    pose2: object = None
    step: object = None
    u_floor: float = 1.0
    u_pair: float = 1.0
    du_floor: np.ndarray | None = None
    exact: dict = field(default_factory=dict)

    def single(self) -> list:
        """The single-frame factors (the floor and planted feet as the batch holds them)."""
        out = [f for f in (self.prior, *self.theta, self.limits) if f is not None]
        return out + [make() for make in self.exact.values()]

    def temporal(self) -> list:
        return [f for f in (self.pose2, self.step) if f is not None]


class FrameFactors:
    """The factors of one person in one streamed frame and their Gauss–Newton forms.

    ``config``: the model; ``model`` / ``layout``: the body model and keypoint layout; ``intr``
    (C,9) intrinsics array; ``active``: the θ entries that are variables; ``counter``: the
    estimator's counters (kernel calls, factors added). The global constants of a frame (β, the
    floor, the world's Sim(3)) are in its linearisation point; the columns of its global
    Jacobian are [cameras (6C) | β (B) | floor (3)], each when that part is a variable
    (``parts``, :meth:`.world.GlobalVariables.person_parts`)."""

    def __init__(self, config: ProblemConfig, model, layout: str, intr, active, counter):
        self.pc, self.intr, self.active, self.counter = config, intr, np.asarray(active), counter
        self.model, self.layout = model, layout
        self.A = len(self.active)
        self.B = model.n_betas
        self.C = len(intr)
        self._step_w = 1.0 / (THETA_STEP_SCALE * np.broadcast_to(config.smooth_theta, (N_THETA,))[self.active])
        self._theta_step = gtsam.noiseModel.Diagonal.Precisions(self._step_w ** 2)
        self._zero_q = np.zeros(self.A)
        self._diag_q = (np.arange(6, 6 + self.A), np.arange(6, 6 + self.A))
        self.dims = {ord("x"): 6, ord("q"): self.A, ord("b"): self.B, ord("g"): 3, ord("s"): 7, ord("c"): 6}
        self.floor_sel, self.floor_soles = floor_keypoints(LAYOUTS.get(layout))
        self.feet = foot_keypoints(LAYOUTS.get(layout) or ())
        self.parts = (True, False, False, False)
        self.floor_plane = False   # the floor's own information (a plane variable)


    def projector(self, body, h: int, t: int, cams: np.ndarray) -> FrameProjector:
        return FrameProjector(body, self.intr, self.active, K.root(h, t), K.theta(h, t), cams, self.counter,
                              self.parts[0], self.parts[1])

    def blocks(self, h, t, proj, z, w, loss: str, with_globals: bool = False) -> list[ReprojectionBlock]:
        """Person h's keypoint block of frame t over (root, θ); ``with_globals`` also the same
        residuals over the global keys the keypoints see (cameras, β; their whitened Jacobian, for
        the global information)."""
        out = [groups.keypoint_block(h, t, [K.root(h, t), K.theta(h, t)], [6, self.A], proj, z, w, self.pc, loss)]
        keys, dims = [], []
        if self.parts[0]:
            keys, dims = [K.camera(i) for i in range(self.C)], [6] * self.C
        if self.parts[1]:
            keys, dims = keys + [K.shape(h)], dims + [self.B]
        if with_globals and keys:
            glob = groups.keypoint_block(h, t, keys, dims, proj.globals, z, w, self.pc, loss)
            glob.name += " (global variables)"
            out.append(glob)
        return out

    def terms(self, h: int, t: int, prior_root, has, regressed=None, contact=None, contact_prev=None,
              detected: bool = True, floor: bool = False, units=(None, None), body=None, prev=None,
              point=None) -> Terms:
        """Person h's factors of frame t except the keypoint block (:class:`Terms`): the root prior
        at ``prior_root``, θ priors (with ``regressed`` = (mean θ (69,), σ) of the frame's regressor
        views), joint limits, the floor block (``floor``: a floor variable exists; soles weighted by
        ``contact`` (K,) probabilities), the root second difference, the θ step and the planted feet
        between t−1 and t (``contact_prev``, ``contact``; frame t−1's returned ``prev`` = (root
        (4,4), reduced θ) held). ``has(s)``: frame s of person h has variables. ``units``: (world
        units of the root smoothness and the floor, units of the stationary contact) as
        :meth:`.world.GlobalVariables.units`, their values taken at ``point`` (the frame's global
        constants); ``body``: the person's prepared kernel of the layout."""
        pc = self.pc
        xk, qk, bk = K.root(h, t), K.theta(h, t), K.shape(h)
        out = Terms(groups.root_prior(h, t, prior_root, pc), groups.theta_priors(h, t, self.active, pc, regressed),
                    groups.joint_limits(h, t, self.active, pc))
        feet = FrameFeet(body, self.active, xk, qk) if body is not None else None
        if floor and len(self.floor_sel):
            w = floor_contact_weights(contact, self.floor_sel, self.floor_soles, pc)
            make = lambda ev=None, w=w: floor_contact_block(self.model, self.layout, h, t, [xk, qk, bk],  # noqa: E731
                                                            self.active, self.B, K.plane(0), w, detected, pc, ev)
            block = make(feet.floor(self.floor_sel) if feet is not None else None)
            if block is not None:
                out.floor = block
                out.u_floor, out.du_floor = _unit(units[0], point)
                out.exact["floor"] = lambda make=make: make().factor(units[0])
        if pc.temporal and has(t - 1):
            out.step = gtsam.BetweenFactorVector(K.theta(h, t - 1), qk, self._zero_q, self._theta_step)
            if has(t - 2):
                out.pose2 = groups.root_smoothness(h, t - 1, pc, units=units[0] or units[1])
            if pc.contact and contact is not None and contact_prev is not None and len(self.feet):
                keys = [K.root(h, t - 1), K.theta(h, t - 1), xk, qk, bk]
                wp = stationary_weights(contact_prev[self.feet], contact[self.feet], pc.contact_threshold)
                make = lambda ev=None: stationary_contact_block(self.model, self.layout, h, t - 1, keys,  # noqa: E731
                                                                self.active, self.B, wp, pc.contact_sigma, ev)
                ev = None
                if feet is not None and prev is not None:
                    full = np.zeros((1, N_THETA))
                    full[0, self.active] = prev[1]
                    p_prev = body.forward_kinematics(np.asarray(prev[0])[None], full).points[0, self.feet]
                    ev = feet.pair(self.feet, p_prev)
                block = make(ev)
                if block is not None:
                    out.pair = block
                    out.u_pair = _unit(units[1], point)[0]
                    out.exact["pair"] = lambda make=make: make().factor(units[1])
        return out

    def nonlinear(self, terms: Terms, block=None) -> list:
        """The frame's factors as a gtsam graph holds them: :meth:`terms` and the keypoint block."""
        out = terms.single() + terms.temporal()
        if block is not None:
            out.append(block.factor())
        return out

    def _global_columns(self, A: dict, h: int, n_rows: int) -> np.ndarray:
        """The floor block's global Jacobian [cameras | β | floor] from its per-key Jacobians."""
        parts = []
        if self.parts[0]:
            parts.append(np.zeros((n_rows, 6 * self.C)))
        if self.parts[1]:
            parts.append(A[K.shape(h)])
        if self.parts[2]:
            parts.append(A[K.plane(0)])
        if self.parts[3]:
            parts.append(A.get(K.sim3(0), np.zeros((n_rows, 7))))
        return np.hstack(parts)

    def system(self, point, terms: Terms, blocks, h: int, held: dict | None = None, extra=None):
        """Gauss–Newton system of the single-frame terms (keypoint block, root prior, θ priors,
        joint limits, floor, planted feet, ``extra``) at ``point`` over [root (6), θ (A)]: G (n,n),
        g (n,) and f with error ≈ ½(f − 2δᵀg + δᵀGδ); with a global block also (J_body, J_global,
        r) of the rows that see the global variables (keypoints; the floor; ``extra``).
        ``extra``: whitened rows (J_body (m,n), J_cameras (m,6C), r (m,)) of another single-frame
        term over the body and the cameras (a worn camera's head tie, :mod:`.moving`)."""
        n = 6 + self.A
        G, g, f = np.zeros((n, n)), np.zeros(n), 0.0
        glob = []
        if blocks:
            r, Jb = blocks[0].evaluate(point, True)
            J = np.hstack(Jb)
            G = J.T @ J
            g = -(J.T @ r)
            f = float(r @ r)
            if len(blocks) > 1:
                Jg = np.hstack(blocks[1].evaluate(point, True)[1])
                tail = 3 * self.parts[2] + 7 * self.parts[3]
                if tail:
                    Jg = np.hstack([Jg, np.zeros((len(Jg), tail))])
                glob.append((J, Jg, r))
        for fac, cols in [(terms.prior, slice(0, 6))] + [(q, slice(6, n)) for q in terms.theta] + \
                ([(terms.limits, slice(6, n))] if terms.limits is not None else []):
            A, r = rows(fac, point)
            G[cols, cols] += A.T @ A
            g[cols] -= A.T @ r
            f += float(r @ r)
        for block, u in ((terms.floor, terms.u_floor), (terms.pair, terms.u_pair)):
            if block is None:
                continue
            r0, Js = block.evaluate(point, True)
            r = u * r0
            # floor keys (root, θ, β, plane); planted feet (root, θ of t−1 held, root, θ of t, β)
            J = u * (np.hstack(Js[:2]) if block is terms.floor else np.hstack(Js[2:4]))
            G += J.T @ J
            g -= J.T @ r
            f += float(r @ r)
            if held is not None and block is terms.floor and self.floor_plane:
                held["floor"] = (J, u * Js[3], r, int((block.wc > 0).sum()))
            if block is terms.floor and any(self.parts[1:]):
                A = {K.shape(h): u * Js[2], K.plane(0): u * Js[3]}
                if self.parts[3]:  # r = u(S)·r₀: ∂r/∂ξ_S = r₀ ⊗ ∂u/∂ξ_S (graph.contact.source_units)
                    A[K.sim3(0)] = np.outer(r0, terms.du_floor)
                glob.append((J, self._global_columns(A, h, len(r)), r))
        if extra is not None:
            Jx, Jxc, rx = extra
            G, g, f = G + Jx.T @ Jx, g - Jx.T @ rx, f + float(rx @ rx)
            if self.parts[0]:
                tail = self.B * self.parts[1] + 3 * self.parts[2] + 7 * self.parts[3]
                glob.append((Jx, np.hstack([Jxc, np.zeros((len(rx), tail))]), rx))
        if not glob:
            return G, g, f, None
        return G, g, f, tuple(np.concatenate(x) for x in zip(*glob))

    def linear(self, point, terms: Terms, blocks, keys, graph, h: int, anchored: bool = False, collect=None,
               extra=None):
        """Add the frame's factors linearised at ``point`` to ``graph`` as native factors: one
        HessianFactor over (root, θ) of the single-frame terms (measured: iSAM2 eliminates Hessian
        factors ≈ 1.6× faster than the same Jacobian factors), the root second difference as a
        HessianFactor over the roots (global constants held), the θ step (native, linear).
        Returns the frame's global information (its body marginalised: (S, s, f) over its global
        columns, or None) and, with a floor, the floor's own (its body marginalised, the other
        global variables held: (S, s, f) over the plane's 3 coordinates and the number of soles
        in contact; or None). With ``collect`` (a list: a segment whose bodies
        are marginalised together, :func:`segment_information`) the frame's system over (root, θ,
        globals) and its temporal terms — the planted feet with both frames variable, as the
        batch's — are appended there instead, and None is returned.

        The marginalised body includes the root prior only when it is ``anchored`` (centred on a
        fixed initialisation, as the batch's: warm-up and entry frames): centred on the
        prediction it is no measurement — the prediction comes from the estimates the cameras
        gave — and letting it in made the uncalibrated world's gauge drift 0.3 m per camera step.
        The planted feet held at frame t−1 stay in (they anchor the world to the last estimate
        at 5 mm, and so hold its scale near the warm-up's): measured on static4, 300 frames,
        uncalibrated, W-MPJPE seeds 0/1/2 23.2 / 33.2 / 13.2 mm with them, 40.7 / 41.9 / 14.7
        without (the frames' information then lets the world shrink). ``extra``: as in
        :meth:`system` (a wearer's head tie)."""
        held = {}
        G, g, f, glob = self.system(point, terms, blocks, h, held, extra)
        graph.add(gtsam.LinearContainerFactor(hessian_factor(keys, [6, self.A], G, g, f), point))
        n = 1
        if terms.pose2 is not None:
            frame_keys = [k for k in terms.pose2.keys() if gtsam.Symbol(k).chr() == ord("x")]
            graph.add(gtsam.LinearContainerFactor(restricted(terms.pose2, point, frame_keys, self.dims), point))
            n += 1
        if terms.step is not None:
            graph.add(terms.step)
            n += 1
        self.counter["factors_added"] += n
        if glob is None and collect is None and "floor" not in held:
            return None, None
        return self._information(point, terms, keys, G, g, f, glob, held, anchored, collect)

    def information(self, point, terms: Terms, blocks, h: int, extra=None):
        """The frame's global information as :meth:`linear` returns it, without adding factors
        (a wearer whose camera lost tracking: its head tie informs the camera only)."""
        held = {}
        G, g, f, glob = self.system(point, terms, blocks, h, held, extra)
        if glob is None and "floor" not in held:
            return None, None
        return self._information(point, terms, None, G, g, f, glob, held, False, None)

    def _information(self, point, terms, keys, G, g, f, glob, held, anchored, collect):
        """The body marginalised from the frame's system (:meth:`linear`)."""
        G, g = G.copy(), g.copy()
        if not anchored:  # the system without the root prior (see above)
            A, r0 = rows(terms.prior, point)
            G[:6, :6] -= A.T @ A
            g[:6] += A.T @ r0
            f -= float(r0 @ r0)
        if collect is not None:
            self._collect(point, terms, keys, G, g, f, glob, collect)
            return None, None
        try:
            L = np.linalg.cholesky(G)
        except np.linalg.LinAlgError:
            return None, None   # the body is not determined without the prior: no global information
        y = np.linalg.solve(L, g)
        info = floor = None
        if glob is not None:
            J, Jg, r = glob
            Y = np.linalg.solve(L, J.T @ Jg)
            info = (Jg.T @ Jg - Y.T @ Y, -(Jg.T @ r) - Y.T @ y, f - float(y @ y))
        if "floor" in held:
            J, Jp, r, n = held["floor"]
            Y = np.linalg.solve(L, J.T @ Jp)
            floor = (Jp.T @ Jp - Y.T @ Y, -(Jp.T @ r) - Y.T @ y, float(r @ r) - float(y @ y), n)
        return info, floor

    def _collect(self, point, terms: Terms, keys, G, g, f, glob, collect: list) -> None:
        """Append the frame's linear system over (root, θ, z = its globals) and its temporal terms."""
        xk, qk = keys
        if glob is None:
            collect.append(hessian_factor([xk, qk], [6, self.A], G, g, f))
        else:
            J, Jg, r = glob
            n = 6 + self.A
            Gf = np.block([[G, J.T @ Jg], [Jg.T @ J, Jg.T @ Jg]])
            gf = np.concatenate([g, -(Jg.T @ r)])
            collect.append(hessian_factor([xk, qk, _Z], [6, self.A, Jg.shape[1]], Gf, gf, f))
        if terms.pose2 is not None:
            collect.append(restricted(terms.pose2, point, [k for k in terms.pose2.keys()
                                                           if gtsam.Symbol(k).chr() == ord("x")], self.dims))
        if terms.step is not None:
            collect.append(terms.step.linearize(point))
        if "pair" in terms.exact:
            pair = terms.exact["pair"]()
            collect.append(restricted(pair, point, [k for k in pair.keys()
                                                    if gtsam.Symbol(k).chr() in (ord("x"), ord("q"))], self.dims))

    def prefit(self, point, terms: Terms, blocks, keys, h: int) -> None:
        """One Gauss–Newton step on the frame's variables ``keys`` (root, θ) with frames t−1, t−2
        held at their returned estimates (a better linearisation point for iSAM2; the caller's
        keypoint loss is the pre-fit's). Updates ``point`` in place."""
        xk, qk = keys
        Lam, eta, _, _ = self.system(point, terms, blocks[:1], h)   # a head tie: in the linearisation only
        if terms.pose2 is not None:
            r, A = split(terms.pose2, point, self.dims)
            Lam[:6, :6] += A[xk].T @ A[xk]
            eta[:6] -= A[xk].T @ r
        if terms.step is not None:
            q_prev = point.atVector(terms.step.keys()[0])
            rq = self._step_w * (point.atVector(qk) - q_prev)
            Lam[self._diag_q] += self._step_w ** 2
            eta[6:] -= self._step_w * rq
        # numpy's LAPACK, not scipy's: scipy's OpenBLAS wakes its own threads, whose spinning on 2
        # shared cores measured 16 ms per frame
        delta = np.linalg.solve(Lam, eta)
        point.update(xk, point.atPose3(xk).retract(delta[:6]))
        point.update(qk, point.atVector(qk) + delta[6:])


__all__ = ["FrameFactors", "FrameProjector", "Terms", "held", "hessian_factor", "restricted", "rows",
           "segment_information", "split"]

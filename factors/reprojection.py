"""One factor for all 2D observations of one state: e.g. a person in frame t seen by every camera.

Residual (dimension 2M for M observations, camera-major): for observation m with measured pixel
z_m, weight w_m ≥ 0 (detector confidence; 0 = missing) and pixel sigma σ,

    e_m = √w_m · (π_m(x) − z_m) / σ,        r_m = s(‖e_m‖) · e_m     (factors.robust)

so the factor's error is Σ_m ρ(‖e_m‖) under ``noiseModel.Unit``. Rows of missing observations,
and of observations the projector reports invalid (behind the camera), are exactly zero (value
and Jacobian), so the dimension never changes.

Jacobians: ∂r_m/∂x_k = D_m · (√w_m / σ) · ∂π_m/∂x_k with D_m = ∂r_m/∂e_m.

The geometry is injected: ``projector(values, frame, jacobians) -> (uv (M, 2), valid (M,),
∂uv/∂x (M, 2, Σd_k))`` with the Jacobian columns of the keys side by side in the factor's key
order, with respect to gtsam's local coordinates (right perturbation for poses). A projector may batch many
frames behind one call and cache them; the factor only asks for its own frame.

Batched evaluation: a projector that also offers ``batch(values, frame, jacobians, parts=True) ->
(version, slot, uv (N, M, 2), valid (N, M), parts)`` — every slot (frame) of the projector at once,
``version`` changing whenever it recomputed, ``parts`` one ``(rows, J (N, R, 2, d_k))`` per key
(the observations ``rows`` (a slice, R of them) outside which ∂uv/∂x_k is zero), or None without
Jacobians or with ``parts=False`` — and ``batch_slot(frame)`` lets every block of that projector (same loss and dimensions) share one
:class:`BlockSet`: the residuals and Jacobians of all its blocks are computed in one vectorised
pass (the same arithmetic as :meth:`ReprojectionBlock.evaluate`), each factor then takes its slice.
"""

from __future__ import annotations

from typing import Callable, Sequence

import gtsam
import numpy as np

from factors.jacobians import FactorShapeError, custom_factor
from factors.robust import LOSSES, robustify

Projector = Callable[[gtsam.Values, int, bool], tuple[np.ndarray, np.ndarray, np.ndarray | None]]


class ReprojectionBlock:
    """The residual model of one block factor; :meth:`factor` makes the gtsam factor."""

    def __init__(self, keys: Sequence[int], dims: Sequence[int], projector: Projector, frame: int,
                 measured, weights, sigma: float, loss: str = "l2", loss_c: float = 3.0, name: str = ""):
        z = np.asarray(measured, dtype=np.float64).reshape(-1, 2)
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if len(w) != len(z):
            raise FactorShapeError(f"{name}: {len(w)} weights for {len(z)} observations")
        missing = ~np.isfinite(z).all(axis=1) | ~np.isfinite(w) | (w <= 0)
        if np.any(w[~missing] < 0):
            raise FactorShapeError(f"{name}: negative weights")
        if not sigma > 0:
            raise FactorShapeError(f"{name}: sigma must be positive, got {sigma}")
        if loss not in LOSSES:
            raise FactorShapeError(f"{name}: unknown loss {loss!r}; available: {', '.join(LOSSES)}")
        self.keys = [int(k) for k in keys]
        self.dims = [int(d) for d in dims]
        self.total = sum(self.dims)
        self.splits = np.cumsum(self.dims)[:-1]
        self.projector, self.frame = projector, int(frame)
        self.z = np.where(missing[:, None], 0.0, z)
        self.sw = np.where(missing, 0.0, np.sqrt(np.where(missing, 0.0, w))) / sigma
        self.loss, self.loss_c = loss, float(loss_c)
        self.rows = 2 * len(z)
        self.name = name or f"reprojection block (frame {frame})"

    def evaluate(self, values: gtsam.Values, jacobians: bool):
        """Residual r (2M,) and, if asked, the Jacobians [(2M, d_k)] in key order."""
        uv, valid, J = self.projector(values, self.frame, jacobians)
        sw = self.sw * np.asarray(valid, dtype=np.float64)
        e = sw[:, None] * (np.asarray(uv) - self.z)
        r, D = robustify(e, self.loss, self.loss_c, jacobians)
        if not jacobians:
            return r.reshape(-1), None
        G = D * sw[:, None, None]  # (M, 2, 2): ∂r/∂uv
        J = np.asarray(J)
        if J.shape != (len(self.z), 2, self.total):
            raise FactorShapeError(f"{self.name}: projector Jacobian has shape {J.shape}, expected "
                                   f"({len(self.z)}, 2, {self.total})")
        A = np.matmul(G, J).reshape(self.rows, self.total)
        return r.reshape(-1), np.hsplit(A, self.splits)

    def weights(self, values: gtsam.Values) -> np.ndarray:
        """Robust weight s(‖e_m‖)² per observation (1 = inlier-like, → 0 = rejected); NaN if missing."""
        r, _ = self.evaluate(values, False)
        uv, valid, _ = self.projector(values, self.frame, False)
        e = (self.sw * np.asarray(valid, float))[:, None] * (np.asarray(uv) - self.z)
        n2 = np.einsum("mi,mi->m", e, e)
        r2 = np.einsum("mi,mi->m", r.reshape(-1, 2), r.reshape(-1, 2))
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.where(n2 > 1e-18, r2 / n2, 1.0)
        return np.where(self.sw > 0, w, np.nan)

    def factor(self) -> gtsam.CustomFactor:
        """The gtsam factor; batched through the projector's :class:`BlockSet` when it has ``batch``."""
        if not callable(getattr(self.projector, "batch", None)):
            return custom_factor(self.keys, self.rows, self.dims, self.evaluate, self.name)
        shared = BlockSet.of(self)
        return custom_factor(self.keys, self.rows, self.dims,
                             lambda values, jacobians: shared.evaluate(self, values, jacobians), self.name)


class BlockSet:
    """The :class:`ReprojectionBlock` s of one batched projector (module docstring), evaluated together.

    Per slot n (the projector's frames) it keeps z (M, 2) and √w/σ (M,) of the block of that slot
    (zeros for slots without one); at a new projector ``version`` it computes r (N, 2M) and, per
    key k, the Jacobians as an (N, d_k, 2M) array whose slot n transposed is block n's (2M × d_k)
    matrix (Fortran order, handed to gtsam without a copy). Once every block has taken its
    Jacobians the arrays are dropped (their memory is free again while gtsam eliminates)."""

    def __init__(self, projector, loss: str, loss_c: float, rows: int, dims):
        self.projector, self.loss, self.loss_c, self.rows, self.dims = projector, loss, loss_c, rows, list(dims)
        self.blocks: dict[int, ReprojectionBlock] = {}
        self._z = self._sw = None
        self._version = None
        self._jac = False
        self._r = self._A = None
        self._served: set[int] = set()  # slots whose Jacobians were handed out at this version

    @staticmethod
    def of(block: "ReprojectionBlock") -> "BlockSet":
        """The set of ``block``'s projector for its loss and dimensions (created on first use)."""
        sets = getattr(block.projector, "_block_sets", None)
        if sets is None:
            sets = {}
            block.projector._block_sets = sets
        key = (block.loss, block.loss_c, block.rows, tuple(block.dims))
        if key not in sets:
            sets[key] = BlockSet(block.projector, block.loss, block.loss_c, block.rows, block.dims)
        sets[key].blocks[block.frame] = block
        sets[key]._version = None  # a new member: recompute on the next call
        sets[key]._z = None
        return sets[key]

    def _members(self, n_slots: int, slot_of):
        M = self.rows // 2
        z, sw = np.zeros((n_slots, M, 2)), np.zeros((n_slots, M))
        for frame, b in self.blocks.items():
            n = slot_of(frame)
            z[n], sw[n] = b.z, b.sw
        self._z, self._sw = z, sw

    def evaluate(self, block: "ReprojectionBlock", values: gtsam.Values, jacobians: bool):
        version, n, uv, valid, _ = self.projector.batch(values, block.frame, jacobians, parts=False)
        if self._version != version or (jacobians and not self._jac):
            parts = self.projector.batch(values, block.frame, jacobians)[4] if jacobians else None
            if self._z is None or len(self._z) != len(uv):
                self._members(len(uv), lambda t: self.projector.batch_slot(t))
            sw = self._sw * np.asarray(valid, dtype=np.float64)
            e = sw[..., None] * (np.asarray(uv) - self._z)
            r, D = robustify(e, self.loss, self.loss_c, jacobians)
            N = len(uv)
            self._r = r.reshape(N, self.rows)
            self._A = None
            if jacobians:
                G = D * sw[..., None, None]  # (N, M, 2, 2): ∂r/∂uv
                if len(parts) != len(self.dims):
                    raise FactorShapeError(f"{block.name}: projector gave {len(parts)} Jacobian parts for "
                                           f"{len(self.dims)} keys")
                self._A = []
                for (rows, J), d in zip(parts, self.dims):
                    rows = slice(None) if rows is None else rows
                    J = np.asarray(J)
                    Gr = G[:, rows]
                    if J.shape != Gr.shape[:2] + (2, d):
                        raise FactorShapeError(f"{block.name}: projector Jacobian part has shape {J.shape}, "
                                               f"expected {Gr.shape[:2] + (2, d)}")
                    A = np.zeros((N, d, self.rows))
                    r0, r1, _ = rows.indices(self.rows // 2)
                    # (G J)[a] = G[a, 0]·J[0] + G[a, 1]·J[1], written straight into A's layout
                    view = A[:, :, 2 * r0:2 * r1].reshape(N, d, r1 - r0, 2)
                    Jt = J.transpose(0, 3, 1, 2)  # (N, d, R, 2)
                    for a in range(2):
                        view[..., a] = Gr[None, :, :, a, 0].transpose(1, 0, 2) * Jt[..., 0] \
                            + Gr[None, :, :, a, 1].transpose(1, 0, 2) * Jt[..., 1]
                    self._A.append(A)
            self._version, self._jac = version, jacobians
            self._served = set()
        if not jacobians:
            return self._r[n], None
        out = [A[n].T for A in self._A]
        self._served.add(n)
        if len(self._served) == len(self.blocks):
            # every block has its Jacobians (one linearisation): free the arrays before gtsam
            # eliminates; a later request at the same point recomputes them
            self._A, self._jac = None, False
        return self._r[n], out

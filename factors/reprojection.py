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
        r, D = robustify(e, self.loss, self.loss_c)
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
        return custom_factor(self.keys, self.rows, self.dims, self.evaluate, self.name)

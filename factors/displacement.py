"""Weighted displacement of points between two states: e.g. planted feet that must not slide.

Residual (dimension 3M for M points): r_m = w_m · d_m / σ, with d_m (3,) the displacement of
point m between the two states (metres, world) and w_m ≥ 0 its weight (0 = no constraint: a zero
row, so the dimension never changes). Jacobian: ∂r_m/∂x = (w_m/σ) · ∂d_m/∂x.

The geometry is injected: ``evaluator(values, jacobians) -> (d (M, 3), ∂d/∂x (M, 3, Σd_k))``
with the Jacobian columns of the keys side by side in the factor's key order (gtsam local
coordinates).
"""

from __future__ import annotations

from typing import Callable, Sequence

import gtsam
import numpy as np

from factors.jacobians import FactorShapeError, custom_factor


class DisplacementBlock:
    def __init__(self, keys: Sequence[int], dims: Sequence[int], evaluator: Callable, weights,
                 sigma: float, name: str = "displacement block"):
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if np.any(~np.isfinite(w)) or np.any(w < 0):
            raise FactorShapeError(f"{name}: weights must be finite and ≥ 0")
        if not sigma > 0:
            raise FactorShapeError(f"{name}: sigma must be positive, got {sigma}")
        self.keys, self.dims = [int(k) for k in keys], [int(d) for d in dims]
        self.total, self.splits = sum(self.dims), np.cumsum(self.dims)[:-1]
        self.evaluator, self.scale, self.name = evaluator, w / sigma, name
        self.rows = 3 * len(w)

    def evaluate(self, values: gtsam.Values, jacobians: bool):
        d, J = self.evaluator(values, jacobians)
        r = (self.scale[:, None] * np.asarray(d)).reshape(-1)
        if not jacobians:
            return r, None
        J = np.asarray(J)
        if J.shape != (len(self.scale), 3, self.total):
            raise FactorShapeError(f"{self.name}: evaluator Jacobian has shape {J.shape}, expected "
                                   f"({len(self.scale)}, 3, {self.total})")
        A = (self.scale[:, None, None] * J).reshape(self.rows, self.total)
        return r, np.hsplit(A, self.splits)

    def factor(self, units=None) -> gtsam.CustomFactor:
        """The gtsam factor; ``units`` see :func:`factors.jacobians.custom_factor`."""
        return custom_factor(self.keys, self.rows, self.dims, self.evaluate, self.name, units=units)

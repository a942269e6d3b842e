"""One-sided bounds on components of a vector variable (e.g. joint angles that may not hyperextend).

For components i_n with sign s_n and bound b_n, the residual (dimension N) is

    r_n = max(0, b_n − s_n·x[i_n]) / σ,      ∂r_n/∂x[i_n] = −s_n/σ where active, else 0,

zero inside the allowed half-line {s·x ≥ b}. Units are those of x (rad for joint angles).
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.jacobians import custom_factor


def hinge(key: int, dim: int, index, sign, bound, sigma: float) -> gtsam.CustomFactor:
    index = np.asarray(index, dtype=np.int64)
    sign = np.asarray(sign, dtype=np.float64)
    bound = np.asarray(bound, dtype=np.float64)
    N = len(index)
    if not (len(sign) == len(bound) == N) or np.any((index < 0) | (index >= dim)):
        raise ValueError("hinge: index, sign and bound must have one entry per bounded component within dim")
    rows = np.arange(N)
    name = "hinge limits"

    def evaluate(values, jacobians):
        x = values.atVector(key)
        gap = bound - sign * x[index]
        active = gap > 0
        r = np.where(active, gap, 0.0) / sigma
        if not jacobians:
            return r, None
        J = np.zeros((N, dim))
        J[rows, index] = np.where(active, -sign / sigma, 0.0)
        return r, [J]

    return custom_factor([key], N, (dim,), evaluate, name)

"""The contract every factor passes: analytic vs numerical Jacobians on the manifold, and the
error being ½‖whitened residual‖².

Numerical Jacobians use central differences through ``Values.retract`` (so they are taken in
the same local coordinates gtsam uses: right perturbation for poses).
"""

from __future__ import annotations

import gtsam
import numpy as np


def _whitened(factor, values) -> np.ndarray:
    return np.asarray(factor.whitenedError(values), dtype=np.float64)


def numerical_jacobians(factor, values: gtsam.Values, h: float = 1e-6) -> list[np.ndarray]:
    zero = values.zeroVectors()
    out = []
    for key in factor.keys():
        d = zero.at(key).size
        cols = []
        for j in range(d):
            plus, minus = gtsam.VectorValues(), gtsam.VectorValues()
            for k in factor.keys():
                v = np.zeros(zero.at(k).size)
                vp, vm = v.copy(), v.copy()
                if k == key:
                    vp[j], vm[j] = h, -h
                plus.insert(k, vp)
                minus.insert(k, vm)
            cols.append((_whitened(factor, values.retract(plus)) - _whitened(factor, values.retract(minus))) / (2 * h))
        out.append(np.column_stack(cols))
    return out


def analytic_jacobians(factor, values: gtsam.Values) -> list[np.ndarray]:
    """Whitened Jacobians from ``linearize`` (A of the JacobianFactor, split per key)."""
    lin = factor.linearize(values)
    A = lin.jacobian()[0]
    zero = values.zeroVectors()
    out, c = [], 0
    for key in factor.keys():
        d = zero.at(key).size
        out.append(A[:, c:c + d])
        c += d
    b = lin.jacobian()[1]
    np.testing.assert_allclose(-b, _whitened(factor, values), rtol=1e-9, atol=1e-12)
    return out


def check_factor(factor, values: gtsam.Values, rtol: float = 1e-5, atol: float = 1e-7, h: float = 1e-6):
    """Assert the factor's contract at ``values``; returns the analytic Jacobians."""
    r = _whitened(factor, values)
    assert np.all(np.isfinite(r)), "residual has NaN/inf"
    np.testing.assert_allclose(factor.error(values), 0.5 * r @ r, rtol=1e-10, atol=1e-14)
    A = analytic_jacobians(factor, values)
    N = numerical_jacobians(factor, values, h)
    for key, a, n in zip(factor.keys(), A, N):
        assert np.all(np.isfinite(a)), f"Jacobian of {gtsam.DefaultKeyFormatter(key)} has NaN"
        scale = max(1.0, np.abs(n).max())
        np.testing.assert_allclose(a, n, rtol=rtol, atol=atol * scale,
                                   err_msg=f"Jacobian of {gtsam.DefaultKeyFormatter(key)}")
    return A

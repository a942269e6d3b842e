"""Handing Jacobians to gtsam safely.

A ``CustomFactor`` callback that forgets an ``H[i]``, writes one in place, gives it the wrong
number of rows or passes a 1-D array for a 1×n Jacobian segfaults gtsam 4.3; a wrong number of
columns is silently accepted and makes LM wrong. Every callback in this package therefore goes
through :func:`assign`, which checks the shape against the factor's declared dimensions.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.errors import FactorShapeError


def check_residual(e, rows: int, name: str) -> np.ndarray:
    e = np.ascontiguousarray(e, dtype=np.float64).reshape(-1)
    if e.shape != (rows,):
        raise FactorShapeError(f"{name}: residual has {e.size} rows, the factor declares {rows}")
    return e


def assign(H, jacobians, rows: int, dims, name: str) -> None:
    """Store ``jacobians[i]`` (rows × dims[i]) into ``H[i]`` for every key, after checking shapes."""
    if H is None:
        return
    if len(jacobians) != len(dims):
        raise FactorShapeError(f"{name}: {len(jacobians)} Jacobians for {len(dims)} keys")
    for i, (J, d) in enumerate(zip(jacobians, dims)):
        J = np.asarray(J, dtype=np.float64)
        if J.ndim != 2 or J.shape != (rows, d):
            raise FactorShapeError(f"{name}: Jacobian {i} has shape {J.shape}, expected ({rows}, {d})")
        H[i] = np.asfortranarray(J)  # a new array each call, never written in place


def custom_factor(keys, rows: int, dims, evaluate, name: str, units=None) -> gtsam.CustomFactor:
    """A ``CustomFactor`` under ``noiseModel.Unit(rows)`` whose callback is
    ``evaluate(values, jacobians: bool) -> (r (rows,), [J_k (rows × dims[k])] or None)``, with
    every residual and Jacobian shape-checked before gtsam sees it.

    ``units = (key, dim, fn[, rows_mask])``: the residual rows ``rows_mask`` (default all) are
    measured in units of a size variable — r'_m = u·r_m with ``fn(values) -> (u, ∂u/∂y (dim,))``
    for the variable ``key`` (dimension ``dim``; appended to the keys unless already one of
    them): J'_k = u·J_k on those rows, plus r ⊗ ∂u/∂y in the columns of ``key``. A metric residual in units of the world's scale is scale-free: it
    cannot pull the world smaller, as every "less motion" prior in metres would."""
    keys = [int(k) for k in keys]
    dims = [int(d) for d in dims]
    if units is not None:
        ukey, udim, ufn = int(units[0]), int(units[1]), units[2]
        mask = np.ones(rows, bool) if len(units) < 4 else np.asarray(units[3], bool).reshape(rows)
        if ukey in keys:
            pos = keys.index(ukey)
            if dims[pos] != udim:
                raise FactorShapeError(f"{name}: units key has dimension {dims[pos]} in the factor, {udim} given")
        else:
            pos = len(keys)
        inner, n_inner = evaluate, len(keys)

        def evaluate(values, jacobians):
            r, J = inner(values, jacobians)
            r = check_residual(r, rows, name)
            u, du = ufn(values)
            f = np.where(mask, u, 1.0)
            if not jacobians:
                return f * r, None
            J = [f[:, None] * np.asarray(Jk, dtype=np.float64) for Jk in J]
            if pos == n_inner:
                J.append(np.zeros((rows, udim)))
            J[pos] = J[pos] + np.outer(np.where(mask, r, 0.0), np.asarray(du, dtype=np.float64).reshape(udim))
            return f * r, J

        if pos == len(keys):
            keys, dims = keys + [ukey], dims + [udim]

    def callback(this, values, H):
        r, J = evaluate(values, H is not None)
        if H is not None:
            assign(H, J, rows, dims, name)
        return check_residual(r, rows, name)

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(rows), keys, callback)


def positive_sigma(x, name: str, factor: str) -> float:
    """``x`` as a positive finite float, else :class:`FactorShapeError` naming ``factor`` and ``name``."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        raise FactorShapeError(f"{factor}: {name} must be a positive number, got {x!r}") from None
    if not (np.isfinite(x) and x > 0):
        raise FactorShapeError(f"{factor}: {name} must be positive and finite, got {x}")
    return x

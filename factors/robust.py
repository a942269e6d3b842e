"""Robust losses applied as residual transforms on 2-vector blocks.

For a whitened block e (2,) with norm n, the factor returns r = s(n)·e with s(n) = √(2ρ(n))/n,
so that ½‖r‖² = ρ(n) exactly: the factor's error is the robust cost, consistent with what LM
measures, under a plain ``noiseModel.Unit``. The Jacobian is ∂r/∂e = s·I + (s'(n)/n)·e·eᵀ.
One weight per keypoint (not per coordinate, not per factor): an outlier detection is rejected
as a whole while the other keypoints of the same factor keep their full weight.

Losses (c in whitened units): ``l2`` ρ = n²/2; ``huber`` ρ = n²/2 (n ≤ c), c·n − c²/2 (n > c);
``cauchy`` ρ = (c²/2)·log(1 + n²/c²); ``geman_mcclure`` ρ = (n²/2)·c²/(c² + n²).
"""

from __future__ import annotations

import numpy as np

LOSSES = ("l2", "huber", "cauchy", "geman_mcclure")


def scale(loss: str, c: float, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """s(n) and s'(n)/n for block norms ``n`` (…,); smooth and finite at n = 0."""
    n = np.asarray(n, dtype=np.float64)
    if loss == "l2":
        return np.ones_like(n), np.zeros_like(n)
    if loss == "geman_mcclure":
        q = c * c + n * n
        return c / np.sqrt(q), -c / (q * np.sqrt(q))
    if loss == "huber":
        big = n > c
        nb = np.where(big, n, 2.0 * c)  # safe values where inactive
        root = np.sqrt(2.0 * c * nb - c * c)
        s = np.where(big, root / nb, 1.0)
        ds = np.where(big, c * (c - nb) / (nb**3 * root), 0.0)
        return s, ds
    if loss == "cauchy":
        x = (n / c) ** 2
        small = x < 1e-8
        xs = np.where(small, 1.0, x)
        L = np.log1p(xs)
        nn = np.where(small, 1.0, n)
        s = np.where(small, 1.0 - x / 4.0, c * np.sqrt(L) / nn)
        ds = np.where(small, -1.0 / (2.0 * c * c),
                      c * (nn**2 / (c * c * np.sqrt(L) * (1.0 + xs)) - np.sqrt(L)) / nn**3)
        return s, ds
    raise ValueError(f"unknown robust loss {loss!r}; available: {', '.join(LOSSES)}")


def robustify(e: np.ndarray, loss: str, c: float, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Transform whitened blocks ``e`` (…, 2) → r (…, 2) and ∂r/∂e (…, 2, 2) (None without
    ``jacobian``)."""
    n = np.sqrt(np.einsum("...i,...i->...", e, e))
    s, ds = scale(loss, c, n)
    r = s[..., None] * e
    if not jacobian:
        return r, None
    D = s[..., None, None] * np.eye(2) + ds[..., None, None] * e[..., :, None] * e[..., None, :]
    return r, D


def loss_value(loss: str, c: float, n: np.ndarray) -> np.ndarray:
    """ρ(n): the cost of blocks of norm n (for tests and statistics)."""
    s, _ = scale(loss, c, n)
    return 0.5 * (s * n) ** 2

"""The ground plane: contact / penetration of body keypoints, and the floor normal tied to gravity.

Plane convention (ours, and gtsam's — verified numerically: ``OrientedPlane3.transform`` maps
d to n·t + d, which is the law of n·x + d = 0): a plane (n, d), ‖n‖ = 1, is {x : n·x + d = 0}; the
signed height of a point is h(x) = n·x + d (m), positive on the side n points to (n = up for a
floor, so the floor z = z0 is (n, d) = ([0, 0, 1], −z0)). Use :func:`plane_from_nd` /
:func:`plane_to_nd` rather than the gtsam constructor.

Local coordinates of an ``OrientedPlane3`` in ``Values.retract`` (verified numerically): δ =
[δn (2), δd], n' = Unit3 retract of n along its ``basis()`` B (3×2), d' = d + δd; so
∂n/∂δn = B and ∂h/∂δ = [xᵀB, 1].
"""

from __future__ import annotations

from typing import Callable, Sequence

import gtsam
import numpy as np

from factors.jacobians import FactorShapeError, custom_factor


def plane_from_nd(n, d: float) -> gtsam.OrientedPlane3:
    """The plane {x : n·x + d = 0} as a gtsam ``OrientedPlane3`` (n (3,) any non-zero length;
    (n, d) are divided by ‖n‖). n is the side of positive height (up, for a floor)."""
    n = np.asarray(n, dtype=np.float64)
    if n.shape != (3,) or not np.all(np.isfinite(n)) or not np.linalg.norm(n) > 0:
        raise FactorShapeError(f"plane_from_nd: n must be a finite non-zero (3,) vector, got {n!r}")
    if not np.isfinite(d):
        raise FactorShapeError(f"plane_from_nd: d must be finite, got {d!r}")
    k = np.linalg.norm(n)
    return gtsam.OrientedPlane3(gtsam.Unit3(n / k), float(d) / k)


def plane_to_nd(plane: gtsam.OrientedPlane3) -> tuple[np.ndarray, float]:
    """(n (3,) unit, d) with the plane = {x : n·x + d = 0}, n the positive-height side."""
    return np.asarray(plane.normal().point3(), dtype=np.float64), float(plane.distance())


def signed_height(plane: gtsam.OrientedPlane3, points) -> np.ndarray:
    """h = n·p + d (m) of points (..., 3): positive above (on n's side of) the plane."""
    n, d = plane_to_nd(plane)
    return np.asarray(points, dtype=np.float64) @ n + d


class PlaneContactBlock:
    """Contact and penetration of M world points (feet, hands) against a plane variable.

    The points come from an injected ``evaluator(values, jacobians) -> (p (M,3), ∂p/∂x (M,3,Σd_k))``
    over ``keys`` / ``dims`` (as in :class:`factors.displacement.DisplacementBlock`); the plane is an
    ``OrientedPlane3`` variable ``plane_key``, the LAST key of the factor (3 dof). With
    h_m = n·p_m + d (m), contact weight w_m ≥ 0 (contact probability; 0 = a zero row)::

        r = [ w_m·h_m / σ_contact                 (m = 1..M: distance to the plane in contact)
              max(0, −h_m) / σ_penetration ]      (m = 1..M: one-sided, always active below)

    (2M rows, fixed). Jacobians, with ∂h_m/∂x = nᵀ·∂p_m/∂x and ∂h_m/∂δ_plane = [p_mᵀ·B, 1]
    (B = n.basis()): contact rows (w_m/σ_c)·∂h_m; penetration rows −∂h_m/σ_p where h_m < 0, else 0
    (at h_m = 0 exactly the row is inactive: its derivative is the one from above).
    ``factor(units)``: see :func:`factors.jacobians.custom_factor`.
    """

    def __init__(self, keys: Sequence[int], dims: Sequence[int], evaluator: Callable, plane_key: int,
                 contact_weights, sigma_contact: float, sigma_penetration: float,
                 name: str = "plane contact block"):
        w = np.asarray(contact_weights, dtype=np.float64).reshape(-1)
        if len(w) == 0 or np.any(~np.isfinite(w)) or np.any(w < 0):
            raise FactorShapeError(f"{name}: contact_weights must be a non-empty (M,) array, finite and ≥ 0")
        for label, s in (("sigma_contact", sigma_contact), ("sigma_penetration", sigma_penetration)):
            if not (np.isfinite(s) and s > 0):
                raise FactorShapeError(f"{name}: {label} must be positive and finite, got {s}")
        if len(keys) != len(dims):
            raise FactorShapeError(f"{name}: {len(keys)} keys for {len(dims)} dims")
        self.keys = [int(k) for k in keys] + [int(plane_key)]
        self.dims = [int(d) for d in dims] + [3]
        self.total = sum(self.dims[:-1])
        self.splits = np.cumsum(self.dims)[:-1]
        self.evaluator, self.name = evaluator, name
        self.wc, self.ip = w / float(sigma_contact), 1.0 / float(sigma_penetration)
        self.M = len(w)
        self.rows = 2 * self.M

    def heights(self, values: gtsam.Values) -> np.ndarray:
        """Signed heights h (M,) in metres at ``values``."""
        p, _ = self.evaluator(values, False)
        return signed_height(values.atOrientedPlane3(self.keys[-1]), np.asarray(p).reshape(self.M, 3))

    def evaluate(self, values: gtsam.Values, jacobians: bool):
        p, J = self.evaluator(values, jacobians)
        p = np.asarray(p, dtype=np.float64)
        if p.shape != (self.M, 3):
            raise FactorShapeError(f"{self.name}: evaluator points have shape {p.shape}, expected ({self.M}, 3)")
        plane = values.atOrientedPlane3(self.keys[-1])
        unit = plane.normal()
        n, d = np.asarray(unit.point3(), dtype=np.float64), float(plane.distance())
        h = p @ n + d
        below = h < 0
        r = np.concatenate([self.wc * h, np.where(below, -h, 0.0) * self.ip])
        if not jacobians:
            return r, None
        J = np.asarray(J, dtype=np.float64)
        if J.shape != (self.M, 3, self.total):
            raise FactorShapeError(f"{self.name}: evaluator Jacobian has shape {J.shape}, expected "
                                   f"({self.M}, 3, {self.total})")
        dh = np.hstack([np.einsum("i,mik->mk", n, J), p @ np.asarray(unit.basis()), np.ones((self.M, 1))])
        A = np.vstack([self.wc[:, None] * dh, np.where(below, -self.ip, 0.0)[:, None] * dh])
        return r, np.hsplit(A, self.splits)

    def factor(self, units=None) -> gtsam.CustomFactor:
        return custom_factor(self.keys, self.rows, self.dims, self.evaluate, self.name, units=units)


def plane_normal_prior(key_plane: int, up, sigma_rad: float) -> gtsam.CustomFactor:
    """The plane's normal n tied to the up direction (up = −gravity, world; any non-zero length).

    Residual (2, rad/σ): the Unit3 logarithm of n at up, whose norm is the angle between them::

        x = B_upᵀ·n,  c = up·n,  ρ = ‖x‖,  θ = atan2(ρ, c),   r = (θ/ρ)·x / σ_rad

    unique zero at n = up (singular only at n = −up, the cost's maximum). Jacobian wrt the
    plane's [δn, δd], with B_n = n.basis(), g = θ/ρ, k = (cρ − θ)/ρ³ (→ 1 + ρ²/6, −2/3 as ρ → 0)::

        ∂r/∂δn = [ (g·I + k·x·xᵀ)·B_upᵀ·B_n − x·upᵀ·B_n ] / σ_rad,   ∂r/∂δd = 0

    gtsam's native ``OrientedPlane3DirectionPrior`` exists in 4.3 (with a 2-dim noise model), but
    its residual B_upᵀ·n is zero for a flipped normal n = −up too (measured: error 0) and saturates
    at 90°, so a floor estimated upside down would pass silently; hence this factor.
    """
    name = "plane normal prior"
    up = np.asarray(up, dtype=np.float64)
    if up.shape != (3,) or not np.all(np.isfinite(up)) or not np.linalg.norm(up) > 0:
        raise FactorShapeError(f"{name}: up must be a finite non-zero (3,) vector, got {up!r}")
    if not (np.isfinite(sigma_rad) and sigma_rad > 0):
        raise FactorShapeError(f"{name}: sigma_rad must be positive and finite, got {sigma_rad}")
    u3 = gtsam.Unit3(up / np.linalg.norm(up))
    p, Bp = np.asarray(u3.point3(), dtype=np.float64), np.asarray(u3.basis(), dtype=np.float64)
    inv = 1.0 / float(sigma_rad)

    def evaluate(values, jacobians):
        nu = values.atOrientedPlane3(key_plane).normal()
        q = np.asarray(nu.point3(), dtype=np.float64)
        x, c = Bp.T @ q, float(p @ q)
        rho = float(np.linalg.norm(x))
        if rho < 1e-6 and c > 0:
            g, k = 1.0 + rho * rho / 6.0, -2.0 / 3.0
        else:
            if rho < 1e-12:  # n = −up exactly: pick a direction so the residual is π, not 0
                x, rho = np.array([1e-12, 0.0]), 1e-12
            theta = np.arctan2(rho, c)
            g, k = theta / rho, (c * rho - theta) / rho ** 3
        r = g * x * inv
        if not jacobians:
            return r, None
        Bq = np.asarray(nu.basis(), dtype=np.float64)
        Jn = ((g * np.eye(2) + k * np.outer(x, x)) @ Bp.T @ Bq - np.outer(x, p @ Bq)) * inv
        return r, [np.hstack([Jn, np.zeros((2, 1))])]

    return custom_factor([key_plane], 2, (3,), evaluate, name)

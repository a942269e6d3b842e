"""The body an estimator fits: a model's shape in unbounded coordinates, plus keypoint offsets.

:class:`EstimationBody` wraps any :class:`~trophies_graph.body.model.BodyModel` and is itself
one, so forward kinematics, projection and their β Jacobians carry the extra shape freedom
without knowing about it. Its shape vector is

    β = [u (B_m), δ (3K)]          (δ only with ``offsets``)

- **model shape** β_m = g(u), per entry: ``lo + (hi − lo)·s(u)`` where the model bounds the
  entry to [lo, hi] (:meth:`BodyModel.shape_bounds`; s the logistic function, so β_m never
  leaves the range: Anny's phenotypes), else ``β_m = u``;
  g'(u) = (hi − lo)·s(u)(1 − s(u)) or 1;
- **keypoint offsets** δ_k (3,) metres, one per keypoint k of ``layout``, in the frame of the
  keypoint's *offset joint* j*_k (canonically oriented at rest: +x left, +y up, +z forward):
  the keypoint moves by R_{j*} δ_k. j*_k is the nearest common ancestor of the joints carrying
  at least ¼ of the keypoint's attachment weight: the joint of a rigidly attached keypoint, the
  thigh's joint for a knee vertex skinned to thigh and shin, ``spine3`` for the built-in neck
  (the shoulders' midpoint) — so an offset does not swing with one arm. A rigid keypoint
  (one attachment) gets δ added to its offset; any other gets two attachments at j*: weight +1
  at offset δ and weight −1 at offset 0 (Σ weights stays 1, and Σ_a w_a p_a moves by exactly
  R_{j*} δ; ∂p/∂δ = R_{j*}).

Prior (:meth:`shape_prior`): u ~ N(u₀, σ_u²) with u₀ = g⁻¹(the model's prior mean) and σ_u =
the model's prior σ / g'(u₀) (Anny: β_m = 0.5 ± 0.25 ↔ u = 0 ± 1); δ ~ N(0, ``offset_sigma``²)
per axis. The model's own β of an estimate: :meth:`model_betas`; the offsets: :meth:`offsets`.

The wrapper shares the model's name (a regressor's shape for the model is this body's shape)
and keypoint tables; :meth:`keypoints` of another layout than ``layout`` places that layout's
keypoints without offsets.
"""

from __future__ import annotations

import numpy as np

from trophies_graph.body.layouts import JOINTS_LAYOUT
from trophies_graph.body.model import BodyModel, KeypointMap
from trophies_graph.errors import InputError, check_array

#: Offsets σ (m, per axis) when none is given: keypoint conventions differ by 1–4 cm between a
#: detector's keypoints and a model's (docs/model_error.md).
OFFSET_SIGMA = 0.02
#: Share of a keypoint's attachment weight that makes a joint one of its joints (offset joint).
OFFSET_JOINT_SHARE = 0.25
#: A bounded β is kept this far (relative to its range) inside its bounds when mapped to u.
_EDGE = 1e-6


def _logistic(u):
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(u, dtype=np.float64)))


class EstimationBody(BodyModel):
    """``model`` with unbounded shape coordinates and (``offsets``) one offset per keypoint of
    ``layout`` (module docstring). Raises :class:`InputError` when the model cannot place the
    layout's keypoints (naming them)."""

    def __init__(self, model: BodyModel, layout: str, offsets: bool = True, offset_sigma: float = OFFSET_SIGMA):
        if not isinstance(model, BodyModel):
            raise InputError(f"body model: expected a BodyModel, got {type(model).__name__}")
        if isinstance(model, EstimationBody):
            raise InputError("EstimationBody: the model is already an estimation body")
        if not (np.isfinite(offset_sigma) and offset_sigma > 0):
            raise InputError(f"keypoint offset sigma: a positive number of metres, got {offset_sigma!r}")
        base_map = model.keypoints(layout)  # names the keypoints the model cannot place
        self.model, self.layout = model, layout
        self.name = model.name
        self.joint_names, self.parents = model.joint_names, model.parents
        self.n_model_betas = int(model.n_betas)
        self.has_offsets = bool(offsets) and layout != JOINTS_LAYOUT
        self.offset_sigma = float(offset_sigma)
        self.keypoint_names = tuple(base_map.names)
        K = base_map.n_keypoints
        self.n_betas = self.n_model_betas + (3 * K if self.has_offsets else 0)
        lo, hi = (np.asarray(b, dtype=np.float64).reshape(self.n_model_betas) for b in model.shape_bounds())
        self._bounded = np.isfinite(lo) & np.isfinite(hi)
        if np.any(self._bounded & (hi <= lo)):
            raise InputError(f"body model {model.name!r}: shape bounds with hi ≤ lo")
        self._lo, self._span = np.where(self._bounded, lo, 0.0), np.where(self._bounded, hi - lo, 1.0)
        self.offset_joint = self._offset_joints(base_map)
        self._maps: dict[str, tuple[KeypointMap, dict]] = {}

    # ---------------------------------------------------------------- shape coordinates
    @property
    def bounded(self) -> np.ndarray:
        """(B_m,) bool: model β entries reparametrised through the logistic function."""
        return self._bounded.copy()

    def _g(self, u) -> tuple[np.ndarray, np.ndarray]:
        s = _logistic(u)
        return (np.where(self._bounded, self._lo + self._span * s, u),
                np.where(self._bounded, self._span * s * (1.0 - s), 1.0))

    def _inside(self, model_betas) -> np.ndarray:
        """``model_betas`` (B_m,) with the bounded entries clipped to their range."""
        mb = np.asarray(model_betas, dtype=np.float64)
        return np.where(self._bounded, np.clip(mb, self._lo, self._lo + self._span), mb)

    def model_betas(self, betas) -> np.ndarray:
        """The model's own β_m = g(u) (B_m,) of this body's ``betas``."""
        return self._g(self.check_betas(betas)[:self.n_model_betas])[0]

    def offsets(self, betas) -> np.ndarray:
        """(K, 3) the keypoint offsets δ (m, offset-joint frames) of ``betas`` (zeros without offsets)."""
        b = self.check_betas(betas)
        K = len(self.keypoint_names)
        return b[self.n_model_betas:].reshape(K, 3).copy() if self.has_offsets else np.zeros((K, 3))

    def from_model(self, model_betas=None, offsets=None) -> np.ndarray:
        """This body's β for the model's ``model_betas`` (B_m,; default its prior mean; bounded
        entries are first moved just inside their range) and ``offsets`` (K, 3; default 0)."""
        mb = self.model.shape_prior()[0] if model_betas is None else check_array(
            model_betas, f"{self.name} model shape parameters", (self.n_model_betas,))
        x = np.clip((mb - self._lo) / self._span, _EDGE, 1.0 - _EDGE)
        u = np.where(self._bounded, np.log(x) - np.log1p(-x), mb)
        out = np.zeros(self.n_betas)
        out[:self.n_model_betas] = u
        if offsets is not None and self.has_offsets:
            out[self.n_model_betas:] = check_array(offsets, "keypoint offsets (K×3 m)",
                                                   (len(self.keypoint_names), 3)).reshape(-1)
        return out

    def shape_prior(self, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """u ~ N(u₀, (scale·σ_u)²) (module docstring), δ ~ N(0, offset_sigma²) per axis."""
        m_mean, m_sigma = (np.asarray(a, dtype=np.float64) for a in self.model.shape_prior(scale))
        u0 = self.from_model(self._inside(m_mean))[:self.n_model_betas]
        _, dg = self._g(u0)
        mean, sigma = np.zeros(self.n_betas), np.full(self.n_betas, self.offset_sigma)
        mean[:self.n_model_betas], sigma[:self.n_model_betas] = u0, m_sigma / dg
        return mean, sigma

    def model_prior_in_u(self, mean, sigma) -> tuple[np.ndarray, np.ndarray]:
        """A prior N(mean, σ²) on the model's β (e.g. a regressor's) as (mean, σ) on u (B_m,),
        linearised at the mean."""
        u = self.from_model(self._inside(mean))[:self.n_model_betas]
        return u, np.asarray(sigma, dtype=np.float64) / self._g(u)[1]

    def check_betas(self, betas) -> np.ndarray:
        return check_array(betas, f"{self.name} estimation shape (u {self.n_model_betas}"
                           + (f" + offsets {self.n_betas - self.n_model_betas}" if self.has_offsets else "") + ")",
                           (self.n_betas,))

    def shape_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.full(self.n_betas, -np.inf), np.full(self.n_betas, np.inf)

    def theta_from_regressor(self, theta_ref, betas=None) -> np.ndarray:
        return self.model.theta_from_regressor(theta_ref, None if betas is None else self.model_betas(betas))

    # ---------------------------------------------------------------- protocol
    def rest_joints(self, betas) -> tuple[np.ndarray, np.ndarray]:
        b = self.check_betas(betas)
        bm, dg = self._g(b[:self.n_model_betas])
        J, dJ = self.model.rest_joints(bm)
        out = np.zeros(dJ.shape[:2] + (self.n_betas,))
        out[..., :self.n_model_betas] = np.asarray(dJ) * dg
        return np.asarray(J), out

    def attachments(self):
        """The model's attachment table (its own β; offsets δ = 0)."""
        return self.model.attachments()

    def keypoints(self, layout: str) -> KeypointMap:
        return self._map(layout)[0]

    def keypoint_offsets(self, kmap: KeypointMap, betas) -> tuple[np.ndarray, np.ndarray]:
        b = self.check_betas(betas)
        ext, info = self._map(kmap.layout)
        if kmap is not ext and not (len(kmap.kp) == len(ext.kp) and np.array_equal(kmap.joint, ext.joint)):
            raise InputError(f"keypoint map {kmap.layout!r} was not built by this estimation body")
        bm, dg = self._g(b[:self.n_model_betas])
        o, do = self.model.keypoint_offsets(info["base"], bm)
        A = len(ext.kp)
        off, doff = np.zeros((A, 3)), np.zeros((A, 3, self.n_betas))
        off[info["base_rows"]] = o
        doff[info["base_rows"], :, :self.n_model_betas] = np.asarray(do) * dg
        if info["offset_rows"] is not None:
            rows = info["offset_rows"]
            cols = self.n_model_betas + 3 * np.arange(len(rows))
            off[rows] += b[self.n_model_betas:].reshape(-1, 3)
            for i in range(3):
                doff[rows, i, cols + i] = 1.0
        return off, doff

    # ---------------------------------------------------------------- keypoint tables
    def _offset_joints(self, kmap: KeypointMap) -> np.ndarray:
        """(K,) offset joint j*_k of every keypoint (module docstring)."""
        parents = np.asarray(self.parents)
        out = np.zeros(kmap.n_keypoints, dtype=np.int64)
        for k in range(kmap.n_keypoints):
            sel = kmap.kp == k
            w = np.bincount(kmap.joint[sel], weights=np.abs(kmap.weight[sel]), minlength=len(parents))
            joints = np.flatnonzero(w >= OFFSET_JOINT_SHARE * w.sum())
            chains = []
            for j in joints:
                c = []
                while j >= 0:
                    c.append(int(j))
                    j = int(parents[j])
                chains.append(c)
            common = set(chains[0]).intersection(*chains[1:])
            out[k] = next(j for j in chains[0] if j in common)
        return out

    def _map(self, layout: str) -> tuple[KeypointMap, dict]:
        """The extended keypoint map of ``layout`` and how its rows relate to the model's."""
        hit = self._maps.get(layout)
        if hit is not None:
            return hit
        base = self.model.keypoints(layout)
        Bm, A0 = self.n_model_betas, len(base.kp)
        kp, joint, weight = list(base.kp), list(base.joint), list(base.weight)
        off0 = list(np.asarray(base.offset0))
        rows = None
        if self.has_offsets and layout == self.layout:
            rows = []
            for k in range(base.n_keypoints):
                atts = np.flatnonzero(base.kp == k)
                if len(atts) == 1 and base.weight[atts[0]] == 1.0 and base.joint[atts[0]] == self.offset_joint[k]:
                    rows.append(int(atts[0]))  # rigid: δ added to its own offset
                    continue
                for w in (1.0, -1.0):  # +1 at δ, −1 at 0 on the offset joint: a pure R_{j*} δ
                    kp.append(k)
                    joint.append(int(self.offset_joint[k]))
                    weight.append(w)
                    off0.append(np.zeros(3))
                rows.append(len(kp) - 2)
        order = np.argsort(np.asarray(kp), kind="stable")  # keypoint-major, like every KeypointMap
        inverse = np.empty_like(order)
        inverse[order] = np.arange(len(order))
        ext = KeypointMap(layout, base.names, np.asarray(kp)[order], np.asarray(joint)[order],
                          np.asarray(weight, dtype=np.float64)[order], np.asarray(off0)[order],
                          np.zeros((len(order), 3, self.n_betas)))
        info = {"base": base, "base_rows": inverse[:A0],
                "offset_rows": None if rows is None else inverse[np.asarray(rows, dtype=np.int64)]}
        self._maps[layout] = (ext, info)
        return ext, info


def estimation_body(model: BodyModel, layout: str, offsets: bool, offset_sigma: float = OFFSET_SIGMA) -> BodyModel:
    """The body to estimate ``model`` with: ``model`` itself when it has no bounded shape entry
    and no offsets are asked for (nothing to wrap), an :class:`EstimationBody` otherwise; an
    estimation body is returned as it is."""
    if isinstance(model, EstimationBody):
        return model
    lo, hi = model.shape_bounds()
    if not offsets and not (np.isfinite(lo) | np.isfinite(hi)).any():
        return model
    return EstimationBody(model, layout, offsets=offsets, offset_sigma=offset_sigma)


__all__ = ["OFFSET_JOINT_SHARE", "OFFSET_SIGMA", "EstimationBody", "estimation_body"]

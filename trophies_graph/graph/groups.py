"""The factor groups of a person, each a function giving the factors of one frame (or pair).

One description of the model for the batch graph and the online estimator: the batch builder
(:mod:`trophies_graph.graph.builder`) calls these for every frame of the take, the online
estimator for the newest frame, and both get the same factors. Keys come from
:mod:`trophies_graph.keys`: root ``x(h,t)`` (Pose3, canonical root → world), reduced θ
``q(h,t)`` (the ``active`` entries of the 69, rad), shape ``b(h)``. Units: metres, radians,
pixels; smoothness σ per frame².

- :func:`root_prior` — a weak prior on the root at a given centre (σ ``root_prior_rot`` /
  ``root_prior_trans``): a frame nobody sees stays determined;
- :func:`theta_priors` — θ ~ N(0, diag σ_θ²) (keeps unobservable twists well posed: tight on the
  hinge joints' off-axis components) and θ ~ N(θ_reg, σ_reg²) from the session's per-view body
  regressor (mean over views, stated σ / √views, :func:`view_mean_theta` — per frame for the
  online estimator: what keeps a person seen by one or two close views from bending limbs along
  the rays);
- :func:`joint_limits` — hinge limits against knee and elbow hyperextension;
- :func:`shape_priors` — β ~ N(β̄, σ_β²) (the body's shape prior, :meth:`BodyModel.shape_prior`:
  for an :class:`~trophies_graph.body.estimation.EstimationBody` the unbounded shape coordinates
  and the keypoint offsets) and β ~ N(β_reg, σ_reg²) from the regressor when it speaks of this
  body model (the body's size: a metric scale cue); :func:`shape_prior_from` gives (β_reg, σ_reg)
  from the views so far (the whole take in batch, the frames streamed online);
- :func:`root_smoothness`, :func:`theta_smoothness` — constant velocity over (t−1, t, t+1): the
  root's second difference (translation in the world's units when given), θ's native linear one;
- :func:`keypoint_block` — one :class:`factors.reprojection.ReprojectionBlock` per (person,
  frame) over all cameras, weights = detector confidence, pixel σ ``sigma_px``, robust loss per
  keypoint; None when nothing is detected. With the noise model (:func:`noise_model_weights`) a
  detection's σ also holds the body model's 3D error at its depth;
- :func:`displacement_prior` — the keypoint displacements δ(h, t) (3K, world, m) of the
  model-error terms (:mod:`trophies_graph.graph.displaced`): a stationary AR(1) per coordinate,
  δ_0 ~ N(0, σ_m²), δ_t − ρ_t δ_{t−1} ~ N(0, (1 − ρ_t²) σ_m²), ρ_t = exp(−Δt/τ).
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.limits import hinge
from factors.reprojection import ReprojectionBlock
from factors.smoothness import pose_second_difference, vector_second_difference
from trophies_graph import keys as K
from trophies_graph.body.estimation import EstimationBody
from trophies_graph.body.model import N_THETA
from trophies_graph.body.priors import HINGE_SIGMA, reduced_hinge_spec
from trophies_graph.config import ProblemConfig

#: σ of the entries a prior leaves free (a regressor's shape prior on an estimation body's offsets).
FREE_SIGMA = 1e6

def view_mean_theta(theta, sigma, present):
    """(mean θ (…,69), σ (…) rad; 0 = no estimate) of per-view body-regressor estimates: ``theta``
    (C,…,69), ``sigma`` (C,…) per-view σ, ``present`` (C,…) bool — the mean over the views that
    have one, σ = √(Σ σ_v²) / views (independent views). One frame (C,69) or a whole take (C,T,H,69)."""
    ok = np.asarray(present, bool)
    n = ok.sum(0)
    th = np.where(ok[..., None], theta, 0.0).sum(0) / np.maximum(n, 1)[..., None]
    var = np.where(ok, sigma, 0.0) ** 2
    sig = np.sqrt(var.sum(0) / np.maximum(n, 1) ** 2)
    return th, np.where(n > 0, sig, 0.0)


def regressed_theta(session, model=None):
    """(mean θ (H,T,69), σ (H,T) rad; 0 = no estimate) of the session's per-view body
    regressor (``session.body_init``, :func:`view_mean_theta` per frame), or None without
    body_init. The regressor's θ (T-pose convention) in ``model``'s convention
    (:meth:`BodyModel.theta_from_regressor`)."""
    bi = session.body_init
    if bi is None:
        return None
    theta = bi.theta if model is None else model.theta_from_regressor(bi.theta)
    th, sig = view_mean_theta(theta, bi.theta_sigma, bi.present)  # (T,H,69), (T,H)
    return np.transpose(th, (1, 0, 2)), sig.T


def shape_prior_from(betas, sigmas, views_per_frame):
    """(mean β (B,), σ) of a regressor's shape estimates of one person: ``betas`` (N,B) and
    ``sigmas`` (N,) of every view and frame with one, ``views_per_frame`` (F,) how many views the
    frames with an estimate had. Mean over all of them, σ = the median per-view σ / √(mean views
    per frame) — views are independent, frames of one person are not (a regressor's shape error
    persists over time), so more frames sharpen the mean but not σ."""
    views = max(1.0, float(np.mean(views_per_frame)))
    return np.asarray(betas, dtype=np.float64).mean(0), float(np.median(sigmas)) / np.sqrt(views)


def regressed_shape(session, model) -> dict | None:
    """h → (mean β (B,), σ) of the session's body regressor for people of ``model``
    (:func:`shape_prior_from` over every view and frame); None when it speaks of another model."""
    bi = session.body_init
    n_model = model.n_model_betas if isinstance(model, EstimationBody) else model.n_betas
    if bi is None or bi.model != model.name or bi.betas.shape[-1] != n_model:
        return None
    out = {}
    for h in range(bi.betas.shape[2]):
        ok = bi.present[:, :, h]
        if not ok.any():
            continue
        out[h] = shape_prior_from(bi.betas[:, :, h][ok], bi.betas_sigma[:, :, h][ok], ok.sum(0)[ok.any(0)])
    return out


def root_prior(h: int, t: int, centre: np.ndarray, config: ProblemConfig) -> gtsam.PriorFactorPose3:
    """Weak prior on person h's root in frame t at ``centre`` (4,4)."""
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([config.root_prior_rot] * 3 + [config.root_prior_trans] * 3))
    return gtsam.PriorFactorPose3(K.root(h, t), gtsam.Pose3(np.asarray(centre)), noise)


def theta_priors(h: int, t: int, active: np.ndarray, config: ProblemConfig, regressed=None) -> list:
    """θ ~ N(0, diag σ_θ²) on the reduced θ of person h, frame t; with ``regressed`` = (mean
    (69,), σ) of the body regressor (σ > 0) also θ ~ N(θ_reg, σ²)."""
    A = len(active)
    out = [gtsam.PriorFactorVector(K.theta(h, t), np.zeros(A),
                                   gtsam.noiseModel.Diagonal.Sigmas(np.asarray(config.theta_sigmas)[active]))]
    if regressed is not None and regressed[1] > 0:
        out.append(gtsam.PriorFactorVector(K.theta(h, t), np.asarray(regressed[0])[active],
                                           gtsam.noiseModel.Isotropic.Sigma(A, float(regressed[1]))))
    return out


def joint_limits(h: int, t: int, active: np.ndarray, config: ProblemConfig):
    """Hinge limits on person h's θ in frame t, or None (switched off, or no hinge joint active)."""
    h_index, h_sign, h_bound = reduced_hinge_spec(active)
    if not config.joint_limits or not len(h_index):
        return None
    return hinge(K.theta(h, t), len(active), h_index, h_sign, h_bound, HINGE_SIGMA)


def shape_priors(key: int, model, config: ProblemConfig, regressed=None) -> list:
    """β ~ N(β̄, σ_β²) on the shape ``key`` (``model.shape_prior(config.shape_sigma)``); with
    ``regressed`` = (mean, σ) of the model's own β also that prior (on an estimation body's
    unbounded coordinates, linearised at the mean; its offsets left free)."""
    mean, sigma = (np.asarray(a, dtype=np.float64) for a in model.shape_prior(config.shape_sigma))
    out = [gtsam.PriorFactorVector(key, mean, gtsam.noiseModel.Diagonal.Sigmas(sigma))]
    if regressed is not None:
        m, sig = np.asarray(regressed[0], dtype=np.float64), np.broadcast_to(float(regressed[1]), len(regressed[0]))
        if isinstance(model, EstimationBody):
            u, su = model.model_prior_in_u(m, sig)
            m, sig = np.zeros(model.n_betas), np.full(model.n_betas, FREE_SIGMA)
            m[:model.n_model_betas], sig[:model.n_model_betas] = u, su
        out.append(gtsam.PriorFactorVector(key, m, gtsam.noiseModel.Diagonal.Sigmas(sig)))
    return out


def root_smoothness(h: int, t: int, config: ProblemConfig, units=None):
    """Constant velocity of person h's root over frames (t−1, t, t+1); ``units``: the translation
    rows in the world's units (``graph.contact.source_units``) or in body sizes
    (``graph.contact.BodySize``). In metres, the prior would prefer a smaller world (less motion):
    with many frames its pull outweighs the camera priors that hold the scale."""
    return pose_second_difference(K.root(h, t - 1), K.root(h, t), K.root(h, t + 1), config.smooth_root_rot,
                                  config.smooth_root_trans, units=units)


def theta_smoothness(h: int, t: int, active: np.ndarray, config: ProblemConfig):
    """Constant velocity of person h's reduced θ over frames (t−1, t, t+1) (native, linear)."""
    sigma = np.broadcast_to(config.smooth_theta, (N_THETA,))[active]
    return vector_second_difference(K.theta(h, t - 1), K.theta(h, t), K.theta(h, t + 1), sigma, len(active))


def noise_model_weights(conf: np.ndarray, px_per_m: np.ndarray, sigma_px: float, sigma_m: float) -> np.ndarray:
    """Detection weights with the body model's error in each detection's σ: σ² = σ_px² +
    (f·σ_m/z)², so w' = w · σ_px² / σ² (``conf`` and ``px_per_m`` = f/z at the detection's depth,
    same shape; σ_m m)."""
    s2 = sigma_px ** 2
    return np.asarray(conf) * (s2 / (s2 + (np.asarray(px_per_m) * sigma_m) ** 2))


def displacement_prior(h: int, t: int, t_prev: int | None, dim: int, sigma_m: float, rho: float):
    """AR(1) prior of person h's keypoint displacements δ(h, t) (``dim`` = 3K): δ ~ N(0, σ_m²)
    at the first frame (``t_prev`` None), else (δ_t − ρ δ_{t_prev}) / (σ_m √(1 − ρ²)) (linear)."""
    if t_prev is None:
        return gtsam.PriorFactorVector(K.displacement(h, t), np.zeros(dim), gtsam.noiseModel.Isotropic.Sigma(dim, sigma_m))
    s = sigma_m * np.sqrt(max(1.0 - rho * rho, 1e-12))
    k0, k1 = K.displacement(h, t_prev), K.displacement(h, t)
    jf = gtsam.JacobianFactor(k0, (-rho / s) * np.eye(dim), k1, np.eye(dim) / s, np.zeros(dim),
                              gtsam.noiseModel.Unit.Create(dim))
    lin = gtsam.Values()
    for k in (k0, k1):
        lin.insert(k, np.zeros(dim))
    return gtsam.LinearContainerFactor(jf, lin)


def keypoint_block(h: int, t: int, keys, dims, projector, z: np.ndarray, w: np.ndarray, config: ProblemConfig,
                   loss: str | None = None) -> ReprojectionBlock | None:
    """Person h's keypoints of frame t over all cameras (``z`` (C,K,2) px, NaN = missing; ``w``
    (C,K) confidence) as one block over ``keys`` / ``dims`` with the geometry of ``projector``;
    None when nothing is detected. ``loss`` overrides the config's robust loss."""
    if not np.isfinite(z).any():
        return None
    return ReprojectionBlock(keys, dims, projector, int(t), z, w, config.sigma_px, loss or config.loss, config.loss_c,
                             name=f"keypoints person {h} frame {t}")


__all__ = ["FREE_SIGMA", "displacement_prior", "joint_limits", "keypoint_block", "noise_model_weights",
           "regressed_shape", "regressed_theta", "root_prior", "root_smoothness", "shape_prior_from", "shape_priors",
           "theta_priors", "theta_smoothness", "view_mean_theta"]

"""What the estimator models of the body model's own error, decided on the initial fit.

A body model does not generate the keypoints of a real person (or of another model): detector
and marker conventions put keypoints 1–4 cm off the model's (a constant offset per keypoint),
and markers move against the skeleton by about a centimetre, correlated over ≈ 0.3 s
(docs/model_error.md). The graph can model both — keypoint offsets as extra shape entries
(:class:`~trophies_graph.body.estimation.EstimationBody`), per-frame displacements δ with an
AR(1) prior (:mod:`trophies_graph.graph.displaced`) — or, without δ, widen each detection's σ by
the model error at its depth (the noise model). For a take whose people the model generates
exactly, none of that is needed and each costs accuracy (measured: docs/model_error.md).

:func:`plan_model_error` decides on the people initialised *without* offsets (the initial fit of
:func:`~trophies_graph.init.people.initialize_people`): per keypoint k of a person, the constant
offset that best explains its triangulated points X_tk in its offset joint's frame,
δ̂_k = median_t R_tᵀ (X_tk − p_tk) over the frames fitted to triangulated keypoints (≥
``MIN_OFFSET_FRAMES`` of them), and its standard error per axis, 1.2533 · 1.4826 MAD / √n (the
median's). A keypoint *asks for an offset* when δ̂_k is both significant — Σ_axes (δ̂/SE)² ≥
3·``SIGNIFICANCE``² — and at least ``MIN_OFFSET`` long. With ``config.keypoint_offsets`` None (auto)
the offsets are estimated when, for some person, at least ``config.offset_fraction`` of the
counted keypoints ask for one (the fractions measured on the body's own people and on others:
docs/model_error.md); the people's triangulated frames are then refitted with the offsets,
starting from δ̂.
``config.displacements`` None follows the offsets when the cameras are frozen (none with the cameras
variables: keypoint motion and camera poses would explain the same pixels); the noise model applies where offsets are
estimated without displacements. Also recorded: the ``gain``, the fraction of the fit's squared
residual (clipped at ``CLIP``) the offsets explain. Units: metres, seconds.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from trophies_graph.body.estimation import EstimationBody, estimation_body
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.config import ProblemConfig
from trophies_graph.init.bodyfit import fit_body

#: Frames with a triangulated point a keypoint needs for its initial offset to count.
MIN_OFFSET_FRAMES = 10
#: Residuals are clipped at this length (m) in the gain (outliers do not decide).
CLIP = 0.05
#: An initial offset asks to be estimated when it is this many standard errors and this long (m).
SIGNIFICANCE = 3.0
MIN_OFFSET = 0.005


@dataclass
class ModelErrorPlan:
    """The model-error terms of the graph (module docstring).

    ``offsets``: keypoint offsets are shape entries; ``displacements``: per-frame δ (AR(1), σ
    ``sigma_m`` m, correlation time ``tau`` s); ``noise_model``: each detection's σ is
    √(σ_px² + (f·sigma_m/z)²); ``summary``: per person id the initial fit's statistics
    (:func:`initial_offsets`: ``asking``, ``counted``, ``gain``), the initial offsets ``median_cm`` /
    ``max_cm``, ``held_by_prior`` (keypoints detected but never by two
    cameras in one frame: their offsets are held by the prior) and ``decided`` (how).
    """

    offsets: bool
    displacements: bool
    noise_model: bool
    sigma_m: float
    tau: float
    summary: dict = field(default_factory=dict)

    def as_info(self) -> dict:
        """A JSON-friendly record for an estimate's info."""
        return {"keypoint_offsets": self.offsets, "displacements": self.displacements,
                "noise_model": self.noise_model, "model_sigma_m": self.sigma_m,
                "displacement_tau_s": self.tau if self.displacements else None, "people": self.summary}


def held_by_prior(session, h: int) -> list[str]:
    """Keypoints of person h detected somewhere but never by two cameras in one frame."""
    seen = np.isfinite(session.uv[:, :, h, :, 0]) & (np.asarray(session.conf[:, :, h]) > 0)   # (C, T, K)
    views = seen.sum(0)
    names = session.keypoint_names
    return [names[k] for k in range(len(names)) if views[:, k].max() == 1]


def initial_offsets(body: EstimationBody, plain, person) -> tuple[np.ndarray, dict]:
    """(δ̂ (K, 3) m, statistics) of one person initialised with ``plain`` (``body`` without
    offsets; module docstring): ``asking`` (fraction of the counted keypoints that ask for an
    offset), ``counted``, ``gain``."""
    good = person.source == "triangulated"
    K = len(body.keypoint_names)
    d = np.zeros((K, 3))
    if not good.any():
        return d, {"asking": 0.0, "counted": 0, "gain": 0.0}
    roots, theta = person.w_T_root[good], person.theta[good]
    P = forward_kinematics(plain, roots, theta, person.betas, layout=body.layout).points
    R = forward_kinematics(plain, roots, theta, person.betas).rotations[:, body.offset_joint]   # (N, K, 3, 3)
    r = person.points[good] - P
    ok = np.isfinite(r).all(-1)
    local = np.einsum("nkji,nkj->nki", R, np.where(ok[..., None], r, 0.0))
    counted = np.flatnonzero(ok.sum(0) >= MIN_OFFSET_FRAMES)
    asking = 0
    for k in counted:
        x = local[ok[:, k], k]
        d[k] = np.median(x, axis=0)
        se = 1.2533 * 1.4826 * np.median(np.abs(x - d[k]), axis=0) / np.sqrt(len(x))
        z2 = np.sum((d[k] / np.maximum(se, 1e-6)) ** 2)
        asking += bool(z2 >= 3 * SIGNIFICANCE ** 2 and np.linalg.norm(d[k]) >= MIN_OFFSET)
    r1 = r - np.einsum("nkij,kj->nki", R, d)

    def cost(x):
        return float(np.sum(np.minimum(np.linalg.norm(x[ok], axis=-1), CLIP) ** 2))

    c0 = cost(r)
    return d, {"asking": asking / max(len(counted), 1), "counted": int(len(counted)),
               "gain": (1.0 - cost(r1) / c0) if c0 > 0 else 0.0}


def _refit(body: EstimationBody, plain, person, offsets):
    """``person`` (initialised with ``plain``) with its shape in ``body``'s coordinates, starting
    from the initial offsets ``offsets`` (K, 3), its triangulated frames refitted with them: the
    shape and the offsets then share the keypoints' conventions (a body fitted without offsets
    carries them in its shape, several σ of its prior on real markers; the graph starting there
    finds wrong limb poses: docs/model_error.md)."""
    model_betas = plain.model_betas(person.betas) if isinstance(plain, EstimationBody) else person.betas
    start = body.from_model(model_betas, offsets)
    good = person.source == "triangulated"
    if not good.any():
        return dataclasses.replace(person, betas=start)
    fit = fit_body(body, person.points, body.layout, person.point_weights, betas=start)
    use = good & fit.valid
    return dataclasses.replace(person, w_T_root=np.where(use[:, None, None], fit.w_T_root, person.w_T_root),
                               theta=np.where(use[:, None], fit.theta, person.theta), betas=fit.betas)


def plan_model_error(session, body, plain, people, config: ProblemConfig, metric: bool = True):
    """(body, people, plan): the body and initial people the graph estimates, and its
    :class:`ModelErrorPlan` (module docstring). ``body``: the body asked for (an estimation body
    with offsets, or any body without); ``people`` were initialised with ``plain`` (``body``
    without its offsets, or ``body`` itself). ``metric``: the cameras are metric (calibrated);
    with cameras up to scale the auto choice is no model-error terms (their σ are metres)."""
    held = {p.person_id: held_by_prior(session, h) for h, p in enumerate(people)}
    if not (isinstance(body, EstimationBody) and body.has_offsets):
        plan = ModelErrorPlan(False, bool(config.displacements), False, config.model_sigma, config.displacement_tau,
                              {pid: {"held_by_prior": []} for pid in held})
        return plain, people, plan
    summary, found, guesses = {}, False, []
    for p in people:
        d, stats = initial_offsets(body, plain, p)
        n = np.linalg.norm(d, axis=1)
        found |= stats["asking"] >= config.offset_fraction
        guesses.append(d)
        summary[p.person_id] = {**stats, "median_cm": 100 * float(np.median(n[n > 0])) if (n > 0).any() else 0.0,
                                "max_cm": 100 * float(n.max()), "held_by_prior": held[p.person_id]}
    keep = (found and metric) if config.keypoint_offsets is None else bool(config.keypoint_offsets)
    how = "given" if config.keypoint_offsets is not None else (
        f"auto: {'at least' if found else 'less than'} {100 * config.offset_fraction:g} % of the keypoints ask "
        f"for an offset (≥ {100 * MIN_OFFSET:g} cm, {SIGNIFICANCE:g} standard errors)"
        + ("" if metric else "; cameras up to scale: none"))
    for s in summary.values():
        s["decided"] = how
        if not keep:
            s["held_by_prior"] = []
    if keep:
        people = [_refit(body, plain, p, d) for p, d in zip(people, guesses)]
    else:
        body = plain
    # displacements only against a given calibration: with the cameras variables, per-frame keypoint
    # motion and the camera poses explain the same pixels (the cameras then leave their prior)
    disp = (keep and config.cameras == "frozen") if config.displacements is None else bool(config.displacements)
    plan = ModelErrorPlan(keep, disp, keep and not disp, config.model_sigma, config.displacement_tau, summary)
    return body, people, plan


def plain_body(body):
    """``body`` without its keypoint offsets (the body the people are first initialised with)."""
    if isinstance(body, EstimationBody) and body.has_offsets:
        return estimation_body(body.model, body.layout, offsets=False)
    return body


__all__ = ["CLIP", "MIN_OFFSET", "MIN_OFFSET_FRAMES", "SIGNIFICANCE", "ModelErrorPlan", "held_by_prior",
           "initial_offsets", "plain_body", "plan_model_error"]

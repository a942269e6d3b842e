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
δ̂_k = median_t R_tᵀ (X_tk − p_tk) (frames fitted to triangulated keypoints, ≥
``MIN_OFFSET_FRAMES`` of them), and the fraction of the fit's squared residual it explains,

    gain = 1 − Σ ρ(X − p − R δ̂) / Σ ρ(X − p),     ρ(r) = min(‖r‖, CLIP)²

(a body that generates the points leaves only noise and gains a few %; another model's people
or real markers gain 50–90 %). With ``config.keypoint_offsets`` None (auto) the offsets are
estimated when some person's gain reaches ``config.model_error_gain``, starting from δ̂ (the poses
stay the initial fit's: refitting them with the offsets costs more than the graph's own
iterations, measured). ``config.displacements`` None follows the offsets; the noise model applies
where offsets are estimated without displacements. Units: metres, seconds.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from trophies_graph.body.estimation import EstimationBody, estimation_body
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.config import ProblemConfig

#: Frames with a triangulated point a keypoint needs for its initial offset to count.
MIN_OFFSET_FRAMES = 10
#: Residuals are clipped at this length (m) in the gain (outliers do not decide).
CLIP = 0.05


@dataclass
class ModelErrorPlan:
    """The model-error terms of the graph (module docstring).

    ``offsets``: keypoint offsets are shape entries; ``displacements``: per-frame δ (AR(1), σ
    ``sigma_m`` m, correlation time ``tau`` s); ``noise_model``: each detection's σ is
    √(σ_px² + (f·sigma_m/z)²); ``summary``: per person id the initial fit's ``gain``, the initial
    offsets ``median_cm`` / ``max_cm``, ``held_by_prior`` (keypoints detected but never by two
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


def initial_offsets(body: EstimationBody, plain, person) -> tuple[np.ndarray, float]:
    """(δ̂ (K, 3) m, gain) of one person initialised with ``plain`` (``body`` without offsets;
    module docstring)."""
    good = person.source == "triangulated"
    K = len(body.keypoint_names)
    if not good.any():
        return np.zeros((K, 3)), 0.0
    roots, theta = person.w_T_root[good], person.theta[good]
    P = forward_kinematics(plain, roots, theta, person.betas, layout=body.layout).points
    R = forward_kinematics(plain, roots, theta, person.betas).rotations[:, body.offset_joint]   # (N, K, 3, 3)
    X = person.points[good]
    r = X - P
    ok = np.isfinite(r).all(-1)
    local = np.einsum("nkji,nkj->nki", R, np.where(ok[..., None], r, 0.0))
    d = np.zeros((K, 3))
    for k in np.flatnonzero(ok.sum(0) >= MIN_OFFSET_FRAMES):
        d[k] = np.median(local[ok[:, k], k], axis=0)
    r1 = r - np.einsum("nkij,kj->nki", R, d)

    def cost(x):
        return float(np.sum(np.minimum(np.linalg.norm(x[ok], axis=-1), CLIP) ** 2))

    c0 = cost(r)
    return d, (1.0 - cost(r1) / c0) if c0 > 0 else 0.0


def _with_offsets(body: EstimationBody, plain, person, offsets):
    """``person`` (initialised with ``plain``) with its shape in ``body``'s coordinates and the
    initial offsets ``offsets`` (K, 3); its poses are kept (the graph refines them with the offsets)."""
    model_betas = plain.model_betas(person.betas) if isinstance(plain, EstimationBody) else person.betas
    return dataclasses.replace(person, betas=body.from_model(model_betas, offsets))


def plan_model_error(session, body, plain, people, config: ProblemConfig):
    """(body, people, plan): the body and initial people the graph estimates, and its
    :class:`ModelErrorPlan` (module docstring). ``body``: the body asked for (an estimation body
    with offsets, or any body without); ``people`` were initialised with ``plain`` (``body``
    without its offsets, or ``body`` itself)."""
    held = {p.person_id: held_by_prior(session, h) for h, p in enumerate(people)}
    if not (isinstance(body, EstimationBody) and body.has_offsets):
        plan = ModelErrorPlan(False, bool(config.displacements), False, config.model_sigma, config.displacement_tau,
                              {pid: {"held_by_prior": []} for pid in held})
        return plain, people, plan
    summary, found, guesses = {}, False, []
    for p in people:
        d, gain = initial_offsets(body, plain, p)
        n = np.linalg.norm(d, axis=1)
        found |= gain >= config.model_error_gain
        guesses.append(d)
        summary[p.person_id] = {"gain": gain, "median_cm": 100 * float(np.median(n[n > 0])) if (n > 0).any() else 0.0,
                                "max_cm": 100 * float(n.max()), "held_by_prior": held[p.person_id]}
    keep = found if config.keypoint_offsets is None else bool(config.keypoint_offsets)
    how = "given" if config.keypoint_offsets is not None else (
        f"auto: the initial offsets explain {'at least' if found else 'less than'} "
        f"{100 * config.model_error_gain:g} % of the initial fit's squared residual")
    for s in summary.values():
        s["decided"] = how
        if not keep:
            s["held_by_prior"] = []
    if keep:
        people = [_with_offsets(body, plain, p, d) for p, d in zip(people, guesses)]
    else:
        body = plain
    disp = keep if config.displacements is None else bool(config.displacements)
    plan = ModelErrorPlan(keep, disp, keep and not disp, config.model_sigma, config.displacement_tau, summary)
    return body, people, plan


def plain_body(body):
    """``body`` without its keypoint offsets (the body the people are first initialised with)."""
    if isinstance(body, EstimationBody) and body.has_offsets:
        return estimation_body(body.model, body.layout, offsets=False)
    return body


__all__ = ["CLIP", "MIN_OFFSET_FRAMES", "ModelErrorPlan", "held_by_prior", "initial_offsets", "plain_body",
           "plan_model_error"]

"""Levenberg–Marquardt and Powell's dogleg over a gtsam graph, with linear cost per iteration.

gtsam 4.3's ``LevenbergMarquardtOptimizer.iterate`` grows faster than linearly with the number of
frames on our graphs; these loops do the same algorithms with the pieces that scale: linearise
once per iteration, eliminate the linear graph with the given ordering, retract, evaluate.

Cost model. With the linearisation J δ ≈ −b of the whitened residual at x, the model cost is
L(δ) = ½‖J δ + b‖² (``GaussianFactorGraph.error``), F the nonlinear cost (``graph.error``).

- ``levenberg_marquardt``: the damped step δ = argmin L(δ) + ½λ‖δ‖² (damping √λ·I per variable,
  as small Jacobian factors beside the shared linear graph — one elimination per trial).
  ``schedule="nielsen"`` (default): gain ratio ρ = (F(x) − F(x+δ)) / (L(0) − L(δ)); accept when
  ρ > 0 and set λ ← λ·max(⅓, 1 − (2ρ − 1)³), ν ← 2; reject: λ ← λ·ν, ν ← 2ν (Nielsen 1999,
  Madsen–Nielsen–Tingleff §3.2). ``schedule="x10"``: the classic rule, accept when F decreases
  (λ ÷ 10), else λ × 10.
- ``dogleg``: Powell's trust region. One elimination per iteration gives the Gauss–Newton step
  δ_gn; the gradient g = Jᵀb and the Cauchy step δ_sd = −(‖g‖²/‖J g‖²)·g come from the linear
  graph without another elimination; the step is δ_gn inside the radius Δ, else the dogleg path
  cut at Δ. A rejected step (ρ ≤ 0) only shrinks Δ and costs one evaluation of F, not a solve.
  Δ starts at ‖δ_gn‖ (the full step first); at least 3‖δ‖ when ρ > 0.75, ¼‖δ‖ when ρ < 0.25.

Stopping: an accepted step lowers F by less than ``relative_tol`` (relative) → converged; after
``max_iterations``; or when no step lowers F (λ above ``lambda_max``, Δ below 1e-12·‖x‖ scale).
A non-finite cost or step never becomes the estimate: the loop keeps the best values so far and
stops with :attr:`LMReport.message` naming the iteration and the factor family that produced
the NaN (:mod:`trophies_graph.solvers.profile`), also issued as a :class:`SolverWarning`.
Timings per phase are in :attr:`LMReport.timings` (seconds).
"""

from __future__ import annotations

import math
import sys
import time
import warnings
from dataclasses import dataclass, field

import gtsam
import numpy as np

from trophies_graph.solvers.profile import describe_factor, first_nonfinite_factor


class SolverWarning(UserWarning):
    """A solve stopped without converging (non-finite cost or step, no descent possible)."""


@dataclass
class LMReport:
    iterations: int
    initial_error: float
    final_error: float
    lambdas: list[float]          # λ (LM) or trust radius Δ (dogleg) of each accepted step
    converged: bool
    solves: int = 0               # linear eliminations (LM: one per trial step)
    rejected: int = 0             # trial steps that did not lower the cost
    timings: dict = field(default_factory=dict)   # phase → seconds: linearize, eliminate, retract, error, model
    message: str = ""             # why the solve stopped early (empty when it converged or hit max_iterations)


class _Clock:
    def __init__(self):
        self.t = {"linearize": 0.0, "eliminate": 0.0, "retract": 0.0, "error": 0.0, "model": 0.0}

    def __call__(self, phase, fn, *args):
        t0 = time.perf_counter()
        out = fn(*args)
        self.t[phase] += time.perf_counter() - t0
        return out


def _finite(x: float) -> bool:
    return math.isfinite(x)


def _vector(vv: gtsam.VectorValues) -> np.ndarray:
    return np.asarray(vv.vector(), dtype=np.float64)


def _nonfinite_linear_factor(lin: gtsam.GaussianFactorGraph, graph: gtsam.NonlinearFactorGraph) -> str:
    """The family of the first linearised factor with a non-finite Jacobian or right-hand side
    (linear factor i comes from nonlinear factor i)."""
    for i in range(lin.size()):
        f = lin.at(i)
        if f is None:
            continue
        A, b = f.jacobian()
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            return describe_factor(graph.at(i))
    return "no single factor (the elimination itself is singular)"


def _nan_culprit(graph, values) -> str:
    hit = first_nonfinite_factor(graph, values)
    return describe_factor(hit[1]) if hit is not None else "no single factor"


def _stop(report: LMReport, message: str) -> None:
    report.message = message
    warnings.warn(message, SolverWarning, stacklevel=3)


def _damped(lin, damping, lam):
    damped = gtsam.GaussianFactorGraph()
    damped.push_back(lin)
    s = np.sqrt(lam)
    for key, d in damping:
        damped.add(gtsam.JacobianFactor(key, s * np.eye(d), np.zeros(d), gtsam.noiseModel.Unit.Create(d)))
    return damped


def levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, ordering: gtsam.Ordering,
                        max_iterations: int = 30, relative_tol: float = 1e-3, lambda_initial: float = 1e-5,
                        lambda_max: float = 1e8, progress: bool = False,
                        schedule: str = "nielsen") -> tuple[gtsam.Values, LMReport]:
    """Minimise ``graph.error`` from ``values`` (module docstring); prints one line per iteration on
    stderr with ``progress``. Returns the best values found and the :class:`LMReport`."""
    if schedule not in ("nielsen", "x10"):
        raise ValueError(f"levenberg_marquardt: schedule 'nielsen' or 'x10', got {schedule!r}")
    clock = _Clock()
    zero = values.zeroVectors()
    damping = [(k, zero.at(k).size) for k in values.keys()]
    err = clock("error", graph.error, values)
    rep = LMReport(0, err, err, [], False)
    rep.timings = clock.t
    if not _finite(err):
        _stop(rep, f"iteration 0: the cost at the initial values is {err}; first non-finite factor: "
                   f"{_nan_culprit(graph, values)}")
        return values, rep
    lam, nu = lambda_initial, 2.0
    t0 = time.perf_counter()
    it = 0
    for it in range(1, max_iterations + 1):
        lin = clock("linearize", graph.linearize, values)
        model0 = clock("model", lin.error, zero) if schedule == "nielsen" else err
        nan_family = None
        while True:
            try:
                delta = clock("eliminate", lambda: _damped(lin, damping, lam).optimize(ordering))
            except RuntimeError:  # gtsam: indeterminate system — NaN in the linearisation
                delta = None
            rep.solves += 1
            if delta is None or not np.all(np.isfinite(_vector(delta))):
                # a NaN step comes from the linearisation, not from λ: stop here
                rep.iterations, rep.final_error = it - 1, err
                _stop(rep, f"iteration {it}: the linearised system is not finite (λ {lam:.1e}); first "
                           f"non-finite factor: {_nonfinite_linear_factor(lin, graph)}; kept the best "
                           f"estimate so far (cost {err:.6g})")
                return values, rep
            trial = clock("retract", values.retract, delta)
            e_new = clock("error", graph.error, trial)
            if not _finite(e_new):
                nan_family = nan_family or _nan_culprit(graph, trial)
                accept = False
            elif schedule == "x10":
                accept = e_new < err
            else:
                predicted = model0 - clock("model", lin.error, delta)
                rho = (err - e_new) / predicted if predicted > 0 else -1.0
                accept = rho > 0 and e_new < err
            if accept:
                break
            rep.rejected += 1
            if schedule == "x10":
                lam *= 10.0
            else:
                lam *= nu
                nu *= 2.0
            if lam > lambda_max:
                rep.iterations, rep.final_error = it - 1, err
                why = f"; the cost was not finite at the trial steps (first non-finite factor: {nan_family})" \
                    if nan_family else ""
                _stop(rep, f"iteration {it}: no step lowers the cost (λ above its bound {lambda_max:.0e}){why}; "
                           f"kept the best estimate so far (cost {err:.6g})")
                return values, rep
        rep.lambdas.append(lam)
        decrease = err - e_new
        values, err = trial, e_new
        if progress:
            print(f"  iteration {it:2d}  cost {err:14.2f}  λ {lam:8.1e}  ({time.perf_counter() - t0:5.2f} s)",
                  file=sys.stderr)
        if decrease <= relative_tol * max(err + decrease, 1e-300):
            rep.converged = True
            break
        if schedule == "x10":
            lam = max(lam / 10.0, 1e-12)
        else:
            lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-12)
            nu = 2.0
    rep.iterations, rep.final_error = it, err
    return values, rep


def _dogleg_step(h_gn, h_sd, radius):
    """The dogleg point of (Gauss–Newton step, Cauchy step) at trust radius ``radius`` (arrays)."""
    n_gn = np.linalg.norm(h_gn)
    if n_gn <= radius:
        return h_gn
    n_sd = np.linalg.norm(h_sd)
    if n_sd >= radius:
        return (radius / n_sd) * h_sd
    d = h_gn - h_sd  # solve ‖h_sd + β d‖ = radius for β in [0, 1]
    a, b, c = d @ d, 2.0 * (h_sd @ d), h_sd @ h_sd - radius * radius
    beta = (-b + np.sqrt(max(b * b - 4.0 * a * c, 0.0))) / (2.0 * a)
    return h_sd + beta * d


def _as_vector_values(x: np.ndarray, layout) -> gtsam.VectorValues:
    out = gtsam.VectorValues()
    for key, (o, d) in layout:
        out.insert(key, x[o:o + d])
    return out


def dogleg(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, ordering: gtsam.Ordering,
           max_iterations: int = 30, relative_tol: float = 1e-3, radius_initial: float | None = None,
           progress: bool = False) -> tuple[gtsam.Values, LMReport]:
    """Powell's dogleg (module docstring): one elimination per iteration. Returns the best values
    and the :class:`LMReport` (``lambdas`` holds the trust radius of each accepted step).
    ``radius_initial`` None: the first Gauss–Newton step's length (the full step is tried first)."""
    clock = _Clock()
    err = clock("error", graph.error, values)
    rep = LMReport(0, err, err, [], False)
    rep.timings = clock.t
    if not _finite(err):
        _stop(rep, f"iteration 0: the cost at the initial values is {err}; first non-finite factor: "
                   f"{_nan_culprit(graph, values)}")
        return values, rep
    radius = radius_initial
    t0 = time.perf_counter()
    it = 0
    for it in range(1, max_iterations + 1):
        lin = clock("linearize", graph.linearize, values)
        try:
            h_gn_vv = clock("eliminate", lin.optimize, ordering)
        except RuntimeError:  # indeterminate: NaN in the linearisation, or a gauge left free
            h_gn_vv = None
        if h_gn_vv is None and _nonfinite_linear_factor(lin, graph).startswith("no single"):
            zero = values.zeroVectors()  # a free gauge: the smallest step that damping can pick
            h_gn_vv = clock("eliminate", lambda: _damped(lin, [(k, zero.at(k).size) for k in values.keys()],
                                                         1e-9).optimize(ordering))
        rep.solves += 1
        if h_gn_vv is None:
            rep.iterations, rep.final_error = it - 1, err
            _stop(rep, f"iteration {it}: the linearised system is not finite; first non-finite factor: "
                       f"{_nonfinite_linear_factor(lin, graph)}; kept the best estimate so far (cost {err:.6g})")
            return values, rep
        layout, o = [], 0  # (key, (offset, dim)) of every variable in the flat vectors below
        for k in values.keys():
            d = h_gn_vv.at(k).size
            layout.append((k, (o, d)))
            o += d
        h_gn = np.concatenate([h_gn_vv.at(k) for k, _ in layout])
        g_vv = clock("model", lin.gradientAtZero)
        g = np.concatenate([g_vv.at(k) for k, _ in layout])
        if not (np.all(np.isfinite(h_gn)) and np.all(np.isfinite(g))):
            rep.iterations, rep.final_error = it - 1, err
            _stop(rep, f"iteration {it}: the linearised system is not finite; first non-finite factor: "
                       f"{_nonfinite_linear_factor(lin, graph)}; kept the best estimate so far (cost {err:.6g})")
            return values, rep
        zero = _as_vector_values(np.zeros_like(g), layout)
        model0 = clock("model", lin.error, zero)
        gg = float(g @ g)
        # ½‖J g‖² = L(g) − L(0) − gᵀg  (L(x) = ½‖Jx + b‖², ∇L(0) = g)
        Jg2 = 2.0 * (clock("model", lin.error, _as_vector_values(g, layout)) - model0 - gg)
        h_sd = -(gg / Jg2) * g if Jg2 > 0 else -g
        if radius is None:
            radius = float(np.linalg.norm(h_gn))
        nan_family = None
        while True:
            h = _dogleg_step(h_gn, h_sd, radius)
            hv = _as_vector_values(h, layout)
            trial = clock("retract", values.retract, hv)
            e_new = clock("error", graph.error, trial)
            predicted = model0 - clock("model", lin.error, hv)
            if not _finite(e_new):
                nan_family = nan_family or _nan_culprit(graph, trial)
                rho = -1.0
            else:
                rho = (err - e_new) / predicted if predicted > 0 else -1.0
            nh = float(np.linalg.norm(h))
            if rho > 0.75:
                radius = max(radius, 3.0 * nh)
            elif rho < 0.25:
                radius = 0.25 * min(radius, nh)
            if rho > 0 and e_new < err:
                break
            rep.rejected += 1
            if radius < 1e-12 or nh < 1e-14:
                rep.iterations, rep.final_error = it - 1, err
                why = f"; the cost was not finite at the trial steps (first non-finite factor: {nan_family})" \
                    if nan_family else ""
                _stop(rep, f"iteration {it}: no step lowers the cost (trust radius {radius:.1e}){why}; kept the "
                           f"best estimate so far (cost {err:.6g})")
                return values, rep
        rep.lambdas.append(radius)
        decrease = err - e_new
        values, err = trial, e_new
        if progress:
            print(f"  iteration {it:2d}  cost {err:14.2f}  Δ {radius:8.1e}  ({time.perf_counter() - t0:5.2f} s)",
                  file=sys.stderr)
        if decrease <= relative_tol * max(err + decrease, 1e-300):
            rep.converged = True
            break
    rep.iterations, rep.final_error = it, err
    return values, rep

"""Levenberg–Marquardt over a gtsam graph, with linear cost per iteration.

gtsam 4.3's ``LevenbergMarquardtOptimizer.iterate`` grows faster than linearly with the number of
frames on our graphs (docs/DECISIONS.md), while linearising, eliminating and retracting grow
linearly. This loop does the same
algorithm with the pieces that scale: linearise once per iteration, add the damping
√λ·I per variable as small Jacobian factors beside the (shared, not copied) linear graph,
eliminate with the given ordering, retract, accept if the cost decreased (λ ÷ 10) or retry with
λ × 10.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import gtsam
import numpy as np


@dataclass
class LMReport:
    iterations: int
    initial_error: float
    final_error: float
    lambdas: list[float]
    converged: bool


def levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, ordering: gtsam.Ordering,
                        max_iterations: int = 30, relative_tol: float = 1e-3, lambda_initial: float = 1e-5,
                        lambda_max: float = 1e8, progress: bool = False) -> tuple[gtsam.Values, LMReport]:
    """Minimise ``graph.error`` from ``values``; stop when an accepted step lowers the cost by
    less than ``relative_tol`` (relative), after ``max_iterations``, or when no λ ≤ ``lambda_max``
    lowers it. Prints one line per iteration on stderr with ``progress``."""
    zero = values.zeroVectors()
    damping = [(k, zero.at(k).size) for k in values.keys()]
    err = graph.error(values)
    e0, lam, lambdas = err, lambda_initial, []
    t0 = time.perf_counter()
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):
        lin = graph.linearize(values)
        while True:
            damped = gtsam.GaussianFactorGraph()
            damped.push_back(lin)
            s = np.sqrt(lam)
            for key, d in damping:
                damped.add(gtsam.JacobianFactor(key, s * np.eye(d), np.zeros(d), gtsam.noiseModel.Unit.Create(d)))
            delta = damped.optimize(ordering)
            trial = values.retract(delta)
            e_new = graph.error(trial)
            if e_new < err:
                break
            lam *= 10.0
            if lam > lambda_max:
                e_new = err
                trial = values
                break
        lambdas.append(lam)
        decrease = err - e_new
        values, err = trial, e_new
        if progress:
            print(f"  iteration {it:2d}  cost {err:14.2f}  λ {lam:8.1e}  ({time.perf_counter() - t0:5.2f} s)",
                  file=sys.stderr)
        if decrease <= relative_tol * max(err + decrease, 1e-300):
            converged = True
            break
        lam = max(lam / 10.0, 1e-12)
    return values, LMReport(it, e0, err, lambdas, converged)

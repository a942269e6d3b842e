"""``trophies-graph bench online``: per-frame iSAM2 updates on ``static4`` and ``static4-2p``.

Timings are the wall time of ``OnlineEstimator.add_frame`` (update + newest estimate, joints
included) for frames after the warm-up, measured in this process after a warm-up run (numba
compiled). ``update_ms_p95_first``: frames 100–200; ``update_ms_p95_last``: the last 100 frames;
``ms_median_*``: the parts of one frame (predict, pre-fit, linearise, iSAM2 update, estimate).
``_cams_variable``: cameras re-estimated every ``camera_every`` frames (the online module's
default policy); the other timings hold the cameras frozen after the warm-up (the issue's row).
``update_ms_entry``: the frame at which a person first detected after the warm-up is initialised
(static4-2p, person 1 hidden before frame 100), ``update_ms_median_after_entry`` the frames after.
``marginal_newest_ms``: the newest frame's root + θ covariance query (``isam.marginalCovariance``),
every 10th frame, outside the timed ``add_frame``.
Accuracy (default configuration, cameras variable; ``_cams_frozen``: frozen after the warm-up):
``w_mpjpe_se3_mm_online`` evaluates each frame's estimate as returned right after its update
(HSfM convention: SE(3) alignment of the cameras), ``_smoothed`` the final iSAM2 values, ``_lm``
those refined by a batch LM pass over the online graph, ``w_mpjpe_se3_mm_batch`` the batch
solve of the same session. ``load_1min``: the machine's load average before and after (2 shared
cores: absolute times move with it, ratios within one run much less).
Full run: T=1000; ``quick``: T=200.
"""

from __future__ import annotations

import os
import time

import numpy as np

from trophies_graph import keys as K
from trophies_graph import synth
from trophies_graph.config import ProblemConfig
from trophies_graph.evaluate import evaluate
from trophies_graph.solvers.batch import SolverConfig, solve
from trophies_graph.solvers.online import OnlineConfig, OnlineEstimator, run_session


def _timings(results, T) -> dict:
    ms = np.array([r.update_ms if r is not None else np.nan for r in results])
    after = ms[OnlineConfig().warmup:]
    first = ms[100:200]
    last = ms[T - 100:]
    return {"median": float(np.nanmedian(after)), "p95": float(np.nanpercentile(after, 95)),
            "p95_first": float(np.nanpercentile(first, 95)), "p95_last": float(np.nanpercentile(last, 95)),
            "max": float(np.nanmax(after))}


def _run_with_marginals(session, config):
    """Stream ``session``; every 10th frame after warm-up also time the newest-frame covariance."""
    est = OnlineEstimator.from_session(session, config=config)
    res, cov_ms = [], []
    for t in range(session.n_frames):
        r = est.add_frame(t, session.uv[:, t], session.conf[:, t])
        res.append(r)
        if r is not None and t % 10 == 0:
            t0 = time.perf_counter()
            est.isam.marginalCovariance(K.root(0, t))
            est.isam.marginalCovariance(K.theta(0, t))
            cov_ms.append(1e3 * (time.perf_counter() - t0))
    return est, res, cov_ms


def _entry(T: int) -> dict:
    """static4-2p with person 1 hidden before frame 100: the cost of its entry."""
    sc = synth.generate("static4-2p", seed=0, frames=T)
    uv, conf = sc.session.uv.copy(), sc.session.conf.copy()
    uv[:, :100, 1], conf[:, :100, 1] = np.nan, 0.0
    est = OnlineEstimator.from_session(sc.session)
    res = [est.add_frame(t, uv[:, t], conf[:, t]) for t in range(T)]
    at = next(n for n, r in enumerate(res) if r is not None and r.present[1])
    after = [r.update_ms for r in res[at + 1:]]
    return {"update_ms_entry": res[at].update_ms, "entry_frame": at,
            "update_ms_median_after_entry": float(np.median(after))}


def run(quick: bool = False) -> dict:
    T = 200 if quick else 1000
    load0 = os.getloadavg()[0]
    warm = synth.generate("static4", seed=99, frames=40)
    run_session(warm.session)  # compile kernels outside the timed runs
    out = {"frames": T}
    scene = synth.generate("static4", seed=0, frames=T)
    scene2 = synth.generate("static4-2p", seed=0, frames=T)
    # timed runs first, before any large batch solve (whose multi-threaded BLAS calls leave
    # OpenBLAS threads competing for the 2 cores)
    frozen = OnlineConfig(cameras="frozen")
    t0 = time.perf_counter()
    est_f, res, cov_ms = _run_with_marginals(scene.session, frozen)
    out["wall_s_online_cams_frozen"] = time.perf_counter() - t0
    out.update({f"update_ms_{k}": v for k, v in _timings(res, T).items()})
    out["marginal_newest_ms"] = float(np.median(cov_ms))
    out["kernel_calls_per_frame"] = est_f.counter["kernel_calls"] / T
    parts = np.array(est_f.timing)[70:] * 1e3
    for n, name in enumerate(("predict", "prefit", "linearize", "isam2_update", "estimate")):
        out[f"ms_median_{name}"] = float(np.median(parts[:, n]))
    t0 = time.perf_counter()
    est, res_v = run_session(scene.session)          # the default: cameras variable
    out["wall_s_online"] = time.perf_counter() - t0
    tv = _timings(res_v, T)
    out["update_ms_median_cams_variable"] = tv["median"]
    out["update_ms_p95_cams_variable"] = tv["p95"]
    out["update_ms_max_cams_variable"] = tv["max"]
    _, res2 = run_session(scene2.session, config=frozen)
    out.update({f"update_ms_{k}_2p": v for k, v in _timings(res2, T).items()})
    est2, res2v = run_session(scene2.session)
    t2v = _timings(res2v, T)
    out["update_ms_median_2p_cams_variable"] = t2v["median"]
    out["update_ms_p95_2p_cams_variable"] = t2v["p95"]
    out["growth_p95_last_over_first"] = out["update_ms_p95_last"] / out["update_ms_p95_first"]
    out.update(_entry(min(T, 200)))
    out["load_1min"] = [load0, os.getloadavg()[0]]
    # accuracy
    times = scene.session.times
    w = lambda e, truth=scene.truth: float(evaluate(e, truth)["w_mpjpe_se3_mm"])  # noqa: E731
    out["w_mpjpe_se3_mm_online"] = w(est.online_estimate(times))
    out["w_mpjpe_se3_mm_online_smoothed"] = w(est.finalize(times=times))
    out["w_mpjpe_se3_mm_online_cams_frozen"] = w(est_f.online_estimate(times))
    out["w_mpjpe_se3_mm_online_2p"] = w(est2.online_estimate(scene2.session.times), scene2.truth)
    t0 = time.perf_counter()
    out["w_mpjpe_se3_mm_online_lm"] = w(est.finalize(batch=True, times=times))
    out["wall_s_online_lm"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    # the same measurements: the online estimator takes keypoints only (no per-view body
    # regressor), so the batch it is compared with does not use the regressor priors either
    batch = solve(scene.session, config=SolverConfig(ProblemConfig(body_prior=False), progress=False))
    out["wall_s_batch"] = time.perf_counter() - t0
    out["w_mpjpe_se3_mm_batch"] = w(batch.estimate)
    out["online_over_batch"] = out["w_mpjpe_se3_mm_online"] / out["w_mpjpe_se3_mm_batch"]
    out["online_over_batch_cams_frozen"] = out["w_mpjpe_se3_mm_online_cams_frozen"] / out["w_mpjpe_se3_mm_batch"]
    return out


TARGETS = (("update_ms_median", "≤ 3"), ("update_ms_p95", "≤ 6"), ("growth_p95_last_over_first", "≤ 1.3"),
           ("update_ms_median_2p", "≤ 6"), ("update_ms_p95_2p", "≤ 12"), ("update_ms_p95_cams_variable", "≤ 15"),
           ("online_over_batch", "≤ 1.25"),
           ("marginal_newest_ms", "≤ 2"))


def format_table(result: dict) -> str:
    lines = [f"bench online: static4 / static4-2p, T={result['frames']}, 30-frame batch warm-up; timings with "
             "the cameras frozen after it unless stated, accuracy with the default (cameras variable); "
             "ms per add_frame (update + newest estimate); "
             f"load {result['load_1min'][0]:.2f} → {result['load_1min'][1]:.2f}"]
    for k, target in TARGETS:
        lines.append(f"  {k:<34} {result[k]:>9.3f}   target {target}")
    for k in ("update_ms_p95_first", "update_ms_p95_last", "update_ms_max", "update_ms_median_cams_variable",
              "update_ms_max_cams_variable", "update_ms_max_2p", "update_ms_median_2p_cams_variable",
              "update_ms_p95_2p_cams_variable", "update_ms_entry", "update_ms_median_after_entry",
              "kernel_calls_per_frame", "w_mpjpe_se3_mm_online", "w_mpjpe_se3_mm_online_smoothed",
              "w_mpjpe_se3_mm_online_lm", "w_mpjpe_se3_mm_online_cams_frozen", "online_over_batch_cams_frozen",
              "w_mpjpe_se3_mm_batch", "w_mpjpe_se3_mm_online_2p", "wall_s_online", "wall_s_online_cams_frozen",
              "wall_s_online_lm", "wall_s_batch",
              "ms_median_predict", "ms_median_prefit", "ms_median_linearize", "ms_median_isam2_update",
              "ms_median_estimate"):
        lines.append(f"  {k:<34} {result[k]:>9.3f}")
    return "\n".join(lines)


if __name__ == "__main__":
    import json
    import sys

    r = run(quick="--quick" in sys.argv)
    print(format_table(r))
    print(json.dumps(r, indent=1))

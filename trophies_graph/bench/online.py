"""``trophies-graph bench online``: per-frame iSAM2 updates on ``static4`` and ``static4-2p``.

Timings are the wall time of ``OnlineEstimator.add_frame`` (update + newest estimate, joints
included) for frames after the warm-up, measured in this process after a warm-up run (numba
compiled). ``update_ms_p95_first``: frames 100–200; ``update_ms_p95_last``: the last 100 frames.
Accuracy: ``w_mpjpe_se3_mm_online`` evaluates each frame's estimate as returned right after its
update (HSfM convention: SE(3) alignment of the cameras), ``w_mpjpe_se3_mm_online_smoothed`` the
final iSAM2 values, ``w_mpjpe_se3_mm_online_lm`` those refined by a batch LM pass over the online
graph (cameras and shapes frozen), ``w_mpjpe_se3_mm_batch`` the batch solve of the same session.
Full run: T=1000 (2 people: T=1000); ``quick``: T=200.
"""

from __future__ import annotations

import time

import numpy as np

from trophies_graph import synth
from trophies_graph.evaluate import evaluate
from trophies_graph.solvers.batch import SolverConfig, solve
from trophies_graph.solvers.online import OnlineConfig, run_session


def _timings(results, T) -> dict:
    ms = np.array([r.update_ms if r is not None else np.nan for r in results])
    after = ms[OnlineConfig().warmup:]
    first = ms[100:200]
    last = ms[T - 100:]
    return {"median": float(np.nanmedian(after)), "p95": float(np.nanpercentile(after, 95)),
            "p95_first": float(np.nanpercentile(first, 95)), "p95_last": float(np.nanpercentile(last, 95)),
            "max": float(np.nanmax(after))}


def run(quick: bool = False) -> dict:
    T = 200 if quick else 1000
    warm = synth.generate("static4", seed=99, frames=40)
    run_session(warm.session)  # compile kernels outside the timed runs
    out = {"frames": T}
    scene = synth.generate("static4", seed=0, frames=T)
    scene2 = synth.generate("static4-2p", seed=0, frames=T)
    # timed runs first, before any large batch solve (whose multi-threaded BLAS calls leave
    # OpenBLAS threads competing for the 2 cores)
    t0 = time.perf_counter()
    est, res = run_session(scene.session)
    out["wall_s_online"] = time.perf_counter() - t0
    tm = _timings(res, T)
    out.update({f"update_ms_{k}": v for k, v in tm.items()})
    out["kernel_calls_per_frame"] = est.counter["kernel_calls"] / T
    parts = np.array(est.timing)[70:] * 1e3
    for n, name in enumerate(("predict_factors", "prefit", "isam2_update", "estimate")):
        out[f"ms_median_{name}"] = float(np.median(parts[:, n]))
    _, res_v = run_session(scene.session, config=OnlineConfig(cameras="variable"))
    tv = _timings(res_v, T)
    out["update_ms_median_cams_variable"] = tv["median"]
    out["update_ms_p95_cams_variable"] = tv["p95"]
    est2, res2 = run_session(scene2.session)
    t2 = _timings(res2, T)
    out.update({f"update_ms_{k}_2p": v for k, v in t2.items()})
    out["growth_p95_last_over_first"] = out["update_ms_p95_last"] / out["update_ms_p95_first"]
    # accuracy
    times = scene.session.times
    out["w_mpjpe_se3_mm_online"] = float(evaluate(est.online_estimate(times), scene.truth)["w_mpjpe_se3_mm"])
    out["w_mpjpe_se3_mm_online_smoothed"] = float(evaluate(est.finalize(times=times), scene.truth)["w_mpjpe_se3_mm"])
    out["w_mpjpe_se3_mm_online_2p"] = float(evaluate(est2.online_estimate(scene2.session.times),
                                                     scene2.truth)["w_mpjpe_se3_mm"])
    t0 = time.perf_counter()
    out["w_mpjpe_se3_mm_online_lm"] = float(evaluate(est.finalize(batch=True, times=times),
                                                     scene.truth)["w_mpjpe_se3_mm"])
    out["wall_s_online_lm"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    batch = solve(scene.session, config=SolverConfig(progress=False))
    out["wall_s_batch"] = time.perf_counter() - t0
    out["w_mpjpe_se3_mm_batch"] = float(evaluate(batch.estimate, scene.truth)["w_mpjpe_se3_mm"])
    out["online_over_batch"] = out["w_mpjpe_se3_mm_online"] / out["w_mpjpe_se3_mm_batch"]
    return out


TARGETS = (("update_ms_median", "≤ 3"), ("update_ms_p95", "≤ 6"), ("growth_p95_last_over_first", "≤ 1.3"),
           ("update_ms_median_2p", "≤ 6"), ("update_ms_p95_2p", "≤ 12"), ("update_ms_p95_cams_variable", "≤ 15"),
           ("online_over_batch", "≤ 1.25"))


def format_table(result: dict) -> str:
    lines = [f"bench online: static4 / static4-2p, T={result['frames']}, cameras frozen after a "
             "30-frame batch warm-up unless stated (ms per add_frame: update + newest estimate)"]
    for k, target in TARGETS:
        lines.append(f"  {k:<32} {result[k]:>9.3f}   target {target}")
    for k in ("update_ms_p95_first", "update_ms_p95_last", "update_ms_max", "update_ms_median_cams_variable",
              "kernel_calls_per_frame", "w_mpjpe_se3_mm_online", "w_mpjpe_se3_mm_online_smoothed",
              "w_mpjpe_se3_mm_online_lm", "w_mpjpe_se3_mm_batch", "w_mpjpe_se3_mm_online_2p",
              "wall_s_online", "wall_s_online_lm", "wall_s_batch", "ms_median_predict_factors",
              "ms_median_prefit", "ms_median_isam2_update", "ms_median_estimate"):
        lines.append(f"  {k:<32} {result[k]:>9.3f}")
    return "\n".join(lines)


if __name__ == "__main__":
    import json
    import sys

    r = run(quick="--quick" in sys.argv)
    print(format_table(r))
    print(json.dumps(r, indent=1))

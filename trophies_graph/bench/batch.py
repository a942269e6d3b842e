"""``trophies-graph bench batch``: batch smoothing on ``static4``, seeds 0–2 (median reported).

Rows: ``init`` (rig cameras + triangulation and skeleton fit), ``per_frame`` (every frame its own
problem: own shape and cameras, no temporal terms; the HSfM-style baseline) and ``full`` (all
frames, temporal terms, one shape, cameras refined). Metrics follow ``trophies_graph.evaluate``
(W-MPJPE in the WHAM convention and, as ``w_mpjpe_se3_mm``, the HSfM one). Wall times are
measured in this process after a warm-up solve (numba kernels compiled): ``wall_s_full`` is the
whole ``solve`` (initialisation, graph, LM) with cameras as variables.

Long takes (3000 frames, chunked vs global): ``trophies-graph bench long-takes``.
"""

from __future__ import annotations

import time

import numpy as np

from trophies_graph import synth
from trophies_graph.config import ProblemConfig
from trophies_graph.evaluate import evaluate
from trophies_graph.init import initial_estimate
from trophies_graph.solvers.batch import SolverConfig, solve

METRICS = ("w_mpjpe_mm", "w_mpjpe_se3_mm", "wa_mpjpe_mm", "pa_mpjpe_mm", "accel_mm", "te_m",
           "s_te_m", "rot_err_deg", "rra_5")


def _pick(m: dict) -> dict:
    return {k: float(m[k]) for k in METRICS}


def full_config(quiet=True, **kw) -> SolverConfig:
    return SolverConfig(problem=ProblemConfig(**kw), progress=not quiet)


def timed_solve(session, cfg):
    t0 = time.perf_counter()
    res = solve(session, config=cfg)
    return res, time.perf_counter() - t0


def uncalibrated_config(quiet=True, **kw) -> SolverConfig:
    return SolverConfig(problem=ProblemConfig(camera_source="dust3r", **kw), progress=not quiet)


def run(quick: bool = False) -> dict:
    seeds = [0] if quick else [0, 1, 2]
    frames = 100 if quick else 300
    warm = synth.generate("static4", seed=99, frames=20)
    solve(warm.session, config=full_config())  # compile kernels outside the timed runs
    rows = {"init": [], "per_frame": [], "full": []}
    walls = {"full": [], "per_frame": []}
    iterations = []
    for seed in seeds:
        scene = synth.generate("static4", seed=seed, frames=frames)
        rows["init"].append(_pick(evaluate(initial_estimate(scene.session), scene.truth)))
        res, wall = timed_solve(scene.session, full_config())
        rows["full"].append(_pick(evaluate(res.estimate, scene.truth)))
        walls["full"].append(wall)
        iterations.append(res.iterations)
        res_pf, wall_pf = timed_solve(scene.session, full_config(per_frame=True))
        rows["per_frame"].append(_pick(evaluate(res_pf.estimate, scene.truth)))
        walls["per_frame"].append(wall_pf)
    out = {row: {k: float(np.median([r[k] for r in rs])) for k in METRICS} for row, rs in rows.items()}
    out["wall_s_full"] = float(np.median(walls["full"]))
    out["wall_s_per_frame"] = float(np.median(walls["per_frame"]))
    out["iterations"] = int(np.median(iterations))
    out["seeds"] = seeds
    out["frames"] = frames
    # scaling: the same scene at T = 300 and T = 1200 (quick: 50 and 200)
    t_small, t_big = (50, 200) if quick else (300, 1200)
    for T, key in ((t_small, "wall_s_T300"), (t_big, "wall_s_T1200")):
        scene = synth.generate("static4", seed=0, frames=T)
        out[key] = timed_solve(scene.session, full_config())[1]
    out["scaling_frames"] = [t_small, t_big]
    # robustness: 30 % outliers instead of 10 %
    scene = synth.generate("static4", seed=0, frames=frames, outlier_rate=0.30)
    res, _ = timed_solve(scene.session, full_config())
    out["w_mpjpe_se3_mm_outliers30"] = float(evaluate(res.estimate, scene.truth)["w_mpjpe_se3_mm"])
    out["w_mpjpe_se3_mm_outliers10_seed0"] = rows["full"][0]["w_mpjpe_se3_mm"]
    return out


def format_table(result: dict) -> str:
    head = f"{'row':<10}" + "".join(f"{k:>16}" for k in METRICS)
    lines = [f"bench batch: static4, seeds {result['seeds']}, {result['frames']} frames, median "
             "(W-MPJPE: WHAM chunks Sim(3); _se3: HSfM, SE(3) from cameras)", head]
    for row in ("init", "per_frame", "full"):
        lines.append(f"{row:<10}" + "".join(f"{result[row][k]:>16.4g}" for k in METRICS))
    f, p = result["full"], result["per_frame"]
    lines += [
        f"full ÷ per_frame: W-MPJPE(SE3) {f['w_mpjpe_se3_mm'] / p['w_mpjpe_se3_mm']:.3f}, "
        f"Accel {f['accel_mm'] / p['accel_mm']:.3f}",
        f"wall: full {result['wall_s_full']:.2f} s ({result['iterations']} iterations), per_frame "
        f"{result['wall_s_per_frame']:.2f} s; T={result['scaling_frames'][0]}: {result['wall_s_T300']:.2f} s, "
        f"T={result['scaling_frames'][1]}: {result['wall_s_T1200']:.2f} s "
        f"(ratio {result['wall_s_T1200'] / result['wall_s_T300']:.2f})",
        f"30 % outliers: W-MPJPE(SE3) {result['w_mpjpe_se3_mm_outliers30']:.2f} mm "
        f"(10 %, same seed: {result['w_mpjpe_se3_mm_outliers10_seed0']:.2f} mm)",
    ]
    return "\n".join(lines)

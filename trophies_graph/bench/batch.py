"""``trophies-graph bench batch``: batch smoothing on ``static4``, seeds 0–2 (median reported).

Rows: ``init`` (rig cameras + triangulation and skeleton fit), ``per_frame`` (every frame its own
problem: own shape and cameras, no temporal terms; the HSfM-style baseline) and ``full`` (all
frames, temporal terms, one shape, cameras refined). Metrics follow ``trophies_graph.evaluate``
(W-MPJPE in the WHAM convention and, as ``w_mpjpe_se3_mm``, the HSfM one). Wall times are
measured in this process after a warm-up solve (numba kernels compiled): ``wall_s_full`` is the
whole ``solve`` (initialisation, graph, LM) with cameras as variables.

Long takes (each in a fresh process, so its peak RSS is its own; quick: 300 frames, chunks of 50):

- ``wall_s_T3000`` / ``rss_mb_T3000``: ``static4``, 3000 frames (100 s at 30 fps), one solve
  (calibrated rig); ``ratio_T3000_T300`` against the same solve at 300 frames;
- ``wall_s_T3000_ego4`` / ``rss_mb_T3000_ego4``: ``ego4``, 3000 frames, uncalibrated (DUSt3R-like
  cameras, SLAM-like trajectories, head ties), one solve;
- ``chunked_vs_global``: the same ``ego4`` take cut into 100-frame chunks, each solved on its
  own (its own Sim(3)s, scale and floor — what SLAHMR does with long takes) against the one global
  solve, both scored chunk by chunk (each chunk's W-MPJPE (HSfM convention: SE(3) of the
  cameras) against its truth, mean over chunks; TE likewise) and the scale spread: over chunks,
  (max − min) / median of the scale of the Sim(3) that maps the chunk's camera centres onto the
  truth's, in %. ``--quick`` skips the long takes unless ``long=True`` is passed to :func:`run`.
"""

from __future__ import annotations

import resource
import time

import numpy as np

from trophies_graph import metrics as M
from trophies_graph import synth
from trophies_graph.config import ProblemConfig
from trophies_graph.estimate import Estimate, PersonTrack
from trophies_graph.evaluate import evaluate
from trophies_graph.init import initial_estimate
from trophies_graph.solvers.batch import SolverConfig, solve

METRICS = ("w_mpjpe_mm", "w_mpjpe_se3_mm", "wa_mpjpe_mm", "pa_mpjpe_mm", "accel_mm", "te_m",
           "s_te_m", "rot_err_deg", "rra_5")


def _pick(m: dict) -> dict:
    return {k: float(m[k]) for k in METRICS}


def _full(quiet=True, **kw) -> SolverConfig:
    return SolverConfig(problem=ProblemConfig(**kw), progress=not quiet)


def _timed_solve(session, cfg):
    t0 = time.perf_counter()
    res = solve(session, config=cfg)
    return res, time.perf_counter() - t0


def _uncalibrated(quiet=True, **kw) -> SolverConfig:
    return SolverConfig(problem=ProblemConfig(camera_source="dust3r", **kw), progress=not quiet)


def _frames(est: Estimate, sl: slice) -> Estimate:
    """The frames ``sl`` of an estimate (cameras, people, floor, gravity kept)."""
    people = [PersonTrack(p.person_id, p.model, p.w_T_root[sl], p.theta[sl], p.betas, p.joints[sl], p.present[sl],
                          None if p.contact is None else p.contact[sl]) for p in est.people]
    return Estimate(est.camera_names, est.w_T_c[sl], est.camera_static, people, est.times[sl], floor=est.floor,
                    gravity=est.gravity)


def _per_chunk(estimates, truth: Estimate, chunk: int) -> dict:
    """Chunk-by-chunk scores: ``estimates`` is one Estimate of the whole take or a list of one per
    chunk. Mean W-MPJPE (SE(3)) and TE over chunks, per-chunk camera scales and their spread (%)."""
    T = truth.n_frames
    cuts = [slice(a, min(a + chunk, T)) for a in range(0, T, chunk)]
    w, te, scales = [], [], []
    for n, sl in enumerate(cuts):
        est = estimates[n] if isinstance(estimates, list) else _frames(estimates, sl)
        tru = _frames(truth, sl)
        m = evaluate(est, tru)
        w.append(float(m["w_mpjpe_se3_mm"]))
        te.append(float(m["te_m"]))
        scales.append(float(M.align_cameras(est.w_T_c, tru.w_T_c, with_scale=True).s))
    s = np.asarray(scales)
    return {"w_mpjpe_se3_mm": float(np.mean(w)), "te_m": float(np.mean(te)),
            "scale_spread_pct": float((s.max() - s.min()) / np.median(s) * 100.0), "chunks": len(cuts),
            "w_mpjpe_se3_mm_per_chunk": w, "scales": scales}


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def _long_take(preset: str, frames: int, chunk: int | None = None) -> dict:
    """One solve of a long take in this (fresh) process: wall, peak RSS, metrics; with ``chunk``
    also the chunked baseline and the chunk-by-chunk comparison (``ego4``)."""
    warm = synth.generate("static4", seed=99, frames=20)
    solve(warm.session, config=_full())
    solve(warm.session, config=_uncalibrated())
    scene = synth.generate(preset, seed=0, frames=frames)
    cfg = _uncalibrated() if preset == "ego4" else _full()
    res, wall = _timed_solve(scene.session, cfg)
    out = {"wall_s": wall, "rss_mb": _peak_rss_mb(), "iterations": res.iterations,
           "w_mpjpe_se3_mm": float(evaluate(res.estimate, scene.truth)["w_mpjpe_se3_mm"])}
    if chunk:
        t0 = time.perf_counter()
        parts = [solve(scene.session.subset(frames=slice(a, min(a + chunk, frames))), config=cfg).estimate
                 for a in range(0, frames, chunk)]
        out["chunked_wall_s"] = time.perf_counter() - t0
        out["chunked_vs_global"] = {"chunk_frames": chunk, "global": _per_chunk(res.estimate, scene.truth, chunk),
                                    "chunked": _per_chunk(parts, scene.truth, chunk)}
    return out


def _in_process(fn, *args):
    """``fn(*args)`` in a fresh spawned process (its own peak RSS)."""
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(fn, args)


def long_takes(quick: bool = False) -> dict:
    """The long-take figures of the module docstring (fresh process each)."""
    T, chunk = (300, 50) if quick else (3000, 100)
    small = _in_process(_long_take, "static4", T // 10)
    big = _in_process(_long_take, "static4", T)
    ego = _in_process(_long_take, "ego4", T, chunk)
    g, c = ego["chunked_vs_global"]["global"], ego["chunked_vs_global"]["chunked"]
    return {
        "long_frames": T, "wall_s_T3000": big["wall_s"], "rss_mb_T3000": big["rss_mb"],
        "wall_s_T3000_T300_base": small["wall_s"], "ratio_T3000_T300": big["wall_s"] / small["wall_s"],
        "w_mpjpe_se3_mm_T3000": big["w_mpjpe_se3_mm"],
        "wall_s_T3000_ego4": ego["wall_s"], "rss_mb_T3000_ego4": ego["rss_mb"],
        "w_mpjpe_se3_mm_T3000_ego4": ego["w_mpjpe_se3_mm"], "chunked_wall_s_T3000_ego4": ego["chunked_wall_s"],
        "chunked_vs_global": {**ego["chunked_vs_global"],
                              "w_mpjpe_ratio_global_over_chunked": g["w_mpjpe_se3_mm"] / c["w_mpjpe_se3_mm"],
                              "scale_spread_ratio_global_over_chunked":
                                  g["scale_spread_pct"] / max(c["scale_spread_pct"], 1e-12)},
    }


def run(quick: bool = False, long: bool | None = None) -> dict:
    seeds = [0] if quick else [0, 1, 2]
    frames = 100 if quick else 300
    warm = synth.generate("static4", seed=99, frames=20)
    solve(warm.session, config=_full())  # compile kernels outside the timed runs
    rows = {"init": [], "per_frame": [], "full": []}
    walls = {"full": [], "per_frame": []}
    iterations = []
    for seed in seeds:
        scene = synth.generate("static4", seed=seed, frames=frames)
        rows["init"].append(_pick(evaluate(initial_estimate(scene.session), scene.truth)))
        res, wall = _timed_solve(scene.session, _full())
        rows["full"].append(_pick(evaluate(res.estimate, scene.truth)))
        walls["full"].append(wall)
        iterations.append(res.iterations)
        res_pf, wall_pf = _timed_solve(scene.session, _full(per_frame=True))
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
        out[key] = _timed_solve(scene.session, _full())[1]
    out["scaling_frames"] = [t_small, t_big]
    # robustness: 30 % outliers instead of 10 %
    scene = synth.generate("static4", seed=0, frames=frames, outlier_rate=0.30)
    res, _ = _timed_solve(scene.session, _full())
    out["w_mpjpe_se3_mm_outliers30"] = float(evaluate(res.estimate, scene.truth)["w_mpjpe_se3_mm"])
    out["w_mpjpe_se3_mm_outliers10_seed0"] = rows["full"][0]["w_mpjpe_se3_mm"]
    if (not quick) if long is None else long:
        out.update(long_takes(quick))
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
    if "wall_s_T3000" in result:
        r, cg = result, result["chunked_vs_global"]
        g, c = cg["global"], cg["chunked"]
        lines += [
            f"long take, {r['long_frames']} frames: static4 {r['wall_s_T3000']:.1f} s, peak RSS {r['rss_mb_T3000']:.0f} MB "
            f"(÷ {r['long_frames'] // 10} frames: {r['ratio_T3000_T300']:.1f}); ego4 {r['wall_s_T3000_ego4']:.1f} s, "
            f"peak RSS {r['rss_mb_T3000_ego4']:.0f} MB",
            f"ego4 one global solve vs {cg['chunk_frames']}-frame chunks (scored per chunk): W-MPJPE(SE3) "
            f"{g['w_mpjpe_se3_mm']:.1f} vs {c['w_mpjpe_se3_mm']:.1f} mm (× {cg['w_mpjpe_ratio_global_over_chunked']:.2f}), "
            f"TE {g['te_m']:.3f} vs {c['te_m']:.3f} m, scale spread {g['scale_spread_pct']:.2f} vs "
            f"{c['scale_spread_pct']:.2f} % (× {cg['scale_spread_ratio_global_over_chunked']:.2f})",
        ]
    return "\n".join(lines)

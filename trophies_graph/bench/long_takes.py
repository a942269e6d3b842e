"""``trophies-graph bench long-takes``: one solve of a long take, and long takes in chunks.

Each take in a fresh process (its peak RSS its own); quick: 300 frames, chunks of 50.

- ``static4`` (``--row static4``): 3000 frames (100 s at 30 fps), one solve with the calibrated
  rig: ``wall_s``, ``rss_mb`` (peak RSS), ``w_mpjpe_se3_mm``; ``ratio_T3000_T300`` against the same
  solve at 300 frames.
- ``ego4`` (``--row ego4``): 3000 frames, uncalibrated (DUSt3R-like cameras, SLAM-like
  trajectories, head ties), one solve; ``chunked_vs_global``: the same take cut into 100-frame
  chunks, each solved on its own (its own Sim(3)s, scale and floor — what SLAHMR does with long
  takes) against the one global solve, both scored chunk by chunk (each chunk's W-MPJPE, HSfM
  convention: SE(3) of the cameras, against its truth, mean over chunks; TE likewise) and the
  scale spread: over chunks, (max − min) / median of the scale of the Sim(3) that maps the
  chunk's camera centres onto the truth's, in %.
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import time

import numpy as np

from trophies_graph import metrics as M
from trophies_graph import synth
from trophies_graph.bench.batch import full_config, timed_solve, uncalibrated_config
from trophies_graph.errors import InputError
from trophies_graph.estimate import Estimate, PersonTrack
from trophies_graph.evaluate import evaluate
from trophies_graph.solvers.batch import solve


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
    solve(warm.session, config=full_config())
    solve(warm.session, config=uncalibrated_config())
    scene = synth.generate(preset, seed=0, frames=frames)
    cfg = uncalibrated_config() if preset == "ego4" else full_config()
    res, wall = timed_solve(scene.session, cfg)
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
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(fn, args)


ROWS = ("static4", "ego4")


def run(quick: bool = False, rows=None) -> dict:
    """``rows``: ``static4`` and / or ``ego4`` (default both; ego4 at 3000 frames is the long one)."""
    rows = list(rows or ROWS)
    bad = [r for r in rows if r not in ROWS]
    if bad:
        raise InputError(f"bench long-takes: unknown row {bad[0]!r}; rows: {', '.join(ROWS)}")
    T, chunk = (300, 50) if quick else (3000, 100)
    out = {"long_frames": T}
    if "static4" in rows:
        small = _in_process(_long_take, "static4", T // 10)
        big = _in_process(_long_take, "static4", T)
        out["static4"] = {**big, "base_wall_s": small["wall_s"], "ratio_T3000_T300": big["wall_s"] / small["wall_s"]}
    if "ego4" in rows:
        ego = _in_process(_long_take, "ego4", T, chunk)
        g, c = ego["chunked_vs_global"]["global"], ego["chunked_vs_global"]["chunked"]
        ego["chunked_vs_global"].update(
            w_mpjpe_ratio_global_over_chunked=g["w_mpjpe_se3_mm"] / c["w_mpjpe_se3_mm"],
            scale_spread_ratio_global_over_chunked=g["scale_spread_pct"] / max(c["scale_spread_pct"], 1e-12))
        out["ego4"] = ego
    return out


def format_table(result: dict) -> str:
    lines = [f"bench long-takes: {result['long_frames']} frames (static4: calibrated rig; ego4: uncalibrated)"]
    if "static4" in result:
        r = result["static4"]
        lines.append(f"static4: {r['wall_s']:.1f} s, peak RSS {r['rss_mb']:.0f} MB, W-MPJPE(SE3) {r['w_mpjpe_se3_mm']:.1f} mm; "
                     f"÷ {result['long_frames'] // 10} frames ({r['base_wall_s']:.1f} s): {r['ratio_T3000_T300']:.1f}")
    if "ego4" in result:
        r = result["ego4"]
        cg = r["chunked_vs_global"]
        g, c = cg["global"], cg["chunked"]
        lines += [
            f"ego4: {r['wall_s']:.1f} s, peak RSS {r['rss_mb']:.0f} MB, W-MPJPE(SE3) {r['w_mpjpe_se3_mm']:.1f} mm",
            f"ego4 one global solve vs {cg['chunk_frames']}-frame chunks (scored per chunk): W-MPJPE(SE3) "
            f"{g['w_mpjpe_se3_mm']:.1f} vs {c['w_mpjpe_se3_mm']:.1f} mm (× {cg['w_mpjpe_ratio_global_over_chunked']:.2f}), "
            f"TE {g['te_m']:.3f} vs {c['te_m']:.3f} m, scale spread {g['scale_spread_pct']:.2f} vs "
            f"{c['scale_spread_pct']:.2f} % (× {cg['scale_spread_ratio_global_over_chunked']:.2f})",
        ]
    return "\n".join(lines)

"""``trophies-graph bench online``: per-frame iSAM2 updates on ``static4``, ``static4-2p``, ``ego4``
and the real Pose2Sim trial.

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
``finalize(batch=True)`` (the batch solve of the streamed measurements from the online
estimate), ``w_mpjpe_se3_mm_batch`` the batch solve of the same session. Every timed stream gets
every cue of the session (keypoints, the body regressor's views, contact; ``_keypoints`` rows:
keypoints only, as before the cues were streamed). ``load_1min``: the machine's load average
before and after (2 shared cores: absolute times move with it, ratios within one run much less).
Full run: T=1000; ``quick``: T=200.

``uncalibrated``: ``static4`` with DUSt3R-like up-to-scale cameras (``camera_source="dust3r"``),
seeds 0–2, 300 frames (``quick``: seed 0, 100 frames), the rows of ``bench ablation``
(:data:`UNCALIBRATED_ROWS`: ``full``, ``no_body_prior``, ``no_contact``, ``no_gravity``), each
as the batch solve, online (as returned), ``smoothed`` (``finalize()``) and ``finalized``
(``finalize(batch=True)``), medians over seeds; the streams run first, the batch solves after.
``update_ms_*``: add_frame with every cue after the warm-up, median over seeds of the median /
p95 per stream.

``ego4`` (preset): 4 people wearing 4 moving cameras (DUSt3R-like keyframes, SLAM-like
trajectories, IMU gravity; :mod:`trophies_graph.solvers.online.moving`), keypoints only (no body
regressor, no contact); latency over ``T`` frames (``growth_p95_last_over_first_ego4`` as for
static4), W-MPJPE (HSfM convention) of the estimates as returned and of the batch solve of the
same measurements over ``T_EGO_ACCURACY`` frames (the batch of ego4 takes minutes; ``quick``:
100 and 60 frames). ``real`` (preset, not in the default): the Pose2Sim balancing trial,
:mod:`trophies_graph.bench.online_real` (``bench online-real``).
"""

from __future__ import annotations

import os
import time

import numpy as np

from trophies_graph import keys as K
from trophies_graph import synth
from trophies_graph.bench import online_real
from trophies_graph.bench.ablation import ROWS as ABLATION_ROWS
from trophies_graph.config import ProblemConfig
from trophies_graph.errors import InputError
from trophies_graph.evaluate import evaluate
from trophies_graph.solvers.batch import SolverConfig, solve
from trophies_graph.solvers.online import OnlineConfig, OnlineEstimator, run_session
from trophies_graph.solvers.online.cues import frame_cues

#: rows of the uncalibrated comparison (the ablation's, and the batch without the body regressor)
UNCALIBRATED_ROWS = {"full": ABLATION_ROWS["full"], "no_body_prior": {"body_prior": False},
                     "no_contact": ABLATION_ROWS["no_contact"], "no_gravity": ABLATION_ROWS["no_gravity"]}
UNCALIBRATED_METRICS = ("w_mpjpe_se3_mm", "pa_mpjpe_mm", "scale_err_pct", "gravity_err_deg", "foot_skate_mm")
KINDS = ("batch", "online", "smoothed", "finalized")
PRESETS = ("calibrated", "uncalibrated", "ego4", "real")
DEFAULT_PRESETS = ("calibrated", "uncalibrated", "ego4")   # "real" is also ``bench online-real`` (``bench all``)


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
        r = est.add_frame(t, session.uv[:, t], session.conf[:, t], **frame_cues(session, t))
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
    res = [est.add_frame(t, uv[:, t], conf[:, t], **frame_cues(sc.session, t)) for t in range(T)]
    at = next(n for n, r in enumerate(res) if r is not None and r.present[1])
    after = [r.update_ms for r in res[at + 1:]]
    return {"update_ms_entry": res[at].update_ms, "entry_frame": at,
            "update_ms_median_after_entry": float(np.median(after))}


T_EGO_ACCURACY = 100


def _ego4(quick: bool) -> dict:
    """ego4: latency over T frames, accuracy against the batch over ``T_EGO_ACCURACY``."""
    T = 100 if quick else 1000
    Ta = 60 if quick else T_EGO_ACCURACY
    pc = ProblemConfig(camera_source="dust3r", body_prior=False, contact=False)
    cfg = OnlineConfig(problem=pc, warmup_iterations=10)
    scene = synth.generate("ego4", seed=0, frames=T)
    t0 = time.perf_counter()
    est, res = run_session(scene.session, config=cfg)
    out = {"frames_ego4": T, "wall_s_online_ego4": time.perf_counter() - t0}
    tm = _timings(res, T)
    out["update_ms_median_ego4"], out["update_ms_p95_ego4"] = tm["median"], tm["p95"]
    out["update_ms_max_ego4"] = tm["max"]
    out["growth_p95_last_over_first_ego4"] = tm["p95_last"] / tm["p95_first"] if T >= 300 else None
    parts = np.array(est.timing)[10:] * 1e3
    for n, name in enumerate(("predict", "prefit", "linearize", "isam2_update", "cameras", "estimate")):
        out[f"ms_median_{name}_ego4"] = float(np.median(parts[:, n]))
    acc = scene if Ta == T else synth.generate("ego4", seed=0, frames=Ta)
    est_a = est if Ta == T else run_session(acc.session, config=cfg)[0]
    w = lambda e: float(evaluate(e, acc.truth)["w_mpjpe_se3_mm"])  # noqa: E731
    out["frames_ego4_accuracy"] = Ta
    out["w_mpjpe_se3_mm_online_ego4"] = w(est_a.online_estimate(acc.session.times))
    out["w_mpjpe_se3_mm_online_smoothed_ego4"] = w(est_a.finalize(times=acc.session.times))
    t0 = time.perf_counter()
    batch = solve(acc.session, config=SolverConfig(pc, progress=False))
    out["wall_s_batch_ego4"] = time.perf_counter() - t0
    out["w_mpjpe_se3_mm_batch_ego4"] = w(batch.estimate)
    out["online_over_batch_ego4"] = out["w_mpjpe_se3_mm_online_ego4"] / out["w_mpjpe_se3_mm_batch_ego4"]
    return out


def _uncalibrated(quick: bool, rows) -> dict:
    """The uncalibrated static4 rows (module docstring): {row: {kind: medians}, "_per_seed": …}."""
    seeds, frames = ([0], 100) if quick else ([0, 1, 2], 300)
    load0 = os.getloadavg()[0]
    warm = synth.generate("static4", seed=99, frames=40)
    run_session(warm.session, config=OnlineConfig(problem=ProblemConfig(camera_source="dust3r")))  # compile
    scenes = {s: synth.generate("static4", seed=s, frames=frames) for s in seeds}
    W = OnlineConfig().warmup
    runs, out = {}, {"seeds": seeds, "frames": frames, "rows": list(rows)}
    for name in rows:   # the streams first (timed), then the batch solves
        for s in seeds:
            cfg = OnlineConfig(problem=ProblemConfig(camera_source="dust3r", **UNCALIBRATED_ROWS[name]))
            t0 = time.perf_counter()
            est, res = run_session(scenes[s].session, config=cfg)
            ms = np.array([r.update_ms for r in res[W:] if r is not None])
            runs[(name, s)] = {"est": est, "wall_s_online": time.perf_counter() - t0,
                               "update_ms_median": float(np.median(ms)), "update_ms_p95": float(np.percentile(ms, 95))}
    per_seed = {}
    for (name, s), r in runs.items():
        sc, est = scenes[s], r.pop("est")
        times = sc.session.times
        m = lambda e: {k: float(evaluate(e, sc.truth)[k]) for k in UNCALIBRATED_METRICS}  # noqa: E731
        row = {"online": m(est.online_estimate(times)), "smoothed": m(est.finalize(times=times))}
        t0 = time.perf_counter()
        row["finalized"] = m(est.finalize(batch=True, times=times))
        r["wall_s_finalized"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        cfg = SolverConfig(ProblemConfig(camera_source="dust3r", **UNCALIBRATED_ROWS[name]), progress=False)
        row["batch"] = m(solve(sc.session, config=cfg).estimate)
        r["wall_s_batch"] = time.perf_counter() - t0
        row.update(r)
        per_seed.setdefault(name, []).append(row)
    for name, rs in per_seed.items():
        med = {kind: {k: float(np.median([r[kind][k] for r in rs])) for k in UNCALIBRATED_METRICS} for kind in KINDS}
        for k in ("update_ms_median", "update_ms_p95", "wall_s_online", "wall_s_finalized", "wall_s_batch"):
            med[k] = float(np.median([r[k] for r in rs]))
        b = med["batch"]
        w = "w_mpjpe_se3_mm"
        med["online_over_batch"] = med["online"][w] / b[w]
        med["online_over_batch_per_seed_median"] = float(np.median([r["online"][w] / r["batch"][w] for r in rs]))
        med["scale_online_over_batch"] = med["online"]["scale_err_pct"] / b["scale_err_pct"]
        med["finalized_over_batch"] = med["finalized"][w] / b[w]
        med["finalized_over_batch_per_seed_median"] = float(np.median([r["finalized"][w] / r["batch"][w] for r in rs]))
        med["smoothed_over_batch"] = med["smoothed"][w] / b[w]
        out[name] = med
    out["_per_seed"] = per_seed
    out["load_1min"] = [load0, os.getloadavg()[0]]
    return out


def run(quick: bool = False, rows=None, presets=None) -> dict:
    """``presets``: any of :data:`PRESETS` — "calibrated" (static4 / static4-2p with the rig),
    "uncalibrated", "ego4" (moving cameras), "real" (the Pose2Sim trial) (default :data:`DEFAULT_PRESETS`);
    ``rows``: the uncalibrated rows (default :data:`UNCALIBRATED_ROWS`)."""
    presets = list(presets or DEFAULT_PRESETS)
    unknown = sorted(set(presets) - set(PRESETS)) + sorted(set(rows or ()) - set(UNCALIBRATED_ROWS))
    if unknown:
        raise InputError(f"bench online: unknown preset(s) / row(s) {unknown}; presets: {', '.join(PRESETS)}; "
                         f"rows: {', '.join(UNCALIBRATED_ROWS)}")
    out = {}
    if "calibrated" in presets:
        out.update(_calibrated(quick))
    if "uncalibrated" in presets:
        out["uncalibrated"] = _uncalibrated(quick, list(rows or UNCALIBRATED_ROWS))
    if "real" in presets:
        out.update(online_real.run(quick))
    if "ego4" in presets:
        out.update(_ego4(quick))
    return out


def _calibrated(quick: bool) -> dict:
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
    for n, name in enumerate(("predict", "prefit", "linearize", "isam2_update", "cameras", "estimate")):
        out[f"ms_median_{name}"] = float(np.median(parts[:, n]))
    t0 = time.perf_counter()
    est, res_v = run_session(scene.session)          # the default: cameras variable
    out["wall_s_online"] = time.perf_counter() - t0
    tv = _timings(res_v, T)
    est_k = OnlineEstimator.from_session(scene.session)   # keypoints only, as before the cues
    res_k = [est_k.add_frame(t, scene.session.uv[:, t], scene.session.conf[:, t]) for t in range(T)]
    tk = _timings(res_k, T)
    out["update_ms_median_keypoints"] = tk["median"]
    out["update_ms_p95_keypoints"] = tk["p95"]
    out["cues_over_keypoints_median"] = tv["median"] / tk["median"]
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
    out["w_mpjpe_se3_mm_online_keypoints"] = w(est_k.online_estimate(times))
    out["w_mpjpe_se3_mm_online_2p"] = w(est2.online_estimate(scene2.session.times), scene2.truth)
    t0 = time.perf_counter()
    out["w_mpjpe_se3_mm_online_lm"] = w(est.finalize(batch=True, times=times))
    out["wall_s_online_lm"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    # the same measurements: the stream takes every cue of the session, as the batch does
    batch = solve(scene.session, config=SolverConfig(ProblemConfig(), progress=False))
    out["wall_s_batch"] = time.perf_counter() - t0
    out["w_mpjpe_se3_mm_batch"] = w(batch.estimate)
    out["w_mpjpe_se3_mm_batch_keypoints"] = w(solve(scene.session, config=SolverConfig(
        ProblemConfig(body_prior=False), progress=False)).estimate)
    out["online_over_batch"] = out["w_mpjpe_se3_mm_online"] / out["w_mpjpe_se3_mm_batch"]
    out["online_over_batch_cams_frozen"] = out["w_mpjpe_se3_mm_online_cams_frozen"] / out["w_mpjpe_se3_mm_batch"]
    return out


TARGETS = (("update_ms_median", "≤ 3"), ("update_ms_p95", "≤ 6"), ("growth_p95_last_over_first", "≤ 1.3"),
           ("update_ms_median_2p", "≤ 6"), ("update_ms_p95_2p", "≤ 12"), ("update_ms_p95_cams_variable", "≤ 15"),
           ("online_over_batch", "≤ 1.25"),
           ("marginal_newest_ms", "≤ 2"))
EGO4_TARGETS = (("update_ms_median_ego4", "≤ 15"), ("update_ms_p95_ego4", "≤ 30"),
                ("growth_p95_last_over_first_ego4", "≤ 1.3"), ("online_over_batch_ego4", "≤ 1.3"))


UNCALIBRATED_TARGETS = (("online_over_batch", "≤ 1.25"), ("scale_online_over_batch", "≤ 1.25"),
                        ("finalized_over_batch", "≤ 1.05"), ("update_ms_median", "≤ 4"), ("update_ms_p95", "≤ 8"))


def format_table(result: dict) -> str:
    lines = []
    if "frames" in result:
        lines.append(f"bench online: static4 / static4-2p, T={result['frames']}, 30-frame batch warm-up; timings with "
                     "the cameras frozen after it unless stated, accuracy with the default (cameras variable); "
                     "ms per add_frame (update + newest estimate), every cue of the session streamed; "
                     f"load {result['load_1min'][0]:.2f} → {result['load_1min'][1]:.2f}")
        for k, target in TARGETS:
            lines.append(f"  {k:<34} {result[k]:>9.3f}   target {target}")
        for k in ("update_ms_p95_first", "update_ms_p95_last", "update_ms_max", "update_ms_median_cams_variable",
                  "update_ms_max_cams_variable", "update_ms_median_keypoints", "update_ms_p95_keypoints",
                  "cues_over_keypoints_median", "update_ms_max_2p", "update_ms_median_2p_cams_variable",
                  "update_ms_p95_2p_cams_variable", "update_ms_entry", "update_ms_median_after_entry",
                  "kernel_calls_per_frame", "w_mpjpe_se3_mm_online", "w_mpjpe_se3_mm_online_smoothed",
                  "w_mpjpe_se3_mm_online_lm", "w_mpjpe_se3_mm_online_cams_frozen", "online_over_batch_cams_frozen",
                  "w_mpjpe_se3_mm_online_keypoints", "w_mpjpe_se3_mm_batch", "w_mpjpe_se3_mm_batch_keypoints",
                  "w_mpjpe_se3_mm_online_2p", "wall_s_online", "wall_s_online_cams_frozen",
                  "wall_s_online_lm", "wall_s_batch",
                  "ms_median_predict", "ms_median_prefit", "ms_median_linearize", "ms_median_isam2_update",
                  "ms_median_cameras", "ms_median_estimate"):
            lines.append(f"  {k:<34} {result[k]:>9.3f}")
    u = result.get("uncalibrated")
    if u:
        lines.append(f"\nuncalibrated static4 (DUSt3R-like cameras), seeds {u['seeds']}, {u['frames']} frames, median over "
                     "seeds; W-MPJPE HSfM convention (SE(3) of the cameras, no scale), mm; scale error %; "
                     f"load {u['load_1min'][0]:.2f} → {u['load_1min'][1]:.2f}")
        lines.append(f"{'':<15}" + "".join(f"{kind + ' W':>13}" for kind in KINDS) +
                     "".join(f"{kind + ' scale':>15}" for kind in KINDS) + f"{'ms med':>9}{'ms p95':>9}")
        for name in u["rows"]:
            r = u[name]
            lines.append(f"{name:<15}" + "".join(f"{r[kind]['w_mpjpe_se3_mm']:>13.1f}" for kind in KINDS) +
                         "".join(f"{r[kind]['scale_err_pct']:>15.2f}" for kind in KINDS) +
                         f"{r['update_ms_median']:>9.2f}{r['update_ms_p95']:>9.2f}")
        if "full" in u:
            f = u["full"]
            for k, target in UNCALIBRATED_TARGETS:
                lines.append(f"  full {k:<32} {f[k]:>9.3f}   target {target}")
            for k in ("online_over_batch_per_seed_median", "finalized_over_batch_per_seed_median", "smoothed_over_batch"):
                lines.append(f"  full {k:<32} {f[k]:>9.3f}")
    if "frames_ego4" in result:
        lines.append(f"\nego4 (moving cameras), T={result['frames_ego4']}, accuracy over {result['frames_ego4_accuracy']} frames")
        for k, target in EGO4_TARGETS:
            v = result[k]
            lines.append(f"  {k:<34} {'—' if v is None else format(v, '>9.3f'):>9}   target {target}")
        for k in ("update_ms_max_ego4", "w_mpjpe_se3_mm_online_ego4", "w_mpjpe_se3_mm_online_smoothed_ego4",
                  "w_mpjpe_se3_mm_batch_ego4", "wall_s_online_ego4", "wall_s_batch_ego4",
                  "ms_median_predict_ego4", "ms_median_prefit_ego4", "ms_median_linearize_ego4",
                  "ms_median_isam2_update_ego4", "ms_median_estimate_ego4"):
            lines.append(f"  {k:<34} {result[k]:>9.3f}")
    if "real_online_over_batch" in result:
        lines += [""] + online_real.format_lines(result)
    return "\n".join(lines)


if __name__ == "__main__":
    import json
    import sys

    r = run(quick="--quick" in sys.argv)
    print(format_table(r))
    print(json.dumps(r, indent=1))

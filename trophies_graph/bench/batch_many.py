"""``trophies-graph bench batch-many``: 20 synthetic takes through ``trophies-graph batch``.

Takes: ``static4``, 100 frames, seeds 0–19 (``--quick``: 6 takes × 30 frames), written by
``synth`` into a temporary ROOT and copied once per engine. Engines, each on its own copy:
``serial`` (the local pool with one worker: the same per-take work, one take at a time),
``pool2`` (local pool of 2), ``dask2`` (Dask ``LocalCluster`` of 2 single-threaded workers,
optional extra ``cluster``).

Figures:

- ``wall_s`` — the whole ``run_batch`` call as a user waits for it (worker / cluster start and
  shutdown included); ``throughput_vs_serial`` = serial wall ÷ engine wall;
  ``steady_throughput_vs_serial`` the same without the engines' start-up (``startup_s``).
- ``max_diff_vs_serial`` — largest |difference| of any estimate array (cameras, roots, θ, β,
  joints) of any take against the serial run; ``bit_identical`` whether every array is equal.
- ``gap_s`` — scheduler overhead per take: the mean idle time of a worker between the end of one
  take and the start of its next (dispatch, result return, bookkeeping), measured from the
  workers' own clocks; ``all_in_overhead_s`` = (workers × wall − Σ take time) ÷ takes, which
  adds start-up, shutdown and the idle tail while the last take runs.
- ``skip_all_s`` — a second run once every take is done (every take skipped), in-process and as
  the ``trophies-graph batch`` command (a fresh Python; ``cli_startup_s`` is that command's
  start alone, ``batch --help``); ``changed_rerun`` — after one take's session is replaced,
  which takes ran.
- ``peak_rss_mb`` — the largest peak resident set size of any worker process.
- ``cpu_s_mean`` — CPU time per take in its worker; ``cpu_share`` = Σ CPU time ÷ (workers ×
  wall): the fraction of their cores the workers got (near 1 on a quiet machine; on a loaded one
  the wall-time ratios say more about the neighbours than about the engine).

Timings carry the machine's load (reported as the load average at start and end).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from trophies_graph import synth
from trophies_graph.pipeline.batch import run_batch

TARGETS = {"pool2": 1.8, "dask2": 1.7}


def _arrays(path: Path) -> dict:
    with np.load(path) as d:
        return {k: d[k] for k in d.files if k != "meta"}


def _compare(root: Path, ref_root: Path, names) -> tuple[float, bool]:
    worst, same = 0.0, True
    for n in names:
        a, b = _arrays(root / n / "solve" / "estimate.npz"), _arrays(ref_root / n / "solve" / "estimate.npz")
        if a.keys() != b.keys():
            return float("inf"), False
        for k in a:
            if a[k].shape != b[k].shape:
                return float("inf"), False
            if a[k].size:
                worst = max(worst, float(np.max(np.abs(a[k].astype(float) - b[k].astype(float)))))
            same = same and np.array_equal(a[k], b[k])
    return worst, same


def _gaps(results: list[dict]) -> list[float]:
    by_pid: dict = {}
    for r in results:
        by_pid.setdefault((r.get("host"), r.get("pid")), []).append(r)
    gaps = []
    for rs in by_pid.values():
        rs.sort(key=lambda r: r["t_start"])
        gaps += [b["t_start"] - a["t_end"] for a, b in zip(rs, rs[1:])]
    return gaps


def _engine_row(name, run, wall, workers, serial_wall) -> dict:
    results = run.results
    take_s = [r["wall_s"] for r in results]
    gaps = _gaps(results)
    by_pid = {}
    for r in results:
        by_pid[(r.get("host"), r.get("pid"))] = max(by_pid.get((r.get("host"), r.get("pid")), 0.0), r["peak_rss_mb"])
    startup = run.report["engine"].get("startup_s") or 0.0
    return {
        "wall_s": wall, "startup_s": startup, "workers": workers,
        "ok": run.report["totals"]["ok"], "retries": run.report["totals"]["retries"],
        "take_s_mean": float(np.mean(take_s)), "take_s_sum": float(np.sum(take_s)),
        "cpu_s_mean": float(np.mean([r["cpu_s"] for r in results])),
        "cpu_share": float(np.sum([r["cpu_s"] for r in results])) / (workers * wall),
        "throughput_vs_serial": serial_wall / wall if serial_wall else 1.0,
        "gap_s": float(np.mean(gaps)) if gaps else 0.0, "gap_s_max": float(np.max(gaps)) if gaps else 0.0,
        "all_in_overhead_s": (workers * wall - float(np.sum(take_s))) / len(take_s),
        "peak_rss_mb": max(by_pid.values()), "peak_rss_mb_per_worker": sorted(by_pid.values()),
    }


def run(quick: bool = False) -> dict:
    n, frames = (6, 30) if quick else (20, 100)
    names = [f"take{s:02d}" for s in range(n)]
    load0 = os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix="bench-batch-many-"))
    try:
        src = tmp / "src"
        t0 = time.perf_counter()
        for s, name in enumerate(names):
            synth.generate("static4", seed=s, frames=frames).save(src / name)
        synth_s = time.perf_counter() - t0
        out = {"takes": n, "frames": frames, "preset": "static4", "synth_s": synth_s, "engines": {}}
        engines = [("serial", {"jobs": 1}, 1), ("pool2", {"jobs": 2}, 2)]
        try:
            import distributed  # noqa: F401

            engines.append(("dask2", {"dask_local": 2}, 2))
        except ImportError:
            out["dask_missing"] = "Dask distributed is not installed (pip install 'trophies-graph[cluster]')"
        serial_wall = None
        for name, kw, workers in engines:
            root = tmp / name
            shutil.copytree(src, root)
            t0 = time.perf_counter()
            run_ = run_batch(root, progress=False, **kw)
            wall = time.perf_counter() - t0
            row = _engine_row(name, run_, wall, workers, serial_wall)
            if name == "serial":
                serial_wall = wall
                row["throughput_vs_serial"] = 1.0
            else:
                row["steady_throughput_vs_serial"] = ((serial_wall - out["engines"]["serial"]["startup_s"])
                                                      / (wall - row["startup_s"]))
                row["max_diff_vs_serial"], row["bit_identical"] = _compare(root, tmp / "serial", names)
            out["engines"][name] = row

        # a second run once all is done, in-process and as the command
        root = tmp / "serial"
        t0 = time.perf_counter()
        again = run_batch(root, jobs=2, progress=False)
        out["skip_all_s"] = time.perf_counter() - t0
        out["skip_all_skipped"] = again.report["totals"]["skipped"]
        exe = Path(sys.executable).with_name("trophies-graph")
        cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "trophies_graph.cli"]
        t0 = time.perf_counter()
        proc = subprocess.run([*cmd, "batch", str(root), "--no-progress"], capture_output=True, text=True)
        out["skip_all_cli_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        subprocess.run([*cmd, "batch", "--help"], capture_output=True, text=True)
        out["cli_startup_s"] = time.perf_counter() - t0  # Python + trophies_graph.cli's parser, no batch work
        out["skip_all_cli_ok"] = proc.returncode == 0 and f"{n} skipped" in proc.stdout

        # one input changed: only that take re-runs
        changed = names[n // 3]
        synth.generate("static4", seed=1000, frames=frames).session.save(root / changed / "session")
        t0 = time.perf_counter()
        rerun = run_batch(root, jobs=2, progress=False)
        out["changed_take"] = changed
        out["changed_rerun"] = [e["path"] for e in rerun.report["takes"] if e["status"] == "ok"]
        out["changed_rerun_s"] = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out["loadavg_start"], out["loadavg_end"] = list(load0), list(os.getloadavg())
    out["cpus"] = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return out


def format_table(result: dict) -> str:
    e = result["engines"]
    lines = [f"bench batch-many: {result['takes']} × {result['preset']} takes of {result['frames']} frames, "
             f"{result['cpus']} CPUs, load average {result['loadavg_start'][0]:.1f} → {result['loadavg_end'][0]:.1f} "
             "(a loaded machine depresses the parallel figures)",
             f"{'engine':<8}{'wall s':>9}{'start s':>9}{'take s':>9}{'× serial':>10}{'steady ×':>10}"
             f"{'gap s':>8}{'all-in s':>10}{'CPU s':>8}{'CPU share':>10}{'RSS MB':>9}{'max diff':>11}{'bitwise':>9}"]
    for name, r in e.items():
        lines.append(f"{name:<8}{r['wall_s']:>9.1f}{r['startup_s']:>9.1f}{r['take_s_mean']:>9.2f}"
                     f"{r['throughput_vs_serial']:>10.2f}{r.get('steady_throughput_vs_serial', 1.0):>10.2f}"
                     f"{r['gap_s']:>8.3f}{r['all_in_overhead_s']:>10.2f}{r['cpu_s_mean']:>8.2f}{r['cpu_share']:>10.2f}"
                     f"{r['peak_rss_mb']:>9.0f}"
                     f"{r.get('max_diff_vs_serial', 0.0):>11.1e}{str(r.get('bit_identical', '-')):>9}")
    lines.append("")
    lines.append("target                                        figure")
    for name, target in TARGETS.items():
        if name in e:
            lines.append(f"{name} vs serial throughput ≥ {target}×".ljust(46) + f"{e[name]['throughput_vs_serial']:.2f}× "
                         f"(steady {e[name]['steady_throughput_vs_serial']:.2f}×)")
    diffs = [r["max_diff_vs_serial"] for r in e.values() if "max_diff_vs_serial" in r]
    lines.append("identical estimates (max diff ≤ 1e-9)".ljust(46) + f"{max(diffs):.1e}" if diffs else "")
    lines.append(f"second run, all {result['takes']} skipped ≤ 2 s".ljust(46)
                 + f"{result['skip_all_s']:.2f} s in-process ({result['skip_all_skipped']} skipped), "
                   f"{result['skip_all_cli_s']:.2f} s as the command (of which the CLI's start "
                   f"{result['cli_startup_s']:.2f} s)")
    lines.append("one input changed: only that take re-runs".ljust(46)
                 + f"{result['changed_rerun']} re-ran (changed {result['changed_take']}), {result['changed_rerun_s']:.1f} s")
    lines.append("scheduler overhead per take ≤ 0.3 s".ljust(46)
                 + ", ".join(f"{k} {r['gap_s']:.3f} s" for k, r in e.items()))
    lines.append("peak RSS per worker ≤ 1.5 GB".ljust(46)
                 + ", ".join(f"{k} {r['peak_rss_mb']:.0f} MB" for k, r in e.items()))
    if result.get("dask_missing"):
        lines.append(f"dask2: not run ({result['dask_missing']})")
    return "\n".join(lines)

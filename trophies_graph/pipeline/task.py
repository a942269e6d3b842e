"""The worker side of a batch: one take in, its outputs written atomically, a small dict out.

A task is a plain dict (JSON types only: paths as strings, options, the fingerprint the planner
computed), so any engine can ship it; :func:`run_task` never raises for a bad take, it returns
``status: "failed"`` with the error. Order of writes in ``OUT`` (the take's output folder):

1. ``.attempts/RUN.PID.NS.json`` — this attempt started here (pid, host, Dask worker); the count
   of a run's markers is the attempt number, so a retry after a lost worker is seen.
2. ``take.json`` (the record of an earlier run) is deleted: until step 4 nothing vouches for the
   folder, so a run killed midway is re-run, never skipped.
3. ``estimate.npz``, ``residuals.json`` (as ``trophies-graph solve``), ``metrics.json`` (as
   ``trophies-graph eval --json``, when the take has ground truth) — each atomically.
4. ``take.json`` — fingerprint, effective configuration, inputs, outputs with their SHA-256, and
   the result — atomically, last.

Python's stdout / stderr during the take go to ``OUT/log.txt``, written as the take runs (the one
file not written atomically: a take killed midway leaves the log up to that moment; no record
lists it, and the next run of the take starts it afresh). A take killed at any moment leaves
every other file either as the earlier run wrote it or complete, no ``take.json`` once step 2
is done, and hidden temp files at most (``storage``'s protocol), so the next run re-runs it.

Threads: :data:`THREAD_ENV` is what engines put in a worker's environment (one thread per
worker; results do not depend on it, but throughput does); :func:`limit_threads` does the same
at run time for numba and torch.
"""

from __future__ import annotations

import contextlib
import json
import os
import resource
import socket
import sys
import time
import traceback
from pathlib import Path

from trophies_graph.body import load_model
from trophies_graph.errors import TrophiesGraphError
from trophies_graph.estimate import Estimate
from trophies_graph.evaluate import METRIC_INFO, evaluate
from trophies_graph.io.exports import check_exports, write_exports
from trophies_graph.pipeline.config import solver_settings
from trophies_graph.pipeline.run import run_take
from trophies_graph.pipeline.takes import RECORD_NAME, file_digest
from trophies_graph.session import Session
from trophies_graph.solvers.batch import solve
from trophies_graph.storage import fsync_dir, jsonable, write_json

#: environment of a worker process: one thread per worker for every numeric library
THREAD_ENV = {
    "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1", "VECLIB_MAXIMUM_THREADS": "1", "NUMEXPR_NUM_THREADS": "1",
}
ATTEMPTS_DIR = ".attempts"
RECORD_FORMAT = "trophies_graph.batch_take"
RECORD_VERSION = 1


def limit_threads() -> None:
    """One thread for numba and torch in this process (BLAS follows :data:`THREAD_ENV`)."""
    try:
        import numba

        numba.set_num_threads(1)
    except Exception:  # noqa: BLE001 - a numba without a threading layer has nothing to limit
        pass
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def preload() -> None:
    """Get a worker ready: this module's imports (the solver) are done; one thread."""
    limit_threads()


def peak_rss_mb() -> float:
    """This process's peak resident set size so far (MB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _dask_worker() -> str | None:
    mod = sys.modules.get("distributed")
    if mod is None:
        return None
    try:
        return mod.get_worker().address
    except Exception:  # noqa: BLE001 - not inside a Dask worker
        return None


def mark_attempt(out: Path, run_id: str) -> int:
    """Leave this attempt's marker in ``out/.attempts``; return the attempt number of ``run_id``."""
    d = out / ATTEMPTS_DIR
    d.mkdir(parents=True, exist_ok=True)
    info = {"pid": os.getpid(), "host": socket.gethostname(), "worker": _dask_worker(), "start": time.time()}
    name = f"{run_id}.{os.getpid()}.{time.time_ns()}.json"
    write_json(d / name, info)
    return sum(1 for p in d.iterdir() if p.name.startswith(run_id + "."))


def attempt_markers(out, run_id: str) -> list[dict]:
    """The markers of ``run_id`` in ``out/.attempts`` (oldest first)."""
    d = Path(out) / ATTEMPTS_DIR
    found = []
    if d.is_dir():
        for p in sorted(d.iterdir()):
            if p.name.startswith(run_id + "."):
                try:
                    found.append(json.loads(p.read_text()))
                except (OSError, ValueError):
                    continue
    return sorted(found, key=lambda m: m.get("start", 0.0))


def clear_markers(out) -> None:
    """Remove ``out/.attempts`` (after the planner has read it)."""
    d = Path(out) / ATTEMPTS_DIR
    if d.is_dir():
        for p in d.iterdir():
            p.unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            d.rmdir()


_MODELS: dict = {}


def _model(name: str):
    """The body model ``name`` (one instance per worker process: Anny loads once)."""
    if name not in _MODELS:
        _MODELS[name] = load_model(name)
    return _MODELS[name]


def _digest_outputs(out: Path, names) -> dict:
    return {n: {k: v for k, v in file_digest(out / n).items() if k != "mtime_ns"} for n in names}


def _solve_session(task: dict, out: Path) -> dict:
    """Load, solve, write (as ``trophies-graph solve`` with its ``--export`` options, then
    ``eval --json`` against the truth); the result fields of the report."""
    opts = task["config"]["solve"]
    session = Session.load(task["session"])
    model_name, cfg = solver_settings(opts)
    exports = dict(formats=opts.get("export") or [], videos=opts.get("videos") or None)
    if exports["formats"] or exports["videos"]:  # refuse before solving what the exports would refuse after
        check_exports(exports["formats"], out, session.people, session.camera_names, overwrite=True,
                      videos=exports["videos"])
    t0 = time.perf_counter()
    model = _model(model_name)
    res = solve(session, model=model, config=cfg)
    solve_s = time.perf_counter() - t0
    write_json(out / "residuals.json", res.residuals)
    res.estimate.save(out / "estimate.npz")
    written = ["residuals.json", "estimate.npz"]
    if exports["formats"]:
        done = write_exports(res.estimate, session, exports["formats"], out, model=model, overwrite=True,
                             videos=exports["videos"], frame=opts.get("frame"), units=opts.get("units", "m"))
        written += [p.relative_to(out).as_posix() for p in done.all_files()]
    metrics = None
    if task.get("truth"):
        full = evaluate(res.estimate, Estimate.load(task["truth"]))
        write_json(out / "metrics.json", full)
        written.append("metrics.json")
        metrics = jsonable({k: full[k] for k in METRIC_INFO})
    return {"people": session.n_people, "frames": session.n_frames,
            "reproj_median_px": jsonable(res.residuals.get("median_px")), "metrics": metrics,
            "solve_s": solve_s, "iterations": res.iterations, "outputs": written}


def _run_video(task: dict, out: Path) -> dict:
    """A video take through ``trophies_graph.pipeline.run.run_take(videos, calibration, out,
    options)`` with the take's effective ``[run]`` options; its report gives ``people``,
    ``frames`` and ``reproj_median_px``, and every file it wrote under ``out`` is an output the
    record vouches for."""
    report = run_take([Path(v) for v in task["videos"]], Path(task["calibration"]), out,
                      dict(task["config"].get("run", {})))
    written = sorted(p.relative_to(out).as_posix() for p in out.rglob("*")
                     if p.is_file() and not p.name.startswith(".") and p.name not in (RECORD_NAME, "log.txt")
                     and ATTEMPTS_DIR not in p.parts)
    return {"people": len(report["people"]), "frames": report["frames"],
            "reproj_median_px": jsonable(report["reproj_median_px"]), "metrics": None,
            "solve_s": report["wall_s"].get("solve"), "outputs": written}


def run_task(task: dict) -> dict:
    """Run one take (``task`` from :func:`trophies_graph.pipeline.batch.plan`); the result dict:
    ``index, status ("ok" | "failed"), error, wall_s, people, frames, reproj_median_px,
    metrics, attempt, pid, host, peak_rss_mb, cpu_s, t_start, t_end`` (``cpu_s``: this process's
    CPU time on the take; ``t_*`` from ``time.time()``)."""
    t_start = time.time()
    t0, c0 = time.perf_counter(), time.process_time()
    out = Path(task["out"])
    result = {"index": task["index"], "status": "failed", "error": None, "people": None, "frames": None,
              "reproj_median_px": None, "metrics": None, "pid": os.getpid(), "host": socket.gethostname(),
              "attempt": 1}
    try:
        limit_threads()
        out.mkdir(parents=True, exist_ok=True)
        result["attempt"] = mark_attempt(out, task["run_id"])
        (out / RECORD_NAME).unlink(missing_ok=True)
        fsync_dir(out)  # the record is gone for good before any output changes
        with open(out / "log.txt", "w") as log, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
            try:
                fields = (_solve_session if task["kind"] == "session" else _run_video)(task, out)
            except TrophiesGraphError as exc:
                result["error"] = str(exc)
            except Exception as exc:  # noqa: BLE001 - a solver failure is this take's, not the batch's
                traceback.print_exc()
                result["error"] = f"{type(exc).__name__}: {exc} (traceback in {out / 'log.txt'})"
        if result["error"] is None:
            outputs = fields.pop("outputs")
            result.update(fields, status="ok")
            result["wall_s"] = time.perf_counter() - t0
            write_json(out / RECORD_NAME, {
                "format": RECORD_FORMAT, "version": RECORD_VERSION, "status": "ok",
                "path": task["path"], "kind": task["kind"], "fingerprint": task["fingerprint"],
                "config": task["config"], "config_sources": task.get("config_sources", {}),
                "inputs": task["inputs"], "outputs": _digest_outputs(out, outputs),
                "result": {k: result[k] for k in ("people", "frames", "reproj_median_px", "metrics", "wall_s")},
                "written": time.time(),
            })
    except OSError as exc:  # the output folder itself cannot be written
        result["error"] = f"{out}: cannot write the take's outputs ({exc})"
    result["wall_s"] = time.perf_counter() - t0
    result["cpu_s"] = time.process_time() - c0
    result["t_start"], result["t_end"] = t_start, time.time()
    result["peak_rss_mb"] = peak_rss_mb()
    return result

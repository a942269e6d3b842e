"""``trophies-graph batch ROOT``: every take under ROOT, skipping what is done, on one engine.

:func:`run_batch` = discover the takes (:mod:`.takes`) → resolve each one's configuration
(:mod:`.config`) → **plan**: a take whose record (``take.json``) was written for the same
fingerprint (inputs + effective configuration) and whose outputs are intact is skipped, a video
take is skipped while ``trophies-graph run`` does not exist, every other take becomes a task →
run the tasks on the engine (:mod:`.engines`) behind one progress bar → write
``ROOT/batch_report.json`` (atomically) and return it.

Report::

    {"takes": [{"path", "status": "ok" | "failed" | "skipped", "error", "wall_s", "retries",
                "people", "frames", "reproj_median_px", "metrics"}, ...],
     "totals": {"takes", "ok", "failed", "skipped", "retries", "wall_s", "take_wall_s",
                "peak_rss_mb"},
     "engine": {"name": "pool" | "dask", "workers", "scheduler", "startup_s", ...}}

``path`` is relative to ROOT; ``wall_s`` is the time this run spent on the take (in its worker,
load to record; for a skipped take the time to check it); ``retries`` how often it was started
again after its worker died; ``metrics`` the flat metrics of ``trophies_graph.evaluate`` (NaN →
null) when the take has ground truth, a skipped take keeping those of the run that made it.
A failed take is retried by the next run; ``overwrite`` re-runs every take. A plan that cannot
start — no takes, a bad ``Config.toml``, two takes writing one output — raises
:class:`~trophies_graph.errors.InputError` before anything runs.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from trophies_graph.body.anny import AnnyBody, anny_cache_dir  # imports neither torch nor anny
from trophies_graph.errors import InputError
from trophies_graph.pipeline import takes as TK
from trophies_graph.pipeline.config import ConfigResolver
from trophies_graph.pipeline.engines import DaskEngine, LocalPool
from trophies_graph.pipeline.task import clear_markers
from trophies_graph.storage import write_json

REPORT_NAME = "batch_report.json"
ENTRY_KEYS = ("path", "status", "error", "wall_s", "retries", "people", "frames", "reproj_median_px", "metrics")


@dataclass
class BatchRun:
    """``report`` (what ``batch_report.json`` holds), ``results`` (each task's worker result:
    timestamps, pid, peak RSS), ``path`` of the report file, ``wall_s`` of the whole call."""

    report: dict
    results: list[dict] = field(default_factory=list)
    path: Path | None = None
    wall_s: float = 0.0


def _entry(take: TK.Take, status: str, error=None, wall_s=None, retries=0, **fields) -> dict:
    e = {"path": take.rel, "status": status, "error": error, "wall_s": wall_s, "retries": retries,
         "people": None, "frames": None, "reproj_median_px": None, "metrics": None}
    e.update({k: v for k, v in fields.items() if k in ENTRY_KEYS})
    return e


def plan(root, overwrite: bool = False, run_id: str | None = None):
    """(takes, entries, tasks): ``entries[i]`` is the finished report entry of take i (skipped, or
    failed before it could start) or None; ``tasks`` the task dicts of the others."""
    root = Path(root)
    takes = TK.discover(root)
    TK.check_distinct_outputs(takes)
    resolver = ConfigResolver(root)
    errors, configs = [], []
    for t in takes:
        try:
            configs.append(resolver.resolve(t.session if t.kind == "session" else t.folder))
        except InputError as exc:
            if str(exc) not in errors:
                errors.append(str(exc))
            configs.append(None)
    if errors:
        raise InputError("Config.toml: " + "; ".join(errors))
    run_id = run_id or uuid.uuid4().hex[:12]
    entries, tasks = [None] * len(takes), []
    for i, (t, (cfg, sources)) in enumerate(zip(takes, configs)):
        t0 = time.perf_counter()
        if t.kind == "video" and t.problem:
            entries[i] = _entry(t, "failed", f"video take: {t.problem}", 0.0)
            continue
        record = TK.read_record(t)
        try:
            fp, inputs = TK.fingerprint(t, cfg, (record or {}).get("inputs"))
        except InputError as exc:
            entries[i] = _entry(t, "failed", str(exc), time.perf_counter() - t0)
            continue
        if not overwrite and TK.record_vouches(t, record, fp):
            entries[i] = _entry(t, "skipped", None, time.perf_counter() - t0,
                                 **{k: v for k, v in record.get("result", {}).items() if k != "wall_s"})
            continue
        tasks.append({
            "index": i, "path": t.rel, "kind": t.kind, "run_id": run_id, "fingerprint": fp,
            "folder": str(t.folder), "out": str(t.out_dir),
            "session": str(t.session) if t.session else None, "truth": str(t.truth) if t.truth else None,
            "videos": [str(v) for v in t.videos], "calibration": str(t.calibration) if t.calibration else None,
            "config": TK.relevant_config(t, cfg), "config_sources": sources, "inputs": inputs,
        })
    return takes, entries, tasks


# ====================================================================== engines and progress
def make_engine(jobs: int | None = None, scheduler: str | None = None, dask_local: int | None = None):
    """The engine of the command-line choice (at most one of the three; default a local pool
    with one worker per available core)."""
    given = [n for n, v in (("--jobs", jobs), ("--scheduler", scheduler), ("--dask-local", dask_local)) if v is not None]
    if len(given) > 1:
        raise InputError(f"{' and '.join(given)}: choose one engine")
    if scheduler is not None:
        return DaskEngine(scheduler=scheduler)
    if dask_local is not None:
        return DaskEngine(local_workers=dask_local)
    if jobs is None:
        jobs = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return LocalPool(jobs)


def _build_anny_cache() -> None:
    """Build (or load) the Anny body model in this process, filling its cache."""
    AnnyBody().load()


def anny_cache_ready() -> bool:
    """True when Anny's compact cache file exists (a worker then loads Anny in about 0.5 s)."""
    d = anny_cache_dir()
    return d.is_dir() and any(p.name.startswith("build_compact_model_data_") for p in d.rglob("*.safetensors"))


def prepare_anny(engine, tasks: list[dict], log=print) -> None:
    """If a task uses the Anny model, build its cache once before the workers need it (a first
    build costs about a minute and 1.8 GB; N workers building at once would cost N times that)."""
    if not any(sec.get("model") == "anny" for t in tasks for sec in t["config"].values()):
        return
    if isinstance(engine, DaskEngine) and engine.scheduler is not None:
        engine.run_once_per_host(_build_anny_cache)
        return
    if anny_cache_ready():
        return
    log("building the Anny body-model cache once before the workers start (about a minute)")
    proc = mp.get_context("spawn").Process(target=_build_anny_cache)
    proc.start()
    proc.join()
    if proc.exitcode != 0:
        raise InputError(f"building the Anny cache failed (exit code {proc.exitcode}); "
                         "try `python -c 'from trophies_graph.body.anny import AnnyBody; AnnyBody().load()'`")


class _Progress:
    """One bar: takes done / failed / skipped and the time left (from the mean wall time of the
    takes finished so far and the number of workers)."""

    def __init__(self, total: int, skipped: int, failed: int, to_run: int, workers: int, enabled: bool):
        self.counts = {"ok": 0, "failed": failed, "skipped": skipped}
        self.to_run, self.workers, self.walls = to_run, max(workers or 1, 1), []
        self.t0 = time.monotonic()
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=skipped + failed, file=sys.stderr, unit="take",
                            bar_format="{desc}{percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} takes [{elapsed}{postfix}]",
                            dynamic_ncols=True, desc="batch ")
            self._show()

    def _show(self):
        c = self.counts
        left = self.to_run - len(self.walls)
        if left <= 0:
            eta = "0 s"
        elif self.walls:
            s = left * (sum(self.walls) / len(self.walls)) / min(self.workers, left)
            eta = f"{s / 60:.1f} min" if s >= 90 else f"{s:.0f} s"
        else:
            eta = "?"
        self.bar.set_postfix_str(f"{c['ok']} done, {c['failed']} failed, {c['skipped']} skipped, {eta} left")

    def update(self, status: str, wall: float | None):
        self.counts[status] += 1
        self.walls.append(wall or 0.0)
        if self.bar is not None:
            self._show()
            self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.close()


# ====================================================================== run
def _totals(entries: list[dict], results: list[dict], wall: float) -> dict:
    count = {s: sum(e["status"] == s for e in entries) for s in ("ok", "failed", "skipped")}
    rss = [r["peak_rss_mb"] for r in results if r.get("peak_rss_mb")]
    return {"takes": len(entries), **count, "retries": sum(e["retries"] or 0 for e in entries),
            "wall_s": wall,
            "take_wall_s": sum(e["wall_s"] or 0.0 for e in entries if e["status"] in ("ok", "failed")),
            "peak_rss_mb": max(rss) if rss else None}


def run_batch(root, *, jobs: int | None = None, scheduler: str | None = None, dask_local: int | None = None,
              overwrite: bool = False, timeout: float | None = None, progress: bool = True,
              engine=None, log=print) -> BatchRun:
    """Run the batch over ``root`` (module docstring); ``engine`` overrides jobs / scheduler /
    dask_local (it is left open for the caller to close)."""
    t0 = time.perf_counter()
    root = Path(root)
    if timeout is not None and not (isinstance(timeout, (int, float)) and timeout > 0):
        raise InputError(f"--timeout: need a number of seconds > 0, got {timeout!r}")
    own = engine is None
    engine = engine or make_engine(jobs, scheduler, dask_local)
    try:
        takes, entries, tasks = plan(root, overwrite)
        for t, e in zip(takes, entries):
            if e is not None and e["status"] == "skipped":
                clear_markers(t.out_dir)  # left by a batch stopped after the take's record was written
        n_done = sum(e is not None and e["status"] == "skipped" for e in entries)
        n_failed = sum(e is not None and e["status"] == "failed" for e in entries)
        results: list[dict] = []
        prog = None
        if tasks:
            prepare_anny(engine, tasks, log)
            if isinstance(engine, DaskEngine):
                engine.start()
            prog = _Progress(len(takes), n_done, n_failed, len(tasks), engine.workers, progress)
            by_index = {t["index"]: t for t in tasks}

            def on_result(res: dict) -> None:
                i = res["index"]
                entries[i] = _entry(takes[i], res["status"], res.get("error"), res.get("wall_s"),
                                    res.get("retries", 0), **{k: res.get(k) for k in ENTRY_KEYS[5:]})
                results.append(res)
                clear_markers(by_index[i]["out"])
                prog.update(res["status"], res.get("wall_s"))

            try:
                engine.run(tasks, on_result, timeout=timeout)
            except BaseException as exc:  # Ctrl-C, a lost scheduler: the report keeps what finished
                why = "interrupted (Ctrl-C)" if isinstance(exc, KeyboardInterrupt) else f"the batch stopped: {exc}"
                for t in tasks:
                    if entries[t["index"]] is None:
                        entries[t["index"]] = _entry(takes[t["index"]], "failed", why)
                _write(root, entries, results, engine, time.perf_counter() - t0)
                raise
            finally:
                prog.close()
        for t in tasks:  # an engine that lost a take without a result (should not happen)
            if entries[t["index"]] is None:
                entries[t["index"]] = _entry(takes[t["index"]], "failed", "the engine returned no result")
        wall = time.perf_counter() - t0
        report, path = _write(root, entries, results, engine, wall)
        return BatchRun(report, results, path, wall)
    finally:
        if own:
            engine.close()


def _write(root: Path, entries, results, engine, wall) -> tuple[dict, Path]:
    report = {"takes": entries, "totals": _totals(entries, results, wall), "engine": engine.describe()}
    return report, write_json(root / REPORT_NAME, report)


# ====================================================================== table
def _f(v, fmt="{:.2f}") -> str:
    return "-" if v is None else fmt.format(v)


def format_table(report: dict, width: int = 60) -> str:
    """The report as a table, one row per take, totals at the end."""
    head = ("take", "status", "wall s", "retries", "people", "frames", "reproj px", "W-MPJPE mm", "error")
    rows = [head]
    for e in report["takes"]:
        m = e.get("metrics") or {}
        err = e.get("error") or ""
        if len(err) > width:
            err = err[:width - 1] + "…"
        rows.append((e["path"], e["status"], _f(e["wall_s"]), str(e["retries"] or 0), _f(e["people"], "{}"),
                     _f(e["frames"], "{}"), _f(e["reproj_median_px"]), _f(m.get("w_mpjpe_mm"), "{:.1f}"), err))
    w = [max(len(r[i]) for r in rows) for i in range(len(head))]
    right = {2, 3, 4, 5, 6, 7}
    lines = ["  ".join(c.rjust(w[i]) if i in right else c.ljust(w[i]) for i, c in enumerate(r)).rstrip()
             for r in rows]
    lines.insert(1, "  ".join("-" * x for x in w))
    t, eng = report["totals"], report["engine"]
    where = (f"pool of {eng['workers']}" if eng["name"] == "pool"
             else f"Dask, {eng['workers']} workers at {eng.get('scheduler')}")
    lines += ["", f"totals: {t['takes']} takes — {t['ok']} ok, {t['failed']} failed, {t['skipped']} skipped; "
                  f"{t['retries']} retries; {t['wall_s']:.1f} s wall ({where}), {t['take_wall_s']:.1f} s in takes"
                  + (f"; peak RSS {t['peak_rss_mb']:.0f} MB per worker" if t.get("peak_rss_mb") else ""),
              "W-MPJPE: WHAM/TRAM convention (chunks of 100 frames, Sim(3) on the first 2 frames)"]
    return "\n".join(lines)

"""Command line: ``trophies-graph COMMAND ...`` (``--help`` on any command lists its options).

Each command's work lives in its own module; this file only parses arguments and dispatches.
Benchmarks print a table and, with ``--json PATH``, write their figures as JSON.

One error boundary (:func:`main`): the library's own errors (``TrophiesGraphError``) and the
environment's (a file that cannot be read or written: ``OSError``) print
``trophies-graph COMMAND: error: ...`` and exit 2; options are checked where they are parsed
(argparse, exit 2); anything else is a bug: one line saying so with the path of a log file
holding the traceback, exit 3 (``--debug`` shows the traceback instead).
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

from trophies_graph import demo, evaluate, synth
from trophies_graph.argtypes import non_negative_int, positive_float, positive_int
from trophies_graph.body import load_model
from trophies_graph.config import ProblemConfig
from trophies_graph.detect.command import add_parser as add_detect_parser  # trophies-graph detect
from trophies_graph.errors import InputError, TrophiesGraphError
from trophies_graph.frontends import cli as frontends_cli  # trophies-graph import (logic in frontends)
from trophies_graph.io.command import add_export_options, print_result
from trophies_graph.io.command import add_parser as add_export_parser  # trophies-graph export
from trophies_graph.io.exports import check_exports, write_exports
from trophies_graph.pipeline.batch import format_table, run_batch
from trophies_graph.session import Session
from trophies_graph.solvers.batch import SolverConfig, solve
from trophies_graph.storage import write_text
from trophies_graph.viz.command import add_parser as add_view_parser  # trophies-graph view

#: bench name → module exposing ``run(quick: bool) -> dict`` and ``format_table(dict) -> str``.
BENCHMARKS = {
    "fk": "trophies_graph.bench.fk",
    "synth": "trophies_graph.bench.synth",
    "batch": "trophies_graph.bench.batch",
    "covariance": "trophies_graph.bench.covariance",
    "online": "trophies_graph.bench.online",
    "real-pose2sim": "trophies_graph.bench.real_pose2sim",
    "ablation": "trophies_graph.bench.ablation",
    "frontends-real": "trophies_graph.bench.frontends_real",
    "export": "trophies_graph.bench.export",
    "batch-many": "trophies_graph.bench.batch_many",
}


def _write_json(result: dict, path: str | None) -> None:
    if path:
        write_text(path, json.dumps(result, indent=2, sort_keys=True, default=float) + "\n")
        print(f"wrote {path}")


def _cmd_bench(args) -> None:
    names = list(BENCHMARKS) if args.name == "all" else [args.name]
    results = {}
    for name in names:
        mod = importlib.import_module(BENCHMARKS[name])
        kw = {}
        for param, flag, value in (("presets", "--preset", args.preset), ("jobs", "--jobs", args.jobs),
                                   ("rows", "--row", args.row)):
            if value and param not in inspect.signature(mod.run).parameters:
                raise InputError(f"bench {name}: {flag} is not an option of this benchmark")
            if value:
                kw[param] = value
        result = mod.run(quick=args.quick, **kw)
        print(mod.format_table(result))
        results[name] = result
    _write_json(results if args.name == "all" else results[names[0]], args.json)


def _cmd_synth(args) -> None:
    scene = synth.generate(args.preset, seed=args.seed, frames=args.frames)
    out = Path(args.out)
    scene.save(out)
    print(f"wrote {args.preset} (seed {args.seed}, {scene.session.n_frames} frames, "
          f"{scene.session.n_cameras} cameras, {scene.session.n_people} people) to {out}")
    if args.png:
        from trophies_graph.viz.plots import scene_figure  # matplotlib only when a picture is asked for

        print(f"wrote {scene_figure(scene, args.png)}")


def _cmd_eval(args) -> None:
    evaluate.main(args.estimate, args.ground_truth, json_path=args.json)


def _cmd_demo(args) -> None:
    demo.main(args.out, seed=args.seed, frames=args.frames)


def _cmd_solve(args) -> None:
    session = Session.load(args.session)
    out = Path(args.out)
    if args.formats or args.videos:  # refuse before solving what the exports would refuse after
        check_exports(args.formats, out, session.people, session.camera_names, overwrite=args.overwrite,
                      videos=args.videos)
    cfg = SolverConfig(ProblemConfig(per_frame=args.per_frame, cameras=args.cameras, sigma_px=args.sigma_px,
                                     camera_source=args.camera_source), optimizer=args.optimizer)
    model = load_model(args.model)
    res = solve(session, model=model, config=cfg)
    write_text(out / "residuals.json", json.dumps(res.residuals, indent=2, default=float))
    res.estimate.save(out / "estimate.npz")  # after the residuals: a complete estimate means the solve finished
    print(f"{res.iterations} iterations, cost {res.initial_error:.1f} → {res.final_error:.1f}, "
          f"{res.wall_s:.2f} s; median reprojection {res.residuals['median_px']:.2f} px; "
          f"wrote {out / 'estimate.npz'}")
    if args.formats:
        print_result(write_exports(res.estimate, session, args.formats, out, model=model, overwrite=args.overwrite,
                                   videos=args.videos, frame=args.frame, units=args.units))


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``trophies-graph COMMAND: error: ...`` and exit code 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (--help lists the options)\n")


def _cmd_batch(args) -> None:
    try:
        run = run_batch(args.root, jobs=args.jobs, scheduler=args.scheduler, dask_local=args.dask_local,
                        overwrite=args.overwrite, timeout=args.timeout, progress=not args.no_progress)
    except KeyboardInterrupt:
        print(f"trophies-graph batch: interrupted; finished takes are kept (see {args.root}/batch_report.json)",
              file=sys.stderr)
        raise SystemExit(130) from None
    print(format_table(run.report))
    print(f"wrote {run.path}")
    if run.report["totals"]["failed"]:
        raise SystemExit(1)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="trophies-graph", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show a traceback instead of the one-line error")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("bench", help="run a benchmark; prints a table, --json writes the figures")
    p.add_argument("name", choices=[*BENCHMARKS, "all"])
    p.add_argument("--quick", action="store_true", help="smaller problem, for a fast check")
    p.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    p.add_argument("--preset", action="append", metavar="NAME",
                   help="only this preset (repeatable; benchmarks with presets, e.g. ablation)")
    p.add_argument("--row", action="append", metavar="NAME",
                   help="only this row (repeatable; ablation: re-measure one row)")
    p.add_argument("--jobs", type=positive_int, metavar="N",
                   help="run the benchmark's cases in N processes (ablation; wall times then carry the load)")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("demo", help="generate static4, solve it (init / per_frame / full), print and plot")
    p.add_argument("--out", default="out/demo", metavar="DIR")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--frames", type=positive_int, default=300)
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("solve", help="batch smoothing of a session folder")
    p.add_argument("session", metavar="SESSION")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--model", default="builtin", help="builtin, anny, or a SMPL/SMPL-X file")
    p.add_argument("--cameras", choices=["variable", "frozen"], default="variable")
    p.add_argument("--per-frame", action="store_true", help="frames independent (baseline)")
    p.add_argument("--optimizer", choices=["lm", "dogleg"], default="lm")
    p.add_argument("--sigma-px", type=positive_float, default=2.0, help="keypoint noise (px)")
    p.add_argument("--camera-source", metavar="NAME",
                   help="pose source the cameras start from (default: the session's own; needed when it has several)")
    add_export_options(p)  # --export FORMAT... beside the estimate
    p.set_defaults(func=_cmd_solve)

    p = sub.add_parser("batch", help="solve every take under ROOT (skips what is done; local pool or Dask)",
                       description="Solve every take under ROOT: session folders (manifest.json) and, once "
                       "`trophies-graph run` exists, folders of videos + calibration. Config.toml at ROOT and in "
                       "any folder below ([solve] keys = the solve options; the nearest file wins key by key). "
                       "Done takes (same inputs and configuration) are skipped, failed ones retried; the report "
                       "goes to ROOT/batch_report.json. Exit code 1 when a take failed.")
    p.add_argument("root", metavar="ROOT")
    engine = p.add_mutually_exclusive_group()
    engine.add_argument("--jobs", type=positive_int, metavar="N", help="local process pool of N workers (default: one per core)")
    engine.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, tcp://HOST:PORT (extra 'cluster')")
    engine.add_argument("--dask-local", type=positive_int, metavar="N", help="start a Dask LocalCluster of N workers (extra 'cluster')")
    p.add_argument("--overwrite", action="store_true", help="re-run every take, done or not")
    p.add_argument("--timeout", type=positive_float, metavar="S", help="stop a take after S seconds (recorded as failed)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_batch)

    p = sub.add_parser("synth", help="generate a synthetic session with ground truth")
    p.add_argument("--preset", required=True)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--frames", type=positive_int, default=None, help="override the preset's frame count")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--png", metavar="PATH", help="also draw the scene (cameras, people, floor)")
    p.set_defaults(func=_cmd_synth)

    p = sub.add_parser("eval", help="score an estimate against ground truth")
    p.add_argument("estimate", metavar="ESTIMATE")
    p.add_argument("ground_truth", metavar="GROUND_TRUTH")
    p.add_argument("--json", metavar="PATH")
    p.set_defaults(func=_cmd_eval)

    p = sub.add_parser("import", help="front-end outputs (ViTPose, HMR2, DUSt3R, DROID, ...) into a session")
    frontends_cli.add_arguments(p)
    p.set_defaults(func=lambda a: print(frontends_cli.run_import(a)))

    add_detect_parser(sub)
    add_export_parser(sub)
    add_view_parser(sub)
    return parser


def _crash_log(command: str) -> Path:
    """Write the current exception's traceback to a log file; its path."""
    path = Path(tempfile.gettempdir()) / f"trophies-graph-{command}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"
    path.write_text(f"trophies-graph {command} ({' '.join(sys.argv[1:])})\n\n{traceback.format_exc()}")
    return path


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except TrophiesGraphError as exc:
        print(f"trophies-graph {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:  # the environment: a file or folder that cannot be read or written
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"trophies-graph {args.command}: error: {where}{exc.strerror or _one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"trophies-graph {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: one line and the traceback in a log file
        if args.debug:
            raise
        log = _crash_log(args.command)
        print(f"trophies-graph {args.command}: internal error (a bug; please report it with the log): "
              f"{type(exc).__name__}: {_one_line(exc)[:300]}; traceback in {log}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())

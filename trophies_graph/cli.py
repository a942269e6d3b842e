"""Command line: ``trophies-graph COMMAND ...`` (``--help`` on any command lists its options).

Each command's work lives in its own module; this file only parses arguments and dispatches.
Benchmarks print a table and, with ``--json PATH``, write their figures as JSON.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import sys
from pathlib import Path

from trophies_graph import demo, evaluate, synth
from trophies_graph.body import load_model
from trophies_graph.config import ProblemConfig
from trophies_graph.detect.command import add_parser as add_detect_parser  # trophies-graph detect
from trophies_graph.errors import TrophiesGraphError
from trophies_graph.frontends import cli as frontends_cli  # trophies-graph import (logic in frontends)
from trophies_graph.pipeline.online import add_parser as add_online_parser  # trophies-graph online
from trophies_graph.session import Session
from trophies_graph.solvers.batch import SolverConfig, solve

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
}


def _write_json(result: dict, path: str | None) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(result, indent=2, sort_keys=True, default=float) + "\n")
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
                raise SystemExit(f"bench {name}: {flag} is not an option of this benchmark")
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
    cfg = SolverConfig(ProblemConfig(per_frame=args.per_frame, cameras=args.cameras,
                                     sigma_px=args.sigma_px), optimizer=args.optimizer)
    res = solve(session, model=load_model(args.model), config=cfg)
    out = Path(args.out)
    res.estimate.save(out / "estimate.npz")
    (out / "residuals.json").write_text(json.dumps(res.residuals, indent=2, default=float))
    print(f"{res.iterations} iterations, cost {res.initial_error:.1f} → {res.final_error:.1f}, "
          f"{res.wall_s:.2f} s; median reprojection {res.residuals['median_px']:.2f} px; "
          f"wrote {out / 'estimate.npz'}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="trophies-graph", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("bench", help="run a benchmark; prints a table, --json writes the figures")
    p.add_argument("name", choices=[*BENCHMARKS, "all"])
    p.add_argument("--quick", action="store_true", help="smaller problem, for a fast check")
    p.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    p.add_argument("--preset", action="append", metavar="NAME",
                   help="only this preset (repeatable; benchmarks with presets, e.g. ablation)")
    p.add_argument("--row", action="append", metavar="NAME",
                   help="only this row (repeatable; ablation: re-measure one row)")
    p.add_argument("--jobs", type=int, metavar="N",
                   help="run the benchmark's cases in N processes (ablation; wall times then carry the load)")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("demo", help="generate static4, solve it (init / per_frame / full), print and plot")
    p.add_argument("--out", default="out/demo", metavar="DIR")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=300)
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("solve", help="batch smoothing of a session folder")
    p.add_argument("session", metavar="SESSION")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--model", default="builtin", help="builtin, anny, or a SMPL/SMPL-X file")
    p.add_argument("--cameras", choices=["variable", "frozen"], default="variable")
    p.add_argument("--per-frame", action="store_true", help="frames independent (baseline)")
    p.add_argument("--optimizer", choices=["lm", "dogleg"], default="lm")
    p.add_argument("--sigma-px", type=float, default=2.0, help="keypoint noise (px)")
    p.set_defaults(func=_cmd_solve)

    p = sub.add_parser("synth", help="generate a synthetic session with ground truth")
    p.add_argument("--preset", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=None, help="override the preset's frame count")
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
    add_online_parser(sub)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except TrophiesGraphError as exc:
        print(f"trophies-graph {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

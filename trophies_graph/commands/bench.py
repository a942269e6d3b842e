"""``trophies-graph bench NAME``: run a benchmark; prints a table, ``--json`` writes the figures."""

from __future__ import annotations

import argparse
import importlib
import inspect
import json

from trophies_graph.argtypes import positive_int
from trophies_graph.errors import InputError
from trophies_graph.storage import write_text

#: bench name → module exposing ``run(quick: bool, ...) -> dict`` and ``format_table(dict) -> str``
#: (imported when that benchmark runs).
BENCHMARKS = {
    "fk": "trophies_graph.bench.fk",
    "synth": "trophies_graph.bench.synth",
    "batch": "trophies_graph.bench.batch",
    "covariance": "trophies_graph.bench.covariance",
    "online": "trophies_graph.bench.online",
    "online-real": "trophies_graph.bench.online_real",
    "real-pose2sim": "trophies_graph.bench.real_pose2sim",
    "ablation": "trophies_graph.bench.ablation",
    "frontends-real": "trophies_graph.bench.frontends_real",
    "export": "trophies_graph.bench.export",
    "model-error": "trophies_graph.bench.model_error",
    "batch-many": "trophies_graph.bench.batch_many",
    "long-takes": "trophies_graph.bench.long_takes",
    "real-multiperson": "trophies_graph.bench.real_multiperson",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", choices=[*BENCHMARKS, "all"])
    p.add_argument("--quick", action="store_true", help="smaller problem, for a fast check")
    p.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    p.add_argument("--preset", action="append", metavar="NAME",
                   help="only this preset (repeatable; benchmarks with presets, e.g. ablation)")
    p.add_argument("--row", action="append", metavar="NAME",
                   help="only this row (repeatable; ablation: re-measure one row)")
    p.add_argument("--jobs", type=positive_int, metavar="N",
                   help="run the benchmark's cases in N processes (ablation; wall times then carry the load)")
    p.add_argument("--seeds", type=positive_int, metavar="N",
                   help="only the first N seeds (benchmarks with seeds, e.g. model-error)")


def run(args) -> None:
    names = list(BENCHMARKS) if args.name == "all" else [args.name]
    results = {}
    for name in names:
        mod = importlib.import_module(BENCHMARKS[name])
        kw = {}
        for param, flag, value in (("presets", "--preset", args.preset), ("jobs", "--jobs", args.jobs),
                                   ("rows", "--row", args.row), ("seeds", "--seeds", args.seeds)):
            if value and param not in inspect.signature(mod.run).parameters:
                raise InputError(f"bench {name}: {flag} is not an option of this benchmark")
            if value:
                kw[param] = value
        result = mod.run(quick=args.quick, **kw)
        print(mod.format_table(result))
        results[name] = result
    if args.json:
        write_text(args.json, json.dumps(results if args.name == "all" else results[names[0]], indent=2,
                                         sort_keys=True, default=float) + "\n")
        print(f"wrote {args.json}")

"""``trophies-graph batch ROOT``: solve every take under ROOT (the work is
:func:`trophies_graph.pipeline.batch.run_batch`)."""

from __future__ import annotations

import argparse
import sys

from trophies_graph.argtypes import positive_float, positive_int
from trophies_graph.pipeline.batch import format_table, run_batch


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Solve every take under ROOT: session folders (manifest.json) and, once `trophies-graph run` exists, "
        "folders of videos + calibration. Config.toml at ROOT and in any folder below: [solve] keys = the solve "
        "options, the nearest file winning key by key. Done takes (same inputs and configuration) are skipped, "
        "failed ones retried; the report goes to ROOT/batch_report.json. Exit code 1 when a take failed.")
    p.add_argument("root", metavar="ROOT")
    engine = p.add_mutually_exclusive_group()
    engine.add_argument("--jobs", type=positive_int, metavar="N",
                        help="local process pool of N workers (default: one per core)")
    engine.add_argument("--scheduler", metavar="ADDRESS",
                        help="a running Dask scheduler, tcp://HOST:PORT (optional extra 'cluster')")
    engine.add_argument("--dask-local", type=positive_int, metavar="N",
                        help="start a Dask LocalCluster of N workers (optional extra 'cluster')")
    p.add_argument("--overwrite", action="store_true", help="re-run every take, done or not")
    p.add_argument("--timeout", type=positive_float, metavar="S",
                   help="stop a take after S seconds (recorded as failed; the next run retries it)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> None:
    try:
        result = run_batch(args.root, jobs=args.jobs, scheduler=args.scheduler, dask_local=args.dask_local,
                           overwrite=args.overwrite, timeout=args.timeout, progress=not args.no_progress)
    except KeyboardInterrupt:
        print(f"trophies-graph batch: interrupted; finished takes are kept (see {args.root}/batch_report.json)",
              file=sys.stderr)
        raise SystemExit(130) from None
    print(format_table(result.report))
    print(f"wrote {result.path}")
    if result.report["totals"]["failed"]:
        raise SystemExit(1)

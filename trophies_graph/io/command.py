"""``trophies-graph export ESTIMATE --format FORMAT... --out DIR``, and the ``--export`` options
``solve`` shares (the work is :func:`trophies_graph.io.exports.write_exports`)."""

from __future__ import annotations

import argparse

from trophies_graph.estimate import Estimate
from trophies_graph.io.exports import FORMATS, write_exports
from trophies_graph.session import Session

__all__ = ["add_export_options", "add_arguments", "run", "print_result"]


def add_export_options(p: argparse.ArgumentParser, *, flag: str = "--export") -> None:
    """``FLAG FORMAT...`` (``--format`` for ``export``, ``--export`` for ``solve``), ``--videos``,
    ``--frame``, ``--units``, ``--overwrite``."""
    p.add_argument(flag, dest="formats", nargs="+", metavar="FORMAT", choices=list(FORMATS),
                   required=flag == "--format", help=f"one or more of: {', '.join(FORMATS)}")
    p.add_argument("--videos", nargs="+", metavar="VIDEO",
                   help="one video per session camera (video: drawn on; rerun: logged as images)")
    p.add_argument("--frame", type=int, metavar="T", help="frame of the gltf-scene export (default: the middle)")
    p.add_argument("--units", choices=["m", "mm"], default="m", help="TRC units (default m)")
    p.add_argument("--overwrite", action="store_true", help="replace export files that exist")


def print_result(result) -> None:
    for f, paths in result.files.items():
        for p in paths:
            print(f"wrote {f}: {p}")
    for n in result.notes:
        print(f"note: {n}")


def run(args) -> None:
    estimate = Estimate.load(args.estimate)
    session = None
    if args.session:
        session = Session.load(args.session)
    print_result(write_exports(estimate, session, args.formats, args.out, model=args.model, overwrite=args.overwrite,
                               videos=args.videos, frame=args.frame, units=args.units))


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``export`` command's options."""
    p.add_argument("estimate", metavar="ESTIMATE", help="estimate.npz (from solve)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the files")
    p.add_argument("--session", metavar="SESSION", help="the session it was solved from (markers, cameras, videos)")
    p.add_argument("--model", help="body model the estimate was made with (default: the one it names)")
    add_export_options(p, flag="--format")

"""Command line: ``trophies-graph COMMAND ...`` (``--help`` on any command lists its options).

Each command lives in its own module (:data:`COMMANDS`: ``HELP``, ``add_arguments(parser)``,
``run(args)``); this file parses the arguments and dispatches, loading only the module of the
command asked for (so ``--help`` and option errors answer at once). Benchmarks print a table and,
with ``--json PATH``, write their figures as JSON.

One error boundary (:func:`main`): the library's own errors (``TrophiesGraphError``) and the
environment's (a file that cannot be read or written: ``OSError``) print
``trophies-graph COMMAND: error: ...`` and exit 2; options are checked where they are parsed
(one line, exit 2); anything else is a bug: one line saying so with the path of a log file
holding the traceback, exit 3 (``--debug`` shows the traceback instead).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

from trophies_graph.errors import TrophiesGraphError

#: command → (module with ``HELP``, ``add_arguments`` and ``run``; one line of help).
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("trophies_graph.commands.demo", "generate static4, solve it (init / per_frame / full), print and plot"),
    "synth": ("trophies_graph.commands.synth", "generate a synthetic session with ground truth"),
    "import": ("trophies_graph.frontends.cli", "front-end outputs (ViTPose, HMR2, DUSt3R, DROID, ...) into a session"),
    "detect": ("trophies_graph.commands.detect", "run a 2D keypoint detector on synchronized videos, write a session"),
    "solve": ("trophies_graph.commands.solve", "batch smoothing of a session folder"),
    "online": ("trophies_graph.commands.online",
               "stream a session frame by frame through the online (iSAM2) estimator; checkpoints, --resume"),
    "run": ("trophies_graph.commands.run",
            "videos → detect → associate people → solve → export: one take from video to result"),
    "eval": ("trophies_graph.commands.evaluate", "score an estimate against ground truth"),
    "export": ("trophies_graph.io.command",
               "write an estimate as TRC, C3D, SMPL, BVH, glTF, rerun or reprojection videos"),
    "view": ("trophies_graph.viz.command", "4D viewer in the browser (viser): timeline, people, cameras, floor"),
    "batch": ("trophies_graph.commands.batch",
              "solve every take under ROOT (skips what is done; local process pool or Dask)"),
    "bench": ("trophies_graph.commands.bench", "run a benchmark; prints a table, --json writes the figures"),
}


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``trophies-graph COMMAND: error: ...`` and exit code 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (--help lists the options)\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; the options of ``command`` only (None: every command's, e.g. for docs)."""
    parser = _Parser(prog="trophies-graph", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show a traceback instead of the one-line error")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if command is None or name == command:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(func=mod.run)
    return parser


def _command_of(argv) -> str | None:
    return next((a for a in argv if not a.startswith("-")), None)


def _crash_log(command: str) -> Path:
    """Write the current exception's traceback to a log file; its path."""
    path = Path(tempfile.gettempdir()) / f"trophies-graph-{command}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"
    path.write_text(f"trophies-graph {command} ({' '.join(sys.argv[1:])})\n\n{traceback.format_exc()}")
    return path


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = _command_of(argv)
    try:
        args = build_parser(command if command in COMMANDS else "").parse_args(argv)
    except SystemExit as exc:  # an option error (one line printed) or --help
        return exc.code if isinstance(exc.code, int) else 2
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

"""``trophies-graph online SESSION --out DIR``: a session streamed frame by frame through the
online (iSAM2) estimator, as a live source would feed it (:func:`trophies_graph.pipeline.online.run_online`)."""

from __future__ import annotations

import argparse
import logging

from trophies_graph.argtypes import positive_float, positive_int
from trophies_graph.body import load_model
from trophies_graph.config import ProblemConfig
from trophies_graph.pipeline.online import run_online
from trophies_graph.session import Session
from trophies_graph.solvers.online import OnlineConfig

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", metavar="SESSION")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--checkpoint-every", type=positive_int, default=100, metavar="N", help="frames between checkpoints")
    p.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.npz")
    p.add_argument("--model", default="builtin", help="builtin, anny, or a SMPL/SMPL-X file")
    p.add_argument("--camera-source", default=None, metavar="NAME",
                   help="pose source of the cameras (default: the session's own)")
    p.add_argument("--cameras", choices=["variable", "frozen"], default="variable",
                   help="static rigs: cameras re-estimated online or the warm-up's (moving cameras: always variable)")
    p.add_argument("--sigma-px", type=positive_float, default=2.0, help="keypoint noise (px)")
    p.add_argument("--warmup", type=positive_int, default=30, metavar="N", help="frames of the batch warm-up")
    p.add_argument("--batch", action="store_true", help="refine the whole-take estimate by LM at the end")


def run(args) -> None:
    logging.basicConfig(format="%(levelname)s: %(message)s", level=logging.WARNING)
    session = Session.load(args.session)
    problem = ProblemConfig(camera_source=args.camera_source, sigma_px=args.sigma_px)
    moving = not all(c.static for c in session.cameras)
    config = OnlineConfig(problem=problem, cameras="variable" if moving else args.cameras, warmup=args.warmup)
    run_online(session, args.out, load_model(args.model), config, args.checkpoint_every, args.resume, args.batch)

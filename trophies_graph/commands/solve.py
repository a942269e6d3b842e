"""``trophies-graph solve SESSION --out DIR``: batch smoothing of a session folder."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from trophies_graph.argtypes import positive_float
from trophies_graph.body import load_model
from trophies_graph.config import SWITCHES, ProblemConfig
from trophies_graph.io.command import add_export_options, print_result
from trophies_graph.io.exports import check_exports, write_exports
from trophies_graph.session import Session
from trophies_graph.solvers.batch import OPTIMIZERS, SolverConfig, solve
from trophies_graph.storage import write_text


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", metavar="SESSION")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--model", default="builtin", help="builtin, anny, or a SMPL/SMPL-X file")
    p.add_argument("--cameras", choices=["variable", "frozen"], default="variable")
    p.add_argument("--per-frame", action="store_true", help="frames independent (baseline)")
    p.add_argument("--optimizer", choices=list(OPTIMIZERS), default=OPTIMIZERS[0],
                   help="dogleg: trust region, one elimination per iteration; lm: Levenberg-Marquardt (Nielsen); "
                        "lm_x10: the classic λ schedule; gtsam_dogleg: gtsam's DoglegOptimizer")
    p.add_argument("--sigma-px", type=positive_float, default=2.0, help="keypoint noise (px)")
    p.add_argument("--keypoint-offsets", choices=list(SWITCHES), default="auto",
                   help="one constant offset per keypoint and person (auto: where the initial fit asks for them)")
    p.add_argument("--displacements", choices=list(SWITCHES), default="auto",
                   help="per-frame keypoint displacements from the body (auto: with the offsets)")
    p.add_argument("--camera-source", metavar="NAME",
                   help="pose source the cameras start from (default: the session's own; needed when it has several)")
    add_export_options(p)  # --export FORMAT... beside the estimate


def run(args) -> None:
    session = Session.load(args.session)
    out = Path(args.out)
    if args.formats or args.videos:  # refuse before solving what the exports would refuse after
        check_exports(args.formats, out, session.people, session.camera_names, overwrite=args.overwrite,
                      videos=args.videos)
    cfg = SolverConfig(ProblemConfig(per_frame=args.per_frame, cameras=args.cameras, sigma_px=args.sigma_px,
                                     camera_source=args.camera_source, keypoint_offsets=SWITCHES[args.keypoint_offsets],
                                     displacements=SWITCHES[args.displacements]), optimizer=args.optimizer)
    model = load_model(args.model)
    res = solve(session, model=model, config=cfg)
    write_text(out / "residuals.json", json.dumps(res.residuals, indent=2, default=float))
    res.estimate.save(out / "estimate.npz")  # after the residuals: a complete estimate means the solve finished
    print(f"{res.iterations} iterations, cost {res.initial_error:.1f} → {res.final_error:.1f}, "
          f"{res.wall_s:.2f} s; median reprojection {res.residuals['median_px']:.2f} px; "
          f"wrote {out / 'estimate.npz'}")
    for pid, why in res.estimate.info.get("refused_people", {}).items():
        print(f"not reconstructed: {pid}: {why}")
    if args.formats:
        print_result(write_exports(res.estimate, session, args.formats, out, model=model, overwrite=args.overwrite,
                                   videos=args.videos, frame=args.frame, units=args.units))

"""``trophies-graph demo``: generate ``static4``, solve it three ways, print and plot the result.

Rows: ``init`` (rig calibration + robust triangulation + skeleton fit), ``per_frame`` (HSfM-style
baseline: frames independent) and ``full`` (batch smoothing: all frames, temporal terms, one shape,
cameras refined). Writes ``estimate.npz`` (the full estimate), ``truth.npz``, ``metrics.json`` and
``demo.png`` into the output folder.
"""

from __future__ import annotations

import time
from pathlib import Path

from trophies_graph import synth
from trophies_graph.argtypes import non_negative_int, positive_int
from trophies_graph.config import ProblemConfig
from trophies_graph.evaluate import evaluate
from trophies_graph.init import initial_estimate
from trophies_graph.solvers.batch import SolverConfig, solve
from trophies_graph.storage import write_json
from trophies_graph.viz.plots import trajectories_and_errors

ROWS = ("w_mpjpe_mm", "w_mpjpe_se3_mm", "wa_mpjpe_mm", "pa_mpjpe_mm", "accel_mm", "te_m", "rot_err_deg", "rra_5")


def main(out="out/demo", seed: int = 0, frames: int = 300) -> dict:
    out = Path(out)
    t0 = time.perf_counter()
    scene = synth.generate("static4", seed=seed, frames=frames)
    print(f"static4 seed {seed}: {scene.session.n_cameras} cameras, {frames} frames, "
          f"{scene.session.n_people} person, σ = 2 px, 10 % outliers, 5 % missed")
    estimates = {"init": initial_estimate(scene.session)}
    print("solving per_frame (every frame on its own) ...")
    estimates["per_frame"] = solve(scene.session, config=SolverConfig(ProblemConfig(per_frame=True))).estimate
    print("solving full (batch smoothing) ...")
    full = solve(scene.session, config=SolverConfig(ProblemConfig()))
    estimates["full"] = full.estimate
    metrics = {name: evaluate(est, scene.truth) for name, est in estimates.items()}
    print()
    print("W-MPJPE: WHAM convention (100-frame chunks, Sim(3) on the first two frames); "
          "_se3: HSfM convention (SE(3) from the cameras, no scale)")
    print(f"{'':<10}" + "".join(f"{k:>15}" for k in ROWS))
    for name, m in metrics.items():
        print(f"{name:<10}" + "".join(f"{m[k]:>15.4g}" for k in ROWS))
    print(f"\nfull: {full.iterations} LM iterations, {full.wall_s:.2f} s; kept detections' median "
          f"reprojection error {full.residuals['median_px']:.2f} px, "
          f"{100 * full.residuals['rejected_fraction']:.1f} % rejected by the robust loss")
    full.estimate.save(out / "estimate.npz")
    scene.truth.save(out / "truth.npz")
    write_json(out / "metrics.json", {k: {kk: vv for kk, vv in v.items() if kk != "people"} for k, v in metrics.items()})
    png = trajectories_and_errors(estimates, scene.truth, out / "demo.png", f"static4 seed {seed}")
    print(f"wrote {out / 'estimate.npz'}, {out / 'metrics.json'}, {png}  ({time.perf_counter() - t0:.1f} s)")
    return metrics


def add_arguments(p) -> None:
    p.add_argument("--out", default="out/demo", metavar="DIR")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--frames", type=positive_int, default=300)


def run(args) -> None:
    main(args.out, seed=args.seed, frames=args.frames)

"""Regenerate the documentation pictures (run from the repository root):

    .venv/bin/python scripts/make_docs_figures.py            # both
    .venv/bin/python scripts/make_docs_figures.py real       # docs/real_pose2sim.png only
    .venv/bin/python scripts/make_docs_figures.py before-after   # docs/before_after_{static4,ego4}.png only
    .venv/bin/python scripts/make_docs_figures.py online-real    # docs/online_real_pose2sim.png only

- ``docs/real_pose2sim.png``: the vendored Pose2Sim balancing trial solved by
  :func:`trophies_graph.bench.real_pose2sim.solve_ours` (calibration given, cameras frozen), in
  ``Calib_scene.toml``'s world (z up, floor z = 0), and cam01's first video frame with the
  associated detections and our reprojection.
- ``docs/before_after_static4.png``, ``docs/before_after_ego4.png``: ``static4`` / ``ego4``
  (seed 0, 100 frames) from the DUSt3R-like up-to-scale cameras (ego4: with SLAM-like
  trajectories): the initial estimate (the front-end cameras through the closed-form Sim(3)s)
  and the batch solve, each SE(3)-aligned to the truth by its cameras.
- ``docs/online_real_pose2sim.png``: the online estimator on the balancing trial
  (:mod:`trophies_graph.bench.online_real`): the per-frame median reprojection as returned, cameras
  variable and frozen, beside the batch solve with the cameras refined; the trial looped forward
  and back to 1000 frames (median per 100 frames).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def real_pose2sim(path=DOCS / "real_pose2sim.png", camera: int = 0, frame: int = 0) -> Path:
    """The balancing trial: cameras, floor, body every 20 frames; ``camera``'s video ``frame``."""
    import cv2

    from trophies_graph.bench import real_pose2sim as rp
    from trophies_graph.camera import project
    from trophies_graph.io.video import image_map, open_videos
    from trophies_graph.viz.plots import ImageOverlay, reconstruction_figure

    trial = rp.load_trial()
    s, cal = trial.session, trial.calibration
    ours = rp.solve_ours(s, cal)
    joints = ours.estimate.people[0].joints
    intr = [c.intrinsics for c in s.cameras]
    median, _ = rp.reprojection(ours.points, trial.uv, intr, cal.w_T_c, rp.observation_mask(trial.uv))

    name = s.camera_names[camera]
    videos = open_videos([rp.VIDEOS / f"{name}.mp4"], frames=[frame])
    info = videos.infos[0]
    _, (bgr,) = next(videos.read([frame]))
    A = image_map(info, cal, name, "letterbox", videos.first_frames[0])  # video px → calibrated px
    M, b = A[:, :2], A[:, 2]

    def to_video(uv):
        return (np.asarray(uv, float) - b) @ np.linalg.inv(M).T

    def projected(points):
        pr = project(intr[camera], cal.w_T_c[camera], np.nan_to_num(points))
        return np.where((pr.valid & np.isfinite(points).all(1))[:, None], pr.uv, np.nan)

    overlay = ImageOverlay(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), to_video(trial.uv[camera, frame]),
                           to_video(projected(ours.points[frame])), to_video(projected(joints[frame])),
                           camera=f"{name} (video {info.width}×{info.height}, letterbox map)", frame=frame)
    T, n_obs = s.n_frames, int(rp.observation_mask(trial.uv).sum())
    return reconstruction_figure(
        path, cal.w_T_c, intr, joints, names=list(s.camera_names), frames=list(range(0, T, 20)),
        floor=(0.0, 0.0, 1.0, 0.0), overlay=overlay,
        title=f"Pose2Sim balancing trial, {T} frames × {s.n_cameras} cameras, Calib_scene.toml (cameras given): "
              f"our batch solve, median reprojection {median:.1f} px over all {n_obs} observations")


def before_after(preset: str = "static4", seed: int = 0, frames: int = 100, path=None) -> Path:
    """``preset`` from DUSt3R-like cameras (and SLAM-like trajectories for ego4's worn cameras):
    the initial estimate (the front-end cameras through the closed-form Sim(3)s) vs the batch solve."""
    from trophies_graph import synth
    from trophies_graph.config import ProblemConfig
    from trophies_graph.init import initial_estimate
    from trophies_graph.solvers.batch import SolverConfig, solve
    from trophies_graph.viz.plots import before_after_figure

    path = DOCS / f"before_after_{preset}.png" if path is None else path
    s = synth.generate(preset, seed=seed, frames=frames)
    init = initial_estimate(s.session, config=ProblemConfig(camera_source="dust3r"))
    res = solve(s.session, config=SolverConfig(ProblemConfig(camera_source="dust3r"), progress=False))
    cams = "DUSt3R-like up-to-scale poses" + (" + SLAM-like trajectories (head-mounted)" if preset == "ego4" else "")
    return before_after_figure(
        init, res.estimate, s.truth, path, frames=list(range(0, frames, 25)),
        intrinsics=[c.intrinsics for c in s.session.cameras],
        title=f"{preset} seed {seed}, {frames} frames, cameras from {cams}:\ninitial (front-end cameras, "
              "closed-form alignment) vs optimised; SE(3)-aligned to the truth (grey) by the cameras")


def before_after_both() -> list[Path]:
    return [before_after("static4"), before_after("ego4")]


def online_real(path=DOCS / "online_real_pose2sim.png", figures: dict | None = None) -> Path:
    """Per-frame reprojection of the online estimate on the balancing trial (``figures``: the
    ``real_*`` keys of ``bench online``; None computes them)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from trophies_graph.bench import online_real

    r = online_real.run() if figures is None else figures
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4), gridspec_kw={"width_ratios": [2, 1]})
    for key, label, style in (("real_curve_px", "online, cameras variable", "-"),
                              ("real_curve_px_frozen", "online, cameras frozen after the warm-up", "--"),
                              ("real_curve_px_batch", "batch, cameras refined", ":")):
        a.plot(r[key], style, label=f"{label} (median of the frames {np.median(r[key]):.2f} px)")
    a.axvspan(0, 29.5, color="0.9", label="warm-up window (batch)")
    a.set_xlabel("frame")
    a.set_ylabel("median reprojection (px)")
    a.set_title(f"as returned right after each frame; drift (last 20 ÷ first 20) {r['real_drift']:.2f}, "
                f"batch {r['real_drift_batch']:.2f}", fontsize=9)
    a.legend(fontsize=8)
    per = r["real_loop_reproj_px_per_100"]
    b.bar(np.arange(len(per)) * 100 + 50, per, width=80)
    b.set_xlabel("frame of the looped trial")
    b.set_ylabel("median reprojection (px)")
    b.set_title(f"looped forward and back, {r['real_loop_frames']} frames: drift {r['real_loop_drift']:.2f},\n"
                f"cameras within {r['real_loop_camera_max_sigma']:.1f} σ of the calibration", fontsize=9)
    fig.suptitle("Online (iSAM2) on the Pose2Sim balancing trial, 4 calibrated cameras, BODY_25B detections")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


FIGURES = {"real": real_pose2sim, "before-after": before_after_both, "online-real": online_real}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("which", nargs="*", metavar="FIGURE", help=f"any of {', '.join(FIGURES)} (default all)")
    args = ap.parse_args(argv)
    unknown = [w for w in args.which if w not in FIGURES]
    if unknown:
        ap.error(f"unknown figure(s) {unknown}; choose from {', '.join(FIGURES)}")
    for name in args.which or FIGURES:
        print(f"wrote {FIGURES[name]()}")


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()

"""``trophies-graph run VIDEO... --calibration FILE --out DIR``: one take end to end on the command line."""

from __future__ import annotations

import argparse

from trophies_graph.argtypes import frame_slice, positive_float, positive_int
from trophies_graph.detect.frontend import DETECTORS
from trophies_graph.io.exports import FORMATS
from trophies_graph.io.video import FITS
from trophies_graph.pipeline.run import CALIBRATION_SIGMA, RunOptions, run_take

__all__ = ["add_arguments", "run"]


def run(args) -> None:
    detector, dopts = args.detector, {}
    if args.onnx_model:
        detector, dopts = "onnx", {"model": args.onnx_model, "layout": args.onnx_layout}
    opts = RunOptions(detector=detector, detector_options=dopts, fit=args.fit, frames=args.frames, camera_names=args.names,
                      max_people=args.max_people, cameras_from_people=args.cameras_from_people,
                      camera_sigma=None if args.freeze_cameras else CALIBRATION_SIGMA, model=args.model,
                      sigma_px=args.sigma_px, progress=not args.no_progress, figure=not args.no_figure,
                      export=tuple(args.formats or ()), units=args.units)
    rep = run_take(args.videos, args.calibration, args.out, opts)
    for pid, p in rep["per_person"].items():
        cams = ", ".join(f"{n} {v:.1f}" if v is not None else f"{n} -" for n, v in p["per_camera_px"].items())
        print(f"{pid}: coverage {p['coverage']:.2f}, median reprojection {p['reproj_median_px']:.1f} px ({cams})")
    print(f"assigned {rep['assigned_fraction']:.3f}, bystanders {rep['bystander_fraction']:.3f} "
          f"({len(rep['bystanders'])} bystander tracks); {rep['wall_s']['total']:.1f} s")
    for w in rep["warnings"]:
        print(f"warning: {w}")
    if "selfcal" in rep:
        s = rep["selfcal"]
        print(f"cameras from people vs the calibration (Sim(3)): max {s['max_rotation_err_deg']:.2f}°, "
              f"{s['max_centre_err_cm']:.1f} cm")
    for f, paths in rep["outputs"].get("exports", {}).items():
        for p in paths:
            print(f"wrote {f}: {p}")
    print(f"wrote {rep['outputs']['report']}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``run`` command's options."""
    p.add_argument("videos", nargs="+", metavar="VIDEO", help="one video per camera, synchronized by frame")
    p.add_argument("--calibration", required=True, metavar="FILE", help="Pose2Sim / anipose TOML or Qualisys .qca.txt")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="writes DIR/detections.npz, DIR/session/, DIR/estimate.npz, DIR/report.json, DIR/report.png")
    p.add_argument("--cameras-from-people", action="store_true",
                   help="keep only the calibration's intrinsics; camera poses, floor and scale from the people")
    p.add_argument("--freeze-cameras", action="store_true",
                   help="keep the cameras at the calibration (default: solved under a 1.1°, 5 cm prior centred on it)")
    p.add_argument("--fit", choices=list(FITS), default="exact",
                   help="video vs calibrated image size: exact, or letterbox (scaled to fit, black bars)")
    p.add_argument("--max-people", type=positive_int, metavar="N", help="reconstruct at most N participants")
    p.add_argument("--frames", type=frame_slice, metavar="START:STOP[:STEP]", help="video frames to read (default all)")
    p.add_argument("--detector", choices=list(DETECTORS), default="mediapipe-multi")
    p.add_argument("--onnx-model", metavar="FILE",
                   help="a top-down keypoint model (RTMPose / ViTPose ONNX) on MediaPipe's person boxes (extra 'onnx')")
    p.add_argument("--onnx-layout", default="coco17", help="keypoint layout of --onnx-model (coco17, halpe26, ...)")
    p.add_argument("--names", nargs="+", metavar="NAME", help="camera names (default the video file names)")
    p.add_argument("--model", default="builtin", help="body model: builtin, anny, or a SMPL/SMPL-X file")
    p.add_argument("--sigma-px", type=positive_float, default=5.0, help="keypoint noise of the detector (px)")
    p.add_argument("--export", dest="formats", nargs="+", metavar="FORMAT", choices=list(FORMATS),
                   help=f"exports beside the estimate, one or more of: {', '.join(FORMATS)}")
    p.add_argument("--units", choices=["m", "mm"], default="m", help="TRC units (default m)")
    p.add_argument("--no-figure", action="store_true", help="no report.png")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")

"""``trophies-graph detect VIDEO... --out SESSION``: the video front-end on the command line."""

from __future__ import annotations

import argparse

import numpy as np

from trophies_graph.argtypes import frame_slice, non_negative_float, positive_int
from trophies_graph.detect.frontend import DETECTORS, REPROJ_MIN_CONFIDENCE, run_detectors, session_from_detections
from trophies_graph.errors import InputError
from trophies_graph.init.association import associate
from trophies_graph.init.participants import people_session
from trophies_graph.io.video import FITS

__all__ = ["add_arguments", "run"]

MULTI_PERSON = ("mediapipe-multi", "onnx")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``detect`` command's options."""
    p.add_argument("videos", nargs="+", metavar="VIDEO", help="one video per camera, synchronized by frame")
    p.add_argument("--out", required=True, metavar="SESSION", help="session folder to write")
    p.add_argument("--calibration", metavar="TOML", help="Pose2Sim / anipose TOML or Qualisys .qca.txt")
    p.add_argument("--detector", choices=list(DETECTORS), default="mediapipe",
                   help="mediapipe (one person), mediapipe-multi (every person), onnx (see trophies-graph run)")
    p.add_argument("--person", choices=["best", "associate", "people"],
                   help="which detections the session keeps: best (one per camera and frame), associate (one person "
                        "across views), people (every participant; default for multi-person detectors with a "
                        "calibration)")
    p.add_argument("--fit", choices=list(FITS), default="exact",
                   help="video vs calibrated image size: exact, or letterbox (scaled to fit, black bars)")
    p.add_argument("--frames", type=frame_slice, metavar="START:STOP[:STEP]", help="video frames to read (default all)")
    p.add_argument("--names", nargs="+", metavar="NAME", help="camera names (default the video file names)")
    p.add_argument("--mask-stride", type=positive_int, default=8, help="pixels per person-mask cell (default 8)")
    p.add_argument("--min-confidence", type=non_negative_float, default=0.0,
                   help="drop keypoints at or below this confidence")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> None:
    person = args.person or ("people" if args.detector in MULTI_PERSON and args.calibration else "best")
    if person != "best" and not args.calibration:
        raise InputError(f"--person {person}: people are matched across views by the cameras' geometry, "
                         "which needs --calibration")
    raw = run_detectors(args.videos, args.detector, args.calibration, camera_names=args.names, frames=args.frames,
                        fit=args.fit, mask_stride=args.mask_stride, progress=not args.no_progress)
    people = None
    if person == "people":
        s, people = people_session(raw, min_confidence=args.min_confidence)
    elif person == "associate":
        one = associate(raw.detections, [c.intrinsics for c in raw.cameras], np.stack([c.w_T_c for c in raw.cameras]),
                        n_people=1, min_confidence=args.min_confidence)
        s = session_from_detections(raw, one, min_confidence=args.min_confidence)
    else:
        s = session_from_detections(raw, "best", min_confidence=args.min_confidence)
    out = s.save(args.out)
    if people is not None:
        print(f"{len(s.people)} participants ({', '.join(s.people)}); {len(people.bystanders)} bystander tracks")
        for w in people.warnings:
            print(f"warning: {w}")
    seen = float((s.conf >= REPROJ_MIN_CONFIDENCE).mean())
    print(f"wrote {out}: {s.n_cameras} cameras × {s.n_frames} frames, layout {s.layout}, "
          f"{100 * seen:.0f} % of keypoints with confidence ≥ {REPROJ_MIN_CONFIDENCE}, "
          f"masks for {len(s.masks)} cameras; {raw.ms_per_frame:.1f} ms per frame per camera "
          f"(median {np.median(raw.detect_ms):.1f})")

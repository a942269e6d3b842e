"""``trophies-graph detect VIDEO... --out SESSION``: the video front-end on the command line."""

from __future__ import annotations

import argparse

import numpy as np

from trophies_graph.errors import InputError

__all__ = ["add_parser", "parse_frames"]


def parse_frames(text: str | None) -> slice | None:
    """``START:STOP[:STEP]`` (Python slice syntax, parts optional) → slice; None → None."""
    if text is None:
        return None
    parts = text.split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        vals = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        raise InputError(f"--frames: expected START:STOP[:STEP] (video frame indices), got {text!r}") from None
    return slice(*vals)


def _cmd(args) -> None:
    from trophies_graph.detect.frontend import detect_videos
    from trophies_graph.detect.pipeline import REPROJ_MIN_CONFIDENCE

    multi = args.detector in ("mediapipe-multi", "onnx")
    person = args.person or ("people" if multi and args.calibration else "best")
    res = detect_videos(args.videos, args.detector, args.calibration, camera_names=args.names,
                        frames=parse_frames(args.frames), fit=args.fit, mask_stride=args.mask_stride,
                        min_confidence=args.min_confidence, progress=not args.no_progress, person=person)
    s = res.session
    out = s.save(args.out)
    if res.people is not None:
        print(f"{len(s.people)} participants ({', '.join(s.people)}); {len(res.people.bystanders)} bystander tracks")
        for w in res.people.warnings:
            print(f"warning: {w}")
    seen = float((s.conf >= REPROJ_MIN_CONFIDENCE).mean())
    print(f"wrote {out}: {s.n_cameras} cameras × {s.n_frames} frames, layout {s.layout}, "
          f"{100 * seen:.0f} % of keypoints with confidence ≥ {REPROJ_MIN_CONFIDENCE}, "
          f"masks for {len(s.masks)} cameras; {res.ms_per_frame:.1f} ms per frame per camera "
          f"(median {np.median(res.detect_ms):.1f})")


def add_parser(sub) -> argparse.ArgumentParser:
    """Add the ``detect`` subcommand to ``sub`` (an argparse subparsers object)."""
    from trophies_graph.detect.frontend import DETECTORS
    from trophies_graph.detect.video import FITS

    p = sub.add_parser("detect", help="run a 2D keypoint detector on synchronized videos, write a session")
    p.add_argument("videos", nargs="+", metavar="VIDEO", help="one video per camera, synchronized by frame")
    p.add_argument("--out", required=True, metavar="SESSION", help="session folder to write")
    p.add_argument("--calibration", metavar="TOML", help="Pose2Sim / anipose TOML or Qualisys .qca.txt")
    p.add_argument("--detector", choices=list(DETECTORS), default="mediapipe",
                   help="mediapipe (one person), mediapipe-multi (every person), onnx (see trophies-graph run)")
    p.add_argument("--person", choices=["best", "associate", "people"],
                   help="which detections the session keeps: best (one per camera and frame), associate (one person "
                        "across views), people (every participant; default for multi-person detectors with a calibration)")
    p.add_argument("--fit", choices=list(FITS), default="exact",
                   help="video vs calibrated image size: exact, or letterbox (scaled to fit, black bars)")
    p.add_argument("--frames", metavar="START:STOP[:STEP]", help="video frames to read (default all)")
    p.add_argument("--names", nargs="+", metavar="NAME", help="camera names (default the video file names)")
    p.add_argument("--mask-stride", type=int, default=8, help="pixels per person-mask cell (default 8)")
    p.add_argument("--min-confidence", type=float, default=0.0, help="drop keypoints at or below this confidence")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd)
    return p

"""``trophies-graph online SESSION --out DIR``: a session streamed frame by frame as a live source would.

The frames go one by one through :class:`~trophies_graph.solvers.online.OnlineEstimator` (static
rigs or moving cameras, whatever the session holds); one line per second of video reports the
frames done, the update latency (median / p95 of that second, ms) and the people tracked. Written
to ``DIR``, each file atomically:

- ``checkpoint.npz`` every ``checkpoint_every`` frames and at the end (the estimator's
  checkpoint: ``--resume`` continues from it after a kill and ends with the estimate of an
  uninterrupted run);
- ``online.npz``: the estimates as returned right after each frame (``online_estimate``);
- ``estimate.npz``: the whole take (``finalize``; ``--batch`` refines it by LM);
- ``summary.json``: frames, latency, people, the self-check and its warnings.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from trophies_graph.body import load_model
from trophies_graph.config import ProblemConfig
from trophies_graph.errors import InputError
from trophies_graph.init.world import session_fps
from trophies_graph.session import Session
from trophies_graph.solvers.online import OnlineConfig, OnlineEstimator
from trophies_graph.solvers.online.moving import frame_inputs

__all__ = ["add_parser", "run_online"]

CHECKPOINT = "checkpoint.npz"


def run_online(session, out, model=None, config: OnlineConfig | None = None, checkpoint_every: int = 100,
               resume: bool = False, batch: bool = False, echo=print) -> dict:
    """Stream ``session`` into ``out`` (module docstring); returns the summary. ``resume``:
    continue from ``out/checkpoint.npz`` (an :class:`InputError` if there is none)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ck = out / CHECKPOINT
    if checkpoint_every < 1:
        raise InputError(f"--checkpoint-every: a number of frames ≥ 1, got {checkpoint_every}")
    if resume:
        if not ck.exists():
            raise InputError(f"{ck}: no checkpoint to resume from (run without --resume first)")
        est = OnlineEstimator.resume(ck, session.cameras, model, depth=session.depth)
        start = est.last + 1
        echo(f"resumed from {ck} at frame {start}")
    else:
        est = OnlineEstimator.from_session(session, model, config)
        start = 0
    fps = session_fps(session)
    per_line = max(1, int(round(fps)))
    ms, run_ms, t_last = [], [], time.perf_counter()
    for t in range(start, session.n_frames):
        slam, grav = frame_inputs(session.cameras, t) if est.rig is not None else (None, None)
        warm = est.warmed_up
        r = est.add_frame(t, session.uv[:, t], session.conf[:, t], slam, grav)
        if r is not None and not warm:   # this frame's update ran the warm-up's batch solve
            echo(f"{(t + 1) / fps:6.1f} s  frame {t + 1:5d}  warm-up solved in {r.update_ms / 1e3:.2f} s "
                 f"({int(r.present.sum())} people)")
        elif r is not None:
            ms.append(r.update_ms)
            run_ms.append(r.update_ms)
        if (t + 1) % checkpoint_every == 0:
            est.save_checkpoint(ck)
        if ((t + 1) % per_line == 0 or t == session.n_frames - 1) and (ms or not est.warmed_up):
            echo(_line(est, t, fps, ms, r, time.perf_counter() - t_last))
            ms, t_last = [], time.perf_counter()
    est.save_checkpoint(ck)
    if not est.warmed_up:
        raise InputError(f"the session has {session.n_frames} frames; the online warm-up needs "
                         f"{est.cfg.warmup} with somebody seen by two cameras")
    times = session.times
    est.online_estimate(times).save(out / "online.npz")
    est.finalize(batch=batch, times=times).save(out / "estimate.npz")
    summary = _summary(est, run_ms, start)
    _write_json(out / "summary.json", summary)
    for w in est.warnings:
        echo(f"warning: self-check at frame {w['frame']}: recent reprojection {w['recent_px']:.1f} px is "
             f"{w['ratio']:.1f}× the warm-up's {w['warmup_px']:.1f} px")
    echo(f"wrote {out / 'online.npz'}, {out / 'estimate.npz'}, {ck}, {out / 'summary.json'}")
    return summary


def _line(est, t: int, fps: float, ms: list, r, wall: float) -> str:
    if not ms:
        return f"{(t + 1) / fps:6.1f} s  frame {t + 1:5d}  warm-up (frames buffered)"
    people = int(r.present.sum()) if r is not None else 0
    return (f"{(t + 1) / fps:6.1f} s  frame {t + 1:5d}  latency median {np.median(ms):6.2f} / p95 "
            f"{np.percentile(ms, 95):6.2f} ms  people tracked {people}  ({wall:.2f} s wall)")


def _summary(est, ms: list, start: int) -> dict:
    """``update_ms_*``: the frames this run streamed after the warm-up (from ``start`` on)."""
    hist = est.history()
    return {"frames": est.frame_count(), "first": est.first, "last": est.last, "this_run_from": start,
            "update_ms_median": float(np.median(ms)) if ms else None,
            "update_ms_p95": float(np.percentile(ms, 95)) if ms else None,
            "people_tracked_last": int(hist["present"][-1].sum()) if len(hist["present"]) else 0,
            "counters": dict(est.counter), "self_check": est.self_check(), "warnings": est.warnings}


def _write_json(path: Path, data: dict) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=2, default=float)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _cmd(args) -> None:
    logging.basicConfig(format="%(levelname)s: %(message)s", level=logging.WARNING)
    session = Session.load(args.session)
    problem = ProblemConfig(camera_source=args.camera_source, sigma_px=args.sigma_px)
    moving = not all(c.static for c in session.cameras)
    config = OnlineConfig(problem=problem, cameras="variable" if moving else args.cameras, warmup=args.warmup)
    run_online(session, args.out, load_model(args.model), config, args.checkpoint_every, args.resume, args.batch)


def add_parser(sub) -> argparse.ArgumentParser:
    """Add the ``online`` subcommand to ``sub`` (an argparse subparsers object)."""
    p = sub.add_parser("online", help="stream a session frame by frame through the online (iSAM2) estimator")
    p.add_argument("session", metavar="SESSION")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--checkpoint-every", type=int, default=100, metavar="N", help="frames between checkpoints")
    p.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.npz")
    p.add_argument("--model", default="builtin", help="builtin, anny, or a SMPL/SMPL-X file")
    p.add_argument("--camera-source", default=None, help="pose source of the cameras (default: the session's own)")
    p.add_argument("--cameras", choices=["variable", "frozen"], default="variable",
                   help="static rigs: cameras re-estimated online or the warm-up's (moving cameras: always variable)")
    p.add_argument("--sigma-px", type=float, default=2.0, help="keypoint noise (px)")
    p.add_argument("--warmup", type=int, default=30, help="frames of the batch warm-up")
    p.add_argument("--batch", action="store_true", help="refine the whole-take estimate by LM at the end")
    p.set_defaults(func=_cmd)
    return p

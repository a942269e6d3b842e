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

import time
from pathlib import Path

import numpy as np

from trophies_graph.errors import InputError
from trophies_graph.init.world import session_fps
from trophies_graph.solvers.online import OnlineConfig, OnlineEstimator
from trophies_graph.solvers.online.cues import frame_cues
from trophies_graph.solvers.online.log import good_people
from trophies_graph.solvers.online.moving import frame_inputs
from trophies_graph.storage import write_json

CHECKPOINT = "checkpoint.npz"


def run_online(session, out, model=None, config: OnlineConfig | None = None, checkpoint_every: int = 100,
               resume: bool = False, batch: bool = False, echo=print) -> dict:
    """Stream ``session`` into ``out`` (module docstring); returns the summary. ``resume``:
    continue from ``out/checkpoint.npz`` (an :class:`InputError` if there is none)."""
    out = Path(out)
    ck = out / CHECKPOINT
    if checkpoint_every < 1:
        raise InputError(f"--checkpoint-every: a number of frames ≥ 1, got {checkpoint_every}")
    if not resume:  # refused before anything is written: a take the warm-up cannot start on
        _check_streamable(session, (config or OnlineConfig()).warmup)
    if resume:
        if not ck.exists():
            raise InputError(f"{ck}: no checkpoint to resume from (run without --resume first)")
        est = OnlineEstimator.resume(ck, session.cameras, model, depth=session.depth)
        start = est.last + 1
        echo(f"resumed from {ck} at frame {start}")
    else:
        est = OnlineEstimator.from_session(session, model, config)
        start = 0
    out.mkdir(parents=True, exist_ok=True)
    fps = session_fps(session)
    per_line = max(1, int(round(fps)))
    ms, run_ms, t_last = [], [], time.perf_counter()
    for t in range(start, session.n_frames):
        slam = frame_inputs(session.cameras, t)[0] if est.rig is not None else None
        warm = est.warmed_up
        r = est.add_frame(t, session.uv[:, t], session.conf[:, t], **frame_cues(session, t), slam=slam)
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
    write_json(out / "summary.json", summary)
    for w in est.warnings:
        echo(f"warning: self-check at frame {w['frame']}: recent reprojection {w['recent_px']:.1f} px is "
             f"{w['ratio']:.1f}× the warm-up's {w['warmup_px']:.1f} px")
    echo(f"wrote {out / 'online.npz'}, {out / 'estimate.npz'}, {ck}, {out / 'summary.json'}")
    return summary


def _check_streamable(session, warmup: int) -> None:
    """:class:`InputError` unless the warm-up can start: ``warmup`` frames from the first with
    somebody seen by two cameras (a session with nobody in it, or too short, is refused up front)."""
    good = np.flatnonzero(good_people(np.moveaxis(np.asarray(session.conf), 1, 0)).any(-1)) if session.n_frames else []
    if not len(good):
        raise InputError(f"the session has nobody seen by two cameras in any of its {session.n_frames} frames: "
                         f"nothing to stream")
    if session.n_frames - good[0] < warmup:
        raise InputError(f"the session has {session.n_frames - good[0]} frames from the first with somebody seen by "
                         f"two cameras (frame {good[0]}); the online warm-up needs {warmup} (--warmup)")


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


__all__ = ["run_online"]

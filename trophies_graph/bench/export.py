"""``trophies-graph bench export``: how long each export takes, the rerun file's size, and how
long the browser viewer takes to draw.

The estimate is the ground truth of ``static4`` (seed 0, 1 person, 4 cameras, 300 frames at
30 fps; ``--quick`` 60 frames) with the scene's points, and its session. Each format is written
by :func:`trophies_graph.io.write_exports` into a temporary folder: ``cold`` is the first call in
this process (imports of the format's packages included), ``warm`` the median of the next
three calls. ``video`` is timed per camera and compared with the take's duration (ratio < 1:
faster than real time). The viewer figure is the wall time from creating the server to the
first headless-Chromium screenshot in which the person is drawn (needs viser and Chromium;
software WebGL).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from trophies_graph import synth
from trophies_graph.errors import TrophiesGraphError
from trophies_graph.io.exports import FORMATS, write_exports
from trophies_graph.viz.command import HIDE_NOTIFICATIONS_CSS, canvas_drawn
from trophies_graph.viz.headless import find_chromium, screenshot_when
from trophies_graph.viz.viewer import serve


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _viewer(estimate, session) -> dict:
    try:
        import viser  # noqa: F401
    except ImportError:
        return {"note": "viser not installed (pip install 'trophies-graph[viewer]')"}
    if find_chromium() is None:
        return {"note": "no Chromium (apt-get install chromium)"}
    t0 = time.perf_counter()
    try:
        v = serve(estimate, session, port=0)
    except TrophiesGraphError as exc:
        return {"note": f"viewer did not start: {exc}"}
    serve_s = time.perf_counter() - t0
    first_paint: list[float] = []
    try:
        color = v.people[0].color
        t1 = time.perf_counter()

        def ready(img):
            if not first_paint and (np.abs(img.astype(np.int64) - 255).sum(axis=-1) > 60).any():
                first_paint.append(time.perf_counter() - t1)  # the page (panel) painted
            return canvas_drawn(img, color)

        _, drawn = screenshot_when(v.url, ready, size=(1280, 720), timeout=90.0, css=HIDE_NOTIFICATIONS_CSS)
    finally:
        v.stop()
    out = {"serve_s": serve_s, "browser_s": drawn, "browser_first_paint_s": first_paint[0] if first_paint else None}
    out["start_to_first_frame_s"] = None if drawn is None else (t1 - t0) + drawn
    return out


def run(quick: bool = False) -> dict:
    frames = 60 if quick else 300
    scene = synth.generate("static4", seed=0, frames=frames)
    est, session = scene.truth, scene.session
    est.info["scene_points"] = scene.extras["scene_points"]
    T, C = est.n_frames, session.n_cameras
    result: dict = {"frames": T, "people": len(est.people), "cameras": C, "formats": {}}
    with tempfile.TemporaryDirectory(prefix="bench-export-") as tmp:
        for f in FORMATS:
            out = Path(tmp) / f

            def call():
                write_exports(est, session, [f], out, overwrite=True)

            try:
                cold = _timed(call)
            except ImportError as exc:  # MissingExtraError
                result["formats"][f] = {"note": str(exc)}
                continue
            warm = float(np.median([_timed(call) for _ in range(1 if f == "video" else 3)]))
            row = {"cold_s": cold, "warm_s": warm}
            if f == "video":
                row["per_camera_s"] = warm / C
                row["real_time_s"] = T / 30.0
                row["ratio_to_real_time"] = row["per_camera_s"] / row["real_time_s"]
            if f == "rerun":
                row["file_mb"] = os.path.getsize(out / "recording.rrd") / 1e6
            result["formats"][f] = row
    result["viewer"] = _viewer(est, session)
    return result


def format_table(result: dict) -> str:
    T = result["frames"]
    rows = [f"bench export (static4 truth, {T} frames, {result['people']} person, {result['cameras']} cameras)",
            f"{'format':<12}{'cold s':>9}{'warm s':>9}  notes"]
    for f, r in result["formats"].items():
        if "note" in r:
            rows.append(f"{f:<12}{'-':>9}{'-':>9}  {r['note']}")
            continue
        note = ""
        if "ratio_to_real_time" in r:
            note = (f"{r['per_camera_s']:.2f} s per camera for {r['real_time_s']:.0f} s of video: "
                    f"{r['ratio_to_real_time']:.2f}× real time")
        if "file_mb" in r:
            note = f"{r['file_mb']:.2f} MB"
        rows.append(f"{f:<12}{r['cold_s']:>9.3f}{r['warm_s']:>9.3f}  {note}")
    v = result["viewer"]
    if "note" in v:
        rows.append(f"viewer: {v['note']}")
    elif v["start_to_first_frame_s"] is None:
        rows.append(f"viewer: served in {v['serve_s']:.2f} s; the person was not drawn within 90 s")
    else:
        paint = v.get("browser_first_paint_s")
        rows.append(f"viewer: start → first frame drawn {v['start_to_first_frame_s']:.1f} s "
                    f"(server {v['serve_s']:.2f} s, Chromium {v['browser_s']:.1f} s, of which "
                    f"{paint if paint is not None else float('nan'):.1f} s to the page's first paint)")
    return "\n".join(rows)

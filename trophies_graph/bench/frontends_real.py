"""Benchmark ``frontends-real``: per-image keypoint files with large image ids → frames and memory.

Data: mmpose's 4-image COCO test file (``tests/data/frontends/mmpose_coco/test_coco.json``,
Apache-2.0; image ids 785 … 197,388), written as a COCO *results* list (``image_id``, flat
``keypoints``, ``score``) as a test run writes it. Measured, each in one call:

- ``read_keypoints`` with the default frame mapping (the 4 images → 4 frames): frames, Python
  peak memory (``tracemalloc``, numpy's buffers included) and wall time;
- the same through ``trophies-graph import coco`` into a session folder (calibration of the
  vendored Pose2Sim demo): frames, peak memory, wall time, bytes on disk;
- ``frames="number"`` (the ids as frame numbers, what the adapters did before): refused by the
  empty-frame limit, and — not with ``--quick`` — accepted with the limit lifted, to show what the
  limit prevents (197,389 frames).
"""

from __future__ import annotations

import json
import tempfile
import time
import tracemalloc
from pathlib import Path

from trophies_graph import cli
from trophies_graph.errors import InputError
from trophies_graph.frontends import read_keypoints
from trophies_graph.session import Session

ROOT = Path(__file__).resolve().parents[2]
COCO4 = ROOT / "tests" / "data" / "frontends" / "mmpose_coco" / "test_coco.json"
CALIB = ROOT / "tests" / "data" / "pose2sim_demo" / "calibration" / "Calib_scene.toml"


def _results_file(folder: Path) -> Path:
    doc = json.loads(COCO4.read_text())
    results = [{"image_id": a["image_id"], "category_id": 1, "keypoints": a["keypoints"],
                "score": 0.5 + 0.01 * n, "bbox": a["bbox"]} for n, a in enumerate(doc["annotations"])]
    p = folder / "results.json"
    p.write_text(json.dumps(results))
    return p


def _measure(fn):
    tracemalloc.start()
    t0 = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return out, peak / 2**20, dt


def run(quick: bool = False) -> dict:
    res: dict = {"images": 4, "max_image_id": 197388}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path = _results_file(tmp)
        kp, mb, dt = _measure(lambda: read_keypoints({"c": path}, layout="coco17", max_people=1))
        res.update(read_frames=kp.n_frames, read_peak_mb=mb, read_s=dt)
        out = tmp / "session"
        code, mb, dt = _measure(lambda: cli.main(["import", "coco", str(path), "--calibration", str(CALIB),
                                                  "--camera", "int_cam01_img", "--out", str(out)]))
        if code != 0:
            raise InputError("bench frontends-real: the import command failed")
        res.update(import_frames=Session.load(out).n_frames, import_peak_mb=mb, import_s=dt,
                   import_disk_bytes=sum(f.stat().st_size for f in out.rglob("*") if f.is_file()))
        try:
            read_keypoints({"c": path}, layout="coco17", max_people=1, frames="number")
            res["numbered_refused"] = False
        except InputError as exc:
            res["numbered_refused"] = True
            res["numbered_error"] = str(exc)
        if not quick:
            kp, mb, dt = _measure(lambda: read_keypoints({"c": path}, layout="coco17", max_people=1, frames="number",
                                                         max_empty_frames=10**6))
            res.update(numbered_frames=kp.n_frames, numbered_peak_mb=mb, numbered_s=dt)
    return res


def format_table(result: dict) -> str:
    rows = [("read_keypoints, default frames", result["read_frames"], result["read_peak_mb"], result["read_s"]),
            ("trophies-graph import coco", result["import_frames"], result["import_peak_mb"], result["import_s"])]
    if "numbered_frames" in result:
        rows.append(("frames='number', limit lifted", result["numbered_frames"], result["numbered_peak_mb"],
                     result["numbered_s"]))
    lines = [f"bench frontends-real: COCO results for {result['images']} images, ids up to {result['max_image_id']:,} "
             "(target: 4 frames, ≤ 100 MB peak)",
             f"{'what':<32} {'frames':>8} {'peak MB':>9} {'s':>7}"]
    lines += [f"{w:<32} {f:>8,} {m:>9.2f} {s:>7.3f}" for w, f, m, s in rows]
    lines.append(f"session on disk: {result['import_disk_bytes']:,} bytes; frames='number' with the default limit "
                 f"refused: {result['numbered_refused']}")
    return "\n".join(lines)

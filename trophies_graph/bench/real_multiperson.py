"""Real multi-person recordings end to end: ``trophies-graph bench real-multiperson [--quick] [--json PATH]``.

Rows (each through :func:`trophies_graph.pipeline.run.run_take` / ``run_detections``, the code
``trophies-graph run`` runs):

- ``multi``: the vendored two-person demo (Pose2Sim's Demo_MultiPerson, 4 cameras, Calib.qca.txt,
  cameras solved under its stated error, ``run``'s default): people, each person's coverage and
  per-camera median reprojection, ``assigned_fraction`` / ``bystander_fraction``, wall time of
  every stage; ``multi_frozen``: the same with the cameras frozen at Calib.qca.txt;
- ``multi_selfcal``: the same detections with ``cameras_from_people`` (intrinsics only): per-camera
  reprojection, and the solved cameras against Calib.qca.txt after a Sim(3);
- ``single`` / ``single_frozen``: the single-person balancing videos (``fit="letterbox"``,
  Calib_scene.toml), beside
  ``single_today``: the same videos through the single-person path
  (:func:`trophies_graph.pipeline.video.run_video_pipeline`, legacy MediaPipe Pose);
- ``openpose_2p``: the semi-synthetic two-person OpenPose take ``S00_P01_T02`` (detections given,
  Calib_scene.toml);
- ``speed``: the multi-person detector and the single-person one on the same frames, interleaved
  (one machine load for both): ms per frame and camera on two-person frames (demo cam01) and on
  one-person frames (balancing cam01), and their ratios.

``quick``: the first 20 frames of each video, no ``single_today`` row, 8 speed frames. Each
video set is detected once and its rows share those detections (``run_take`` is
``run_detectors`` + ``run_detections``; the detection wall time is counted in each row).
Wall times are of this machine at this moment (shared cores): the ratios are the portable figures.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from trophies_graph.detect.frontend import raw_from_openpose, run_detectors
from trophies_graph.detect.mediapipe_multi import MediaPipeMultiPose, pose_task_bundle
from trophies_graph.detect.mediapipe_pose import MediaPipePose
from trophies_graph.io import read_openpose_folders
from trophies_graph.pipeline.run import RunOptions, demo_data, run_detections
from trophies_graph.pipeline.video import run_video_pipeline

#: The vendored single-person balancing take and its calibration.
DEMO = Path(__file__).resolve().parents[2] / "tests" / "data" / "pose2sim_demo"
SINGLE_VIDEOS = [DEMO / "videos_single_person" / f"cam0{i}.mp4" for i in range(1, 5)]
SCENE_CALIBRATION = DEMO / "calibration" / "Calib_scene.toml"
OPENPOSE_2P = DEMO / "S00_P01_MultiParticipants" / "S00_P01_T02_Participants1-2" / "pose"
#: The single-person detector's time per frame and camera on a quiet machine (ms), the issue's reference.
SINGLE_PERSON_MS_QUIET = 36.0


def _row(rep: dict) -> dict:
    out = {"people": rep["people"], "assigned_fraction": rep["assigned_fraction"],
           "bystander_fraction": rep["bystander_fraction"], "bystanders": len(rep["bystanders"]),
           "wall_s": rep["wall_s"], "warnings": rep["warnings"],
           "detector_ms_per_frame_per_camera": rep["detector"]["ms_per_frame_per_camera"]}
    for pid, p in rep["per_person"].items():
        out[pid] = {"coverage": p["coverage"], "reproj_median_px": p["reproj_median_px"],
                    "per_camera_px": p["per_camera_px"],
                    "max_camera_px": max((v for v in p["per_camera_px"].values() if v is not None), default=None)}
    for k in ("selfcal", "cameras_vs_calibration"):
        if k in rep:
            out[k] = rep[k]
    out["third_person_candidates"] = [c for c in rep["people_info"].get("candidates", [])]
    return out


def _speed(frames: int) -> dict:
    """Both MediaPipe detectors on the same frames, interleaved."""
    import cv2

    pose_task_bundle()
    out = {}
    for label, video in (("two_people", demo_data()["videos"][0]), ("one_person", SINGLE_VIDEOS[0])):
        cap = cv2.VideoCapture(str(video))
        imgs = [cap.read()[1] for _ in range(frames)]
        cap.release()
        single, multi = MediaPipePose(), MediaPipeMultiPose()
        ts, tm, found = [], [], []
        for img in imgs:
            t0 = time.perf_counter()
            single.detect(img)
            t1 = time.perf_counter()
            r = multi.detect(img)
            t2 = time.perf_counter()
            ts.append(t1 - t0)
            tm.append(t2 - t1)
            found.append(len(r[0]))
        single.close()
        multi.close()
        s, m = 1e3 * np.median(ts[2:]), 1e3 * np.median(tm[2:])
        out[label] = {"single_ms": float(s), "multi_ms": float(m), "ratio": float(m / s),
                      "people_found_median": float(np.median(found)),
                      "multi_ms_quiet_estimate": float(SINGLE_PERSON_MS_QUIET * m / s)}
    out["load_average"] = list(os.getloadavg())
    out["cpus"] = os.cpu_count()
    return out


def _guarded(res: dict, key: str, fn):
    """res[key] = fn(), or None with a note: one failing row does not lose the others."""
    try:
        res[key] = fn()
    except Exception as exc:  # reported in the result, the benchmark goes on
        res[key] = None
        res.setdefault("notes", []).append(f"{key}: {type(exc).__name__}: {exc}")


def run(quick: bool = False) -> dict:
    frames = slice(0, 20) if quick else None
    res: dict = {"quick": quick, "load_average_start": list(os.getloadavg())}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        d = demo_data()
        # run_take = run_detectors + run_detections: detect once, then both settings on the detections
        t0 = time.perf_counter()
        raw = run_detectors(d["videos"], "mediapipe-multi", d["calibration"], frames=frames, progress=False,
                            save_to=tmp / "multi" / "detections.npz")
        detect_s = time.perf_counter() - t0
        rep = run_detections(raw, d["calibration"], tmp / "multi", RunOptions(progress=False, figure=False),
                             detect_s=detect_s)
        res["multi"] = _row(rep)
        rep = run_detections(raw, d["calibration"], tmp / "frozen",
                             RunOptions(camera_sigma=None, progress=False, figure=False), detect_s=detect_s)
        res["multi_frozen"] = _row(rep)
        def selfcal():
            t0 = time.perf_counter()
            row = _row(run_detections(raw, d["calibration"], tmp / "selfcal",
                                      RunOptions(cameras_from_people=True, progress=False, figure=False),
                                      detect_s=detect_s))
            row["wall_s_after_detection"] = time.perf_counter() - t0
            return row

        _guarded(res, "multi_selfcal", selfcal)
        t0 = time.perf_counter()
        raw1 = run_detectors(SINGLE_VIDEOS, "mediapipe-multi", SCENE_CALIBRATION, frames=frames, fit="letterbox",
                             progress=False)
        detect_s = time.perf_counter() - t0
        rep = run_detections(raw1, SCENE_CALIBRATION, tmp / "single", RunOptions(progress=False, figure=False),
                             detect_s=detect_s)
        res["single"] = _row(rep)
        rep = run_detections(raw1, SCENE_CALIBRATION, tmp / "single_frozen",
                             RunOptions(camera_sigma=None, progress=False, figure=False), detect_s=detect_s)
        res["single_frozen"] = _row(rep)
        if not quick:
            def today():
                r = run_video_pipeline(SINGLE_VIDEOS, SCENE_CALIBRATION, frames=frames)
                return {"reproj_median_px": r["video_reproj_median_px"], "per_camera_px": r["video_reproj_per_camera_px"],
                        "ms_per_frame_per_camera": r["video_frontend_ms_per_frame"]}

            _guarded(res, "single_today", today)
        def openpose_2p():
            dets = read_openpose_folders([OPENPOSE_2P / f"cam0{i}_json" for i in range(1, 5)], "body25b",
                                         frames=frames)
            return _row(run_detections(raw_from_openpose(dets, SCENE_CALIBRATION, fps=60.0), SCENE_CALIBRATION,
                                       tmp / "openpose", RunOptions(progress=False, figure=False, sigma_px=2.0)))

        _guarded(res, "openpose_2p", openpose_2p)
        _guarded(res, "speed", lambda: _speed(8 if quick else 30))
    res["load_average_end"] = list(os.getloadavg())
    return res


def _f(v, fmt=".1f"):
    return "—" if v is None else format(v, fmt)


def format_table(r: dict) -> str:
    lines = [f"real multi-person (quick={r['quick']}; load average {r['load_average_start'][0]:.1f} → "
             f"{r['load_average_end'][0]:.1f} on {os.cpu_count()} cores: wall times carry the load)"]
    for note in r.get("notes", []):
        lines.append(f"  note: {note}")
    for key, title in (("multi", "two-person demo (cameras under a 1.1°/5 cm prior at Calib.qca.txt)"),
                       ("multi_frozen", "two-person demo, --freeze-cameras"),
                       ("multi_selfcal", "two-person demo, cameras from people"),
                       ("single", "single-person balancing videos, --fit letterbox"),
                       ("single_frozen", "single-person balancing videos, --fit letterbox --freeze-cameras"),
                       ("openpose_2p", "semi-synthetic two-person OpenPose S00_P01_T02")):
        if not r.get(key):
            continue
        row = r[key]
        lines.append(f"  {title}: people {row['people']}, assigned {_f(row['assigned_fraction'], '.3f')}, "
                     f"bystanders {_f(row['bystander_fraction'], '.3f')}, wall {row['wall_s']['total']:.0f} s")
        for pid in row["people"]:
            p = row[pid]
            cams = ", ".join(f"{n} {_f(v)}" for n, v in p["per_camera_px"].items())
            lines.append(f"    {pid}: coverage {p['coverage']:.2f}, median {_f(p['reproj_median_px'])} px "
                         f"(max camera {_f(p['max_camera_px'])}: {cams})")
        if "cameras_vs_calibration" in row:
            s = row["cameras_vs_calibration"]
            lines.append(f"    cameras moved from the calibration by at most {s['unaligned_max_rotation_deg']:.2f}°, "
                         f"{s['unaligned_max_centre_cm']:.1f} cm")
        if "selfcal" in row:
            s = row["selfcal"]
            lines.append(f"    cameras vs Calib.qca.txt after Sim(3): max {s['max_rotation_err_deg']:.2f}°, "
                         f"{s['max_centre_err_cm']:.1f} cm")
    if "single_today" in r:
        t = r["single_today"]
        lines.append(f"  today's single-person path on the balancing videos: median {t['reproj_median_px']:.2f} px "
                     f"({', '.join(f'{n} {v:.1f}' for n, v in t['per_camera_px'].items())})")
    for k, v in (r.get("speed") or {}).items():
        if isinstance(v, dict):
            lines.append(f"  speed {k}: multi {v['multi_ms']:.0f} ms vs single {v['single_ms']:.0f} ms per frame and "
                         f"camera (×{v['ratio']:.2f}; at 36 ms single on a quiet machine ≈ "
                         f"{v['multi_ms_quiet_estimate']:.0f} ms), people found {v['people_found_median']:.0f}")
    return "\n".join(lines)

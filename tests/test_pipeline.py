"""trophies_graph.pipeline: ``run`` from videos to a reconstruction on the vendored two-person demo
(a few frames), the report's keys, commands that compose (run → solve, detect → solve), the
multi-person MediaPipe detector, and bad input (a detector crashing on one camera, calibrations
that do not fit, sources to choose from).

The MediaPipe parts skip without the ``video`` extra.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.test_detect import FPS, BlobDetector, H, W, calibration, draw, write_video
from trophies_graph.errors import InputError
from trophies_graph.session import Session

REPORT_KEYS = {"people", "frames", "cameras", "per_person", "assigned_fraction", "bystander_fraction", "bystanders",
               "wall_s"}
FRAMES = "0:6"


def _mediapipe():
    pytest.importorskip("mediapipe", reason="the 'video' extra (MediaPipe) is not installed")


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """``trophies-graph run`` on the first 6 frames of the vendored demo (one run for the module)."""
    _mediapipe()
    from trophies_graph.cli import main
    from trophies_graph.pipeline.run import demo_data

    d = demo_data()
    out = tmp_path_factory.mktemp("run") / "take"
    code = main(["run", *map(str, d["videos"]), "--calibration", str(d["calibration"]), "--out", str(out),
                 "--frames", FRAMES, "--no-progress"])
    assert code == 0
    return out


def test_run_writes_everything_and_the_report_has_its_keys(demo_run):
    for name in ("detections.npz", "estimate.npz", "report.json", "report.png", "session/manifest.json"):
        assert (demo_run / name).is_file(), name
    rep = json.loads((demo_run / "report.json").read_text())
    assert REPORT_KEYS <= set(rep)
    assert rep["frames"] == 6 and rep["cameras"] == ["cam01", "cam02", "cam03", "cam04"]
    assert rep["people"] == ["p0", "p1"]                          # the two participants, nobody else
    for pid in rep["people"]:
        p = rep["per_person"][pid]
        assert set(p["per_camera_px"]) == set(rep["cameras"])
        assert p["coverage"] == 1.0 and p["reproj_median_px"] < 15.0
    assert rep["assigned_fraction"] > 0.7 and rep["bystander_fraction"] < 0.15
    assert set(rep["wall_s"]) >= {"detect", "associate", "solve", "report", "total"}
    s = Session.load(demo_run / "session")
    assert s.people == ("p0", "p1") and s.layout == "mediapipe33" and len(s.masks) == 4
    assert {int(v) for m in s.masks for v in np.unique(m.labels)} == {0, 1, 2}
    assert s.cameras[0].pose_sources == ("calibration",)


def test_solve_takes_what_run_and_detect_write(demo_run, tmp_path, capsys):
    from trophies_graph.cli import main

    assert main(["solve", str(demo_run / "session"), "--out", str(tmp_path / "e")]) == 0   # no extra option
    assert (tmp_path / "e" / "estimate.npz").is_file()
    assert "median reprojection" in capsys.readouterr().out


def test_camera_source_from_the_session():
    """The session's own pose source: the one metric source every camera has; a choice otherwise."""
    import dataclasses

    from trophies_graph import synth
    from trophies_graph.init.cameras import resolve_source
    from trophies_graph.session import CameraPoses

    s = synth.generate("static4", seed=0, frames=4).session                  # rig (metric) and dust3r
    assert resolve_source(s.cameras, None) == "rig"
    assert resolve_source(s.cameras, "dust3r") == "dust3r"
    with pytest.raises(InputError, match=r"camera 'cam0' has no 'slam' pose; sources: \('rig', 'dust3r'\)"):
        resolve_source(s.cameras, "slam")
    bare = tuple(dataclasses.replace(c, poses=()) for c in s.cameras)
    with pytest.raises(InputError, match=r"share no pose source .*self-calibration"):
        resolve_source(bare, None)
    two = tuple(dataclasses.replace(c, poses=c.poses + (CameraPoses("survey", c.pose("rig").w_T_c, 0.01, 0.01),))
                for c in s.cameras)
    with pytest.raises(InputError, match=r"several pose sources \['rig', 'survey'\]; choose one"):
        resolve_source(two, None)


def test_cli_solve_lists_the_sources(tmp_path, capsys):
    import dataclasses

    from trophies_graph import synth
    from trophies_graph.cli import main
    from trophies_graph.session import CameraPoses

    s = synth.generate("static4", seed=0, frames=4).session
    two = tuple(dataclasses.replace(c, poses=c.poses + (CameraPoses("survey", c.pose("rig").w_T_c, 0.01, 0.01),))
                for c in s.cameras)
    dataclasses.replace(s, cameras=two).save(tmp_path / "s")
    assert main(["solve", str(tmp_path / "s"), "--out", str(tmp_path / "e")]) == 2
    assert "several pose sources ['rig', 'survey']" in capsys.readouterr().err


# ============================================================================ the detector
def test_multi_person_detector_finds_both_participants():
    _mediapipe()
    from trophies_graph.detect.mediapipe_multi import MediaPipeMultiPose
    from trophies_graph.detect.protocol import check_detections
    from trophies_graph.pipeline.run import demo_data

    cap = cv2.VideoCapture(str(demo_data()["videos"][0]))
    imgs = [cap.read()[1] for _ in range(3)]
    cap.release()
    d = MediaPipeMultiPose()
    try:
        for img in imgs:
            fd = check_detections(d.detect(img), d.layout, img.shape[:2], "cam01")
    finally:
        d.close()
    assert len(fd.uv) == 2
    # two people, apart: their boxes barely overlap, each mask label covers its own hips
    names = ("left_hip", "right_hip")
    from trophies_graph.body.layouts import LAYOUTS

    hips = [LAYOUTS["mediapipe33"].index(n) for n in names]
    for j in range(2):
        u, v = np.rint(fd.uv[j, hips].mean(0)).astype(int)
        assert fd.mask[v, u] == j + 1
        b = fd.boxes[j]
        assert b[0] <= u <= b[2] and b[1] <= v <= b[3]


def test_duplicates_are_merged():
    from trophies_graph.detect.mediapipe_multi import merge_duplicates

    rng = np.random.default_rng(0)
    a = rng.uniform(100, 400, (33, 2))
    b = a + rng.normal(0, 3, a.shape)                              # the same person, found twice
    c = a + np.array([500.0, 0.0])                                 # someone else
    conf = np.full((3, 33), 0.9)
    conf[1, :5] = 0.95                                            # b is more confident on the face
    conf[0, 30:] = 0.0                                            # a lacks the feet
    uv = np.stack([a, b, c])
    boxes = np.stack([np.r_[p.min(0), p.max(0)] for p in uv])
    uv2, conf2, boxes2, keep = merge_duplicates(uv, conf, boxes)
    assert len(uv2) == 2 and 2 in keep
    kept = int(np.flatnonzero(keep != 2)[0])
    assert keep[kept] == 1                                         # the more confident one
    assert (conf2[kept] > 0.5).all()
    np.testing.assert_allclose(uv2[kept], b)


def test_a_person_partly_outside_keeps_the_inside_keypoints(tmp_path):
    """The demo's cam01 frames cut to rows 300–1300 (legs and heads outside): the people are still
    found, their keypoints inside the picture are kept, any the model places outside it are
    missing."""
    _mediapipe()
    from trophies_graph.detect import detect_videos
    from trophies_graph.detect.mediapipe_multi import MediaPipeMultiPose
    from trophies_graph.pipeline.run import demo_data

    cap = cv2.VideoCapture(str(demo_data()["videos"][0]))
    imgs = [cap.read()[1][300:1300] for _ in range(2)]
    cap.release()
    d = MediaPipeMultiPose()
    try:
        direct = [d.detect(img) for img in imgs][-1]
    finally:
        d.close()
    uv = direct[0]
    outside = (uv[..., 1] > 999.5) | (uv[..., 1] < -0.5) | (uv[..., 0] < -0.5) | (uv[..., 0] > 1087.5)
    assert len(uv) >= 1 and (~outside).sum(1).min() >= 10          # found, with its keypoints inside
    v = write_video(tmp_path / "cut.avi", imgs, fps=60.0)
    raw = detect_videos([v], "mediapipe-multi", None, progress=False).raw
    got = raw.detections.uv[0, -1, :len(uv)]
    np.testing.assert_array_equal(np.isnan(got[..., 0]), outside)
    np.testing.assert_allclose(got[~outside], uv[~outside])


# ============================================================================ bad input
class CrashOnCamera1(BlobDetector):
    """Blob detector that raises on its third frame — only the instance of the second camera."""

    made = 0

    def __init__(self):
        super().__init__()
        self.cam = CrashOnCamera1.made
        CrashOnCamera1.made += 1
        self.n = 0

    def detect(self, frame_bgr):
        self.n += 1
        if self.cam % 2 == 1 and self.n == 3:
            raise RuntimeError("out of memory (simulated)")
        return super().detect(frame_bgr)


def test_a_crash_in_one_camera_keeps_the_other_cameras(tmp_path):
    from trophies_graph.detect.frontend import run_detectors
    from trophies_graph.storage import load_npz

    vids = [write_video(tmp_path / f"cam{c}.avi", [draw(c, t) for t in range(8)]) for c in range(2)]
    CrashOnCamera1.made = 0
    raw = run_detectors(vids, CrashOnCamera1, calibration([(W, H), (W, H)]), progress=False,
                        save_to=tmp_path / "detections.npz")
    assert raw.failures == ({"camera": "cam1", "frame": 2, "error": "RuntimeError: out of memory (simulated)"},)
    assert (raw.detections.n_people[0] == 1).all()                 # camera 0: every frame
    assert (raw.detections.n_people[1] == [1, 1, 0, 0, 0, 0, 0, 0]).all()
    saved = load_npz(tmp_path / "detections.npz")
    np.testing.assert_array_equal(saved["keypoints"], raw.detections.keypoints)
    assert "out of memory" in str(saved["meta_json"])

    class AlwaysCrash(BlobDetector):
        def detect(self, frame_bgr):
            raise RuntimeError("broken model")

    with pytest.raises(InputError, match=r"failed on every camera \(cam0 at video frame 0: RuntimeError: broken model; "
                                         r"cam1 at video frame 0"):
        run_detectors(vids, AlwaysCrash, calibration([(W, H), (W, H)]), progress=False)


def test_run_refuses_bad_input_with_named_errors(tmp_path, capsys):
    from trophies_graph.cli import main
    from trophies_graph.io import write_calibration_toml

    vids = [write_video(tmp_path / f"cam{c}.avi", [draw(c, t) for t in range(6 if c else 8)]) for c in range(2)]
    toml = write_calibration_toml(tmp_path / "calib.toml", calibration([(W, H), (W, H)]))
    args = ["run", *map(str, vids), "--calibration", str(toml), "--out", str(tmp_path / "o"), "--no-progress"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "cam1.avi: fewer frames than the others" in err and "--frames 0:6" in err and "Traceback" not in err
    other = write_calibration_toml(tmp_path / "other.toml", calibration([(W, H), (W, H)], names=("left", "right")))
    assert main(["run", *map(str, vids), "--calibration", str(other), "--out", str(tmp_path / "o"), "--frames", "0:6",
                 "--no-progress"]) == 2
    assert "other.toml: cannot pair cameras" in capsys.readouterr().err
    assert main([*args, "--frames", "0:6", "--max-people", "0"]) == 2
    assert "argument --max-people: expected a positive integer, got '0'" in capsys.readouterr().err
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"\x00" * 1000)
    assert main(["run", str(vids[0]), str(junk), "--calibration", str(toml), "--out", str(tmp_path / "o"),
                 "--no-progress"]) == 2
    assert "junk.mp4: cannot be opened as a video" in capsys.readouterr().err


def test_nobody_to_reconstruct_is_an_error_after_the_detections_are_saved(tmp_path):
    from trophies_graph.pipeline.run import RunOptions, run_take

    vids = [write_video(tmp_path / f"cam{c}.avi", [np.zeros((H, W, 3), np.uint8)] * 4) for c in range(2)]
    with pytest.raises(InputError, match=r"nobody is seen consistently by two or more cameras"):
        run_take(vids, calibration([(W, H), (W, H)]), tmp_path / "o",
                 RunOptions(detector=BlobDetector, progress=False, figure=False))
    assert (tmp_path / "o" / "detections.npz").is_file()
    assert FPS == 30.0


def test_vendored_demo_matches_its_manifest():
    import hashlib

    from trophies_graph.pipeline.run import DEMO_DIR

    lines = (DEMO_DIR / "MANIFEST.sha256").read_text().splitlines()
    assert len(lines) == 6
    for ln in lines:
        digest, name = ln.split("  ", 1)
        assert hashlib.sha256((DEMO_DIR / name).read_bytes()).hexdigest() == digest, name
    assert (DEMO_DIR / "LICENSE_pose2sim_BSD-3-Clause.txt").is_file() and (DEMO_DIR / "README_source.txt").is_file()


def test_openpose_detections_given(tmp_path):
    """The semi-synthetic two-person OpenPose take through the stages after detection: both
    people, keypoints OpenPose put outside the image dropped, a report with its keys."""
    from trophies_graph.detect.frontend import raw_from_openpose
    from trophies_graph.io import read_openpose_folders
    from trophies_graph.pipeline.run import RunOptions, run_detections

    demo = Path(__file__).parent / "data" / "pose2sim_demo"
    pose = demo / "S00_P01_MultiParticipants" / "S00_P01_T02_Participants1-2" / "pose"
    calib = demo / "calibration" / "Calib_scene.toml"
    dets = read_openpose_folders([pose / f"cam0{i}_json" for i in range(1, 5)], "body25b", frames=slice(0, 6))
    assert (dets.uv[..., 0] < -1).any()                             # the added person leaves the image
    raw = raw_from_openpose(dets, calib, fps=60.0)
    assert not (raw.detections.uv[..., 0] < -0.5).any()
    rep = run_detections(raw, calib, tmp_path / "o", RunOptions(progress=False, figure=False, sigma_px=2.0))
    assert REPORT_KEYS <= set(rep) and rep["people"] == ["p0", "p1"]
    assert all(p["coverage"] == 1.0 for p in rep["per_person"].values())
    assert json.loads((tmp_path / "o" / "report.json").read_text())["people"] == ["p0", "p1"]


def test_cameras_from_people_on_the_real_trial(tmp_path):
    """``cameras_from_people``: the real balancing trial's OpenPose detections through the stages
    after detection with only the calibration's intrinsics — the cameras self-calibrated from the
    person, compared with ``Calib_scene.toml`` after Sim(3) in the report (measured here 1.17°,
    6.6 cm; the bound is the target of ``bench real-multiperson``'s cameras-from-people row)."""
    from trophies_graph.detect.frontend import raw_from_openpose
    from trophies_graph.io import read_openpose_folders
    from trophies_graph.pipeline.run import RunOptions, run_detections

    demo = Path(__file__).parent / "data" / "pose2sim_demo"
    pose = demo / "S00_P00_SingleParticipant" / "S00_P00_T01_BalancingTrial" / "pose"
    calib = demo / "calibration" / "Calib_scene.toml"
    dets = read_openpose_folders(sorted(pose.glob("cam0*_json")), "body25b")
    raw = raw_from_openpose(dets, calib, fps=60.0)
    rep = run_detections(raw, calib, tmp_path / "o", RunOptions(progress=False, figure=False, cameras_from_people=True))
    assert rep["people"] == ["p0"] and rep["per_person"]["p0"]["coverage"] > 0.9
    sc = rep["selfcal"]
    assert sc["max_rotation_err_deg"] < 3.0 and sc["max_centre_err_cm"] < 10.0, sc
    assert all(v < 15.0 for v in rep["per_person"]["p0"]["per_camera_px"].values())

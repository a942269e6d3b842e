"""Front-end adapters on real output files (tests/data/frontends/, see its README.md for sources
and licences): every value the adapter returns is compared with an independent parse of the same
file (json / csv module, plain numpy), and the bad inputs real files showed are named errors."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from trophies_graph import cli
from trophies_graph.frontends import FrontendError, read_gravity, read_keypoints, read_pointmaps, read_trajectory
from trophies_graph.frontends.imu import read_imu_table
from trophies_graph.frontends.keypoint_files import _flat_keypoints
from trophies_graph.frontends.keypoints import pick_detection
from trophies_graph.io import read_openpose_folders

DATA = Path(__file__).parent / "data" / "frontends"
COCO_RESULTS = DATA / "coco_results" / "person_keypoints_val2014_fakekeypoints100_results.json"
COCO4 = DATA / "mmpose_coco" / "test_coco.json"
WB_PARTS = DATA / "mmpose_coco" / "test_coco_wholebody.json"
WB_133 = DATA / "mmpose_coco" / "test_keypoint_partition_metric.json"
ALPHAPOSE = DATA / "alphapose" / "alphapose-results.json"
OPENPOSE = DATA / "openpose" / "cam01.0001.json"
TUM = DATA / "tum" / "stamped_traj_estimate.txt"
KITTI = DATA / "kitti" / "09.txt"
EUROC = DATA / "imu_euroc" / "data.csv"
CALIB = Path(__file__).parent / "data" / "pose2sim_demo" / "calibration" / "Calib_scene.toml"


def test_every_vendored_format_has_its_licence_and_source():
    folders = [p for p in DATA.iterdir() if p.is_dir()]
    assert len(folders) >= 6
    for f in folders:
        src = (f / "SOURCE.md").read_text()
        assert (f / "LICENSE").stat().st_size > 500, f
        assert "github.com/" in src and "Licence" in src, f
        assert re.search(r"\b[0-9a-f]{40}\b", src), f  # a commit


# ====================================================================== independent parses
def _records_by_image(path, key="annotations"):
    doc = json.loads(Path(path).read_text())
    recs = doc[key] if isinstance(doc, dict) else doc
    out = {}
    for r in recs:
        out.setdefault(r["image_id"], []).append(r)
    return doc, out


def _expected_pick(recs):
    """The documented single-person rule, computed independently: highest ``score`` when every
    record has one, else highest mean positive keypoint score; ties to the first."""
    kps = [np.array(r["keypoints"], float).reshape(-1, 3) for r in recs]
    mean = [float(np.mean(k[k[:, 2] > 0, 2])) if (k[:, 2] > 0).any() else 0.0 for k in kps]
    if all("score" in r for r in recs):
        key = [(r["score"], m, -i) for i, (r, m) in enumerate(zip(recs, mean))]
    else:
        key = [(m, m, -i) for i, m in enumerate(mean)]
    return kps[max(range(len(recs)), key=lambda i: key[i])]


def _max_diff(kp, expected_by_frame):
    """max |adapter − file| over present keypoints; the missing ones must agree too."""
    worst = 0.0
    for t, k in enumerate(expected_by_frame):
        present = k[:, 2] > 0
        assert np.array_equal(np.isfinite(kp.uv[0, t, 0, :, 0]), present)
        assert np.array_equal(kp.conf[0, t, 0] > 0, present)
        worst = max(worst, float(np.abs(kp.uv[0, t, 0, present] - k[present, :2]).max()),
                    float(np.abs(kp.conf[0, t, 0, present] - np.clip(k[present, 2], 0, 1)).max()))
    return worst


# ====================================================================== keypoints
def test_coco_results_frames_are_the_sorted_images_and_the_pick_is_the_detectors_score():
    _, by_image = _records_by_image(COCO_RESULTS)
    kp = read_keypoints({"c": COCO_RESULTS}, layout="coco17", max_people=1)
    ids = sorted(by_image)
    assert kp.n_frames == len(ids) == 47 and kp.frame_images["c"] == tuple(str(i) for i in ids)
    assert _max_diff(kp, [_expected_pick(by_image[i]) for i in ids]) == 0.0
    # the detector's score and the mean keypoint confidence disagree on several of these images
    disagree = 0
    for i in ids:
        recs = by_image[i]
        kps = [np.array(r["keypoints"], float).reshape(-1, 3) for r in recs]
        mean = [k[k[:, 2] > 0, 2].mean() if (k[:, 2] > 0).any() else 0 for k in kps]
        disagree += int(np.argmax([r["score"] for r in recs]) != np.argmax(mean))
    assert disagree >= 3
    # ids as frame numbers only on request, and only within the empty-frame limit
    numbered = read_keypoints({"c": COCO_RESULTS}, layout="coco17", max_people=1, frames="number")
    assert numbered.n_frames == max(ids) + 1 and np.isfinite(numbered.uv[0, ids[0], 0]).any()
    assert not np.isfinite(numbered.uv[0, 0]).any()
    with pytest.raises(FrontendError, match="max_empty_frames"):
        read_keypoints({"c": COCO_RESULTS}, layout="coco17", max_people=1, frames="number", max_empty_frames=100)


def test_four_images_with_large_ids_are_four_frames_in_the_annotation_files_order():
    doc, by_image = _records_by_image(COCO4)
    kp = read_keypoints({"c": COCO4}, layout="auto", max_people=1)
    order = [im["id"] for im in doc["images"]]
    assert order == [785, 40083, 196141, 197388]
    assert kp.layout == "coco17" and kp.n_frames == 4 and kp.frame_images["c"] == tuple(map(str, order))
    assert _max_diff(kp, [_expected_pick(by_image[i]) for i in order]) == 0.0
    # a results list without the annotation file: the same four frames by sorted id
    rec = [r for r in doc["annotations"]]
    same = read_keypoints({"c": rec}, layout="coco17", max_people=1)
    assert np.array_equal(same.uv, kp.uv, equal_nan=True)
    # or a list of the images in frame order, here reversed
    rev = read_keypoints({"c": rec}, layout="coco17", max_people=1, image_ids=order[::-1])
    assert np.array_equal(rev.uv[0, ::-1], kp.uv[0], equal_nan=True)
    with pytest.raises(FrontendError, match="not in image_ids"):
        read_keypoints({"c": rec}, layout="coco17", max_people=1, image_ids=order[:3])


def test_wholebody_part_fields_equal_the_133_vector_file():
    _, parts = _records_by_image(WB_PARTS)
    _, whole = _records_by_image(WB_133)
    for img in parts:
        for a, b in zip(parts[img], whole[img]):
            mine = _flat_keypoints(a, 133, "t", "a")
            independent = np.concatenate([np.array(a[k], float).reshape(-1, 3) for k in
                                          ("keypoints", "foot_kpts", "face_kpts", "lefthand_kpts", "righthand_kpts")])
            assert np.array_equal(mine, independent)
            assert np.abs(independent - np.array(b["keypoints"], float).reshape(133, 3)).max() <= 1e-9
    kp_parts = read_keypoints({"c": WB_PARTS}, layout="auto", max_people=1)
    kp_133 = read_keypoints({"c": WB_133}, layout="auto", max_people=1)
    assert kp_parts.layout == kp_133.layout == "coco23" and kp_parts.n_frames == 4
    assert np.array_equal(kp_parts.uv, kp_133.uv, equal_nan=True)
    body_feet = [_expected_pick([dict(r, keypoints=r["keypoints"][:69]) for r in whole[i]])
                 for i in sorted(whole)]
    # the pick ranks by the mean over all 133 scores, so recompute it on the 133 vectors
    picks = []
    for i in sorted(whole):
        k = [np.array(r["keypoints"], float).reshape(133, 3) for r in whole[i]]
        m = [kk[kk[:, 2] > 0, 2].mean() if (kk[:, 2] > 0).any() else 0 for kk in k]
        picks.append(k[int(np.argmax(m))][:23])
    assert len(body_feet) == 4
    assert _max_diff(kp_133, picks) <= 1e-9


def test_wholebody_part_of_the_wrong_length_is_named(tmp_path):
    doc = json.loads(WB_PARTS.read_text())
    doc["annotations"][2]["lefthand_kpts"] = doc["annotations"][2]["lefthand_kpts"][:60]
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(FrontendError, match=r"lefthand_kpts: 60 values, expected 21 × 3 = 63"):
        read_keypoints({"c": p}, layout="coco_wholebody", max_people=1)


def test_alphapose_results_string_ids_in_numeric_order_score_pick_and_boxes():
    recs = json.loads(ALPHAPOSE.read_text())
    by_image = {}
    for r in recs:
        by_image.setdefault(r["image_id"], []).append(r)
    order = sorted(by_image, key=lambda s: int(s.split(".")[0]))
    kp = read_keypoints({"c": ALPHAPOSE}, frontend="alphapose", max_people=1)
    assert kp.layout == "halpe26" and kp.frame_images["c"] == tuple(order)
    assert order[9:11] == ["9.jpg", "10.jpg"]
    assert _max_diff(kp, [_expected_pick(by_image[i]) for i in order]) == 0.0
    t = order.index("144.jpg")
    best = max(by_image["144.jpg"], key=lambda r: r["score"])
    x, y, w, h = best["box"]
    assert np.abs(kp.boxes[0, t, 0] - [x, y, x + w, y + h]).max() <= 1e-9


def _import(argv, capsys):
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


def test_alphapose_through_the_import_command(tmp_path, capsys):
    out = tmp_path / "s"
    code, err = _import(["import", "alphapose", str(ALPHAPOSE), "--calibration", str(CALIB), "--camera", "int_cam01_img",
                         "--out", str(out)], capsys)
    assert code == 0, err
    from trophies_graph.session import Session

    s = Session.load(out)
    assert s.n_frames == 13 and s.layout == "halpe26"
    assert s.info["frame_images"]["int_cam01_img"][-1] == "144.jpg"


MALFORMED = {
    "truncated": lambda t: t[: len(t) // 2],
    "an object": lambda t: json.dumps({"results": json.loads(t)}),
    "list of numbers": lambda t: "[1, 2, 3]",
    "a record without image_id": lambda t: json.dumps(json.loads(t)[:2] + [{"keypoints": [1] * 78}]),
    "image_id null": lambda t: json.dumps([dict(r, image_id=None) for r in json.loads(t)]),
    "image_id a list": lambda t: json.dumps([dict(r, image_id=[1]) for r in json.loads(t)]),
    "names without numbers": lambda t: json.dumps([dict(r, image_id="frame.jpg") if i == 0 else r
                                                    for i, r in enumerate(json.loads(t))]),
    "two names with one number": lambda t: json.dumps([dict(r, image_id="x1.jpg") if i == 0 else
                                                        (dict(r, image_id="y1.jpg") if i == 1 else r)
                                                        for i, r in enumerate(json.loads(t))]),
    "keypoints too short": lambda t: json.dumps([dict(r, keypoints=r["keypoints"][:-3]) for r in json.loads(t)]),
    "keypoints strings": lambda t: json.dumps([dict(r, keypoints=["a"] * 78) for r in json.loads(t)]),
    "keypoints null": lambda t: json.dumps([dict(r, keypoints=None) for r in json.loads(t)]),
    "keypoints ragged": lambda t: json.dumps([dict(r, keypoints=[[1, 2], [3]]) for r in json.loads(t)]),
    "score a string": lambda t: json.dumps([dict(r, score="high") for r in json.loads(t)]),
    "score a list": lambda t: json.dumps([dict(r, score=[1, 2]) for r in json.loads(t)]),
    "box of three": lambda t: json.dumps([dict(r, box=r["box"][:3]) for r in json.loads(t)]),
    "box strings": lambda t: json.dumps([dict(r, box=["a", "b", "c", "d"]) for r in json.loads(t)]),
    "idx a dict": lambda t: json.dumps([dict(r, idx={"a": 1}) for r in json.loads(t)]),
    "idx a string": lambda t: json.dumps([dict(r, idx="7") for r in json.loads(t)]),
    "idx 1.5": lambda t: json.dumps([dict(r, idx=1.5) for r in json.loads(t)]),
    "empty list": lambda t: "[]",
    "record a list": lambda t: json.dumps([list(json.loads(t)[0].values())]),
}


@pytest.mark.parametrize("variant", sorted(MALFORMED))
def test_malformed_alphapose_variants_are_named_errors_not_tracebacks(variant, tmp_path, capsys):
    p = tmp_path / "alphapose-results.json"
    p.write_text(MALFORMED[variant](ALPHAPOSE.read_text()))
    code, err = _import(["import", "alphapose", str(p), "--calibration", str(CALIB), "--camera", "int_cam01_img",
                         "--out", str(tmp_path / "s")], capsys)
    assert code == 2 and "alphapose" in err and "error:" in err, err
    assert "fix:" in err, err


def test_alphapose_scalar_idx_is_a_track_id_and_list_idx_is_not():
    recs = json.loads(ALPHAPOSE.read_text())
    seen = set()
    tracked = []
    for r in recs:  # the first person of each image is track 7, a second one track 8
        tracked.append(dict(r, idx=8 if r["image_id"] in seen else 7))
        seen.add(r["image_id"])
    kp = read_keypoints({"c": tracked}, layout="halpe26")
    assert kp.people == ("7", "8")
    with pytest.raises(FrontendError, match="none has a track id"):
        read_keypoints({"c": recs}, layout="halpe26")  # [0.0] lists: pose-NMS box indices, no identity


def test_single_openpose_file_and_its_folder_reader():
    doc = json.loads(OPENPOSE.read_text())
    people = [np.array(p["pose_keypoints_2d"], float).reshape(25, 3) for p in doc["people"]]
    kp = read_keypoints({"c": OPENPOSE}, layout="body25b", frontend="openpose", max_people=1)
    assert kp.n_frames == 1
    assert _max_diff(kp, [_expected_pick([{"keypoints": p.ravel().tolist()} for p in people])]) == 0.0
    dets = read_openpose_folders([OPENPOSE], "body25b")
    assert dets.n_frames == 1 and dets.camera_names == ("cam01.0001",)
    for p, mine in zip(people, dets.keypoints[0, 0]):
        ok = p[:, 2] > 0
        assert np.abs(mine[ok] - p[ok]).max() == 0.0 and np.isnan(mine[~ok]).all()


def test_mmpose_inferencer_files_as_its_writer_writes_them(tmp_path):
    """No real inferencer output file was found in a public repository; these are written as
    ``BaseMMPoseInferencer.postprocess`` / ``split_instances`` write them (values from the real
    COCO file so that they can be compared)."""
    doc, by_image = _records_by_image(COCO4)
    order = [im["id"] for im in doc["images"]]
    folder = tmp_path / "predictions"
    folder.mkdir()
    video = []
    for t, img in enumerate(order):
        insts = []
        for r in by_image[img]:
            k = np.array(r["keypoints"], float).reshape(17, 3)
            x, y, w, h = r["bbox"]
            insts.append({"keypoints": k[:, :2].tolist(), "keypoint_scores": k[:, 2].tolist(),
                          "bbox": [[x, y, x + w, y + h]], "bbox_score": 0.5 + 0.01 * len(insts)})
        (folder / f"{img:012d}.json").write_text(json.dumps(insts, indent=2))
        video.append({"frame_id": t, "instances": insts})
    (tmp_path / "video.json").write_text(json.dumps(video))
    per_image = read_keypoints({"c": folder}, layout="auto", max_people=1)
    per_video = read_keypoints({"c": tmp_path / "video.json"}, layout="auto", max_people=1)
    one = read_keypoints({"c": folder / f"{order[1]:012d}.json"}, layout="coco17", max_people=1)
    assert per_image.n_frames == per_video.n_frames == 4 and one.n_frames == 1
    assert np.array_equal(per_image.uv, per_video.uv, equal_nan=True)
    assert np.array_equal(one.uv[0, 0], per_image.uv[0, 1], equal_nan=True)
    # the highest bbox_score (the last instance of each image) is the pick
    last_valid = [[k for k in (np.array(r["keypoints"], float).reshape(17, 3) for r in by_image[i])
                   if (k[:, 2] > 0).any()][-1] for i in order]
    assert _max_diff(per_image, last_valid) == 0.0


def test_pick_detection_prefers_the_detectors_score():
    scores = np.array([[0.9, 0.9], [0.5, 0.5]])
    assert pick_detection(scores, np.array([0.2, 0.8]), np.array([True, True])) == 1
    assert pick_detection(scores, np.array([np.nan, 0.8]), np.array([True, True])) == 0
    assert pick_detection(scores, np.array([0.8, 0.8]), np.array([True, True])) == 0
    assert pick_detection(scores, np.array([0.2, 0.8]), np.array([True, False])) == 0
    assert pick_detection(scores, np.array([0.2, 0.8]), np.array([False, False])) is None


# ====================================================================== trajectories
def _quat_to_matrix(q):
    x, y, z, w = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], 1)


def test_tum_trajectory_equals_an_independent_parse():
    rows = np.array([[float(v) for v in ln.split()] for ln in TUM.read_text().splitlines()
                     if ln.strip() and not ln.startswith("#")])
    tm = np.round((rows[:, 0] - rows[0, 0]) / 0.05) * 0.05
    tr = read_trajectory(TUM, camera="c", times=tm, n_frames=len(rows), time_offset="first")
    M = tr.poses.w_T_c
    assert np.abs(M[:, :3, 3] - rows[:, 1:4]).max() == 0.0
    assert np.abs(M[:, :3, :3] - _quat_to_matrix(rows[:, 4:8])).max() <= 1e-12
    assert tr.poses.frames is None  # one pose per frame


def test_tum_duplicate_timestamps_are_named(tmp_path):
    lines = TUM.read_text().splitlines()
    p = tmp_path / "dup.txt"
    p.write_text("\n".join(lines[:6] + [lines[5]] + lines[6:]) + "\n")
    with pytest.raises(FrontendError, match=r"duplicate timestamps at rows 4 and 5"):
        read_trajectory(p, camera="c", n_frames=31)


def test_kitti_poses_equal_an_independent_parse_and_nan_poses_are_dropped():
    raw = np.array([[float(v) for v in ln.split()] for ln in KITTI.read_text().splitlines()])
    ok = np.isfinite(raw).all(axis=1)
    assert ok.sum() == 7 and not ok[7:].any()
    tr = read_trajectory(KITTI, camera="c")
    M = tr.poses.w_T_c
    A = raw[ok].reshape(-1, 3, 4)
    U, _, Vt = np.linalg.svd(A[:, :, :3])
    assert np.array_equal(tr.poses.frames, np.flatnonzero(ok))
    assert np.abs(M[:, :3, 3] - A[:, :, 3]).max() == 0.0
    assert np.abs(M[:, :3, :3] - U @ Vt).max() <= 1e-12
    assert np.abs(M[:, :3, :3] - A[:, :, :3]).max() < 5e-4  # the file's own drift from a rotation


# ====================================================================== IMU
def _euroc_independent():
    with open(EUROC, newline="") as f:
        rows = list(csv.reader(f))
    header, data = rows[0], np.array([[float(v) for v in r] for r in rows[1:]])
    assert header[4].startswith("a_RS_S_x")
    return header, data[:, 0] * 1e-9, data[:, 4:7]


def test_euroc_imu_csv_by_column_names_and_units():
    header, t, acc = _euroc_independent()
    tab = read_imu_table(EUROC)
    assert tab.units_known and tab.columns[1] == header[4]
    assert np.abs(tab.xyz - acc).max() == 0.0 and np.abs(tab.timestamps - t).max() == 0.0
    g = read_gravity(EUROC, camera="c")
    down = -acc / np.linalg.norm(acc, axis=1, keepdims=True)
    m = down.mean(0)
    assert np.abs(g.gravity - m / np.linalg.norm(m)).max() <= 1e-12
    moving = read_gravity(EUROC, camera="c", static=False, n_frames=4, times=np.arange(4) * 0.05, time_offset="first")
    assert np.isfinite(moving.gravity).all()


def _write_csv(path, header, cols):
    with open(path, "w", newline="") as f:
        w = csv.writer(f, quoting=csv.QUOTE_NONNUMERIC if header[0].startswith("Time (") else csv.QUOTE_MINIMAL)
        w.writerow(header)
        for r in cols:
            w.writerow([repr(float(v)) if not isinstance(v, str) else v for v in r])


def test_phone_app_headers_map_by_name_in_any_column_order(tmp_path):
    """The EuRoC readings re-written under the headers phyphox and Sensor Logger export (header
    texts from the apps' documentation; no permissively licensed real export was found)."""
    _, t, acc = _euroc_independent()
    ref = read_gravity(EUROC, camera="c").gravity
    phy = tmp_path / "Raw Data.csv"
    _write_csv(phy, ["Time (s)", "Acceleration x (m/s^2)", "Acceleration y (m/s^2)", "Acceleration z (m/s^2)",
                     "Absolute acceleration (m/s^2)"],
               np.column_stack([t - t[0], acc, np.linalg.norm(acc, axis=1)]))
    sl = tmp_path / "TotalAcceleration.csv"
    _write_csv(sl, ["time", "seconds_elapsed", "z", "y", "x"],
               np.column_stack([(t * 1e9).astype(np.int64), t - t[0], acc[:, 2], acc[:, 1], acc[:, 0]]))
    for p in (phy, sl):
        tab = read_imu_table(p)
        assert np.abs(tab.xyz - acc).max() <= 1e-12 and np.abs(tab.timestamps - (t - t[0])).max() <= 1e-9
        assert np.abs(read_gravity(p, camera="c").gravity - ref).max() <= 1e-12
    g = tmp_path / "Gravity.csv"
    _write_csv(g, ["time", "seconds_elapsed", "z", "y", "x"],
               np.column_stack([(t * 1e9).astype(np.int64), t - t[0], -acc[:, 2], -acc[:, 1], -acc[:, 0]]))
    assert np.abs(read_gravity(g, camera="c", convention="gravity").gravity - ref).max() <= 1e-12


def test_imu_csvs_that_cannot_be_read_as_gravity_are_named(tmp_path):
    _, t, acc = _euroc_independent()
    lin = tmp_path / "lin.csv"
    _write_csv(lin, ["Time (s)", "Linear Acceleration x (m/s^2)", "Linear Acceleration y (m/s^2)",
                     "Linear Acceleration z (m/s^2)"], np.column_stack([t, acc * 0.01]))
    with pytest.raises(FrontendError, match="linear acceleration"):
        read_gravity(lin, camera="c")
    user = tmp_path / "Accelerometer.csv"
    _write_csv(user, ["time", "seconds_elapsed", "z", "y", "x"], np.column_stack([t * 1e9, t, acc[:, ::-1] * 0.01]))
    with pytest.raises(FrontendError, match="gravity removed"):
        read_gravity(user, camera="c")
    odd = tmp_path / "odd.csv"
    _write_csv(odd, ["stamp", "u", "v", "w"], np.column_stack([t, acc]))
    with pytest.raises(FrontendError, match=r"columns cannot be identified.*'u', 'v', 'w'"):
        read_gravity(odd, camera="c")
    assert np.abs(read_gravity(odd, camera="c", columns=("stamp", "u", "v", "w")).gravity
                  - read_gravity(EUROC, camera="c").gravity).max() <= 1e-12
    dup = tmp_path / "dup.csv"
    lines = EUROC.read_text().splitlines()
    dup.write_text("\n".join(lines[:4] + [lines[3]] + lines[4:]) + "\n")
    with pytest.raises(FrontendError, match="duplicate timestamps at rows 2 and 3"):
        read_gravity(dup, camera="c", static=False, n_frames=3, times=np.arange(3) * 0.05, time_offset="first")


def test_imu_through_the_import_command(tmp_path, capsys):
    base = tmp_path / "base"
    assert _import(["import", "coco", str(COCO4), "--calibration", str(CALIB), "--camera", "int_cam01_img",
                    "--out", str(base)], capsys)[0] == 0
    imu = tmp_path / "imu"
    code, err = _import(["import", "imu", str(EUROC), "--base", str(base), "--camera", "int_cam01_img", "--out", str(imu)],
                        capsys)
    assert code == 0, err
    code, err = _import(["import", "imu", str(EUROC), "--base", str(base), "--camera", "int_cam01_img", "--columns", "a,b",
                         "--out", str(imu)], capsys)
    assert code == 2 and "columns" in err


# ====================================================================== writers without a real file
def test_cut3r_output_folder_as_its_demo_writes_it(tmp_path):
    """CUT3R ``demo.py``: depth/, conf/, camera/<i>.npz (pose, intrinsics); points rebuilt in the
    camera frame must reproject to their own grid pixels."""
    rng = np.random.default_rng(0)
    for sub in ("depth", "conf", "camera"):
        (tmp_path / sub).mkdir()
    K = np.array([[400.0, 0, 256], [0, 400.0, 192], [0, 0, 1]])
    for i in range(2):
        np.save(tmp_path / "depth" / f"{i:06d}.npy", rng.uniform(1, 3, (384, 512)).astype(np.float32))
        np.save(tmp_path / "conf" / f"{i:06d}.npy", np.full((384, 512), 3.0, np.float32))
        T = np.eye(4)
        T[0, 3] = 0.1 * i
        np.savez(tmp_path / "camera" / f"{i:06d}.npz", pose=T, intrinsics=K)
    pm = read_pointmaps(tmp_path, views=[("c", 0), ("c", 1)], frontend="cut3r", original_size=(1024, 768), size=512,
                        static=False)
    P = pm.depth[0].values[1]
    z = np.load(tmp_path / "depth" / "000001.npy").astype(np.float64)
    assert np.abs(P[..., 2] - z).max() == 0.0
    u = K[0, 0] * P[..., 0] / P[..., 2] + K[0, 2]
    assert np.abs(u - np.arange(512)[None, :]).max() <= 1e-9
    assert np.abs(pm.poses["c"].w_T_c[1, 0, 3] - 0.1) <= 1e-12


def test_droid_torch_saved_reconstruction(tmp_path):
    """DROID-SLAM ``demo.py`` ``save_reconstruction`` (torch.save of tstamps, poses world → camera)."""
    torch = pytest.importorskip("torch")
    rows = np.array([[float(v) for v in ln.split()] for ln in TUM.read_text().splitlines()
                     if ln.strip() and not ln.startswith("#")])[:5]
    M = np.tile(np.eye(4), (5, 1, 1))
    M[:, :3, :3] = _quat_to_matrix(rows[:, 4:8])
    M[:, :3, 3] = rows[:, 1:4]
    W = np.linalg.inv(M)  # world → camera, as DROID stores video.poses
    from scipy.spatial.transform import Rotation

    poses = np.column_stack([W[:, :3, 3], Rotation.from_matrix(W[:, :3, :3]).as_quat()])
    p = tmp_path / "recon.pth"
    torch.save({"tstamps": torch.tensor([0.0, 3, 6, 9, 12]), "poses": torch.tensor(poses)}, p)
    tr = read_trajectory(p, camera="c", n_frames=20)
    assert np.array_equal(tr.poses.frames, [0, 3, 6, 9, 12])
    assert np.abs(tr.poses.w_T_c - M).max() <= 1e-12

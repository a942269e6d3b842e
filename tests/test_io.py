"""trophies_graph.io: OpenPose JSON, Pose2Sim/anipose TOML, Qualisys .qca.txt, TRC, SMPL export.

Real-data checks use the vendored Pose2Sim demo (tests/data/pose2sim_demo, BSD-3-Clause).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from trophies_graph.body.layouts import LAYOUTS
from trophies_graph.camera import Intrinsics, project
from trophies_graph.errors import InputError
from trophies_graph.estimate import Estimate, PersonTrack
from trophies_graph.geometry import exp_so3
from trophies_graph.io import (
    Calibration,
    check_image_size,
    check_same_cameras,
    export_smpl_params,
    load_smpl_params,
    match_cameras,
    read_calibration,
    read_calibration_toml,
    read_openpose_folders,
    read_openpose_json,
    read_pose2sim_trial,
    read_qca,
    read_trc,
    smpl_to_w_T_root,
    to_session,
    w_T_root_to_smpl,
    write_calibration_toml,
    write_trc,
)

DEMO = Path(__file__).parent / "data" / "pose2sim_demo"
CALIB = DEMO / "calibration"
TRIAL = DEMO / "S00_P00_SingleParticipant" / "S00_P00_T01_BalancingTrial"
FOLDERS = [TRIAL / "pose" / f"cam0{i}_json" for i in range(1, 5)]
TRC = TRIAL / "pose-3d" / "S00_P00_T01_BalancingTrial_0-100.trc"

# Pose2Sim TRC marker names → canonical keypoint names (BODY_25B subset, no eyes / ears).
TRC_TO_CANONICAL = {
    "RHip": "right_hip", "RKnee": "right_knee", "RAnkle": "right_ankle", "RBigToe": "right_big_toe",
    "RSmallToe": "right_small_toe", "RHeel": "right_heel", "LHip": "left_hip", "LKnee": "left_knee",
    "LAnkle": "left_ankle", "LBigToe": "left_big_toe", "LSmallToe": "left_small_toe", "LHeel": "left_heel",
    "Neck": "neck", "Head": "head_top", "Nose": "nose", "RShoulder": "right_shoulder", "RElbow": "right_elbow",
    "RWrist": "right_wrist", "LShoulder": "left_shoulder", "LElbow": "left_elbow", "LWrist": "left_wrist",
}


def rot_angle(Ra, Rb) -> float:
    """Angle (rad) of Raᵀ Rb, accurate near 0 (via the skew part)."""
    D = Ra.T @ Rb
    s = 0.5 * np.linalg.norm([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]])
    return float(np.arctan2(s, 0.5 * (np.trace(D) - 1.0)))


@pytest.fixture(scope="module")
def dets():
    return read_openpose_folders(FOLDERS, "body25b")


# ====================================================================== vendored data
def test_vendored_data_matches_manifest_and_keeps_licence():
    assert (DEMO / "LICENSE_pose2sim_BSD-3-Clause.txt").is_file()
    assert (DEMO / "README_source.txt").is_file()
    lines = (DEMO / "MANIFEST.sha256").read_text().splitlines()
    assert len(lines) > 400
    for ln in lines:
        digest, rel = ln.split("  ", 1)
        f = DEMO / rel
        assert f.is_file(), rel
        if f.suffix != ".json":  # 400 JSON: checking a few is enough
            assert hashlib.sha256(f.read_bytes()).hexdigest() == digest, rel
    for i in range(1, 5):
        assert len(list((TRIAL / "pose" / f"cam0{i}_json").glob("*.json"))) == 100
        assert (DEMO / "videos_single_person" / f"cam0{i}.mp4").stat().st_size > 100_000


# ====================================================================== OpenPose
def test_read_openpose_real_detections(dets):
    assert dets.camera_names == ("cam01", "cam02", "cam03", "cam04")
    C, T, P, K, _ = dets.keypoints.shape
    assert (C, T, K) == (4, 100, 25) and P == 3
    # cam01 sees a bystander (one frame has 3 people), cam02 two people, cam03 / cam04 one.
    assert dets.n_people.sum(axis=1).tolist() == [201, 200, 100, 100]
    assert dets.frame_numbers.tolist() == list(range(100))
    kp = dets.keypoints
    used = np.arange(P)[None, None, :] < dets.n_people[..., None]
    assert np.isnan(kp[~used]).all()
    c = kp[..., 2]
    assert (c[np.isfinite(c)] > 0).all()  # c = 0 was read as missing
    assert np.isnan(kp[..., :2]).any(axis=-1).tolist() == np.isnan(c).tolist()
    # first person of cam01 frame 0 as in the file
    raw = json.loads((FOLDERS[0] / "cam01.0000.json").read_text())["people"][0]["pose_keypoints_2d"]
    np.testing.assert_allclose(kp[0, 0, 0, 0], raw[:3])


def _write_frames(folder: Path, frames: list[list[list[float]]], name: str = "cam"):
    folder.mkdir(parents=True, exist_ok=True)
    for t, people in enumerate(frames):
        doc = {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": p} for p in people]}
        (folder / f"{name}.{t:04d}.json").write_text(json.dumps(doc))


def _person(K, rng, scale=1.0, zero=()):
    a = np.column_stack([rng.uniform(10, 500, K), rng.uniform(10, 900, K), rng.uniform(0.2, 0.9, K) * scale])
    a[list(zero)] = 0.0
    return a.ravel().tolist()


@pytest.mark.parametrize("layout", ["body25", "body25b", "coco18"])
def test_openpose_several_people_empty_frames_and_dropped_entries(tmp_path, layout):
    K = len(LAYOUTS[layout])
    rng = np.random.default_rng(0)
    a, b = _person(K, rng, zero=(1, 3)), _person(K, rng, scale=0.5)
    frames0 = [[a, b], [], [[0.0] * (3 * K), a], [[]]]  # two people; no one; all-zero dropped; empty entry
    frames1 = [[b], [a, b, a], [b], []]
    _write_frames(tmp_path / "c1_json", frames0, "c1")
    _write_frames(tmp_path / "c2_json", frames1, "c2")
    d = read_openpose_folders([tmp_path / "c1_json", tmp_path / "c2_json"], layout)
    assert d.camera_names == ("c1", "c2")
    assert d.keypoints.shape == (2, 4, 3, K, 3)
    assert d.n_people.tolist() == [[2, 0, 1, 0], [1, 3, 1, 0]]
    A = np.array(a).reshape(K, 3)
    got = d.keypoints[0, 0, 0]
    assert np.isnan(got[[1, 3]]).all()  # c = 0 → missing
    keep = [k for k in range(K) if k not in (1, 3)]
    np.testing.assert_array_equal(got[keep], A[keep])
    np.testing.assert_array_equal(d.keypoints[0, 2, 0][keep], A[keep])  # all-zero entry dropped, a moves up
    assert np.isnan(d.keypoints[0, 1]).all() and np.isnan(d.keypoints[1, 3]).all()
    # selection: b has half the confidence of a
    assert d.select("best").tolist() == [[0, -1, 0, -1], [0, 0, 0, -1]]
    assert d.select(1).tolist() == [[1, -1, -1, -1], [-1, 1, -1, -1]]
    with pytest.raises(InputError, match="index or 'best'"):
        d.select("tallest")


def test_openpose_corrupt_and_truncated_json_name_the_file(tmp_path):
    rng = np.random.default_rng(1)
    _write_frames(tmp_path / "a", [[_person(25, rng)]] * 3)
    bad = tmp_path / "a" / "cam.0001.json"
    text = bad.read_text()
    bad.write_text(text[: len(text) // 2])
    with pytest.raises(InputError, match=r"cam\.0001\.json: truncated OpenPose JSON"):
        read_openpose_folders([tmp_path / "a"])
    bad.write_text("{people: oops}")
    with pytest.raises(InputError, match=r"cam\.0001\.json: corrupt OpenPose JSON"):
        read_openpose_folders([tmp_path / "a"])
    bad.write_text(json.dumps({"version": 1.3}))
    with pytest.raises(InputError, match=r"cam\.0001\.json: not an OpenPose JSON \(no 'people' list\)"):
        read_openpose_json(bad)


def test_openpose_wrong_keypoint_count_for_layout(tmp_path):
    rng = np.random.default_rng(2)
    _write_frames(tmp_path / "a", [[_person(18, rng)]])
    with pytest.raises(InputError, match=r"cam\.0000\.json: people\[0\]\.pose_keypoints_2d has 54 values, "
                                         r"layout 'body25b' needs 75.*looks like coco18"):
        read_openpose_folders([tmp_path / "a"], "body25b")
    assert read_openpose_folders([tmp_path / "a"], "coco18").keypoints.shape == (1, 1, 1, 18, 3)
    with pytest.raises(InputError, match="unknown OpenPose layout 'mediapipe33'"):
        read_openpose_folders([tmp_path / "a"], "mediapipe33")


def test_openpose_frame_count_mismatch_and_missing_folder(tmp_path):
    rng = np.random.default_rng(3)
    _write_frames(tmp_path / "a", [[_person(25, rng)]] * 3)
    _write_frames(tmp_path / "b", [[_person(25, rng)]] * 2)
    with pytest.raises(InputError, match=r"frame counts differ between cameras: .*a \(3\), .*b \(2\)"):
        read_openpose_folders([tmp_path / "a", tmp_path / "b"])
    d = read_openpose_folders([tmp_path / "a", tmp_path / "b"], frames=slice(0, 2))
    assert d.n_frames == 2
    with pytest.raises(InputError, match=r"nope: no such OpenPose JSON folder"):
        read_openpose_folders([tmp_path / "a", tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"empty: no \*\.json files"):
        read_openpose_folders([tmp_path / "empty"])


def test_to_session_real_data(dets):
    calib = read_calibration_toml(CALIB / "Calib_scene.toml")
    s = to_session(dets, calib, fps=60.0)
    assert s.camera_names == dets.camera_names and s.layout == "body25b"
    assert s.uv.shape == (4, 100, 1, 25, 2) and s.conf.shape == (4, 100, 1, 25)
    np.testing.assert_allclose(s.times[:2], [0.0, 1 / 60])
    # "best" (highest summed confidence) picks the participant in every view and frame except
    # cam01 frame 37, where OpenPose split the participant into two partial detections (12 and 14
    # keypoints) and the bystander at the left edge (22 keypoints) wins: why association is a later step.
    sel = dets.select("best")
    assert (sel[1:] == 0).all() and np.nonzero(sel[0] != 0)[0].tolist() == [37] and sel[0, 37] == 2
    np.testing.assert_array_equal(s.uv[0, :37, 0], dets.uv[0, :37, 0])
    np.testing.assert_array_equal(s.uv[0, 37, 0], dets.uv[0, 37, 2])
    w_T_c = np.stack([c.w_T_c for c in s.cameras])
    np.testing.assert_allclose(w_T_c, calib.w_T_c)


def test_to_session_camera_in_one_list_only_and_image_size(dets, tmp_path):
    calib = read_calibration_toml(CALIB / "Calib_scene.toml")
    three = read_openpose_folders(FOLDERS[:3])
    with pytest.raises(InputError, match=r"Calib_scene\.toml: calibration camera\(s\) \['int_cam04_img'\] "
                                         r"have no detections"):
        to_session(three, calib)
    with pytest.raises(InputError, match=r"Calib_scene\.toml: camera\(s\) \['cam04'\] of the detections not in "
                                         r"the calibration"):
        to_session(dets, calib.subset(calib.names[:3]))
    small = Calibration(calib.names, [Intrinsics(k.fx, k.fy, k.cx, k.cy, 1088, 1000, k.dist) for k in calib.intrinsics],
                        calib.w_T_c, "small.toml")
    with pytest.raises(InputError, match=r"cam0\d\.00\d\d\.json: keypoint \d+ at .* outside the 1088×1000 px "
                                         r"image .* image size disagrees with the calibration"):
        to_session(dets, small)


def test_read_pose2sim_trial():
    trial = read_pose2sim_trial(TRIAL, CALIB / "Calib.qca.txt")
    assert trial.detections.camera_names == trial.calibration.names == ("cam01", "cam02", "cam03", "cam04")
    assert [Path(p).name for p in trial.trc_files][0] == TRC.name and len(trial.trc_files) == 3
    with pytest.raises(InputError, match=r"pose2sim_demo: no 'pose' folder"):
        read_pose2sim_trial(DEMO, CALIB / "Calib_scene.toml")


# ====================================================================== calibration TOML
def test_toml_read_values():
    c = read_calibration_toml(CALIB / "Calib_scene.toml")
    assert c.names == ("int_cam01_img", "int_cam02_img", "int_cam03_img", "int_cam04_img")
    k = c.intrinsics[0]
    assert (k.width, k.height) == (1088, 1920)  # portrait
    assert k.fx == pytest.approx(1671.5012042021037) and k.cy == pytest.approx(933.0074897877159)
    assert k.dist[:4] == pytest.approx((-0.05310342256182765, 0.1510044676505964, -0.00011989435671705446,
                                        0.0006503403122568441))
    # x_c = R X + t  ⇔  centre = −Rᵀ t; every camera is above the floor (z-up world) and looks down a bit
    assert (c.centres[:, 2] > 1.0).all()
    assert (c.w_T_c[:, 2, 2] < 0).all()  # camera z axis points down (negative world z component)


def test_toml_extrinsics_agree_with_opencv_projection():
    """Our w_T_c + project() reproduce cv2.projectPoints with the file's rvec, tvec, K, dist."""
    import cv2
    import tomllib

    doc = tomllib.loads((CALIB / "Calib_scene.toml").read_text())
    c = read_calibration_toml(CALIB / "Calib_scene.toml")
    X = read_trc(TRC).points[::10].reshape(-1, 3)
    X = X[np.isfinite(X).all(axis=1)]
    for i, tab in enumerate(doc[n] for n in doc if n != "metadata"):
        ref, _ = cv2.projectPoints(X, np.array(tab["rotation"]), np.array(tab["translation"]),
                                   np.array(tab["matrix"]), np.array(tab["distortions"]))
        ours = project(c.intrinsics[i], c.w_T_c[i], X)
        assert ours.valid.all()
        np.testing.assert_allclose(ours.uv, ref[:, 0], atol=1e-6)


def test_toml_round_trip(tmp_path):
    for name in ("Calib_scene.toml", "Calib_qualisys.toml"):
        a = read_calibration_toml(CALIB / name)
        out = write_calibration_toml(tmp_path / name, a)
        b = read_calibration_toml(out)
        assert b.names == a.names and b.fisheye == a.fisheye
        for ka, kb in zip(a.intrinsics, b.intrinsics):
            assert ka == kb
        np.testing.assert_allclose(b.w_T_c, a.w_T_c, atol=1e-14)
    # with k3 and own table names
    a = Calibration(("left", "right"), [Intrinsics(900, 905, 320, 240, 640, 480, (0.1, -0.2, 1e-3, -2e-3, 0.05))] * 2,
                    np.stack([np.eye(4), np.eye(4)]))
    a.w_T_c[1, :3, :3] = exp_so3(np.array([0.3, -2.0, 1.0]))
    a.w_T_c[1, :3, 3] = [1.0, 2.0, 3.0]
    b = read_calibration_toml(write_calibration_toml(tmp_path / "k3.toml", a, table_names=["cam_1", "cam_2"]))
    assert b.names == ("left", "right") and b.intrinsics[0].dist == a.intrinsics[0].dist
    np.testing.assert_allclose(b.w_T_c, a.w_T_c, atol=1e-12)
    assert "[cam_1]" in (tmp_path / "k3.toml").read_text()


def test_toml_bad_inputs_name_the_file(tmp_path):
    text = (CALIB / "Calib_scene.toml").read_text()
    p = tmp_path / "noK.toml"
    p.write_text(text.replace('matrix = [ [ 1675.7080607483433', 'matrixx = [ [ 1675.7080607483433', 1))
    with pytest.raises(InputError, match=r"noK\.toml \[int_cam02_img\]: no intrinsics \(matrix missing\)"):
        read_calibration_toml(p)
    p = tmp_path / "nosize.toml"
    p.write_text(text.replace("size = [ 1088.0, 1920.0]", "", 1))
    with pytest.raises(InputError, match=r"nosize\.toml \[int_cam01_img\]: no intrinsics \(size missing\)"):
        read_calibration_toml(p)
    p = tmp_path / "nort.toml"
    p.write_text(text.replace("rotation = [ 0.78", "rot = [ 0.78", 1))
    with pytest.raises(InputError, match=r"nort\.toml \[int_cam03_img\]: no extrinsics \(rotation missing\)"):
        read_calibration_toml(p)
    p = tmp_path / "cut.toml"
    p.write_text(text[:300])
    with pytest.raises(InputError, match=r"cut\.toml: not a readable TOML calibration"):
        read_calibration_toml(p)
    p = tmp_path / "meta.toml"
    p.write_text("[metadata]\nadjusted = false\n")
    with pytest.raises(InputError, match=r"meta\.toml: no camera tables"):
        read_calibration_toml(p)
    p = tmp_path / "bad_k.toml"
    p.write_text(text.replace("matrix = [ [ 1671.5012042021037, 0.0, 564.6403499852015], ",
                              "matrix = [ ", 1))
    with pytest.raises(InputError, match=r"bad_k\.toml \[int_cam01_img\]: matrix has shape"):
        read_calibration_toml(p)
    with pytest.raises(InputError, match=r"missing\.toml: no such calibration file"):
        read_calibration(tmp_path / "missing.toml")


def test_cameras_and_sizes_agree_between_files(tmp_path):
    scene = read_calibration_toml(CALIB / "Calib_scene.toml")
    qual = read_calibration_toml(CALIB / "Calib_qualisys.toml")
    assert check_same_cameras(scene, qual) == [(0, 0), (1, 1), (2, 2), (3, 3)]  # by camera number
    with pytest.raises(InputError, match=r"cameras differ between .*Calib_scene\.toml and .*Calib_qualisys\.toml: "
                                         r"only in .*Calib_scene\.toml: \['int_cam04_img'\]"):
        check_same_cameras(scene, qual.subset(qual.names[:3]))
    text = (CALIB / "Calib_qualisys.toml").read_text()
    p = tmp_path / "landscape.toml"
    p.write_text(text.replace("size = [ 1088.0, 1920.0]", "size = [ 1920.0, 1088.0]", 2))
    with pytest.raises(InputError, match=r"image size of camera 'int_cam01_img' disagrees: 1088×1920 px in "
                                         r".*Calib_scene\.toml, 1920×1088 px in .*landscape\.toml"):
        check_same_cameras(scene, read_calibration_toml(p))
    check_image_size(scene, "int_cam03_img", 1088, 1920, "cam03.mp4")
    with pytest.raises(InputError, match=r"cam01\.mp4: image size 1080×1920 px disagrees with camera "
                                         r"'int_cam01_img' of .*Calib_scene\.toml \(1088×1920 px\)"):
        check_image_size(scene, "int_cam01_img", 1080, 1920, "cam01.mp4")
    with pytest.raises(InputError, match=r"calibration camera\(s\) \['int_cam03_img', 'int_cam04_img'\] have no"):
        match_cameras(scene, ["cam02", "cam01"])
    m = match_cameras(scene, ["cam02", "cam01"], allow_unused=True)
    assert m.names == ("cam02", "cam01")
    np.testing.assert_array_equal(m.w_T_c[0], scene.w_T_c[1])


# ====================================================================== Qualisys
def test_qualisys_agrees_with_pose2sim_conversion():
    q = read_qca(CALIB / "Calib.qca.txt")
    t = read_calibration_toml(CALIB / "Calib_qualisys.toml")
    assert q.names == t.names == ("cam_01", "cam_02", "cam_03", "cam_04")
    check_same_cameras(q, t)
    rot = [rot_angle(a[:3, :3], b[:3, :3]) for a, b in zip(q.w_T_c, t.w_T_c)]
    ctr = np.linalg.norm(q.centres - t.centres, axis=1)
    intr = max(np.abs(a.as_array() - b.as_array()).max() for a, b in zip(q.intrinsics, t.intrinsics))
    print(f"\nQualisys .qca.txt vs Calib_qualisys.toml: rotation max {max(rot):.2e} rad, "
          f"centre max {ctr.max():.2e} m, intrinsics max {intr:.2e} px")
    assert max(rot) < 1e-9 and ctr.max() < 1e-9 and intr < 1e-9
    # Qualisys' own distortion coefficients are 64× Pose2Sim's
    raw = read_qca(CALIB / "Calib.qca.txt", distortion_per_64=False)
    assert raw.intrinsics[0].dist[0] == pytest.approx(-0.046183)
    assert raw.intrinsics[0].dist[0] == pytest.approx(64 * q.intrinsics[0].dist[0])
    # binning halves the image and the intrinsics
    b2 = read_qca(CALIB / "Calib.qca.txt", binning_factor=2)
    assert (b2.intrinsics[0].width, b2.intrinsics[0].height) == (544, 960)
    assert b2.intrinsics[0].fx == pytest.approx(q.intrinsics[0].fx / 2)


def test_qualisys_bad_files(tmp_path):
    text = (CALIB / "Calib.qca.txt").read_text()
    p = tmp_path / "cut.qca.txt"
    p.write_text(text[:2000])
    with pytest.raises(InputError, match=r"cut\.qca\.txt: not a readable Qualisys"):
        read_qca(p)
    p = tmp_path / "noint.qca.txt"
    start = text.index("<intrinsic ")
    p.write_text(text[:start] + text[text.index("/>", start) + 2:])
    with pytest.raises(InputError, match=r"noint\.qca\.txt camera 'cam_01': no <intrinsic> element \(no intrinsics\)"):
        read_calibration(p)
    p = tmp_path / "nofocal.qca.txt"
    p.write_text(text.replace('focalLengthU="107118.695313"', 'focalLengthU="abc"'))
    with pytest.raises(InputError, match=r"nofocal\.qca\.txt camera 'cam_02': attribute intrinsic\.focalLengthU"):
        read_qca(p)


# ====================================================================== TRC
def test_trc_reprojects_into_openpose_detections(dets):
    trc = read_trc(TRC)
    assert trc.points.shape == (100, 21, 3) and trc.rate == 60.0 and trc.frames[0] == 1
    assert trc.names == tuple(TRC_TO_CANONICAL)
    # z-up world: the hips are ~0.9 m above the floor, the toes near it
    z = trc.points[..., 2]
    assert 0.8 < np.nanmedian(z[:, trc.index(["RHip", "LHip"])]) < 1.0
    assert abs(np.nanmedian(z[:, trc.index(["RBigToe", "LBigToe"])])) < 0.1
    kidx = [LAYOUTS["body25b"].index(TRC_TO_CANONICAL[n]) for n in trc.names]
    sel = dets.select("best")
    medians = {}
    for name in ("Calib_qualisys.toml", "Calib_scene.toml"):
        calib = match_cameras(read_calibration_toml(CALIB / name), dets.camera_names)
        errs = []
        for i in range(4):
            uv = project(calib.intrinsics[i], calib.w_T_c[i], trc.points.reshape(-1, 3)).uv.reshape(100, 21, 2)
            obs = dets.uv[i, np.arange(100), sel[i]][:, kidx]
            e = np.linalg.norm(uv - obs, axis=-1)
            errs.append(e[np.isfinite(e)])
        medians[name] = float(np.median(np.concatenate(errs)))
        medians[name + " per camera"] = [round(float(np.median(e)), 1) for e in errs]
    print(f"\nTRC → OpenPose median reprojection: {medians}")
    assert medians["Calib_qualisys.toml"] < 13.0  # Pose2Sim triangulated with this calibration
    assert medians["Calib_scene.toml"] < 20.0


def test_trc_write_read_round_trip(tmp_path):
    rng = np.random.default_rng(4)
    P = rng.normal(size=(7, 5, 3))
    P[2, 1] = np.nan
    names = ["a", "b", "c", "d", "e"]
    for y_up in (True, False):
        for units in ("m", "mm"):
            p = write_trc(tmp_path / f"x_{y_up}_{units}.trc", P, names, 30.0, y_up=y_up, units=units)
            r = read_trc(p, y_up=y_up)
            assert r.names == tuple(names) and r.rate == 30.0 and r.frames.tolist() == list(range(1, 8))
            np.testing.assert_allclose(r.times, np.arange(1, 8) / 30.0)
            np.testing.assert_allclose(r.points, P, rtol=1e-14, atol=1e-15)  # NaN in the same places
    # y-up file: TRC (X, Y, Z) = world (Y, Z, X)
    raw = read_trc(tmp_path / "x_True_m.trc", y_up=False)
    np.testing.assert_allclose(raw.points, P[..., [1, 2, 0]])
    # re-writing Pose2Sim's TRC gives the same numbers back
    trc = read_trc(TRC)
    again = read_trc(write_trc(tmp_path / "again.trc", trc.points, trc.names, trc.rate))
    np.testing.assert_array_equal(again.points, trc.points)


def test_trc_bad_files(tmp_path):
    lines = TRC.read_text().splitlines()
    p = tmp_path / "cut.trc"
    p.write_text("\n".join(lines[:50]) + "\n")
    with pytest.raises(InputError, match=r"cut\.trc: header says 100 frames, the file has 45 data rows"):
        read_trc(p)
    p = tmp_path / "short_row.trc"
    p.write_text("\n".join(lines[:10] + [lines[10].rsplit("\t", 3)[0]] + lines[11:]) + "\n")
    with pytest.raises(InputError, match=r"short_row\.trc: data row 6 \(line 11\) has 62 columns, expected 65"):
        read_trc(p)
    p = tmp_path / "not.trc"
    p.write_text("hello\n")
    with pytest.raises(InputError, match=r"not\.trc: not a TRC file"):
        read_trc(p)
    with pytest.raises(InputError, match=r"names\.trc: 2 marker names for 3 markers"):
        write_trc(tmp_path / "names.trc", np.zeros((2, 3, 3)), ["a", "b"], 60.0)


# ====================================================================== estimate export
def _estimate(T=6, rng=None):
    rng = rng or np.random.default_rng(5)
    w_T_root = np.tile(np.eye(4), (T, 1, 1))
    w_T_root[:, :3, :3] = exp_so3(rng.normal(size=(T, 3)))
    w_T_root[-1, :3, :3] = exp_so3(np.array([0.0, np.pi - 1e-4, 0.0]))  # near π
    w_T_root[:, :3, 3] = rng.normal(size=(T, 3))
    present = np.ones(T, bool)
    present[2] = False
    people = [PersonTrack(pid, "builtin", w_T_root, rng.normal(size=(T, 69)) * 0.2, rng.normal(size=10),
                          rng.normal(size=(T, 24, 3)), present) for pid in ("p0", "guest/1")]
    w_T_c = np.tile(np.eye(4), (T, 2, 1, 1))
    return Estimate(("cam01", "cam02"), w_T_c, np.ones(2, bool), people, np.arange(T) / 60.0)


def test_estimate_export_round_trip(tmp_path):
    est = _estimate()
    J0 = np.array([0.001, -0.2, 0.03])
    path = export_smpl_params(tmp_path / "out" / "smpl.npz", est, root_joints={"guest/1": J0})
    exp = load_smpl_params(path)
    assert exp.camera_names == est.camera_names
    np.testing.assert_array_equal(exp.times, est.times)
    for p, q in zip(est.people, exp.people):
        assert q.person_id == p.person_id and q.model == "builtin"
        ok = p.present
        np.testing.assert_array_equal(q.present, ok)
        assert np.isnan(q.global_orient[~ok]).all() and np.isnan(q.transl[~ok]).all()
        np.testing.assert_allclose(q.w_T_root()[ok], p.w_T_root[ok], atol=1e-12)
        np.testing.assert_array_equal(q.body_pose[ok], p.theta[ok])
        np.testing.assert_array_equal(q.betas, p.betas)
        np.testing.assert_array_equal(q.joints[ok], p.joints[ok])
    guest = exp.person("guest/1")
    np.testing.assert_allclose(guest.transl[0], est.people[1].w_T_root[0, :3, 3] - J0)  # transl = t − J_0
    np.testing.assert_allclose(np.linalg.norm(exp.person("p0").global_orient[-1]), np.pi - 1e-4, atol=1e-9)
    # deterministic bytes
    again = export_smpl_params(tmp_path / "again.npz", est, root_joints={"guest/1": J0})
    assert again.read_bytes() == path.read_bytes()


def test_smpl_root_conversion_and_bad_export_files(tmp_path):
    rng = np.random.default_rng(6)
    go, tr = rng.uniform(-1.5, 1.5, size=(4, 3)), rng.normal(size=(4, 3))  # |go| < π
    T = smpl_to_w_T_root(go, tr)
    np.testing.assert_allclose(T[:, :3, :3], exp_so3(go))
    np.testing.assert_allclose(T[:, :3, 3], tr)  # J_0 = 0 for our root-at-origin models
    go2, tr2 = w_T_root_to_smpl(T)
    np.testing.assert_allclose(go2, go, atol=1e-12)
    np.testing.assert_allclose(tr2, tr)
    est = _estimate()
    p = tmp_path / "plain.npz"
    est.save(p)
    with pytest.raises(InputError, match=r"plain\.npz: not an SMPL parameter export"):
        load_smpl_params(p)
    p = export_smpl_params(tmp_path / "x.npz", est)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(p.read_bytes()[:500])
    with pytest.raises(InputError, match=r"cut\.npz: SMPL parameter export is truncated or corrupt"):
        load_smpl_params(cut)
    with pytest.raises(InputError, match=r"root_joints for unknown people \['nobody'\]"):
        export_smpl_params(tmp_path / "y.npz", est, root_joints={"nobody": np.zeros(3)})


def test_estimate_info_with_arrays_round_trips(tmp_path):
    """An uncalibrated solve's info holds arrays (scene points, head offsets): save/load keeps them."""
    est = _estimate()
    rng = np.random.default_rng(8)
    est.info.update({"source_scales": {"dust3r": 1.25}, "scene_points": rng.normal(size=(7, 3)),
                     "head_camera": {"cam01": np.eye(4)}, "n": np.int64(3), "tags": ["a", np.float64(0.5)]})
    back = Estimate.load(est.save(tmp_path / "est.npz"))
    assert back.info["source_scales"] == {"dust3r": 1.25} and back.info["n"] == 3
    assert back.info["tags"] == ["a", 0.5]
    np.testing.assert_array_equal(back.info["scene_points"], est.info["scene_points"])
    np.testing.assert_array_equal(back.info["head_camera"]["cam01"], np.eye(4))

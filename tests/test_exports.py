"""Exports read back by independent readers: every format's markers / joints within 1 mm of the
estimate (TRC: our reader and the header layout OpenSim reads; C3D: ezc3d; SMPL: smplx on a model
file built here; BVH: pybvh; glTF: pygltflib and trimesh; rerun: rerun's own RRD reader; video:
OpenCV), and the bad inputs: estimate and session that do not belong together, existing
outputs, missing optional packages, unwritable folders, no partial file left behind."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import export_fixture as ef  # noqa: E402

from trophies_graph.body.kinematics import forward_kinematics  # noqa: E402
from trophies_graph.errors import InputError, MissingExtraError  # noqa: E402
from trophies_graph.io.bvh import Y_UP_FROM_WORLD as A  # noqa: E402
from trophies_graph.io.colors import person_color, person_color_bgr  # noqa: E402
from trophies_graph.io.exports import ExportError, write_exports  # noqa: E402

MM = 1e-3


@pytest.fixture
def take():
    """(estimate, session): a fresh copy per test (tests change the estimate)."""
    return ef.scene()


def _keypoints(est, session, h=0):
    from trophies_graph.body import load_model

    p = est.people[h]
    return forward_kinematics(load_model("builtin"), p.w_T_root, p.theta, p.betas, layout=session.layout).points


# ---------------------------------------------------------------------------------- TRC


def test_trc_header_layout_and_markers(take, tmp_path):
    est, session = take
    res = write_exports(est, session, ["trc"], tmp_path)
    path = tmp_path / "person0.trc"
    assert res.files == {"trc": [path]}
    lines = path.read_text().split("\n")
    T, K = est.n_frames, session.n_keypoints
    names = session.keypoint_names
    # the header OpenSim's TRC reader parses: 5 lines, tab separated
    assert lines[0].split("\t") == ["PathFileType", "4", "(X/Y/Z)", "person0.trc"]
    keys = lines[1].split("\t")
    assert keys == ["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
                    "OrigDataStartFrame", "OrigNumFrames"]
    hdr = dict(zip(keys, lines[2].split("\t")))
    assert float(hdr["DataRate"]) == 30.0 and int(hdr["NumFrames"]) == T and int(hdr["NumMarkers"]) == K
    assert hdr["Units"] == "m" and int(hdr["OrigDataStartFrame"]) == 1
    assert lines[3].split("\t")[:2] == ["Frame#", "Time"]
    assert lines[3].split("\t")[2:] == [x for n in names for x in (n, "", "")]
    assert lines[4].split("\t")[2:] == [f"{c}{k + 1}" for k in range(K) for c in "XYZ"]
    rows = [ln.split("\t") for ln in lines[5:] if ln]
    assert len(rows) == T and all(len(r) == 2 + 3 * K for r in rows)
    assert [int(r[0]) for r in rows] == list(range(1, T + 1))
    np.testing.assert_allclose([float(r[1]) for r in rows], est.times, atol=1e-12)
    # y up: TRC (X, Y, Z) = world (Y, Z, X)
    kp = _keypoints(est, session)
    np.testing.assert_allclose(np.array(rows[3][2:5], float), kp[3, 0, [1, 2, 0]], atol=1e-9)

    from trophies_graph.io.trc import read_trc

    back = read_trc(path)
    assert back.names == names and back.rate == 30.0
    assert np.abs(back.points - kp).max() < MM

    write_exports(est, session, ["trc"], tmp_path / "mm", units="mm")
    mm = (tmp_path / "mm" / "person0.trc").read_text().split("\n")
    assert mm[2].split("\t")[4] == "mm"
    np.testing.assert_allclose(np.array(mm[5].split("\t")[2:5], float), 1e3 * kp[0, 0, [1, 2, 0]], atol=1e-6)
    assert np.abs(read_trc(tmp_path / "mm" / "person0.trc").points - kp).max() < MM


def test_trc_without_session_uses_the_joints_and_blanks_absent_frames(take, tmp_path):
    est, _ = take
    est.people[0].present[[2, 5]] = False
    write_exports(est, None, ["trc"], tmp_path)
    from trophies_graph.io.trc import read_trc

    back = read_trc(tmp_path / "person0.trc")
    assert back.names[:3] == ("pelvis", "left_hip", "right_hip") and back.points.shape[1] == 24
    assert np.isnan(back.points[[2, 5]]).all() and np.isfinite(back.points[[0, 1, 3]]).all()
    ok = est.people[0].present
    assert np.abs(back.points[ok] - est.people[0].joints[ok]).max() < MM


# ---------------------------------------------------------------------------------- C3D


def test_c3d_read_by_ezc3d(take, tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    est, session = take
    est.people[0].present[4] = False
    write_exports(est, session, ["c3d"], tmp_path)
    c = ezc3d.c3d(str(tmp_path / "person0.c3d"))
    P = c["parameters"]["POINT"]
    assert P["RATE"]["value"][0] == 30.0 and P["UNITS"]["value"] == ["mm"]
    assert tuple(P["LABELS"]["value"]) == session.keypoint_names
    pts = np.transpose(c["data"]["points"][:3], (2, 1, 0)) / 1e3  # (T, K, 3) m, z up
    kp = _keypoints(est, session)
    assert pts.shape == kp.shape
    assert np.isnan(pts[4]).all()
    ok = np.arange(est.n_frames) != 4
    assert np.abs(pts[ok] - kp[ok]).max() < MM


# ---------------------------------------------------------------------------------- SMPL


def test_smpl_parameters_give_smplx_the_same_joints(tmp_path):
    torch = pytest.importorskip("torch")
    smplx = pytest.importorskip("smplx")
    import smpl_fixture as fx

    from trophies_graph.body.smpl import SMPLBody
    from trophies_graph.estimate import Estimate, PersonTrack
    from trophies_graph.geometry import exp_so3

    data = fx.make_model("smpl", seed=4, posedirs="zero")
    pkl = fx.write_model(data, tmp_path / "SMPL_NEUTRAL.pkl", "pkl")
    model = SMPLBody.from_file(pkl)
    rng = np.random.default_rng(5)
    T = 6
    roots = np.tile(np.eye(4), (T, 1, 1))
    roots[:, :3, :3] = exp_so3(rng.normal(size=(T, 3)))
    roots[:, :3, 3] = rng.normal(size=(T, 3))
    theta = rng.normal(size=(T, 69)) * 0.4
    betas = rng.normal(size=10)
    joints = forward_kinematics(model, roots, theta, betas).joints
    person = PersonTrack("ann", model.name, roots, theta, betas, joints, np.ones(T, bool))
    est = Estimate(("c0",), np.tile(np.eye(4), (T, 1, 1, 1)), np.ones(1, bool), [person], np.arange(T) / 25.0)
    with pytest.raises(InputError, match="pass that model file"):
        write_exports(est, None, ["smpl"], tmp_path / "out")
    write_exports(est, None, ["smpl"], tmp_path / "out", model=model)
    f = np.load(tmp_path / "out" / "ann_smpl.npz", allow_pickle=False)
    assert f["body_pose"].shape == (T, 69) and f["global_orient"].shape == (T, 3) and f["betas"].shape == (10,)
    assert float(f["fps"]) == 25.0 and str(f["world_up"]) == "z" and str(f["model"]) == model.name
    np.testing.assert_allclose(f["root_joint"], model.root_offset(betas), atol=1e-12)
    ref = smplx.SMPL(model_path=str(pkl), dtype=torch.float64)
    t = lambda a: torch.tensor(np.asarray(a), dtype=torch.float64)  # noqa: E731
    with torch.no_grad():
        out = ref(betas=t(np.tile(f["betas"], (T, 1))), global_orient=t(f["global_orient"]),
                  body_pose=t(f["body_pose"]), transl=t(f["transl"]))
    err = np.abs(out.joints.numpy()[:, :24] - joints).max()
    assert err < MM, err


def test_smpl_file_of_the_builtin_model(take, tmp_path):
    est, session = take
    write_exports(est, session, ["smpl"], tmp_path)
    f = np.load(tmp_path / "person0_smpl.npz", allow_pickle=False)
    p = est.people[0]
    np.testing.assert_allclose(f["joints"], p.joints, atol=1e-12)
    np.testing.assert_allclose(f["root_joint"], 0.0)
    from trophies_graph.io.estimate_export import smpl_to_w_T_root

    np.testing.assert_allclose(smpl_to_w_T_root(f["global_orient"], f["transl"]), p.w_T_root, atol=1e-9)
    np.testing.assert_allclose(f["body_pose"], p.theta, atol=1e-12)


# ---------------------------------------------------------------------------------- BVH


def test_bvh_read_by_pybvh(take, tmp_path):
    pybvh = pytest.importorskip("pybvh")
    est, session = take
    est.people[0].present[[0, 7]] = False  # absent frames hold the nearest estimated pose
    write_exports(est, session, ["bvh"], tmp_path)
    b = pybvh.read_bvh_file(str(tmp_path / "person0.bvh"), world_up="+y")
    assert b.frame_count == est.n_frames and abs(b.fps - 30.0) < 1e-6
    from trophies_graph.body.model import SMPL24_JOINTS

    names = [n.name for n in b.nodes if not n.is_end_site()]
    assert len(names) == 24 and set(names) == set(SMPL24_JOINTS)
    idx = [SMPL24_JOINTS.index(n) for n in names]
    held = np.arange(est.n_frames)
    held[0], held[7] = 1, 6
    ref = est.people[0].joints[held][:, idx] @ A.T  # BVH is y up: (x, z, −y)
    err = np.abs(b.joint_positions() - ref).max()
    assert err < MM, err


# ---------------------------------------------------------------------------------- glTF


def test_animated_glb_read_by_pygltflib_and_trimesh(take, tmp_path):
    pygltflib = pytest.importorskip("pygltflib")
    import trimesh

    from trophies_graph.body.model import SMPL24_JOINTS

    est, session = take
    write_exports(est, session, ["gltf"], tmp_path)
    path = tmp_path / "person0.glb"
    g = pygltflib.GLTF2().load(str(path))
    J, T = 24, est.n_frames
    assert len(g.nodes) == J + 2 and len(g.skins) == 1 and len(g.skins[0].joints) == J
    assert [g.nodes[i].name for i in g.skins[0].joints] == list(SMPL24_JOINTS)
    anim = g.animations[0]
    keys = ef.gltf_accessor(g, anim.samplers[0].input)[:, 0]
    assert len(keys) == T
    np.testing.assert_allclose(keys, est.times - est.times[0], atol=1e-6)
    assert len(anim.channels) == 2 + (J - 1)
    for t in (0, T // 2, T - 1):
        pos = ef.gltf_world_positions(g, t)
        P = np.array([pos[n] for n in SMPL24_JOINTS])
        err = np.abs(P - est.people[0].joints[t] @ A.T).max()  # glTF is y up: (x, z, −y)
        assert err < MM, (t, err)
    mesh = trimesh.load(str(path), force="scene")
    assert len(mesh.geometry) == 1 and next(iter(mesh.geometry.values())).vertices.shape[0] > 500


def test_scene_glb_at_a_frame(take, tmp_path):
    import trimesh

    from trophies_graph.body.model import SMPL24_JOINTS

    est, session = take
    t = 9
    res = write_exports(est, session, ["gltf-scene"], tmp_path, frame=t)
    assert any("drawn as capsules" in n for n in res.notes)
    sc = trimesh.load(str(tmp_path / "scene.glb"), force="scene")
    names = set(sc.geometry)
    assert {"person0/body", "floor", "scene_points"} <= names
    assert {f"camera/{c}" for c in est.camera_names} <= names
    world = {n: sc.graph[n][0] for n in sc.graph.nodes_geometry}

    def world_vertices(name):
        T4 = world[name]
        g = sc.geometry[name]
        v = np.asarray(g.vertices)
        return v @ T4[:3, :3].T + T4[:3, 3]

    J = est.people[0].joints[t]
    for j, name in enumerate(SMPL24_JOINTS):
        c = world_vertices(f"person0/joint/{name}").mean(axis=0) @ A  # back to z up
        assert np.linalg.norm(c - J[j]) < MM, name
    for i, cname in enumerate(est.camera_names):
        v = world_vertices(f"camera/{cname}") @ A
        assert np.min(np.linalg.norm(v - est.w_T_c[t, i, :3, 3], axis=1)) < MM  # the apex
    fl = world_vertices("floor") @ A
    np.testing.assert_allclose(fl @ est.floor[:3] + est.floor[3], 0.0, atol=1e-6)
    sp = world_vertices("scene_points") @ A
    np.testing.assert_allclose(np.sort(sp, axis=0), np.sort(est.info["scene_points"], axis=0), atol=1e-5)
    with pytest.raises(InputError, match="frame 99 out of range"):
        write_exports(est, session, ["gltf-scene"], tmp_path / "x", frame=99)
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_scene_glb_of_anny_is_its_mesh(tmp_path):
    pytest.importorskip("anny")
    import trimesh

    from trophies_graph.body import load_model
    from trophies_graph.body.model import upright_rotation
    from trophies_graph.estimate import Estimate, PersonTrack

    model = load_model("anny")
    T = 2
    roots = np.tile(np.eye(4), (T, 1, 1))
    roots[:, :3, :3] = upright_rotation(0.4)
    roots[:, :3, 3] = [0.2, -0.1, 0.95]
    theta = np.random.default_rng(0).normal(size=(T, 69)) * 0.2
    betas = np.full(6, 0.5)
    joints = forward_kinematics(model, roots, theta, betas).joints
    est = Estimate(("c0",), np.tile(np.eye(4), (T, 1, 1, 1)), np.ones(1, bool),
                   [PersonTrack("a", model.name, roots, theta, betas, joints, np.ones(T, bool))], np.arange(T) / 30.0)
    res = write_exports(est, None, ["gltf-scene"], tmp_path, frame=1, model=model)
    assert not any("capsules" in n for n in res.notes)
    sc = trimesh.load(str(tmp_path / "scene.glb"), force="scene")
    T4 = sc.graph["a/body"][0]
    v = (np.asarray(sc.geometry["a/body"].vertices) @ T4[:3, :3].T + T4[:3, 3]) @ A
    ref = model.anny_forward(roots[1:2], theta[1:2], betas)["vertices"][0]
    assert v.shape == ref.shape and np.abs(v - ref).max() < MM


# ---------------------------------------------------------------------------------- rerun


def _rrd_chunks(path):
    from rerun.chunk import RrdReader

    return RrdReader(str(path)).stream().to_chunks()


def test_rerun_recording_read_back(take, tmp_path):
    pytest.importorskip("rerun")
    est, session = take
    write_exports(est, session, ["rerun"], tmp_path)
    chunks = _rrd_chunks(tmp_path / "recording.rrd")
    ents: dict[str, list] = {}
    for c in chunks:
        ents.setdefault(c.entity_path, []).append(c)
    cams = est.camera_names
    expected = {"/world", "/world/floor", "/world/scene_points", "/world/people/person0/keypoints",
                "/world/people/person0/skeleton", "/world/people/person0/sigma"}
    expected |= {f"/world/cameras/{c}" for c in cams} | {f"/world/camera_sigma/{c}" for c in cams}
    expected |= {f"/world/cameras/{c}/{k}/person0" for c in cams for k in ("detections", "reprojection")}
    assert set(ents) - {"/__properties"} == expected
    T = est.n_frames
    for e in ("/world/people/person0/keypoints", "/world/people/person0/skeleton", "/world/people/person0/sigma",
              f"/world/cameras/{cams[0]}/reprojection/person0"):
        frames = set()
        for c in ents[e]:
            if "frame" in c.timeline_names:
                frames |= set(c.to_record_batch().column("frame").to_pylist())
        assert frames == set(range(T)), e
    kp = _keypoints(est, session)
    rows = [c.to_record_batch() for c in ents["/world/people/person0/keypoints"] if not c.is_static]
    batch = rows[0]
    pos = batch.column("Points3D:positions").to_pylist()
    fr = batch.column("frame").to_pylist()
    for f, p in zip(fr, pos):
        assert np.abs(np.array(p) - kp[f]).max() < MM
    static_kp = [c.to_record_batch() for c in ents["/world/people/person0/keypoints"] if c.is_static][0]
    col = static_kp.column("Points3D:colors").to_pylist()[0][0]
    assert col == int.from_bytes(bytes([*person_color(0), 255]), "big")


def test_rerun_with_videos_logs_their_frames(take, tmp_path):
    pytest.importorskip("rerun")
    est, session = ef.subset(*take, frames=range(6), cameras=["cam0", "cam1"])
    videos = _videos(tmp_path, session)
    write_exports(est, session, ["rerun"], tmp_path / "out", videos=videos)
    chunks = _rrd_chunks(tmp_path / "out" / "recording.rrd")
    imgs = [c for c in chunks if c.entity_path == "/world/cameras/cam1/image"]
    assert sum(c.num_rows for c in imgs) == 6
    blob = imgs[0].to_record_batch().column("EncodedImage:blob").to_pylist()[0][0]
    import cv2

    img = cv2.imdecode(np.frombuffer(bytes(blob), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (1080, 1920, 3) and abs(int(img[540, 100, 1]) - _video_level(0)) < 8


# ---------------------------------------------------------------------------------- video


def _video_level(t: int) -> int:
    return 60 + 10 * t


def _videos(tmp_path, session):
    """One mp4 per camera: frame t a flat grey of level 60 + 10 t (calibrated image size)."""
    import cv2

    paths = []
    for cam in session.cameras:
        k = cam.intrinsics
        p = tmp_path / f"in_{cam.name}.mp4"
        w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (k.width, k.height))
        for t in range(session.n_frames):
            w.write(np.full((k.height, k.width, 3), _video_level(t), np.uint8))
        w.release()
        paths.append(p)
    return paths


def _read_video(path):
    import cv2

    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    fps = cap.get(cv2.CAP_PROP_FPS)
    cap.release()
    return np.array(frames), fps


def _bone_midpoints(est, session, cam, t):
    from trophies_graph.body.model import SMPL24_PARENTS
    from trophies_graph.camera import project

    i = session.camera_index(cam)
    uv = project(session.cameras[i].intrinsics, est.w_T_c[t, i], est.people[0].joints[t]).uv
    return [0.5 * (uv[j] + uv[SMPL24_PARENTS[j]]) for j in (4, 5, 18, 19)]  # thighs and upper arms


def test_reprojection_videos_blank_and_on_the_videos(take, tmp_path):
    est, session = ef.subset(*take, frames=range(6), cameras=["cam0", "cam2"])
    res = write_exports(est, session, ["video"], tmp_path / "blank")
    assert [p.name for p in res.files["video"]] == ["cam0_reprojection.mp4", "cam2_reprojection.mp4"]
    frames, fps = _read_video(tmp_path / "blank" / "cam2_reprojection.mp4")
    assert frames.shape == (6, 1080, 1920, 3) and abs(fps - 30.0) < 1e-6
    from trophies_graph.io.reprojection import BLANK_LEVEL

    bgr = np.array(person_color_bgr(0))
    for t in (0, 5):
        for u, v in _bone_midpoints(est, session, "cam2", t):
            patch = frames[t, int(round(v)) - 1:int(round(v)) + 2, int(round(u)) - 1:int(round(u)) + 2]
            assert np.abs(patch.reshape(-1, 3).mean(axis=0) - bgr).max() < 45, (t, u, v)
    assert np.abs(frames[:, 1000:1070, 1700:1900].astype(int) - BLANK_LEVEL).mean() < 3  # background
    assert (frames[:, 10:50, 10:300] > 200).any(axis=-1).sum() > 200  # the error text

    videos = _videos(tmp_path, session)
    write_exports(est, session, ["video"], tmp_path / "on", videos=videos)
    frames, _ = _read_video(tmp_path / "on" / "cam0_reprojection.mp4")
    given, _ = _read_video(videos[0])
    assert len(frames) == 6
    for t in (0, 5):  # the background is the given video's frame t (re-encoded once more)
        bg = frames[t, 1000:1070, 1700:1900].astype(float)
        assert abs(bg.mean() - given[t, 1000:1070, 1700:1900].mean()) < 8
        assert abs(bg.mean() - frames[5 - t, 1000:1070, 1700:1900].mean()) > 30
        u, v = _bone_midpoints(est, session, "cam0", t)[0]
        patch = frames[t, int(round(v)) - 1:int(round(v)) + 2, int(round(u)) - 1:int(round(u)) + 2]
        assert np.abs(patch.reshape(-1, 3).mean(axis=0) - bgr).max() < 45


def test_frame_errors_are_median_pixel_distances(take):
    from trophies_graph.io.motion import prepare_people, project_track
    from trophies_graph.io.reprojection import frame_errors

    est, session = take
    people = prepare_people(est, session)
    m = people[0]
    i = 1
    proj = {0: project_track(session.cameras[i].intrinsics, est.w_T_c[:, i], m.keypoints)}
    err = frame_errors(session, i, people, proj)
    t = 3
    d = np.linalg.norm(session.uv[i, t, 0] - proj[0][0][t], axis=-1)
    assert err[t] == pytest.approx(np.nanmedian(d))


# ---------------------------------------------------------------------------------- bad input


def test_estimate_and_session_must_belong_together(take, tmp_path):
    est, session = take
    e2, s2 = ef.subset(est, session, cameras=["cam0", "cam1", "cam2"])
    with pytest.raises(InputError, match=r"cameras \['cam0', 'cam1', 'cam2', 'cam3'\] in the estimate"):
        write_exports(est, s2, ["trc"], tmp_path)
    e3, s3 = ef.subset(est, session, frames=range(10))
    with pytest.raises(InputError, match="24 frames in the estimate, 10 in the session"):
        write_exports(est, s3, ["trc"], tmp_path)
    renamed = ef.copy_estimate(est)
    renamed.people[0].person_id = "bob"
    with pytest.raises(InputError, match=r"people \['bob'\] in the estimate"):
        write_exports(renamed, session, ["trc"], tmp_path)
    shifted = ef.copy_estimate(est, times=est.times + 0.5)
    with pytest.raises(InputError, match="frame 0 is at 0.5 s in the estimate"):
        write_exports(shifted, session, ["trc"], tmp_path)
    assert not any(tmp_path.iterdir())


def test_model_must_reproduce_the_joints(take, tmp_path):
    est, session = take
    bad = ef.copy_estimate(est)
    bad.people[0].joints[5] += 0.01
    with pytest.raises(InputError, match="does not reproduce the estimate's joints"):
        write_exports(bad, session, ["bvh"], tmp_path)
    other = ef.copy_estimate(est)
    other.people[0].model = "anny"
    with pytest.raises(InputError, match="estimated with body model 'anny', not 'builtin'"):
        write_exports(other, session, ["bvh"], tmp_path, model="builtin")


def test_existing_outputs_are_refused_without_overwrite(take, tmp_path):
    est, session = take
    write_exports(est, session, ["trc", "smpl"], tmp_path)
    before = (tmp_path / "person0.trc").read_bytes()
    (tmp_path / "person0.trc").write_text("keep me")
    with pytest.raises(InputError, match=r"1 output file\(s\) exist: .*person0.trc.*--overwrite"):
        write_exports(est, session, ["bvh", "trc"], tmp_path)
    assert (tmp_path / "person0.trc").read_text() == "keep me" and not (tmp_path / "person0.bvh").exists()
    write_exports(est, session, ["trc"], tmp_path, overwrite=True)
    assert (tmp_path / "person0.trc").read_bytes() == before


def test_missing_extra_names_it_and_writes_nothing(take, tmp_path, monkeypatch):
    est, session = take
    monkeypatch.setitem(sys.modules, "ezc3d", None)  # as if not installed: import raises ImportError
    with pytest.raises(MissingExtraError, match=r"trophies-graph\[c3d\]"):
        write_exports(est, session, ["trc", "c3d"], tmp_path)
    monkeypatch.setitem(sys.modules, "rerun", None)
    with pytest.raises(MissingExtraError, match=r"trophies-graph\[rerun\]"):
        write_exports(est, session, ["rerun"], tmp_path)
    assert not any(tmp_path.iterdir())


def test_unwritable_folder_and_formats_needing_the_session(take, tmp_path):
    est, session = take
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ExportError, match="cannot create the export folder"):
        write_exports(est, session, ["trc"], blocker / "out")
    with pytest.raises(InputError, match="export video: needs the session"):
        write_exports(est, None, ["video"], tmp_path / "v")
    with pytest.raises(InputError, match="unknown format"):
        write_exports(est, session, ["fbx"], tmp_path / "v")


def test_a_failing_writer_leaves_no_partial_file(take, tmp_path):
    est, session = ef.subset(*take, frames=range(4), cameras=["cam0", "cam1"])
    videos = _videos(tmp_path, session)
    # one video too few: the rerun writer fails after it started writing the recording
    with pytest.raises(InputError, match="videos: 1 given, the session has 2 cameras"):
        write_exports(est, session, ["rerun"], tmp_path / "out", videos=videos[:1])
    assert list((tmp_path / "out").iterdir()) == []
    from trophies_graph.storage import atomic_path

    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "x.bin") as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("writer died")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["out"] + [p.name for p in videos])


# ---------------------------------------------------------------------------------- command line


def test_export_and_solve_export_commands(take, tmp_path, capsys):
    from trophies_graph.cli import main

    est, session = ef.subset(*take, frames=range(12))
    est.save(tmp_path / "estimate.npz")
    session.save(tmp_path / "session")
    out = tmp_path / "exports"
    assert main(["export", str(tmp_path / "estimate.npz"), "--session", str(tmp_path / "session"), "--format",
                 "trc", "bvh", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"wrote trc: {out / 'person0.trc'}" in text and (out / "person0.bvh").is_file()
    assert main(["export", str(tmp_path / "estimate.npz"), "--format", "trc", "--out", str(out)]) == 2
    assert "exist" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "estimate.npz"), "--format", "video", "--out", str(out)]) == 2
    assert "needs the session" in capsys.readouterr().err

    solved = tmp_path / "solved"
    assert main(["solve", str(tmp_path / "session"), "--out", str(solved), "--export", "trc", "smpl"]) == 0
    from trophies_graph.estimate import Estimate
    from trophies_graph.io.trc import read_trc

    sol = Estimate.load(solved / "estimate.npz")
    trc = read_trc(solved / "person0.trc")
    kp = _keypoints(sol, session)
    assert np.abs(trc.points - kp).max() < MM and (solved / "person0_smpl.npz").is_file()
    # a second solve into the same folder refuses before solving, unless --overwrite
    assert main(["solve", str(tmp_path / "session"), "--out", str(solved), "--export", "trc"]) == 2
    assert "exist" in capsys.readouterr().err
    assert main(["solve", str(tmp_path / "session"), "--out", str(solved), "--videos", "a.mp4"]) == 2
    assert "no format given" in capsys.readouterr().err


def test_a_person_never_present_gets_no_file(take, tmp_path):
    est, session = take
    est.people[0].present[:] = False
    res = write_exports(est, session, ["bvh", "trc", "gltf-scene"], tmp_path)
    assert res.files["bvh"] == [] and res.files["trc"] == []
    assert "bvh: person0 is not present in any frame; no file" in res.notes
    assert any("not present at frame" in n for n in res.notes) and (tmp_path / "scene.glb").is_file()


def test_rerun_moving_camera_has_a_pose_per_frame(take, tmp_path):
    pytest.importorskip("rerun")
    est, _ = take
    T = est.n_frames
    moving = ef.copy_estimate(est, camera_static=np.array([False, True, True, True]))
    moving.w_T_c[:, 0, 0, 3] += 0.05 * np.arange(T)  # cam0 slides along x
    write_exports(moving, None, ["rerun"], tmp_path)
    rows = {}
    for c in _rrd_chunks(tmp_path / "recording.rrd"):
        if c.entity_path == "/world/cameras/cam0" and "frame" in c.timeline_names:
            b = c.to_record_batch()
            rows.update(zip(b.column("frame").to_pylist(), b.column("Transform3D:translation").to_pylist()))
    assert sorted(rows) == list(range(T))
    got = np.array([rows[t][0] for t in range(T)])
    assert np.abs(got - moving.w_T_c[:, 0, :3, 3]).max() < MM

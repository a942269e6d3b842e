"""Session: validation in memory, save → load round trip, bad files, atomic writes, subsets."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import trophies_graph.folder_store as store
import trophies_graph.session as session_mod
from trophies_graph.body.layouts import LAYOUTS
from trophies_graph.camera import Intrinsics
from trophies_graph.errors import InputError
from trophies_graph.session import (
    BodyInit,
    CameraInfo,
    CameraPoses,
    DepthSource,
    PersonMasks,
    Session,
    SessionFieldError,
    apply_affine,
    resize_affine,
)
from trophies_graph.session.fields import equal

T, H, K = 6, 2, len(LAYOUTS["coco17"])


# ---------------------------------------------------------------------- builders
def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pose(a, t):
    P = np.eye(4)
    P[:3, :3] = rot_z(a)
    P[:3, 3] = t
    return P


def intr(w=1920, h=1080):
    return Intrinsics(1000.0, 1001.5, w / 2 - 0.3, h / 2 + 0.7, w, h, (0.01, -0.002, 0.0, 0.0, 0.0))


def keypoints(rng, C):
    uv = rng.uniform(0, 1000, (C, T, H, K, 2))
    conf = rng.uniform(0.2, 1.0, (C, T, H, K))
    miss = rng.random((C, T, H, K)) < 0.2
    uv[miss] = np.nan
    conf[miss] = 0.0
    return uv, conf


def full_session(seed=0) -> Session:
    """Three cameras (two static with rig + dust3r poses, one moving head-mounted camera with a
    SLAM trajectory and keyframe dust3r poses), two people, every optional record."""
    rng = np.random.default_rng(seed)
    C = 3
    traj = np.stack([pose(0.1 * t, [0.05 * t, 0.0, 1.6]) for t in range(T)])
    gravity = np.tile([0.0, 1.0, 0.0], (T, 1))
    gravity[2] = np.nan
    cams = (
        CameraInfo("cam0", intr(), True, (
            CameraPoses("rig", pose(0.3, [4.0, 0.0, 2.0]), 0.02, 0.07),
            CameraPoses("dust3r", pose(0.31, [1.0, 0.1, 0.5]), 0.05, 0.1, up_to_scale=True),
        ), gravity=np.array([0.0, 0.6, 0.8]), gravity_sigma=0.017),
        CameraInfo("cam1", intr(1280, 720), True, (
            CameraPoses("rig", pose(2.0, [-4.0, 0.5, 2.1]), 0.02, 0.07),
            CameraPoses("dust3r", pose(2.01, [-1.0, 0.2, 0.5]), 0.05, 0.1, up_to_scale=True),
        )),
        CameraInfo("head", intr(), False, (
            CameraPoses("slam", traj, 0.01, 0.02, up_to_scale=True, frame="slam/head"),
            CameraPoses("dust3r", traj[[0, 3, 5]], 0.05, 0.1, True, frames=[0, 3, 5]),
        ), gravity=gravity, gravity_sigma=0.02, worn_by="bob"),
    )
    uv, conf = keypoints(rng, C)
    labels = rng.integers(0, H + 1, (3, 9, 16)).astype(np.uint8)
    masks = (
        PersonMasks("cam0", [0, 2, 5], labels, resize_affine(8.0)),
        PersonMasks("head", [1], labels[:1], resize_affine(4.0, (0.0, 12.0))),
    )
    pm = rng.uniform(-1, 1, (2, 5, 7, 3))
    pm[..., 2] = rng.uniform(1, 5, (2, 5, 7))
    pm[0, 1, 1] = np.nan
    pconf = rng.uniform(1, 3, (2, 5, 7))
    pconf[0, 1, 1] = 0.0
    dep = rng.uniform(0.5, 6, (1, 5, 7))
    dep[0, 0, :2] = np.nan
    dconf = np.ones((1, 5, 7))
    dconf[0, 0, :2] = 0
    depth = (
        DepthSource("dust3r", "cam0", "pointmap", [0, 3], pm, pconf, resize_affine(3.75), False, 0.05),
        DepthSource("zoedepth", "head", "depth", [4], dep, dconf, resize_affine(2.0), True, 0.08),
    )
    present = rng.random((C, T, H)) < 0.7
    c_T_root = np.where(present[..., None, None], np.stack([pose(0.2, [0.1, 0.2, 4.0])] * (C * T * H))
                        .reshape(C, T, H, 4, 4), np.nan)

    def field(*tail, lo=0.1, hi=0.5):
        a = rng.uniform(lo, hi, (C, T, H, *tail))
        a[~present] = np.nan
        return a

    body = BodyInit("smpl", c_T_root, field(69, lo=-0.3), field(10, lo=-1), field(), field(3), field(), field())
    contact = rng.uniform(0, 1, (T, H, K))
    contact[0, 0, 0] = np.nan
    return Session(
        cams, ("alice", "bob"), "coco17", uv, conf, times=np.arange(T) / 30.0 + 12.5,
        masks=masks, depth=depth, body_init=body, contact=contact,
        info={"preset": "test", "seed": seed, "tuple": (1, 2), "nested": {"a": [1.5, None]}},
    )


def minimal_session(seed=1) -> Session:
    rng = np.random.default_rng(seed)
    uv, conf = keypoints(rng, 1)
    return Session((CameraInfo("c", intr()),), ("p0", "p1"), "coco17", uv, conf)


@pytest.fixture
def saved(tmp_path):
    s = full_session()
    folder = s.save(tmp_path / "sess")
    return s, folder


def manifest(folder):
    return json.loads((folder / "manifest.json").read_text())


def write_manifest(folder, m):
    (folder / "manifest.json").write_text(json.dumps(m))


def rewrite_npz(path, **changes):
    """Rewrite ``path`` with some arrays replaced (value) or removed (None)."""
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    np.savez(path, **arrays)


def redeclare(folder, file, key, a):
    m = manifest(folder)
    m["arrays"][file][key] = {"shape": list(a.shape), "dtype": a.dtype.name}
    write_manifest(folder, m)


def load_error(folder) -> str:
    with pytest.raises(InputError) as exc:
        Session.load(folder)
    return str(exc.value)


# ---------------------------------------------------------------------- round trip
def test_round_trip_every_field(saved):
    s, folder = saved
    r = Session.load(folder)
    assert r == s
    # spot-check the comparison is meaningful, field by field
    for f in dataclasses.fields(Session):
        assert equal(getattr(r, f.name), getattr(s, f.name)), f.name
    assert r.info == {"preset": "test", "seed": 0, "tuple": [1, 2], "nested": {"a": [1.5, None]}}
    assert r.cameras[2].poses[1].frames.tolist() == [0, 3, 5]
    assert r.cameras[2].worn_by == "bob" and r.cameras[0].pose("dust3r").up_to_scale
    assert r.cameras[2].pose("slam").frame == "slam/head" and r.cameras[0].pose("rig").frame == "rig"
    assert r.masks[1].labels.dtype == np.uint8 and r.depth[0].kind == "pointmap"
    assert np.isnan(r.cameras[2].gravity[2]).all()
    assert r.uv.dtype == np.float64 and not r.uv.flags.writeable
    assert r.cameras[1].intrinsics == s.cameras[1].intrinsics


def test_equality_detects_differences():
    s = full_session()
    assert s == full_session()
    assert s != full_session(seed=1)
    uv = s.uv.copy()
    uv[0, 0, 0, 0, 0] += 1e-9 if np.isfinite(uv[0, 0, 0, 0, 0]) else 0.0
    uv[0, 0, 0, 1] = [5.0, 5.0]
    assert dataclasses.replace(s, uv=uv) != s
    assert dataclasses.replace(s, info={"x": 1}) != s


def test_minimal_round_trip(tmp_path):
    s = minimal_session()
    r = Session.load(s.save(tmp_path / "m"))
    assert r == s and r.times is None and r.body_init is None and r.contact is None
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["keypoints.npz", "manifest.json"]


def test_manifest_declares_arrays_and_layout(saved):
    s, folder = saved
    m = manifest(folder)
    assert m["format"] == "trophies_graph.session" and m["version"] == session_mod.FORMAT_VERSION
    assert m["layout"] == "coco17" and m["people"] == ["alice", "bob"] and m["n_frames"] == T
    assert m["cameras"][0]["intrinsics"]["fx"] == 1000.0
    assert m["arrays"]["keypoints.npz"]["uv"] == {"shape": [3, T, H, K, 2], "dtype": "float64"}
    assert m["arrays"]["cameras.npz"]["cameras/2/poses/0/w_T_c"]["shape"] == [T, 4, 4]
    assert m["arrays"]["masks.npz"]["masks/0/labels"]["dtype"] == "uint8"
    assert set(m["arrays"]) == {"keypoints.npz", "cameras.npz", "masks.npz", "depth.npz",
                                "body_init.npz", "contact.npz"}


def test_save_is_deterministic(tmp_path):
    a = full_session().save(tmp_path / "a")
    b = full_session().save(tmp_path / "b")
    for f in sorted(a.iterdir()):
        assert f.read_bytes() == (b / f.name).read_bytes(), f.name


def test_joints_layout_any_k(tmp_path):
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 100, (1, 3, 1, 24, 2))
    s = Session((CameraInfo("c", intr()),), ("p",), "joints", uv, np.ones((1, 3, 1, 24)))
    assert s.keypoint_names is None and s.n_keypoints == 24
    assert Session.load(s.save(tmp_path / "j")) == s


# ---------------------------------------------------------------------- atomic writes
def test_overwrite_replaces_and_cleans_up(tmp_path):
    folder = full_session().save(tmp_path / "s")
    other = minimal_session()
    other.save(folder)
    assert Session.load(folder) == other
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]  # no temp or old folders left


def test_overwrite_without_atomic_exchange(tmp_path, monkeypatch):
    monkeypatch.setattr(store, "exchange_paths", lambda a, b: False)
    folder = full_session().save(tmp_path / "s")
    other = minimal_session()
    other.save(folder)
    assert Session.load(folder) == other
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]


def test_interrupted_write_leaves_previous_session(tmp_path, monkeypatch):
    old = minimal_session()
    folder = old.save(tmp_path / "s")
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    real, calls = store.write_npz, []

    def crash_after_first(*args, **kwargs):
        if calls:
            raise OSError("disk full (simulated)")
        calls.append(args[0])
        real(*args, **kwargs)

    monkeypatch.setattr(store, "write_npz", crash_after_first)
    with pytest.raises(OSError, match="simulated"):
        full_session().save(folder)
    assert len(calls) == 1
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    assert Session.load(folder) == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]  # the temp folder was removed


def test_killed_process_leaves_previous_session(tmp_path):
    """A hard kill (no cleanup runs) mid-write: the target still holds the previous session."""
    old = minimal_session()
    folder = old.save(tmp_path / "s")
    script = textwrap.dedent(f"""
        import os, sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        import trophies_graph.folder_store as sm
        from test_session import full_session
        real = sm.write_npz
        def die(*a, **k):
            real(*a, **k)
            os._exit(3)
        sm.write_npz = die
        full_session().save({str(folder)!r})
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stderr
    assert Session.load(folder) == old
    assert any(p.name.startswith(".s.tmp-") for p in tmp_path.iterdir())  # the abandoned write
    new = full_session()
    new.save(folder)  # and a later save still works
    assert Session.load(folder) == new


def test_refuses_to_overwrite_non_session(tmp_path):
    d = tmp_path / "photos"
    d.mkdir()
    (d / "keep.jpg").write_bytes(b"x")
    with pytest.raises(InputError, match="without manifest.json"):
        minimal_session().save(d)
    assert (d / "keep.jpg").exists()
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        minimal_session().save(f)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert Session.load(minimal_session().save(empty)) == minimal_session()


# ---------------------------------------------------------------------- bad files
def test_missing_array_in_file(saved):
    _, folder = saved
    rewrite_npz(folder / "keypoints.npz", conf=None)
    msg = load_error(folder)
    assert "keypoints.npz" in msg and "conf" in msg and "missing array" in msg


def test_missing_array_not_declared(saved):
    _, folder = saved
    m = manifest(folder)
    del m["arrays"]["cameras.npz"]["cameras/1/poses/0/w_T_c"]
    write_manifest(folder, m)
    msg = load_error(folder)
    assert "cameras.npz" in msg and "cameras[1].poses[0].w_T_c" in msg and "does not declare" in msg


def test_missing_file(saved):
    _, folder = saved
    (folder / "depth.npz").unlink()
    msg = load_error(folder)
    assert "depth.npz" in msg and "missing file" in msg


def test_missing_manifest(saved, tmp_path):
    _, folder = saved
    (folder / "manifest.json").unlink()
    assert "manifest.json" in load_error(folder)
    assert "no such session folder" in load_error(tmp_path / "nope")


def test_manifest_not_json(saved):
    _, folder = saved
    (folder / "manifest.json").write_text('{"format": ')
    msg = load_error(folder)
    assert "manifest.json" in msg and "not JSON" in msg


def test_wrong_shape(saved):
    _, folder = saved
    bad = np.zeros((3, T, H, K, 3))
    rewrite_npz(folder / "keypoints.npz", uv=bad)
    msg = load_error(folder)  # disagrees with the declaration
    assert "keypoints.npz" in msg and "uv" in msg and "declares float64 3×6×2×17×2" in msg
    redeclare(folder, "keypoints.npz", "uv", bad)
    msg = load_error(folder)  # agrees with the declaration, not with the session
    assert "keypoints.npz" in msg and "uv: expected shape C×T×H×K×2 = 3×N×2×17×2, got 3×6×2×17×3" in msg


def test_wrong_dtype(saved):
    _, folder = saved
    bad = np.zeros((3, 5, 7), dtype=np.float32)
    rewrite_npz(folder / "depth.npz", **{"depth/0/conf": bad})
    msg = load_error(folder)
    assert "depth.npz" in msg and "depth[0].conf" in msg and "float32" in msg


def test_layout_not_declared(saved):
    _, folder = saved
    m = manifest(folder)
    del m["layout"]
    write_manifest(folder, m)
    msg = load_error(folder)
    assert "manifest.json" in msg and "layout" in msg and "missing" in msg


def test_unknown_layout(saved):
    _, folder = saved
    m = manifest(folder)
    m["layout"] = "coco99"
    write_manifest(folder, m)
    msg = load_error(folder)
    assert "manifest.json" in msg and "layout" in msg and "coco99" in msg and "body25b" in msg


def test_layout_disagrees_with_keypoints(saved):
    _, folder = saved
    m = manifest(folder)
    m["layout"] = "body25"
    write_manifest(folder, m)
    msg = load_error(folder)
    assert "keypoints.npz" in msg and "uv" in msg and "×25×2" in msg


def test_newer_version(saved):
    _, folder = saved
    m = manifest(folder)
    m["version"] = session_mod.FORMAT_VERSION + 1
    write_manifest(folder, m)
    msg = load_error(folder)
    assert "manifest.json" in msg and "version" in msg and "newer" in msg


def test_wrong_format(saved):
    _, folder = saved
    m = manifest(folder)
    m["format"] = "trophies_graph.estimate"
    write_manifest(folder, m)
    assert "not a trophies_graph session" in load_error(folder)


def test_non_increasing_timestamps(saved):
    s, folder = saved
    times = s.times.copy()
    times[3] = times[2]
    rewrite_npz(folder / "keypoints.npz", times=times)
    msg = load_error(folder)
    assert "keypoints.npz" in msg and "times" in msg and "strictly increasing" in msg


@pytest.mark.parametrize("file", ["keypoints.npz", "masks.npz", "cameras.npz"])
def test_truncated_file(saved, file):
    _, folder = saved
    path = folder / file
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    msg = load_error(folder)
    assert file in msg and "truncated or corrupt" in msg


def test_corrupt_file(saved):
    _, folder = saved
    path = folder / "keypoints.npz"
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 64] = bytes(64)  # zeroed bytes inside the uv payload: CRC mismatch
    path.write_bytes(bytes(data))
    msg = load_error(folder)
    assert "keypoints.npz" in msg and "corrupt" in msg and "uv" in msg


def test_confidence_out_of_range(saved):
    s, folder = saved
    conf = s.conf.copy()
    conf[conf > 0] *= 1.5
    rewrite_npz(folder / "keypoints.npz", conf=np.minimum(conf, 1.4))
    msg = load_error(folder)
    assert "keypoints.npz" in msg and "conf" in msg and "outside [0, 1]" in msg


def test_nan_in_intrinsics(saved):
    _, folder = saved
    m = manifest(folder)
    m["cameras"][1]["intrinsics"]["fx"] = float("nan")
    write_manifest(folder, m)
    msg = load_error(folder)
    assert "manifest.json" in msg and "cameras[1].intrinsics" in msg


def test_nan_in_pose(saved):
    s, folder = saved
    P = s.cameras[0].poses[0].w_T_c.copy()
    P[0, 3] = np.nan
    rewrite_npz(folder / "cameras.npz", **{"cameras/0/poses/0/w_T_c": P})
    msg = load_error(folder)
    assert "cameras.npz" in msg and "cameras[0].poses[0].w_T_c" in msg and "NaN" in msg


def test_mismatched_camera_count(saved):
    _, folder = saved
    m = manifest(folder)
    m["cameras"] = m["cameras"][:2]
    m["masks"] = m["masks"][:1]
    m["depth"] = m["depth"][:1]
    write_manifest(folder, m)
    msg = load_error(folder)
    assert "keypoints.npz" in msg and "uv" in msg and "= 2×N×2×17×2, got 3×6" in msg


def test_mismatched_frame_count(saved):
    _, folder = saved
    m = manifest(folder)
    m["n_frames"] = T + 1
    write_manifest(folder, m)
    msg = load_error(folder)
    assert "keypoints.npz" in msg and "n_frames" in msg


def test_bad_manifest_field_types(saved):
    _, folder = saved
    m = manifest(folder)
    m["cameras"][0]["static"] = "yes"
    write_manifest(folder, m)
    msg = load_error(folder)
    assert "manifest.json" in msg and "cameras[0].static" in msg


def test_manifest_cross_field_error_names_manifest(saved):
    _, folder = saved
    m = manifest(folder)
    m["cameras"][2]["worn_by"] = "carol"
    write_manifest(folder, m)
    msg = load_error(folder)
    assert "manifest.json" in msg and "cameras[2].worn_by" in msg and "carol" in msg


def test_errors_carry_field_and_file(saved):
    _, folder = saved
    m = manifest(folder)
    m["depth"][1]["rel_error"] = -1
    write_manifest(folder, m)
    with pytest.raises(SessionFieldError) as exc:
        Session.load(folder)
    assert exc.value.field == "depth[1].rel_error" and exc.value.file.endswith("manifest.json")


# ---------------------------------------------------------------------- validation in memory
def _bad(fn, *needles):
    with pytest.raises(InputError) as exc:
        fn()
    for n in needles:
        assert n in str(exc.value), (n, str(exc.value))


def test_records_are_read_only():
    s = full_session()
    with pytest.raises(ValueError):
        s.uv[0, 0, 0, 0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.layout = "body25"


def test_construction_copies_input():
    rng = np.random.default_rng(0)
    uv, conf = keypoints(rng, 1)
    s = Session((CameraInfo("c", intr()),), ("a", "b"), "coco17", uv, conf)
    uv[0, 0, 0, 0] = 7.0
    assert s.uv[0, 0, 0, 0, 0] != 7.0 and uv.flags.writeable


def test_keypoint_validation():
    s = minimal_session()
    uv, conf = s.uv.copy(), s.conf.copy()
    i = np.argwhere(np.isnan(uv[..., 0]))[0]
    _bad(lambda: dataclasses.replace(s, conf=np.where(s.observed, 1.2, 0.0)), "session conf", "outside [0, 1]")
    c2 = conf.copy()
    c2[tuple(i)] = 0.5
    _bad(lambda: dataclasses.replace(s, conf=c2), "conf", "missing keypoint")
    u2 = uv.copy()
    u2[tuple(np.argwhere(~np.isnan(uv[..., 0]))[0])][0] = np.nan
    _bad(lambda: dataclasses.replace(s, uv=u2), "uv", "only one coordinate")
    u3 = uv.copy()
    u3[0, 0, 0, 0, 0] = np.inf
    _bad(lambda: dataclasses.replace(s, uv=u3), "uv", "inf")
    _bad(lambda: dataclasses.replace(s, layout="body25"), "uv", "×25×2")
    _bad(lambda: dataclasses.replace(s, layout="nope"), "layout", "unknown")
    _bad(lambda: dataclasses.replace(s, people=("p0",)), "uv", "C×T×H×K×2 = 1×N×1×17×2")
    _bad(lambda: dataclasses.replace(s, people=("p0", "p0")), "people[1]", "twice")
    _bad(lambda: dataclasses.replace(s, cameras=(s.cameras[0], s.cameras[0])), "cameras[1].name", "twice")
    _bad(lambda: dataclasses.replace(s, cameras=()), "cameras")
    _bad(lambda: dataclasses.replace(s, times=[0.0, 0.1, 0.2, 0.2, 0.3, 0.4]), "times", "strictly increasing")
    _bad(lambda: dataclasses.replace(s, times=np.arange(5.0)), "times", "expected shape T = 6")
    _bad(lambda: dataclasses.replace(s, contact=np.full((T, H, K), 1.5)), "contact", "outside [0, 1]")
    _bad(lambda: dataclasses.replace(s, info={"x": object()}), "info", "JSON")
    _bad(lambda: dataclasses.replace(s, info={"x": float("nan")}), "info", "JSON")


def test_camera_validation():
    R = pose(0.2, [1, 2, 3])
    _bad(lambda: CameraPoses("rig", R * 1.01, 0.1, 0.1), "w_T_c", "not a rigid transform")
    _bad(lambda: CameraPoses("rig", np.full((4, 4), np.nan), 0.1, 0.1), "w_T_c", "NaN")
    _bad(lambda: CameraPoses("rig", R, 0.0, 0.1), "sigma_rot", "positive")
    _bad(lambda: CameraPoses("rig", np.stack([R] * 3), 0.1, 0.1, frames=[0, 2]), "w_T_c", "2×4×4")
    _bad(lambda: CameraPoses("rig", np.stack([R] * 2), 0.1, 0.1, frames=[2, 1]), "frames", "increasing")
    _bad(lambda: CameraInfo("c", intr(), True, (CameraPoses("s", np.stack([R] * T), 0.1, 0.1),)),
         "poses[0].w_T_c", "static camera")
    _bad(lambda: CameraInfo("c", intr(), False, (CameraPoses("s", R, 0.1, 0.1),)), "poses[0].w_T_c", "moving")
    _bad(lambda: CameraInfo("c", intr(), True, (CameraPoses("s", R, 1, 1), CameraPoses("s", R, 1, 1))),
         "poses[1].source", "twice")
    _bad(lambda: CameraInfo("c", intr(), gravity=[0, 0, 2.0], gravity_sigma=0.1), "gravity", "unit")
    _bad(lambda: CameraInfo("c", intr(), gravity=[0, 0, 1.0]), "gravity_sigma", "positive")
    _bad(lambda: CameraInfo("c", intr(), gravity=[0, 0, np.nan], gravity_sigma=0.1), "gravity", "NaN")
    _bad(lambda: CameraInfo("c", intr(), worn_by="a"), "worn_by", "static=False")
    _bad(lambda: CameraInfo("c", {"fx": 1}), "intrinsics", "Intrinsics")
    _bad(lambda: CameraInfo("", intr()), "name")
    s = minimal_session()
    moving = CameraInfo("c", intr(), False, (CameraPoses("slam", np.stack([R] * (T - 1)), 0.1, 0.1),))
    _bad(lambda: dataclasses.replace(s, cameras=(moving,)), "cameras[0].poses[0].w_T_c", f"{T}×4×4")
    partial = CameraInfo("c", intr(), False, (CameraPoses("slam", np.stack([R] * 2), 0.1, 0.1, frames=[1, T]),))
    _bad(lambda: dataclasses.replace(s, cameras=(partial,)), "cameras[0].poses[0].frames", "out of range")
    worn = CameraInfo("c", intr(), False, worn_by="zed")
    _bad(lambda: dataclasses.replace(s, cameras=(worn,)), "cameras[0].worn_by", "unknown person")
    grav = CameraInfo("c", intr(), gravity=np.tile([0, 0, 1.0], (T + 1, 1)), gravity_sigma=0.1)
    _bad(lambda: dataclasses.replace(s, cameras=(grav,)), "cameras[0].gravity", "per frame")
    full = full_session()
    c1 = full.cameras[1]
    metric = dataclasses.replace(c1, poses=(c1.poses[0], dataclasses.replace(c1.poses[1], up_to_scale=False)))
    _bad(lambda: dataclasses.replace(full, cameras=(full.cameras[0], metric, full.cameras[2])),
         "cameras[1].poses[1].up_to_scale", "'dust3r' disagree", "cameras[0].poses[1]")


def test_optional_record_validation():
    s = full_session()
    m = s.masks[0]
    _bad(lambda: PersonMasks("cam0", [0, 1], m.labels, m.to_image), "labels", "N×h×w")
    _bad(lambda: PersonMasks("cam0", m.frames, m.labels.astype(float), m.to_image), "labels", "integer")
    _bad(lambda: PersonMasks("cam0", m.frames, m.labels, np.zeros((2, 3))), "to_image", "singular")
    _bad(lambda: dataclasses.replace(s, masks=(dataclasses.replace(m, labels=m.labels + 2),)),
         "masks[0].labels", "only 2 people")
    _bad(lambda: dataclasses.replace(s, masks=(m, m)), "masks[1].camera", "second")
    _bad(lambda: dataclasses.replace(s, masks=(dataclasses.replace(m, camera="x"),)), "masks[0].camera", "unknown")
    _bad(lambda: dataclasses.replace(s, masks=(dataclasses.replace(m, frames=[0, 2, T]),)), "masks[0].frames", "range")
    d = s.depth[0]
    _bad(lambda: dataclasses.replace(d, kind="normals"), "kind")
    c = d.conf.copy()
    c[0, 1, 1] = 0.5
    _bad(lambda: dataclasses.replace(d, conf=c), "conf", "values are NaN")
    v = d.values.copy()
    v[0, 0, 0, 2] = -1
    _bad(lambda: dataclasses.replace(d, values=v), "values", "non-positive depth")
    v = d.values.copy()
    v[0, 0, 0, 0] = np.nan
    _bad(lambda: dataclasses.replace(d, values=v), "values", "partly NaN")
    _bad(lambda: dataclasses.replace(d, conf=-d.conf), "conf", "negative")
    _bad(lambda: dataclasses.replace(d, rel_error=0.0), "rel_error")
    _bad(lambda: dataclasses.replace(s, depth=(d, d)), "depth[1].source", "second")
    b = s.body_init
    th = b.theta.copy()
    th[tuple(np.argwhere(b.present)[0]) + (0,)] = np.nan
    _bad(lambda: dataclasses.replace(b, theta=th), "theta", "present view")
    th = b.theta.copy()
    a = np.argwhere(~b.present)[0]
    th[a[0], a[1], a[2], 0] = 0.0
    _bad(lambda: dataclasses.replace(b, theta=th), "theta", "absent view")
    _bad(lambda: dataclasses.replace(b, theta=b.theta[..., :60]), "theta", "C×T×H×69")
    _bad(lambda: dataclasses.replace(b, rot_sigma=-b.rot_sigma), "rot_sigma", "positive")
    _bad(lambda: dataclasses.replace(s, body_init=b.index([0], list(range(T)), [0, 1])), "body_init.c_T_root")


def test_accessors():
    s = full_session()
    assert (s.n_cameras, s.n_frames, s.n_people, s.n_keypoints) == (3, T, H, K)
    assert s.camera_names == ("cam0", "cam1", "head") and s.static.tolist() == [True, True, False]
    assert s.camera("head").worn_by == "bob" and s.camera_index("cam1") == 1 and s.person_index("bob") == 1
    assert s.keypoint_names == LAYOUTS["coco17"]
    assert s.observed.shape == (3, T, H, K) and (s.observed == ~np.isnan(s.uv[..., 0])).all()
    assert s.masks_for("cam1") is None and s.masks_for("cam0").frames.tolist() == [0, 2, 5]
    assert [d.source for d in s.depth_for("head")] == ["zoedepth"] and s.depth_for("cam0", "zoedepth") == ()
    cam = s.camera("cam0")
    assert cam.pose_source == "rig" and cam.w_T_c.shape == (4, 4) and cam.pose_sources == ("rig", "dust3r")
    assert cam.has_pose("dust3r") and not cam.has_pose("slam")
    with pytest.raises(InputError, match="sources"):
        cam.pose("slam")
    with pytest.raises(InputError, match="cameras"):
        s.camera("nope")
    with pytest.raises(InputError, match="people"):
        s.person_index("carol")
    assert "Session(C=3, T=6, H=2" in repr(s)
    assert s.body_init.present.shape == (3, T, H)


def test_pixel_affines():
    A = resize_affine(4.0)
    # the centre of grid pixel 0 covers image pixels 0..3, whose centre is 1.5
    assert np.allclose(apply_affine(A, [[0.0, 0.0], [1.0, 2.0]]), [[1.5, 1.5], [5.5, 9.5]])
    assert np.allclose(apply_affine(resize_affine(1.0, (10, 20)), [[3.0, 4.0]]), [[13.0, 24.0]])


# ---------------------------------------------------------------------- subsets
def test_subset_all_is_identity():
    s = full_session()
    assert s.subset() == s


def test_subset_frames():
    s = full_session()
    fr = [1, 2, 4, 5]
    sub = s.subset(frames=fr)
    assert sub.n_frames == 4
    assert np.array_equal(sub.uv, s.uv[:, fr], equal_nan=True) and np.array_equal(sub.conf, s.conf[:, fr])
    assert np.array_equal(sub.times, s.times[fr])
    assert np.array_equal(sub.contact, s.contact[fr], equal_nan=True)
    assert np.array_equal(sub.body_init.theta, s.body_init.theta[:, fr], equal_nan=True)
    head, head0 = sub.camera("head"), s.camera("head")
    assert np.array_equal(head.pose("slam").w_T_c, head0.pose("slam").w_T_c[fr])
    d = head.pose("dust3r")  # keyframes 0, 3, 5 → only 5 survives, as new frame 3
    assert d.frames.tolist() == [3] and np.array_equal(d.w_T_c, head0.pose("dust3r").w_T_c[[2]])
    assert np.array_equal(head.gravity, head0.gravity[fr], equal_nan=True)
    assert np.array_equal(sub.camera("cam0").gravity, s.camera("cam0").gravity)  # constant
    assert sub.camera("cam0").pose("rig") == s.camera("cam0").pose("rig")
    m = sub.masks_for("cam0")  # frames 0, 2, 5 → 2, 5 → new 1, 3
    assert m.frames.tolist() == [1, 3] and np.array_equal(m.labels, s.masks[0].labels[[1, 2]])
    assert sub.masks_for("head").frames.tolist() == [0]
    assert [(d.source, d.frames.tolist()) for d in sub.depth] == [("zoedepth", [2])]  # dust3r's 0, 3 dropped
    assert np.array_equal(sub.depth[0].values, s.depth[1].values, equal_nan=True)
    assert sub.subset(frames=slice(1, 3)) == s.subset(frames=[2, 4])
    mask = np.zeros(T, bool)
    mask[fr] = True
    assert s.subset(frames=mask) == sub
    assert s.subset(frames=slice(0, 3)) == s.subset(frames=range(3))


def test_subset_cameras_and_people():
    s = full_session()
    sub = s.subset(cameras=["head", 0], people=["bob"])
    assert sub.camera_names == ("head", "cam0") and sub.people == ("bob",)
    assert np.array_equal(sub.uv, s.uv[[2, 0]][:, :, [1]], equal_nan=True)
    assert np.array_equal(sub.body_init.c_T_root, s.body_init.c_T_root[[2, 0]][:, :, [1]], equal_nan=True)
    assert np.array_equal(sub.contact, s.contact[:, [1]], equal_nan=True)
    assert sub.camera("head").worn_by == "bob"
    # masks: bob (old label 2) becomes label 1, alice (old 1) becomes background
    old = s.masks[0].labels
    assert np.array_equal(sub.masks_for("cam0").labels, np.where(old == 2, 1, 0).astype(np.uint8))
    assert [d.camera for d in sub.depth] == ["cam0", "head"]
    assert sub.masks_for("cam1") is None
    only_alice = s.subset(people="alice")
    assert only_alice.camera("head").worn_by is None  # the wearer left the session
    swapped = s.subset(people=["bob", "alice"])
    assert np.array_equal(swapped.masks[0].labels, np.select([old == 1, old == 2], [2, 1], 0).astype(np.uint8))
    nobody = s.subset(people=[])
    assert nobody.n_people == 0 and nobody.uv.shape == (3, T, 0, K, 2) and nobody.body_init.theta.shape[2] == 0
    assert nobody.masks[0].labels.max() == 0


def test_subset_round_trips(tmp_path):
    sub = full_session().subset(frames=[0, 3], cameras=["head"], people=["bob"])
    assert Session.load(sub.save(tmp_path / "sub")) == sub


def test_subset_bad_arguments():
    s = full_session()
    _bad(lambda: s.subset(frames=[3, 1]), "increasing")
    _bad(lambda: s.subset(frames=[0, T]), "[0, 6)")
    _bad(lambda: s.subset(frames=slice(4, 2)), "no frame")
    _bad(lambda: s.subset(frames=slice(None, None, -1)), "forwards")
    _bad(lambda: s.subset(frames=np.ones(T + 1, bool)), "mask")
    _bad(lambda: s.subset(frames=[0.5]), "frames")
    _bad(lambda: s.subset(cameras=["nope"]), "no camera")
    _bad(lambda: s.subset(cameras=[0, "cam0"]), "twice")
    _bad(lambda: s.subset(cameras=[]), "no camera")
    _bad(lambda: s.subset(people=[5]), "out of range")

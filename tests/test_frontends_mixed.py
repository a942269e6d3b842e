"""A session mixing three front-ends (ViTPose-style keypoints, DUSt3R-style pointmaps, HMR2-style
body init) on static4 solves to the accuracy of solving the synthetic session directly; and the
same imports through ``trophies-graph import``."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from tests.test_frontends_native import detector_frames, dust3r_output, hmr2_output
from trophies_graph import synth
from trophies_graph.cli import main
from trophies_graph.evaluate import evaluate
from trophies_graph.frontends import body_views, from_frontends, read_keypoints, read_pointmaps
from trophies_graph.session import Session
from trophies_graph.solvers.batch import SolverConfig, solve


@pytest.fixture(scope="module")
def scene():
    return synth.generate("static4", seed=0, frames=100, depth_grid=(512, 288))


def _mixed(s):
    """The three front-ends' native outputs (float32 HMR2 tensors, as the network writes them)."""
    dets = {c.name: detector_frames(s, i, "coco_wholebody", track_ids={0: 1}, bystander=True,
                                    rng=np.random.default_rng(i)) for i, c in enumerate(s.cameras)}
    kp = read_keypoints(dets, layout="coco_wholebody", frontend="vitpose", ids={1: "person0"})
    out, views = dust3r_output(s)
    ref = s.cameras[0].pose("dust3r")
    pm = read_pointmaps({k: torch.from_numpy(np.asarray(v, np.float32)) for k, v in out.items()}, views=views,
                        original_size=(1920, 1080), size=512, sigma_rot=ref.sigma_rot, sigma_trans=ref.sigma_trans)
    bodies = None
    for i, cam in enumerate(s.cameras):
        o, batch, frames = hmr2_output(s, i, 0, dtype=np.float32)
        o = {"pred_smpl_params": {k: torch.from_numpy(v) for k, v in o["pred_smpl_params"].items()},
             "pred_cam": torch.from_numpy(o["pred_cam"]), **{k: torch.from_numpy(v) for k, v in batch.items()}}
        v = body_views("hmr2", o, camera=cam.name, person="person0", frames=frames, root_offset=0, model="builtin",
                       intrinsics=cam.intrinsics)
        bodies = v if bodies is None else bodies + v
    rig = [dataclasses.replace(c, poses=(c.pose("rig"),), gravity=None, gravity_sigma=None) for c in s.cameras]
    return from_frontends(rig, keypoints=kp, pointmaps=pm, bodies=bodies, times=s.times, contact=s.contact)


def test_mixed_session_solves_like_the_synthetic_one(scene):
    s = scene.session
    mixed = _mixed(s)
    assert [c.pose_sources for c in mixed.cameras] == [("rig", "dust3r")] * 4
    assert [d.kind for d in mixed.depth] == ["pointmap"] * 4 and mixed.body_init.present.sum() > 0
    plain = dataclasses.replace(s, masks=(), depth=tuple(d for d in s.depth if d.source == "dust3r"))
    cfg = SolverConfig(progress=False)
    m_mixed = evaluate(solve(mixed, config=cfg).estimate, scene.truth)
    m_plain = evaluate(solve(plain, config=cfg).estimate, scene.truth)
    print(f"w_mpjpe_se3_mm mixed {m_mixed['w_mpjpe_se3_mm']:.3f} plain {m_plain['w_mpjpe_se3_mm']:.3f}; "
          f"te_m {m_mixed['te_m']:.4f} / {m_plain['te_m']:.4f}")
    assert m_mixed["w_mpjpe_se3_mm"] < 12.0  # the static4 benchmark is ≈ 7–8 mm
    assert abs(m_mixed["w_mpjpe_se3_mm"] - m_plain["w_mpjpe_se3_mm"]) < 0.05
    assert abs(m_mixed["te_m"] - m_plain["te_m"]) < 1e-4


def test_import_command_builds_the_same_session(scene, tmp_path, capsys):
    from trophies_graph.io import Calibration, write_calibration_toml

    s = synth.generate("static4", seed=4, frames=20, depth_grid=(512, 288)).session
    calib = Calibration(s.camera_names, [c.intrinsics for c in s.cameras], np.stack([c.pose("rig").w_T_c for c in s.cameras]))
    write_calibration_toml(tmp_path / "calib.toml", calib)
    det = []
    for i, c in enumerate(s.cameras):
        p = tmp_path / f"{c.name}.json"
        p.write_text(json.dumps(detector_frames(s, i, "coco_wholebody", style="mmpose1")))
        det.append(str(p))
    out = str(tmp_path / "session")
    assert main(["import", "vitpose", *det, "--calibration", str(tmp_path / "calib.toml"), "--out", out]) == 0
    # DUSt3R: one file for every view
    d, views = dust3r_output(s)
    np.savez(tmp_path / "dust3r.npz", **d)
    assert main(["import", "dust3r", str(tmp_path / "dust3r.npz"), "--base", out, "--out", out,
                 "--views", *[f"{c}:{t}" for c, t in views]]) == 0
    # HMR2: one .pt per camera with its batch fields and frames
    pts = []
    for i, c in enumerate(s.cameras):
        o, batch, frames = hmr2_output(s, i, 0)
        torch.save({**{k: torch.from_numpy(v) for k, v in o["pred_smpl_params"].items()},
                    "pred_cam": torch.from_numpy(o["pred_cam"]), "frames": torch.from_numpy(frames),
                    **{k: torch.from_numpy(v) for k, v in batch.items()}}, tmp_path / f"hmr2_{c.name}.pt")
        pts.append(str(tmp_path / f"hmr2_{c.name}.pt"))
    assert main(["import", "hmr2", *pts, "--base", out, "--out", out, "--root-offset", "zero",
                 "--model", "builtin"]) == 0
    assert "imported hmr2" in capsys.readouterr().out
    got = Session.load(out)
    assert got.layout == "coco23" and np.allclose(got.uv, s.uv, equal_nan=True, atol=1e-9)
    for c, w in zip(got.cameras, s.cameras):
        assert np.abs(c.pose("rig").w_T_c - w.pose("rig").w_T_c).max() < 1e-9
        assert np.abs(c.pose("dust3r").w_T_c - w.pose("dust3r").w_T_c).max() < 1e-9
    b, w = got.body_init, s.body_init
    assert np.array_equal(b.present, w.present)
    assert np.nanmax(np.abs(b.c_T_root - w.c_T_root)) < 1e-6 and np.nanmax(np.abs(b.theta - w.theta)) < 1e-9
    assert [d.source for d in got.depth] == ["dust3r"] * 4
    # a bad file is reported, not raised: front-end, field and fix
    bad = tmp_path / "bad.pt"
    torch.save({"global_orient": torch.zeros(3, 1, 3, 3)}, bad)
    assert main(["import", "hmr2", str(bad), "--base", out, "--out", out, "--camera", "cam0",
                 "--root-offset", "zero"]) == 2
    err = capsys.readouterr().err
    assert "hmr2: pred_smpl_params.global_orient: not a rotation matrix" in err and "fix:" in err


def test_import_command_depth_masks_imu_and_slam(tmp_path):
    from tests.test_frontends_native import droid_rows, metric_depth_maps, segmenter_labels, specific_force

    s = synth.generate("static4-2p", seed=5, frames=20).session
    base = dataclasses.replace(s, depth=(), masks=(), cameras=tuple(
        dataclasses.replace(c, gravity=None, gravity_sigma=None) for c in s.cameras))
    out = str(tmp_path / "s")
    base.save(out)
    zoe = [d for d in s.depth if d.source == "zoedepth"]
    files, masks, imus = [], [], []
    for i, (c, d, m) in enumerate(zip(s.cameras, zoe, s.masks)):
        np.savez(tmp_path / f"depth_{c.name}.npz", depth=metric_depth_maps(d), frames=d.frames)
        files.append(str(tmp_path / f"depth_{c.name}.npz"))
        np.save(tmp_path / f"masks_{c.name}.npy", segmenter_labels(m, [5 + i, 50 + i]))
        masks.append(str(tmp_path / f"masks_{c.name}.npy"))
        np.savetxt(tmp_path / f"imu_{c.name}.csv", np.column_stack([np.arange(10) * 0.01, specific_force(c.gravity, np.eye(3), 10)]),
                   delimiter=",")
        imus.append(str(tmp_path / f"imu_{c.name}.csv"))
    ids = tmp_path / "ids.json"
    ids.write_text(json.dumps({c.name: {str(5 + i): "person0", str(50 + i): "person1"} for i, c in enumerate(s.cameras)}))
    assert main(["import", "zoedepth", *files, "--base", out, "--out", out]) == 0
    assert main(["import", "sam2", *masks, "--base", out, "--out", out, "--ids", str(ids)]) == 0
    assert main(["import", "imu", *imus, "--base", out, "--out", out]) == 0
    got = Session.load(out)
    assert [(d.source, d.camera) for d in got.depth] == [("zoedepth", c) for c in s.camera_names]
    for g, w in zip(got.depth, zoe):
        assert np.allclose(g.values, w.values, equal_nan=True, atol=0, rtol=0) and np.array_equal(g.to_image, w.to_image)
    assert got.masks == s.masks
    for c, w in zip(got.cameras, s.cameras):
        assert np.abs(c.gravity - w.gravity).max() < 1e-12
    # SLAM trajectories of moving cameras, TUM files on the session clock
    e = synth.generate("ego4", seed=6, frames=20).session
    ebase = dataclasses.replace(e, cameras=tuple(dataclasses.replace(c, poses=tuple(p for p in c.poses if p.source != "slam"))
                                                 for c in e.cameras))
    eout = str(tmp_path / "e")
    ebase.save(eout)
    tums = []
    for c in e.cameras:
        np.savetxt(tmp_path / f"traj_{c.name}.txt", np.column_stack([e.times, droid_rows(c.pose("slam").w_T_c)]), fmt="%.17g")
        tums.append(str(tmp_path / f"traj_{c.name}.txt"))
    assert main(["import", "droid", *tums, "--base", eout, "--out", eout]) == 0
    for c, w in zip(Session.load(eout).cameras, e.cameras):
        assert c.pose("slam").frame == f"slam/{c.name}"
        assert np.abs(c.pose("slam").w_T_c - w.pose("slam").w_T_c).max() < 1e-9

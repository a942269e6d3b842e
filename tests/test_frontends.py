"""Front-end adapters, family by family: a synthetic scene written in the front-end's native
layout (objects, tensors and files), read back, must give the synthetic session's records
(cameras within 1e-6, bodies within 1e-6 m), and solving the result must give the estimate of
solving the synthetic session directly (≤ 1e-6)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from tests.test_frontends_native import (
    detector_frames,
    droid_rows,
    dust3r_output,
    hmr2_output,
    metric_depth_maps,
    segmenter_labels,
    specific_force,
)
from trophies_graph import synth
from trophies_graph.frontends import (
    FrontendError,
    body_views,
    dust3r_affine,
    from_frontends,
    read_depth,
    read_gravity,
    read_keypoints,
    read_masks,
    read_pointmaps,
    read_trajectory,
)
from trophies_graph.frontends._common import as_float
from trophies_graph.geometry import exp_so3, log_so3
from trophies_graph.session import Session, apply_affine
from trophies_graph.solvers.batch import SolverConfig, solve

TOL = 1e-6


@pytest.fixture(scope="module")
def scene():
    return synth.generate("static4", seed=0, frames=20, depth_grid=(512, 288))


@pytest.fixture(scope="module")
def scene2p():
    return synth.generate("static4-2p", seed=1, frames=20)


@pytest.fixture(scope="module")
def ego():
    return synth.generate("ego4", seed=2, frames=20)


def keypoints_only(s: Session) -> Session:
    return dataclasses.replace(s, body_init=None, masks=(), depth=())


def solve_quiet(s):
    return solve(s, config=SolverConfig(progress=False)).estimate


def assert_same_estimate(a, b, tol=TOL):
    assert np.abs(a.w_T_c - b.w_T_c).max() <= tol
    for pa, pb in zip(a.people, b.people):
        assert pa.person_id == pb.person_id
        assert np.abs(pa.joints - pb.joints).max() <= tol


def close(a, b, tol=TOL):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a.shape == b.shape and np.array_equal(np.isnan(a), np.isnan(b)) and (
        np.nan_to_num(np.abs(a - b)).max(initial=0.0) <= tol)


def test_tensor_inputs_reach_numpy_without_extra_copies():
    t64 = torch.arange(12, dtype=torch.float64).reshape(3, 4)
    a = as_float(t64, "test", "x", (3, 4))
    assert np.shares_memory(a, t64.numpy())  # CPU float64: no copy
    n64 = np.ones((2, 3))
    assert as_float(n64, "test", "x") is n64
    a32 = as_float(t64.float(), "test", "x")
    assert a32.dtype == np.float64 and np.array_equal(a32, t64.numpy())


# ====================================================================== 2D keypoints
def test_vitpose_wholebody_with_bystander_round_trips_and_solves(scene):
    s = keypoints_only(scene.session)
    rng = np.random.default_rng(0)
    dets = {c.name: detector_frames(s, i, "coco_wholebody", track_ids={0: 7}, bystander=True, rng=rng)
            for i, c in enumerate(s.cameras)}
    kp = read_keypoints(dets, layout="coco_wholebody", frontend="vitpose", ids={7: "person0"})
    assert kp.layout == "coco23" and kp.people == ("person0",)
    assert close(kp.uv, s.uv, 1e-12) and close(kp.conf, s.conf, 1e-12)
    assert np.isfinite(kp.boxes[s.observed.any(-1)]).all()
    built = from_frontends(s.cameras, keypoints=kp, times=s.times, contact=s.contact)
    assert_same_estimate(solve_quiet(built), solve_quiet(s))


def test_halpe26_mmpose1_json_file(scene, tmp_path):
    s = keypoints_only(scene.session)
    paths = {}
    for i, c in enumerate(s.cameras):
        paths[c.name] = tmp_path / f"{c.name}.json"
        paths[c.name].write_text(json.dumps(detector_frames(s, i, "halpe26", style="mmpose1")))
    kp = read_keypoints(paths, layout="halpe26", frontend="rtmpose", target_layout="coco23", max_people=1)
    assert kp.people == ("person0",)
    assert close(kp.uv, s.uv, 1e-9) and close(kp.conf, s.conf, 1e-12)
    halpe = read_keypoints(paths, layout="halpe26", max_people=1)
    assert halpe.layout == "halpe26"
    assert np.isnan(halpe.uv[..., 17:20, :]).all()  # head_top, neck, mid_hip were never detected


def test_coco17_results_solve_like_the_synthetic_coco17_session(scene, tmp_path):
    s = keypoints_only(scene.session)
    s17 = dataclasses.replace(s, layout="coco17", uv=s.uv[..., :17, :], conf=s.conf[..., :17],
                              contact=s.contact[..., :17])
    paths = []
    for i, c in enumerate(s.cameras):
        p = tmp_path / f"{c.name}_results.json"
        p.write_text(json.dumps(detector_frames(s, i, "coco17", style="coco")))
        paths.append(p)
    kp = read_keypoints(paths, cameras=s.camera_names, layout="coco17", max_people=1)
    assert close(kp.uv, s17.uv, 1e-9) and close(kp.conf, s17.conf, 1e-12)
    built = from_frontends(s.cameras, keypoints=kp, times=s.times, contact=s17.contact)
    assert_same_estimate(solve_quiet(built), solve_quiet(s17))


def test_two_people_openpose_style_and_tensor_arrays(scene2p):
    s = keypoints_only(scene2p.session)
    rng = np.random.default_rng(1)
    # OpenPose-style flat entries, per-camera tracker ids
    tids = {c.name: {0: 10 + i, 1: 20 + i} for i, c in enumerate(s.cameras)}
    dets = {c.name: detector_frames(s, i, "body25", style="openpose", track_ids=tids[c.name], rng=rng)
            for i, c in enumerate(s.cameras)}
    ids = {c: {v: f"person{h}" for h, v in m.items()} for c, m in tids.items()}
    kp = read_keypoints(dets, layout="body25", frontend="openpose", target_layout="coco23", ids=ids)
    assert kp.people == ("person0", "person1")
    assert close(kp.uv, s.uv, 1e-12) and close(kp.conf, s.conf, 1e-12)
    # the same as WholeBody (T, P, 133, 3) torch arrays, detections in swapped slots
    T, K = s.n_frames, s.n_keypoints
    arrays = {}
    for i, c in enumerate(s.cameras):
        k3 = np.zeros((T, 2, 133, 3))
        k3[:, ::-1, :K, :2] = np.nan_to_num(s.uv[i])
        k3[:, ::-1, :K, 2] = s.conf[i]
        arrays[c.name] = {"keypoints": torch.from_numpy(k3), "track_ids": torch.tensor([[1, 0]] * T)}
    kp2 = read_keypoints(arrays, layout="coco_wholebody", ids={0: "person0", 1: "person1"})
    assert close(kp2.uv, s.uv, 1e-12) and close(kp2.conf, s.conf, 1e-12)
    built = from_frontends(s.cameras, keypoints=kp2, times=s.times, contact=s.contact)
    assert_same_estimate(solve_quiet(built), solve_quiet(s))


# ====================================================================== body regressors
def _synth_sigmas(b, i, h):
    ok = b.present[i, :, h]
    return dict(rot_sigma=b.rot_sigma[i, ok, h], trans_sigma=b.trans_sigma[i, ok, h],
                theta_sigma=b.theta_sigma[i, ok, h], betas_sigma=b.betas_sigma[i, ok, h])


def test_hmr2_weak_perspective_round_trips_and_solves(scene):
    s = dataclasses.replace(scene.session, masks=(), depth=())
    b = s.body_init
    views = None
    for i, cam in enumerate(s.cameras):
        out, batch, frames = hmr2_output(s, i, 0)
        v = body_views("hmr2", out, batch=batch, camera=cam.name, person="person0", frames=frames, root_offset=0,
                       model=b.model, intrinsics=cam.intrinsics, **_synth_sigmas(b, i, 0))
        views = v if views is None else views + v
    init = views.to_body_init(s.camera_names, s.n_frames, s.people)
    for f in ("c_T_root", "theta", "betas", "rot_sigma", "trans_sigma", "theta_sigma", "betas_sigma"):
        assert close(getattr(init, f), getattr(b, f), TOL), f
    built = from_frontends(s.cameras, keypoints=read_keypoints(
        {c.name: detector_frames(s, i) for i, c in enumerate(s.cameras)}, layout="coco_wholebody", max_people=1),
        bodies=views, times=s.times, contact=s.contact)
    assert_same_estimate(solve_quiet(built), solve_quiet(s))


def test_hmr2_crop_camera_recovers_full_image_translation_within_1mm(scene):
    """Noise-free float32 HMR2 outputs (as the network writes them, on a torch device) of the
    true bodies, with an SMPL-like rest pelvis J₀: the full-image camera-frame translation."""
    s, truth = scene.session, scene.truth
    J0 = np.array([0.0018, -0.2233, 0.0282])
    C, T = s.n_cameras, s.n_frames
    gt = np.linalg.inv(truth.w_T_c)[:, :, None] @ truth.people[0].w_T_root[:, None, None]  # (T, C, 1, 4, 4)
    c_T_root = np.transpose(gt, (1, 0, 2, 3, 4))
    theta = np.broadcast_to(truth.people[0].theta[None, :, None], (C, T, 1, 69))
    betas = np.broadcast_to(truth.people[0].betas, (C, T, 1, len(truth.people[0].betas)))
    present = s.body_init.present
    nan = lambda a: np.where(present.reshape(present.shape + (1,) * (a.ndim - 3)), a, np.nan)
    clean = dataclasses.replace(s.body_init, c_T_root=nan(c_T_root), theta=nan(theta), betas=nan(betas))
    s_clean = dataclasses.replace(s, body_init=clean)
    worst = 0.0
    for i, cam in enumerate(s.cameras):
        out, batch, frames = hmr2_output(s_clean, i, 0, root_offset=J0, dtype=np.float32)
        out = {"pred_smpl_params": {k: torch.from_numpy(v) for k, v in out["pred_smpl_params"].items()},
               "pred_cam": torch.from_numpy(out["pred_cam"])}
        v = body_views("hmr2", out, batch={k: torch.from_numpy(x) for k, x in batch.items()}, camera=cam.name,
                       person="person0", frames=frames, root_offset=J0, intrinsics=cam.intrinsics)
        worst = max(worst, np.abs(v.c_T_root[:, :3, 3] - clean.c_T_root[i, frames, 0, :3, 3]).max())
        assert np.abs(v.c_T_root[:, :3, :3] - clean.c_T_root[i, frames, 0, :3, :3]).max() < 1e-6
    assert worst < 1e-3, worst
    print(f"HMR2 float32 crop camera → full-image translation: max error {worst * 1e3:.4f} mm")


def test_tram_and_gvhmr_files(scene, tmp_path):
    s = scene.session
    b = s.body_init
    i, cam = 2, s.cameras[2]
    ok = b.present[i, :, 0]
    frames = np.flatnonzero(ok)
    R_body = torch.from_numpy(exp_so3(b.theta[i, ok, 0].reshape(-1, 23, 3)))
    R_root = torch.from_numpy(b.c_T_root[i, ok, 0, :3, :3])
    tram = {"pred_rotmat": torch.cat([R_root[:, None], R_body], 1).numpy(), "pred_shape": b.betas[i, ok, 0],
            "pred_trans": b.c_T_root[i, ok, 0, None, :3, 3], "frame": frames}
    np.save(tmp_path / "hps_track_0.npy", tram, allow_pickle=True)
    with pytest.raises(FrontendError, match="allow_pickle"):
        body_views("tram", tmp_path / "hps_track_0.npy", camera=cam.name, person="person0", root_offset=0)
    v = body_views("tram", tmp_path / "hps_track_0.npy", camera=cam.name, person="person0", root_offset=0,
                   model=b.model, allow_pickle=True)
    assert np.array_equal(v.frame, frames)
    assert close(v.c_T_root, b.c_T_root[i, ok, 0]) and close(v.theta, b.theta[i, ok, 0]) and close(v.betas, b.betas[i, ok, 0])
    # GVHMR: axis-angle, SMPL-X's 21 body joints (SMPL's hand joints come back as 0)
    gv = {"smpl_params_incam": {"global_orient": torch.from_numpy(log_so3(b.c_T_root[i, ok, 0, :3, :3])),
                                "body_pose": torch.from_numpy(b.theta[i, ok, 0, :63].copy()),
                                "betas": torch.from_numpy(b.betas[i, ok, 0].copy()),
                                "transl": torch.from_numpy(b.c_T_root[i, ok, 0, :3, 3].copy())}}
    torch.save(gv, tmp_path / "hmr4d_results.pt")
    g = body_views("gvhmr", tmp_path / "hmr4d_results.pt", camera=cam.name, person="person0", frames=frames,
                   root_offset=0, model=b.model)
    assert close(g.c_T_root, b.c_T_root[i, ok, 0]) and close(g.theta[:, :63], b.theta[i, ok, 0, :63])
    assert np.abs(g.theta[:, 63:]).max() < 1e-12


# ====================================================================== pointmaps
def test_dust3r_pointmaps_round_trip_and_solve(scene, tmp_path):
    s = dataclasses.replace(scene.session, masks=(), body_init=None)
    s = dataclasses.replace(s, depth=tuple(d for d in s.depth if d.source == "dust3r"))
    out, views = dust3r_output(s)
    ref = s.cameras[0].pose("dust3r")
    np.savez(tmp_path / "scene.npz", **out)
    for src in (tmp_path / "scene.npz",
                {"pts3d": [torch.from_numpy(p) for p in out["pts3d"]], "conf": torch.from_numpy(out["conf"]),
                 "im_poses": torch.from_numpy(out["im_poses"]), "focals": torch.from_numpy(out["focals"]),
                 "pp": out["pp"]}):
        pm = read_pointmaps(src, views=views, original_size=(1920, 1080), size=512,
                            sigma_rot=ref.sigma_rot, sigma_trans=ref.sigma_trans, rel_error=0.01)
        for c in s.cameras:
            want = c.pose("dust3r")
            got = pm.poses[c.name]
            assert got.frame == "dust3r" and got.up_to_scale and got.source == "dust3r"
            assert close(got.w_T_c, want.w_T_c, 1e-9) and got.sigma_trans == want.sigma_trans
            intr = pm.intrinsics[c.name]
            assert abs(intr.fx - c.intrinsics.fx) < 1e-9 and abs(intr.cx - c.intrinsics.cx) < 1e-9
        for got, want in zip(pm.depth, s.depth):
            assert got.camera == want.camera and got.kind == "pointmap" and not got.scale_known
            assert np.array_equal(got.to_image, want.to_image) and np.array_equal(got.frames, want.frames)
            assert close(got.values, want.values, 1e-9) and close(got.conf, want.conf, 0.0)
    cams = [dataclasses.replace(c, poses=tuple(p for p in c.poses if p.source == "rig")) for c in s.cameras]
    kp = read_keypoints({c.name: detector_frames(s, i) for i, c in enumerate(s.cameras)}, layout="coco_wholebody",
                        max_people=1)
    built = from_frontends(cams, keypoints=kp, pointmaps=pm, times=s.times, contact=s.contact)
    for c, w in zip(built.cameras, s.cameras):
        assert c.pose_sources == w.pose_sources
    assert_same_estimate(solve_quiet(built), solve_quiet(s))


def test_resized_cropped_grids_map_keypoints_and_pointmaps_to_the_same_original_pixels(scene):
    """DUSt3R 224 (short side 224, centre crop) and 512 with a crop (a 1000×700 image): keypoints
    detected on the network's image and pointmap points both come back to the original pixels
    (≤ 1e-6 px)."""
    from trophies_graph.camera import Intrinsics, project, undistort_pixels

    s = scene.session
    cam = s.cameras[1]
    for intr, size in ((cam.intrinsics, 224), (Intrinsics(700.0, 700.0, 498.3, 351.2, 1000, 700), 512)):
        A, (gw, gh) = dust3r_affine(intr.width, intr.height, size)
        Ainv = np.linalg.inv(np.vstack([A, [0, 0, 1]]))[:2]
        # keypoints: original pixels → the network image (what a detector run there reports) → back
        uv = s.uv[1, :, 0].reshape(-1, 2) * np.array([intr.width / 1920, intr.height / 1080])
        k3 = np.concatenate([apply_affine(Ainv, uv), np.where(np.isfinite(uv[:, :1]), 0.9, 0.0)], 1)
        det = np.zeros((s.n_frames, 1, 26, 3))
        det[:, 0, :23] = np.nan_to_num(k3.reshape(s.n_frames, 23, 3))
        det[:, 0, :23, 2] = np.where(np.isfinite(uv[:, 0]).reshape(s.n_frames, 23), 0.9, 0.0)
        # halpe26 puts the feet elsewhere: write the 23 coco23 points into their halpe slots
        from trophies_graph.body.layouts import LAYOUTS

        halpe = np.zeros_like(det)
        for k, n in enumerate(LAYOUTS["coco23"]):
            halpe[:, 0, LAYOUTS["halpe26"].index(n)] = det[:, 0, k]
        kp = read_keypoints({"c": {"keypoints": halpe}}, layout="halpe26", target_layout="coco23",
                            max_people=1, to_image=A)
        got = kp.uv[0, :, 0].reshape(-1, 2)
        ok = np.isfinite(uv[:, 0])
        assert np.abs(got[ok] - uv[ok]).max() < 1e-6
        # pointmap: camera-frame points on the rays of the grid pixels
        gy, gx = np.mgrid[0:gh, 0:gw]
        grid = np.stack([gx, gy], -1).reshape(-1, 2).astype(float)
        rays = undistort_pixels(intr, apply_affine(A, grid)).rays
        pts = (rays / rays[:, 2:3] * (3.0 + 0.01 * gx.reshape(-1, 1))).reshape(1, gh, gw, 3)
        pm = read_pointmaps({"pts3d": pts, "conf": np.full((1, gh, gw), 5.0), "im_poses": np.eye(4)[None]},
                            views=[("c", 0)], original_size=(intr.width, intr.height), size=size)
        back = project(intr, np.eye(4), pm.depth[0].values[0].reshape(-1, 3)).uv
        assert np.abs(back - apply_affine(pm.depth[0].to_image, grid)).max() < 1e-6


# ====================================================================== SLAM trajectories (moving cameras)
def test_droid_trajectories_and_moving_dust3r_keyframes(ego, tmp_path):
    s = ego.session
    T = s.n_frames
    trajs, pms = [], []
    for i, c in enumerate(s.cameras):
        want = c.pose("slam")
        rows = droid_rows(want.w_T_c)
        kw = dict(camera=c.name, sigma_rot=want.sigma_rot, sigma_trans=want.sigma_trans)
        if i == 0:  # traj_est as a tensor
            tr = read_trajectory(torch.from_numpy(rows), n_frames=T, **kw)
        elif i == 1:  # TUM text file with timestamps on the session clock
            np.savetxt(tmp_path / "traj.txt", np.column_stack([s.times, rows]), fmt="%.17g",
                       header="timestamp tx ty tz qx qy qz qw")
            tr = read_trajectory(tmp_path / "traj.txt", times=s.times, n_frames=T, **kw)
        elif i == 2:  # MonST3R-style wxyz quaternions
            wxyz = np.column_stack([s.times, rows[:, :3], rows[:, 6], rows[:, 3:6]])
            np.savetxt(tmp_path / "pred_traj.txt", wxyz, fmt="%.17g")
            tr = read_trajectory(tmp_path / "pred_traj.txt", quat_order="wxyz", times=s.times, n_frames=T, **kw)
        else:  # DROID-SLAM reconstruction folder: world → camera keyframes + stream indices
            folder = tmp_path / "reconstruction"
            folder.mkdir()
            key = np.arange(0, T, 3)
            np.save(folder / "poses.npy", droid_rows(np.linalg.inv(want.w_T_c[key])))
            np.save(folder / "tstamps.npy", key.astype(np.float32))
            tr = read_trajectory(folder, n_frames=T, **kw)
            assert np.array_equal(tr.poses.frames, key)
            assert close(tr.poses.w_T_c, want.w_T_c[key], 1e-9)
            tr = read_trajectory(rows, n_frames=T, **kw)
        assert tr.poses.frame == f"slam/{c.name}" and tr.poses.up_to_scale
        assert close(tr.poses.w_T_c, want.w_T_c, 1e-9)
        trajs.append(tr)
    # DUSt3R keyframes of moving cameras (every 10 frames)
    d = s.cameras[0].pose("dust3r")
    views, pts, conf, poses = [], [], [], []
    for c in s.cameras:
        p = c.pose("dust3r")
        rec = next(r for r in s.depth if r.camera == c.name and r.source == "dust3r")
        for n, t in enumerate(p.frames):
            views.append((c.name, int(t)))
            pts.append(np.nan_to_num(rec.values[n], nan=1.0))
            conf.append(np.where(rec.valid[n], rec.conf[n], 1.0))
            poses.append(p.w_T_c[n])
    pm = read_pointmaps({"pts3d": np.stack(pts), "conf": np.stack(conf), "im_poses": np.stack(poses)}, views=views,
                        points_frame="camera", to_image=rec.to_image, sigma_rot=d.sigma_rot, sigma_trans=d.sigma_trans)
    gravity = [read_gravity(c.gravity, camera=c.name, convention="gravity", static=False, n_frames=T)
               for c in s.cameras]
    cams = [dataclasses.replace(c, poses=()) for c in s.cameras]
    kp = read_keypoints({c.name: detector_frames(s, i, track_ids={h: h for h in range(s.n_people)})
                         for i, c in enumerate(s.cameras)}, layout="coco_wholebody",
                        ids={h: p for h, p in enumerate(s.people)}, people=s.people)
    built = from_frontends(cams, keypoints=kp, pointmaps=pm, trajectories=trajs, gravity=gravity, times=s.times)
    for c, w in zip(built.cameras, s.cameras):
        assert not c.static and set(c.pose_sources) == set(w.pose_sources)
        for src in w.pose_sources:
            assert close(c.pose(src).w_T_c, w.pose(src).w_T_c, 1e-9)
            assert c.pose(src).frame == w.pose(src).frame
            assert (c.pose(src).frames is None) == (w.pose(src).frames is None)
        assert close(c.gravity, w.gravity, 1e-12)
    for got in built.depth:
        want = next(r for r in s.depth if r.camera == got.camera and r.source == "dust3r")
        assert np.array_equal(got.frames, want.frames) and close(got.values, want.values, 1e-9)


# ====================================================================== metric depth, masks, IMU
def test_metric_depth_arrays_npy_and_16bit_png(scene, tmp_path):
    import cv2

    s = scene.session
    for c in s.cameras:
        want = next(d for d in s.depth if d.camera == c.name and d.source == "zoedepth")
        maps = metric_depth_maps(want)
        got = read_depth(torch.from_numpy(maps)[:, None], camera=c.name, frames=want.frames, original_size=(1920, 1080),
                         rel_error=want.rel_error)
        assert got == want  # exact: same arrays, affine, flags
        np.save(tmp_path / f"{c.name}.npy", maps[0])
        assert read_depth([tmp_path / f"{c.name}.npy"], camera=c.name, frames=want.frames, source="zoedepth",
                          original_size=(1920, 1080), rel_error=want.rel_error) == want
    png = tmp_path / "depth.png"
    cv2.imwrite(str(png), np.round(maps[0] * 256).astype(np.uint16))
    got = read_depth([png], camera=c.name, frames=want.frames, original_size=(1920, 1080), max_depth=80.0)
    assert close(got.values, want.values, 0.5 / 256 + 1e-12)  # 16-bit PNG holds depth·256


def test_segmenter_masks_round_trip_and_identity_check(scene2p, tmp_path):
    s = scene2p.session
    objs = {c.name: [3 + i, 20 - i] for i, c in enumerate(s.cameras)}  # per-video object ids
    ids = {c: {o: s.people[h] for h, o in enumerate(v)} for c, v in objs.items()}
    segs = []
    for i, (c, m) in enumerate(zip(s.cameras, s.masks)):
        labels = segmenter_labels(m, objs[c.name])
        if i == 0:  # Grounded-SAM-2 folder, with a chair the json labels as such
            (tmp_path / "mask_data").mkdir()
            (tmp_path / "json_data").mkdir()
            for n, t in enumerate(m.frames):
                lab = labels[n].copy()
                lab[:2, :2] = 42
                np.save(tmp_path / "mask_data" / f"mask_{t:05d}.npy", lab)
                meta = {"mask_name": f"mask_{t:05d}.npy", "labels": {
                    str(o): {"instance_id": o, "class_name": "person"} for o in objs[c.name]}}
                meta["labels"]["42"] = {"instance_id": 42, "class_name": "chair"}
                (tmp_path / "json_data" / f"mask_{t:05d}.json").write_text(json.dumps(meta))
            seg = read_masks(tmp_path, camera=c.name, frontend="grounded_sam2", ids=ids, original_size=(1920, 1080))
        elif i == 1:  # SAM 2 video: per frame {obj_id: mask logits (1, h, w)}
            per = [{o: torch.from_numpy(np.where(labels[n] == o, 5.0, -5.0)[None]) for o in objs[c.name]}
                   for n in range(len(m.frames))]
            seg = read_masks(per, camera=c.name, frames=m.frames, ids=ids, original_size=(1920, 1080))
        else:
            seg = read_masks(torch.from_numpy(labels.astype(np.int32)), camera=c.name, frames=m.frames, ids=ids,
                             original_size=(1920, 1080))
        assert seg.to_person_masks(s.people) == m
        segs.append(seg)
    kp = read_keypoints({c.name: detector_frames(s, i, track_ids={0: 0, 1: 1}) for i, c in enumerate(s.cameras)},
                        layout="coco_wholebody", ids={0: "person0", 1: "person1"})
    built = from_frontends(s.cameras, keypoints=kp, masks=segs, times=s.times)
    assert built.masks == s.masks
    # camera 2's segmenter ids swapped: its masks say person1 where the keypoints say person0
    swapped = dict(ids, **{s.cameras[2].name: {o: s.people[1 - h] for h, o in enumerate(objs[s.cameras[2].name])}})
    bad = list(segs)
    bad[2] = read_masks(segmenter_labels(s.masks[2], objs[s.cameras[2].name]), camera=s.cameras[2].name,
                        frames=s.masks[2].frames, ids=swapped, original_size=(1920, 1080))
    with pytest.raises(FrontendError, match=r"cam2.*disagree on who is who.*fix: .*ids\['cam2'\]"):
        from_frontends(s.cameras, keypoints=kp, masks=bad, times=s.times)


def test_imu_gravity_static_and_moving(scene, ego):
    rng = np.random.default_rng(5)
    from scipy.spatial.transform import Rotation

    for c in scene.session.cameras:
        c_R_imu = Rotation.random(random_state=rng).as_matrix()
        acc = specific_force(c.gravity, c_R_imu, n=50)
        g = read_gravity(torch.from_numpy(acc), camera=c.name, c_R_imu=c_R_imu, sigma=c.gravity_sigma)
        assert close(g.gravity, c.gravity, 1e-12) and g.sigma == c.gravity_sigma
    s = ego.session
    c = s.cameras[1]
    phone = np.diag([1.0, -1.0, -1.0])
    acc = specific_force(c.gravity, phone)
    ts = np.repeat(s.times, 3) + np.tile([-0.004, 0.0, 0.004], s.n_frames)  # 90 Hz IMU around each frame
    g = read_gravity(np.column_stack([ts, np.repeat(acc, 3, axis=0)]), camera=c.name, c_R_imu="phone_back_camera",
                     static=False, times=s.times, n_frames=s.n_frames)
    assert close(g.gravity, c.gravity, 1e-12)

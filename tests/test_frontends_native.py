"""Synthetic scenes written in each front-end's native layout (helpers for the front-end tests),
and checks that these emulations obey the geometry of the projects they stand for.

Each writer starts from a ``trophies_graph.synth`` session and produces what the real project
would have written for that scene: detector instances with boxes and track ids (missing
keypoints as score 0), HMR2's weak-perspective crop camera derived from the image geometry of
the crop, DUSt3R's world-frame pointmaps on its 512-wide grid with its camera-to-world poses and
grid-pixel focals, DROID-SLAM's ``tx ty tz qx qy qz qw`` rows, metric depth maps with 0 for "no
value", segmenter label images with per-video object ids, accelerometer specific force.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from trophies_graph import synth
from trophies_graph.camera import project
from trophies_graph.frontends import dust3r_affine, read_pointmaps
from trophies_graph.frontends.keypoints import NATIVE_LAYOUTS
from trophies_graph.geometry import exp_so3
from trophies_graph.session import apply_affine

HMR2_F, HMR2_CROP = 5000.0, 256.0


# ====================================================================== writers
def detector_frames(session, i, layout="coco_wholebody", *, style="mmpose0", track_ids=None, bystander=False,
                    rng=None):
    """Camera ``i`` of ``session`` as per-frame detector instances in ``layout``'s slots.

    ``style``: "mmpose0" (ViTPose ``pose_results``: keypoints K×3, bbox [x1, y1, x2, y2, score]),
    "mmpose1" (inferencer: {"frame_id", "instances": [keypoints K×2, keypoint_scores, bbox [[…]],
    bbox_score]}), "openpose" (flat pose_keypoints_2d, person_id), "coco" (flat results list).
    ``track_ids``: person index → track id (None: no ids). ``bystander`` adds an untracked-person
    detection (track id 99) per frame; ``rng`` shuffles the instances of each frame."""
    names = NATIVE_LAYOUTS[layout]
    src = session.keypoint_names
    K = len(names)
    T, H = session.n_frames, session.n_people
    frames = []
    coco = []
    for t in range(T):
        insts = []
        for h in range(H):
            uv, conf = session.uv[i, t, h], session.conf[i, t, h]
            if not np.isfinite(uv[:, 0]).any():
                continue
            kp = np.zeros((K, 3))
            for k, n in enumerate(src):
                if n in names and np.isfinite(uv[k, 0]):
                    kp[names.index(n)] = [uv[k, 0], uv[k, 1], conf[k]]
            ok = kp[:, 2] > 0
            box = [*kp[ok, :2].min(0) - 10, *kp[ok, :2].max(0) + 10]
            insts.append((h, kp, box))
        if bystander:
            kp = np.zeros((K, 3))
            kp[:, 0], kp[:, 1], kp[:, 2] = 100 + np.arange(K), 200.0, 0.9
            insts.append((-1, kp, [90.0, 190.0, 100.0 + K + 10, 210.0]))
        if rng is not None:
            insts = [insts[j] for j in rng.permutation(len(insts))]
        out = []
        for h, kp, box in insts:
            tid = 99 if h < 0 else (None if track_ids is None else track_ids[h])
            if style == "mmpose0":
                d = {"keypoints": kp.copy(), "bbox": np.array([*box, 0.95])}
                if tid is not None:
                    d["track_id"] = tid
            elif style == "mmpose1":
                d = {"keypoints": kp[:, :2].tolist(), "keypoint_scores": kp[:, 2].tolist(),
                     "bbox": [list(map(float, box))], "bbox_score": 0.95}
                if tid is not None:
                    d["track_id"] = tid
            elif style == "openpose":
                d = {"pose_keypoints_2d": kp.ravel().tolist(), "person_id": [-1 if tid is None else tid]}
            elif style == "coco":
                d = {"image_id": t, "category_id": 1, "keypoints": kp.ravel().tolist(), "score": 0.9,
                     "bbox": [box[0], box[1], box[2] - box[0], box[3] - box[1]]}
                if tid is not None:
                    d["track_id"] = tid
                coco.append(d)
                continue
            out.append(d)
        frames.append({"frame_id": t, "instances": out} if style == "mmpose1" else out)
    return coco if style == "coco" else frames


def hmr2_output(session, i, h, *, root_offset=np.zeros(3), dtype=np.float64):
    """HMR2 ``(out, batch, frames)`` for the views of person ``h`` in camera ``i`` with a
    body_init estimate: rotation matrices, betas and the weak-perspective crop camera
    ``pred_cam`` = [s, tx, ty] of a square box around the person, derived from where the SMPL
    origin (pelvis − J₀) projects in the 256-px crop and how large a metre appears there."""
    b = session.body_init
    ok = b.present[i, :, h]
    frames = np.flatnonzero(ok)
    c_T_root = b.c_T_root[i, ok, h]
    intr = session.cameras[i].intrinsics
    N = len(frames)
    origin = c_T_root[:, :3, 3] - root_offset  # SMPL's transl: the mesh origin in the camera frame
    u0 = intr.fx * origin[:, 0] / origin[:, 2] + intr.cx
    v0 = intr.fy * origin[:, 1] / origin[:, 2] + intr.cy
    uvk = session.uv[i, frames, h]
    centre = np.column_stack([np.nanmean(uvk[..., 0], axis=1), np.nanmean(uvk[..., 1], axis=1)])
    size = 1.2 * np.nanmax(np.nanmax(uvk, axis=1) - np.nanmin(uvk, axis=1), axis=1) + 20.0
    px_per_m = intr.fx / origin[:, 2] * HMR2_CROP / size  # metre → crop pixels at the origin's depth
    s = 2.0 * px_per_m / HMR2_CROP  # weak perspective: crop pixel = 128·(1 + s·x)
    u_crop = (u0 - (centre[:, 0] - size / 2)) * HMR2_CROP / size
    v_crop = (v0 - (centre[:, 1] - size / 2)) * HMR2_CROP / size
    tx = (u_crop / (HMR2_CROP / 2) - 1.0) / s
    ty = (v_crop / (HMR2_CROP / 2) - 1.0) / s
    out = {
        "pred_smpl_params": {
            "global_orient": c_T_root[:, None, :3, :3].astype(dtype),
            "body_pose": exp_so3(b.theta[i, ok, h].reshape(N, 23, 3)).astype(dtype),
            "betas": b.betas[i, ok, h].astype(dtype),
        },
        "pred_cam": np.column_stack([s, tx, ty]).astype(dtype),
    }
    batch = {"box_center": centre.astype(dtype), "box_size": size.astype(dtype),
             "img_size": np.tile([intr.width, intr.height], (N, 1)).astype(dtype)}
    return out, batch, frames


def dust3r_output(session):
    """DUSt3R GlobalAligner-style outputs of the static cameras' frame-0 images (512 px grid):
    world-frame ``pts3d``, ``conf`` (1, its floor, where the scene has no point), camera →
    world ``im_poses`` (the session's "dust3r" poses), grid-pixel ``focals`` and ``pp``."""
    pts, conf, poses, focals, pp, views = [], [], [], [], [], []
    for c, cam in enumerate(session.cameras):
        rec = next(d for d in session.depth if d.camera == cam.name and d.source == "dust3r")
        T = cam.pose("dust3r").w_T_c
        P = rec.values[0]
        ok = np.isfinite(P[..., 0])
        Pw = np.where(ok[..., None], P @ T[:3, :3].T + T[:3, 3], T[:3, 3] + 1.0)
        pts.append(Pw)
        conf.append(np.where(ok, rec.conf[0], 1.0))
        poses.append(T)
        A = rec.to_image
        focals.append(cam.intrinsics.fx / A[0, 0])
        pp.append([(cam.intrinsics.cx - A[0, 2]) / A[0, 0], (cam.intrinsics.cy - A[1, 2]) / A[1, 1]])
        views.append((cam.name, int(rec.frames[0])))
    return {"pts3d": np.stack(pts), "conf": np.stack(conf), "im_poses": np.stack(poses),
            "focals": np.array(focals)[:, None], "pp": np.array(pp)}, views


def droid_rows(w_T_c):
    """(N, 7) camera → world rows tx ty tz qx qy qz qw (DROID-SLAM's traj_est)."""
    q = Rotation.from_matrix(w_T_c[:, :3, :3]).as_quat()
    return np.column_stack([w_T_c[:, :3, 3], q])


def metric_depth_maps(rec):
    """A metric depth source's maps as a depth network writes them: 0 where there is no value."""
    return np.nan_to_num(rec.values, nan=0.0)


def segmenter_labels(mask_rec, obj_of_person):
    """PersonMasks labels (h + 1) → a video segmenter's object ids (``obj_of_person[h]``)."""
    out = np.zeros(mask_rec.labels.shape, np.uint16)
    for h, obj in enumerate(obj_of_person):
        out[mask_rec.labels == h + 1] = obj
    return out


def specific_force(g_c, c_R_imu, n=1):
    """What an accelerometer at rest reads (m/s², pointing up) for gravity ``g_c`` (down, camera
    frame), in IMU axes; ``n`` identical readings (or one per row of g_c (T, 3))."""
    g = np.atleast_2d(g_c)
    a = -9.81 * g @ c_R_imu  # imu_R_c · (−g·9.81)
    return np.repeat(a, n, axis=0) if len(a) == 1 else a


# ====================================================================== checks of the emulations
@pytest.fixture(scope="module")
def scene512():
    return synth.generate("static4", seed=3, frames=20, depth_grid=(512, 288))


def test_dust3r_rule_matches_pil_resize_and_crop():
    """dust3r_affine places every grid pixel where PIL's resize + crop of DUSt3R takes it from:
    an image whose value is its own x (or y) coordinate, resized and cropped exactly as DUSt3R's
    load_images does, holds at each grid pixel the original coordinate the affine gives."""
    from PIL import Image

    for W, H, size in ((1000, 700, 512), (1920, 1088, 512), (1920, 1080, 224), (640, 640, 512)):
        A, (gw, gh) = dust3r_affine(W, H, size)
        ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
        long_side = round(size * max(W / H, H / W)) if size == 224 else size
        new = (int(round(W * long_side / max(W, H))), int(round(H * long_side / max(W, H))))
        cx, cy = new[0] // 2, new[1] // 2
        if size == 224:
            box = (cx - min(cx, cy), cy - min(cx, cy), cx + min(cx, cy), cy + min(cx, cy))
        else:
            hw, hh = ((2 * cx) // 16) * 8, ((2 * cy) // 16) * 8
            if new[0] == new[1]:
                hh = 3 * hw // 4
            box = (cx - hw, cy - hh, cx + hw, cy + hh)
        got = []
        for ramp in (xs, ys):
            interp = Image.LANCZOS if max(W, H) > long_side else Image.BICUBIC  # as DUSt3R
            img = Image.fromarray(ramp, mode="F").resize(new, interp).crop(box)
            got.append(np.asarray(img, dtype=np.float64))
        assert got[0].shape == (gh, gw)
        gy, gx = np.mgrid[0:gh, 0:gw]
        want = apply_affine(A, np.stack([gx, gy], -1).astype(float))
        # the ramp stays linear away from the border; PIL's float resampling is good to ~0.02 px,
        # a half-pixel convention error would be (1/s − 1)/2 ≈ 0.5 px
        inner = (slice(6, -6), slice(6, -6))
        assert np.abs(got[0][inner] - want[..., 0][inner]).max() < 0.05
        assert np.abs(got[1][inner] - want[..., 1][inner]).max() < 0.05


def test_dust3r_512_rule_is_the_generators_grid(scene512):
    """static4 images are 1920×1080: DUSt3R's 512 rule gives a 512×288 grid, no crop, and the
    synthetic pointmaps' transform exactly (so the emulated outputs are DUSt3R's geometry)."""
    s = scene512.session
    A, grid = dust3r_affine(1920, 1080, 512)
    assert grid == (512, 288)
    rec = next(d for d in s.depth if d.source == "dust3r")
    assert rec.values.shape[1:3] == (288, 512)
    assert np.array_equal(A, rec.to_image)


def test_hmr2_emulation_reprojects_into_its_crop(scene512):
    """The emulated weak-perspective camera puts the SMPL origin where the crop sees it: the
    crop camera (focal 5000 px on 256 px, translation [tx, ty, 2·5000/(256 s)]) maps the origin to
    the crop pixel of its full-image projection."""
    s = scene512.session
    out, batch, frames = hmr2_output(s, 1, 0)
    intr = s.cameras[1].intrinsics
    origin = s.body_init.c_T_root[1, frames, 0, :3, 3]
    sc, tx, ty = out["pred_cam"].T
    tz = 2 * HMR2_F / (HMR2_CROP * sc)
    u_crop = HMR2_F * tx / tz + HMR2_CROP / 2
    u_full = intr.fx * origin[:, 0] / origin[:, 2] + intr.cx
    b, c = batch["box_size"], batch["box_center"]
    assert np.allclose(u_crop, (u_full - (c[:, 0] - b / 2)) * HMR2_CROP / b, atol=1e-9)


def test_pointmap_points_project_to_their_original_pixels(scene512):
    """A noise-free DUSt3R pointmap read back: every point, projected by the original camera,
    lands on the original pixel to_image gives for its grid pixel (≤ 1e-6 px)."""
    s = scene512.session
    out, views = dust3r_output(s)
    # noise-free: rebuild the pointmap of camera 0 on the rays of its grid pixels
    rec = next(d for d in s.depth if d.source == "dust3r" and d.camera == s.cameras[0].name)
    from trophies_graph.camera import undistort_pixels

    intr = s.cameras[0].intrinsics
    gh, gw = rec.values.shape[1:3]
    gy, gx = np.mgrid[0:gh, 0:gw]
    pix = apply_affine(rec.to_image, np.stack([gx, gy], -1).reshape(-1, 2).astype(float))
    rays = undistort_pixels(intr, pix).rays
    depth = 2.0 + (gx.ravel() % 7) * 0.3
    pc = rays / rays[:, 2:3] * depth[:, None]
    T = s.cameras[0].pose("dust3r").w_T_c
    out["pts3d"][0] = (pc @ T[:3, :3].T + T[:3, 3]).reshape(gh, gw, 3)
    out["conf"][0] = 2.0
    pm = read_pointmaps(out, views=views, original_size=(1920, 1080), size=512)
    got = pm.depth[0].values[0].reshape(-1, 3)
    uv = project(intr, np.eye(4), got).uv
    assert np.abs(uv - apply_affine(pm.depth[0].to_image, np.stack([gx, gy], -1).reshape(-1, 2).astype(float))).max() < 1e-6

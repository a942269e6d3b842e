"""Bad front-end outputs raise InputError naming the front-end, the field and the fix."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.test_frontends_native import detector_frames, droid_rows, dust3r_output, hmr2_output
from trophies_graph import synth
from trophies_graph.errors import InputError
from trophies_graph.frontends import (
    FrontendError,
    Trajectory,
    body_views,
    from_frontends,
    read_depth,
    read_gravity,
    read_keypoints,
    read_masks,
    read_pointmaps,
    read_trajectory,
)
from trophies_graph.session import CameraPoses


@pytest.fixture(scope="module")
def s():
    return synth.generate("static4", seed=6, frames=20, depth_grid=(512, 288)).session


def expect(fn, frontend, field, *words):
    with pytest.raises(FrontendError) as info:
        fn()
    exc = info.value
    assert isinstance(exc, InputError)
    msg = str(exc)
    assert msg.startswith(f"{frontend}: ") and exc.frontend == frontend, msg
    assert field in exc.field, msg
    assert "; fix: " in msg and exc.fix, msg
    for w in words:
        assert w in msg, msg
    return msg


def _hmr2(s, **change):
    out, batch, frames = hmr2_output(s, 0, 0)
    out["pred_smpl_params"].update(change)
    return lambda **kw: body_views("hmr2", out, batch=batch, camera="cam0", person="person0", frames=frames,
                                   **{"root_offset": 0, "intrinsics": s.cameras[0].intrinsics, **kw})


def test_wrong_shapes_and_dtypes(s):
    out, _, _ = hmr2_output(s, 0, 0)
    N = len(out["pred_cam"])
    expect(_hmr2(s, body_pose=torch.zeros(N, 22, 3, 3)), "hmr2", "pred_smpl_params.body_pose", f"{N}×23×3×3", "got 20×22")
    expect(_hmr2(s, betas=torch.zeros(N + 1, 10)), "hmr2", "pred_smpl_params.betas", "expected shape")
    dets = {"cam0": {"keypoints": torch.zeros(20, 1, 133, 3, dtype=torch.int64)}}
    expect(lambda: read_keypoints(dets, layout="coco_wholebody", max_people=1), "vitpose", "cam0.keypoints",
           "floating-point", "torch.int64")
    dets = {"cam0": {"keypoints": torch.zeros(20, 1, 17, 3)}}
    expect(lambda: read_keypoints(dets, layout="coco_wholebody", max_people=1), "vitpose", "cam0.keypoints", "133")
    expect(lambda: read_masks(torch.rand(3, 27, 48), camera="cam0", original_size=(1920, 1080)), "sam2", "masks",
           "integer")
    expect(lambda: read_depth(np.zeros((2, 27, 48)), camera="cam0", frames=[0], original_size=(1920, 1080)),
           "zoedepth", "maps", "N = 1")
    expect(lambda: read_gravity(np.zeros((4, 2)), camera="cam0"), "imu", "readings", "N×3")


def test_rotation_matrices_that_are_not_rotations(s):
    out, _, _ = hmr2_output(s, 0, 0)
    go = out["pred_smpl_params"]["global_orient"]
    expect(_hmr2(s, global_orient=2.0 * go), "hmr2", "pred_smpl_params.global_orient", "not a rotation matrix")
    refl = go.copy()
    refl[..., 0] *= -1  # det = −1
    expect(_hmr2(s, global_orient=refl), "hmr2", "pred_smpl_params.global_orient", "det")
    six = out["pred_smpl_params"]["body_pose"][..., :2].reshape(len(go), 23, 6)  # a 6D rotation output
    expect(_hmr2(s, body_pose=six), "hmr2", "pred_smpl_params.body_pose", "expected shape")
    expect(lambda: _hmr2(s)(root_offset=None), "hmr2", "root_offset", "J₀")


def test_pointmap_without_its_resize_transform(s):
    out, views = dust3r_output(s)
    expect(lambda: read_pointmaps(out, views=views), "dust3r", "to_image", "resize transform", "affine_matrix")
    expect(lambda: read_pointmaps(out, views=views, original_size=(1920, 1080), size=224), "dust3r", "pts3d",
           "224", "512×288")
    expect(lambda: read_pointmaps(out, views=views[:3], original_size=(1920, 1080), size=512), "dust3r", "pts3d",
           "N = 3")


def test_trajectory_with_fewer_poses_than_frames(s):
    T = s.n_frames
    w_T_c = np.repeat(s.cameras[0].pose("rig").w_T_c[None], T, axis=0)
    rows = droid_rows(w_T_c)
    expect(lambda: read_trajectory(rows[:15], camera="cam0", n_frames=T), "droid", "trajectory",
           "15 poses for 20 frames", "frames=")
    short = Trajectory("droid", "cam0", CameraPoses("slam", w_T_c[:15], 0.01, 0.01, up_to_scale=True))
    kp = read_keypoints({c.name: detector_frames(s, i) for i, c in enumerate(s.cameras)}, layout="coco_wholebody",
                        max_people=1)
    expect(lambda: from_frontends(s.cameras, keypoints=kp, trajectories=short), "droid", "trajectory",
           "15 poses for 20 frames")
    bad_q = rows.copy()
    bad_q[3, 3:] *= 1.5
    expect(lambda: read_trajectory(bad_q, camera="cam0", n_frames=T), "droid", "trajectory", "quaternion norm")
    expect(lambda: read_trajectory(np.column_stack([np.arange(T) + 100.0, rows]), camera="cam0", times=s.times,
                                   n_frames=T), "droid", "timestamps", "nearest frame")


def test_identities_that_disagree(s):
    two = synth.generate("static4-2p", seed=7, frames=20).session
    dets = {c.name: detector_frames(two, i, track_ids={0: 1, 1: 2}) for i, c in enumerate(two.cameras)}
    expect(lambda: read_keypoints(dets, layout="coco_wholebody", ids={1: "a", 2: "a"}), "vitpose", "track_id",
           "detected twice")
    anon = {c.name: detector_frames(two, i) for i, c in enumerate(two.cameras)}
    expect(lambda: read_keypoints(anon, layout="coco_wholebody"), "vitpose", "track_id", "who is who")
    expect(lambda: read_keypoints(dets, layout="coco17", target_layout="coco23"), "vitpose", "target_layout",
           "left_big_toe")

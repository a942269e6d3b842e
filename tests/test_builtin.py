"""The built-in body: anatomy at rest, shape basis semantics, keypoints on every layout."""

from __future__ import annotations

import numpy as np
import pytest

from trophies_graph.body.builtin import BETA_NAMES, BuiltinBody
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.body.layouts import CANONICAL_KEYPOINTS, LAYOUTS, MIRROR
from trophies_graph.body.model import SMPL24_JOINTS, SMPL24_PARENTS
from trophies_graph.errors import InputError

SOLE = ("left_heel", "right_heel", "left_big_toe", "right_big_toe", "left_small_toe", "right_small_toe")


def _rest(model, betas, layout="mediapipe33"):
    fk = forward_kinematics(model, np.eye(4)[None], np.zeros((1, 69)), betas, layout)
    return dict(zip(fk.names, fk.points[0])), fk.joints[0]


def _j(name):
    return SMPL24_JOINTS.index(name)


def test_skeleton_tables(builtin_body):
    m = builtin_body
    assert m.name == "builtin" and m.n_betas == 10 and len(BETA_NAMES) == 10
    assert m.joint_names == SMPL24_JOINTS and m.parents.tolist() == list(SMPL24_PARENTS)
    assert m.joints0.shape == (24, 3) and m.joint_dirs.shape == (24, 3, 10)
    assert np.array_equal(m.joints0[0], np.zeros(3)) and not m.joint_dirs[0].any()


def test_rest_anatomy_adult_170(builtin_body):
    kp, J = _rest(builtin_body, np.zeros(10))
    kp.update(_rest(builtin_body, np.zeros(10), "body25b")[0])
    sole = kp["left_heel"][1]
    height = kp["head_top"][1] - sole
    assert 1.65 < height < 1.75
    assert 0.92 < -sole < 0.98                                     # pelvis above the floor
    assert 0.07 <= J[_j("left_ankle"), 1] - sole <= 0.09           # ankle joint above the sole
    assert 0.80 < J[_j("left_hip"), 1] - sole < 0.92
    assert 0.42 < J[_j("left_knee"), 1] - sole < 0.52
    assert 1.30 < J[_j("left_shoulder"), 1] - sole < 1.45
    assert 1.55 < kp["left_eye"][1] - sole < 1.62

    def seg(a, b):
        return np.linalg.norm(J[_j(a)] - J[_j(b)])

    assert 0.35 < seg("left_hip", "left_knee") < 0.45
    assert 0.35 < seg("left_knee", "left_ankle") < 0.45
    assert 0.24 < seg("left_shoulder", "left_elbow") < 0.32
    assert 0.22 < seg("left_elbow", "left_wrist") < 0.28
    assert 0.30 < seg("left_shoulder", "right_shoulder") < 0.40
    assert 0.14 < seg("left_hip", "right_hip") < 0.22
    assert 0.22 < kp["left_big_toe"][2] - kp["left_heel"][2] < 0.28  # foot length
    # canonical axes: +x left, +y up, +z forward
    assert J[_j("left_wrist"), 0] > 0.6 and J[_j("right_wrist"), 0] < -0.6
    assert kp["nose"][2] > J[_j("head"), 2] and kp["left_big_toe"][2] > J[_j("left_ankle"), 2]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sole_points_are_the_lowest_and_coplanar(builtin_body, seed):
    betas = np.random.default_rng(seed).normal(0, 1.5, 10) if seed else np.zeros(10)
    pts, J = {}, None
    for layout in LAYOUTS:
        p, J = _rest(builtin_body, betas, layout)
        pts.update(p)
    heights = np.array([pts[n][1] for n in SOLE])
    assert np.ptp(heights) < 1e-12
    lowest = min(min(p[1] for p in pts.values()), J[:, 1].min())
    assert abs(heights.min() - lowest) < 1e-12
    assert 0.06 < J[_j("left_ankle"), 1] - heights[0] < 0.10


def test_left_right_symmetry(builtin_body):
    betas = np.random.default_rng(3).normal(0, 1, 10)
    J, dJ = builtin_body.rest_joints(betas)
    flip = np.array([-1.0, 1.0, 1.0])
    for i, n in enumerate(SMPL24_JOINTS):
        m = n.replace("left_", "right_") if n.startswith("left_") else n.replace("right_", "left_")
        assert np.allclose(J[SMPL24_JOINTS.index(m)], J[i] * flip, atol=1e-15)
        assert np.allclose(dJ[SMPL24_JOINTS.index(m)], dJ[i] * flip[:, None], atol=1e-15)
    table = builtin_body.attachments()
    for n, m in MIRROR.items():
        if n in table:
            for (ja, wa, oa, da), (jb, wb, ob, db) in zip(table[n], table[m]):
                assert wa == wb and np.allclose(oa * flip, ob) and np.allclose(da * flip[:, None], db)


def test_every_canonical_keypoint_and_layout(builtin_body):
    table = builtin_body.attachments()
    assert set(CANONICAL_KEYPOINTS) <= set(table)
    for name, entries in table.items():
        assert abs(sum(w for _, w, _, _ in entries) - 1.0) < 1e-15, name
        for joint, _, o0, od in entries:
            assert joint in SMPL24_JOINTS and o0.shape == (3,) and od.shape == (3, 10)
            assert np.linalg.norm(o0) < 0.2, name  # rigid attachments close to their joint
    for layout in LAYOUTS:
        assert builtin_body.keypoints(layout).n_keypoints == len(LAYOUTS[layout])
    kp, _ = _rest(builtin_body, np.zeros(10), "body25")
    assert np.allclose(kp["neck"], 0.5 * (kp["left_shoulder"] + kp["right_shoulder"]))
    assert np.allclose(kp["mid_hip"], 0.5 * (kp["left_hip"] + kp["right_hip"]))


def _measures(model, betas):
    kp, J = _rest(model, betas, "body25b")
    kp.update(_rest(model, betas, "mediapipe33")[0])

    def d(a, b):
        return float(np.linalg.norm(J[_j(a)] - J[_j(b)]))

    return {
        "stature": kp["head_top"][1] - kp["left_heel"][1],
        "thigh": d("left_hip", "left_knee"),
        "shin": d("left_knee", "left_ankle"),
        "torso": d("pelvis", "spine3"),
        "upper_arm": d("left_shoulder", "left_elbow"),
        "forearm": d("left_elbow", "left_wrist"),
        "shoulders": d("left_shoulder", "right_shoulder"),
        "hips": d("left_hip", "right_hip"),
        "neck_head": kp["head_top"][1] - J[_j("spine3"), 1],
        "foot": kp["left_big_toe"][2] - kp["left_heel"][2],
    }


def test_shape_basis_meaning(builtin_body):
    m0 = _measures(builtin_body, np.zeros(10))

    def change(i, step=1.0):
        b = np.zeros(10)
        b[i] = step
        m = _measures(builtin_body, b)
        return {k: m[k] - m0[k] for k in m}

    d = change(0)
    assert 0.05 < d["stature"] < 0.09 and all(v > 0 for v in d.values())       # +4 % everywhere
    d = change(1)
    assert abs(d["thigh"] - 0.012) < 2e-3 and abs(d["shin"] - 0.012) < 2e-3
    assert abs(d["stature"] - 0.024) < 3e-3 and abs(d["upper_arm"]) < 1e-12
    d = change(2)
    assert d["thigh"] > 0.009 and d["shin"] < -0.009 and abs(d["stature"]) < 1e-3
    d = change(3)
    assert abs(d["torso"] - 0.02) < 2e-3 and abs(d["thigh"]) < 1e-12
    d = change(4)
    assert d["upper_arm"] > 0.011 and d["forearm"] > 0.009 and abs(d["stature"]) < 1e-12
    d = change(5)
    assert d["upper_arm"] > 0.007 and d["forearm"] < -0.007
    d = change(6)
    assert abs(d["shoulders"] - 0.02) < 1e-9 and abs(d["hips"]) < 1e-12
    d = change(7)
    assert abs(d["hips"] - 0.02) < 1e-9 and abs(d["shoulders"]) < 1e-12
    d = change(8)
    assert 0.012 < d["neck_head"] < 0.03 and abs(d["torso"]) < 1e-12
    d = change(9)
    assert abs(d["foot"] - 0.012) < 1e-9 and abs(d["stature"]) < 1e-12
    # a unit of any component moves no joint by more than a few centimetres
    assert np.abs(builtin_body.joint_dirs).max() < 0.04


def test_linear_in_betas(builtin_body):
    rng = np.random.default_rng(8)
    b = rng.normal(0, 1, 10)
    J, dJ = builtin_body.rest_joints(b)
    assert np.allclose(J, builtin_body.joints0 + builtin_body.joint_dirs @ b, atol=1e-15)
    kmap = builtin_body.keypoints("mediapipe33")
    o1, d1 = builtin_body.keypoint_offsets(kmap, b)
    o0, _ = builtin_body.keypoint_offsets(kmap, np.zeros(10))
    assert np.allclose(o1 - o0, d1 @ b, atol=1e-15)


def test_truncated_basis_and_bad_n_betas():
    full, small = BuiltinBody(), BuiltinBody(n_betas=3)
    assert small.n_betas == 3 and small.beta_names == BETA_NAMES[:3]
    assert np.array_equal(small.joint_dirs, full.joint_dirs[:, :, :3])
    assert BuiltinBody(0).rest_joints(np.zeros(0))[1].shape == (24, 3, 0)
    fk = forward_kinematics(BuiltinBody(0), np.eye(4)[None], np.zeros((1, 69)), np.zeros(0), "coco17",
                            jacobians=True)
    assert fk.d_beta.shape == (1, 17, 3, 0)
    for bad in (11, -1, 2.5, "3", True):
        with pytest.raises(InputError, match="n_betas"):
            BuiltinBody(bad)
    with pytest.raises(InputError, match="betas"):
        small.rest_joints(np.zeros(10))

"""Metrics and evaluate(): hand-computed cases, identities, invariances, masks, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from trophies_graph import metrics as M
from trophies_graph.errors import InputError
from trophies_graph.estimate import Estimate, PersonTrack
from trophies_graph.evaluate import METRIC_INFO, PERSON_METRICS, evaluate, format_table, main

ACCURACIES = ("rra_5", "rra_10", "cca_10", "s_cca_10")


# ============================================================================ scene helpers
def look_at(centre, target=(0.0, 0.0, 1.0)) -> np.ndarray:
    """w_T_c of an OpenCV camera at ``centre`` looking at ``target`` (world z up)."""
    c = np.asarray(centre, float)
    z = np.asarray(target, float) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = c
    return T


def ring(C=4, radius=4.0, height=2.0) -> np.ndarray:
    a = 2 * np.pi * np.arange(C) / C + 0.3
    return np.stack([look_at([radius * np.cos(t), radius * np.sin(t), height + 0.2 * np.sin(3 * t)]) for t in a])


def contact_pattern(T, J) -> np.ndarray:
    """Feet 0 and 1 alternate 15-frame stance phases; other joints never touch the floor."""
    c = np.zeros((T, J), bool)
    c[:, 0] = (np.arange(T) // 15) % 2 == 0
    c[:, 1] = ~c[:, 0]
    return c


def person_joints(T=250, J=5, phase=0.0) -> np.ndarray:
    """J joints of a 'body' walking on a circle. Feet (joints 0, 1) are planted on z = 0 during
    their stance phase (:func:`contact_pattern`) and swing above the floor otherwise."""
    t = np.arange(T) / 30.0
    ang = 0.4 * t + phase
    root = np.stack([1.5 * np.cos(ang), 1.5 * np.sin(ang), 0.9 + 0.03 * np.sin(6 * t)], -1)
    fwd = np.stack([-np.sin(ang), np.cos(ang), 0 * ang], -1)
    left = np.stack([np.cos(ang), np.sin(ang), 0 * ang], -1)
    offs = [(-0.1, 0.0, -0.9), (0.1, 0.0, -0.9), (0.0, 0.0, 0.6), (0.3, 0.1, 0.4), (-0.3, 0.1, 0.4),
            (0.0, 0.15, 0.7), (0.2, -0.1, -0.4)]
    out = []
    for k in range(J):
        lx, fx, zz = offs[k % len(offs)]
        swing = 0.2 * np.sin(6 * t + k) * (k >= 2)
        p = root + lx * left + (fx + swing)[:, None] * fwd
        p[:, 2] = root[:, 2] + zz
        out.append(p)
    j = np.stack(out, 1)
    c = contact_pattern(T, J)
    for k in range(min(J, 2)):  # plant the feet: hold during stance, arc between holds
        free = j[:, k].copy()
        free[:, 2] = 0.0
        starts = [s for s in range(T) if c[s, k] and (s == 0 or not c[s - 1, k])]
        hold = np.full((T, 3), np.nan)
        for s in starts:
            e = s
            while e < T and c[e, k]:
                e += 1
            hold[s:e] = free[min(s + 7, T - 1)]
        t_idx = np.arange(T)
        known = np.flatnonzero(c[:, k])
        for d in range(3):
            j[:, k, d] = np.interp(t_idx, known, hold[known, d]) if len(known) else free[:, d]
        gaps = ~c[:, k]
        lift = np.zeros(T)
        lift[gaps] = 0.1 * np.sin(np.pi * ((t_idx[gaps] % 15) + 1) / 16)
        j[:, k, 2] = lift
    return j


def make_estimate(T=250, C=4, n_people=1, moving=False, J=5, contact=True, floor=True) -> Estimate:
    cams = ring(C) if C else np.zeros((0, 4, 4))
    if moving:
        w_T_c = np.stack([
            np.stack([look_at(cams[i, :3, 3] + [0.3 * np.sin(0.05 * t + i), 0.2 * np.cos(0.07 * t), 0.02 * np.sin(t)])
                      for i in range(C)]) for t in range(T)])
    else:
        w_T_c = np.repeat(cams[None], T, axis=0)
    people = []
    for h in range(n_people):
        j = person_joints(T, J, phase=1.3 * h)
        present = np.ones(T, bool)
        c = contact_pattern(T, J) if contact else None
        people.append(PersonTrack(f"p{h}", "test", np.repeat(np.eye(4)[None], T, 0), np.zeros((T, 69)),
                                  np.zeros(10), j, present, c))
    return Estimate(tuple(f"cam{i}" for i in range(C)), w_T_c, np.full(C, not moving), people,
                    np.arange(T) / 30.0, np.array([0.0, 0.0, 1.0, 0.0]) if floor else None)


def transform(est: Estimate, sim: M.Similarity) -> Estimate:
    """Apply a similarity to everything in an estimate (cameras, people, floor, gravity)."""
    people = [PersonTrack(p.person_id, p.model, sim.apply_poses(p.w_T_root), p.theta, p.betas,
                          sim.apply(p.joints), p.present, p.contact) for p in est.people]
    return Estimate(est.camera_names, sim.apply_poses(est.w_T_c), est.camera_static, people, est.times,
                    None if est.floor is None else sim.apply_plane(est.floor),
                    sim.apply_directions(est.gravity))


def noisy(est: Estimate, seed=0) -> Estimate:
    """A plausible bad estimate: rotated / shifted cameras, joint noise, 3 % too big, tilted floor."""
    rng = np.random.default_rng(seed)
    T, C = est.w_T_c.shape[:2]
    w_T_c = est.w_T_c.copy()
    dR = Rotation.from_rotvec(rng.normal(0, np.radians(3), (C, 3))).as_matrix()
    dc = rng.normal(0, 0.08, (C, 3))
    w_T_c[..., :3, :3] = dR[None] @ w_T_c[..., :3, :3]
    w_T_c[..., :3, 3] += dc[None] + rng.normal(0, 0.01, (T, C, 3)) * (~est.camera_static)[None, :, None]
    people = [PersonTrack(p.person_id, p.model, p.w_T_root, p.theta, p.betas,
                          p.joints + rng.normal(0, 0.02, p.joints.shape) + 0.001 * np.arange(T)[:, None, None] ** 1.5 / T,
                          p.present, p.contact) for p in est.people]
    out = Estimate(est.camera_names, w_T_c, est.camera_static, people, est.times,
                   np.array([0.02, -0.01, 1.0, 0.01]), np.array([0.01, 0.02, -1.0]))
    return transform(out, M.Similarity(1.03, np.eye(3), np.zeros(3)))


def random_sim(seed, scale=True) -> M.Similarity:
    rng = np.random.default_rng(seed)
    return M.Similarity(float(rng.uniform(0.3, 3.0)) if scale else 1.0,
                        Rotation.random(random_state=seed).as_matrix(), rng.normal(0, 5, 3))


# ============================================================================ alignment
def test_umeyama_recovers_sim3_and_se3():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(20, 3))
    A = random_sim(2)
    dst = A.apply(src)
    B = M.umeyama(src, dst)
    assert B.s == pytest.approx(A.s) and np.allclose(B.R, A.R) and np.allclose(B.t, A.t)
    A1 = random_sim(3, scale=False)
    B1 = M.umeyama(src, A1.apply(src), with_scale=False)
    assert B1.s == 1.0 and np.allclose(B1.R, A1.R) and np.allclose(B1.t, A1.t)


def test_umeyama_weights_ignore_outliers_and_no_reflection():
    rng = np.random.default_rng(4)
    src = rng.normal(size=(10, 3))
    A = random_sim(5)
    dst = A.apply(src)
    dst[0] = [100.0, 0, 0]
    src[1] = np.nan
    w = np.ones(10)
    w[:2] = 0.0
    B = M.umeyama(src, dst, weights=w)
    assert np.allclose(B.apply(src[2:]), dst[2:])
    mirrored = src[2:] * [1, 1, -1]
    R = M.umeyama(src[2:], mirrored).R
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_similarity_helpers_consistent():
    A = random_sim(6)
    x = np.array([[0.3, -1.0, 2.0]])
    plane = np.array([0.0, 0.0, 1.0, -0.5])  # z = 0.5
    on_plane = np.array([[1.0, 2.0, 0.5]])
    p2 = A.apply_plane(plane)
    assert abs(p2[:3] @ A.apply(on_plane)[0] + p2[3]) < 1e-9
    assert np.allclose(A.matrix @ np.append(x[0], 1.0), np.append(A.apply(x)[0], 1.0))
    pose = look_at([1.0, 2.0, 3.0])
    P = A.apply_poses(pose)
    assert np.allclose(P[:3, :3], A.R @ pose[:3, :3]) and np.allclose(P[:3, 3], A.apply(pose[:3, 3]))


def test_procrustes_per_frame():
    rng = np.random.default_rng(7)
    gt = rng.normal(size=(3, 6, 3))
    pred = np.stack([random_sim(10 + t).apply(gt[t]) for t in range(3)])
    assert np.allclose(M.procrustes(pred, gt), gt)


def test_align_cameras_non_degenerate_is_umeyama_on_centres():
    gt = ring(5)
    A = random_sim(8, scale=False)
    pred = A.apply_poses(gt)
    pred[:, :3, :3] = np.eye(3)  # rotations must not matter when the centres span a plane
    B = M.align_cameras(pred, gt)
    assert np.allclose(B.apply(pred[:, :3, 3]), gt[:, :3, 3])


def test_align_cameras_single_camera_uses_pose():
    gt = look_at([3.0, 1.0, 2.0])
    pred = look_at([-1.0, 0.5, 0.2], target=(5.0, 2.0, 0.0))
    B = M.align_cameras(pred[None], gt[None])
    assert np.allclose(B.apply_poses(pred), gt)
    # one static camera repeated over frames: same answer
    B2 = M.align_cameras(np.repeat(pred[None, None], 7, 0), np.repeat(gt[None, None], 7, 0))
    assert np.allclose(B2.apply_poses(pred), gt)


def test_align_cameras_two_cameras_fallback_exact():
    gt = ring(2)
    A = random_sim(9, scale=False)
    Ainv_R = A.R.T
    inv = M.Similarity(1.0, Ainv_R, -Ainv_R @ A.t)
    pred = inv.apply_poses(gt)
    B = M.align_cameras(pred, gt)
    assert np.allclose(B.R, A.R) and np.allclose(B.t, A.t)
    S = M.Similarity(2.5, A.R, A.t)
    pred_s = M.Similarity(1 / 2.5, Ainv_R, -Ainv_R @ A.t / 2.5).apply_poses(gt)
    B2 = M.align_cameras(pred_s, gt, with_scale=True)
    assert B2.s == pytest.approx(S.s) and np.allclose(B2.apply(pred_s[:, :3, 3]), gt[:, :3, 3])


# ============================================================================ body metrics, hand cases
def test_mpjpe_hand():
    gt = np.zeros((2, 3, 3))
    pred = gt + [0.003, 0.004, 0.0]
    assert M.mpjpe(pred, gt) == pytest.approx(5.0)
    per = M.mpjpe(pred, gt, mask=np.array([True, False]), reduce=False)
    assert np.allclose(per[0], 5.0) and np.isnan(per[1]).all()


def line(xs):
    return np.array([[[x, 0.0, 0.0]] for x in xs])  # (T, 1, 3): one joint moving along x


def test_w_and_wa_mpjpe_hand_line():
    gt, pred = line([0, 1, 2]), line([0, 1, 3])
    # W: Sim(3) on frames 0, 1 is the identity → errors 0, 0, 1 m
    assert M.w_mpjpe(pred, gt) == pytest.approx(1000 / 3)
    # WA: 1-D regression g = s p + t, s = 9/14, t = 1/7 → residuals 1/7, 3/14, 1/14 m
    assert M.wa_mpjpe(pred, gt) == pytest.approx(1000 / 7)
    # chunks of 2 frames: [0,1] exact, [2] aligned on itself → 0
    assert M.w_mpjpe(pred, gt, chunk=2) == pytest.approx(0.0, abs=1e-9)


def test_w_mpjpe_chunks_and_mask():
    gt = np.zeros((4, 3, 3))
    gt[:, :, 0] = [0.0, 1.0, 0.0]
    gt[:, 1, 1] = 1.0
    gt[:, 2, 2] = 1.0
    pred = gt.copy()
    pred[2:] += [0.0, 0.0, 0.01]  # a 10 mm jump after the first two frames
    assert M.w_mpjpe(pred, gt) == pytest.approx(5.0)
    assert M.w_mpjpe(pred, gt, chunk=2) == pytest.approx(0.0, abs=1e-9)
    assert M.wa_mpjpe(pred, gt, chunk=2) == pytest.approx(0.0, abs=1e-9)
    # frame 0 masked (and NaN): alignment uses frames 1, 2 → errors frame1, frame2 split the jump
    p = pred.copy()
    p[0] = np.nan
    per = M.w_mpjpe(p, gt, mask=np.array([False, True, True, True]), reduce=False)
    assert np.isnan(per[0]).all() and np.isfinite(per[1:]).all()
    # WA with a pure translation error is 0
    assert M.wa_mpjpe(pred + 0.2, gt) == pytest.approx(M.wa_mpjpe(pred, gt))


def test_w_mpjpe_se3_hand():
    gt = np.zeros((2, 2, 3))
    gt[:, 1, 0] = 1.0
    A = M.Similarity(1.0, rotz(90.0), np.array([0.0, 0.0, 0.01]))
    # pred = gt rotated by −90° about z, so A restores it up to the 10 mm shift in z
    pred = gt @ rotz(-90.0).T
    assert M.w_mpjpe_se3(pred, gt, A) == pytest.approx(10.0)
    assert M.w_mpjpe_se3(pred, gt, M.Similarity(1.0, rotz(90.0), np.zeros(3))) == pytest.approx(0.0, abs=1e-9)
    # without alignment joint 1 is √2 m off, joint 0 is 0
    assert M.w_mpjpe_se3(pred, gt, M.Similarity.identity()) == pytest.approx(1000 * math.sqrt(2) / 2)


def test_pa_mpjpe_hand_line():
    gt = np.array([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]])
    pred = np.array([[[0.0, 0, 0], [1, 0, 0], [3, 0, 0]]])
    assert M.pa_mpjpe(pred, gt) == pytest.approx(1000 / 7)
    rng = np.random.default_rng(3)
    g = rng.normal(size=(4, 6, 3))
    assert M.pa_mpjpe(random_sim(1).apply(g), g) == pytest.approx(0.0, abs=1e-9)
    # masked joint excluded from fit and error
    pred2 = np.concatenate([random_sim(2).apply(g), np.full((4, 1, 3), np.nan)], 1)
    g2 = np.concatenate([g, np.zeros((4, 1, 3))], 1)
    mask = np.ones((4, 7), bool)
    mask[:, -1] = False
    assert M.pa_mpjpe(pred2, g2, mask) == pytest.approx(0.0, abs=1e-9)


def test_pve_hand():
    gt = np.random.default_rng(0).normal(size=(2, 10, 3))
    assert M.pve(gt + [0.0, 0.0, 0.005], gt) == pytest.approx(5.0)
    assert M.pve(random_sim(4).apply(gt), gt, align="procrustes") == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(InputError, match="pve align"):
        M.pve(gt, gt, align="root")


def test_accel_hand_and_constant_velocity():
    gt = np.zeros((5, 1, 3))
    pred = line([0, 0, 1, 0, 0])
    # Δ² at t=1,2,3: 1, −2, 1 m → mean 4/3 m
    assert M.accel_error(pred, gt) == pytest.approx(4000 / 3)
    assert M.accel_error(pred, gt, mask=np.array([1, 1, 1, 1, 0], bool)) == pytest.approx(1500.0)
    per = M.accel_error(pred, gt, reduce=False)
    assert np.isnan(per[0]).all() and np.isnan(per[-1]).all()
    g = person_joints(40)
    drift = np.arange(40)[:, None, None] * np.array([0.01, -0.02, 0.005]) + 0.3
    assert M.accel_error(g + drift, g) == pytest.approx(0.0, abs=1e-9)
    assert math.isnan(M.accel_error(g[:2], g[:2]))


# ============================================================================ camera metrics, hand cases
def square(scale_02=1.0):
    """4 cameras on the corners (±1, ±1, 0) with identity rotations; cameras 0 and 2 (opposite
    corners) radially scaled by ``scale_02``."""
    c = np.array([[1.0, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0]])
    P = np.repeat(np.eye(4)[None], 4, 0)
    P[:, :3, 3] = c
    Q = P.copy()
    Q[[0, 2], :3, 3] *= scale_02
    return Q, P


def test_te_s_te_cca_hand_square():
    pred, gt = square()
    pred[:, :3, 3] *= 2.0  # twice too big: SE(3) is the identity, each camera off by √2
    assert M.translation_error(pred, gt) == pytest.approx(math.sqrt(2))
    assert M.translation_error(pred, gt, with_scale=True) == pytest.approx(0.0, abs=1e-12)
    assert M.scene_scale(gt[:, :3, 3]) == pytest.approx(math.sqrt(2))
    assert M.cca(pred, gt, 10) == 0.0 and M.cca(pred, gt, 10, with_scale=True) == 1.0
    a = 0.2
    pred, gt = square(1 + a)  # symmetric strain: SE(3) stays the identity
    assert M.translation_error(pred, gt) == pytest.approx(a * math.sqrt(2) / 2)
    s = (2 + a) / ((1 + a) ** 2 + 1)
    e02, e13 = abs(s * (1 + a) - 1) * math.sqrt(2), abs(s - 1) * math.sqrt(2)
    assert M.translation_error(pred, gt, with_scale=True) == pytest.approx((e02 + e13) / 2)
    assert M.cca(pred, gt, 10) == 0.5  # 0.283 m > 0.141 m for cameras 0 and 2
    assert M.cca(pred, gt, 10, with_scale=True) == 1.0  # 0.116, 0.139 < 0.141
    assert M.cca(pred, gt, 9, with_scale=True) == 0.5  # threshold 0.127: only cameras 0, 2 pass
    assert M.scale_error_pct(pred[:, :3, 3], gt[:, :3, 3]) == pytest.approx(abs(1 / s - 1) * 100)


def rotz(deg):
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def test_rotation_error_and_rra_hand():
    pred, gt = square()
    pred[0, :3, :3] = rotz(10.0)  # centres unchanged → alignment identity
    assert M.rotation_error_deg(pred, gt) == pytest.approx(2.5)
    assert M.rra(pred, gt, 5) == pytest.approx(0.5)  # camera 0 in 3 of 6 pairs
    assert M.rra(pred, gt, 15) == 1.0
    assert M.rra(pred, gt, 10.0 + 1e-9) == 1.0  # ≤ τ
    # moving: per-frame fractions 1 and 0.5 → 0.75
    P2, G2 = np.stack([gt, pred]), np.stack([gt, gt])
    assert M.rra(P2, G2, 5) == pytest.approx(0.75)
    # mask: drop camera 0 in frame 1 → both frames perfect
    mask = np.ones((2, 4), bool)
    mask[1, 0] = False
    assert M.rra(P2, G2, 5, mask=mask) == 1.0
    assert math.isnan(M.rra(gt[:1], gt[:1], 5))
    assert M.rotation_error_deg(pred, gt, mask=np.array([0, 1, 1, 1], bool)) == pytest.approx(0.0, abs=1e-9)


def test_rotation_angle_exact_zero_and_pi():
    R = Rotation.random(random_state=0).as_matrix()
    assert M.rotation_angle_deg(R, R) == 0.0
    assert M.rotation_angle_deg(R, R @ rotz(180.0)) == pytest.approx(180.0)
    assert M.rotation_angle_deg(R, R @ rotz(1e-4)) == pytest.approx(1e-4, rel=1e-6)


def test_rra_independent_of_world_frames():
    gt = ring(5)
    rng = np.random.default_rng(11)
    pred = gt.copy()
    pred[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, np.radians(2.5), (5, 3))).as_matrix() @ pred[:, :3, :3]
    ref = [M.rra(pred, gt, tau) for tau in (3, 5, 10)]
    assert 0 < ref[0] < 1
    for seed in range(5):
        a, b = random_sim(20 + seed).apply_poses(pred), random_sim(40 + seed).apply_poses(gt)
        assert [M.rra(a, b, tau) for tau in (3, 5, 10)] == ref


# ============================================================================ physics, 2-D
def test_penetration_hand():
    pts = np.array([[0.0, 0, 0.01], [1, 1, -0.02], [2, 0, -0.005], [0, 3, 0.0]])
    r = M.ground_penetration(pts, [0.0, 0, 1, 0])
    assert r["mean_mm"] == pytest.approx(6.25) and r["p95_mm"] == pytest.approx(17.75)
    # the plane z = 0.1 written with a non-unit normal
    d = M.penetration_depths_mm(pts + [0, 0, 0.1], [0.0, 0, 2, -0.2])
    assert np.allclose(d, [0, 20, 5, 0])
    d = M.penetration_depths_mm(pts, [0.0, 0, 1, 0], mask=np.array([1, 1, 0, 1], bool))
    assert np.isnan(d[2]) and d[1] == pytest.approx(20)
    with pytest.raises(InputError, match="floor"):
        M.penetration_depths_mm(pts, [0.0, 0, 0, 1])


def test_foot_skating_hand():
    x = np.zeros((4, 2, 3))
    x[:, 0, 0] = [0.0, 0.001, 0.003, 0.013]  # 1, 2, 10 mm steps in x
    x[:, 0, 2] = [0.0, 0.05, 0.0, 0.0]  # vertical motion does not count
    contact = np.zeros((4, 2), bool)
    contact[:3, 0] = True  # in contact at 0, 1, 2: pairs (0,1), (1,2)
    assert M.foot_skating(x, contact) == pytest.approx(1.5)
    # "up" along x: the x steps are vertical now, only the z bumps count (50 mm twice)
    assert M.foot_skating(x, contact, up=[1.0, 0, 0]) == pytest.approx(50.0)
    assert M.foot_skating(x, contact, mask=np.array([1, 1, 0, 1], bool)) == pytest.approx(1.0)
    assert math.isnan(M.foot_skating(x, np.zeros((4, 2), bool)))
    assert M.foot_skating(x, contact, reduce=False).shape == (3, 2)


def test_direction_error_hand():
    g = np.array([0.0, 0, -1])
    tilted = Rotation.from_euler("x", 30, degrees=True).apply(g)
    assert M.direction_error_deg(tilted * 9.81, g) == pytest.approx(30.0)
    R = Rotation.from_euler("x", -30, degrees=True).as_matrix()
    assert M.direction_error_deg(tilted, g, rotation=R) == pytest.approx(0.0, abs=1e-7)
    assert M.direction_error_deg(g, -g) == pytest.approx(180.0)
    with pytest.raises(InputError, match="zero vector"):
        M.direction_error_deg([0.0, 0, 0], g)


def test_scale_error_hand():
    c = ring(4)[:, :3, 3]
    assert M.scale_error_pct(1.1 * c + 3.0, c) == pytest.approx(10.0)  # 10 % too big
    assert M.scale_error_pct(c, c) == pytest.approx(0.0, abs=1e-9)


def test_reprojection_stats_hand():
    uv = np.array([[[0.0, 0.0], [10, 10], [np.nan, np.nan], [5, 5]]])
    pred = np.array([[[3.0, 4.0], [10, 10], [1, 1], [5, 5]]])
    r = M.reprojection_error_stats(uv, pred, mask=np.array([[True, True, True, False]]))
    assert r["n"] == 2 and r["mean_px"] == pytest.approx(2.5) and r["median_px"] == pytest.approx(2.5)
    assert r["p95_px"] == pytest.approx(0.95 * 5)
    assert math.isnan(M.reprojection_error_stats(uv[:, 2:3], pred[:, 2:3])["mean_px"])


# ============================================================================ bad input
@pytest.mark.parametrize("call, match", [
    (lambda: M.mpjpe(np.zeros((3, 4, 2)), np.zeros((3, 4, 2))), "pred joints: expected shape N×N×3"),
    (lambda: M.mpjpe(np.zeros((3, 4, 3)), np.zeros((3, 5, 3))), "gt joints: expected shape 3×4×3"),
    (lambda: M.pa_mpjpe(np.zeros((3, 4, 3)), np.zeros((3, 4, 3)), mask=np.ones(4, bool)), "mask: expected shape 3 or 3×4"),
    (lambda: M.w_mpjpe(np.full((3, 4, 3), np.nan), np.zeros((3, 4, 3))), "pred joints: NaN or inf at index"),
    (lambda: M.w_mpjpe(np.zeros((3, 4, 3)), np.zeros((3, 4, 3)), chunk=0), "chunk"),
    (lambda: M.translation_error(np.zeros((4, 3, 4)), np.zeros((4, 3, 4))), "pred_w_T_c: expected shape N×4×4 or T×C×4×4"),
    (lambda: M.rra(ring(3), ring(4), 5), "gt_w_T_c: expected shape 3×4×4"),
    (lambda: M.cca(ring(3), ring(3), 10, mask=np.ones(4, bool)), "mask: expected shape 3"),
    (lambda: M.foot_skating(np.zeros((3, 2, 3)), np.zeros((3, 3), bool)), "contact: expected shape 3×2"),
    (lambda: M.ground_penetration(np.zeros((3, 2)), [0, 0, 1, 0]), "points: expected shape N×3"),
    (lambda: M.ground_penetration(np.zeros((3, 3)), [0, 0, 1]), "floor: expected shape 4"),
    (lambda: M.reprojection_error_stats(np.zeros((3, 2)), np.zeros((2, 2))), "uv_pred: expected shape 3×2"),
    (lambda: M.umeyama(np.zeros((3, 3)), np.zeros((3, 3)), weights=np.zeros(3)), "no point with positive weight"),
    (lambda: M.align_cameras(ring(3), ring(3), mask=np.zeros(3, bool)), "selects no camera"),
    (lambda: M.w_mpjpe_se3(np.zeros((2, 2, 3)), np.zeros((2, 2, 3)), np.eye(4)), "alignment"),
])
def test_bad_input_names_the_input(call, match):
    with pytest.raises(InputError, match=match):
        call()


def test_nan_allowed_where_masked():
    g = person_joints(10)
    p = g.copy()
    p[3] = np.nan
    m = np.ones(10, bool)
    m[3] = False
    for f in (M.mpjpe, M.pa_mpjpe, M.w_mpjpe, M.wa_mpjpe, M.accel_error):
        assert f(p, g, m) == pytest.approx(0.0, abs=1e-9)
    P = ring(4)
    P2 = P.copy()
    P2[1] = np.nan
    cm = np.array([True, False, True, True])
    assert M.translation_error(P2, P, cm) == pytest.approx(0.0, abs=1e-9)
    assert M.rotation_error_deg(P2, P, cm) == pytest.approx(0.0, abs=1e-6)
    assert M.rra(P2, P, 1, cm) == 1.0 and M.cca(P2, P, 1, cm) == 1.0


# ============================================================================ evaluate()
def assert_perfect(r):
    for k in METRIC_INFO:
        if k in ACCURACIES:
            assert r[k] == pytest.approx(1.0), k
        else:
            assert r[k] == pytest.approx(0.0, abs=1e-6), k


@pytest.mark.parametrize("kw", [dict(), dict(n_people=2), dict(moving=True, n_people=2), dict(C=6, n_people=3, T=120)])
def test_truth_against_itself_is_perfect(kw):
    truth = make_estimate(**kw)
    r = evaluate(truth, truth)
    assert set(METRIC_INFO) <= set(r)
    assert_perfect(r)
    assert set(r["people"]) == {p.person_id for p in truth.people}
    for v in r["people"].values():
        assert set(PERSON_METRICS) <= set(v) and v["coverage"] == 1.0
        assert all(v[k] == pytest.approx(0.0, abs=1e-6) for k in PERSON_METRICS)


def test_truth_against_itself_in_another_world_frame():
    truth = make_estimate(n_people=2, moving=True)
    assert_perfect(evaluate(transform(truth, random_sim(3, scale=False)), truth))


def test_evaluate_similarity_invariance():
    truth = make_estimate(n_people=2)
    est = noisy(truth)
    ref = evaluate(est, truth)
    assert ref["pa_mpjpe_mm"] > 5 and ref["s_te_m"] > 0.01 and ref["w_mpjpe_se3_mm"] > 10
    for seed in range(3):
        r = evaluate(transform(est, random_sim(100 + seed)), truth)
        for k in ("pa_mpjpe_mm", "s_te_m", "w_mpjpe_mm", "wa_mpjpe_mm", "rra_5", "rra_10", "s_cca_10"):
            assert r[k] == pytest.approx(ref[k], rel=1e-7, abs=1e-9), k
        for pid in ref["people"]:
            assert r["people"][pid]["pa_mpjpe_mm"] == pytest.approx(ref["people"][pid]["pa_mpjpe_mm"], rel=1e-7)


def test_evaluate_rigid_invariance_of_se3_metrics():
    for kw in (dict(n_people=2), dict(moving=True), dict(C=1)):
        truth = make_estimate(**kw)
        est = noisy(truth, seed=1)
        ref = evaluate(est, truth)
        for seed in range(3):
            r = evaluate(transform(est, random_sim(200 + seed, scale=False)), truth)
            for k in METRIC_INFO:
                if math.isnan(ref[k]):
                    assert math.isnan(r[k]), (kw, k)
                else:
                    assert r[k] == pytest.approx(ref[k], rel=1e-6, abs=1e-9), (kw, k)


def test_evaluate_scale_error_and_metric_scale():
    truth = make_estimate()
    big = transform(truth, M.Similarity(1.2, np.eye(3), np.zeros(3)))
    r = evaluate(big, truth)
    assert r["scale_err_pct"] == pytest.approx(20.0)
    assert r["meta"]["scale_source"] == "cameras"
    assert r["s_te_m"] == pytest.approx(0, abs=1e-9) and r["pa_mpjpe_mm"] == pytest.approx(0, abs=1e-6)
    assert r["te_m"] > 0.1 and r["w_mpjpe_se3_mm"] > 10  # HSfM W-MPJPE sees the scale error
    assert r["w_mpjpe_mm"] == pytest.approx(0, abs=1e-6)  # WHAM W-MPJPE does not
    assert r["rot_err_deg"] == pytest.approx(0, abs=1e-6) and r["s_cca_10"] == 1.0


def test_evaluate_single_camera_scale_from_people():
    truth = make_estimate(C=1)
    r = evaluate(truth, truth)
    assert math.isnan(r["rra_5"]) and math.isnan(r["cca_10"])  # no pair, no scene extent
    assert r["te_m"] == pytest.approx(0, abs=1e-9)
    assert r["meta"]["scale_source"] == "people"
    big = transform(truth, M.Similarity(0.8, np.eye(3), np.zeros(3)))
    assert evaluate(big, truth)["scale_err_pct"] == pytest.approx(20.0)  # 20 % too small


def test_evaluate_no_cameras_aligns_on_people():
    truth = make_estimate(C=0)
    r = evaluate(transform(truth, random_sim(5, scale=False)), truth)
    assert r["meta"]["alignment"] == "people" and math.isnan(r["te_m"])
    assert r["w_mpjpe_se3_mm"] == pytest.approx(0, abs=1e-6)


def test_evaluate_known_errors():
    truth = make_estimate()
    est = transform(truth, M.Similarity.identity())
    p = est.people[0]
    est.people[0] = PersonTrack(p.person_id, p.model, p.w_T_root, p.theta, p.betas,
                                p.joints + [0.0, 0.0, -0.01], p.present, None)  # 10 mm into the floor
    r = evaluate(est, truth)
    assert r["w_mpjpe_se3_mm"] == pytest.approx(10.0)
    assert r["penetration_p95_mm"] == pytest.approx(10.0) and r["penetration_mean_mm"] == pytest.approx(10.0)
    assert r["foot_skate_mm"] == pytest.approx(0.0, abs=1e-9)
    assert r["accel_mm"] == pytest.approx(0.0, abs=1e-9)
    assert r["w_mpjpe_mm"] == pytest.approx(0.0, abs=1e-6)  # Sim(3) absorbs a shift


def test_evaluate_gravity_and_floor_errors():
    truth = make_estimate()
    tilt = Rotation.from_euler("y", 7, degrees=True).as_matrix()
    est = Estimate(truth.camera_names, truth.w_T_c, truth.camera_static, truth.people, truth.times,
                   np.concatenate([tilt @ [0.0, 0, 1], [0.0]]), tilt @ [0.0, 0, -1])
    r = evaluate(est, truth)
    assert r["gravity_err_deg"] == pytest.approx(7.0) and r["floor_normal_err_deg"] == pytest.approx(7.0)


def test_evaluate_masks_missing_frames_and_people():
    truth = make_estimate(n_people=2)
    est = noisy(truth, seed=3)
    present = np.ones(truth.n_frames, bool)
    present[50:80] = False
    p = est.people[0]
    joints = p.joints.copy()
    joints[50:80] += 10.0  # garbage where the estimate says the person is absent
    est.people[0] = PersonTrack(p.person_id, p.model, p.w_T_root, p.theta, p.betas, joints, present, p.contact)
    ref = evaluate(noisy(truth, seed=3), truth)
    r = evaluate(est, truth)
    assert r["people"]["p0"]["n_frames"] == truth.n_frames - 30
    assert r["people"]["p0"]["coverage"] == pytest.approx(1 - 30 / truth.n_frames)
    assert r["people"]["p0"]["pa_mpjpe_mm"] == pytest.approx(ref["people"]["p0"]["pa_mpjpe_mm"], rel=0.05)
    assert r["people"]["p0"]["w_mpjpe_se3_mm"] < 100
    # an estimate that lacks person p1
    est.people.pop()
    r = evaluate(est, truth)
    assert list(r["people"]) == ["p0"] and r["meta"]["unmatched_truth_people"] == ["p1"]


def test_evaluate_contact_none_and_no_floor():
    truth = make_estimate(contact=False, floor=False)
    r = evaluate(truth, truth)
    for k in ("penetration_p95_mm", "penetration_mean_mm", "foot_skate_mm", "floor_normal_err_deg"):
        assert math.isnan(r[k]), k
    assert r["gravity_err_deg"] == pytest.approx(0.0, abs=1e-6)


def test_evaluate_person_map_and_bad_input():
    truth = make_estimate(n_people=2)
    est = make_estimate(n_people=2)
    for p, new in zip(est.people, ("trackB", "trackA")):
        p.person_id = new
    assert evaluate(est, truth)["meta"]["n_people"] == 0
    r = evaluate(est, truth, person_map={"trackB": "p0", "trackA": "p1"})
    assert_perfect(r)
    with pytest.raises(InputError, match="person_map"):
        evaluate(est, truth, person_map={"trackB": "p0", "trackA": "p0"})
    with pytest.raises(InputError, match="no person 'nobody'"):
        evaluate(est, truth, person_map={"nobody": "p0"})
    other = make_estimate(J=6)
    with pytest.raises(InputError, match="J=6"):
        evaluate(other, make_estimate())
    with pytest.raises(InputError, match="frames"):
        evaluate(make_estimate(T=100), make_estimate(T=120))


def test_format_table_and_main(tmp_path, capsys):
    truth = make_estimate(n_people=2)
    est = noisy(truth)
    truth.save(tmp_path / "truth.npz")
    est.save(tmp_path / "est.npz")
    r = main(tmp_path / "est.npz", tmp_path / "truth.npz", tmp_path / "out" / "metrics.json")
    out = capsys.readouterr().out
    assert "WHAM/TRAM" in out and "HSfM" in out and "per person" in out and "p1" in out
    data = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert data["w_mpjpe_mm"] == pytest.approx(r["w_mpjpe_mm"]) and set(data["people"]) == {"p0", "p1"}
    single = make_estimate(C=1, contact=False)
    single.save(tmp_path / "single.npz")
    main(tmp_path / "single.npz", tmp_path / "single.npz", tmp_path / "single.json")
    data = json.loads((tmp_path / "single.json").read_text())  # NaN written as null (valid JSON)
    assert data["rra_5"] is None and data["foot_skate_mm"] is None
    assert "n/a" in format_table(evaluate(single, single))

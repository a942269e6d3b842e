"""Figures of trophies_graph.viz.plots: files written, estimates aligned as evaluate aligns them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from trophies_graph import synth
from trophies_graph.errors import InputError
from trophies_graph.metrics import Similarity
from trophies_graph.viz import plots

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def scene():
    return synth.generate("static4", seed=0, frames=8)


def rot(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def moved(est, S: Similarity, floor="keep", joint_noise=0.0, seed=0):
    """``est`` carried into another world by ``S`` (cameras, roots, joints, floor)."""
    rng = np.random.default_rng(seed)
    people = [replace(p, w_T_root=S.apply_poses(p.w_T_root),
                      joints=S.apply(p.joints) + joint_noise * rng.standard_normal(p.joints.shape))
              for p in est.people]
    fl = (None if est.floor is None else S.apply_plane(est.floor)) if isinstance(floor, str) else floor
    return replace(est, w_T_c=S.apply_poses(est.w_T_c), people=people, floor=fl)


def test_align_to_truth_undoes_a_rigid_motion_of_the_world(scene):
    truth = scene.truth
    S = Similarity(1.0, rot([0.3, -0.2, 1.0], 0.7), np.array([2.0, -1.0, 0.5]))
    al = plots.align_to_truth(moved(truth, S), truth)
    np.testing.assert_allclose(al.w_T_c, truth.w_T_c, atol=1e-9)
    np.testing.assert_allclose(al.joints[truth.people[0].person_id], truth.people[0].joints, atol=1e-9)
    np.testing.assert_allclose(al.floor, truth.floor, atol=1e-9)


def test_align_to_truth_matches_cameras_by_name(scene):
    truth = scene.truth
    order = [2, 0, 3, 1]
    shuffled = replace(truth, camera_names=tuple(truth.camera_names[i] for i in order),
                       w_T_c=truth.w_T_c[:, order], camera_static=truth.camera_static[order])
    np.testing.assert_allclose(plots.align_to_truth(shuffled, truth).w_T_c, truth.w_T_c, atol=1e-9)


def test_before_after_figure_writes_a_png(scene, tmp_path):
    truth = scene.truth
    S = Similarity(1.0, rot([0, 0, 1], 0.4), np.array([0.5, 0.2, 0.0]))
    initial = moved(truth, S, floor=np.array([0.05, 0.0, 1.0, -0.1]) / np.linalg.norm([0.05, 0, 1]), joint_noise=0.05)
    final = moved(truth, S, floor=None, joint_noise=0.01)
    intr = [c.intrinsics for c in scene.session.cameras]
    out = plots.before_after_figure(initial, final, truth, tmp_path / "sub" / "ba.png", frames=[0, 7], intrinsics=intr)
    data = out.read_bytes()
    assert out == tmp_path / "sub" / "ba.png" and data[:8] == PNG and len(data) > 20_000


def test_before_after_figure_rejects_other_cameras(scene, tmp_path):
    truth = scene.truth
    other = replace(truth, camera_names=("a", "b", "c", "d"))
    with pytest.raises(InputError, match=r"final: cameras \['a', 'b', 'c', 'd'\], truth has \['cam0"):
        plots.before_after_figure(truth, other, truth, tmp_path / "x.png")
    fewer = replace(truth, camera_names=truth.camera_names[:3], w_T_c=truth.w_T_c[:, :3],
                    camera_static=truth.camera_static[:3])
    with pytest.raises(InputError, match="initial: cameras"):
        plots.before_after_figure(fewer, truth, truth, tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_reconstruction_figure_with_overlay(scene, tmp_path):
    truth, s = scene.truth, scene.session
    intr = [c.intrinsics for c in s.cameras]
    k = intr[0]
    det = np.nan_to_num(s.uv[0, 0, 0], nan=10.0)
    ov = plots.ImageOverlay(None, det, det + 3.0, None, camera="cam0", size=(k.width, k.height))
    out = plots.reconstruction_figure(tmp_path / "r.png", truth.w_T_c[0], intr, truth.people[0].joints,
                                      frames=[0, 4], overlay=ov)
    assert out.read_bytes()[:8] == PNG
    with pytest.raises(InputError, match="intrinsics: 3 for 4 cameras"):
        plots.reconstruction_figure(tmp_path / "r2.png", truth.w_T_c[0], intr[:3], truth.people[0].joints)


def test_existing_figures_still_draw(scene, tmp_path):
    assert plots.scene_figure(scene, tmp_path / "s.png").read_bytes()[:8] == PNG
    est = moved(scene.truth, Similarity(1.0, np.eye(3), np.array([0.1, 0.0, 0.0])))
    assert plots.trajectories_and_errors({"full": est}, scene.truth, tmp_path / "t.png").read_bytes()[:8] == PNG

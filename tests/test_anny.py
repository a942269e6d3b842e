"""Anny adapter (trophies_graph.body.anny) against Anny's own forward pass and regressor.

All tests share one loaded Anny model (module-scoped fixture). The first run on a machine builds
Anny's cache (≈60–70 s, see the module docstring); later runs load it in ≈0.5 s.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("anny")

from trophies_graph.body import anny as anny_mod  # noqa: E402
from trophies_graph.body.anny import PHENOTYPES, REFERENCE_BETAS, AnnyBody  # noqa: E402
from trophies_graph.body.kinematics import forward_kinematics  # noqa: E402
from trophies_graph.body.layouts import LAYOUTS, layout_names  # noqa: E402
from trophies_graph.body.model import SMPL24_JOINTS, upright_rotation  # noqa: E402
from trophies_graph.errors import InputError  # noqa: E402
from trophies_graph.geometry import exp_so3  # noqa: E402

N_CASES = 100
MAX_ANGLE = 0.8  # rad per joint
# Anny's interpolation anchors inside (0, 1): derivatives are one-sided there, keep FD away.
_KINKS = {1: (1 / 3, 2 / 3), 2: (0.5,), 3: (0.5,)}


@pytest.fixture(scope="module")
def body() -> AnnyBody:
    return AnnyBody().load()


def random_case(rng, T):
    """T random root poses (upright-ish, anywhere), θ with |θ_j| ≤ MAX_ANGLE, phenotypes in [0,1]."""
    roots = np.tile(np.eye(4), (T, 1, 1))
    roots[:, :3, :3] = exp_so3(rng.normal(size=(T, 3)) * 0.5) @ upright_rotation(rng.uniform(-np.pi, np.pi))
    roots[:, :3, 3] = rng.uniform(-3.0, 3.0, size=(T, 3))
    axes = rng.normal(size=(T, 23, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    theta = (axes * rng.uniform(0.0, MAX_ANGLE, size=(T, 23, 1))).reshape(T, 69)
    betas = rng.uniform(0.0, 1.0, size=(T, len(PHENOTYPES)))
    return roots, theta, betas


def smooth_betas(rng):
    """Random β at least 0.01 away from Anny's interpolation kinks and the range ends."""
    while True:
        b = rng.uniform(0.02, 0.98, size=len(PHENOTYPES))
        if all(abs(b[i] - k) > 0.01 for i, ks in _KINKS.items() for k in ks):
            return b


# ---------------------------------------------------------------------------------- targets


def test_joints_and_coco_keypoints_match_anny(body):
    """Targets: joints ≤ 1 mm, coco23 keypoints ≤ 2 mm vs Anny's forward + KeypointsRegressor.coco
    over 100 random poses and phenotypes (measured: ≈2e-15 m and ≈1e-6 m)."""
    rng = np.random.default_rng(20240602)
    roots, theta, betas = random_case(rng, N_CASES)
    ref = body.anny_forward(roots, theta, betas)
    err_j, err_k = [], []
    for t in range(N_CASES):
        kj = forward_kinematics(body, roots[t:t + 1], theta[t:t + 1], betas[t], layout="joints")
        kc = forward_kinematics(body, roots[t:t + 1], theta[t:t + 1], betas[t], layout="coco23")
        err_j.append(np.linalg.norm(kj.joints[0] - ref["joints"][t], axis=-1).max())
        err_k.append(np.linalg.norm(kc.points[0] - ref["coco23"][t], axis=-1).max())
    print(f"anny joints max error {max(err_j):.3g} m, coco23 max error {max(err_k):.3g} m")
    assert max(err_j) <= 1e-3
    assert max(err_k) <= 2e-3
    assert max(err_j) < 1e-9 and max(err_k) < 1e-5  # exact up to pruned negligible weights


def test_regressor_order_and_rest_frame(body):
    """The canonical rest: root at origin, +y up (head above feet), +z forward (toes ahead of heels),
    +x left (left hip at +x); coco23 reordered by name from Anny's regressor."""
    J, _ = body.rest_joints(REFERENCE_BETAS)
    ix = {n: i for i, n in enumerate(SMPL24_JOINTS)}
    assert np.allclose(J[0], 0.0, atol=1e-12)
    assert J[ix["head"], 1] > J[ix["pelvis"], 1] > J[ix["left_ankle"], 1]
    assert J[ix["left_foot"], 2] > J[ix["left_ankle"], 2] + 0.05
    assert J[ix["left_hip"], 0] > 0.05 > -0.05 > J[ix["right_hip"], 0]
    ref = body.anny_forward(np.eye(4)[None], np.zeros((1, 69)), REFERENCE_BETAS)
    kc = forward_kinematics(body, np.eye(4)[None], np.zeros((1, 69)), REFERENCE_BETAS, layout="coco23")
    names = layout_names("coco23")
    assert np.allclose(kc.points, ref["coco23"], atol=1e-5)
    p = dict(zip(names, kc.points[0]))
    assert p["left_big_toe"][2] > p["left_heel"][2] + 0.1 and p["nose"][2] > p["left_ear"][2]
    assert np.allclose(ref["joints"][0], J, atol=1e-12)


def test_pose_round_trip(body):
    """from_anny_pose inverts to_anny_pose (through Anny's own bone poses)."""
    rng = np.random.default_rng(3)
    roots, theta, betas = random_case(rng, 5)
    ref = body.anny_forward(roots, theta, betas[0])
    w_T_root, th = body.from_anny_pose(ref["bone_poses"])
    assert np.allclose(w_T_root, roots, atol=1e-12)
    assert np.allclose(th, theta, atol=1e-10)


# ---------------------------------------------------------------------------------- derivatives


def test_rest_joint_jacobian_vs_finite_differences(body):
    rng = np.random.default_rng(11)
    h = 1e-6
    for _ in range(3):
        b = smooth_betas(rng)
        J, dJ = body.rest_joints(b)
        assert J.shape == (24, 3) and dJ.shape == (24, 3, 6) and J.dtype == dJ.dtype == np.float64
        fd = np.stack([(body.rest_joints(b + h * e)[0] - body.rest_joints(b - h * e)[0]) / (2 * h)
                       for e in np.eye(6)], axis=-1)
        assert np.abs(dJ).max() > 0.05  # shape matters
        np.testing.assert_allclose(dJ, fd, rtol=0, atol=1e-7 * np.abs(dJ).max())


def test_keypoint_offset_jacobian_and_fk_d_beta(body):
    """∂o/∂β vs central differences, and the FK's ∂points/∂β (which uses it) likewise."""
    rng = np.random.default_rng(12)
    h = 1e-6
    b = smooth_betas(rng)
    kmap = body.keypoints("coco23")
    off, doff = body.keypoint_offsets(kmap, b)
    assert off.shape == (len(kmap.kp), 3) and doff.shape == (len(kmap.kp), 3, 6)
    fd = np.stack([(body.keypoint_offsets(kmap, b + h * e)[0] - body.keypoint_offsets(kmap, b - h * e)[0]) / (2 * h)
                   for e in np.eye(6)], axis=-1)
    np.testing.assert_allclose(doff, fd, rtol=0, atol=1e-7 * np.abs(doff).max())
    roots, theta, _ = random_case(rng, 2)
    k = forward_kinematics(body, roots, theta, b, layout="coco23", jacobians=True)
    fd = np.stack([(forward_kinematics(body, roots, theta, b + h * e, layout="coco23").points
                    - forward_kinematics(body, roots, theta, b - h * e, layout="coco23").points) / (2 * h)
                   for e in np.eye(6)], axis=-1)
    np.testing.assert_allclose(k.d_beta, fd, rtol=0, atol=1e-7 * np.abs(fd).max())


def test_attachments_are_the_tangent_at_the_reference_shape(body):
    kmap = body.keypoints("coco23")
    b0 = np.array(REFERENCE_BETAS)
    off, doff = body.keypoint_offsets(kmap, b0)
    np.testing.assert_allclose(kmap.offset0 + kmap.offset_dirs @ b0, off, atol=1e-12)
    np.testing.assert_allclose(kmap.offset_dirs, doff, atol=1e-12)
    sums = np.bincount(kmap.kp, weights=kmap.weight)
    np.testing.assert_allclose(sums, 1.0, atol=1e-12)


# ---------------------------------------------------------------------------------- layouts


def test_every_layout_is_placed(body):
    for layout in (*LAYOUTS, "joints"):
        kmap = body.keypoints(layout)
        off, doff = body.keypoint_offsets(kmap, REFERENCE_BETAS)
        assert np.isfinite(off).all() and np.isfinite(doff).all()
    k = forward_kinematics(body, np.eye(4)[None], np.zeros((1, 69)), REFERENCE_BETAS, layout="mediapipe33")
    p = dict(zip(layout_names("mediapipe33"), k.points[0]))
    J, _ = body.rest_joints(REFERENCE_BETAS)
    head, wrist = J[SMPL24_JOINTS.index("head")], J[SMPL24_JOINTS.index("left_wrist")]
    k25 = forward_kinematics(body, np.eye(4)[None], np.zeros((1, 69)), REFERENCE_BETAS, layout="body25b")
    top = k25.points[0][layout_names("body25b").index("head_top")]
    assert top[1] > head[1] + 0.1  # head top well above the head joint
    for f in ("left_thumb", "left_index", "left_pinky"):
        assert 0.05 < np.linalg.norm(p[f] - wrist) < 0.25
    assert p["left_eye_outer"][0] > p["left_eye"][0] > p["left_eye_inner"][0] > 0  # +x is left
    assert set(body.approximate_keypoints) <= set(layout_names("mediapipe33"))


def test_mesh_output(body):
    out = body.anny_forward(np.eye(4)[None], np.zeros((1, 69)), REFERENCE_BETAS)
    V = out["vertices"][0]
    assert out["vertices"].dtype == np.float64 and body.faces.shape[1] == 3
    assert body.faces.max() < len(V)
    height = V[:, 1].max() - V[:, 1].min()
    assert 1.2 < height < 2.0  # metres, canonical +y up


# ---------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("betas", [np.full(5, 0.5), np.full(7, 0.5), np.full((2, 6), 0.5)])
def test_wrong_beta_length(body, betas):
    with pytest.raises(InputError, match="betas"):
        body.rest_joints(betas)


@pytest.mark.parametrize("i, value", [(0, -0.1), (1, 1.2), (3, np.nan), (5, np.inf)])
def test_beta_out_of_range(body, i, value):
    b = np.array(REFERENCE_BETAS)
    b[i] = value
    with pytest.raises(InputError, match="betas"):
        body.rest_joints(b)
    with pytest.raises(InputError, match="betas"):
        forward_kinematics(body, np.eye(4)[None], np.zeros((1, 69)), b, layout="coco17")


def test_bad_pose_inputs(body):
    with pytest.raises(InputError, match="theta"):
        body.to_anny_pose(np.eye(4)[None], np.zeros((1, 68)), REFERENCE_BETAS)
    with pytest.raises(InputError, match="w_T_root"):
        body.to_anny_pose(np.zeros((1, 4, 4)), np.zeros((1, 69)), REFERENCE_BETAS)
    with pytest.raises(InputError, match="bone poses"):
        body.from_anny_pose(np.zeros((1, 24, 4, 4)))
    with pytest.raises(InputError, match="betas"):
        body.to_anny_pose(np.eye(4)[None], np.zeros((1, 69)), np.full((2, 6), 0.5))


def test_missing_anny_is_a_clear_input_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "anny", None)  # makes `import anny` raise ImportError
    with pytest.raises(InputError, match="pip install"):
        AnnyBody()


# ---------------------------------------------------------------------------------- loading


def test_importing_the_library_does_not_import_anny():
    code = ("import sys, trophies_graph, trophies_graph.body, trophies_graph.body.anny; "
            "assert 'anny' not in sys.modules, 'anny imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_cache_dir_default_and_env(monkeypatch, tmp_path):
    monkeypatch.delenv("ANNY_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert anny_mod.anny_cache_dir() == tmp_path / "trophies_graph" / "anny"
    monkeypatch.setenv("ANNY_CACHE_DIR", str(tmp_path / "elsewhere"))
    assert anny_mod.anny_cache_dir() == tmp_path / "elsewhere"


def test_first_build_prunes_only_what_it_created(monkeypatch, tmp_path):
    """A (fake) first build writes the three cache files; only the compact one is kept, and files
    that were there before are never touched. Anny's cache setting is restored afterwards."""
    import anny
    import anny.paths

    old = tmp_path / "v14" / "build_model_data_old.safetensors"
    old.parent.mkdir(parents=True)
    old.write_bytes(b"x")
    previous = anny.paths.get_anny_cache_path()

    def fake_anny():
        d = anny.paths.get_anny_cache_path() / "v14"
        for name in ("load_data_a", "build_model_data_b", "build_compact_model_data_c"):
            (d / f"{name}.safetensors").write_bytes(b"x")
        return "model"

    monkeypatch.setattr(anny, "Anny", fake_anny)
    assert anny_mod._build_anny(tmp_path, prune_cache=True) == "model"
    assert sorted(p.name for p in (tmp_path / "v14").iterdir()) == [
        "build_compact_model_data_c.safetensors", "build_model_data_old.safetensors"]
    assert anny.paths.get_anny_cache_path() == previous

"""SMPL loader: file formats, exactness against the smplx package, bad input.

Model files are random but laid out like the real ones (``tests/smpl_fixture.py``); no licensed
data is used. Joints are compared with smplx's forward pass for 100 random poses and shapes
(≤ 1e-6 m), vertex keypoints with smplx's vertices on a file whose pose correctives are zero.
"""

from __future__ import annotations

import os
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

from trophies_graph.body.layouts import CANONICAL_KEYPOINTS, LAYOUTS
from trophies_graph.body.model import SMPL24_JOINTS
from trophies_graph.body.smpl import (
    APPROXIMATE_FACE,
    MIN_WEIGHT,
    SMPL_VERTEX_IDS,
    SMPLX_STATIC_LANDMARKS,
    SMPLX_VERTEX_IDS,
    SMPLBody,
    read_model_file,
)
from trophies_graph.errors import InputError

sys.path.insert(0, str(Path(__file__).parent))
import smpl_fixture as fx  # noqa: E402

torch = pytest.importorskip("torch")
smplx = pytest.importorskip("smplx")

N_SAMPLES = 100
TOL = 1e-6  # metres


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("smpl_models")
    rand = fx.make_model("smpl", seed=0, posedirs="random")
    zero = fx.make_model("smpl", seed=1, posedirs="zero")
    out = {"data_random": rand, "data_zero": zero}
    out["npz"] = fx.write_model(rand, d / "SMPL_NEUTRAL.npz", "npz")
    out["pkl"] = fx.write_model(rand, d / "SMPL_NEUTRAL.pkl", "pkl")
    out["pkl_chumpy"] = fx.write_model(rand, d / "basicModel_neutral_lbs_10_207_0_v1.0.0.pkl", "pkl_chumpy")
    out["zero_pkl"] = fx.write_model(zero, d / "SMPL_ZERO_POSEDIRS.pkl", "pkl")
    for kind in ("smplh", "smplx"):
        data = fx.make_model(kind, seed=2, posedirs="zero")
        out[f"data_{kind}"] = data
        out[kind] = fx.write_model(data, d / f"{kind.upper()}_NEUTRAL.npz", "npz")
    out["dir"] = d
    return out


def _smplx_forward(model, betas, global_orient, body_pose, transl, **extra):
    """smplx output (joints, vertices) as float64 numpy arrays."""
    t = lambda a: torch.tensor(np.asarray(a), dtype=torch.float64)  # noqa: E731
    kw = {k: t(v) for k, v in extra.items()}
    with torch.no_grad():
        o = model(betas=t(betas), global_orient=t(global_orient), body_pose=t(body_pose),
                  transl=t(transl), **kw)
    return o.joints.numpy(), o.vertices.numpy()


def _random_params(rng, n, n_pose=69):
    go = rng.normal(size=(n, 3)) * 1.5
    bp = rng.normal(size=(n, n_pose)) * 0.5
    tr = rng.normal(size=(n, 3))
    betas = rng.normal(size=(n, 10)) * 1.5
    return go, bp, tr, betas


def _posed(model, go, bp, tr, betas, layout):
    """Our posed keypoints (N, K, 3) and joints (N, 24, 3), one forward_kinematics call per shape."""
    from trophies_graph.body.kinematics import forward_kinematics

    pts, jts = [], []
    for i in range(len(go)):
        w_T_root, theta = model.from_smpl_params(go[i:i + 1], bp[i:i + 1], tr[i:i + 1], betas[i])
        k = forward_kinematics(model, w_T_root, theta, betas[i], layout=layout)
        pts.append(k.points[0])
        jts.append(k.joints[0])
    return np.array(pts), np.array(jts)


def _expected_coefficients(model: SMPLBody, name: str, ids: dict) -> dict:
    """The keypoint as a linear combination of smplx outputs: {('v', id) | ('j', joint): coef}."""
    if name in ids:
        return {("v", ids[name]): 1.0}
    if name.endswith("foot_index"):
        side = name.split("_")[0]
        return {("v", ids[f"{side}_big_toe"]): 0.75, ("v", ids[f"{side}_small_toe"]): 0.25}
    if name == "head_top":
        W = model.skinning_weights
        on_head = np.flatnonzero(np.argmax(W, axis=1) == SMPL24_JOINTS.index("head"))
        return {("v", int(on_head[np.argmax(model.v_template[on_head, 1])])): 1.0}
    if name == "neck":
        return {("j", 16): 0.5, ("j", 17): 0.5}
    if name == "mid_hip":
        return {("j", 1): 0.5, ("j", 2): 0.5}
    if name in APPROXIMATE_FACE:
        out: dict = {}
        for n, c in APPROXIMATE_FACE[name].items():
            out[("v", ids[n])] = out.get(("v", ids[n]), 0.0) + c
        return out
    return {("j", SMPL24_JOINTS.index(name)): 1.0}


def _combine(coefs, joints, verts, joint_src):
    return sum(c * (verts[:, i] if kind == "v" else joints[:, joint_src[i]])
               for (kind, i), c in coefs.items())


# ------------------------------------------------------------------------------ file formats


def test_chumpy_pickle_needs_chumpy_but_loader_does_not(files):
    import importlib.util

    if importlib.util.find_spec("chumpy") is None:  # the file really references chumpy classes
        with pytest.raises(ModuleNotFoundError, match="chumpy"):
            with open(files["pkl_chumpy"], "rb") as fh:
                pickle.load(fh, encoding="latin1")
    had_chumpy = "chumpy" in sys.modules
    m = SMPLBody.from_file(files["pkl_chumpy"])
    assert ("chumpy" in sys.modules) == had_chumpy  # never imported
    assert m.kind == "smpl" and m.topology == "smpl"


def test_all_formats_give_the_same_model(files):
    models = [SMPLBody.from_file(files[f]) for f in ("npz", "pkl", "pkl_chumpy")]
    d = {k: np.asarray(v, dtype=np.float64) for k, v in files["data_random"].items()}
    J = d["J_regressor"] @ d["v_template"]
    dJ = np.einsum("jv,vcb->jcb", d["J_regressor"], d["shapedirs"])
    for m in models:
        assert m.joints0.dtype == np.float64
        np.testing.assert_allclose(m.joints0, J - J[0], atol=1e-12)
        np.testing.assert_allclose(m.joint_dirs, dJ - dJ[0], atol=1e-12)
        np.testing.assert_allclose(m.root_offset(np.ones(10)), J[0] + dJ[0] @ np.ones(10), atol=1e-12)
        assert m.joint_names == SMPL24_JOINTS and m.n_betas == 10
        a, b = m.attachments(), models[0].attachments()
        assert a.keys() == b.keys()
        for k in a:
            for (j1, w1, o1, d1), (j2, w2, o2, d2) in zip(a[k], b[k]):
                assert j1 == j2 and abs(w1 - w2) < 1e-15
                np.testing.assert_allclose(o1, o2, atol=1e-15)
                np.testing.assert_allclose(d1, d2, atol=1e-15)


def test_npz_object_array_is_read_without_unrestricted_pickle(files, tmp_path):
    import scipy.sparse as sp

    d = dict(files["data_random"])
    obj = np.empty((), dtype=object)
    obj[()] = sp.csr_matrix(d["J_regressor"])
    d["J_regressor"] = obj
    p = tmp_path / "object.npz"
    np.savez(p, **d)
    m = SMPLBody.from_file(p)
    ref = SMPLBody.from_file(files["npz"])
    np.testing.assert_allclose(m.joints0, ref.joints0, atol=1e-15)


def test_every_canonical_keypoint_and_layout(files):
    m = SMPLBody.from_file(files["npz"])
    assert set(CANONICAL_KEYPOINTS) <= set(m.attachments())
    for layout in LAYOUTS:
        km = m.keypoints(layout)
        sums = np.bincount(km.kp, weights=km.weight, minlength=km.n_keypoints)
        np.testing.assert_allclose(sums, 1.0, atol=1e-12)
    assert m.approximate_keypoints == set(APPROXIMATE_FACE)
    strict = SMPLBody.from_file(files["npz"], approximate_face=False)
    assert not strict.approximate_keypoints
    strict.keypoints("coco17")
    with pytest.raises(InputError, match="mouth_left"):
        strict.keypoints("mediapipe33")


def test_smplx_landmarks_make_face_points_exact(files):
    m = SMPLBody.from_file(files["smplx"])
    assert m.kind == "smplx" and m.topology == "smplx" and not m.approximate_keypoints
    m.keypoints("mediapipe33")


# ------------------------------------------------------------------------------ exactness vs smplx


def test_joints_match_smplx_100_random_poses_and_shapes(files):
    m = SMPLBody.from_file(files["npz"])
    ref = smplx.SMPL(model_path=str(files["pkl"]), dtype=torch.float64)
    rng = np.random.default_rng(10)
    go, bp, tr, betas = _random_params(rng, N_SAMPLES)
    joints_ref, _ = _smplx_forward(ref, betas, go, bp, tr)
    _, joints = _posed(m, go, bp, tr, betas, "joints")
    err = np.abs(joints - joints_ref[:, :24]).max()
    print(f"\nSMPL joints vs smplx, {N_SAMPLES} random poses/shapes: max |error| = {err:.3e} m")
    assert err <= TOL


def test_joints_exact_to_rounding_without_smplx_rodrigues_epsilon(files, monkeypatch):
    """The ≈ 2e-8 m above is smplx's own ``norm(rotvec + 1e-8)`` in batch_rodrigues; without it
    the joints agree to rounding (the fixture's arrays are float32, which smplx also uses)."""
    from trophies_graph.geometry import exp_so3

    monkeypatch.setattr(smplx.lbs, "batch_rodrigues",
                        lambda rv, epsilon=0.0: torch.tensor(exp_so3(rv.numpy())))
    m = SMPLBody.from_file(files["pkl_chumpy"])
    ref = smplx.SMPL(model_path=str(files["pkl"]), dtype=torch.float64)
    go, bp, tr, betas = _random_params(np.random.default_rng(15), 20)
    joints_ref, _ = _smplx_forward(ref, betas, go, bp, tr)
    _, joints = _posed(m, go, bp, tr, betas, "joints")
    assert np.abs(joints - joints_ref[:, :24]).max() <= 1e-12


def test_vertex_keypoints_match_smplx_vertices(files):
    m = SMPLBody.from_file(files["zero_pkl"])
    ref = smplx.SMPL(model_path=str(files["zero_pkl"]), dtype=torch.float64)
    rng = np.random.default_rng(11)
    go, bp, tr, betas = _random_params(rng, N_SAMPLES)
    joints_ref, verts_ref = _smplx_forward(ref, betas, go, bp, tr)
    worst = {}
    for layout in ("mediapipe33", "body25b", "halpe26"):
        pts, _ = _posed(m, go, bp, tr, betas, layout)
        for k, name in enumerate(LAYOUTS[layout]):
            exp = _combine(_expected_coefficients(m, name, SMPL_VERTEX_IDS), joints_ref, verts_ref, range(24))
            worst[name] = np.abs(pts[:, k] - exp).max()
    err = max(worst.values())
    print(f"\nSMPL keypoints vs smplx vertices/joints (posedirs = 0): max |error| = {err:.3e} m "
          f"over {len(worst)} keypoints")
    assert err <= TOL, {k: v for k, v in worst.items() if v > TOL}


@pytest.mark.parametrize("kind", ["smplh", "smplx"])
def test_smplh_smplx_joints_and_keypoints_match_smplx(files, kind):
    m = SMPLBody.from_file(files[kind])
    assert m.kind == kind
    cls = smplx.SMPLX if kind == "smplx" else smplx.SMPLH
    kw = {"use_face_contour": False} if kind == "smplx" else {}
    n = 20
    ref = cls(model_path=str(files[kind]), ext="npz", dtype=torch.float64, use_pca=False, batch_size=n,
              flat_hand_mean=True, **kw)
    rng = np.random.default_rng(12)
    go, bp, tr, betas = _random_params(rng, n, n_pose=63)
    joints_ref, verts_ref = _smplx_forward(ref, betas, go, bp, tr)
    src = list(range(22)) + ([28, 43] if kind == "smplx" else [25, 40])  # middle-finger bases
    pts, joints = _posed(m, go, bp, tr, betas, "mediapipe33")
    assert np.abs(joints - joints_ref[:, src]).max() <= TOL
    ids = SMPLX_VERTEX_IDS if kind == "smplx" else SMPL_VERTEX_IDS
    for k, name in enumerate(LAYOUTS["mediapipe33"]):
        if kind == "smplx" and name in SMPLX_STATIC_LANDMARKS:
            exp = joints_ref[:, 55 + 21 + SMPLX_STATIC_LANDMARKS[name]]  # smplx appends landmarks
        else:
            exp = _combine(_expected_coefficients(m, name, ids), joints_ref, verts_ref, src)
        assert np.abs(pts[:, k] - exp).max() <= TOL, name


def test_shape_jacobian_matches_finite_differences(files):
    from trophies_graph.body.kinematics import forward_kinematics

    m = SMPLBody.from_file(files["npz"])
    rng = np.random.default_rng(13)
    go, bp, tr, betas = _random_params(rng, 3)
    W, th = m.from_smpl_params(go, bp, tr, betas[0])
    k = forward_kinematics(m, W, th, betas[0], layout="coco23", jacobians=True)
    h = 1e-4
    for b in range(m.n_betas):
        e = np.zeros(m.n_betas)
        e[b] = h
        plus = forward_kinematics(m, W, th, betas[0] + e, layout="coco23").points
        minus = forward_kinematics(m, W, th, betas[0] - e, layout="coco23").points
        np.testing.assert_allclose(k.d_beta[..., b], (plus - minus) / (2 * h), atol=1e-8)


# ------------------------------------------------------------------------------ SMPL parameters


def test_smpl_params_round_trip(files):
    m = SMPLBody.from_file(files["npz"])
    rng = np.random.default_rng(14)
    go, bp, tr, betas = _random_params(rng, 6)
    axis = rng.normal(size=(2, 3))
    go[:2] = axis / np.linalg.norm(axis, axis=1, keepdims=True) * (np.pi - 1e-4)  # near π
    go[2] = 0.0
    W, th = m.from_smpl_params(go, bp, tr, betas[0])
    np.testing.assert_allclose(W[:, :3, 3], tr + m.root_offset(betas[0]), atol=1e-15)
    go2, bp2, tr2 = m.to_smpl_params(W, th, betas[0])
    from trophies_graph.geometry import exp_so3

    assert (np.linalg.norm(go2, axis=1) <= np.pi + 1e-12).all()
    np.testing.assert_allclose(exp_so3(go2), exp_so3(go), atol=1e-12)
    np.testing.assert_allclose(go2[:3], go[:3], atol=1e-9)  # |go| < π: the same vector
    np.testing.assert_array_equal(bp2, bp)
    np.testing.assert_allclose(tr2, tr, atol=1e-12)
    W63, th63 = m.from_smpl_params(go, bp[:, :63], tr, betas[0])
    assert th63.shape == (6, 69) and not th63[:, 63:].any()
    with pytest.raises(InputError, match="body_pose"):
        m.from_smpl_params(go, bp[:, :60], tr, betas[0])
    with pytest.raises(InputError, match="betas"):
        m.from_smpl_params(go, bp, tr, betas[0][:5])


# ------------------------------------------------------------------------------ bad input


def _write_npz(tmp_path, data, name="bad.npz"):
    p = tmp_path / name
    np.savez(p, **data)
    return p


def test_missing_key(files, tmp_path):
    d = {k: v for k, v in files["data_random"].items() if k != "J_regressor"}
    p = _write_npz(tmp_path, d)
    with pytest.raises(InputError, match=r"bad\.npz.*missing keys \['J_regressor'\]"):
        SMPLBody.from_file(p)


@pytest.mark.parametrize("key, change, match", [
    ("shapedirs", lambda a: a[:-1], r"shapedirs.*6890×3×S"),
    ("weights", lambda a: a[:, :-1], r"weights.*6890×24"),
    ("J_regressor", lambda a: a[:, :-1], r"J_regressor.*J×6890"),
    ("J_regressor", lambda a: a[:-1], r"J_regressor: 23 joints; supported"),
    ("posedirs", lambda a: a[:, :, :-1], r"posedirs.*6890×3×207"),
    ("f", lambda a: a + 10_000, r"\bf: expected F×3 integer vertex indices"),
    ("v_template", lambda a: np.where(np.arange(len(a))[:, None] == 5, np.nan, a), r"v_template.*NaN"),
    ("weights", lambda a: a * 2.0, r"weights.*sum to 1"),
])
def test_mismatched_sizes(files, tmp_path, key, change, match):
    d = dict(files["data_random"])
    d[key] = change(d[key])
    p = _write_npz(tmp_path, d)
    with pytest.raises(InputError, match=match) as e:
        SMPLBody.from_file(p)
    assert str(p) in str(e.value)


@pytest.mark.parametrize("parents, match", [
    ({5: 7}, r"not a tree in topological order: joint 5"),
    ({5: 5}, r"not a tree in topological order: joint 5"),
    ({16: 12}, r"joint 16 has parent 12; a smpl file needs parent 13"),
    ({0: 3}, r"joint 0 must be the root"),
])
def test_bad_kintree(files, tmp_path, parents, match):
    d = dict(files["data_random"])
    kt = d["kintree_table"].copy()
    for j, p in parents.items():
        kt[0, j] = p
    d["kintree_table"] = kt
    p = _write_npz(tmp_path, d)
    with pytest.raises(InputError, match=r"bad\.npz: kintree_table: .*" + match):
        SMPLBody.from_file(p)


def test_too_many_betas_lists_available(files):
    with pytest.raises(InputError, match=r"has 10 shape components.*n_betas ≤ 10"):
        SMPLBody.from_file(files["npz"], n_betas=16)
    with pytest.raises(InputError, match="n_betas"):
        SMPLBody.from_file(files["npz"], n_betas=0)
    assert SMPLBody.from_file(files["npz"], n_betas=4).joint_dirs.shape == (24, 3, 4)


def test_unknown_layout(files):
    m = SMPLBody.from_file(files["npz"])
    with pytest.raises(InputError, match=r"unknown keypoint layout 'coco99'.*coco17"):
        m.keypoints("coco99")


def test_unknown_topology_has_joint_keypoints_only(files, tmp_path):
    d = dict(files["data_random"])
    keep = 6000
    d["v_template"] = d["v_template"][:keep]
    d["shapedirs"] = d["shapedirs"][:keep]
    d["posedirs"] = d["posedirs"][:keep]
    d["weights"] = d["weights"][:keep]
    Jr = d["J_regressor"][:, :keep].copy()
    Jr[Jr.sum(axis=1) == 0, 0] = 1.0
    d["J_regressor"] = Jr / Jr.sum(axis=1, keepdims=True)
    d["f"] = d["f"][(d["f"] < keep).all(axis=1)]
    m = SMPLBody.from_file(_write_npz(tmp_path, d, "custom.npz"))
    assert m.topology is None
    assert set(m.attachments()) == {
        "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
        "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "neck", "mid_hip"}
    with pytest.raises(InputError, match=r"cannot place keypoints \['nose'.*it provides: left_ankle"):
        m.keypoints("coco17")
    assert m.keypoints("joints").n_keypoints == 24


def test_negligible_skinning_weights_are_dropped(files, tmp_path):
    d = dict(files["data_random"])
    W = d["weights"].copy()
    v = SMPL_VERTEX_IDS["nose"]
    W[v] = 0.0
    W[v, 15], W[v, 12], W[v, 0] = 0.7, 0.3 - 0.5 * MIN_WEIGHT, 0.5 * MIN_WEIGHT
    d["weights"] = W
    m = SMPLBody.from_file(_write_npz(tmp_path, d))
    entries = m.attachments()["nose"]
    assert [e[0] for e in entries] == ["neck", "head"]
    assert abs(sum(e[1] for e in entries) - 1.0) < 1e-15


class _RunsCode:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


@pytest.mark.parametrize("payload, match", [
    ("system", r"references (posix|nt|os)\.system, which is not an allowed class"),
    ("counter", r"references collections\.Counter"),
    ("eval", r"references builtins\.eval"),
])
def test_pickle_with_non_whitelisted_class(files, tmp_path, payload, match):
    import collections

    marker = tmp_path / "was_executed"
    d = dict(files["data_random"])
    if payload == "system":
        d["weights"] = _RunsCode(marker)
    elif payload == "counter":
        d["weights"] = collections.Counter(a=1)
    else:
        class _Eval:
            def __reduce__(self):
                return eval, ("1 + 1",)
        d["weights"] = _Eval()
    p = tmp_path / "evil.pkl"
    with open(p, "wb") as fh:
        pickle.dump(d, fh, protocol=2)
    with pytest.raises(InputError, match=match) as e:
        SMPLBody.from_file(p)
    assert "evil.pkl" in str(e.value)
    assert not marker.exists()


def test_chumpy_expression_without_data_is_refused(files, tmp_path):
    class _Node:  # pickles as chumpy.ch_ops.add with operands, no 'x'
        def __reduce_ex__(self, protocol):
            import copyreg
            return copyreg.__newobj__, (type(self),), {"a": np.ones(3), "b": np.ones(3)}

    _Node.__module__, _Node.__qualname__, _Node.__name__ = "chumpy.ch_ops", "add", "add"
    import types
    mods = {"chumpy": types.ModuleType("chumpy"), "chumpy.ch_ops": types.ModuleType("chumpy.ch_ops")}
    mods["chumpy.ch_ops"].add = _Node
    mods["chumpy"].ch_ops = mods["chumpy.ch_ops"]
    sys.modules.update(mods)
    try:
        d = dict(files["data_random"])
        d["v_template"] = _Node()
        p = tmp_path / "expr.pkl"
        with open(p, "wb") as fh:
            pickle.dump(d, fh, protocol=2)
    finally:
        for name in mods:
            del sys.modules[name]
    with pytest.raises(InputError, match=r"expr\.pkl: v_template: a chumpy\.ch_ops\.add object "
                                         r"without array data 'x'"):
        SMPLBody.from_file(p)


def test_bad_paths(tmp_path):
    with pytest.raises(InputError, match="not found"):
        SMPLBody.from_file(tmp_path / "nope.pkl")
    (tmp_path / "model.json").write_text("{}")
    with pytest.raises(InputError, match="unknown extension '.json'"):
        read_model_file(tmp_path / "model.json")
    (tmp_path / "junk.pkl").write_bytes(b"not a pickle")
    with pytest.raises(InputError, match="junk.pkl: cannot be read as a pickle"):
        read_model_file(tmp_path / "junk.pkl")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="junk.npz: cannot be read"):
        read_model_file(tmp_path / "junk.npz")

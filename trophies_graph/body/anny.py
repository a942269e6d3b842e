"""Adapter over the Anny body model (PyPI ``anny``, Apache-2.0, NAVER LABS; optional extra ``[anny]``).

Anny is a MakeHuman-based body with 104 bones, 6 phenotype parameters, z up, metres, and a COCO
keypoint regressor (23 points). :class:`AnnyBody` exposes it through the :class:`BodyModel`
protocol as the SMPL-24 skeleton, in the shared canonical frame (+y up, +z forward, +x left, root
joint at the origin), so that θ and the joint-angle priors are those of every other model.

**Frames.** Anny's axes are +x left, +z up, the body facing −y; ``R_CANON_FROM_ANNY`` maps them
to the canonical axes. Our rest pose is Anny's *reference pose* (its identity pose in the
``local-ref`` parametrisation: arms in an A-pose, not SMPL's T-pose). Rest joint j is the head
of Anny bone ``BONE_OF_JOINT[j]`` in that pose. In the ``local-ref`` parametrisation a bone's
delta ``[D | d]`` is a rotation about its head in world-aligned axes, and bones with an identity
delta follow their parent rigidly; so the SMPL-24 forward kinematics is exactly Anny's when

- the mapped bone of joint j gets ``D = Rᵀ Exp(θ_j) R`` with ``R = R_CANON_FROM_ANNY``
  (conjugation: the same physical rotation), ``d = 0``;
- the root bone gets ``D = U_0 · w_R_root · R`` and ``d = U_0 · w_t_root`` (``U_0`` its
  reference orientation, the identity in Anny 0.6), so Anny's output lands in our world frame;
- ``left_foot`` / ``right_foot`` (SMPL's toe joint) and ``left_hand`` / ``right_hand`` (SMPL's
  finger joint) have no single bone: their bone is the middle toe / middle finger base
  (``toe3-1``, ``finger3-1``), and the sibling toes / the other fingers' base bones
  (``CO_DRIVEN``, thumb excluded) get the same rotation about that joint's centre,
  ``d = (D − I)(h_c − h_joint)`` (Anny axes);
- every other bone (spine subdivisions ``spine05/04``, ``pelvis.L/R``, twist bones
  ``upperleg02/lowerleg02/upperarm02/lowerarm02``, ``shoulder01``, ``metacarpal*``, the thumb,
  finger and toe phalanges, ``neck02/03``, eyes) keeps an identity delta.

:meth:`AnnyBody.to_anny_pose` builds these inputs, :meth:`AnnyBody.from_anny_pose` maps Anny's
posed bones back (exact for poses from ``to_anny_pose``; otherwise the rotations of unmapped bones
are folded into the mapped joints).

**Keypoints are exact skinned points.** With every Anny bone driven rigidly by one of our joints
(its nearest mapped or co-driven ancestor), Anny's linear blend skinning of a vertex is
``Σ_b w_vb G_{j(b)} o_vb``. A regressed keypoint ``Σ_v r_kv v`` is therefore exactly
``Σ_j W_kj G_j o_kj(β)`` with constant weights ``W_kj = Σ_{v, b: j(b)=j} r_kv w_vb`` and offsets
``o_kj(β)`` (joint frame, metres) nonlinear in β. No blending approximation is involved: the FK of
:mod:`trophies_graph.body.kinematics` reproduces Anny's posed joints to rounding (≈2e-15 m) and
``KeypointsRegressor.coco`` to ≈1e-6 m (entries lighter than ``MIN_WEIGHT`` = 1e-6 are dropped:
107 → 77 attachments for ``coco23``). ``keypoint_offsets`` returns the exact ``o(β)`` and ``∂o/∂β``;
``attachments()`` gives their tangent at ``REFERENCE_BETAS`` (``offset0 = o(β_ref) − ∂o·β_ref``,
``offset_dirs = ∂o(β_ref)``) as the protocol's linear form.

Canonical keypoints placed (every layout of :mod:`trophies_graph.body.layouts` works):

- ``coco23`` (COCO-17 + big/small toes + heels): Anny's COCO regressor, exactly;
- ``neck`` / ``mid_hip``: midpoints of the COCO shoulders / hips (OpenPose's definitions);
- ``left_foot_index``: 0.75·big toe + 0.25·small toe (as :mod:`trophies_graph.body.smpl`);
- ``head_top``: the highest vertex skinned mostly to the ``head`` bone (reference pose, β_ref);
- ``left_thumb`` / ``left_index`` / ``left_pinky``: fingertips, the vertex of ``finger1-3`` /
  ``finger2-3`` / ``finger5-3`` farthest along that bone (as the SMPL model's fingertip vertices);
- eye inner/outer corners and mouth corners (MediaPipe): **approximate** affine combinations of
  the eye, nose and ear keypoints (``trophies_graph.body.smpl.APPROXIMATE_FACE``, 1–2 cm off;
  listed in ``APPROXIMATE_KEYPOINTS``).

**Shape.** β = Anny's 6 phenotype parameters ``PHENOTYPES`` (gender 0 male … 1 female, age 0 baby,
1/3 child, 2/3 young adult, 1 old, muscle, weight, height, proportions), each in [0, 1] (outside:
:class:`InputError`); reference ``REFERENCE_BETAS`` = 0.5 each (Anny's default). Anny interpolates
blend shapes piecewise-linearly between anchors (muscle and weight have a kink at 0.5, age at 1/3
and 2/3): J(β) and o(β) are continuous, their derivatives (exact, torch forward-mode autograd
through Anny's own code) are one-sided there. Results per β are cached (LRU of 32 shapes); a new
β costs ≈20–40 ms (one forward-mode pass of a small Anny sub-model), a cached one a few µs.

**Cost and cache.** ``import trophies_graph.body.anny`` imports neither torch nor anny;
``AnnyBody()`` imports anny (≈3–4 s with torch and warp); the Anny model is built on first use
(:meth:`AnnyBody.load`) and shared by the instances of a process. The first build on a machine runs
``anny.Anny()`` from its source data (about a minute, peak ≈1.8 GB RAM; docs/DECISIONS.md) and
writes ≈790 MB to the cache directory: ``$ANNY_CACHE_DIR`` if set, else
``$XDG_CACHE_HOME/trophies_graph/anny`` (``~/.cache/trophies_graph/anny``). Only the 51 MB compact
file is needed afterwards, so the files this first build created besides it are deleted (files
already there are never touched; ``prune_cache=False`` keeps everything, e.g. if other Anny
configurations will be built from the same directory). Later loads take ≈0.5 s, and the first
shape evaluation ≈0.6 s (torch warm-up). Anny imports ``warp-lang``; its start-up banner on
stdout is silenced (log level raised to warnings) when warp was not already imported.
"""

from __future__ import annotations

import os
import sys
import warnings
from collections import OrderedDict
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from trophies_graph.body.layouts import JOINTS_LAYOUT, layout_names
from trophies_graph.body.model import SMPL24_JOINTS, SMPL24_PARENTS, BodyModel, KeypointMap
from trophies_graph.body.rest_pose import arm_rest_alignment, to_model_theta
from trophies_graph.body.smpl import APPROXIMATE_FACE
from trophies_graph.errors import InputError, check_array
from trophies_graph.geometry import check_poses, exp_so3, log_so3

#: Anny's phenotype parameters, in the order of β.
PHENOTYPES: tuple[str, ...] = ("gender", "age", "muscle", "weight", "height", "proportions")
#: Valid range of every β entry.
BETA_RANGE: tuple[float, float] = (0.0, 1.0)
#: The reference shape (Anny's default phenotype) at which ``attachments()`` are linearised.
REFERENCE_BETAS: np.ndarray = np.full(len(PHENOTYPES), 0.5)
REFERENCE_BETAS.setflags(write=False)

#: Canonical axes (+x left, +y up, +z forward) from Anny's axes (+x left, +z up, facing −y).
R_CANON_FROM_ANNY: np.ndarray = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
R_CANON_FROM_ANNY.setflags(write=False)

#: Anny bone (of the default 104-bone ``anny`` rig) whose head is each SMPL-24 joint.
BONE_OF_JOINT: dict[str, str] = {
    "pelvis": "root",
    "left_hip": "upperleg01.L", "right_hip": "upperleg01.R",
    "spine1": "spine03",
    "left_knee": "lowerleg01.L", "right_knee": "lowerleg01.R",
    "spine2": "spine02",
    "left_ankle": "foot.L", "right_ankle": "foot.R",
    "spine3": "spine01",
    "left_foot": "toe3-1.L", "right_foot": "toe3-1.R",
    "neck": "neck01",
    "left_collar": "clavicle.L", "right_collar": "clavicle.R",
    "head": "head",
    "left_shoulder": "upperarm01.L", "right_shoulder": "upperarm01.R",
    "left_elbow": "lowerarm01.L", "right_elbow": "lowerarm01.R",
    "left_wrist": "wrist.L", "right_wrist": "wrist.R",
    "left_hand": "finger3-1.L", "right_hand": "finger3-1.R",
}

#: Bones that rotate with a joint about that joint's centre, besides its own bone.
CO_DRIVEN: dict[str, tuple[str, ...]] = {
    f"{side}_foot": tuple(f"toe{i}-1.{s}" for i in (1, 2, 4, 5)) for side, s in (("left", "L"), ("right", "R"))
} | {
    f"{side}_hand": tuple(f"finger{i}-1.{s}" for i in (2, 4, 5)) for side, s in (("left", "L"), ("right", "R"))
}

#: Keypoints that are approximations (affine combinations of other keypoints), not mesh points.
APPROXIMATE_KEYPOINTS: tuple[str, ...] = (
    "left_eye_inner", "left_eye_outer", "right_eye_inner", "right_eye_outer", "mouth_left", "mouth_right",
)

#: Skinned-keypoint entries (base point, joint) lighter than this are dropped (see _AnnyCore).
MIN_WEIGHT = 1e-6

_FINGERTIP_BONE = {"thumb": "finger1-3", "index": "finger2-3", "pinky": "finger5-3"}
_LRU_SIZE = 32


# ---------------------------------------------------------------------------------- loading


def anny_cache_dir() -> Path:
    """Anny's cache directory: ``$ANNY_CACHE_DIR``, else ``$XDG_CACHE_HOME/trophies_graph/anny``
    (``~/.cache/trophies_graph/anny``)."""
    env = os.environ.get("ANNY_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "trophies_graph" / "anny"


def _import_anny():
    """Import anny (and torch), or raise :class:`InputError` saying how to install it."""
    quiet_warp = "warp" not in sys.modules
    try:
        if quiet_warp:
            try:
                import warp

                warp.config.log_level = max(warp.config.log_level, warp.LOG_WARNING)
            except ImportError:
                pass
        import anny
        import torch  # noqa: F401  (anny depends on it)
    except ImportError as exc:
        raise InputError(
            "body model 'anny' needs the optional package 'anny' (pip install 'trophies-graph[anny]' "
            f"or pip install anny): {exc}"
        ) from None
    return anny


def _safetensors(directory: Path) -> set[Path]:
    return set(directory.rglob("*.safetensors")) if directory.is_dir() else set()


def _build_anny(cache_dir: Path, prune_cache: bool):
    """``anny.Anny()`` with its cache in ``cache_dir``; prunes what a first build added (see module)."""
    anny = _import_anny()
    import anny.paths

    cache_dir.mkdir(parents=True, exist_ok=True)
    before = _safetensors(cache_dir)
    previous = anny.paths.get_anny_cache_path()
    anny.paths.set_anny_cache_path(cache_dir)
    try:
        model = anny.Anny()
    finally:
        anny.paths.set_anny_cache_path(previous)
    if prune_cache:
        added = _safetensors(cache_dir) - before
        if any(p.name.startswith("build_compact_model_data_") for p in added):
            for p in added:
                if not p.name.startswith("build_compact_model_data_"):
                    p.unlink(missing_ok=True)
    return model


@contextmanager
def _one_thread(torch):
    """Run torch single-threaded inside (restored after): the sub-model's ops are tiny, and on
    busy shared cores torch's intra-op threads made them 10–20× slower (measured)."""
    n = torch.get_num_threads()
    if n > 1:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if n > 1:
            torch.set_num_threads(n)


_CORES: dict[str, "_AnnyCore"] = {}


def _core(cache_dir: Path, prune_cache: bool) -> "_AnnyCore":
    key = str(cache_dir.expanduser().resolve())
    core = _CORES.get(key)
    if core is None:
        core = _CORES[key] = _AnnyCore(_build_anny(cache_dir, prune_cache))
    return core


class _AnnyCore:
    """One loaded Anny model, its keypoint tables and a small keypoint sub-model (shared per process).

    The sub-model is Anny itself (its own rig and shape code, ``Anny.from_model_data``) whose
    vertices are the aggregated (base point, bone) points ``Σ_v r_pv w_vb v / W_pb``, each skinned
    to that one bone: its forward pass gives the exact joints and keypoint offsets for any β.
    """

    def __init__(self, model):
        import torch

        self.torch = torch
        self.model = model
        self._map_skeleton(model)
        self.U = model.reference_bone_orientations.detach().cpu().numpy().astype(np.float64)  # (nb,3,3)
        self.R = np.asarray(R_CANON_FROM_ANNY)
        base, V, vbw, vbi = self._base_points(model)
        pair_base, pair_bone, self.pair_w, A = self._pairs(base, V, vbw, vbi)
        self.sub = self._sub_model(model, A, pair_bone, V)
        self._entries(np.array(pair_base, dtype=np.int64), pair_bone)

        # ---- canonical keypoint name -> [(base name, coefficient)]
        self.keypoints: dict[str, list[tuple[str, float]]] = {n: [(n, 1.0)] for n in self.base_names}
        for name in APPROXIMATE_KEYPOINTS:
            self.keypoints[name] = [(b, float(c)) for b, c in APPROXIMATE_FACE[name].items()]
        self._lru: OrderedDict[bytes, dict] = OrderedDict()

    def _map_skeleton(self, model) -> None:
        """Anny's rig (nb bones) → the SMPL-24 skeleton: ``bone_index`` (bone name → index),
        ``bone_parents`` (nb,), ``joint_bone`` (24,) the bone of each joint, ``co_driven`` (joint →
        bones rotating with it), ``bone_joint`` (nb,) the driving joint of every bone (its nearest
        mapped or co-driven ancestor). The rig must hold the mapped bones in SMPL's tree."""
        labels = list(model.bone_labels)
        if list(model.phenotype_labels) != list(PHENOTYPES):
            raise InputError(f"anny model: expected phenotypes {list(PHENOTYPES)}, got {model.phenotype_labels}")
        missing = [b for b in [*BONE_OF_JOINT.values(), *sum(CO_DRIVEN.values(), ())] if b not in labels]
        if missing:
            raise InputError(f"anny model: the rig lacks bones {missing} (expected the default 'anny' rig)")
        self.bone_index = {n: i for i, n in enumerate(labels)}
        self.bone_parents = np.asarray(model.bone_parents, dtype=np.int64)
        nb = len(labels)
        self.joint_bone = np.array([self.bone_index[BONE_OF_JOINT[j]] for j in SMPL24_JOINTS])
        # driving joint of every bone: nearest mapped or co-driven ancestor (itself included)
        driver = {int(self.joint_bone[j]): j for j in range(len(SMPL24_JOINTS))}
        self.co_driven = {}  # joint index -> bone indices
        for jname, bones in CO_DRIVEN.items():
            j = SMPL24_JOINTS.index(jname)
            self.co_driven[j] = np.array([self.bone_index[b] for b in bones])
            driver.update({int(b): j for b in self.co_driven[j]})
        self.bone_joint = np.empty(nb, dtype=np.int64)
        for b in range(nb):
            a = b
            while a not in driver:
                a = int(self.bone_parents[a])
                if a < 0:
                    raise InputError(f"anny model: bone {labels[b]} has no mapped ancestor")
            self.bone_joint[b] = driver[a]
        for j, p in enumerate(SMPL24_PARENTS):  # the mapped skeleton must be SMPL's tree
            if p >= 0:
                bone_parent = int(self.bone_parents[self.joint_bone[j]])
                if self.bone_joint[bone_parent] != p:
                    raise InputError(f"anny model: bone of joint {SMPL24_JOINTS[j]} does not descend from "
                                     f"that of {SMPL24_JOINTS[p]}")

    def _base_points(self, model) -> tuple[dict[str, np.ndarray], int, np.ndarray, np.ndarray]:
        """The base points as vertex regressor rows, from the full model at β_ref in the canonical
        reference pose → ``(base, V, vbw, vbi)``: base name → (V,) weights over the V vertices (the
        COCO regressor's rows, neck / mid-hip / foot-index combinations, head top and fingertip
        vertices), and Anny's skinning weights / bone indices (V, k). Sets ``coco_labels``,
        ``coco_regressor`` and ``base_names``."""
        import anny  # already imported by _build_anny; the module stays free of it until then

        torch = self.torch
        dt = model.dtype
        with torch.no_grad():
            out = model(pose_parameters=torch.from_numpy(self._rest_pose(1)).to(dt),
                        phenotype_kwargs=torch.from_numpy(np.array(REFERENCE_BETAS)[None]).to(dt),
                        pose_parameterization="local-ref")
        verts = out["vertices"][0].cpu().numpy()
        heads = out["bone_poses"][0, :, :3, 3].cpu().numpy()
        vbw = model.vertex_bone_weights.cpu().numpy().astype(np.float64)
        vbi = model.vertex_bone_indices.cpu().numpy().astype(np.int64)
        V = len(verts)
        dominant = vbi[np.arange(V), np.argmax(vbw, axis=1)]

        regressor = anny.KeypointsRegressor.coco(model)
        rows = {n: r for n, r in zip(regressor.labels, regressor.regression_weights.cpu().numpy().astype(np.float64))}
        self.coco_labels = tuple(regressor.labels)
        self.coco_regressor = regressor
        base: dict[str, np.ndarray] = dict(rows)
        base["neck"] = 0.5 * (rows["left_shoulder"] + rows["right_shoulder"])
        base["mid_hip"] = 0.5 * (rows["left_hip"] + rows["right_hip"])
        for side in ("left", "right"):
            base[f"{side}_foot_index"] = 0.75 * rows[f"{side}_big_toe"] + 0.25 * rows[f"{side}_small_toe"]
        on_head = np.flatnonzero(dominant == self.bone_index["head"])
        base["head_top"] = self._one_hot(V, on_head[np.argmax(verts[on_head, 1])])
        for side, s in (("left", "L"), ("right", "R")):
            for finger, bone in _FINGERTIP_BONE.items():
                b = self.bone_index[f"{bone}.{s}"]
                on = np.flatnonzero(dominant == b)
                axis = heads[b] - heads[self.bone_parents[b]]
                base[f"{side}_{finger}"] = self._one_hot(V, on[np.argmax((verts[on] - heads[b]) @ axis)])
        self.base_names = tuple(base)
        return base, V, vbw, vbi

    def _pairs(self, base: dict, V: int, vbw: np.ndarray, vbi: np.ndarray):
        """(base point, bone) pairs → ``(pair_base, pair_bone, pair_w, A)``: N pairs' base point
        (list) and bone (N,) int64, total weight ``W_pb = Σ_v r_pv w_vb`` (N,), and the sparse
        (N, V) matrix ``r_pv w_vb / W_pb`` that averages vertices into pair points."""
        import scipy.sparse  # a heavy import only Anny's build needs

        pair_base, pair_bone, pair_w, cols, vals = [], [], [], [], []
        for p, name in enumerate(self.base_names):
            r = base[name]
            vs = np.flatnonzero(r)
            coef = (r[vs, None] * vbw[vs]).ravel()
            bones = vbi[vs].ravel()
            vv = np.repeat(vs, vbw.shape[1])
            keep = coef > 0
            coef, bones, vv = coef[keep], bones[keep], vv[keep]
            ub, inv = np.unique(bones, return_inverse=True)
            W = np.bincount(inv, weights=coef)
            start = len(pair_base)
            pair_base += [p] * len(ub)
            pair_bone += ub.tolist()
            pair_w += W.tolist()
            cols.append(np.stack([start + inv, vv], axis=1))
            vals.append(coef / W[inv])
        cols = np.concatenate(cols)
        A = scipy.sparse.csr_matrix((np.concatenate(vals), (cols[:, 0], cols[:, 1])), shape=(len(pair_base), V))
        return pair_base, np.array(pair_bone, dtype=np.int64), np.array(pair_w), A

    def _sub_model(self, model, A, pair_bone: np.ndarray, V: int):
        """The keypoint sub-model: Anny's own rig and shape code (``Anny.from_model_data``) whose N
        vertices are the pair points (template and blend shapes averaged by A (N, V)), each skinned
        to its one bone ``pair_bone`` (N,)."""
        import dataclasses

        import anny  # already imported by _build_anny; the module stays free of it until then

        torch = self.torch
        dt = model.dtype
        data = model.to_model_data()
        tv = data.template_vertices.cpu().numpy().astype(np.float64)
        bs = data.blendshapes.cpu().numpy().astype(np.float64)  # (C, V, 3)
        C = bs.shape[0]
        agg_t = A @ tv
        agg_bs = (A @ bs.transpose(1, 0, 2).reshape(V, 3 * C)).reshape(-1, C, 3).transpose(1, 0, 2)
        N = len(pair_bone)
        sub_data = dataclasses.replace(
            data,
            template_vertices=torch.from_numpy(np.ascontiguousarray(agg_t)).to(dt),
            blendshapes=torch.from_numpy(np.ascontiguousarray(agg_bs)).to(dt),
            faces=torch.zeros((0, 3), dtype=torch.int64),
            texture_coordinates=None,
            face_texture_coordinate_indices=None,
            vertex_bone_weights=torch.ones((N, 1), dtype=dt),
            vertex_bone_indices=torch.from_numpy(pair_bone[:, None].copy()),
            base_mesh_vertex_indices=torch.arange(N, dtype=torch.int64),
        )
        return anny.Anny.from_model_data(
            sub_data, skinning_method="lbs", pose_parameterization="local-ref",
            bone_orientation=model.bone_orientation, root_identity_orientation=model.root_identity_orientation,
        )

    def _entries(self, pair_base_arr: np.ndarray, pair_bone: np.ndarray) -> None:
        """Entries (base point, joint), each a weighted mean of the pair points (N,) of bones that
        joint drives: ``entry_base``, ``entry_joint`` (E,), ``S`` (E, N) the mean's weights,
        ``entry_w`` (E,) each entry's share of its base point (summing to 1), ``base_entries`` (base
        name → entry indices). Entries lighter than ``MIN_WEIGHT`` are dropped."""
        N = len(pair_bone)
        pj = self.bone_joint[pair_bone]
        entries = sorted({(int(pb), int(j)) for pb, j in zip(pair_base_arr, pj)})
        self.entry_base = np.array([e[0] for e in entries], dtype=np.int64)
        self.entry_joint = np.array([e[1] for e in entries], dtype=np.int64)
        index = {e: i for i, e in enumerate(entries)}
        S = np.zeros((len(entries), N))
        for n in range(N):
            S[index[(int(pair_base_arr[n]), int(pj[n]))], n] = self.pair_w[n]
        self.entry_w = S.sum(axis=1)
        self.S = S / self.entry_w[:, None]
        # drop negligible entries (moves a point by ≲ MIN_WEIGHT × its distance to the joint's
        # carried copy, ≈ 1 µm) and renormalise each base point's weights to sum 1
        keep = self.entry_w >= MIN_WEIGHT
        self.entry_base, self.entry_joint = self.entry_base[keep], self.entry_joint[keep]
        self.S, self.entry_w = self.S[keep], self.entry_w[keep]
        totals = np.bincount(self.entry_base, weights=self.entry_w, minlength=len(self.base_names))
        self.entry_w /= totals[self.entry_base]
        self.base_entries = {name: np.flatnonzero(self.entry_base == p) for p, name in enumerate(self.base_names)}

    @staticmethod
    def _one_hot(V: int, v: int) -> np.ndarray:
        r = np.zeros(V)
        r[int(v)] = 1.0
        return r

    def _rest_pose(self, T: int) -> np.ndarray:
        """Anny deltas (T,nb,4,4) of the canonical rest: root frame = canonical frame at the origin."""
        pose = np.tile(np.eye(4), (T, len(self.U), 1, 1))
        pose[:, 0, :3, :3] = self.U[0] @ self.R
        return pose

    # ---------------------------------------------------------------- per-β evaluation

    def evaluate(self, betas: np.ndarray) -> dict:
        """Exact rest quantities at β (cached): joints J (24,3), dJ (24,3,6), bone heads (nb,3),
        entry offsets off (E,3) and doff (E,3,6), all canonical frame, metres."""
        key = betas.tobytes()
        hit = self._lru.get(key)
        if hit is not None:
            self._lru.move_to_end(key)
            return hit
        torch = self.torch
        import torch.autograd.forward_ad as fwAD

        B = len(PHENOTYPES)
        dt = self.sub.dtype
        pose = torch.from_numpy(self._rest_pose(B)).to(dt)
        with _one_thread(torch), torch.no_grad(), fwAD.dual_level(), warnings.catch_warnings():
            # torch's forward-AD decompositions use torch.jit.script on first use and warn about it
            warnings.filterwarnings("ignore", message=".*torch.jit.script.* is deprecated", category=DeprecationWarning)
            phen = fwAD.make_dual(torch.from_numpy(np.tile(betas, (B, 1))).to(dt), torch.eye(B, dtype=dt))
            out = self.sub(pose_parameters=pose, phenotype_kwargs=phen, pose_parameterization="local-ref")
            h = fwAD.unpack_dual(out["bone_poses"][..., :3, 3])
            x = fwAD.unpack_dual(out["vertices"])
            heads, dheads = h.primal[0].cpu().numpy(), h.tangent.cpu().numpy()  # (nb,3), (B,nb,3)
            pts, dpts = x.primal[0].cpu().numpy(), x.tangent.cpu().numpy()  # (N,3), (B,N,3)
        J = heads[self.joint_bone]
        dJ = np.ascontiguousarray(dheads[:, self.joint_bone].transpose(1, 2, 0))
        off = self.S @ pts - J[self.entry_joint]
        doff = np.einsum("en,bnd->edb", self.S, dpts) - dJ[self.entry_joint]
        res = {"J": J, "dJ": dJ, "heads": heads, "off": off, "doff": doff}
        for v in res.values():
            v.setflags(write=False)
        self._lru[key] = res
        if len(self._lru) > _LRU_SIZE:
            self._lru.popitem(last=False)
        return res

    def heads_batch(self, betas: np.ndarray) -> np.ndarray:
        """Canonical rest bone heads (N,nb,3) for N shapes (N,6), no derivatives, not cached."""
        torch = self.torch
        dt = self.sub.dtype
        with _one_thread(torch), torch.no_grad():
            out = self.sub(pose_parameters=torch.from_numpy(self._rest_pose(len(betas))).to(dt),
                           phenotype_kwargs=torch.from_numpy(betas).to(dt), pose_parameterization="local-ref")
        return out["bone_poses"][..., :3, 3].cpu().numpy()


# ---------------------------------------------------------------------------------- model


class AnnyBody(BodyModel):
    """The Anny body as the SMPL-24 skeleton with 6 phenotype shape parameters (see module doc).

    ``cache_dir``: Anny's cache (default :func:`anny_cache_dir`); ``prune_cache``: delete what a
    first build writes besides the compact file. Raises :class:`InputError` if anny is missing.
    The Anny model loads on first use (or :meth:`load`) and is shared by instances in a process.
    """

    name = "anny"
    joint_names = SMPL24_JOINTS
    parents = np.array(SMPL24_PARENTS, dtype=np.int64)
    n_betas = len(PHENOTYPES)
    phenotypes = PHENOTYPES
    reference_betas = REFERENCE_BETAS
    approximate_keypoints = APPROXIMATE_KEYPOINTS

    def __init__(self, cache_dir: str | os.PathLike | None = None, prune_cache: bool = True):
        _import_anny()
        self.cache_dir = Path(cache_dir).expanduser() if cache_dir is not None else anny_cache_dir()
        self.prune_cache = bool(prune_cache)
        self._core_ref: _AnnyCore | None = None
        self._entry_index: dict[str, np.ndarray] = {}
        self._table = None

    # ---------------------------------------------------------------- loading / access

    def load(self) -> "AnnyBody":
        """Build (first time: ≈60–70 s) or load (≈0.5 s) the Anny model now; returns self."""
        if self._core_ref is None:
            self._core_ref = _core(self.cache_dir, self.prune_cache)
        return self

    @property
    def _core(self) -> _AnnyCore:
        return self.load()._core_ref

    @property
    def anny(self):
        """The underlying ``anny.Anny`` model (float64, ``local-ref`` pose parametrisation)."""
        return self._core.model

    @property
    def faces(self) -> np.ndarray:
        """Triangles (F,3) of Anny's mesh (indices into :meth:`anny_forward`'s vertices)."""
        return self._core.model.faces.cpu().numpy().astype(np.int64)

    # ---------------------------------------------------------------- protocol

    def check_betas(self, betas) -> np.ndarray:
        b = check_array(betas, "anny shape parameters betas (phenotypes " + ", ".join(PHENOTYPES) + ")",
                        (self.n_betas,))
        lo, hi = BETA_RANGE
        bad = np.flatnonzero((b < lo) | (b > hi))
        if len(bad):
            i = int(bad[0])
            raise InputError(f"anny shape parameters betas: betas[{i}] ({PHENOTYPES[i]}) = {b[i]:g} is outside "
                             f"[{lo:g}, {hi:g}]")
        return b

    def shape_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Every phenotype in ``BETA_RANGE`` = [0, 1]."""
        return np.full(self.n_betas, BETA_RANGE[0]), np.full(self.n_betas, BETA_RANGE[1])

    def shape_prior(self, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Centred on ``REFERENCE_BETAS`` (0.5: the middle of every phenotype's range), σ
        0.25·``scale`` (the range is 4 σ wide); an estimator bounds β itself
        (:class:`~trophies_graph.body.estimation.EstimationBody`)."""
        return np.array(REFERENCE_BETAS), np.full(self.n_betas, 0.25 * float(scale))

    def theta_from_regressor(self, theta_ref, betas=None) -> np.ndarray:
        """A T-pose regressor's θ (…, 69) → Anny's (A-pose rest): the arm joints conjugated by
        :func:`~trophies_graph.body.rest_pose.arm_rest_alignment` at ``betas`` (default the reference)."""
        b = np.array(REFERENCE_BETAS) if betas is None else self.check_betas(betas)
        return to_model_theta(theta_ref, arm_rest_alignment(self, b))

    def rest_joints(self, betas) -> tuple[np.ndarray, np.ndarray]:
        """Rest joints J(β) (24×3, canonical frame, root at origin, metres) and ∂J/∂β (24×3×6)."""
        r = self._core.evaluate(self.check_betas(betas))
        return r["J"].copy(), r["dJ"].copy()

    def attachments(self) -> dict[str, list[tuple[str, float, np.ndarray, np.ndarray]]]:
        """Keypoint name → [(joint, weight, offset0 (3,), offset_dirs (3×6))]: the exact skinned
        attachments, offsets linearised at ``REFERENCE_BETAS`` (exact values: keypoint_offsets)."""
        if self._table is None:
            core = self._core
            r = core.evaluate(np.array(REFERENCE_BETAS))
            b0 = np.asarray(REFERENCE_BETAS)
            table = {}
            for name, combo in core.keypoints.items():
                rows = []
                for base, c in combo:
                    for e in core.base_entries[base]:
                        rows.append((SMPL24_JOINTS[core.entry_joint[e]], float(c * core.entry_w[e]),
                                     r["off"][e] - r["doff"][e] @ b0, r["doff"][e].copy()))
                table[name] = rows
            self._table = table
        return self._table

    def _entries_of(self, kmap: KeypointMap) -> np.ndarray:
        idx = self._entry_index.get(kmap.layout)
        if idx is None:
            core = self._core
            idx = np.array([e for n in kmap.names for base, _ in core.keypoints[n] for e in core.base_entries[base]],
                           dtype=np.int64)
            self._entry_index[kmap.layout] = idx
        if len(idx) != len(kmap.kp) or not np.array_equal(self._core.entry_joint[idx], kmap.joint):
            raise InputError(f"keypoint map {kmap.layout!r} was not built by this anny model "
                             f"({len(kmap.kp)} attachments, expected {len(idx)})")
        return idx

    def keypoint_offsets(self, kmap: KeypointMap, betas) -> tuple[np.ndarray, np.ndarray]:
        """Exact offsets o_a(β) (N×3, joint frames, metres) and ∂o_a/∂β (N×3×6) of ``kmap``."""
        b = self.check_betas(betas)
        if kmap.layout == JOINTS_LAYOUT:
            n = len(kmap.kp)
            return np.zeros((n, 3)), np.zeros((n, 3, self.n_betas))
        idx = self._entries_of(kmap)
        r = self._core.evaluate(b)
        return r["off"][idx], r["doff"][idx]

    # ---------------------------------------------------------------- pose mapping

    def _betas_per_frame(self, betas, T: int) -> np.ndarray:
        b = np.asarray(betas, dtype=np.float64)
        if b.ndim == 2:
            b = check_array(b, "anny shape parameters betas (per frame)", (T, self.n_betas))
            for t in range(T):
                self.check_betas(b[t])
            return b
        return np.tile(self.check_betas(b), (T, 1))

    def to_anny_pose(self, w_T_root, theta, betas) -> tuple[np.ndarray, np.ndarray]:
        """Anny inputs for our pose: ``local-ref`` deltas (T,104,4,4) and phenotypes (T,6).

        w_T_root (T,4,4) canonical root → world (z up, metres); theta (T,69) axis-angle (rad) of
        joints 1..23 in their parent frames; betas (6,) or (T,6). Feed them to
        ``anny.Anny.forward(pose_parameters=…, phenotype_kwargs=…, pose_parameterization="local-ref")``.
        """
        core = self._core
        roots = check_poses(w_T_root, "root pose w_T_root", (None,))
        T = len(roots)
        th = check_array(theta, "joint rotations theta", (T, 3 * (self.n_joints - 1)))
        b = self._betas_per_frame(betas, T)
        if b.ndim == 2 and len(np.unique(b, axis=0)) > 1:
            heads = core.heads_batch(b)
        else:
            heads = np.broadcast_to(core.evaluate(b[0])["heads"] if T else np.zeros((len(core.U), 3)),
                                    (T, len(core.U), 3))
        R, U = core.R, core.U
        pose = np.tile(np.eye(4), (T, len(U), 1, 1))
        pose[:, 0, :3, :3] = U[0] @ roots[:, :3, :3] @ R
        pose[:, 0, :3, 3] = roots[:, :3, 3] @ U[0].T
        D = R.T @ exp_so3(th.reshape(T, -1, 3)) @ R  # (T,23,3,3) in Anny axes
        pose[:, core.joint_bone[1:], :3, :3] = D
        for j, bones in core.co_driven.items():
            Dj = D[:, j - 1]
            for c in bones:
                lever = (heads[:, c] - heads[:, core.joint_bone[j]]) @ R  # Anny axes (rows: Rᵀ·v)
                pose[:, c, :3, :3] = Dj
                pose[:, c, :3, 3] = np.einsum("tij,tj->ti", Dj - np.eye(3), lever)
        return pose, b

    def from_anny_pose(self, bone_poses) -> tuple[np.ndarray, np.ndarray]:
        """Our (w_T_root (T,4,4), θ (T,69)) from Anny's posed ``bone_poses`` (T,104,4,4) (world).

        Exact for poses made by :meth:`to_anny_pose`; rotations of unmapped bones are folded into
        the mapped joints (joint centres then differ slightly).
        """
        core = self._core
        W = check_array(bone_poses, "anny bone poses", (None, len(core.U), 4, 4))
        b = core.joint_bone
        G = W[:, b, :3, :3] @ np.swapaxes(core.U[b], -1, -2) @ core.R.T  # (T,24,3,3)
        T = len(W)
        root = np.tile(np.eye(4), (T, 1, 1))
        root[:, :3, :3] = G[:, 0]
        root[:, :3, 3] = W[:, b[0], :3, 3]
        p = self.parents[1:]
        rel = np.swapaxes(G[:, p], -1, -2) @ G[:, 1:]
        return root, log_so3(rel).reshape(T, -1)

    def anny_forward(self, w_T_root, theta, betas) -> dict[str, np.ndarray]:
        """Anny's own forward pass (its skinning) for our pose, world frame, metres.

        Returns ``vertices`` (T,V,3), ``joints`` (T,24,3) (heads of the mapped bones),
        ``bone_poses`` (T,104,4,4), ``coco23`` (T,23,3) = ``KeypointsRegressor.coco`` in the order of
        layout ``coco23``.
        """
        core = self._core
        torch = core.torch
        pose, b = self.to_anny_pose(w_T_root, theta, betas)
        dt = core.model.dtype
        with torch.no_grad():
            out = core.model(pose_parameters=torch.from_numpy(pose).to(dt),
                             phenotype_kwargs=torch.from_numpy(b).to(dt), pose_parameterization="local-ref")
            kp = core.coco_regressor(out).cpu().numpy().astype(np.float64)
        order = [core.coco_labels.index(n) for n in layout_names("coco23")]
        bp = out["bone_poses"].cpu().numpy().astype(np.float64)
        return {
            "vertices": out["vertices"].cpu().numpy().astype(np.float64),
            "joints": bp[:, core.joint_bone][..., :3, 3].copy(),
            "bone_poses": bp,
            "coco23": kp[:, order],
        }


__all__ = [
    "APPROXIMATE_KEYPOINTS", "AnnyBody", "BETA_RANGE", "BONE_OF_JOINT", "CO_DRIVEN", "PHENOTYPES",
    "REFERENCE_BETAS", "R_CANON_FROM_ANNY", "anny_cache_dir",
]

"""Export an :class:`~trophies_graph.estimate.Estimate` as SMPL-style parameters (``.npz``).

Per person h and frame t (T frames, J joints, B shape parameters):

- ``global_orient`` (T, 3): axis-angle of the root rotation, ``Log(w_R_root)``;
- ``body_pose`` (T, 69): the 23 local joint rotations θ (axis-angle, parent frame; SMPL-24 order);
- ``transl`` (T, 3): metres, world;
- ``betas`` (B,): shape (our model's basis: SMPL's coefficients only for an SMPL model);
- ``joints`` (T, J, 3): posed world joints (m), ``present`` (T,) bool.

Root pose ↔ SMPL parameters: SMPL rotates the body about its rest root joint J_0(β), so
``w_T_root = [Exp(global_orient) | transl + J_0(β)]``. Our models (built-in, SMPL loader, Anny)
put the rest root at the origin of the canonical frame (+y up, +z forward, +x left: SMPL's), so
J_0 = 0 and ``transl`` is the root position. To hand parameters to an original SMPL model whose
J_0(β) ≠ 0, pass ``root_joints`` {person_id: J_0 (3,)} to :func:`export_smpl_params`.
The world is ours: z up, metres. Frames where a person is not ``present`` hold NaN.

File layout: arrays ``person<h>/<field>``, ``times`` (T,) s, ``w_T_c`` (T, C, 4, 4) and a JSON
``meta`` (format, version, person ids, model names, camera names), written atomically with
:func:`trophies_graph.storage.save_npz`.

**One file per person** (:func:`write_smpl_person`, the ``smpl`` export): the arrays smplx's
forward pass takes, as top-level keys of a plain ``.npz`` (``np.load`` without pickles)::

    global_orient (T, 3)   body_pose (T, 69 | 63)   betas (B,)   transl (T, 3)
    joints (T, J, 3)       present (T,) bool        times (T,) s  root_joint (3,)
    fps, mocap_framerate   () Hz                    world_up "z"  model, convention  (strings)

``smplx.SMPL(...)(global_orient=..., body_pose=..., betas=..., transl=...)`` on the model the
person was estimated with gives ``joints[:, :24]`` in our world (z up, metres): for an SMPL
model ``root_joint`` is its J_0(β) and ``transl = root − J_0(β)``; for the built-in model and
Anny J_0 = 0 and ``betas`` are that model's (not SMPL's) shape parameters. SMPL-H / SMPL-X bodies
get ``body_pose`` (T, 63): their hand joints are posed by ``left_hand_pose`` /
``right_hand_pose``, which this export leaves at zero. Absent frames are NaN.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from trophies_graph.errors import InputError, check_array
from trophies_graph.estimate import Estimate
from trophies_graph.geometry import exp_so3, log_so3
from trophies_graph.storage import load_npz, save_npz

__all__ = ["SMPLParams", "SMPLExport", "w_T_root_to_smpl", "smpl_to_w_T_root", "export_smpl_params",
           "load_smpl_params", "write_smpl_person"]

FORMAT = "trophies_graph.smpl_params"
FORMAT_VERSION = 1
_FIELDS = ("global_orient", "body_pose", "transl", "betas", "joints", "present")


def w_T_root_to_smpl(w_T_root, root_joint=None) -> tuple[np.ndarray, np.ndarray]:
    """(T, 4, 4) root poses → (global_orient (T, 3), transl (T, 3)); ``root_joint`` J_0(β) (3,)
    defaults to 0 (our models). NaN poses (absent frames) give NaN parameters."""
    A = np.asarray(w_T_root, dtype=np.float64)
    if A.ndim != 3 or A.shape[1:] != (4, 4):
        raise InputError(f"w_T_root: expected shape T×4×4, got {A.shape}")
    J0 = np.zeros(3) if root_joint is None else check_array(root_joint, "root_joint J_0", (3,))
    ok = np.isfinite(A).all(axis=(1, 2))
    go = np.full((len(A), 3), np.nan)
    if ok.any():
        go[ok] = log_so3(np.ascontiguousarray(A[ok, :3, :3]))
    return go, A[:, :3, 3] - J0


def smpl_to_w_T_root(global_orient, transl, root_joint=None) -> np.ndarray:
    """Inverse of :func:`w_T_root_to_smpl`: ``w_T_root = [Exp(go) | transl + J_0]`` (T, 4, 4)."""
    go = check_array(global_orient, "global_orient", (None, 3), finite=False)
    tr = check_array(transl, "transl", (len(go), 3), finite=False)
    J0 = np.zeros(3) if root_joint is None else check_array(root_joint, "root_joint J_0", (3,))
    out = np.full((len(go), 4, 4), np.nan)
    ok = np.isfinite(go).all(axis=1) & np.isfinite(tr).all(axis=1)
    out[:, 3] = [0.0, 0.0, 0.0, 1.0]
    if ok.any():
        out[ok, :3, :3] = exp_so3(np.ascontiguousarray(go[ok]))
        out[ok, :3, 3] = tr[ok] + J0
    return out


@dataclass
class SMPLParams:
    """SMPL-style parameters of one person (shapes and conventions in the module docstring)."""

    person_id: str
    model: str
    global_orient: np.ndarray
    body_pose: np.ndarray
    transl: np.ndarray
    betas: np.ndarray
    joints: np.ndarray
    present: np.ndarray
    root_joint: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def w_T_root(self) -> np.ndarray:
        """(T, 4, 4) root poses (NaN where absent)."""
        return smpl_to_w_T_root(self.global_orient, self.transl, self.root_joint)


@dataclass
class SMPLExport:
    """A loaded export: people, ``times`` (T,) s, ``camera_names``, ``w_T_c`` (T, C, 4, 4)."""

    people: list[SMPLParams]
    times: np.ndarray
    camera_names: tuple[str, ...]
    w_T_c: np.ndarray
    info: dict = field(default_factory=dict)

    def person(self, person_id: str) -> SMPLParams:
        for p in self.people:
            if p.person_id == person_id:
                return p
        raise InputError(f"no person {person_id!r}; people: {[p.person_id for p in self.people]}")


def export_smpl_params(path, estimate, *, root_joints: dict | None = None) -> Path:
    """Write ``estimate``'s people as SMPL-style parameters to ``path`` (.npz, atomic).

    ``root_joints``: optional {person_id: J_0(β) (3,)} for an SMPL model whose rest root is not
    at the origin (default 0: our models). Absent frames (``present`` False) are written as NaN.
    """
    if not isinstance(estimate, Estimate):
        raise InputError(f"{path}: expected an Estimate, got {type(estimate).__name__}")
    root_joints = root_joints or {}
    unknown = set(root_joints) - {p.person_id for p in estimate.people}
    if unknown:
        raise InputError(f"{path}: root_joints for unknown people {sorted(unknown)}")
    arrays = {"times": estimate.times, "w_T_c": estimate.w_T_c}
    people = []
    for h, p in enumerate(estimate.people):
        J0 = np.zeros(3) if p.person_id not in root_joints else check_array(
            root_joints[p.person_id], f"root_joints[{p.person_id!r}]", (3,))
        if p.theta.shape[1] != 69:
            raise InputError(f"{path}: person {p.person_id}: theta has {p.theta.shape[1]} entries, SMPL body_pose "
                             "needs 69 (23 joints × 3)")
        go, tr = w_T_root_to_smpl(p.w_T_root, J0)
        body_pose = p.theta.copy()
        joints = p.joints.copy()
        absent = ~p.present
        go[absent] = tr[absent] = body_pose[absent] = joints[absent] = np.nan
        vals = {"global_orient": go, "body_pose": body_pose, "transl": tr, "betas": p.betas,
                "joints": joints, "present": p.present, "root_joint": J0}
        for k, v in vals.items():
            arrays[f"person{h}/{k}"] = np.asarray(v)
        people.append({"person_id": p.person_id, "model": p.model})
    meta = {"format": FORMAT, "version": FORMAT_VERSION, "people": people,
            "camera_names": list(estimate.camera_names),
            "convention": "w_T_root = [Exp(global_orient) | transl + root_joint]; world z up, metres"}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    return save_npz(path, arrays)


def load_smpl_params(path) -> SMPLExport:
    """Read a file written by :func:`export_smpl_params` (errors name the file and the array)."""
    path = Path(path)
    data = load_npz(path, "SMPL parameter export")
    try:
        meta = json.loads(bytes(data["meta"]).decode())
    except (KeyError, ValueError) as exc:
        raise InputError(f"{path}: no readable 'meta' entry ({exc}); not an SMPL parameter export") from None
    if meta.get("format") != FORMAT:
        raise InputError(f"{path}: not an SMPL parameter export (format {meta.get('format')!r})")
    if meta.get("version", 0) > FORMAT_VERSION:
        raise InputError(f"{path}: format version {meta['version']} is newer than this library's {FORMAT_VERSION}")

    def get(key):
        if key not in data:
            raise InputError(f"{path}: missing array {key!r}")
        return data[key]

    times = get("times")
    T = len(times)
    people = []
    for h, pm in enumerate(meta["people"]):
        v = {k: get(f"person{h}/{k}") for k in _FIELDS + ("root_joint",)}
        for k, shape in (("global_orient", (T, 3)), ("body_pose", (T, 69)), ("transl", (T, 3))):
            if v[k].shape != shape:
                raise InputError(f"{path}: person{h}/{k} has shape {v[k].shape}, expected {shape}")
        people.append(SMPLParams(pm["person_id"], pm["model"], v["global_orient"], v["body_pose"], v["transl"],
                                 v["betas"], v["joints"], v["present"].astype(bool), v["root_joint"]))
    return SMPLExport(people, times, tuple(meta["camera_names"]), get("w_T_c"), {"convention": meta.get("convention")})


def write_smpl_person(path, motion, times, rate: float) -> Path:
    """One person (:class:`~trophies_graph.io.motion.PersonMotion`) as a per-person SMPL
    parameter ``.npz`` (layout in the module docstring), atomically."""
    model = motion.model
    J0 = np.asarray(model.root_offset(motion.betas), dtype=np.float64) if hasattr(model, "root_offset") \
        else np.zeros(3)
    go, tr = w_T_root_to_smpl(motion.w_T_root, J0)
    body_pose = np.array(motion.theta, dtype=np.float64)
    if getattr(model, "kind", "smpl") in ("smplh", "smplx"):
        body_pose = body_pose[:, :63]
    joints = np.array(motion.joints, dtype=np.float64)
    absent = ~np.asarray(motion.present, bool)
    go[absent] = tr[absent] = body_pose[absent] = joints[absent] = np.nan
    arrays = {
        "global_orient": go, "body_pose": body_pose, "betas": np.asarray(motion.betas, np.float64),
        "transl": tr, "joints": joints, "present": ~absent, "times": np.asarray(times, np.float64),
        "root_joint": J0, "fps": np.float64(rate), "mocap_framerate": np.float64(rate),
        "world_up": np.array("z"), "model": np.array(model.name), "person_id": np.array(motion.person_id),
        "convention": np.array("world z up, metres; w_T_root = [Exp(global_orient) | transl + root_joint]; "
                               "body_pose = local joint axis-angles (parent frame, SMPL-24 order without the root)"),
    }
    return save_npz(path, arrays)

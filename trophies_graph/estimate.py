"""The plain-numpy state of a reconstruction: cameras, people, floor, gravity, covariances.

Both a solver's output and a synthetic scene's ground truth are an :class:`Estimate`, so metrics,
exports and plots take the same object. Nothing here touches gtsam.

Frames and shapes (T frames, C cameras, J joints, B shape parameters):

- ``w_T_c`` (T, C, 4, 4): camera → world for every frame (a static camera repeats its pose);
  ``camera_static`` (C,) says which cameras are static.
- each :class:`PersonTrack`: ``w_T_root`` (T, 4, 4) canonical root frame → world (see
  ``trophies_graph.body.model``), ``theta`` (T, 69) local joint rotations, ``betas`` (B,),
  ``joints`` (T, J, 3) posed world joints (derived, kept so metrics need no body model),
  ``present`` (T,) bool: frames where the person is estimated / exists; other frames are ignored;
  optional ``keypoints`` (T, K, 3) the estimate's own keypoints of the session layout (world,
  m) when they are not the body model's (estimated keypoint offsets, displacements) and
  ``keypoint_offsets`` (K, 3) the constant offsets (m, each keypoint's offset-joint frame:
  :mod:`trophies_graph.body.estimation`).
- ``floor`` (4,): plane ``n·x + d = 0`` with unit normal n pointing up, or None.
- ``gravity`` (3,): unit gravity direction in the world (default −z).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from trophies_graph.errors import InputError, check_array
from trophies_graph.storage import load_npz_meta, save_npz_meta

FORMAT = "trophies_graph.estimate"
FORMAT_VERSION = 1


@dataclass
class PersonTrack:
    person_id: str
    model: str
    w_T_root: np.ndarray
    theta: np.ndarray
    betas: np.ndarray
    joints: np.ndarray
    present: np.ndarray
    contact: np.ndarray | None = None  # (T, J) bool: joint in contact with the floor (ground truth)
    keypoints: np.ndarray | None = None          # (T, K, 3) the estimate's keypoints of the layout
    keypoint_offsets: np.ndarray | None = None   # (K, 3) constant keypoint offsets

    def __post_init__(self):
        T = len(self.w_T_root)
        self.w_T_root = check_array(self.w_T_root, f"person {self.person_id} w_T_root", (T, 4, 4))
        self.theta = check_array(self.theta, f"person {self.person_id} theta", (T, None))
        self.betas = check_array(self.betas, f"person {self.person_id} betas", (None,))
        self.joints = check_array(self.joints, f"person {self.person_id} joints", (T, None, 3))
        self.present = check_array(self.present, f"person {self.person_id} present", (T,), dtype=bool)
        if self.contact is not None:
            self.contact = check_array(
                self.contact, f"person {self.person_id} contact", (T, self.joints.shape[1]), dtype=bool
            )
        if self.keypoints is not None:
            self.keypoints = check_array(self.keypoints, f"person {self.person_id} keypoints", (T, None, 3))
        if self.keypoint_offsets is not None:
            K = None if self.keypoints is None else self.keypoints.shape[1]
            self.keypoint_offsets = check_array(self.keypoint_offsets, f"person {self.person_id} keypoint_offsets",
                                                (K, 3))


@dataclass
class Estimate:
    camera_names: tuple[str, ...]
    w_T_c: np.ndarray
    camera_static: np.ndarray
    people: list[PersonTrack]
    times: np.ndarray
    floor: np.ndarray | None = None
    gravity: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))
    covariances: dict[str, np.ndarray] = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        T = len(self.times)
        C = len(self.camera_names)
        self.times = check_array(self.times, "estimate times", (T,))
        self.w_T_c = check_array(self.w_T_c, "estimate w_T_c", (T, C, 4, 4))
        self.camera_static = check_array(self.camera_static, "estimate camera_static", (C,), dtype=bool)
        if self.floor is not None:
            self.floor = check_array(self.floor, "estimate floor", (4,))
        self.gravity = check_array(self.gravity, "estimate gravity", (3,))
        for p in self.people:
            if len(p.w_T_root) != T:
                raise InputError(f"person {p.person_id}: {len(p.w_T_root)} frames, estimate has {T}")

    @property
    def n_frames(self) -> int:
        return len(self.times)

    def person(self, person_id: str) -> PersonTrack:
        for p in self.people:
            if p.person_id == person_id:
                return p
        raise InputError(f"no person {person_id!r}; people: {[p.person_id for p in self.people]}")

    # ------------------------------------------------------------------ persistence
    def save(self, path) -> Path:
        """Write to ``path`` (.npz), atomically and deterministically (``storage.save_npz_meta``)."""
        arrays = {
            "w_T_c": self.w_T_c, "camera_static": self.camera_static, "times": self.times,
            "gravity": self.gravity,
        }
        if self.floor is not None:
            arrays["floor"] = self.floor
        people_meta = []
        for i, p in enumerate(self.people):
            people_meta.append({"person_id": p.person_id, "model": p.model})
            for name in ("w_T_root", "theta", "betas", "joints", "present", "contact", "keypoints",
                         "keypoint_offsets"):
                value = getattr(p, name)
                if value is not None:
                    arrays[f"person{i}/{name}"] = value
        for name, cov in self.covariances.items():
            arrays[f"cov/{name}"] = cov
        meta = {"camera_names": list(self.camera_names), "people": people_meta,
                "info": _info_to_json(self.info, arrays)}
        return save_npz_meta(path, arrays, meta, FORMAT, FORMAT_VERSION)

    @classmethod
    def load(cls, path) -> "Estimate":
        path = Path(path)
        data, meta = load_npz_meta(path, FORMAT, FORMAT_VERSION, "trophies_graph estimate")

        def get(key):
            if key not in data:
                raise InputError(f"{path}: missing array {key!r}")
            return data[key]

        people = []
        for i, pm in enumerate(_field(meta, "people", list, path)):
            pid = _field(pm, "person_id", str, path, f"people[{i}]") if isinstance(pm, dict) else None
            if pid is None:
                raise InputError(f"{path}: manifest people[{i}]: expected an object with person_id and model")
            people.append(PersonTrack(
                pid, _field(pm, "model", str, path, f"people[{i}]"), get(f"person{i}/w_T_root"),
                get(f"person{i}/theta"), get(f"person{i}/betas"), get(f"person{i}/joints"),
                get(f"person{i}/present"), data.get(f"person{i}/contact"), data.get(f"person{i}/keypoints"),
                data.get(f"person{i}/keypoint_offsets"),
            ))
        names = _field(meta, "camera_names", list, path)
        if not all(isinstance(n, str) for n in names):
            raise InputError(f"{path}: manifest camera_names: expected a list of names, got {names!r:.80}")
        covs = {k[4:]: v for k, v in data.items() if k.startswith("cov/")}
        info = meta.get("info", {})
        if not isinstance(info, dict):
            raise InputError(f"{path}: manifest info: expected an object, got {type(info).__name__}")
        return cls(tuple(names), get("w_T_c"), get("camera_static"), people, get("times"),
                   data.get("floor"), get("gravity"), covs, _info_from_json(info, data, path))


def _field(d: dict, key: str, kind, path, where: str = ""):
    """``d[key]`` of the manifest, checked to be a ``kind``; else InputError naming file and field."""
    if key not in d:
        raise InputError(f"{path}: manifest {where + '.' if where else ''}{key}: missing")
    v = d[key]
    if not isinstance(v, kind) or isinstance(v, bool) and kind is not bool:
        raise InputError(f"{path}: manifest {where + '.' if where else ''}{key}: expected {kind.__name__}, "
                         f"got {type(v).__name__}")
    return v


def _info_to_json(info, arrays: dict, prefix: str = "info"):
    """``info`` with every array (at any depth of dicts / lists) moved into ``arrays`` under
    ``info/<path>`` and replaced by ``{"__array__": "<path>"}``; numpy scalars become floats/ints."""
    if isinstance(info, dict):
        return {str(k): _info_to_json(v, arrays, f"{prefix}/{k}") for k, v in info.items()}
    if isinstance(info, (list, tuple)):
        return [_info_to_json(v, arrays, f"{prefix}/{n}") for n, v in enumerate(info)]
    if isinstance(info, np.ndarray):
        arrays[prefix] = info
        return {"__array__": prefix}
    if isinstance(info, np.generic):
        return info.item()
    return info


def _info_from_json(info, data, path):
    if isinstance(info, dict):
        if set(info) == {"__array__"}:
            if not isinstance(info["__array__"], str) or info["__array__"] not in data:
                raise InputError(f"{path}: missing array {info['__array__']!r}")
            return data[info["__array__"]]
        return {k: _info_from_json(v, data, path) for k, v in info.items()}
    if isinstance(info, list):
        return [_info_from_json(v, data, path) for v in info]
    return info


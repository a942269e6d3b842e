"""The body-model protocol every model (builtin, SMPL, Anny) implements.

Canonical rest frame (all models share it, so joint-angle priors carry over): SMPL's convention,
**+y up, +z forward (the way the body faces), +x to the body's left**, metres, the root joint at
the origin. In the rest pose every joint frame has the canonical orientation, so a local joint
rotation θ_j (axis-angle, parent frame) is the same motion on every model.

World placement: ``w_T_root`` (Pose3 / 4×4) maps the canonical frame of the root joint into the
z-up world; an upright person facing heading ψ has ``w_R_root = upright_rotation(ψ)``.

A keypoint is a weighted sum of points rigidly attached to joints:
``p_k = Σ_a w_a · G_{j_a} · o_a(β)`` with ``G_j`` the posed world←joint transform and ``o_a`` the
offset in joint ``j_a``'s frame (metres). One entry with weight 1 is a rigid attachment; several
entries with skinning weights are a linear-blend-skinned vertex (without pose correctives).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from trophies_graph.body.layouts import JOINTS_LAYOUT, LAYOUTS, layout_names
from trophies_graph.errors import InputError, check_array

#: SMPL-24 joint names and parents: the skeleton every model exposes.
SMPL24_JOINTS: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand",
)
SMPL24_PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
)
#: Entries of θ (axis-angle of every non-root SMPL-24 joint in its parent frame): 3 · 23.
N_THETA: int = 3 * (len(SMPL24_JOINTS) - 1)


def check_parents(parents, joint_names) -> np.ndarray:
    """Validate a parent table: root first with parent −1, every other parent earlier (a tree)."""
    p = np.asarray(parents)
    if p.ndim != 1 or p.dtype.kind not in "iu":
        raise InputError(f"parent table: expected a 1-D integer array, got {p.dtype} of shape {p.shape}")
    if len(p) != len(joint_names):
        raise InputError(f"parent table: {len(p)} parents for {len(joint_names)} joint names")
    if len(p) == 0 or p[0] != -1:
        raise InputError("parent table: joint 0 must be the root with parent -1")
    for j in range(1, len(p)):
        if not 0 <= p[j] < j:
            raise InputError(
                f"parent table is not a tree in topological order: joint {j} ({joint_names[j]}) "
                f"has parent {int(p[j])}; every parent must be an earlier joint"
            )
    return p.astype(np.int64)


def upright_rotation(heading: float) -> np.ndarray:
    """w_R_root (3×3) of an upright body facing ``heading`` (rad, from world +x towards +y)."""
    c, s = np.cos(heading), np.sin(heading)
    # columns: images of canonical left (+x), up (+y), forward (+z)
    return np.array([[-s, 0.0, c], [c, 0.0, s], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class KeypointMap:
    """Attachments of one layout's K keypoints on a model with B shape parameters.

    ``kp[a]`` is the keypoint of attachment a (sorted ascending, every keypoint at least once),
    ``joint[a]`` its joint, ``weight[a]`` its weight (weights of one keypoint sum to 1),
    ``offset0[a]`` (3,) its offset in the joint frame at β = 0 and ``offset_dirs[a]`` (3×B) the
    offset's derivative in β, for models whose offsets are linear in β.
    """

    layout: str
    names: tuple[str, ...]
    kp: np.ndarray
    joint: np.ndarray
    weight: np.ndarray
    offset0: np.ndarray
    offset_dirs: np.ndarray

    @property
    def n_keypoints(self) -> int:
        return len(self.names)


class BodyModel(ABC):
    """A skeleton with shape: joint names, parents, rest joints J(β) with ∂J/∂β, keypoints."""

    name: str
    joint_names: tuple[str, ...]
    parents: np.ndarray
    n_betas: int

    @abstractmethod
    def rest_joints(self, betas) -> tuple[np.ndarray, np.ndarray]:
        """Rest joints J(β) (J×3, canonical frame, root at origin) and ∂J/∂β (J×3×B)."""

    @abstractmethod
    def attachments(self) -> dict[str, list[tuple[str, float, np.ndarray, np.ndarray]]]:
        """Canonical keypoint name → [(joint name, weight, offset0 (3,), offset_dirs (3×B)), ...]."""

    def keypoint_offsets(self, kmap: KeypointMap, betas) -> tuple[np.ndarray, np.ndarray]:
        """Offsets o_a(β) (N×3) and ∂o_a/∂β (N×3×B); linear by default, override if not."""
        b = self.check_betas(betas)
        return kmap.offset0 + kmap.offset_dirs @ b, kmap.offset_dirs

    def shape_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Valid range (lo (B,), hi (B,)) of every β entry; ±inf where unbounded (the default)."""
        return np.full(self.n_betas, -np.inf), np.full(self.n_betas, np.inf)

    def shape_prior(self, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """The estimator's prior on β: mean (B,) and σ (B,), the model's own σ times ``scale``.
        Default N(0, scale²) per entry (a unit β is about one population standard deviation)."""
        return np.zeros(self.n_betas), np.full(self.n_betas, float(scale))

    def theta_from_regressor(self, theta_ref, betas=None) -> np.ndarray:
        """θ (…, 69) of this model for a body regressor's θ (…, 69) in the T-pose convention of
        SMPL-family regressors (NaN entries stay NaN). The identity for models resting in that
        T-pose (the default); a model resting otherwise (Anny's A-pose) conjugates the arm joints
        (:mod:`trophies_graph.body.rest_pose`) at shape ``betas`` (default: its prior mean)."""
        return np.array(theta_ref, dtype=np.float64)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def check_betas(self, betas) -> np.ndarray:
        return check_array(betas, f"{self.name} shape parameters betas", (self.n_betas,))

    def keypoints(self, layout: str) -> KeypointMap:
        """The :class:`KeypointMap` of ``layout`` on this model (cached).

        Raises :class:`InputError` for an unknown layout, or one with keypoints this model cannot
        place (the message lists the missing and the available keypoints).
        """
        cache = self.__dict__.setdefault("_kmap_cache", {})
        if layout not in cache:
            cache[layout] = self._build_keypoint_map(layout)
        return cache[layout]

    @cached_property
    def _joint_index(self) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.joint_names)}

    def _build_keypoint_map(self, layout: str) -> KeypointMap:
        B = self.n_betas
        if layout == JOINTS_LAYOUT:
            J = self.n_joints
            return KeypointMap(
                layout, tuple(self.joint_names), np.arange(J), np.arange(J), np.ones(J),
                np.zeros((J, 3)), np.zeros((J, 3, B)),
            )
        if layout not in LAYOUTS:
            raise InputError(
                f"unknown keypoint layout {layout!r}; available: {', '.join((*LAYOUTS, JOINTS_LAYOUT))}"
            )
        names = layout_names(layout)
        table = self.attachments()
        missing = [n for n in names if n not in table]
        if missing:
            raise InputError(
                f"body model {self.name!r} cannot place keypoints {missing} of layout {layout!r}; "
                f"it provides: {', '.join(sorted(table))}"
            )
        kp, joint, weight, off0, dirs = [], [], [], [], []
        for k, n in enumerate(names):
            for joint_name, w, o0, od in table[n]:
                kp.append(k)
                joint.append(self._joint_index[joint_name])
                weight.append(w)
                off0.append(np.asarray(o0, dtype=np.float64).reshape(3))
                dirs.append(np.asarray(od, dtype=np.float64).reshape(3, B))
        return KeypointMap(
            layout, names, np.array(kp), np.array(joint), np.array(weight),
            np.array(off0), np.array(dirs).reshape(len(dirs), 3, B),
        )


class LinearBodyModel(BodyModel):
    """A model whose rest joints are linear in β: J(β) = joints0 + joint_dirs·β.

    Subclasses set ``name, joint_names, parents, n_betas, joints0 (J×3), joint_dirs (J×3×B)``
    (root joint at the origin) and implement :meth:`attachments`.
    """

    joints0: np.ndarray
    joint_dirs: np.ndarray

    def rest_joints(self, betas) -> tuple[np.ndarray, np.ndarray]:
        b = self.check_betas(betas)
        return self.joints0 + self.joint_dirs @ b, self.joint_dirs

"""The built-in body model: SMPL-24 skeleton, linear bone-length shape basis, no data file.

Canonical rest frame (``model.py``): +y up, +z forward, +x to the body's left, metres, pelvis
(root) at the origin, T-pose (arms along ±x, palms down, thumbs forward). At β = 0 the body is an
adult of about 1.70 m standing on the plane y = −0.95 (the soles): pelvis 0.95 m, hip joints
0.86 m, knees 0.47 m and ankle joints 0.08 m above the floor, eyes at 1.59 m, head top 1.70 m;
thigh 0.39 m, shin 0.39 m, upper arm 0.27 m, forearm 0.245 m, shoulder joints 0.35 m apart,
hip joints 0.17 m apart, foot (heel to big toe) 0.25 m. Proportions follow standard
anthropometric tables for stature-normalised segment lengths.

Shape basis: J(β) = joints0 + joint_dirs·β and offsets o(β) = o0 + offset_dirs·β, both linear;
a unit β_i is about one standard deviation of an adult population. ``BuiltinBody(n_betas=n)``
keeps the first n components:

====  =====================  ==================================================================
β     name                   effect of +1
====  =====================  ==================================================================
0     stature                uniform scale +4 % of the whole skeleton and every offset (≈ +7 cm)
1     leg length             thigh and shin +1.2 cm each (pelvis rises 2.4 cm above the soles)
2     thigh vs shin          thigh +1 cm, shin −1 cm (leg length unchanged)
3     torso length           pelvis→spine1 +0.6, spine1→spine2 +0.7, spine2→spine3 +0.7 cm
4     arm length             upper arm +1.2 cm, forearm +1.0 cm
5     upper vs forearm       upper arm +0.8 cm, forearm −0.8 cm
6     shoulder width         each shoulder joint 1 cm further out (collar bone +1 cm)
7     hip width              each hip joint (and the leg below it) 1 cm further out
8     neck and head          neck +0.8 cm, neck→head +0.4 cm, head keypoints 5 % further out
9     foot length            ankle→ball +0.6 cm, toes 0.4 cm further forward, heel 0.2 cm back
====  =====================  ==================================================================

Keypoints are rigid attachments to joints (offsets in the joint's frame, which is canonically
oriented at rest); ``neck`` and ``mid_hip`` are midpoints (weight ½ each) of the shoulder and hip
keypoints. Heels and toes lie on the sole plane at rest for every β, so with θ = 0 they are the
lowest points, about 8 cm below the ankle joints.
"""

from __future__ import annotations

import numpy as np

from trophies_graph.body.layouts import CANONICAL_KEYPOINTS
from trophies_graph.body.model import SMPL24_JOINTS, SMPL24_PARENTS, LinearBodyModel, check_parents
from trophies_graph.errors import InputError

N_BETAS_MAX = 10

#: Names of the shape components, in order.
BETA_NAMES: tuple[str, ...] = (
    "stature", "leg_length", "thigh_vs_shin", "torso_length", "arm_length",
    "upper_vs_forearm", "shoulder_width", "hip_width", "neck_and_head", "foot_length",
)

#: Rest joints at β = 0 (left side; the right side mirrors x), canonical frame, metres.
_REST_LEFT = {
    "pelvis": (0.0, 0.0, 0.0),
    "left_hip": (0.085, -0.09, 0.0),
    "spine1": (0.0, 0.105, -0.015),
    "left_knee": (0.095, -0.48, 0.005),
    "spine2": (0.0, 0.235, -0.005),
    "left_ankle": (0.09, -0.87, -0.035),
    "spine3": (0.0, 0.29, 0.01),
    "left_foot": (0.105, -0.93, 0.085),
    "neck": (0.0, 0.50, -0.01),
    "left_collar": (0.075, 0.405, -0.005),
    "head": (0.0, 0.585, 0.03),
    "left_shoulder": (0.175, 0.43, -0.02),
    "left_elbow": (0.445, 0.42, -0.03),
    "left_wrist": (0.69, 0.42, -0.025),
    "left_hand": (0.775, 0.41, -0.03),
}

#: Keypoint attachments on the left side / centre: name → (joint, offset in the joint frame, group).
#: ``group`` selects the shape components acting on the offset besides stature ("head", "toe",
#: "heel" or None). Right-side entries mirror x.
_KEYPOINTS_LEFT = {
    "nose": ("head", (0.0, 0.015, 0.10), "head"),
    "left_eye": ("head", (0.032, 0.055, 0.07), "head"),
    "left_eye_inner": ("head", (0.017, 0.055, 0.075), "head"),
    "left_eye_outer": ("head", (0.047, 0.055, 0.062), "head"),
    "left_ear": ("head", (0.075, 0.03, -0.01), "head"),
    "mouth_left": ("head", (0.025, -0.025, 0.085), "head"),
    "head_top": ("head", (0.0, 0.165, -0.01), "head"),
    "left_shoulder": ("left_shoulder", (0.0, 0.0, 0.0), None),
    "left_elbow": ("left_elbow", (0.0, 0.0, 0.0), None),
    "left_wrist": ("left_wrist", (0.0, 0.0, 0.0), None),
    # MediaPipe hand points (knuckles) on the palm, rigid with the wrist frame
    "left_index": ("left_wrist", (0.085, -0.005, 0.03), None),
    "left_pinky": ("left_wrist", (0.075, -0.005, -0.03), None),
    "left_thumb": ("left_wrist", (0.045, -0.015, 0.045), None),
    # COCO hips sit slightly above and outside the hip joint centre
    "left_hip": ("left_hip", (0.015, 0.02, 0.0), None),
    "left_knee": ("left_knee", (0.0, 0.0, 0.0), None),
    "left_ankle": ("left_ankle", (0.0, 0.0, 0.0), None),
    # sole points: y offsets put them on the sole plane (ankle 8 cm, ball joint 2 cm above it)
    "left_heel": ("left_ankle", (0.0, -0.08, -0.06), "heel"),
    "left_big_toe": ("left_foot", (-0.02, -0.02, 0.07), "toe"),
    "left_small_toe": ("left_foot", (0.03, -0.02, 0.035), "toe"),
    "left_foot_index": ("left_foot", (-0.005, -0.02, 0.065), "toe"),
}

_MIDPOINTS = {"neck": ("left_shoulder", "right_shoulder"), "mid_hip": ("left_hip", "right_hip")}


def _mirror(name: str) -> str:
    if name.startswith("left_"):
        return "right_" + name[5:]
    if name.endswith("_left"):
        return name[:-5] + "_right"
    return name


class BuiltinBody(LinearBodyModel):
    """SMPL-24 skeleton with a linear bone-length shape basis of up to 10 parameters.

    Everything is defined in this file (see the module docstring for the rest pose and the
    meaning of each β). ``n_betas`` (0…10) keeps the first components of the basis.
    """

    name = "builtin"

    def __init__(self, n_betas: int = N_BETAS_MAX):
        if isinstance(n_betas, bool) or not isinstance(n_betas, (int, np.integer)) or not 0 <= n_betas <= N_BETAS_MAX:
            raise InputError(f"builtin body n_betas: expected an integer in 0…{N_BETAS_MAX}, got {n_betas!r}")
        self.n_betas = int(n_betas)
        self.joint_names = SMPL24_JOINTS
        self.parents = check_parents(np.array(SMPL24_PARENTS), SMPL24_JOINTS)
        self.beta_names = BETA_NAMES[: self.n_betas]
        joints0, dirs = _rest_skeleton()
        self.joints0 = joints0
        self.joint_dirs = np.ascontiguousarray(dirs[:, :, : self.n_betas])
        self._table = _attachment_table(joints0, self.n_betas)

    def attachments(self) -> dict[str, list[tuple[str, float, np.ndarray, np.ndarray]]]:
        """Every canonical keypoint → [(joint, weight, offset0 (3,), offset_dirs (3×B))]."""
        return {k: [(j, w, o.copy(), d.copy()) for j, w, o, d in v] for k, v in self._table.items()}


def _rest_skeleton() -> tuple[np.ndarray, np.ndarray]:
    """joints0 (24,3) and the full joint_dirs (24,3,10)."""
    idx = {n: i for i, n in enumerate(SMPL24_JOINTS)}
    J0 = np.zeros((24, 3))
    for name, p in _REST_LEFT.items():
        J0[idx[name]] = p
        if name != _mirror(name):
            J0[idx[_mirror(name)]] = (-p[0], p[1], p[2])
    parents = np.array(SMPL24_PARENTS)
    children = {j: [c for c in range(24) if parents[c] == j] for j in range(24)}

    def subtree(j):
        out, stack = [], [j]
        while stack:
            i = stack.pop()
            out.append(i)
            stack.extend(children[i])
        return out

    D = np.zeros((24, 3, N_BETAS_MAX))

    def lengthen(joint, beta, delta, direction=None):
        """Move ``joint`` and its subtree by ``delta`` m along its bone (or ``direction``)."""
        for name in (joint, _mirror(joint)) if joint != _mirror(joint) else (joint,):
            j = idx[name]
            u = J0[j] - J0[parents[j]] if direction is None else np.array(direction, dtype=float)
            if direction is not None and name != joint:
                u[0] = -u[0]
            u = u / np.linalg.norm(u)
            for i in subtree(j):
                D[i, :, beta] += delta * u

    D[:, :, 0] = 0.04 * J0                                   # stature
    lengthen("left_knee", 1, 0.012)                          # leg length
    lengthen("left_ankle", 1, 0.012)
    lengthen("left_knee", 2, 0.010)                          # thigh vs shin
    lengthen("left_ankle", 2, -0.010)
    lengthen("spine1", 3, 0.006)                             # torso length
    lengthen("spine2", 3, 0.007)
    lengthen("spine3", 3, 0.007)
    lengthen("left_elbow", 4, 0.012)                         # arm length
    lengthen("left_wrist", 4, 0.010)
    lengthen("left_elbow", 5, 0.008)                         # upper vs forearm
    lengthen("left_wrist", 5, -0.008)
    lengthen("left_shoulder", 6, 0.010, (1.0, 0.0, 0.0))     # shoulder width
    lengthen("left_hip", 7, 0.010, (1.0, 0.0, 0.0))          # hip width
    lengthen("neck", 8, 0.008, (0.0, 1.0, 0.0))              # neck and head
    lengthen("head", 8, 0.004, (0.0, 1.0, 0.0))
    lengthen("left_foot", 9, 0.006, (0.0, 0.0, 1.0))         # foot length
    return J0, D


def _attachment_table(J0: np.ndarray, B: int) -> dict:
    table: dict = {}
    for name, (joint, off, group) in _KEYPOINTS_LEFT.items():
        for side in {name, _mirror(name)}:
            o0 = np.array(off, dtype=float)
            j = joint
            if side != name:
                o0[0] = -o0[0]
                j = _mirror(joint)
            d = np.zeros((3, N_BETAS_MAX))
            d[:, 0] = 0.04 * o0
            if group == "head":
                d[:, 8] = 0.05 * o0
            elif group == "toe":
                d[2, 9] = 0.004
            elif group == "heel":
                d[2, 9] = -0.002
            table[side] = [(j, 1.0, o0, d[:, :B].copy())]
    for name, (a, b) in _MIDPOINTS.items():
        table[name] = [(j, 0.5, o, d) for j, _, o, d in table[a] + table[b]]
    missing = set(CANONICAL_KEYPOINTS) - set(table)
    assert not missing, f"builtin body: no attachment for {sorted(missing)}"
    return table


__all__ = ["BETA_NAMES", "BuiltinBody", "N_BETAS_MAX"]

"""Detector keypoint layouts as data tables.

A layout is an ordered tuple of *canonical keypoint names* (the vocabulary below). Body models
say where each canonical keypoint sits on their skeleton (``BodyModel.keypoints``); layouts only
fix the order a detector emits them in. The special layout ``"joints"`` is a model's own joints.

Orders follow each detector's documentation: COCO-17 and COCO-WholeBody feet (``coco23``),
OpenPose BODY_25 / BODY_25B / COCO-18, MediaPipe Pose (33 landmarks), AlphaPose HALPE-26.
"""

from __future__ import annotations

import numpy as np

from trophies_graph.errors import check_name

_COCO17 = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)
_FEET = ("left_big_toe", "left_small_toe", "left_heel", "right_big_toe", "right_small_toe", "right_heel")

LAYOUTS: dict[str, tuple[str, ...]] = {
    "coco17": _COCO17,
    # COCO-17 followed by the six COCO-WholeBody foot points (as Anny's COCO regressor emits them).
    "coco23": _COCO17 + _FEET,
    "body25": (
        "nose", "neck", "right_shoulder", "right_elbow", "right_wrist",
        "left_shoulder", "left_elbow", "left_wrist", "mid_hip", "right_hip", "right_knee",
        "right_ankle", "left_hip", "left_knee", "left_ankle", "right_eye", "left_eye",
        "right_ear", "left_ear", "left_big_toe", "left_small_toe", "left_heel",
        "right_big_toe", "right_small_toe", "right_heel",
    ),
    "body25b": (
        "nose", "left_eye", "right_eye", "left_ear", "right_ear",
        "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
        "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
        "neck", "head_top", "left_big_toe", "left_small_toe", "left_heel",
        "right_big_toe", "right_small_toe", "right_heel",
    ),
    "coco18": (
        "nose", "neck", "right_shoulder", "right_elbow", "right_wrist",
        "left_shoulder", "left_elbow", "left_wrist", "right_hip", "right_knee", "right_ankle",
        "left_hip", "left_knee", "left_ankle", "right_eye", "left_eye", "right_ear", "left_ear",
    ),
    "halpe26": _COCO17 + (
        "head_top", "neck", "mid_hip", "left_big_toe", "right_big_toe",
        "left_small_toe", "right_small_toe", "left_heel", "right_heel",
    ),
    "mediapipe33": (
        "nose", "left_eye_inner", "left_eye", "left_eye_outer",
        "right_eye_inner", "right_eye", "right_eye_outer", "left_ear", "right_ear",
        "mouth_left", "mouth_right", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
        "left_wrist", "right_wrist", "left_pinky", "right_pinky", "left_index", "right_index",
        "left_thumb", "right_thumb", "left_hip", "right_hip", "left_knee", "right_knee",
        "left_ankle", "right_ankle", "left_heel", "right_heel",
        "left_foot_index", "right_foot_index",
    ),
}

#: The model's own joints as keypoints (names are the model's joint names).
JOINTS_LAYOUT = "joints"

#: Every canonical keypoint name some layout uses; body models map each of these.
CANONICAL_KEYPOINTS: tuple[str, ...] = tuple(
    dict.fromkeys(name for names in LAYOUTS.values() for name in names)
)

# Mirror pairs used for left/right swaps (synthetic outliers) and flip checks.
MIRROR: dict[str, str] = {}
for _n in CANONICAL_KEYPOINTS:
    if _n.startswith("left_"):
        MIRROR[_n] = "right_" + _n[5:]
        MIRROR["right_" + _n[5:]] = _n
    elif _n.endswith("_left"):  # mouth_left ↔ mouth_right
        MIRROR[_n] = _n[:-5] + "_right"
        MIRROR[_n[:-5] + "_right"] = _n


def layout_names(layout: str) -> tuple[str, ...]:
    """Canonical keypoint names of ``layout`` in detector order; unknown names list the choices."""
    check_name(layout, "keypoint layout", tuple(LAYOUTS))
    return LAYOUTS[layout]


def mirror_index(layout: str) -> tuple[int, ...]:
    """For each keypoint of ``layout`` the index of its left/right mirror (itself if central)."""
    names = layout_names(layout)
    pos = {n: i for i, n in enumerate(names)}
    return tuple(pos[MIRROR.get(n, n)] for n in names)


# --------------------------------------------------------------------------- keypoint groups
# Body parts by canonical name (each with a ``left_`` and a ``right_`` keypoint); the estimator
# selects them from any layout by name, so every layout that has them gets the same treatment.

#: Foot keypoints that touch the floor when a foot is planted (floor contact, floor fitting).
SOLE_PARTS: tuple[str, ...] = ("heel", "big_toe", "small_toe", "foot_index")
#: Foot keypoints: the soles and the ankle (stationary contact, penetration, planted feet).
FOOT_PARTS: tuple[str, ...] = ("ankle",) + SOLE_PARTS
#: Limbs (keypoint name pairs) rigid enough for a body-size prior on their lengths.
LIMBS: tuple[tuple[str, str], ...] = tuple(
    (f"{s}_{a}", f"{s}_{b}") for s in ("left", "right")
    for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle")))
#: Keypoints on the head (centre of mass, up direction).
HEAD_KEYPOINTS: tuple[str, ...] = ("nose", "left_eye", "right_eye", "left_ear", "right_ear", "head_top")


def _sided(names, parts) -> np.ndarray:
    return np.array([k for k, n in enumerate(names) if n.startswith(("left_", "right_"))
                     and n.split("_", 1)[1] in parts], dtype=np.int64)


def sole_keypoints(names) -> np.ndarray:
    """Indices (layout order) of the sole keypoints (:data:`SOLE_PARTS`) among ``names``."""
    return _sided(names, SOLE_PARTS)


def foot_keypoints(names) -> np.ndarray:
    """Indices (layout order) of the foot keypoints (:data:`FOOT_PARTS`) among ``names``."""
    return _sided(names, FOOT_PARTS)

"""Body models behind one protocol (:class:`BodyModel`), keypoint layouts and kinematics."""

from trophies_graph.body.layouts import CANONICAL_KEYPOINTS, JOINTS_LAYOUT, LAYOUTS, layout_names
from trophies_graph.body.model import (
    SMPL24_JOINTS,
    SMPL24_PARENTS,
    BodyModel,
    KeypointMap,
    LinearBodyModel,
    upright_rotation,
)

__all__ = [
    "BodyModel", "CANONICAL_KEYPOINTS", "JOINTS_LAYOUT", "KeypointMap", "LAYOUTS",
    "LinearBodyModel", "SMPL24_JOINTS", "SMPL24_PARENTS", "layout_names", "upright_rotation",
]

"""Body models behind one protocol (:class:`BodyModel`), keypoint layouts and kinematics.

``load_model(name_or_path)``: ``"builtin"`` (default, no data file), ``"anny"`` (optional extra),
or a path to a SMPL / SMPL-H / SMPL-X ``.pkl`` / ``.npz`` file.
"""

from pathlib import Path

from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.layouts import CANONICAL_KEYPOINTS, JOINTS_LAYOUT, LAYOUTS, layout_names
from trophies_graph.body.model import (
    SMPL24_JOINTS,
    SMPL24_PARENTS,
    BodyModel,
    KeypointMap,
    LinearBodyModel,
    upright_rotation,
)
from trophies_graph.body.smpl import SMPLBody
from trophies_graph.errors import InputError


def load_model(name_or_path: str = "builtin", **kwargs) -> BodyModel:
    """A body model by name (``builtin``, ``anny``) or from a SMPL-family model file."""
    if name_or_path == "builtin":
        return BuiltinBody(**kwargs)
    if name_or_path == "anny":
        from trophies_graph.body.anny import AnnyBody  # optional extra: imports torch only when asked for

        return AnnyBody(**kwargs)
    path = Path(name_or_path)
    if path.suffix in (".pkl", ".npz"):
        return SMPLBody.from_file(path, **kwargs)
    raise InputError(
        f"unknown body model {name_or_path!r}; use 'builtin', 'anny' or a path to a SMPL/SMPL-X .pkl/.npz file"
    )


__all__ = [
    "BodyModel", "CANONICAL_KEYPOINTS", "JOINTS_LAYOUT", "KeypointMap", "LAYOUTS",
    "LinearBodyModel", "SMPL24_JOINTS", "SMPL24_PARENTS", "layout_names", "load_model", "upright_rotation",
]

"""A Pose2Sim trial folder in one call: detections, the matching calibration, its TRC files.

Pose2Sim layout (as in the demo data): ``<trial>/pose/<camXX>_json/*.json`` (OpenPose, one folder
per camera), ``<trial>/pose-3d/*.trc`` (Pose2Sim's triangulations, y up) and a calibration file
(Pose2Sim / anipose TOML or Qualisys ``.qca.txt``) usually in a ``calibration/`` folder above.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from trophies_graph.errors import InputError
from trophies_graph.io.calibration import Calibration, match_cameras, read_calibration
from trophies_graph.io.openpose import OpenPoseDetections, read_openpose_folders

__all__ = ["Pose2SimTrial", "read_pose2sim_trial"]


@dataclass
class Pose2SimTrial:
    """``detections`` (all people), ``calibration`` paired with the detection cameras (same order
    and names), ``trc_files`` (sorted paths under ``pose-3d``; read them with ``read_trc``)."""

    folder: str
    detections: OpenPoseDetections
    calibration: Calibration
    trc_files: tuple[str, ...]


def read_pose2sim_trial(trial, calibration, layout: str = "body25b", **kwargs) -> Pose2SimTrial:
    """Read ``trial``'s ``pose/*_json`` folders (natural order) and ``calibration`` (a path or a
    :class:`Calibration`), pairing cameras by name or number; a camera in one and not the other,
    or unequal frame counts, raise :class:`InputError`. ``kwargs`` go to ``read_openpose_folders``."""
    trial = Path(trial)
    pose = trial / "pose"
    if not pose.is_dir():
        raise InputError(f"{trial}: no 'pose' folder of OpenPose JSON folders (not a Pose2Sim trial)")
    key = lambda p: [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]  # noqa: E731
    folders = sorted((p for p in pose.iterdir() if p.is_dir() and p.name.endswith("_json")), key=key)
    if not folders:
        raise InputError(f"{pose}: no <camera>_json folders")
    dets = read_openpose_folders(folders, layout, **kwargs)
    calib = calibration if isinstance(calibration, Calibration) else read_calibration(calibration)
    calib = match_cameras(calib, dets.camera_names, "detections")
    trc = tuple(sorted(str(p) for p in (trial / "pose-3d").glob("*.trc")))
    return Pose2SimTrial(str(trial), dets, calib, trc)

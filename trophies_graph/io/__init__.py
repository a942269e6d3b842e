"""Every external file format, and nowhere else (docs/ARCHITECTURE.md).

- :mod:`.openpose`: OpenPose JSON folders (BODY_25, BODY_25B, COCO-18) → all detections, and a
  simple one-person :func:`to_session`.
- :mod:`.calibration`: Pose2Sim / anipose calibration TOML (read + write), Qualisys ``.qca.txt``
  (read) → :class:`Calibration` (Intrinsics + ``w_T_c``, camera → world).
- :mod:`.trc`: TRC marker files (write our 3D keypoints, read theirs; y-up ↔ our z-up world).
- :mod:`.pose2sim`: a Pose2Sim trial folder (detections + paired calibration + TRC paths).
- :mod:`.estimate_export`: an Estimate as SMPL-style parameters (.npz) and its loader; one
  SMPL parameter file per person for smplx.
- :mod:`.exports`: :func:`write_exports`, every export of an Estimate (TRC, C3D, SMPL, BVH, glTF,
  rerun, reprojection videos) behind one call and one set of checks; the formats' conventions
  are in :mod:`.trc`, :mod:`.c3d`, :mod:`.bvh`, :mod:`.gltf`, :mod:`.rrd` and ``docs/EXPORTS.md``.

Conventions: metres, pixels, seconds, float64; world z up; cameras stored as ``w_T_c``; the
``x_c = R·X + t`` (``c_T_w``) extrinsics of OpenCV / Pose2Sim / anipose are converted here only.
Every bad input raises :class:`trophies_graph.errors.InputError` naming the file.
"""

from trophies_graph.io.calibration import (
    Calibration,
    camera_number,
    check_image_size,
    check_same_cameras,
    match_cameras,
    read_calibration,
    read_calibration_toml,
    read_qca,
    write_calibration_toml,
)
from trophies_graph.io.estimate_export import (
    SMPLExport,
    SMPLParams,
    export_smpl_params,
    load_smpl_params,
    smpl_to_w_T_root,
    w_T_root_to_smpl,
    write_smpl_person,
)
from trophies_graph.io.exports import FORMATS, ExportError, ExportResult, write_exports
from trophies_graph.io.openpose import OpenPoseDetections, read_openpose_folders, read_openpose_json, to_session
from trophies_graph.io.pose2sim import Pose2SimTrial, read_pose2sim_trial
from trophies_graph.io.trc import TRCData, read_trc, write_trc

__all__ = [
    "Calibration", "camera_number", "check_image_size", "check_same_cameras", "match_cameras",
    "read_calibration", "read_calibration_toml", "read_qca", "write_calibration_toml",
    "SMPLExport", "SMPLParams", "export_smpl_params", "load_smpl_params", "smpl_to_w_T_root", "w_T_root_to_smpl",
    "write_smpl_person", "FORMATS", "ExportError", "ExportResult", "write_exports",
    "OpenPoseDetections", "read_openpose_folders", "read_openpose_json", "to_session",
    "Pose2SimTrial", "read_pose2sim_trial", "TRCData", "read_trc", "write_trc",
]

"""Session: the validated record of one recording's measurements, in memory and on disk.

A :class:`Session` holds what front-ends measured, independent of how it was produced: cameras
(intrinsics, optional initial poses from one or more sources, optional IMU gravity, who wears a
head-mounted camera), 2D keypoints per (camera, frame, person) in one named layout, and optional
person masks, depth maps / pointmaps, per-view body estimates, contact probabilities, timestamps
and a free-form ``info`` dict. Every record validates itself on construction, so an invalid
session cannot exist; records are frozen and their arrays read-only (change a field with
``dataclasses.replace``, which validates again).

Index letters: i camera (C), t frame (T), h person (H), k keypoint (K). Units: metres, seconds,
radians, pixels; geometry is float64. Missing measurements are NaN, never a magic number.

Frames: cameras are OpenCV (x right, y down, z forward); ``w_T_c`` maps camera → world (or, for
an up-to-scale source, camera → that source's own frame). Body roots use the canonical root
frame of :mod:`trophies_graph.body.model`.

On disk a session is a folder::

    manifest.json   format, version, layout, people, cameras (intrinsics, pose sources, ...),
                    optional records, every array with its shape and dtype, info
    keypoints.npz   uv, conf, times
    cameras.npz     cameras/<i>/poses/<j>/w_T_c, .../frames, cameras/<i>/gravity
    body_init.npz   body_init/<field>
    contact.npz     contact
    masks.npz       masks/<m>/frames, labels, to_image      (zip-deflated)
    depth.npz       depth/<d>/frames, values, conf, to_image

An array key mirrors its field path (``cameras/1/poses/0/w_T_c`` is
``session.cameras[1].poses[0].w_T_c``), and every error names the field and the file.
:meth:`Session.save` writes it atomically (:mod:`trophies_graph.folder_store`), so an interrupted
write leaves the previous session intact. Modules: :mod:`.records` (the records), :mod:`.fields`
(their checks), :mod:`.session` (the session, its selection and its on-disk mapping).
"""

from trophies_graph.errors import SessionFieldError
from trophies_graph.session.fields import apply_affine, resize_affine
from trophies_graph.session.records import DEPTH_KINDS, BodyInit, CameraInfo, CameraPoses, DepthSource, PersonMasks
from trophies_graph.session.session import FORMAT, FORMAT_VERSION, MANIFEST, Session

__all__ = ["BodyInit", "CameraInfo", "CameraPoses", "DEPTH_KINDS", "DepthSource", "FORMAT", "FORMAT_VERSION",
           "MANIFEST", "PersonMasks", "Session", "SessionFieldError", "apply_affine", "resize_affine"]

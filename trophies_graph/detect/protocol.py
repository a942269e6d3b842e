"""The front-end protocol: what a 2D keypoint detector gives the video front-end.

A :class:`Detector` looks at one video frame at a time::

    layout: str                       # a name of trophies_graph.body.layouts.LAYOUTS (K keypoints)
    detect(frame_bgr) -> (uv, conf, mask) or (uv, conf, mask, boxes)
    close() -> None

- ``frame_bgr`` (h, w, 3) uint8, OpenCV's BGR order, as ``cv2.VideoCapture.read`` gives it.
- ``uv`` (H, K, 2) float: pixels of this frame (origin at the centre of the top-left pixel,
  u right, v down), H ≥ 0 detections (people); NaN = keypoint not found.
- ``conf`` (H, K) float in [0, 1]: the detector's confidence; 0 where ``uv`` is NaN.
- ``mask``: None, or a (h, w) integer label image of the frame: 0 = background, ``j + 1`` =
  detection j.
- ``boxes`` (optional) (H, 4) float: each detection's box [u_min, v_min, u_max, v_max] px in the
  frame; a detector that gives none gets the box of its keypoints inside the frame
  (:func:`boxes_from_keypoints`; NaN for a detection without such keypoints).

A detector may keep state between calls (a tracker does): the front-end creates one detector per
camera and feeds it that camera's frames in order. Any model plugs in this way (a torch network
returning keypoints, say); :class:`~trophies_graph.detect.mediapipe_pose.MediaPipePose` (one
person) and :class:`~trophies_graph.detect.mediapipe_multi.MediaPipeMultiPose` (every person)
are two.
"""

from __future__ import annotations

import contextlib
import os
import sys
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from trophies_graph.body.layouts import LAYOUTS
from trophies_graph.errors import InputError, check_array, check_name

__all__ = ["Detector", "DetectorNotInstalled", "FrameDetections", "boxes_from_keypoints", "check_detection",
           "native_start_quietly",
           "check_detections", "detector_name"]


@runtime_checkable
class Detector(Protocol):
    """A 2D keypoint detector (contract in the module docstring)."""

    layout: str

    def detect(self, frame_bgr: np.ndarray) -> tuple:
        ...

    def close(self) -> None:
        ...


class DetectorNotInstalled(InputError):
    """A detector's package is missing; the message names the package and the install command."""


class FrameDetections(NamedTuple):
    """One frame's validated detections: ``uv`` (H, K, 2) px (NaN = missing), ``conf`` (H, K)
    in [0, 1] (0 where missing), ``mask`` (h, w) uint8 labels or None, ``boxes`` (H, 4)
    [u_min, v_min, u_max, v_max] px (NaN rows for a detection without a box)."""

    uv: np.ndarray
    conf: np.ndarray
    mask: np.ndarray | None
    boxes: np.ndarray


def detector_name(det) -> str:
    """A detector's ``name`` attribute, else its class name."""
    return str(getattr(det, "name", type(det).__name__))


def boxes_from_keypoints(uv: np.ndarray, frame_shape: tuple[int, int] | None = None) -> np.ndarray:
    """(H, 4) [u_min, v_min, u_max, v_max] of each detection's finite keypoints ``uv`` (H, K, 2),
    only those inside a frame of ``frame_shape`` (h, w) when given (pixel-centre origin); NaN
    rows where none is."""
    uv = np.asarray(uv, dtype=np.float64)
    ok = np.isfinite(uv).all(-1)
    if frame_shape is not None:
        h, w = frame_shape
        with np.errstate(invalid="ignore"):
            ok &= (uv[..., 0] >= -0.5) & (uv[..., 0] <= w - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] <= h - 0.5)
    out = np.full((len(uv), 4), np.nan)
    for j in np.flatnonzero(ok.any(-1)):
        p = uv[j][ok[j]]
        out[j] = [p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max()]
    return out


def check_detections(out, layout: str, frame_shape: tuple[int, int], where: str) -> FrameDetections:
    """Validate one ``detect`` result for a frame of ``frame_shape`` (h, w) → :class:`FrameDetections`.

    Accepts (uv, conf, mask) and (uv, conf, mask, boxes). Raises :class:`InputError` naming
    ``where`` (detector, video, frame) for a result that breaks the protocol."""
    K = len(LAYOUTS[check_name(layout, "keypoint layout", tuple(LAYOUTS))])
    if not isinstance(out, tuple) or len(out) not in (3, 4):
        raise InputError(f"{where}: detect() must return (uv, conf, mask) or (uv, conf, mask, boxes), "
                         f"got {type(out).__name__}{f' of {len(out)}' if isinstance(out, tuple) else ''}")
    uv, conf, mask = out[:3]
    uv = check_array(uv, f"{where}: uv", (None, K, 2), finite=False)
    H = len(uv)
    conf = check_array(conf, f"{where}: conf", (H, K))
    if np.isinf(uv).any():
        raise InputError(f"{where}: uv contains inf; a keypoint not found is NaN")
    if ((conf < 0) | (conf > 1)).any():
        raise InputError(f"{where}: conf outside [0, 1] (min {conf.min():.3g}, max {conf.max():.3g})")
    missing = np.isnan(uv).any(axis=-1)
    conf = np.where(missing, 0.0, conf)
    uv = np.where(missing[..., None], np.nan, uv)
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != tuple(frame_shape) or m.dtype.kind not in "iub":
            raise InputError(f"{where}: mask must be an integer label image of the frame's size "
                             f"{frame_shape[0]}×{frame_shape[1]}, got {m.dtype.name} {m.shape}")
        if m.size and (m.min() < 0 or m.max() > H):
            raise InputError(f"{where}: mask labels must lie in 0..{H} (0 = background, j + 1 = detection j), "
                             f"got {m.min()}..{m.max()}")
        mask = m.astype(np.uint8)
    if len(out) == 4 and out[3] is not None:
        boxes = check_array(out[3], f"{where}: boxes ([u_min, v_min, u_max, v_max] per detection)", (H, 4),
                            finite=False)
        with np.errstate(invalid="ignore"):
            bad = (boxes[:, 2] < boxes[:, 0]) | (boxes[:, 3] < boxes[:, 1]) | np.isinf(boxes).any(1)
        if bad.any():
            raise InputError(f"{where}: box {int(np.flatnonzero(bad)[0])} is not [u_min, v_min, u_max, v_max] "
                             f"with u_min ≤ u_max, v_min ≤ v_max: {boxes[np.flatnonzero(bad)[0]].tolist()}")
    else:
        boxes = boxes_from_keypoints(uv, frame_shape)
    return FrameDetections(uv, conf, mask, boxes)


def check_detection(out, layout: str, frame_shape: tuple[int, int], where: str):
    """Validate one ``detect`` result for a frame of ``frame_shape`` (h, w).

    Returns (uv (H, K, 2) float64, conf (H, K) float64 (0 where uv is NaN), mask (h, w) uint8 or
    None); :func:`check_detections` also returns the boxes. Raises :class:`InputError` naming
    ``where`` (detector, video, frame) for a result that breaks the protocol."""
    d = check_detections(out, layout, frame_shape, where)
    return d.uv, d.conf, d.mask


@contextlib.contextmanager
def native_start_quietly():
    """File descriptor 2 to /dev/null while a native detector starts or runs its first frame.

    MediaPipe's C++ core logs its start-up (no GPU, TFLite delegates, feedback tensors) straight to
    fd 2, ignoring Python's logging and ``GLOG_minloglevel``; those lines are not the user's
    business. Python's ``sys.stderr`` is flushed first; errors still raise as exceptions."""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)

"""The front-end protocol: what a 2D keypoint detector gives the video front-end.

A :class:`Detector` looks at one video frame at a time::

    layout: str                       # a name of trophies_graph.body.layouts.LAYOUTS (K keypoints)
    detect(frame_bgr) -> (uv, conf, mask)
    close() -> None

- ``frame_bgr`` (h, w, 3) uint8, OpenCV's BGR order, as ``cv2.VideoCapture.read`` gives it.
- ``uv`` (H, K, 2) float: pixels of this frame (origin at the centre of the top-left pixel,
  u right, v down), H ≥ 0 detections; NaN = keypoint not found.
- ``conf`` (H, K) float in [0, 1]: the detector's confidence; 0 where ``uv`` is NaN.
- ``mask``: None, or a (h, w) integer label image of the frame: 0 = background, ``j + 1`` =
  detection j.

A detector may keep state between calls (a tracker does): the front-end creates one detector per
camera and feeds it that camera's frames in order. Any model plugs in this way (a torch network
returning keypoints, say); :class:`~trophies_graph.detect.mediapipe_pose.MediaPipePose` is one.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from trophies_graph.body.layouts import LAYOUTS
from trophies_graph.errors import InputError, check_array, check_name

__all__ = ["Detector", "DetectorNotInstalled", "check_detection", "detector_name"]


@runtime_checkable
class Detector(Protocol):
    """A 2D keypoint detector (contract in the module docstring)."""

    layout: str

    def detect(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        ...

    def close(self) -> None:
        ...


class DetectorNotInstalled(InputError):
    """A detector's package is missing; the message names the package and the install command."""


def detector_name(det) -> str:
    """A detector's ``name`` attribute, else its class name."""
    return str(getattr(det, "name", type(det).__name__))


def check_detection(out, layout: str, frame_shape: tuple[int, int], where: str):
    """Validate one ``detect`` result for a frame of ``frame_shape`` (h, w).

    Returns (uv (H, K, 2) float64, conf (H, K) float64 (0 where uv is NaN), mask (h, w) uint8 or
    None). Raises :class:`InputError` naming ``where`` (detector, video, frame) for a result that
    breaks the protocol."""
    K = len(LAYOUTS[check_name(layout, "keypoint layout", tuple(LAYOUTS))])
    if not isinstance(out, tuple) or len(out) != 3:
        raise InputError(f"{where}: detect() must return (uv, conf, mask), got {type(out).__name__}")
    uv, conf, mask = out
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
    return uv, conf, mask

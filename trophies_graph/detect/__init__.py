"""The video front-end: 2D keypoint detectors on synchronized videos → a Session.

- :mod:`.protocol`: the :class:`Detector` protocol every detector follows.
- :mod:`.mediapipe_pose`: MediaPipe Pose (optional extra ``video``), one detector implementation.
- :mod:`.frontend`: :func:`detect_videos` (videos + detector + calibration → Session with masks).
- :mod:`.command`: the ``trophies-graph detect`` command.

Videos are read by :mod:`trophies_graph.io.video` (synchronized, video → calibrated image
pixels); the solve after detection is :mod:`trophies_graph.pipeline`. Pixels: origin at the centre
of the top-left pixel; the session holds calibrated image pixels.
"""

from trophies_graph.detect.frontend import (
    DETECTORS,
    REPROJ_MIN_CONFIDENCE,
    DetectionResult,
    detect_videos,
    detector_factory,
)
from trophies_graph.detect.protocol import Detector, DetectorNotInstalled, check_detection

__all__ = ["DETECTORS", "DetectionResult", "Detector", "DetectorNotInstalled", "REPROJ_MIN_CONFIDENCE",
           "check_detection", "detect_videos", "detector_factory"]

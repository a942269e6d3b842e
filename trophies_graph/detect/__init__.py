"""The video front-end: 2D keypoint detectors on synchronized videos → a Session.

- :mod:`.protocol`: the :class:`Detector` protocol every detector follows.
- :mod:`.video`: open, check and read synchronized videos; video → calibrated image pixels.
- :mod:`.mediapipe_pose`: MediaPipe Pose (optional extra ``video``), one detector implementation.
- :mod:`.frontend`: :func:`detect_videos` (videos + detector + calibration → Session with masks).
- :mod:`.pipeline`: :func:`run_video_pipeline` (→ batch solve with the calibration frozen → figures).
- :mod:`.command`: the ``trophies-graph detect`` command.

Pixels: origin at the centre of the top-left pixel; the session holds calibrated image pixels.
"""

from trophies_graph.detect.frontend import DETECTORS, DetectionResult, detect_videos, detector_factory
from trophies_graph.detect.pipeline import REPROJ_MIN_CONFIDENCE, reprojection_errors, run_video_pipeline
from trophies_graph.detect.protocol import Detector, DetectorNotInstalled, check_detection
from trophies_graph.detect.video import FITS, SyncedVideos, VideoInfo, image_map, open_videos

__all__ = [
    "DETECTORS", "DetectionResult", "Detector", "DetectorNotInstalled", "FITS", "REPROJ_MIN_CONFIDENCE",
    "SyncedVideos", "VideoInfo", "check_detection", "detect_videos", "detector_factory", "image_map",
    "open_videos", "reprojection_errors", "run_video_pipeline",
]

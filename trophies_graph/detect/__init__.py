"""The video front-end: 2D keypoint detectors on synchronized videos → a Session.

- :mod:`.protocol`: the :class:`Detector` protocol every detector follows.
- :mod:`.video`: open, check and read synchronized videos; video → calibrated image pixels.
- :mod:`.mediapipe_pose`: MediaPipe Pose (optional extra ``video``), one person.
- :mod:`.mediapipe_multi`: every person (MediaPipe's PoseLandmarker task from the wheel's models).
- :mod:`.onnx_topdown`: a top-down ONNX keypoint model on person boxes (optional extra ``onnx``).
- :mod:`.frontend`: :func:`run_detectors` (every detection of every camera),
  :func:`session_from_detections`, :func:`detect_videos` (both: videos → Session with masks).
- :mod:`.people`: :func:`find_people` (the participants across views and time, the bystanders).
- :mod:`.pipeline`: :func:`run_video_pipeline` (→ batch solve with the calibration frozen → figures).
- :mod:`.command`: the ``trophies-graph detect`` command.

Pixels: origin at the centre of the top-left pixel; the session holds calibrated image pixels.
"""

from trophies_graph.detect.frontend import (DETECTORS, DetectionResult, RawDetections, detect_videos, detector_factory,
                                            raw_from_openpose, run_detectors, session_from_detections)
from trophies_graph.detect.pipeline import REPROJ_MIN_CONFIDENCE, reprojection_errors, run_video_pipeline
from trophies_graph.detect.protocol import Detector, DetectorNotInstalled, boxes_from_keypoints, check_detection, check_detections
from trophies_graph.detect.video import FITS, SyncedVideos, VideoInfo, image_map, open_videos

__all__ = [
    "DETECTORS", "DetectionResult", "Detector", "DetectorNotInstalled", "FITS", "REPROJ_MIN_CONFIDENCE",
    "RawDetections", "SyncedVideos", "VideoInfo", "boxes_from_keypoints", "check_detection", "check_detections",
    "detect_videos", "detector_factory", "image_map", "open_videos", "raw_from_openpose", "reprojection_errors",
    "run_detectors", "run_video_pipeline", "session_from_detections",
]

"""The video front-end: 2D keypoint detectors on synchronized videos → a Session.

- :mod:`.protocol`: the :class:`Detector` protocol every detector follows.
- :mod:`.mediapipe_pose`: MediaPipe Pose (optional extra ``video``), one person.
- :mod:`.mediapipe_multi`: every person (MediaPipe's PoseLandmarker task from the wheel's models).
- :mod:`.onnx_topdown`: a top-down ONNX keypoint model on person boxes (optional extra ``onnx``).
- :mod:`.frontend`: :func:`run_detectors` (every detection of every camera, videos read in
  lock-step by :mod:`trophies_graph.io.video`), :func:`session_from_detections`,
  :func:`detect_videos` (both: → Session with masks).

The participants across views and time: :mod:`trophies_graph.init.participants`; videos → solve
→ figures: :mod:`trophies_graph.pipeline`. Pixels: origin at the centre of the top-left pixel;
the session holds calibrated image pixels.
"""

from trophies_graph.detect.frontend import (
                                            DETECTORS,
                                            REPROJ_MIN_CONFIDENCE,
                                            DetectionResult,
                                            RawDetections,
                                            detect_videos,
                                            detector_factory,
                                            raw_from_openpose,
                                            run_detectors,
                                            session_from_detections,
)
from trophies_graph.detect.protocol import (
                                            Detector,
                                            DetectorNotInstalled,
                                            boxes_from_keypoints,
                                            check_detection,
                                            check_detections,
)

__all__ = [
    "DETECTORS", "DetectionResult", "Detector", "DetectorNotInstalled", "REPROJ_MIN_CONFIDENCE",
    "RawDetections", "boxes_from_keypoints", "check_detection", "check_detections",
    "detect_videos", "detector_factory", "raw_from_openpose", "run_detectors", "session_from_detections",
]

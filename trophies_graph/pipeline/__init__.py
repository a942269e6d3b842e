"""From recordings to reconstructions: one take end to end (:func:`run_take`).

- :mod:`.run`: :class:`RunOptions`, :func:`run_take` (videos + calibration → detections,
  participants, session, batch solve, report in one folder), :func:`camera_source` (which
  camera pose source of a session to solve with), :func:`demo_data` (the vendored two-person
  demo).
- :mod:`.report`: the figures a take is judged by (``report.json``) and its picture
  (``report.png``).
"""

from trophies_graph.pipeline.run import RunOptions, camera_source, demo_data, run_detections, run_take

__all__ = ["RunOptions", "camera_source", "demo_data", "run_detections", "run_take"]

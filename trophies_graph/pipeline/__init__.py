"""Pipelines over whole takes: one take end to end, its figures, and batch runs over many takes.

One take:

- :mod:`.run` — :class:`~trophies_graph.pipeline.run.RunOptions`,
  :func:`~trophies_graph.pipeline.run.run_take` (videos + calibration → detections, participants,
  session, batch solve, report in one folder), ``demo_data`` (the vendored two-person demo);
- :mod:`.report` — the figures a take is judged by (``report.json``) and its picture;
- :mod:`.uncalibrated` — people matched across views by epipolar geometry (cameras from people);
- :mod:`.video` — videos → detection → solve with the calibration given → reprojection figures;
- :mod:`.online` — a session streamed frame by frame through the online estimator, with
  checkpoints and resume (``trophies-graph online``).

Many takes, one job per module:

- :mod:`.config` — ``Config.toml`` files: ROOT's, then every folder's down to the take, the
  nearest file winning key by key (Pose2Sim's convention); sections ``[solve]`` (the options of
  ``trophies-graph solve``) and ``[run]`` (those of ``trophies-graph run``).
- :mod:`.takes` — what a take is (a session folder, or videos + a calibration file), where its
  outputs go, and the fingerprint of its inputs and effective configuration.
- :mod:`.task` — the worker side: one take in, outputs written atomically, a small result dict
  out. A task is a plain dict of paths and options, never a gtsam object.
- :mod:`.engines` — where tasks run: a local spawn process pool (one thread per worker) or Dask
  distributed (optional extra ``cluster``); both retry takes whose worker died.
- :mod:`.batch` — discovery → plan (skip / run) → engine → report and printed table.
"""

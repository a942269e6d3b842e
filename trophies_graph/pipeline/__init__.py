"""Pipelines over whole takes: videos → detection → solve → figures (:mod:`.video`), and batch
runs over a folder of many takes, locally or on a Dask cluster (:mod:`.batch`).

The batch's modules, one job each:

- :mod:`.config` — ``Config.toml`` files: ROOT's, then every folder's down to the take, the
  nearest file winning key by key (Pose2Sim's convention); sections ``[solve]`` (the options of
  ``trophies-graph solve``) and ``[run]`` (those of ``trophies-graph run``, once it exists).
- :mod:`.takes` — what a take is (a session folder, or videos + a calibration file), where its
  outputs go, and the fingerprint of its inputs and effective configuration.
- :mod:`.task` — the worker side: one take in, outputs written atomically, a small result dict
  out. A task is a plain dict of paths and options, never a gtsam object.
- :mod:`.engines` — where tasks run: a local spawn process pool (one thread per worker) or Dask
  distributed (optional extra ``cluster``); both retry takes whose worker died.
- :mod:`.batch` — discovery → plan (skip / run) → engine → report and printed table.

Video takes go through ``trophies_graph.pipeline.run.run_take(videos, calibration, out_dir,
options) -> dict`` when that module exists (its ``OPTIONS`` mapping, name → default or
:class:`~trophies_graph.pipeline.config.Option`, defines the ``[run]`` keys); until then they are
listed as skipped, the reason naming the missing command.
"""

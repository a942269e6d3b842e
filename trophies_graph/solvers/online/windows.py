"""A window of the stream's log as a batch session (the warm-up, an entry, the final batch pass).

Static cameras: the log's rows with every checked cue (:meth:`.log.StreamLog.session`). Moving
cameras: their records of those frames re-indexed to the window (:func:`.moving.window_cameras`:
the streamed trajectory poses, keyframes, IMU gravity) and the depth sources' views of them
(:func:`.moving.window_depth`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from trophies_graph.solvers.online.moving import window_cameras, window_depth


def window_session(log, rows: slice, people, cameras, layout: str, person_ids, sources, model_name: str,
                   moving: bool, moving_depth=()):
    """Log rows ``rows`` of the people ``people`` (indices into ``person_ids``, the H axis) as a
    :class:`~trophies_graph.session.Session` with every cue; ``cameras``: the stream's CameraInfo
    tuple; ``sources``: the depth sources seen so far; ``moving_depth``: moving cameras' depth
    sources given up front."""
    ids = [person_ids[h] for h in people]
    if not moving:
        return log.session(rows, list(people), cameras, layout, ids, sources, model_name)
    n0, n1 = rows.start or 0, rows.stop if rows.stop is not None else len(log)
    t0 = log.first + n0
    window = window_cameras(cameras, t0, n1 - n0, np.stack(log.slam[n0:n1]), log.gravity_rows(slice(n0, n1)), ids)
    session = log.session(rows, list(people), window, layout, ids, sources, model_name)
    return dataclasses.replace(session, depth=window_depth(moving_depth, window, t0, n1 - n0))


__all__ = ["window_session"]

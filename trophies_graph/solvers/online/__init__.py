"""Online estimation with iSAM2, one frame per update (:class:`OnlineEstimator`).

Modules by job: :mod:`.config` (settings, per-frame result), :mod:`.log` (the stream's record),
:mod:`.frames` (one person-frame's factors — the batch graph's groups — and their
linearisation), :mod:`.cameras` (static cameras: sets and the periodic camera step), :mod:`.moving` (moving
cameras: per-frame variables, SLAM, head ties), :mod:`.smoother`
(the iSAM2 lifecycle and restarts), :mod:`.people` (warm-up solve, who is tracked),
:mod:`.warmup` (the warm-up window's solve), :mod:`.update` (person-frames predicted, pre-fitted and
linearised into iSAM2), :mod:`.person_factors` (one person-frame's factors with its cues),
:mod:`.entries` (people entering and leaving), :mod:`.variables` (which person-frames have
variables), :mod:`.selfcheck` (the reprojection self-check), :mod:`.results` (the estimates),
:mod:`.windows` (log rows as a session), :mod:`.checkpoint` (save / resume), :mod:`.estimator`
(the stream).
"""

from trophies_graph.solvers.online.config import FrameEstimate, OnlineConfig
from trophies_graph.solvers.online.estimator import OnlineEstimator, run_session

__all__ = ["FrameEstimate", "OnlineConfig", "OnlineEstimator", "run_session"]

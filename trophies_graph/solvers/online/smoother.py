"""The iSAM2 lifecycle of the stream: one update per frame, and restarts that bound the tree.

Every online frame is linearised once, at its pre-fitted point, and never again: relinearisation
is off. gtsam 4.3's ``~BayesTree`` walks the whole tree in every ``ISAM2.update`` (cost linear in
the number of frames), and ``ISAM2.marginalizeLeaves`` segfaults from Python; so every ``window``
frames :meth:`Smoother.restart` starts a new ISAM2 from the exact marginal of what the next frames
connect to. With no relinearisation the estimates that follow are those of one tree.
"""

from __future__ import annotations

import gtsam
import numpy as np

from trophies_graph.solvers.online.config import WILDFIRE_THRESHOLD
from trophies_graph.solvers.online.frames import hessian_factor

_POSE_LETTERS = (ord("x"), ord("c"))  # keys of Pose3 variables among the restart groups (roots, cameras)
# the others are vectors: θ, trajectory log-scales


def new_isam() -> gtsam.ISAM2:
    params = gtsam.ISAM2Params()
    params.enableRelinearization = False   # each frame is linearised once
    params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(WILDFIRE_THRESHOLD))
    return gtsam.ISAM2(params)


class Smoother:
    """The stream's ISAM2 (``isam``) and its update counters (in the estimator's ``counter``)."""

    def __init__(self, counter: dict):
        self.counter = counter
        self.isam = new_isam()

    def update(self, graph, values, full: bool = False) -> None:
        """One ``ISAM2.update``; ``full``: back-substitution over the whole tree (the wildfire
        threshold otherwise leaves changes below it unpropagated: the camera step's estimates of
        the global variables are read exactly)."""
        if full:
            params = gtsam.ISAM2UpdateParams()
            params.forceFullSolve = True
            res = self.isam.update(graph, values, params)
        else:
            res = self.isam.update(graph, values)
        self.counter["reeliminated_last"] = res.getVariablesReeliminated()
        self.counter["updates"] += 1

    def restart(self, groups: list[list[int]]) -> gtsam.Values:
        """A new ISAM2 holding only the variables of ``groups`` (lists of keys of Pose3 roots /
        cameras and θ vectors), each group with the old tree's exact marginal on it (one
        HessianFactor at the same linearisation points). Returns the old tree's estimate of every
        variable (the values the others keep)."""
        old, est, lp = self.isam, self.isam.calculateEstimate(), self.isam.getLinearizationPoint()
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for keys in groups:
            info = np.asarray(old.jointMarginalInformation(keys).fullMatrix())
            point, dims, delta = gtsam.Values(), [], []
            for k in keys:
                if gtsam.Symbol(k).chr() in _POSE_LETTERS:
                    p = lp.atPose3(k)
                    point.insert(k, p)
                    delta.append(p.localCoordinates(est.atPose3(k)))
                else:
                    v = np.asarray(lp.atVector(k))
                    point.insert(k, v)
                    delta.append(np.asarray(est.atVector(k)) - v)
                dims.append(len(delta[-1]))
            delta = np.concatenate(delta)
            g = info @ delta
            graph.add(gtsam.LinearContainerFactor(hessian_factor(keys, dims, info, g, float(delta @ g)), point))
            values.insert(point)
        self.isam = new_isam()
        self.update(graph, values)
        self.counter["restarts"] += 1
        return est


__all__ = ["Smoother", "new_isam"]

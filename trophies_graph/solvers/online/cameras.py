"""The cameras of the stream: the sets new frames use, and the periodic camera step.

With cameras "variable" the C static cameras are iSAM2 variables in a component of their own
(rig prior + camera steps), never in a frame's clique: each frame's keypoint block treats the
current camera estimate as constants and adds its camera information, its body marginalised
(Schur complement of the frame's own terms), to an accumulator; every ``camera_every`` frames a
camera step folds it into iSAM2 as one HessianFactor on the C camera keys and the new estimate
becomes the constants of the following frames (past frames keep the cameras they were
linearised with). With "frozen" the warm-up's cameras stay constants. Poses ``w_T_c`` (C,4,4).
"""

from __future__ import annotations

import gtsam
import numpy as np

from trophies_graph import keys as K
from trophies_graph.solvers.online.frames import hessian_factor


class CameraTrack:
    """``sets``: the camera estimates so far (index = camera step; frames record which they used);
    ``keys``: the C camera keys when the cameras are variables, else None."""

    def __init__(self, C: int, variable: bool):
        self.C = C
        self.keys = [K.camera(i) for i in range(C)] if variable else None
        self.sets: list[np.ndarray] = []
        self.info = None          # accumulated (S, s, f) since the last step
        self.step_at = 0          # frame of the last step

    @property
    def current(self) -> np.ndarray:
        return self.sets[-1]

    @property
    def index(self) -> int:
        """Index of the current set (what a frame linearised now records)."""
        return len(self.sets) - 1

    def start(self, cams: np.ndarray, measured, sigmas, graph, values) -> None:
        """The first set (the warm-up's cameras); variables with the source's prior when variable
        (``measured`` None: up to scale, the world's Sim(3) factors tie them, :mod:`.world`)."""
        self.sets = [np.ascontiguousarray(cams)]
        if self.keys is None:
            return
        for i, k in enumerate(self.keys):
            values.insert(k, gtsam.Pose3(cams[i]))
        if measured is None:
            return
        s_rot, s_tr = sigmas
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([s_rot] * 3 + [s_tr] * 3))
        for i, k in enumerate(self.keys):
            graph.add(gtsam.PriorFactorPose3(k, gtsam.Pose3(measured[i]), noise))

    def add(self, info) -> None:
        """Accumulate one frame's camera information (S, s, f) (None: nothing)."""
        if info is None:
            return
        if self.info is None:
            self.info = [info[0], info[1], info[2]]
        else:
            self.info[0] += info[0]
            self.info[1] += info[1]
            self.info[2] += info[2]

    def step(self, smoother, t: int, force: bool = False, extra=None) -> bool:
        """Fold the information accumulated since the last step into the camera variables (one
        HessianFactor on the C camera keys, linearised at the cameras the frames used) and take
        their new estimate as the next set. ``extra`` = (keys, dims, point, factors): the other
        global variables whose information follows the cameras' in the accumulated (S, s, f)
        (shapes, floor: :class:`.world.GlobalVariables`), at the values ``point``, and factors
        of theirs for the same update. Returns whether a step was taken."""
        self.step_at = t
        if self.info is None and not force:
            return False
        keys = list(self.keys or [])
        dims = [6] * len(keys)
        point = gtsam.Values()
        for i, k in enumerate(keys):
            point.insert(k, gtsam.Pose3(self.sets[-1][i]))
        graph = gtsam.NonlinearFactorGraph()
        if extra is not None:
            keys, dims = keys + list(extra[0]), dims + list(extra[1])
            point.insert(extra[2])
            graph.push_back(extra[3])
        if self.info is not None:
            S, s, f = self.info
            graph.add(gtsam.LinearContainerFactor(hessian_factor(keys, dims, S, s, f), point))
        self.info = None
        smoother.update(graph, gtsam.Values())
        if self.keys is not None:
            cams = np.stack([smoother.isam.calculateEstimatePose3(k).matrix() for k in self.keys])
            self.sets.append(np.ascontiguousarray(cams))
        return True


__all__ = ["CameraTrack"]

"""Settings of the online estimator and what it returns per frame.

The measured choices behind the defaults are in ``docs/ONLINE.md``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from trophies_graph.config import ProblemConfig
from trophies_graph.errors import InputError

#: iSAM2 back-substitution threshold: halves the newest estimate's cost against 0.001.
WILDFIRE_THRESHOLD = 0.01
#: The pre-fit's keypoint loss (does not vanish far out, unlike Geman–McClure).
PREFIT_LOSS = "huber"
REINIT_ITERATIONS = 8
ENTRY_ITERATIONS = 10
#: Online θ prior: a random walk with σ = this × the batch's second-difference σ.
THETA_STEP_SCALE = 7.0
#: A "good" frame of a person: ≥ 2 views with this many detected keypoints.
MIN_VIEW_KEYPOINTS = 6


@dataclass
class OnlineConfig:
    """Online estimator settings.

    - ``problem``: the model (σ, loss, priors, camera source) shared with the batch graph;
    - ``warmup`` frames solved in batch (``warmup_iterations`` LM iterations at most);
    - ``cameras`` after warm-up: "variable" (re-estimated every ``camera_every`` frames from
      every frame's keypoints, :mod:`.cameras`) or "frozen" (the warm-up's, constants); moving
      cameras are always variable (one pose per frame, :mod:`.moving`);
    - ``shapes``: "variable" (every person's β re-estimated with the cameras' step, with the
      body regressor's β prior over every view so far; up to scale the floor and the world's
      Sim(3) too) or "frozen" (β fixed after a person's warm-up or entry solve; always so with
      moving cameras);
    - ``reinit_px``: when the prediction's median reprojection error exceeds it (pixels; normal
      frames measured ≤ 9 px) and ≥ 2 views see ≥ 6 keypoints, the frame is first re-fitted to
      its own detections (0 disables): after a gap the coasting prediction is so far off that the
      robust loss would reject every detection;
    - ``entry_frames``: a person not yet tracked is initialised once it has this many good frames
      (≥ 2 views with ≥ 6 keypoints) within the last 3 × ``entry_frames`` frames;
    - ``lost_frames``: a tracked person undetected for more than this many frames is dropped
      (its coasted frames are marked absent); it re-enters like a new person, shape kept;
    - ``check_ratio``: the self-check warns when the median reprojection of the last
      ``check_frames`` frames exceeds this × the warm-up window's (pixels at each frame's
      linearisation point);
    - ``window`` (frames): every ``window`` frames iSAM2 restarts from the exact marginal of the
      variables the next frames connect to (bounded iSAM2 tree, flat cost; older frames keep
      their values at the restart); None keeps one tree for the whole stream.
    """

    problem: ProblemConfig = field(default_factory=ProblemConfig)
    warmup: int = 30
    warmup_iterations: int = 30
    cameras: str = "variable"
    shapes: str = "variable"
    camera_every: int = 10
    window: int | None = 200
    reinit_px: float = 15.0
    entry_frames: int = 10
    lost_frames: int = 15
    check_ratio: float = 2.0
    check_frames: int = 30

    def __post_init__(self):
        if not isinstance(self.problem, ProblemConfig):
            raise InputError(f"online config problem: a ProblemConfig, got {type(self.problem).__name__}")
        for name in ("cameras", "shapes"):
            if getattr(self, name) not in ("frozen", "variable"):
                raise InputError(f"online config {name}: 'frozen' or 'variable', got {getattr(self, name)!r}")
        for name, low in (("warmup", 3), ("warmup_iterations", 1), ("camera_every", 1), ("entry_frames", 3),
                          ("lost_frames", 1), ("check_frames", 1)):
            _integer(name, getattr(self, name), low)
        if self.window is not None:
            _integer("window", self.window, 3, " (or None)")
        if isinstance(self.check_ratio, bool) or not isinstance(self.check_ratio, (int, float)) \
                or not np.isfinite(self.check_ratio) or self.check_ratio <= 1:
            raise InputError(f"online config check_ratio: a number > 1, got {self.check_ratio!r}")
        if isinstance(self.reinit_px, bool) or not isinstance(self.reinit_px, (int, float)) \
                or not np.isfinite(self.reinit_px) or self.reinit_px < 0:
            raise InputError(f"online config reinit_px: a number ≥ 0 (pixels; 0 disables), got {self.reinit_px!r}")

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["problem"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d["problem"].items()}
        return d

    @classmethod
    def from_json(cls, d: dict) -> "OnlineConfig":
        d = dict(d)
        p = {k: (np.asarray(v, dtype=np.float64) if isinstance(v, list) else v) for k, v in d.pop("problem").items()}
        return cls(problem=ProblemConfig(**p), **d)


def _integer(name: str, value, low: int, extra: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise InputError(f"online config {name}: an integer ≥ {low}{extra}, got {value!r}")


@dataclass
class FrameEstimate:
    """The estimate of frame ``t`` right after its update: ``w_T_root`` (H,4,4), ``theta``
    (H,69) rad, ``joints`` (H,J,3) world metres, ``present`` (H,) bool (NaN rows for people not
    tracked in this frame); ``accepted`` False for a rejected frame (the latest accepted frame's
    estimate is returned); ``update_ms`` wall time of the call; ``w_T_c`` (C,4,4) the frame's
    cameras with moving cameras (None for a static rig: ``OnlineEstimator.frozen_cameras``)."""

    t: int
    w_T_root: np.ndarray
    theta: np.ndarray
    joints: np.ndarray
    present: np.ndarray
    accepted: bool = True
    update_ms: float = 0.0
    w_T_c: np.ndarray | None = None


__all__ = ["ENTRY_ITERATIONS", "FrameEstimate", "MIN_VIEW_KEYPOINTS", "OnlineConfig", "PREFIT_LOSS",
           "REINIT_ITERATIONS", "THETA_STEP_SCALE", "WILDFIRE_THRESHOLD"]

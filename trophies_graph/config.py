"""What the estimator contains: :class:`ProblemConfig`, checked where it is made.

One configuration describes the model for every stage that reads it — the initialisation (which
camera source, whether static cameras are first made consistent with the people, IMU gravity,
the contact threshold), the factor groups of the graph (σ's, losses, priors, switches) and the
online estimator's per-frame factors. Units: pixels, metres, radians; smoothness σ per frame².
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from factors.robust import LOSSES
from trophies_graph.body.model import N_THETA
from trophies_graph.body.priors import theta_sigmas, theta_smoothing_sigmas
from trophies_graph.errors import InputError

CAMERA_MODES = ("variable", "frozen")
DEPTH_SCALES = ("global", "per_frame")


@dataclass
class ProblemConfig:
    """What the graph contains (each factor group switchable). Units: pixels, metres, radians
    (per frame² for the smoothness σ). Every σ must be positive; names must be known."""

    temporal: bool = True
    contact: bool = True               # planted feet do not slide (session contact probabilities)
    contact_sigma: float = 0.005       # m/frame
    contact_threshold: float = 0.5
    per_frame: bool = False            # frames independent: own shape, cameras frozen at the initial ones, no temporal
    cameras: str = "variable"          # "variable" | "frozen"
    camera_source: str | None = None    # session pose source; None: the session's own (init.cameras.resolve_source)
    # static metric cameras made consistent with the people before the bodies are initialised (a
    # small bundle adjustment under the source's stated σ); None: when the cameras are variables and
    # there are ≥ 2 of them — "frozen" keeps the given calibration exactly
    refine_cameras: bool | None = None
    sigma_px: float = 2.0
    loss: str = "geman_mcclure"
    loss_c: float = 3.0                # in units of σ_px (whitened)
    smooth_root_rot: float = 0.005
    smooth_root_trans: float = 0.005   # m/frame²; much tighter and the prior pulls the scale down
    smooth_theta: np.ndarray = field(default_factory=theta_smoothing_sigmas)
    shape_sigma: float = 1.0
    root_prior_rot: float = 0.5
    root_prior_trans: float = 0.5
    joint_limits: bool = True
    body_prior: bool = True            # θ prior from the session's body regressor (body_init)
    theta_sigmas: np.ndarray = field(default_factory=theta_sigmas)
    # alignment stage (cameras from an up-to-scale source; see graph.world)
    gravity: bool = True               # IMU attitude factors, floor normal tied to up
    scene: bool = True                 # scene points + depth factors (session depth sources)
    plane: bool = True                 # floor plane: sole contact, penetration
    depth_scale: str = "global"        # metric depth: one scale per source (video) | "per_frame"
    scene_sigma_px: float = 12.0       # patch mean pixel vs the point's projection
    scene_sigma_depth: float = 0.03    # relative depth error of a patch (a patch is not a point)
    unknown_scale_sigma: float = 1.0   # log-scale prior of unknown-scale views (pointmaps)
    floor_normal_sigma: float = 0.005  # rad: floor normal vs up
    plane_contact_sigma: float = 0.01  # m: sole keypoint height when in contact
    penetration_sigma: float = 0.005   # m
    trajectory_step: float = 0.1      # SLAM relative-pose σ ÷ its stated per-pose σ
    head_camera: bool = True           # a worn camera tied to its wearer's head (one offset each)
    head_camera_sigma_rot: float = 0.02   # rad: the headset's wobble about its fixed offset
    head_camera_sigma_trans: float = 0.01  # m
    gauge_sigma_rot: float = 0.3       # weak prior on the camera source's Sim(3) (the gauge)
    gauge_sigma_trans: float = 1.0
    gauge_sigma_logs: float = 1.0

    def __post_init__(self):
        _check_choice("cameras", self.cameras, CAMERA_MODES)
        _check_choice("depth_scale", self.depth_scale, DEPTH_SCALES)
        _check_choice("loss", self.loss, LOSSES)
        if self.camera_source is not None and (not isinstance(self.camera_source, str) or not self.camera_source):
            raise InputError(f"config camera_source: a pose source name or None, got {self.camera_source!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in ("bool", "bool | None") and not (isinstance(v, (bool, np.bool_)) or
                                                          (v is None and f.type == "bool | None")):
                raise InputError(f"config {f.name}: expected true or false, got {v!r}")
            if f.type == "float":
                positive = f.name != "contact_threshold"
                _check_number(f.name, v, positive)
        if not 0.0 <= self.contact_threshold <= 1.0:
            raise InputError(f"config contact_threshold: a probability in [0, 1], got {self.contact_threshold!r}")
        for name, shapes in (("smooth_theta", ((), (N_THETA,))), ("theta_sigmas", ((N_THETA,),))):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape not in shapes or not (np.isfinite(a).all() and (a > 0).all()):
                raise InputError(f"config {name}: positive σ's, {' or '.join(str(s[0]) if s else '1' for s in shapes)} "
                                 f"(per θ entry), got shape {a.shape}")
        if self.per_frame:
            self.temporal = False
            self.contact = False
            self.cameras = "frozen"

    def refines_cameras(self, n_cameras: int) -> bool:
        """Whether the initialisation first makes static metric cameras consistent with the people
        (by default when the cameras are variables, and for ``per_frame``, which holds the initial
        cameras: the same cameras as the joint solve starts from)."""
        if self.refine_cameras is None:
            return (self.cameras == "variable" or self.per_frame) and n_cameras >= 2
        return bool(self.refine_cameras) and n_cameras >= 2


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise InputError(f"config {name}: one of {', '.join(map(repr, choices))}, got {value!r}")


def _check_number(name: str, value, positive: bool) -> None:
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
    if not ok or not math.isfinite(float(value)) or (positive and float(value) <= 0):
        want = "a positive number" if positive else "a finite number"
        raise InputError(f"config {name}: {want}, got {value!r}")


__all__ = ["CAMERA_MODES", "DEPTH_SCALES", "ProblemConfig"]

"""What the initialisation hands to the problem builder: typed records, plain numpy.

:class:`Initialization` = the cameras (:class:`CameraInit`: initial poses, and for metric
cameras the measured poses with their stated σ that the graph's camera prior is centred on), one
:class:`PersonInit` per session person (index h = the session's person axis), and, when the
cameras came from an up-to-scale source, the alignment stage's world
(:class:`~trophies_graph.init.world.World`). World frame z up, metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from trophies_graph.body.estimation import EstimationBody
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.estimate import Estimate, PersonTrack

#: Per-frame source labels of :class:`PersonInit`, in order of preference.
SOURCES: tuple[str, ...] = ("triangulated", "body_init", "interpolated", "none")


@dataclass
class PersonInit:
    """Initial body of one person over all T frames (world frame, metres, radians).

    - ``w_T_root`` (T,4,4), ``theta`` (T,69), ``betas`` (B,): the initial values (never NaN);
    - ``points`` (T,K,3) triangulated keypoints (NaN where none), ``point_weights`` (T,K),
      ``inliers`` (C,T,K) observations consistent with the triangulation;
    - ``source`` (T,) per-frame label: "triangulated" (IK fit to triangulated keypoints),
      "body_init" (the session's per-view body estimate, refined against that view's keypoints
      when it has enough), "interpolated" (between good frames), "none" (no information: the
      nearest good frame held, before the first or after the last good frame);
    - ``view`` (T,) camera index the body_init frames came from (−1 elsewhere);
    - ``refined`` (T,) bool: body_init / interpolated frames refined against one view's 2D
      keypoints (root and θ, β fixed);
    - ``w_T_c``: the cameras the bodies were fitted in, (C,4,4) or (T,C,4,4);
    - ``summary``: counts per source, triangulation and fit statistics, timings (s), and the
      camera corrections when the cameras were refined (``cameras_refined``).
    """

    person_id: str
    w_T_root: np.ndarray
    theta: np.ndarray
    betas: np.ndarray
    points: np.ndarray
    point_weights: np.ndarray
    inliers: np.ndarray
    source: np.ndarray
    view: np.ndarray
    refined: np.ndarray
    w_T_c: np.ndarray
    summary: dict = field(default_factory=dict)

    @property
    def present(self) -> np.ndarray:
        """(T,) bool: frames with some measurement behind the value (source ≠ "none")."""
        return self.source != "none"


@dataclass
class CameraInit:
    """Initial cameras of a session (world frame, metres, radians).

    - ``w_T_c`` (C,4,4) static metric cameras, or (T,C,4,4) per frame (the alignment stage);
    - ``prior`` (C,4,4): the measured poses the graph's camera prior is centred on, with
      ``sigmas`` (σ_rot rad, σ_trans m); None when the cameras come from an up-to-scale source
      (the Sim(3) factors of the world tie them to their source instead);
    - ``source``: the session pose source they come from; ``refined``: whether ``w_T_c`` was made
      consistent with the people (else ``w_T_c`` is the measured poses).
    """

    w_T_c: np.ndarray
    prior: np.ndarray | None
    sigmas: tuple[float, float] | None
    source: str
    refined: bool = False


@dataclass
class Initialization:
    """Cameras, people and (uncalibrated setting) the world, as the problem builder takes them.

    ``body``: the body the people's shapes belong to and the graph estimates (the model given
    to the initialisation, or for an estimation body with offsets the measurements do not ask
    for, that body without them; None: the model given); ``model_error``: the graph's
    model-error terms (:class:`~trophies_graph.init.model_error.ModelErrorPlan`; None: none)."""

    cameras: CameraInit
    people: list[PersonInit]
    world: object | None = None          # trophies_graph.init.world.World or None
    info: dict = field(default_factory=dict)
    body: object | None = None
    model_error: object | None = None

    @property
    def up_to_scale(self) -> bool:
        return self.world is not None

    def estimate(self, session, model) -> Estimate:
        """What the front-ends and the initialisation give before any optimisation, as an Estimate:
        the initial cameras (uncalibrated: the front-end's own poses through the closed-form
        similarity, ``World.w_T_c_frontend``), the bodies as initialised, the initial floor."""
        T = session.n_frames
        w_T_c = self.world.w_T_c_frontend if self.world is not None else np.asarray(self.cameras.w_T_c)
        cams = w_T_c if w_T_c.ndim == 4 else np.repeat(w_T_c[None], T, axis=0)
        people = []
        body = self.body or model
        for h, p in enumerate(self.people):
            joints = forward_kinematics(body, p.w_T_root, p.theta, p.betas).joints
            present = np.isfinite(session.uv[:, :, h, :, 0]).any(axis=(0, 2))
            betas = body.model_betas(p.betas) if isinstance(body, EstimationBody) else p.betas
            people.append(PersonTrack(p.person_id, body.name, p.w_T_root, p.theta, betas, joints, present))
        times = session.times if session.times is not None else np.arange(T, dtype=float)
        floor = None
        if self.world is not None and self.world.floor is not None:
            floor = np.r_[self.world.floor[0], self.world.floor[1]]
        return Estimate(session.camera_names, cams, np.asarray(session.static, bool), people,
                        np.asarray(times, dtype=float), floor=floor)


__all__ = ["CameraInit", "Initialization", "PersonInit", "SOURCES"]

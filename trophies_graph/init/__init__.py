"""The initialisation layer: from a session to cameras, people and world the graph starts from.

One entry, :func:`initialize` ``(session, model, config) -> Initialization``, and its stages, each
a module with typed input and output:

- :mod:`.cameras` — camera sources: the session's pose source (metric with stated σ, or up to
  scale), poses per frame for moving cameras;
- :mod:`.triangulation` — robust multi-view triangulation; static cameras made consistent with
  the people;
- :mod:`.bodyfit` — inverse kinematics of the body model to triangulated keypoints;
- :mod:`.people` — one :class:`PersonInit` per person: triangulated frames, per-view body
  estimates, interpolation, single-view refinement;
- :mod:`.association` — which detection is which person (multi-view geometry, time);
- :mod:`.selfcal` — cameras from people (poses up to a similarity);
- :mod:`.world` (with :mod:`.floor`, :mod:`.scene`) — one metric, gravity-aligned world from the
  people: gravity, floor, bone scale, metric depth; the uncalibrated setting's alignment stage.

Batch solves, the online warm-up and entries, the video pipeline and self-calibration all start
here. World frame z up, metres, radians, pixels.
"""

from __future__ import annotations

import numpy as np

from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.model import BodyModel
from trophies_graph.config import ProblemConfig
from trophies_graph.errors import InputError
from trophies_graph.init.cameras import is_up_to_scale, metric_cameras, resolve_source
from trophies_graph.init.model_error import ModelErrorPlan, plain_body, plan_model_error
from trophies_graph.init.people import initialize_people, usable_people
from trophies_graph.init.result import SOURCES, CameraInit, Initialization, PersonInit
from trophies_graph.init.world import World, initialize_world
from trophies_graph.session import Session


def initialize(session: Session, model: BodyModel, config: ProblemConfig | None = None, *,
               cameras: np.ndarray | None = None) -> Initialization:
    """Initial cameras, people and (uncalibrated) world of ``session`` for ``model``.

    ``config`` (:class:`~trophies_graph.config.ProblemConfig`) says which pose source
    (``camera_source``; None: the session's own), whether static metric cameras are first made
    consistent with the people (``refine_cameras``), whether IMU gravity is used (``gravity``) and
    the contact threshold. An up-to-scale source runs the alignment stage
    (:func:`~trophies_graph.init.world.initialize_world`). ``cameras`` (C,4,4) or (T,C,4,4):
    given constant cameras (no prior, no refinement) — the people are fitted in them.
    """
    if not isinstance(session, Session):
        raise InputError(f"session: expected a trophies_graph Session, got {type(session).__name__}")
    if not isinstance(model, BodyModel):
        raise InputError(f"body model: expected a BodyModel, got {type(model).__name__}")
    config = config or ProblemConfig()
    _, refused = usable_people(session)
    if refused:
        raise InputError("; ".join(f"person {pid!r}: {why}" for pid, why in refused.items())
                         + (" — nobody in the take can be reconstructed" if len(refused) == session.n_people else
                            " — leave them out (session.subset(people=...)); solve does so itself"))
    plain = plain_body(model)  # the people are first fitted without keypoint offsets (init.model_error)
    if cameras is not None:
        people = initialize_people(session, plain, cameras)
        body, people, plan = plan_model_error(session, model, plain, people, config)
        return Initialization(CameraInit(np.asarray(cameras, dtype=np.float64), None, None, "given"), people,
                              body=body, model_error=plan)
    source = resolve_source(session.cameras, config.camera_source)
    if is_up_to_scale(session.cameras, source):
        world = initialize_world(session, plain, source, use_imu=config.gravity,
                                 contact_threshold=config.contact_threshold)
        body, people, plan = plan_model_error(session, model, plain, world.people, config, metric=False)
        world.people = people
        return Initialization(CameraInit(world.w_T_c, None, None, source), people, world, body=body,
                              model_error=plan)
    measured, sigmas = metric_cameras(session.cameras, source, session.n_frames)
    refine = measured.ndim == 3 and config.refines_cameras(session.n_cameras)
    people = initialize_people(session, plain, measured, refine_cameras=refine, camera_sigmas=sigmas)
    w_T_c = np.asarray(people[0].w_T_c) if people else measured
    body, people, plan = plan_model_error(session, model, plain, people, config)
    return Initialization(CameraInit(w_T_c, measured, sigmas, source, refine), people, body=body,
                          model_error=plan)


def initial_estimate(session: Session, model: BodyModel | None = None, config: ProblemConfig | None = None):
    """The :class:`~trophies_graph.estimate.Estimate` before any optimisation (the built-in body
    by default): :meth:`Initialization.estimate` of :func:`initialize`."""
    model = model or BuiltinBody()
    return initialize(session, model, config).estimate(session, model)


__all__ = ["SOURCES", "CameraInit", "Initialization", "ModelErrorPlan", "PersonInit", "World", "initial_estimate",
           "initialize",
           "initialize_people", "initialize_world", "usable_people"]

"""Front-end adapters: the outputs of learned front-ends, as they come, → one :class:`Session`.

No model runs here and nothing is downloaded; each module reads one family's native outputs
(torch tensors on any device, numpy arrays, or the files the projects write) and returns
session records with our frames and units. Every bad input raises
:class:`~trophies_graph.frontends._common.FrontendError` (an ``InputError``) naming the
front-end, the field and the fix.

========================= ================================= =====================================
module                    front-ends                        gives
========================= ================================= =====================================
:mod:`.keypoints`         ViTPose, RTMPose/mmpose, OpenPose  :class:`Keypoints2D` (uv, conf)
                          AlphaPose, COCO results
:mod:`.images`            per-image files                    image → frame index
:mod:`.bodies`            HMR2.0/4D-Humans, TRAM, GVHMR      :class:`BodyViews` → ``BodyInit``
:mod:`.pointmaps`         DUSt3R, MASt3R, MonST3R, CUT3R     :class:`Pointmaps` (poses, pointmaps)
:mod:`.trajectory`        DROID-SLAM, DPVO, TUM, KITTI       :class:`Trajectory` (CameraPoses)
:mod:`.depth`             ZoeDepth, Depth-Anything metric    ``DepthSource(kind="depth")``
:mod:`.masks`             Grounded-SAM-2, SAM 2, DEVA        :class:`Segmentation` → ``PersonMasks``
:mod:`.imu`               Aria, phone apps, EuRoC CSVs       :class:`Gravity` (camera frame)
========================= ================================= =====================================

:func:`from_frontends` assembles them with the cameras.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping, Sequence

import numpy as np

from trophies_graph.camera import Intrinsics
from trophies_graph.frontends._common import FrontendError
from trophies_graph.frontends.bodies import BodyViews, body_views, crop_to_full_translation
from trophies_graph.frontends.depth import read_depth, resize_to_image
from trophies_graph.frontends.imu import Gravity, read_gravity
from trophies_graph.frontends.keypoints import DEFAULT_TARGET, NATIVE_LAYOUTS, Keypoints2D, read_keypoints
from trophies_graph.frontends.masks import Segmentation, check_identities, read_masks
from trophies_graph.frontends.pointmaps import Pointmaps, dust3r_affine, read_pointmaps
from trophies_graph.frontends.trajectory import Trajectory, read_trajectory
from trophies_graph.session import CameraInfo, CameraPoses, DepthSource, Session

__all__ = [
    "FrontendError", "from_frontends", "Keypoints2D", "read_keypoints", "NATIVE_LAYOUTS", "DEFAULT_TARGET",
    "BodyViews", "body_views", "crop_to_full_translation", "Pointmaps", "read_pointmaps", "dust3r_affine",
    "Trajectory", "read_trajectory", "read_depth", "resize_to_image", "Segmentation", "read_masks",
    "check_identities", "Gravity", "read_gravity",
]


def _as_list(x, kind):
    if x is None:
        return []
    if isinstance(x, kind):
        return [x]
    return list(x)


def _camera_infos(cameras):
    """CameraInfo records from CameraInfo / Calibration / {name: Intrinsics} / [(name, Intrinsics)]."""
    if hasattr(cameras, "names") and hasattr(cameras, "intrinsics") and hasattr(cameras, "w_T_c"):  # io.Calibration
        return [CameraInfo(n, k, True, (CameraPoses("rig", T, 1.0 * np.pi / 180, 0.02),))
                for n, k, T in zip(cameras.names, cameras.intrinsics, cameras.w_T_c)]
    if isinstance(cameras, Mapping):
        cameras = list(cameras.items())
    out = []
    for i, c in enumerate(cameras):
        if isinstance(c, CameraInfo):
            out.append(c)
        elif isinstance(c, tuple) and len(c) == 2 and isinstance(c[1], Intrinsics):
            out.append(CameraInfo(str(c[0]), c[1], True))
        else:
            raise FrontendError("session", f"cameras[{i}]", f"unsupported camera {type(c).__name__}",
                                "pass CameraInfo records, an io Calibration, or {name: Intrinsics}")
    if not out:
        raise FrontendError("session", "cameras", "no cameras", "pass the session's cameras")
    return out


def _pose_sources(names: list, T: int, pointmaps, trajectories, depth, use_pointmap_intrinsics: bool):
    """Pose, depth and intrinsics records of the pointmaps and trajectories → ``(extra_poses,
    new_intr, depth_recs)``: camera → [(front-end, CameraPoses)], camera → reconstruction
    Intrinsics (only with ``use_pointmap_intrinsics``), and the DepthSource records (``depth``
    first, then the pointmaps'). A trajectory without ``frames`` has one pose per frame (T)."""
    extra_poses: dict[str, list] = {n: [] for n in names}
    new_intr: dict[str, Intrinsics] = {}
    depth_recs = _as_list(depth, DepthSource)
    for pm in _as_list(pointmaps, Pointmaps):
        for cam, rec in pm.poses.items():
            if cam not in extra_poses:
                raise FrontendError(pm.frontend, "views", f"camera {cam!r} is not a session camera ({names})",
                                    "name the views with the session's camera names")
            extra_poses[cam].append((pm.frontend, rec))
        depth_recs.extend(pm.depth)
        if use_pointmap_intrinsics:
            new_intr.update(pm.intrinsics)
    for tr in _as_list(trajectories, Trajectory):
        if tr.camera not in extra_poses:
            raise FrontendError(tr.frontend, "camera", f"unknown camera {tr.camera!r} ({names})", "name a session camera")
        p = tr.poses
        if p.frames is None and len(p.w_T_c) != T:
            raise FrontendError(tr.frontend, "trajectory", f"camera {tr.camera!r}: {len(p.w_T_c)} poses for {T} frames",
                                "pass frames= (keyframe indices), timestamps= with times=, or stride= to "
                                "read_trajectory for a keyframe or strided trajectory")
        extra_poses[tr.camera].append((tr.frontend, p))
    return extra_poses, new_intr, depth_recs


def _gravity_by_camera(gravity, names: list) -> dict:
    """:class:`Gravity` records → camera name → its record (the last one of a camera wins)."""
    grav = {}
    for g in _as_list(gravity, Gravity):
        if g.camera not in names:
            raise FrontendError(g.frontend, "camera", f"unknown camera {g.camera!r} ({names})", "name a session camera")
        grav[g.camera] = g
    return grav


def _updated_infos(infos: list, extra_poses: dict, new_intr: dict, grav: dict) -> list:
    """CameraInfo records with the front-ends' pose sources (replacing a source of the same name),
    their intrinsics and gravity; a camera with a per-frame pose source becomes moving, and a
    moving camera may not take a single static pose."""
    new_infos = []
    for c in infos:
        poses = [p for p in c.poses if p.source not in {r.source for _, r in extra_poses[c.name]}]
        poses += [r for _, r in extra_poses[c.name]]
        static = c.static and not any(p.per_frame for p in poses)
        if not static:
            for fe, p in extra_poses[c.name]:
                if not p.per_frame:  # a single view of a moving camera
                    raise FrontendError(fe, "views", f"camera {c.name!r} moves but this source gives one static pose",
                                        "give the frame of the view (static=False in read_pointmaps)")
        kw = {}
        if c.name in grav:
            g = grav[c.name]
            if static and g.gravity.ndim == 2:
                raise FrontendError(g.frontend, "static", f"camera {c.name!r} is static but gravity is per frame",
                                    "read_gravity(..., static=True)")
            kw = {"gravity": g.gravity, "gravity_sigma": g.sigma}
        new_infos.append(dataclasses.replace(c, intrinsics=new_intr.get(c.name, c.intrinsics), static=static,
                                             poses=tuple(poses), **kw))
    return new_infos


def _body_init(bodies, names: list, T: int, people: tuple):
    """:class:`BodyViews` (or a list, concatenated in order) → the session's ``BodyInit``, or None."""
    views = _as_list(bodies, BodyViews)
    if not views:
        return None
    merged = views[0]
    for v in views[1:]:
        merged = merged + v
    return merged.to_body_init(names, T, people)


def _person_masks(masks, names: list, people: tuple, uv: np.ndarray, check_masks: bool) -> list:
    """:class:`Segmentation` records → ``PersonMasks`` of ``people``; with ``check_masks`` their
    identities are checked against the keypoints ``uv`` (C, T, H, K, 2) pixels."""
    person_masks = []
    for seg in _as_list(masks, Segmentation):
        if seg.camera not in names:
            raise FrontendError(seg.frontend, "camera", f"unknown camera {seg.camera!r} ({names})", "name a session camera")
        person_masks.append(seg.to_person_masks(people))
    if check_masks and person_masks:
        check_identities(person_masks, uv, names, people, frontend=_as_list(masks, Segmentation)[0].frontend)
    return person_masks


def from_frontends(cameras, *, keypoints: Keypoints2D, bodies=None, pointmaps=None, trajectories=None, depth=None,
                   masks=None, gravity=None, people: Sequence[str] | None = None, n_frames: int | None = None,
                   times=None, contact=None, info: dict | None = None, check_masks: bool = True,
                   use_pointmap_intrinsics: bool = False):
    """Assemble front-end records into a validated :class:`~trophies_graph.session.Session`.

    - ``cameras``: ``CameraInfo`` records (their poses are kept), an ``io`` ``Calibration``
      (its poses become the "rig" source, σ 1° / 2 cm), or {name: Intrinsics}; a camera becomes
      moving when a per-frame pose record arrives for it.
    - ``keypoints``: :class:`Keypoints2D` (required: the session's layout and keypoints).
    - ``bodies``: :class:`BodyViews` (or a list, concatenated) → ``body_init``.
    - ``pointmaps``: :class:`Pointmaps` (or a list): their poses join each camera's pose sources,
      their pointmaps the depth sources; ``use_pointmap_intrinsics`` replaces the cameras'
      intrinsics by the reconstruction's.
    - ``trajectories``: :class:`Trajectory` records; ``depth``: ``DepthSource`` records;
      ``masks``: :class:`Segmentation` records (identities checked against the keypoints when
      ``check_masks``); ``gravity``: :class:`Gravity` records.
    - ``people``: order of the H axis (default the keypoints'); ``n_frames`` default the
      keypoints'; ``times`` (T,) s; ``contact`` (T, H, K); ``info`` dict.
    """
    if not isinstance(keypoints, Keypoints2D):
        raise FrontendError("session", "keypoints", f"expected Keypoints2D, got {type(keypoints).__name__}",
                            "pass keypoints=read_keypoints(...): a session needs 2D keypoints")
    infos = _camera_infos(cameras)
    names = [c.name for c in infos]
    T = n_frames if n_frames is not None else keypoints.n_frames
    people = tuple(people) if people is not None else keypoints.people
    uv, conf = keypoints.reindex(names, people, T)

    extra_poses, new_intr, depth_recs = _pose_sources(names, T, pointmaps, trajectories, depth,
                                                      use_pointmap_intrinsics)
    grav = _gravity_by_camera(gravity, names)
    new_infos = _updated_infos(infos, extra_poses, new_intr, grav)
    body_init = _body_init(bodies, names, T, people)
    person_masks = _person_masks(masks, names, people, uv, check_masks)

    return Session(tuple(new_infos), people, keypoints.layout, uv, conf, times=times, masks=tuple(person_masks),
                   depth=tuple(depth_recs), body_init=body_init, contact=contact,
                   info=dict(info or {}, frontends=sorted({keypoints.frontend}
                                                          | {p.frontend for p in _as_list(pointmaps, Pointmaps)}
                                                          | {t.frontend for t in _as_list(trajectories, Trajectory)})))

"""``trophies-graph import KIND PATH... --out SESSION``: front-end files into a session folder.

A keypoint import creates a session (cameras and rig poses from ``--calibration``, a Pose2Sim /
anipose TOML) or replaces the keypoints of ``--base``; every other kind adds its records to
``--base`` (replacing a previous import of the same source) and writes ``--out`` (which may be
the base itself). Camera names: ``--camera`` (one per PATH), else the base's / calibration's
cameras in order when there is one PATH per camera, else the file stems.

=============================== ==============================================================
KIND                            PATH (one per camera unless noted)
=============================== ==============================================================
vitpose, rtmpose, mmpose,       detector JSON (mmpose / ViTPose per-frame instances, mmpose
openpose, alphapose, coco       inferencer predictions, COCO / AlphaPose results, COCO-WholeBody),
                                ``.npz`` / ``.pt`` arrays, an OpenPose JSON file, or a folder of
                                per-frame JSON files; ``--layout auto`` counts the keypoints;
                                per-image files: frames from ``--images`` (JSON list or COCO
                                annotation file) or ``--frames compact|number``
hmr2, tram, gvhmr               ``.pt`` / ``.npz`` (TRAM ``.npy`` with ``--allow-pickle``);
                                hmr2 files also hold ``frames`` and the batch's ``box_center``,
                                ``box_size``, ``img_size``
dust3r, mast3r, monst3r, cut3r  one ``.npz`` / ``.pt`` for all views, ``--views cam:frame ...``
                                (or its ``view_cameras`` / ``view_frames`` arrays)
droid                           trajectory ``.txt`` (TUM, KITTI) / ``.npy`` / ``.pth`` or a
                                reconstruction folder; ``--time-offset first`` for TUM clocks
zoedepth, depth_anything        ``.npz`` with ``depth`` (N, h, w) and ``frames`` (N,), or ``.npy``
sam2, grounded_sam2             Grounded-SAM-2 output folder or ``.npy`` label stack
imu                             ``.csv`` / ``.txt``: rows ``t x y z`` or a header naming the
                                columns (phyphox, Sensor Logger, EuRoC; ``--columns t,x,y,z``)
=============================== ==============================================================
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from trophies_graph.body.smpl import SMPLBody
from trophies_graph.errors import InputError
from trophies_graph.frontends import (
    body_views,
    from_frontends,
    read_depth,
    read_gravity,
    read_keypoints,
    read_masks,
    read_pointmaps,
    read_trajectory,
)
from trophies_graph.frontends._common import FrontendError, load_file
from trophies_graph.frontends.keypoints import Keypoints2D
from trophies_graph.frontends.masks import check_identities
from trophies_graph.io import read_calibration
from trophies_graph.session import Session

KEYPOINT_KINDS = ("vitpose", "rtmpose", "mmpose", "openpose", "alphapose", "coco")
BODY_KINDS = ("hmr2", "tram", "gvhmr")
POINTMAP_KINDS = ("dust3r", "mast3r", "monst3r", "cut3r")
KINDS = KEYPOINT_KINDS + BODY_KINDS + POINTMAP_KINDS + ("droid", "zoedepth", "depth_anything", "sam2",
                                                         "grounded_sam2", "imu")


def add_arguments(p) -> None:
    """The ``import`` subcommand's arguments (called by :mod:`trophies_graph.cli`)."""
    p.add_argument("kind", choices=KINDS)
    p.add_argument("paths", nargs="+", metavar="PATH")
    p.add_argument("--out", required=True, metavar="SESSION")
    p.add_argument("--base", metavar="SESSION", help="session to add the records to")
    p.add_argument("--calibration", metavar="TOML", help="cameras for a new session (keypoint kinds)")
    p.add_argument("--camera", action="append", help="camera name of each PATH (repeat)")
    p.add_argument("--layout", default="auto", help="detector layout, or 'auto' from the keypoint count (keypoint kinds)")
    p.add_argument("--images", metavar="JSON", help="per-image files: the images in frame order (JSON list, or a COCO "
                   "annotation file with 'images')")
    p.add_argument("--frames", default="compact", choices=["compact", "number"],
                   help="per-image files: frames = the images in sorted order, or the number in each id / name")
    p.add_argument("--max-empty-frames", type=int, default=None, help="per-image files: most frames without an image")
    p.add_argument("--columns", help="imu: time,x,y,z column names of the CSV (time may be empty)")
    p.add_argument("--time-offset", default="0", help="imu / droid: seconds subtracted from the file's timestamps, "
                   "or 'first'")
    p.add_argument("--target-layout", help="session layout (default: the detector layout's)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate of a new session (times)")
    p.add_argument("--ids", metavar="JSON", help="track / object id → person id (per camera or global)")
    p.add_argument("--person", help="person id (single-person detections, body kinds)")
    p.add_argument("--root-offset", default=None,
                   help="'zero' (our models, exports) or an SMPL model file giving J₀(β) (body kinds)")
    p.add_argument("--model", default="smpl", help="body model name stored with the body init")
    p.add_argument("--views", nargs="*", metavar="CAM:FRAME", help="view of each pointmap image")
    p.add_argument("--size", type=int, default=512, help="DUSt3R load_images size (pointmap kinds)")
    p.add_argument("--quat-order", default="xyzw", choices=["xyzw", "wxyz"])
    p.add_argument("--allow-pickle", action="store_true", help="trust pickled files (TRAM .npy)")
    p.add_argument("--c-R-imu", default="identity", help="IMU → camera rotation preset (imu)")
    p.add_argument("--convention", default="specific_force", choices=["specific_force", "gravity"])


def _names(args, cameras) -> list[str]:
    if args.camera:
        if len(args.camera) != len(args.paths):
            raise InputError(f"import: {len(args.camera)} --camera names for {len(args.paths)} paths")
        return list(args.camera)
    if cameras is not None and len(cameras) == len(args.paths):
        return list(cameras)
    return [Path(p).stem.removesuffix("_json") for p in args.paths]


def _read_json(path: str, what: str):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"import: {what} {path}: cannot read JSON ({type(exc).__name__}: {exc})") from None


def _ids(args):
    if not args.ids:
        return None
    raw = _read_json(args.ids, "--ids")

    def conv(d, where):
        out = {}
        for k, v in d.items():
            try:
                out[int(k)] = v if isinstance(v, dict) else str(v)
            except ValueError:
                raise InputError(f"import: --ids {args.ids}: {where}key {k!r} is not an integer track id") from None
        return out
    if not isinstance(raw, dict):
        raise InputError(f"import: --ids {args.ids}: expected a JSON object track id → person (or camera → that)")
    if raw and all(isinstance(v, dict) for v in raw.values()):
        return {c: conv(d, f"camera {c!r}: ") for c, d in raw.items()}
    return conv(raw, "")


def _time_offset(arg: str):
    if arg == "first":
        return "first"
    try:
        return float(arg)
    except ValueError:
        raise InputError(f"import: --time-offset {arg!r}: expected seconds or 'first'") from None


def _image_ids(args):
    if not args.images:
        return None
    raw = _read_json(args.images, "--images")
    if not isinstance(raw, (list, dict)):
        raise InputError(f"import: --images {args.images}: expected a JSON list of images or a COCO annotation file")
    return raw


def _root_offset(arg):
    if arg is None:
        return None
    if arg == "zero":
        return 0
    return SMPLBody.from_file(arg)


def run_import(args) -> str:
    """Do the import described by parsed ``args``; returns a one-line summary."""
    base = Session.load(args.base) if args.base else None
    kind = args.kind
    if kind in KEYPOINT_KINDS:
        session = _import_keypoints(args, base)
    else:
        if base is None:
            raise InputError(f"import {kind}: needs --base SESSION (a session with the cameras and keypoints)")
        session = _add_records(args, base)
    session.save(args.out)
    return (f"imported {kind} ({len(args.paths)} file{'s' * (len(args.paths) > 1)}) → {args.out}: "
            f"{session.n_cameras} cameras, {session.n_frames} frames, {session.n_people} people")


def _import_keypoints(args, base):
    if base is None and not args.calibration:
        raise InputError(f"import {args.kind}: a new session needs --calibration (cameras), or pass --base")
    if base is not None:
        cams = base.cameras
    else:
        cams = read_calibration(args.calibration)
    names = _names(args, [c.name for c in cams] if base is not None else cams.names)
    extra = {} if args.max_empty_frames is None else {"max_empty_frames": args.max_empty_frames}
    kp = read_keypoints(dict(zip(names, args.paths)), layout=args.layout, frontend=args.kind,
                        target_layout=args.target_layout, ids=_ids(args),
                        max_people=1 if (args.person or not args.ids) else None, person=args.person or "person0",
                        image_ids=_image_ids(args), frames=args.frames, allow_pickle=args.allow_pickle, **extra)
    info = {"frame_images": {c: list(v) for c, v in kp.frame_images.items()}} if kp.frame_images else {}
    if base is not None:
        uv, conf = kp.reindex(base.camera_names, base.people, base.n_frames)
        return dataclasses.replace(base, layout=kp.layout, uv=uv, conf=conf, contact=None,
                                   info=dict(base.info, **info))
    times = np.arange(kp.n_frames) / args.fps
    return from_frontends(cams, keypoints=kp, times=times, info=dict({"fps": args.fps}, **info))


def _add_records(args, base):
    kind, names = args.kind, _names(args, base.camera_names)
    intr = {c.name: c.intrinsics for c in base.cameras}
    if kind in BODY_KINDS:
        person = args.person or (base.people[0] if base.n_people == 1 else None)
        if person is None:
            raise InputError(f"import {kind}: the session has {base.n_people} people; pass --person")
        views = None
        for cam, path in zip(names, args.paths):
            out = load_file(path, kind, args.allow_pickle)
            frames = out.get("frames") if isinstance(out, dict) else None
            v = body_views(kind, out, camera=cam, person=person, frames=frames, root_offset=_root_offset(args.root_offset),
                           model=args.model, intrinsics=intr.get(cam), allow_pickle=args.allow_pickle)
            views = v if views is None else views + v
        body = views.to_body_init(base.camera_names, base.n_frames, base.people)
        return dataclasses.replace(base, body_init=body)
    if kind in POINTMAP_KINDS:
        if len(args.paths) != 1:
            raise InputError(f"import {kind}: one file holds every view; got {len(args.paths)} paths")
        out = load_file(args.paths[0], kind, args.allow_pickle)
        if args.views:
            views = [(v.rsplit(":", 1)[0], int(v.rsplit(":", 1)[1])) for v in args.views]
        elif isinstance(out, dict) and "view_cameras" in out:
            views = list(zip([str(c) for c in np.asarray(out["view_cameras"])], np.asarray(out["view_frames"]).tolist()))
        else:
            raise FrontendError(kind, "views", "which camera and frame each image is, is unknown",
                                "pass --views cam:frame ... (one per image) or store view_cameras / view_frames")
        sizes = {c: (intr[c].width, intr[c].height) for c, _ in views if c in intr}
        pm = read_pointmaps(out, views=views, frontend=kind, original_size=sizes, size=args.size)
        cams = [dataclasses.replace(c, poses=tuple(p for p in c.poses if p.source != kind)) for c in base.cameras]
        rebuilt = from_frontends(cams, keypoints=_keypoints_of(base), pointmaps=pm, depth=[
            d for d in base.depth if d.source != kind], bodies=None, times=base.times, contact=base.contact,
            info=base.info, check_masks=False)
        return dataclasses.replace(rebuilt, masks=base.masks, body_init=base.body_init)
    new = dict(depth=list(base.depth))
    cams = list(base.cameras)
    if kind == "droid":
        for cam, path in zip(names, args.paths):
            tr = read_trajectory(path, camera=cam, quat_order=args.quat_order, times=base.times, n_frames=base.n_frames,
                                 time_offset=_time_offset(args.time_offset), allow_pickle=args.allow_pickle)
            i = base.camera_names.index(cam)
            poses = tuple(p for p in cams[i].poses if p.source != "slam") + (tr.poses,)
            cams[i] = dataclasses.replace(cams[i], poses=poses, static=cams[i].static and not tr.poses.per_frame)
    elif kind in ("zoedepth", "depth_anything"):
        for cam, path in zip(names, args.paths):
            out = load_file(path, kind)
            maps, frames = (out["depth"], out["frames"]) if isinstance(out, dict) else (out, np.arange(len(out)))
            rec = read_depth(maps, camera=cam, frames=frames, frontend=kind,
                             original_size=(intr[cam].width, intr[cam].height))
            new["depth"] = [d for d in new["depth"] if (d.source, d.camera) != (rec.source, cam)] + [rec]
    elif kind in ("sam2", "grounded_sam2"):
        masks = {m.camera: m for m in base.masks}
        for cam, path in zip(names, args.paths):
            seg = read_masks(path, camera=cam, frontend=kind, ids=_ids(args),
                             original_size=(intr[cam].width, intr[cam].height))
            masks[cam] = seg.to_person_masks(base.people)
        recs = tuple(masks[c] for c in base.camera_names if c in masks)
        check_identities(recs, base.uv, base.camera_names, base.people, frontend=kind)
        return dataclasses.replace(base, masks=recs)
    elif kind == "imu":
        for cam, path in zip(names, args.paths):
            i = base.camera_names.index(cam)
            cols = None
            if args.columns:
                cols = [c.strip() or None for c in args.columns.split(",")]
            g = read_gravity(path, camera=cam, c_R_imu=args.c_R_imu, convention=args.convention,
                             static=cams[i].static, times=base.times, n_frames=base.n_frames, columns=cols,
                             time_offset=_time_offset(args.time_offset))
            cams[i] = dataclasses.replace(cams[i], gravity=g.gravity, gravity_sigma=g.sigma)
    return dataclasses.replace(base, cameras=tuple(cams), depth=tuple(new["depth"]))


def _keypoints_of(session):
    return Keypoints2D("session", session.layout, session.camera_names, session.people, session.uv, session.conf,
                       np.full(session.uv.shape[:3] + (4,), np.nan))


def run(args) -> None:
    print(run_import(args))

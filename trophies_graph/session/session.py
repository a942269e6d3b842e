"""The :class:`Session` record and its folder on disk (the package docstring,
:mod:`trophies_graph.session`, gives the fields, frames, units and the folder's layout)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from trophies_graph.body.layouts import JOINTS_LAYOUT, LAYOUTS
from trophies_graph.camera import Intrinsics
from trophies_graph.errors import InputError, SessionFieldError
from trophies_graph.folder_store import ArrayReader, Manifest, field_to_key, read_manifest, write_folder
from trophies_graph.session.fields import (
    Record,
    check_frames_in_range,
    check_name_field,
    first_index,
    float_array,
    set_field,
    shape_str,
    within,
)
from trophies_graph.session.records import (
    BODY_ARRAYS,
    BodyInit,
    CameraInfo,
    CameraPoses,
    DepthSource,
    PersonMasks,
)

FORMAT = "trophies_graph.session"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
#: Array group → file of a session folder.
_FILE_OF_GROUP = {
    "uv": "keypoints.npz", "conf": "keypoints.npz", "times": "keypoints.npz",
    "cameras": "cameras.npz", "body_init": "body_init.npz", "contact": "contact.npz",
    "masks": "masks.npz", "depth": "depth.npz",
}
_COMPRESSED = {"masks.npz"}


# ====================================================================== the session
@dataclass(frozen=True, eq=False, repr=False)
class Session(Record):
    """All measurements of one recording (C cameras, T frames, H people, K keypoints).

    - ``cameras``: :class:`CameraInfo` per camera (names unique); its order is the C axis.
    - ``people``: person ids (H,), unique; the H axis.
    - ``layout``: keypoint layout name (``trophies_graph.body.layouts.LAYOUTS`` or "joints").
    - ``uv`` (C, T, H, K, 2): keypoints in image pixels (OpenCV, distorted image), NaN = missing.
    - ``conf`` (C, T, H, K): confidence in [0, 1], 0 where missing.
    - ``times`` (T,): seconds, strictly increasing, or None.
    - ``masks``: :class:`PersonMasks`, at most one per camera.
    - ``depth``: :class:`DepthSource` records, (source, camera) unique.
    - ``body_init``: :class:`BodyInit` or None.
    - ``contact`` (T, H, K): probability that keypoint k touches the ground, in [0, 1], NaN =
      unknown; or None.
    - ``info``: JSON-able dict (stored as its JSON round trip).
    """

    cameras: tuple[CameraInfo, ...]
    people: tuple[str, ...]
    layout: str
    uv: np.ndarray
    conf: np.ndarray
    times: np.ndarray | None = None
    masks: tuple[PersonMasks, ...] = ()
    depth: tuple[DepthSource, ...] = ()
    body_init: BodyInit | None = None
    contact: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        self._check_cameras_and_people()
        self._check_keypoints()
        self._check_cameras_against_session()
        self._check_optional_records()

    def _check_cameras_and_people(self):
        cameras = (self.cameras,) if isinstance(self.cameras, CameraInfo) else tuple(self.cameras)
        if not cameras:
            raise SessionFieldError("cameras", "a session needs at least one camera")
        for i, c in enumerate(cameras):
            if not isinstance(c, CameraInfo):
                raise SessionFieldError(f"cameras[{i}]", f"expected CameraInfo, got {type(c).__name__}")
        names = [c.name for c in cameras]
        for i, n in enumerate(names):
            if names.index(n) != i:
                raise SessionFieldError(f"cameras[{i}].name", f"camera name {n!r} appears twice")
        people = (self.people,) if isinstance(self.people, str) else tuple(self.people)
        for h, p in enumerate(people):
            check_name_field(p, f"people[{h}]")
            if people.index(p) != h:
                raise SessionFieldError(f"people[{h}]", f"person id {p!r} appears twice")
        set_field(self, "cameras", cameras)
        set_field(self, "people", people)

    def _check_keypoints(self):
        C, H = len(self.cameras), len(self.people)
        if not isinstance(self.layout, str) or (self.layout != JOINTS_LAYOUT and self.layout not in LAYOUTS):
            raise SessionFieldError("layout", f"unknown keypoint layout {self.layout!r}; available: "
                                              f"{', '.join([*LAYOUTS, JOINTS_LAYOUT])}")
        K = len(LAYOUTS[self.layout]) if self.layout in LAYOUTS else None
        try:
            uv = float_array(self.uv, "uv", (C, None, H, K, 2), nan_ok=True, dims="C×T×H×K×2")
        except SessionFieldError as exc:
            if not exc.detail.startswith("expected shape"):
                raise
            k_from = f"{K} from layout {self.layout!r}" if K else f"any for layout {self.layout!r}"
            raise SessionFieldError("uv", f"{exc.detail} (C = {C} cameras, H = {H} people, K = {k_from})") from None
        T = uv.shape[1]
        K = uv.shape[3]
        if T == 0 or K == 0:
            raise SessionFieldError("uv", f"needs at least one frame and one keypoint, got shape {shape_str(uv.shape)}")
        nan = np.isnan(uv)
        missing = nan[..., 0]
        if (missing != nan[..., 1]).any():
            raise SessionFieldError("uv", f"only one coordinate NaN at (camera, frame, person, keypoint) = "
                                          f"{first_index(missing != nan[..., 1])}; a missing keypoint is NaN in u and v")
        conf = float_array(self.conf, "conf", (C, T, H, K), dims="C×T×H×K")
        if ((conf < 0) | (conf > 1)).any():
            bad = (conf < 0) | (conf > 1)
            raise SessionFieldError("conf", f"confidence {conf[bad][0]} outside [0, 1] at index {first_index(bad)}")
        if (conf[missing] != 0).any():
            raise SessionFieldError("conf", f"nonzero confidence for a missing keypoint (uv NaN) at index "
                                            f"{first_index(missing & (conf != 0))}; must be 0")
        set_field(self, "uv", uv)
        set_field(self, "conf", conf)
        if self.times is not None:
            times = float_array(self.times, "times", (T,), dims="T")
            if T > 1 and (np.diff(times) <= 0).any():
                t = int(np.argmax(np.diff(times) <= 0))
                raise SessionFieldError("times", f"not strictly increasing: times[{t}] = {float(times[t])!r}, "
                                                 f"times[{t + 1}] = {float(times[t + 1])!r}")
            set_field(self, "times", times)

    def _check_cameras_against_session(self):
        """Per-frame arrays against T, wearers against the people, shared frames' scale flags."""
        cameras, people, T = self.cameras, self.people, self.n_frames
        for i, cam in enumerate(cameras):
            for j, p in enumerate(cam.poses):
                fld = f"cameras[{i}].poses[{j}]"
                if p.per_frame and p.frames is None and len(p.w_T_c) != T:
                    raise SessionFieldError(f"{fld}.w_T_c", f"expected one pose per frame, {T}×4×4, got "
                                                            f"{shape_str(p.w_T_c.shape)} (give frames= for a partial trajectory)")
                if p.frames is not None:
                    check_frames_in_range(p.frames, T, f"{fld}.frames")
            if cam.gravity is not None and cam.gravity.ndim == 2 and len(cam.gravity) != T:
                raise SessionFieldError(f"cameras[{i}].gravity", f"expected 3 or {T}×3 (one per frame), got "
                                                                  f"{shape_str(cam.gravity.shape)}")
            if cam.worn_by is not None and cam.worn_by not in people:
                raise SessionFieldError(f"cameras[{i}].worn_by", f"unknown person {cam.worn_by!r}; people: {list(people)}")

        frame_scale: dict[str, tuple[bool, str]] = {}
        for i, cam in enumerate(cameras):
            for j, p in enumerate(cam.poses):
                prev = frame_scale.setdefault(p.frame, (p.up_to_scale, f"cameras[{i}].poses[{j}]"))
                if prev[0] != p.up_to_scale:
                    raise SessionFieldError(f"cameras[{i}].poses[{j}].up_to_scale",
                                            f"poses in frame {p.frame!r} disagree on up_to_scale with {prev[1]} "
                                            "(records sharing a frame share one alignment)")

    def _check_optional_records(self):
        names, T, H, K = self.camera_names, self.n_frames, self.n_people, self.n_keypoints
        masks = tuple(self.masks)
        seen = set()
        for m, rec in enumerate(masks):
            fld = f"masks[{m}]"
            if not isinstance(rec, PersonMasks):
                raise SessionFieldError(fld, f"expected PersonMasks, got {type(rec).__name__}")
            if rec.camera not in names:
                raise SessionFieldError(f"{fld}.camera", f"unknown camera {rec.camera!r}; cameras: {list(names)}")
            if rec.camera in seen:
                raise SessionFieldError(f"{fld}.camera", f"a second mask record for camera {rec.camera!r}")
            seen.add(rec.camera)
            check_frames_in_range(rec.frames, T, f"{fld}.frames")
            if rec.labels.size and rec.labels.max() > H:
                raise SessionFieldError(f"{fld}.labels", f"label {int(rec.labels.max())} but only {H} people "
                                                         "(label h + 1 is people[h], 0 background)")
        set_field(self, "masks", masks)

        # --- depth
        depth = tuple(self.depth)
        seen = set()
        for d, rec in enumerate(depth):
            fld = f"depth[{d}]"
            if not isinstance(rec, DepthSource):
                raise SessionFieldError(fld, f"expected DepthSource, got {type(rec).__name__}")
            if rec.camera not in names:
                raise SessionFieldError(f"{fld}.camera", f"unknown camera {rec.camera!r}; cameras: {list(names)}")
            if (rec.source, rec.camera) in seen:
                raise SessionFieldError(f"{fld}.source", f"a second record of source {rec.source!r} for "
                                                         f"camera {rec.camera!r}")
            seen.add((rec.source, rec.camera))
            check_frames_in_range(rec.frames, T, f"{fld}.frames")
        set_field(self, "depth", depth)

        if self.body_init is not None:
            if not isinstance(self.body_init, BodyInit):
                raise SessionFieldError("body_init", f"expected BodyInit, got {type(self.body_init).__name__}")
            C = self.n_cameras
            if self.body_init.c_T_root.shape[:3] != (C, T, H):
                raise SessionFieldError("body_init.c_T_root", f"expected shape C×T×H×4×4 = {C}×{T}×{H}×4×4, got "
                                                              f"{shape_str(self.body_init.c_T_root.shape)}")
        if self.contact is not None:
            contact = float_array(self.contact, "contact", (T, H, K), nan_ok=True, dims="T×H×K")
            with np.errstate(invalid="ignore"):
                bad = (contact < 0) | (contact > 1)
            if bad.any():
                raise SessionFieldError("contact", f"probability {contact[bad][0]} outside [0, 1] at index {first_index(bad)}")
            set_field(self, "contact", contact)

        if not isinstance(self.info, dict):
            raise SessionFieldError("info", f"expected a dict, got {type(self.info).__name__}")
        try:
            info = json.loads(json.dumps(self.info, allow_nan=False))
        except (TypeError, ValueError) as exc:
            raise SessionFieldError("info", f"not JSON-serialisable ({exc})") from None
        set_field(self, "info", info)

    # ------------------------------------------------------------------ accessors
    @property
    def n_cameras(self) -> int:
        return len(self.cameras)

    @property
    def n_frames(self) -> int:
        return self.uv.shape[1]

    @property
    def n_people(self) -> int:
        return len(self.people)

    @property
    def n_keypoints(self) -> int:
        return self.uv.shape[3]

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    @property
    def static(self) -> np.ndarray:
        """(C,) bool: which cameras are static."""
        return np.array([c.static for c in self.cameras], dtype=bool)

    @property
    def observed(self) -> np.ndarray:
        """(C, T, H, K) bool: keypoints with a detection."""
        return ~np.isnan(self.uv[..., 0])

    @property
    def keypoint_names(self) -> tuple[str, ...] | None:
        """Canonical names of the layout's keypoints (None for "joints": the model's joints)."""
        return LAYOUTS.get(self.layout)

    def camera(self, name: str) -> CameraInfo:
        return self.cameras[self.camera_index(name)]

    def camera_index(self, name: str) -> int:
        for i, c in enumerate(self.cameras):
            if c.name == name:
                return i
        raise InputError(f"no camera {name!r}; cameras: {list(self.camera_names)}")

    def person_index(self, person_id: str) -> int:
        try:
            return self.people.index(person_id)
        except ValueError:
            raise InputError(f"no person {person_id!r}; people: {list(self.people)}") from None

    def masks_for(self, camera: str) -> PersonMasks | None:
        return next((m for m in self.masks if m.camera == camera), None)

    def depth_for(self, camera: str, source: str | None = None) -> tuple[DepthSource, ...]:
        return tuple(d for d in self.depth if d.camera == camera and (source is None or d.source == source))

    def __repr__(self):
        opt = [n for n in ("times", "body_init", "contact") if getattr(self, n) is not None]
        opt += [f"masks×{len(self.masks)}"] if self.masks else []
        opt += [f"depth×{len(self.depth)}"] if self.depth else []
        return (f"Session(C={self.n_cameras}, T={self.n_frames}, H={self.n_people}, K={self.n_keypoints}, "
                f"layout={self.layout!r}, cameras={list(self.camera_names)}, people={list(self.people)}"
                + (f", with {', '.join(opt)}" if opt else "") + ")")

    # ------------------------------------------------------------------ subsets
    def subset(self, frames=None, cameras=None, people=None) -> "Session":
        """A new session restricted to ``frames`` (slice, increasing indices or (T,) bool mask),
        ``cameras`` (names or indices, in the order given) and ``people`` (ids or indices, in the
        order given; may be empty); None keeps all. Frame-indexed records are re-indexed; records
        left without frames are dropped; masks are relabelled; a camera whose wearer is dropped
        gets ``worn_by=None``."""
        T = self.n_frames
        fidx = self._select_frames(frames)
        cidx = _select(cameras, self.camera_names, "camera", allow_empty=False)
        hidx = _select(people, self.people, "person", allow_empty=True)
        new_t = np.full(T, -1, dtype=np.int64)
        new_t[fidx] = np.arange(len(fidx))
        people_new = tuple(self.people[h] for h in hidx)

        def reframe(frames_old):
            """(keep mask over frames_old, new frame indices)."""
            keep = new_t[frames_old] >= 0
            return keep, new_t[frames_old[keep]]

        cams = []
        for i in cidx:
            cam = self.cameras[i]
            poses = []
            for p in cam.poses:
                if not p.per_frame:
                    poses.append(p)
                elif p.frames is None:
                    poses.append(dataclasses.replace(p, w_T_c=p.w_T_c[fidx]))
                else:
                    keep, fr = reframe(p.frames)
                    if keep.any():
                        poses.append(dataclasses.replace(p, w_T_c=p.w_T_c[keep], frames=fr))
            gravity = cam.gravity[fidx] if cam.gravity is not None and cam.gravity.ndim == 2 else cam.gravity
            worn_by = cam.worn_by if cam.worn_by in people_new else None
            cams.append(dataclasses.replace(cam, poses=tuple(poses), gravity=gravity, worn_by=worn_by))
        cam_names = {c.name for c in cams}

        lut = np.zeros(256, dtype=np.uint8)
        lut[np.asarray(hidx, dtype=np.int64) + 1] = np.arange(1, len(hidx) + 1, dtype=np.uint8)
        masks = []
        for m in self.masks:
            if m.camera in cam_names:
                keep, fr = reframe(m.frames)
                if keep.any():
                    masks.append(dataclasses.replace(m, frames=fr, labels=lut[m.labels[keep]]))
        depth = []
        for d in self.depth:
            if d.camera in cam_names:
                keep, fr = reframe(d.frames)
                if keep.any():
                    depth.append(dataclasses.replace(d, frames=fr, values=d.values[keep], conf=d.conf[keep]))

        ix = np.ix_(cidx, fidx, hidx)
        return Session(
            cameras=tuple(cams), people=people_new, layout=self.layout,
            uv=self.uv[ix], conf=self.conf[ix],
            times=None if self.times is None else self.times[fidx],
            masks=tuple(masks), depth=tuple(depth),
            body_init=None if self.body_init is None else self.body_init.index(cidx, fidx, hidx),
            contact=None if self.contact is None else self.contact[np.ix_(fidx, hidx)],
            info=self.info,
        )

    def _select_frames(self, frames) -> np.ndarray:
        T = self.n_frames
        if frames is None:
            return np.arange(T)
        if isinstance(frames, slice):
            idx = np.arange(T)[frames]
            if frames.step is not None and frames.step < 0:
                raise InputError("subset frames: a slice must step forwards")
        else:
            a = np.asarray(frames)
            if a.dtype == bool:
                if a.shape != (T,):
                    raise InputError(f"subset frames: a boolean mask needs shape ({T},), got {a.shape}")
                idx = np.flatnonzero(a)
            elif a.ndim == 1 and (a.dtype.kind in "iu" or a.size == 0):
                idx = a.astype(np.int64)
                if idx.size and (idx.min() < 0 or idx.max() >= T):
                    raise InputError(f"subset frames: indices must lie in [0, {T}), got {idx.min()}..{idx.max()}")
                if (np.diff(idx) <= 0).any():
                    raise InputError("subset frames: indices must be strictly increasing")
            else:
                raise InputError(f"subset frames: expected a slice, increasing integer indices or a "
                                 f"({T},) bool mask, got {a.dtype.name} of shape {a.shape}")
        if len(idx) == 0:
            raise InputError("subset frames: selects no frame")
        return idx

    # ------------------------------------------------------------------ persistence
    def save(self, folder) -> Path:
        """Write the session to ``folder`` atomically (temp folder beside it, fsync, rename swap).

        Replaces a previous session there; refuses to replace a non-empty folder that is not a
        session (no ``manifest.json``). Same session → same bytes."""
        files, manifest = self._to_disk()
        return write_folder(folder, files, manifest, MANIFEST, _COMPRESSED, "session")

    def _to_disk(self) -> tuple[dict[str, dict[str, np.ndarray]], dict]:
        files: dict[str, dict[str, np.ndarray]] = {}

        def put(key, value):
            files.setdefault(_FILE_OF_GROUP[key.split("/")[0]], {})[key] = value

        put("uv", self.uv)
        put("conf", self.conf)
        if self.times is not None:
            put("times", self.times)
        cams = []
        for i, c in enumerate(self.cameras):
            poses = []
            for j, p in enumerate(c.poses):
                put(f"cameras/{i}/poses/{j}/w_T_c", p.w_T_c)
                if p.frames is not None:
                    put(f"cameras/{i}/poses/{j}/frames", p.frames)
                poses.append({"source": p.source, "frame": p.frame, "sigma_rot": p.sigma_rot,
                              "sigma_trans": p.sigma_trans, "up_to_scale": p.up_to_scale})
            if c.gravity is not None:
                put(f"cameras/{i}/gravity", c.gravity)
            k = c.intrinsics
            cams.append({
                "name": c.name,
                "intrinsics": {"fx": float(k.fx), "fy": float(k.fy), "cx": float(k.cx), "cy": float(k.cy),
                               "width": k.width, "height": k.height, "dist": [float(v) for v in k.dist]},
                "static": c.static, "worn_by": c.worn_by, "gravity_sigma": c.gravity_sigma, "poses": poses,
            })
        masks = []
        for m, rec in enumerate(self.masks):
            for name in ("frames", "labels", "to_image"):
                put(f"masks/{m}/{name}", getattr(rec, name))
            masks.append({"camera": rec.camera})
        depth = []
        for d, rec in enumerate(self.depth):
            for name in ("frames", "values", "conf", "to_image"):
                put(f"depth/{d}/{name}", getattr(rec, name))
            depth.append({"source": rec.source, "camera": rec.camera, "kind": rec.kind,
                          "scale_known": rec.scale_known, "rel_error": rec.rel_error})
        body = None
        if self.body_init is not None:
            body = {"model": self.body_init.model}
            for name in BODY_ARRAYS:
                put(f"body_init/{name}", getattr(self.body_init, name))
        if self.contact is not None:
            put("contact", self.contact)
        manifest = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "layout": self.layout,
            "n_frames": self.n_frames,
            "people": list(self.people),
            "cameras": cams,
            "masks": masks,
            "depth": depth,
            "body_init": body,
            "arrays": {f: {k: {"shape": list(a.shape), "dtype": a.dtype.name} for k, a in arrs.items()}
                       for f, arrs in files.items()},
            "info": self.info,
        }
        return files, manifest

    @classmethod
    def load(cls, folder) -> "Session":
        """Read and validate a session folder; any problem raises :class:`InputError` naming the
        file and the field."""
        folder = Path(folder)
        manifest = read_manifest(folder, MANIFEST, "session")
        mpath = folder / MANIFEST
        m = Manifest(mpath, manifest)
        fmt = m.get(manifest, "format", str, "format")
        if fmt != FORMAT:
            raise SessionFieldError("format", f"not a trophies_graph session (format {fmt!r})", mpath)
        version = m.get(manifest, "version", int, "version")
        if version > FORMAT_VERSION:
            raise SessionFieldError("version", f"session format version {version} is newer than this library's "
                                               f"{FORMAT_VERSION}; upgrade trophies_graph", mpath)
        if version < 1:
            raise SessionFieldError("version", f"invalid version {version}", mpath)
        reader = ArrayReader(folder, m, manifest, _FILE_OF_GROUP)
        try:
            session = cls._from_manifest(m, manifest, reader)
        except SessionFieldError as exc:
            if exc.file is not None:
                raise
            key = field_to_key(exc.field)
            file = reader.file_of(key)
            where = folder / file if file else mpath
            raise SessionFieldError(exc.field, exc.detail, where) from None
        return session

    @classmethod
    def _from_manifest(cls, m: Manifest, man: dict, r: ArrayReader) -> "Session":
        layout = m.get(man, "layout", str, "layout")
        people = m.get(man, "people", list, "people")
        cams = []
        for i, cm in enumerate(m.get(man, "cameras", list, "cameras")):
            f = f"cameras[{i}]"
            m.check(cm, dict, f)
            kin = m.get(cm, "intrinsics", dict, f"{f}.intrinsics")
            try:
                intr = Intrinsics(
                    kin["fx"], kin["fy"], kin["cx"], kin["cy"], kin["width"], kin["height"],
                    tuple(kin.get("dist", (0.0,) * 5)),
                )
            except (InputError, KeyError, TypeError, ValueError) as exc:
                raise SessionFieldError(f"{f}.intrinsics", f"invalid ({type(exc).__name__}: {exc})", m.path) from None
            poses = []
            for j, pm in enumerate(m.get(cm, "poses", list, f"{f}.poses")):
                pf = f"{f}.poses[{j}]"
                m.check(pm, dict, pf)
                key = f"cameras/{i}/poses/{j}"
                with within(pf):
                    poses.append(CameraPoses(
                        source=m.get(pm, "source", str, f"{pf}.source"),
                        w_T_c=r.get(f"{key}/w_T_c"),
                        sigma_rot=m.get(pm, "sigma_rot", (int, float), f"{pf}.sigma_rot"),
                        sigma_trans=m.get(pm, "sigma_trans", (int, float), f"{pf}.sigma_trans"),
                        up_to_scale=m.get(pm, "up_to_scale", bool, f"{pf}.up_to_scale"),
                        frame=m.get(pm, "frame", str, f"{pf}.frame"),
                        frames=r.get(f"{key}/frames") if r.has(f"{key}/frames") else None,
                    ))
            gsig = m.get(cm, "gravity_sigma", (int, float, type(None)), f"{f}.gravity_sigma")
            with within(f):
                cams.append(CameraInfo(
                    name=m.get(cm, "name", str, f"{f}.name"), intrinsics=intr,
                    static=m.get(cm, "static", bool, f"{f}.static"), poses=tuple(poses),
                    gravity=r.get(f"cameras/{i}/gravity") if gsig is not None else None,
                    gravity_sigma=gsig,
                    worn_by=m.get(cm, "worn_by", (str, type(None)), f"{f}.worn_by"),
                ))
        masks = []
        for k, mm in enumerate(m.get(man, "masks", list, "masks")):
            f = f"masks[{k}]"
            m.check(mm, dict, f)
            with within(f):
                masks.append(PersonMasks(
                    camera=m.get(mm, "camera", str, f"{f}.camera"), frames=r.get(f"masks/{k}/frames"),
                    labels=r.get(f"masks/{k}/labels"), to_image=r.get(f"masks/{k}/to_image"),
                ))
        depth = []
        for k, dm in enumerate(m.get(man, "depth", list, "depth")):
            f = f"depth[{k}]"
            m.check(dm, dict, f)
            with within(f):
                depth.append(DepthSource(
                    source=m.get(dm, "source", str, f"{f}.source"), camera=m.get(dm, "camera", str, f"{f}.camera"),
                    kind=m.get(dm, "kind", str, f"{f}.kind"), frames=r.get(f"depth/{k}/frames"),
                    values=r.get(f"depth/{k}/values"), conf=r.get(f"depth/{k}/conf"),
                    to_image=r.get(f"depth/{k}/to_image"),
                    scale_known=m.get(dm, "scale_known", bool, f"{f}.scale_known"),
                    rel_error=m.get(dm, "rel_error", (int, float), f"{f}.rel_error"),
                ))
        body = None
        bm = m.get(man, "body_init", (dict, type(None)), "body_init")
        if bm is not None:
            with within("body_init"):
                body = BodyInit(m.get(bm, "model", str, "body_init.model"),
                                *(r.get(f"body_init/{n}") for n in BODY_ARRAYS))
        uv = r.get("uv")
        n_frames = m.get(man, "n_frames", int, "n_frames")
        if uv.ndim >= 2 and uv.shape[1] != n_frames:
            raise SessionFieldError("uv", f"{uv.shape[1]} frames but manifest.json declares n_frames = {n_frames}")
        return cls(
            cameras=tuple(cams), people=tuple(people), layout=layout, uv=uv, conf=r.get("conf"),
            times=r.get("times") if r.has("times") else None,
            masks=tuple(masks), depth=tuple(depth), body_init=body,
            contact=r.get("contact") if r.has("contact") else None,
            info=m.get(man, "info", dict, "info"),
        )


# ====================================================================== helpers: selection
def _select(sel, names: Sequence[str], what: str, allow_empty: bool) -> list[int]:
    if sel is None:
        return list(range(len(names)))
    if isinstance(sel, (str, int, np.integer)):
        sel = [sel]
    out = []
    for s in sel:
        if isinstance(s, str):
            if s not in names:
                raise InputError(f"subset: no {what} {s!r}; available: {list(names)}")
            idx = list(names).index(s)
        elif isinstance(s, (int, np.integer)) and not isinstance(s, bool):
            if not 0 <= s < len(names):
                raise InputError(f"subset: {what} index {s} out of range (0..{len(names) - 1})")
            idx = int(s)
        else:
            raise InputError(f"subset: a {what} is given by name or index, got {s!r}")
        if idx in out:
            raise InputError(f"subset: {what} {names[idx]!r} selected twice")
        out.append(idx)
    if not out and not allow_empty:
        raise InputError(f"subset: selects no {what}")
    return out




__all__ = ["FORMAT", "FORMAT_VERSION", "MANIFEST", "Session"]

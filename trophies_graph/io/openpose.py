"""OpenPose JSON detections: one folder per camera, one ``*.json`` per frame.

File format (OpenPose ``--write_json``): ``{"people": [{"pose_keypoints_2d": [x, y, c] * K, ...}]}``,
pixels of the (distorted) image, origin at the top-left pixel centre, c the detector confidence;
c = 0 means "not detected" (x = y = 0 then). Layouts: ``body25`` (K = 25), ``body25b`` (K = 25),
``coco18`` (K = 18), orders in :mod:`trophies_graph.body.layouts`.

We keep every detection: :class:`OpenPoseDetections.keypoints` (C, T, P, K, 3) = [u, v, c] with
P the most people seen in any (camera, frame), NaN for a missing keypoint or an unused person slot
(c = 0 is read as missing); a detection whose keypoints are all zero is dropped. Which detection
is the tracked person: :func:`to_session` takes a fixed index, the highest total confidence per
camera and frame (``"best"``), or a selection made beforehand — the multi-view, temporally consistent association of
:mod:`trophies_graph.init.association` (``associated_session``) for one or several people.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from trophies_graph.body.layouts import LAYOUTS
from trophies_graph.errors import InputError
from trophies_graph.io.calibration import Calibration, match_cameras
from trophies_graph.session import Session

__all__ = ["OpenPoseDetections", "read_openpose_json", "read_openpose_folders", "session_cameras", "to_session",
           "OPENPOSE_LAYOUTS"]

#: Layouts OpenPose writes that we read (name → number of keypoints).
OPENPOSE_LAYOUTS = {"body25": 25, "body25b": 25, "coco18": 18}


@dataclass
class OpenPoseDetections:
    """Every person OpenPose detected, per camera and frame.

    - ``camera_names`` (C,): one per folder (folder name without a ``_json`` suffix).
    - ``layout``: keypoint layout (``body25``, ``body25b`` or ``coco18``), K keypoints.
    - ``keypoints`` (C, T, P, K, 3) float64: [u, v, c] in px / [0, 1]; NaN = missing / no person.
    - ``n_people`` (C, T) int: detections kept per camera and frame (slots 0..n-1 are used).
    - ``files``: (C,) lists of the T JSON files read, in frame order.
    - ``frame_numbers`` (T,) int: the frame number parsed from the first camera's file names.
    """

    camera_names: tuple[str, ...]
    layout: str
    keypoints: np.ndarray
    n_people: np.ndarray
    files: tuple[tuple[str, ...], ...]
    frame_numbers: np.ndarray

    @property
    def n_cameras(self) -> int:
        return self.keypoints.shape[0]

    @property
    def n_frames(self) -> int:
        return self.keypoints.shape[1]

    @property
    def uv(self) -> np.ndarray:
        """(C, T, P, K, 2) pixels, NaN = missing."""
        return self.keypoints[..., :2]

    @property
    def conf(self) -> np.ndarray:
        """(C, T, P, K) confidence, 0 where missing."""
        return np.nan_to_num(self.keypoints[..., 2], nan=0.0)

    def select(self, person: int | str = "best") -> np.ndarray:
        """(C, T) int index of the detection picked per camera and frame (−1: nobody detected).

        ``person`` an int: that detection index (as OpenPose ordered them; −1 where there are
        fewer). ``"best"``: the detection with the highest summed confidence. This is a simple,
        documented policy, not an association: with bystanders in view it can pick the wrong
        person in some views (the multi-view association is
        :func:`trophies_graph.init.association.associated_session`).
        """
        C, T, P = self.keypoints.shape[:3]
        if isinstance(person, str):
            if person != "best":
                raise InputError(f"person: expected an index or 'best', got {person!r}")
            score = np.nan_to_num(self.keypoints[..., 2], nan=0.0).sum(axis=-1)  # (C, T, P)
            idx = score.argmax(axis=-1) if P else np.zeros((C, T), int)
            idx[self.n_people == 0] = -1
            return idx
        if not isinstance(person, (int, np.integer)) or person < 0:
            raise InputError(f"person: expected a non-negative index or 'best', got {person!r}")
        return np.where(self.n_people > person, int(person), -1)


# ============================================================================ reading
def _natural_key(p: Path):
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]


def _frame_number(p: Path) -> int | None:
    digits = re.findall(r"\d+", p.stem)
    return int(digits[-1]) if digits else None


def read_openpose_json(path, layout: str = "body25b") -> np.ndarray:
    """One OpenPose JSON file → (P, K, 3) [u, v, c] of its non-empty detections, NaN = missing.

    Raises :class:`InputError` naming the file for unreadable, corrupt or truncated JSON, a
    missing ``people`` list, or a ``pose_keypoints_2d`` whose length is not 3·K for ``layout``.
    """
    path = Path(path)
    if layout not in OPENPOSE_LAYOUTS:
        raise InputError(f"unknown OpenPose layout {layout!r}; available: {', '.join(OPENPOSE_LAYOUTS)}")
    K = OPENPOSE_LAYOUTS[layout]
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read OpenPose JSON ({exc})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        what = "truncated" if exc.pos >= len(text.rstrip()) else "corrupt"
        raise InputError(f"{path}: {what} OpenPose JSON ({exc.msg} at line {exc.lineno} column {exc.colno}); "
                         "re-run the detector on this frame or delete the file") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("people"), list):
        raise InputError(f"{path}: not an OpenPose JSON (no 'people' list)")
    out = []
    for p, person in enumerate(doc["people"]):
        kp = person.get("pose_keypoints_2d") if isinstance(person, dict) else None
        if kp is None:
            raise InputError(f"{path}: people[{p}] has no 'pose_keypoints_2d'")
        if len(kp) == 0:
            continue  # an empty entry
        if len(kp) != 3 * K:
            guess = [n for n, k in OPENPOSE_LAYOUTS.items() if 3 * k == len(kp)]
            hint = f" (looks like {' or '.join(guess)})" if guess else ""
            raise InputError(f"{path}: people[{p}].pose_keypoints_2d has {len(kp)} values, layout {layout!r} "
                             f"needs {3 * K} ({K} keypoints × [x, y, c]){hint}")
        try:
            a = np.array(kp, dtype=np.float64).reshape(K, 3)
        except (TypeError, ValueError):
            raise InputError(f"{path}: people[{p}].pose_keypoints_2d is not numeric") from None
        if not np.isfinite(a).all():
            raise InputError(f"{path}: people[{p}].pose_keypoints_2d contains NaN or inf")
        if not a.any():
            continue  # all-zero detection: nothing detected
        a[a[:, 2] <= 0] = np.nan
        out.append(a)
    return np.stack(out) if out else np.zeros((0, K, 3))


def read_openpose_folders(folders: Sequence, layout: str = "body25b", *, camera_names: Sequence[str] | None = None,
                          frames: slice | None = None, pattern: str = "*.json") -> OpenPoseDetections:
    """Read one OpenPose JSON folder per camera (files in natural order of their names), or one
    JSON file per camera (a one-frame take).

    ``camera_names`` default to the folder names without a ``_json`` suffix (``cam01_json`` →
    ``cam01``; a file's stem). ``frames`` (a slice) keeps part of the take. Every camera must have the same
    number of frames: a mismatch raises :class:`InputError` listing each folder's count. Returns
    :class:`OpenPoseDetections` (all detections kept; see the module docstring).
    """
    folders = [Path(f) for f in folders]
    if not folders:
        raise InputError("read_openpose_folders: no folders given")
    if layout not in OPENPOSE_LAYOUTS:
        raise InputError(f"unknown OpenPose layout {layout!r}; available: {', '.join(OPENPOSE_LAYOUTS)}")
    K = OPENPOSE_LAYOUTS[layout]
    assert len(LAYOUTS[layout]) == K
    if camera_names is None:
        camera_names = [re.sub(r"_json$", "", f.stem if f.is_file() else f.name) for f in folders]
    camera_names = tuple(camera_names)
    if len(camera_names) != len(folders) or len(set(camera_names)) != len(camera_names):
        raise InputError(f"camera_names {list(camera_names)}: need one distinct name per folder ({len(folders)})")
    files = []
    for f in folders:
        if f.is_file() and f.suffix.lower() == ".json":  # one OpenPose file: a one-frame camera
            files.append([f])
            continue
        if not f.is_dir():
            raise InputError(f"{f}: no such OpenPose JSON folder or file; pass the --write_json folder (one JSON "
                             "per frame) or one OpenPose JSON file per camera")
        fs = sorted(f.glob(pattern), key=_natural_key)
        if not fs:
            raise InputError(f"{f}: no {pattern} files (expected one OpenPose JSON per frame, or pass one JSON file)")
        if frames is not None:
            fs = fs[frames]
        files.append(fs)
    counts = [len(fs) for fs in files]
    if len(set(counts)) != 1:
        detail = ", ".join(f"{f} ({n})" for f, n in zip(folders, counts))
        raise InputError(f"frame counts differ between cameras: {detail}; cameras must be synchronised "
                         "with one JSON per frame (trim the longer ones or pass frames=slice(...))")
    T = counts[0]
    per = [[read_openpose_json(p, layout) for p in fs] for fs in files]
    n_people = np.array([[len(a) for a in cam] for cam in per], dtype=np.int64)
    P = int(n_people.max()) if n_people.size else 0
    kp = np.full((len(folders), T, max(P, 1), K, 3), np.nan)
    for i, cam in enumerate(per):
        for t, a in enumerate(cam):
            kp[i, t, :len(a)] = a
    nums = [_frame_number(p) for p in files[0]]
    frame_numbers = np.array([n if n is not None else t for t, n in enumerate(nums)], dtype=np.int64)
    return OpenPoseDetections(camera_names, layout, kp, n_people,
                              tuple(tuple(str(p) for p in fs) for fs in files), frame_numbers)


# ============================================================================ to a Session
def session_cameras(dets: OpenPoseDetections, calibration) -> tuple[tuple, str]:
    """The ``CameraInfo`` records of the detections' cameras, in their order, and the
    calibration's name: ``calibration`` a :class:`~trophies_graph.io.calibration.Calibration`
    (paired with the detection cameras by name or camera number, see ``match_cameras``; a camera
    on one side only raises :class:`InputError`) or a sequence of ``CameraInfo``."""
    if isinstance(calibration, Calibration):
        calib = match_cameras(calibration, dets.camera_names, "detections")
        return calib.camera_infos(), str(calib.source)
    cameras = tuple(calibration)
    names = tuple(c.name for c in cameras)
    if names != dets.camera_names:
        raise InputError(f"cameras {list(names)} do not match the detections' cameras {list(dets.camera_names)}")
    return cameras, "cameras"


def to_session(dets: OpenPoseDetections, calibration, *, person="best", person_id="p0",
               fps: float | None = None, min_confidence: float = 0.0, info: dict | None = None):
    """A :class:`~trophies_graph.session.Session` of the tracked person(s) in ``dets``.

    ``calibration``: see :func:`session_cameras`. ``person``: which detection per camera and
    frame — an index or ``"best"`` (highest summed confidence, :meth:`OpenPoseDetections.select`),
    or a selection made beforehand with ``uv`` (C,T,H,K,2) and ``conf`` (C,T,H,K) (e.g. the
    multi-view association's :class:`~trophies_graph.init.association.Association`; one Session
    person per selected person; ``person_id`` then a sequence of ids, default ``p0, p1, …``).
    Keypoints with confidence ≤ ``min_confidence`` become missing. ``fps`` gives
    ``times = frame_numbers / fps`` (s).
    A detected keypoint outside the calibrated image (by more than 1 px) raises
    :class:`InputError`: the detections were made on images of another size.
    """
    cameras, src = session_cameras(dets, calibration)
    C, T, _, K, _ = dets.keypoints.shape
    if hasattr(person, "uv") and hasattr(person, "conf"):
        policy = "association"
        if person.uv.shape[:2] != (C, T) or person.uv.shape[3] != K:
            raise InputError(f"person: a selection of shape {person.uv.shape[:4]} does not fit detections of "
                             f"{C} cameras × {T} frames × {K} keypoints")
        kp = np.concatenate([person.uv, np.where(person.conf > 0, person.conf, np.nan)[..., None]], axis=-1)
    else:
        policy = str(person)
        idx = dets.select(person)  # (C, T)
        kp = np.full((C, T, 1, K, 3), np.nan)
        ok = idx >= 0
        ci, ti = np.nonzero(ok)
        kp[ci, ti, 0] = dets.keypoints[ci, ti, idx[ok]]
    H = kp.shape[2]
    if isinstance(person_id, str):
        ids = (person_id,) if H == 1 else tuple(f"p{h}" for h in range(H))
    else:
        ids = tuple(person_id)
    if len(ids) != H:
        raise InputError(f"person_id: {len(ids)} ids for {H} associated people")
    conf = np.nan_to_num(kp[..., 2], nan=0.0)
    missing = ~(conf > min_confidence) | np.isnan(kp[..., :2]).any(axis=-1)
    uv = kp[..., :2].copy()
    uv[missing] = np.nan
    conf = np.clip(np.where(missing, 0.0, conf), 0.0, 1.0)
    for i, cam in enumerate(cameras):
        k = cam.intrinsics
        u, v = uv[i, ..., 0], uv[i, ..., 1]
        with np.errstate(invalid="ignore"):
            out = (u < -1) | (v < -1) | (u > k.width) | (v > k.height)
        if out.any():
            t, h, j = (int(x) for x in np.argwhere(out)[0])
            raise InputError(f"{dets.files[i][t]}: keypoint {j} at ({u[t, h, j]:.1f}, {v[t, h, j]:.1f}) px lies "
                             f"outside the {k.width}×{k.height} px image of camera {cam.name!r} in {src}: image size "
                             "disagrees with the calibration")
    times = None if fps is None else dets.frame_numbers / float(fps)
    meta = {"source": "openpose", "person_policy": policy, "layout": dets.layout,
            "calibration": str(src)}
    meta.update(info or {})
    return Session(cameras, ids, dets.layout, uv, conf, times=times, info=meta)

"""The video front-end: synchronized videos → a detector per camera → a :class:`Session`.

:func:`run_detectors` reads the videos in lock-step (:mod:`.video`), runs one detector per camera
(:mod:`.protocol`; a name of :data:`DETECTORS` or any callable returning a detector) and maps
every detection (keypoints and box) from video pixels to the calibrated image's pixels (``fit``,
:func:`.video.image_map`): :class:`RawDetections`, which can be saved before anything else runs.
:func:`session_from_detections` picks one detection per camera and frame (or takes a selection
made beforehand: every participant, :mod:`trophies_graph.init.participants`) and builds the session with
:func:`trophies_graph.io.openpose.to_session` (the same confidence threshold and camera pairing as
for OpenPose JSON), adding the person masks. :func:`detect_videos` does both.

- Keypoints outside the picture (the video frame, or after mapping the calibrated image) become
  missing: a detector's guess outside the image is not a measurement.
- Masks: each detector's label image is reduced to a grid of ``mask_stride`` × ``mask_stride``
  pixel cells (a cell takes the label covering most of it) and stored as
  :class:`~trophies_graph.session.PersonMasks` with the ``to_image`` affine from grid pixels to
  calibrated image pixels; label h + 1 = the session's person h (the detection picked for it).
- Times: ``video frame index / fps`` (s). Session frame t is the t-th selected video frame.
- Without a calibration the cameras get nominal intrinsics (f = max(w, h) px, principal point
  at the image centre, no distortion, no poses), stated in ``session.info["intrinsics"]``.
"""

from __future__ import annotations

import dataclasses
import importlib
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from trophies_graph.body.layouts import LAYOUTS
from trophies_graph.camera import Intrinsics
from trophies_graph.detect.protocol import Detector, boxes_from_keypoints, check_detections, detector_name
from trophies_graph.errors import InputError, check_name
from trophies_graph.io.calibration import Calibration, match_cameras, read_calibration
from trophies_graph.io.openpose import OpenPoseDetections, to_session
from trophies_graph.io.video import FITS, SyncedVideos, frame_selection, image_map, open_videos
from trophies_graph.session import CameraInfo, PersonMasks, apply_affine, resize_affine
from trophies_graph.storage import save_npz

__all__ = ["DETECTORS", "REPROJ_MIN_CONFIDENCE", "DetectionResult", "RawDetections", "detect_videos", "detector_factory",
           "downsample_labels", "raw_from_openpose", "run_detectors", "session_from_detections"]

#: Confidence (MediaPipe visibility) a detection needs to count as seen (reprojection figures, coverage).
REPROJ_MIN_CONFIDENCE = 0.5

#: Detector name → "module:class" (imported only when used; optional packages stay optional).
DETECTORS = {"mediapipe": "trophies_graph.detect.mediapipe_pose:MediaPipePose",
             "mediapipe-multi": "trophies_graph.detect.mediapipe_multi:MediaPipeMultiPose",
             "onnx": "trophies_graph.detect.onnx_topdown:OnnxPoseDetector"}


@dataclass
class RawDetections:
    """Every detection of every camera, before any person is picked (:func:`run_detectors`).

    - ``camera_names`` (C,), ``videos`` (C,) paths, ``frames`` (T,) video frame indices read,
      ``fps``, ``fit``, ``image_maps`` (C, 2, 3) video pixels → calibrated image pixels.
    - ``cameras``: (C,) :class:`~trophies_graph.session.CameraInfo` (the calibration's, or
      nominal without one); ``calibration``: its path or None.
    - ``detections``: :class:`~trophies_graph.io.openpose.OpenPoseDetections` (C, T, P, K, 3)
      [u, v, c] in calibrated image pixels (NaN = missing / no detection; keypoints outside the
      image are missing).
    - ``boxes`` (C, T, P, 4): each detection's box [u_min, v_min, u_max, v_max] in calibrated
      image pixels (NaN = none).
    - ``label_grids``: per camera a dict t → (h, w) uint8 grid of ``mask_stride`` px cells,
      label j + 1 = detection j; ``mask_to_image`` (C, 2, 3) grid pixels → calibrated pixels.
    - ``detect_ms`` (T, C), ``decode_ms`` (T,): detector and decoding times (ms).
    - ``failures``: one dict per camera whose detector raised: ``camera``, ``frame`` (video frame
      index), ``error``; that camera has no detections from that frame on, the others are complete.
    - ``detector``: its name; ``settings``: its ``settings`` attribute.
    """

    camera_names: tuple[str, ...]
    videos: tuple[str, ...]
    frames: np.ndarray
    fps: float
    fit: str
    image_maps: np.ndarray
    cameras: tuple
    calibration: str | None
    detections: object
    boxes: np.ndarray
    label_grids: tuple
    mask_to_image: np.ndarray
    mask_stride: int
    detect_ms: np.ndarray
    decode_ms: np.ndarray
    failures: tuple
    detector: str
    settings: dict

    @property
    def ms_per_frame(self) -> float:
        """Mean detector time per frame and camera (ms), first frames (model warm-up) included."""
        return float(self.detect_ms.mean())

    def save(self, path) -> Path:
        """Write the detections (not the cameras) to one ``.npz`` (atomic)."""
        import json

        C = len(self.camera_names)
        arrays = {"keypoints": self.detections.keypoints, "n_people": self.detections.n_people,
                  "boxes": self.boxes, "frames": self.frames, "detect_ms": self.detect_ms,
                  "decode_ms": self.decode_ms, "image_maps": self.image_maps, "mask_to_image": self.mask_to_image}
        for c in range(C):
            ts = sorted(self.label_grids[c])
            if ts:
                arrays[f"labels_{c}"] = np.stack([self.label_grids[c][t] for t in ts])
                arrays[f"label_frames_{c}"] = np.array(ts)
        meta = {"camera_names": list(self.camera_names), "videos": list(self.videos), "fps": self.fps,
                "fit": self.fit, "layout": self.detections.layout, "calibration": self.calibration,
                "failures": list(self.failures), "detector": self.detector,
                "settings": {k: v for k, v in self.settings.items() if isinstance(v, (int, float, str, bool))},
                "mask_stride": self.mask_stride}
        arrays["meta_json"] = np.array(json.dumps(meta))
        return save_npz(path, arrays, compress=True)


@dataclass
class DetectionResult:
    """What :func:`detect_videos` produced.

    - ``session``: the :class:`~trophies_graph.session.Session` (C cameras, T frames, one person).
    - ``raw``: :class:`RawDetections`, every detection.
    - ``videos`` (C,) paths; ``frames`` (T,) the video frame indices read.
    - ``image_maps`` (C, 2, 3): video pixels → calibrated image pixels.
    - ``detect_ms`` (T, C): time of each ``detect`` call (ms); ``decode_ms`` (T,): decoding all
      C videos up to each frame (ms).
    """

    session: object
    videos: tuple[str, ...]
    frames: np.ndarray
    image_maps: np.ndarray
    detect_ms: np.ndarray
    decode_ms: np.ndarray
    raw: RawDetections | None = None

    @property
    def ms_per_frame(self) -> float:
        """Mean detector time per frame and camera (ms), first frames (model warm-up) included."""
        return float(self.detect_ms.mean())


def detector_factory(detector, **options) -> Callable[[], Detector]:
    """A callable making one detector: from a name of :data:`DETECTORS` (``options`` go to its
    constructor) or a callable returning a :class:`Detector`."""
    if isinstance(detector, str):
        check_name(detector, "detector", tuple(DETECTORS))
        module, cls = DETECTORS[detector].split(":")

        def make():
            return getattr(importlib.import_module(module), cls)(**options)

        return make
    if isinstance(detector, type) or (callable(detector) and not isinstance(detector, Detector)):
        return detector
    raise InputError(f"detector: a name ({', '.join(DETECTORS)}) or a callable returning a detector "
                     f"(one per camera, since a detector may track), got {type(detector).__name__}")


def downsample_labels(labels: np.ndarray, stride: int) -> np.ndarray:
    """(h, w) label image → (h // stride, w // stride): each cell of stride × stride pixels takes
    the label covering most of it (ties: the lower label). The grid starts at pixel (0, 0);
    :func:`trophies_graph.session.resize_affine` (stride) maps it back."""
    s = int(stride)
    h, w = labels.shape[0] // s, labels.shape[1] // s
    if h == 0 or w == 0:
        raise InputError(f"mask_stride {s}: larger than the {labels.shape[1]}×{labels.shape[0]} px mask")
    cells = labels[:h * s, :w * s].reshape(h, s, w, s)
    n = int(labels.max()) + 1
    if n == 1:
        return np.zeros((h, w), np.uint8)
    counts = np.stack([(cells == lab).sum(axis=(1, 3)) for lab in range(n)])
    return counts.argmax(axis=0).astype(np.uint8)


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Affine a∘b (apply b, then a), both (2, 3)."""
    return np.hstack([a[:, :2] @ b[:, :2], (a[:, :2] @ b[:, 2] + a[:, 2])[:, None]])


def _in_image(uv: np.ndarray, size) -> np.ndarray:
    """(...,) bool: pixels ``uv`` (..., 2) inside a ``size`` = (w, h) image (pixel-centre origin)."""
    w, h = size
    with np.errstate(invalid="ignore"):
        return (uv[..., 0] >= -0.5) & (uv[..., 0] <= w - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] <= h - 0.5)


def _to_calibrated(uv: np.ndarray, video_to_image: np.ndarray, video_size, image_size) -> np.ndarray:
    """Video pixels (H, K, 2) → calibrated image pixels; NaN outside the video frame or the image."""
    out = apply_affine(video_to_image, uv)
    out[~(_in_image(uv, video_size) & _in_image(out, image_size))] = np.nan
    return out


def _nominal_cameras(sv: SyncedVideos, names):
    return tuple(CameraInfo(n, Intrinsics(max(v.width, v.height), max(v.width, v.height), 0.5 * (v.width - 1),
                                          0.5 * (v.height - 1), v.width, v.height))
                 for n, v in zip(names, sv.infos))



def _box_to_calibrated(boxes: np.ndarray, A: np.ndarray, image_size) -> np.ndarray:
    """Boxes (H, 4) in video pixels → calibrated pixels (the maps scale and shift only), clipped
    to the image; NaN rows stay NaN."""
    lo, hi = apply_affine(A, boxes[:, :2]), apply_affine(A, boxes[:, 2:])
    w, h = image_size
    out = np.concatenate([np.minimum(lo, hi), np.maximum(lo, hi)], axis=1)
    out[:, [0, 2]] = np.clip(out[:, [0, 2]], -0.5, w - 0.5)
    out[:, [1, 3]] = np.clip(out[:, [1, 3]], -0.5, h - 0.5)
    return out


@dataclass
class _Take:
    """The videos of one :func:`run_detectors` call and where their pixels go.

    - ``videos`` (C,) paths, ``names`` (C,) camera names, ``synced``: the opened videos;
      ``frames`` (T,) video frame indices to read; ``fit``; ``mask_stride`` (px per mask cell).
    - ``calibration``: the matched :class:`~trophies_graph.io.calibration.Calibration` or None.
    - ``image_maps`` (C, 2, 3): video pixels → calibrated image pixels (identity without a
      calibration); ``image_sizes`` (C,) calibrated image (w, h) px (the video's without one).
    """

    videos: list[str]
    names: tuple[str, ...]
    synced: SyncedVideos
    frames: np.ndarray
    fit: str
    mask_stride: int
    calibration: Calibration | None
    image_maps: np.ndarray
    image_sizes: list

    @property
    def n_cameras(self) -> int:
        return len(self.videos)

    @property
    def n_frames(self) -> int:
        return len(self.frames)


@dataclass
class _Findings:
    """What the detectors found so far, filled frame by frame (:func:`_detect_frames`).

    - ``found[c]``: one entry per frame read: (uv (P, K, 2) calibrated image px, NaN = missing;
      conf (P, K), 0 where missing; boxes (P, 4) [u_min, v_min, u_max, v_max] calibrated px).
    - ``grids[c]``: frame index t → (h, w) uint8 label grid of ``mask_stride`` px cells.
    - ``failures``: camera index → {"camera", "frame" (video frame index), "error"}.
    - ``detect_ms`` (T, C), ``decode_ms`` (T,): detector and decoding times (ms).
    - ``layout``, ``name``, ``settings``: the detectors' (None, "detector", {} until they run).
    - ``done``: number of frames every camera has been through.
    """

    found: list
    grids: list
    failures: dict
    detect_ms: np.ndarray
    decode_ms: np.ndarray
    layout: str | None = None
    name: str = "detector"
    settings: dict = dataclasses.field(default_factory=dict)
    done: int = 0

    @classmethod
    def empty(cls, n_cameras: int, n_frames: int) -> _Findings:
        return cls([[] for _ in range(n_cameras)], [{} for _ in range(n_cameras)], {},
                   np.zeros((n_frames, n_cameras)), np.zeros(n_frames))


def _checked_arguments(videos: Sequence, camera_names, fit: str, mask_stride) -> tuple[list[str], tuple[str, ...], int]:
    """(video paths (C,), camera names (C,), mask stride px) of :func:`run_detectors`'s
    arguments; :class:`InputError` for an unknown ``fit``, a stride that is not a positive
    integer, or camera names that are not one distinct name per video."""
    if fit not in FITS:
        raise InputError(f"fit: one of {', '.join(FITS)}, got {fit!r}")
    stride = int(mask_stride)
    if stride != mask_stride or stride < 1:
        raise InputError(f"mask_stride: a positive integer (pixels per mask cell), got {mask_stride!r}")
    videos = [str(v) for v in videos]
    names = tuple(camera_names) if camera_names is not None else tuple(Path(v).stem for v in videos)
    if len(names) != len(videos) or len(set(names)) != len(names):
        raise InputError(f"camera names {list(names)}: need one distinct name per video ({len(videos)}); "
                         "pass camera_names (--names)")
    return videos, names, stride


def _open_take(videos: list[str], names: tuple[str, ...], calibration, frames, fit: str, stride: int) -> _Take:
    """Open the videos, select the frames and pair them with the calibration's cameras (if
    any): the video pixels → calibrated image pixels map of each camera (:func:`.video.image_map`)."""
    sv = open_videos(videos, frames)
    idx = frame_selection(frames, sv.n_frames)
    calib = None
    if calibration is not None:
        calib = calibration if isinstance(calibration, Calibration) else read_calibration(calibration)
        calib = match_cameras(calib, names, "videos")
        maps = np.stack([image_map(v, calib, n, fit, f) for v, n, f in zip(sv.infos, names, sv.first_frames)])
        sizes = [(k.width, k.height) for k in calib.intrinsics]
    else:
        maps = np.repeat(np.array([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]]), len(videos), axis=0)
        sizes = [(v.width, v.height) for v in sv.infos]
    return _Take(videos, names, sv, idx, fit, stride, calib, maps, sizes)


def _start_detectors(make: Callable[[], Detector], detector, n_cameras: int, dets: list, findings: _Findings) -> None:
    """Make one detector per camera into ``dets`` (appended one by one, so that the caller can
    close those made before an error), check the protocol and that they share one keypoint
    layout; record layout, name and settings in ``findings``."""
    for _ in range(n_cameras):
        dets.append(make())
    for d in dets:
        if not isinstance(d, Detector):
            raise InputError(f"detector {detector_name(d)}: does not follow the Detector protocol "
                             "(needs layout, detect(frame_bgr) and close())")
    layout = dets[0].layout
    findings.layout = layout
    check_name(layout, f"keypoint layout of detector {detector_name(dets[0])}", tuple(LAYOUTS))
    if any(d.layout != layout for d in dets):
        raise InputError(f"detectors disagree on the layout: {[d.layout for d in dets]}")
    findings.name = detector_name(dets[0])
    findings.settings = dict(getattr(dets[0], "settings", {}) or {})


def _detect_camera(d: Detector, img: np.ndarray, c: int, t: int, frame_no: int, take: _Take,
                   findings: _Findings, progress: bool) -> None:
    """Camera c's detections in its frame t (``img`` BGR, video pixels), mapped to calibrated
    image pixels and appended to ``findings`` (its mask as a label grid); a detector that
    raises is recorded in ``findings.failures`` and the camera gets no detections from then on."""
    name = findings.name
    t1 = time.perf_counter()
    try:
        out = d.detect(img)
    except Exception as exc:  # this camera's detector broke: keep the others going
        findings.failures[c] = {"camera": take.names[c], "frame": int(frame_no),
                                "error": f"{type(exc).__name__}: {exc}"}
        findings.found[c].append(_no_detections(findings.layout))
        if progress:
            print(f"detect: camera {take.names[c]!r}: detector {name} failed on video frame {frame_no} "
                  f"({type(exc).__name__}: {exc}); this camera stops, the others go on",
                  file=sys.stderr)
        return
    findings.detect_ms[t, c] = 1e3 * (time.perf_counter() - t1)
    where = f"detector {name} on {take.videos[c]} frame {frame_no}"
    fd = check_detections(out, findings.layout, img.shape[:2], where)
    maps, sizes = take.image_maps, take.image_sizes
    uv_c = _to_calibrated(fd.uv, maps[c], img.shape[1::-1], sizes[c])
    findings.found[c].append((uv_c, np.where(np.isnan(uv_c[..., 0]), 0.0, fd.conf),
                              _box_to_calibrated(fd.boxes, maps[c], sizes[c])))
    if fd.mask is not None:
        findings.grids[c][t] = downsample_labels(fd.mask, take.mask_stride)


def _no_detections(layout: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An empty ``found`` entry: uv (0, K, 2), conf (0, K), boxes (0, 4)."""
    K = len(LAYOUTS[layout])
    return np.zeros((0, K, 2)), np.zeros((0, K)), np.zeros((0, 4))


def _detect_frames(dets: list, reader, take: _Take, findings: _Findings, progress: bool) -> None:
    """Read the T selected frames from ``reader`` (:meth:`.video.SyncedVideos.read`) and run
    every camera's detector on each (a failed camera gets empty entries), timing decoding and
    detection; ``findings.done`` counts the frames finished. ``progress``: a tqdm bar on stderr."""
    from tqdm import tqdm

    C, T = take.n_cameras, take.n_frames
    bar = tqdm(total=T, desc=f"detect ({findings.name}, {C} cameras)", unit="frame", disable=not progress,
               file=sys.stderr, dynamic_ncols=True)
    with bar:
        for t in range(T):
            t0 = time.perf_counter()
            frame_no, imgs = next(reader)
            findings.decode_ms[t] = 1e3 * (time.perf_counter() - t0)
            for c, (d, img) in enumerate(zip(dets, imgs)):
                if c in findings.failures:
                    findings.found[c].append(_no_detections(findings.layout))
                    continue
                _detect_camera(d, img, c, t, frame_no, take, findings, progress)
            findings.done = t + 1
            bar.set_postfix_str(f"{findings.detect_ms[:t + 1].mean():.0f} ms/frame/camera", refresh=False)
            bar.update(1)


def _collect(take: _Take, findings: _Findings, n_frames: int) -> RawDetections:
    """:class:`RawDetections` of the first ``n_frames`` frames of ``findings``: the detections
    padded to P = the most per camera and frame (at least 1), keypoints (C, n, P, K, 3)
    [u, v, c] and boxes (C, n, P, 4) in calibrated image pixels, NaN where none."""
    C, names, idx, maps = take.n_cameras, take.names, take.frames, take.image_maps
    found, calib = findings.found, take.calibration
    K = len(LAYOUTS[findings.layout])
    n_people = np.zeros((C, n_frames), dtype=np.int64)
    for c in range(C):
        for t, (uv, _, _) in enumerate(found[c][:n_frames]):
            n_people[c, t] = len(uv)
    P = max(int(n_people.max()) if n_people.size else 0, 1)
    kp = np.full((C, n_frames, P, K, 3), np.nan)
    bx = np.full((C, n_frames, P, 4), np.nan)
    for c in range(C):
        for t, (uv, conf, box) in enumerate(found[c][:n_frames]):
            kp[c, t, :len(uv), :, :2] = uv
            kp[c, t, :len(uv), :, 2] = np.where(np.isnan(uv[..., 0]), np.nan, conf)
            bx[c, t, :len(uv)] = box
    files = tuple(tuple(f"{v} frame {int(f)}" for f in idx[:n_frames]) for v in take.videos)
    od = OpenPoseDetections(names, findings.layout, kp, n_people, files, idx[:n_frames].copy())
    cameras = calib.camera_infos() if calib is not None else _nominal_cameras(take.synced, names)
    stride = take.mask_stride
    return RawDetections(names, tuple(take.videos), idx[:n_frames].copy(), take.synced.fps, take.fit, maps, cameras,
                         None if calib is None else str(calib.source), od, bx,
                         tuple({t: g for t, g in findings.grids[c].items() if t < n_frames} for c in range(C)),
                         np.stack([_compose(maps[c], resize_affine(stride)) for c in range(C)]), stride,
                         findings.detect_ms[:n_frames], findings.decode_ms[:n_frames],
                         tuple(findings.failures[c] for c in sorted(findings.failures)), findings.name,
                         findings.settings)


def run_detectors(videos: Sequence, detector="mediapipe", calibration=None, *, camera_names: Sequence[str] | None = None,
                  frames=None, fit: str = "exact", mask_stride: int = 8, progress: bool = True,
                  detector_options: dict | None = None, save_to=None) -> RawDetections:
    """Run one ``detector`` per camera on synchronized ``videos``: every detection, mapped to
    the calibrated image (:class:`RawDetections`). Arguments as :func:`detect_videos`.

    A detector that raises on a frame stops for that camera only (recorded in ``failures``);
    the other cameras run to the end. Every camera failing raises :class:`InputError` naming
    each. ``save_to``: a path where the detections are written (:meth:`RawDetections.save`) as
    soon as they are complete — also when reading stops early on an error, with the frames read
    so far — before anything else can fail.
    """
    videos, names, stride = _checked_arguments(videos, camera_names, fit, mask_stride)
    make = detector_factory(detector, **(detector_options or {}))
    take = _open_take(videos, names, calibration, frames, fit, stride)
    findings = _Findings.empty(take.n_cameras, take.n_frames)
    dets, reader, complete = [], None, False
    try:
        _start_detectors(make, detector, take.n_cameras, dets, findings)
        reader = take.synced.read(take.frames)
        _detect_frames(dets, reader, take, findings, progress)
        complete = True
    finally:
        if reader is not None:
            reader.close()
        for d in dets:
            d.close()
        if save_to is not None and not complete and findings.done > 0 and findings.layout is not None:
            _collect(take, findings, findings.done).save(save_to)  # the frames read before the error are not lost
    raw = _collect(take, findings, take.n_frames)
    if save_to is not None:
        raw.save(save_to)
    if len(findings.failures) == take.n_cameras:
        detail = "; ".join(f"{f['camera']} at video frame {f['frame']}: {f['error']}" for f in raw.failures)
        raise InputError(f"detector {findings.name} failed on every camera ({detail})"
                         + (f"; the detections before the failures are in {save_to}" if save_to else ""))
    return raw


def session_from_detections(raw: RawDetections, person="best", *, person_id="p0", min_confidence: float = 0.0):
    """The :class:`~trophies_graph.session.Session` of :class:`RawDetections`, with masks.

    ``person``: an index or ``"best"`` (one detection per camera and frame,
    :meth:`~trophies_graph.io.openpose.OpenPoseDetections.select`), or a selection made beforehand
    with ``index`` (C, T, H) (the detection of each person per camera and frame, -1 = none),
    ``uv`` and ``conf`` — the multi-view association's
    (:func:`trophies_graph.init.participants.people_session` picks every participant);
    ``person_id``: as :func:`~trophies_graph.io.openpose.to_session`. Masks: label h + 1 = the
    session's person h where that person's detection covered the cell.
    """
    dets = raw.detections
    C, T = dets.keypoints.shape[:2]
    info = {
        "source": raw.detector, "detector": raw.settings, "videos": list(raw.videos),
        "video_frames": [int(f) for f in raw.frames], "fps": raw.fps, "fit": raw.fit,
        "image_maps": {n: raw.image_maps[i].tolist() for i, n in enumerate(raw.camera_names)},
        "mask_stride": raw.mask_stride,
    }
    if raw.failures:
        info["detector_failures"] = list(raw.failures)
    if raw.calibration is not None:
        info["calibration"] = raw.calibration
    else:
        info["intrinsics"] = "nominal (no calibration): f = max(w, h) px, principal point at the image centre"
    session = to_session(dets, raw.cameras, person=person, person_id=person_id, fps=raw.fps,
                         min_confidence=min_confidence, info=info)
    chosen = person.index if hasattr(person, "uv") else dets.select(person)[..., None]  # (C, T, H)
    masks = []
    for c in range(C):
        if not raw.label_grids[c]:
            continue
        ts = sorted(raw.label_grids[c])
        labels = []
        for t in ts:
            g = raw.label_grids[c][t]
            lab = np.zeros_like(g)
            for h in range(chosen.shape[2]):
                if chosen[c, t, h] >= 0:
                    lab[g == chosen[c, t, h] + 1] = h + 1
            labels.append(lab)
        masks.append(PersonMasks(raw.camera_names[c], np.array(ts), np.stack(labels), raw.mask_to_image[c]))
    if masks:
        session = dataclasses.replace(session, masks=tuple(masks))
    return session


def detect_videos(videos: Sequence, detector="mediapipe", calibration=None, *, camera_names: Sequence[str] | None = None,
                  frames=None, fit: str = "exact", mask_stride: int = 8, person: int | str = "best",
                  min_confidence: float = 0.0, progress: bool = True, detector_options: dict | None = None,
                  save_detections=None) -> DetectionResult:
    """Run ``detector`` on synchronized ``videos`` and return the :class:`DetectionResult`.

    ``calibration``: None, a Pose2Sim / anipose TOML or Qualisys path, or a
    :class:`~trophies_graph.io.calibration.Calibration`; its cameras pair with the videos by name
    or camera number (``cam01.mp4`` ↔ ``int_cam01_img``), every camera on both sides. Video and
    calibrated image sizes must agree (``fit="exact"``) unless ``fit="letterbox"`` (see
    :mod:`.video`). ``camera_names`` default to the video file stems. ``frames``: None (all), a
    slice or increasing video frame indices. ``person``: see :func:`session_from_detections`
    (an index or ``"best"``; every participant: :func:`trophies_graph.init.participants.people_session`);
    ``min_confidence``: as :func:`~trophies_graph.io.openpose.to_session`. ``progress``: a tqdm
    bar on stderr. ``save_detections``: a path for every detection (:func:`run_detectors`).
    """
    raw = run_detectors(videos, detector, calibration, camera_names=camera_names, frames=frames, fit=fit,
                        mask_stride=mask_stride, progress=progress, detector_options=detector_options,
                        save_to=save_detections)
    session = session_from_detections(raw, person, min_confidence=min_confidence)
    return DetectionResult(session, raw.videos, raw.frames, raw.image_maps, raw.detect_ms, raw.decode_ms,
                           raw)


def raw_from_openpose(dets, calibration, *, fps: float = 30.0) -> RawDetections:
    """:class:`RawDetections` from detections made elsewhere (an
    :class:`~trophies_graph.io.openpose.OpenPoseDetections`, e.g. OpenPose JSON folders) and a
    calibration (path or :class:`~trophies_graph.io.calibration.Calibration`, paired by camera
    name or number), so that :func:`trophies_graph.pipeline.run.run_detections` can take them:
    no videos, no masks, boxes from the keypoints; keypoints outside the calibrated image become
    missing (as for video detections)."""
    calib = calibration if isinstance(calibration, Calibration) else read_calibration(calibration)
    calib = match_cameras(calib, dets.camera_names, "detections")
    C, T = dets.keypoints.shape[:2]
    kp = dets.keypoints.copy()
    for c, k in enumerate(calib.intrinsics):   # a keypoint outside the image is a guess, not a measurement
        out = ~_in_image(kp[c, ..., :2], (k.width, k.height)) & np.isfinite(kp[c, ..., 0])
        kp[c][out] = np.nan
    dets = dataclasses.replace(dets, keypoints=kp)
    boxes = np.stack([np.stack([boxes_from_keypoints(dets.uv[c, t]) for t in range(T)]) for c in range(C)])
    eye = np.repeat(np.array([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]]), C, axis=0)
    return RawDetections(tuple(dets.camera_names), tuple("" for _ in range(C)), np.asarray(dets.frame_numbers),
                         float(fps), "exact", eye, calib.camera_infos(), str(calib.source), dets, boxes,
                         tuple({} for _ in range(C)), eye.copy(), 1, np.zeros((T, C)), np.zeros(T), (),
                         "openpose", {"layout": dets.layout})

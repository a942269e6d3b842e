"""The video front-end: synchronized videos → a detector per camera → a :class:`Session`.

:func:`detect_videos` reads the videos in lock-step (:mod:`.video`), runs one detector per camera
(:mod:`.protocol`; a name of :data:`DETECTORS` or any callable returning a detector), maps the
keypoints from video pixels to the calibrated image's pixels (``fit``, :func:`.video.image_map`),
and builds the session with :func:`trophies_graph.io.openpose.to_session` (the same person policy,
confidence threshold and camera pairing as for OpenPose JSON), adding the person masks.

- Keypoints outside the picture (the video frame, or after mapping the calibrated image) become
  missing: a detector's guess outside the image is not a measurement.
- Masks: each detector's label image is reduced to a grid of ``mask_stride`` × ``mask_stride``
  pixel cells (a cell takes the label covering most of it) and stored as
  :class:`~trophies_graph.session.PersonMasks` with the ``to_image`` affine from grid pixels to
  calibrated image pixels; label 1 = the session's person (the detection the policy picked).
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
from trophies_graph.detect.protocol import Detector, check_detection, detector_name
from trophies_graph.errors import InputError, check_name
from trophies_graph.io.calibration import Calibration, match_cameras, read_calibration
from trophies_graph.io.openpose import OpenPoseDetections, to_session
from trophies_graph.io.video import FITS, SyncedVideos, frame_selection, image_map, open_videos
from trophies_graph.session import CameraInfo, PersonMasks, apply_affine, resize_affine

__all__ = ["DETECTORS", "DetectionResult", "detect_videos", "detector_factory", "downsample_labels"]

#: Confidence (MediaPipe visibility) a detection needs to count as seen (reprojection figures, coverage).
REPROJ_MIN_CONFIDENCE = 0.5

#: Detector name → "module:class" (imported only when used; optional packages stay optional).
DETECTORS = {"mediapipe": "trophies_graph.detect.mediapipe_pose:MediaPipePose"}


@dataclass
class DetectionResult:
    """What :func:`detect_videos` produced.

    - ``session``: the :class:`~trophies_graph.session.Session` (C cameras, T frames, one person).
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


def detect_videos(videos: Sequence, detector="mediapipe", calibration=None, *, camera_names: Sequence[str] | None = None,
                  frames=None, fit: str = "exact", mask_stride: int = 8, person: int | str = "best",
                  min_confidence: float = 0.0, progress: bool = True, detector_options: dict | None = None
                  ) -> DetectionResult:
    """Run ``detector`` on synchronized ``videos`` and return the :class:`DetectionResult`.

    ``calibration``: None, a Pose2Sim / anipose TOML or Qualisys path, or a
    :class:`~trophies_graph.io.calibration.Calibration`; its cameras pair with the videos by name
    or camera number (``cam01.mp4`` ↔ ``int_cam01_img``), every camera on both sides. Video and
    calibrated image sizes must agree (``fit="exact"``) unless ``fit="letterbox"`` (see
    :mod:`.video`). ``camera_names`` default to the video file stems. ``frames``: None (all), a
    slice or increasing video frame indices. ``person`` / ``min_confidence``: as
    :func:`~trophies_graph.io.openpose.to_session`. ``progress``: a tqdm bar on stderr.
    """
    from tqdm import tqdm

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
    make = detector_factory(detector, **(detector_options or {}))
    sv = open_videos(videos, frames)
    idx = frame_selection(frames, sv.n_frames)
    C, T = len(videos), len(idx)

    calib = None
    if calibration is not None:
        calib = calibration if isinstance(calibration, Calibration) else read_calibration(calibration)
        calib = match_cameras(calib, names, "videos")
        maps = np.stack([image_map(v, calib, n, fit, f) for v, n, f in zip(sv.infos, names, sv.first_frames)])
        sizes = [(k.width, k.height) for k in calib.intrinsics]
    else:
        maps = np.repeat(np.array([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]]), C, axis=0)
        sizes = [(v.width, v.height) for v in sv.infos]

    dets, reader = [], None
    try:
        for _ in range(C):
            dets.append(make())
        for d in dets:
            if not isinstance(d, Detector):
                raise InputError(f"detector {detector_name(d)}: does not follow the Detector protocol "
                                 "(needs layout, detect(frame_bgr) and close())")
        layout = dets[0].layout
        check_name(layout, f"keypoint layout of detector {detector_name(dets[0])}", tuple(LAYOUTS))
        if any(d.layout != layout for d in dets):
            raise InputError(f"detectors disagree on the layout: {[d.layout for d in dets]}")
        name = detector_name(dets[0])
        K = len(LAYOUTS[layout])
        found: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(C)]
        grids: list[dict[int, np.ndarray]] = [{} for _ in range(C)]
        detect_ms, decode_ms = np.zeros((T, C)), np.zeros(T)
        reader = sv.read(idx)
        bar = tqdm(total=T, desc=f"detect ({name}, {C} cameras)", unit="frame", disable=not progress,
                   file=sys.stderr, dynamic_ncols=True)
        with bar:
            for t in range(T):
                t0 = time.perf_counter()
                frame_no, imgs = next(reader)
                decode_ms[t] = 1e3 * (time.perf_counter() - t0)
                for c, (d, img) in enumerate(zip(dets, imgs)):
                    t1 = time.perf_counter()
                    out = d.detect(img)
                    detect_ms[t, c] = 1e3 * (time.perf_counter() - t1)
                    where = f"detector {name} on {videos[c]} frame {frame_no}"
                    uv, conf, mask = check_detection(out, layout, img.shape[:2], where)
                    uv_c = _to_calibrated(uv, maps[c], img.shape[1::-1], sizes[c])
                    found[c].append((uv_c, np.where(np.isnan(uv_c[..., 0]), 0.0, conf)))
                    if mask is not None:
                        grids[c][t] = downsample_labels(mask, stride)
                bar.set_postfix_str(f"{detect_ms[:t + 1].mean():.0f} ms/frame/camera", refresh=False)
                bar.update(1)
    finally:
        if reader is not None:
            reader.close()
        for d in dets:
            d.close()

    n_people = np.array([[len(u) for u, _ in cam] for cam in found], dtype=np.int64)
    P = max(int(n_people.max()), 1)
    kp = np.full((C, T, P, K, 3), np.nan)
    for c in range(C):
        for t, (uv, conf) in enumerate(found[c]):
            kp[c, t, :len(uv), :, :2] = uv
            kp[c, t, :len(uv), :, 2] = np.where(np.isnan(uv[..., 0]), np.nan, conf)
    files = tuple(tuple(f"{v} frame {int(f)}" for f in idx) for v in videos)
    dets_all = OpenPoseDetections(names, layout, kp, n_people, files, idx.copy())
    info = {
        "source": name, "detector": getattr(dets[0], "settings", {}), "videos": videos,
        "video_frames": [int(f) for f in idx], "fps": sv.fps, "fit": fit,
        "image_maps": {n: maps[i].tolist() for i, n in enumerate(names)},
        "mask_stride": stride,
    }
    cameras = calib if calib is not None else _nominal_cameras(sv, names)
    if calib is None:
        info["intrinsics"] = "nominal (no calibration): f = max(w, h) px, principal point at the image centre"
    session = to_session(dets_all, cameras, person=person, fps=sv.fps, min_confidence=min_confidence, info=info)

    chosen = dets_all.select(person)  # (C, T) detection index per camera and frame, −1 = none
    masks = []
    for c in range(C):
        if not grids[c]:
            continue
        ts = sorted(grids[c])
        labels = np.stack([(grids[c][t] == chosen[c, t] + 1) & (chosen[c, t] >= 0) for t in ts]).astype(np.uint8)
        masks.append(PersonMasks(names[c], np.array(ts), labels, _compose(maps[c], resize_affine(stride))))
    if masks:
        session = dataclasses.replace(session, masks=tuple(masks))
    return DetectionResult(session, tuple(videos), idx, maps, detect_ms, decode_ms)

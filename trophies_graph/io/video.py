"""Synchronized videos: open and check them, read them frame by frame in lock-step, and map
video pixels to the pixels of the calibrated image.

Pixels: origin at the centre of the top-left pixel, u right, v down (OpenCV). Frame ``t`` of
every video is the same instant (the videos are synchronized by frame index); :func:`open_videos`
checks that they can be opened and decoded and agree on frame count and frame rate.

Image maps (``fit``), from a video of w × h px to the calibrated image of W × H px:

- ``"exact"``: the sizes must be equal (identity map); otherwise :class:`InputError`.
- ``"letterbox"``: the calibrated image was scaled uniformly by ``s = min(w/W, h/H)`` to fit the
  video and centred on black bars (what video editors do when exporting to a standard size, e.g.
  1088×1920 → 1080×1920 with 7 px bars at top and bottom). Checked: the bars must be dark in the
  first frame, else the video was cropped or stretched instead and this map would be wrong.
  Equal sizes give the identity map.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from trophies_graph.errors import InputError
from trophies_graph.io.calibration import check_image_size

# FFmpeg's own messages (e.g. "moov atom not found") go straight to stderr; the reader reports
# every failure itself, naming the file, so FFmpeg stays quiet unless the user asks otherwise.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

__all__ = ["FITS", "SyncedVideos", "VideoInfo", "image_map", "open_videos", "frame_selection"]

FITS = ("exact", "letterbox")
#: Mean grey level (0–255) above which a letterbox bar is not black.
BAR_MAX_LEVEL = 16.0


@dataclass(frozen=True)
class VideoInfo:
    """One video: ``path``, ``width`` × ``height`` (px), ``n_frames`` (the container's count), ``fps``."""

    path: str
    width: int
    height: int
    n_frames: int
    fps: float


def _cv2():
    import cv2

    return cv2


def _probe(path: Path) -> tuple[VideoInfo, np.ndarray]:
    """Open ``path``, read its first frame; (info, first frame BGR). Raises :class:`InputError`."""
    cv2 = _cv2()
    if not path.is_file():
        raise InputError(f"{path}: no such video file")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise InputError(f"{path}: cannot be opened as a video (OpenCV/FFmpeg found no decodable video "
                             "stream); check that the file is a complete video, e.g. with ffprobe")
        ok, frame = cap.read()
        if not ok or frame is None:
            raise InputError(f"{path}: opens but no frame can be decoded (empty or corrupt video)")
        n = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
        fps = float(cap.get(cv2.CAP_PROP_FPS))
    finally:
        cap.release()
    h, w = frame.shape[:2]
    if n <= 0:
        raise InputError(f"{path}: the container does not state its frame count; re-encode it (e.g. ffmpeg -i IN OUT.mp4)")
    if not math.isfinite(fps) or fps <= 0:
        raise InputError(f"{path}: the container does not state a frame rate; re-encode it with one")
    return VideoInfo(str(path), int(w), int(h), n, fps), frame


def frame_selection(frames, n_frames: int, what: str = "frames") -> np.ndarray:
    """Video frame indices (N,) int64 from None (all ``n_frames``), a slice, or a sequence of
    strictly increasing indices in 0..n_frames−1."""
    if frames is None:
        idx = np.arange(n_frames)
    elif isinstance(frames, slice):
        idx = np.arange(*frames.indices(n_frames))
    else:
        try:
            idx = np.asarray(list(frames))
        except TypeError:
            raise InputError(f"{what}: expected None, a slice or a sequence of frame indices, got {frames!r}") from None
        if idx.size and idx.dtype.kind not in "iu":
            raise InputError(f"{what}: frame indices must be integers, got {idx.dtype.name}")
    idx = idx.astype(np.int64)
    if idx.size == 0:
        raise InputError(f"{what}: selects no frame (videos have {n_frames})")
    if (np.diff(idx) <= 0).any() or idx[0] < 0:
        raise InputError(f"{what}: frame indices must be non-negative and strictly increasing")
    if idx[-1] >= n_frames:
        raise InputError(f"{what}: frame {int(idx[-1])} out of range; the videos have {n_frames} frames (0..{n_frames - 1})")
    return idx


def image_map(video: VideoInfo, calibration, camera: str, fit: str,
              first_frame: np.ndarray | None = None) -> np.ndarray:
    """(2, 3) affine from ``video`` pixels to the pixels of ``camera``'s calibrated image in
    ``calibration`` (a :class:`~trophies_graph.io.calibration.Calibration`), for ``fit`` in
    :data:`FITS` (see the module docstring); ``first_frame`` (BGR) is checked for dark bars under
    ``"letterbox"``. Raises :class:`InputError` naming the video and the calibration file."""
    if fit not in FITS:
        raise InputError(f"fit: one of {', '.join(FITS)}, got {fit!r}")
    k = calibration.intrinsics[calibration.index(camera)]
    W, H = k.width, k.height
    if (video.width, video.height) == (W, H):
        return np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    if fit == "exact":
        try:
            check_image_size(calibration, camera, video.width, video.height, video.path)
        except InputError as exc:
            raise InputError(f"{exc}; if the video is the calibrated image scaled to fit with black bars "
                             "(letterboxed), use fit='letterbox' (--fit letterbox)") from None
    s = min(video.width / W, video.height / H)
    ox, oy = 0.5 * (video.width - s * W), 0.5 * (video.height - s * H)
    if first_frame is not None:
        _check_bars(first_frame, ox, oy, video, W, H)
    # continuous (corner-origin) coordinates x = u + 0.5: x_video = s·x_calib + o
    return np.array([[1.0 / s, 0.0, (0.5 - ox) / s - 0.5], [0.0, 1.0 / s, (0.5 - oy) / s - 0.5]])


def _check_bars(frame: np.ndarray, ox: float, oy: float, video: VideoInfo, W: int, H: int) -> None:
    grey = frame.astype(np.float64).mean(axis=-1) if frame.ndim == 3 else frame.astype(np.float64)
    bars = []
    ny, nx = int(math.floor(oy)), int(math.floor(ox))
    if ny >= 1:
        bars += [("top", grey[:ny]), ("bottom", grey[grey.shape[0] - ny:])]
    if nx >= 1:
        bars += [("left", grey[:, :nx]), ("right", grey[:, grey.shape[1] - nx:])]
    for side, px in bars:
        level = float(px.mean())
        if level > BAR_MAX_LEVEL:
            raise InputError(
                f"{video.path}: fit='letterbox' expects black bars of {max(ny, nx)} px at the {side} of this "
                f"{video.width}×{video.height} video (the {W}×{H} px calibrated image scaled to fit), but their "
                f"mean grey level is {level:.0f}/255; the video was cropped or stretched, not letterboxed: "
                "recalibrate at the video's size")


class SyncedVideos:
    """Synchronized videos read in lock-step (see :func:`open_videos`).

    ``infos`` (C,) :class:`VideoInfo`; ``first_frames`` (C,) the first frame of each (BGR);
    ``fps`` the common frame rate. Iterate with :meth:`read` (yields (t, [frame per video]))."""

    def __init__(self, infos: Sequence[VideoInfo], first_frames: Sequence[np.ndarray]):
        self.infos = tuple(infos)
        self.first_frames = tuple(first_frames)
        self.fps = self.infos[0].fps

    @property
    def n_frames(self) -> int:
        """Frames common to every video."""
        return min(v.n_frames for v in self.infos)

    def read(self, frames: np.ndarray):
        """Yield (t, frames BGR list, one per video) for the video frame indices ``frames``
        (strictly increasing), decoding sequentially. A video that ends early raises
        :class:`InputError` naming it (truncated file)."""
        cv2 = _cv2()
        caps = [cv2.VideoCapture(v.path) for v in self.infos]
        try:
            want = iter(frames)
            target = next(want, None)
            t = 0
            while target is not None:
                imgs = []
                for cap, v in zip(caps, self.infos):
                    ok, img = cap.read()
                    if not ok or img is None:
                        raise InputError(f"{v.path}: ended after {t} frames although its container declares "
                                         f"{v.n_frames} (truncated or corrupt video); re-encode it or pass "
                                         f"frames=range(0, {t})")
                    if img.shape[:2] != (v.height, v.width):
                        raise InputError(f"{v.path}: frame {t} is {img.shape[1]}×{img.shape[0]} px, the first frame "
                                         f"{v.width}×{v.height} px (size changes inside the video)")
                    imgs.append(img)
                if t == target:
                    yield t, imgs
                    target = next(want, None)
                t += 1
        finally:
            for cap in caps:
                cap.release()


def open_videos(paths: Sequence, frames=None) -> SyncedVideos:
    """Open synchronized videos and check them: each exists, opens and decodes; all have the same
    frame rate and the same number of frames. Unequal counts are accepted only when ``frames``
    (None, a slice or indices) lies inside the shortest video; otherwise :class:`InputError`
    lists every video's count."""
    paths = [Path(p) for p in paths]
    if not paths:
        raise InputError("videos: none given")
    probed = [_probe(p) for p in paths]
    infos = [p[0] for p in probed]
    fps = [v.fps for v in infos]
    if max(fps) - min(fps) > 1e-3 * max(fps):
        detail = ", ".join(f"{v.path} ({v.fps:g} fps)" for v in infos)
        raise InputError(f"frame rates differ: {detail}; synchronized videos must share one frame rate")
    counts = [v.n_frames for v in infos]
    if len(set(counts)) != 1:
        detail = ", ".join(f"{v.path} ({v.n_frames} frames)" for v in infos)
        short = [v.path for v in infos if v.n_frames < max(counts)]
        ok = frames is not None
        if ok:
            try:
                frame_selection(frames, min(counts))
            except InputError:
                ok = False
        if not ok:
            raise InputError(f"{', '.join(short)}: fewer frames than the others ({detail}); synchronized videos "
                             f"need one frame per instant in each: trim them, or select frames inside the "
                             f"shortest, e.g. frames=range(0, {min(counts)}) (--frames 0:{min(counts)})")
    return SyncedVideos(infos, [p[1] for p in probed])

"""TRC files (OpenSim / Pose2Sim marker trajectories): write our 3D keypoints, read theirs.

Layout: tab-separated; line 1 ``PathFileType 4 (X/Y/Z) <name>``; line 2 the header names and
line 3 their values (DataRate, CameraRate, NumFrames, NumMarkers, Units, OrigDataRate,
OrigDataStartFrame, OrigNumFrames); line 4 ``Frame# Time`` and the marker names (each followed by
two empty columns); line 5 ``X1 Y1 Z1 X2 ...``; then one row per frame: frame number, time (s),
X Y Z per marker. A missing marker is written as empty fields (read back as NaN).

Frames: our world is z up. Pose2Sim / OpenSim TRC files are **y up**: TRC (X, Y, Z) = world
(Y, Z, X). ``y_up=True`` (default) applies that permutation on write and its inverse on read, so
arrays in and out of this module are always in our z-up world, in metres (a TRC in mm is
converted on read).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from trophies_graph.body.layouts import layout_names
from trophies_graph.errors import InputError, check_array
from trophies_graph.storage import atomic_path

__all__ = ["TRCData", "read_trc", "write_trc", "write_person_trc", "TRC_FROM_WORLD", "WORLD_FROM_TRC", "POSE2SIM_MARKERS",
           "canonical_marker_name"]

#: Column permutation: TRC (X, Y, Z) = world[..., TRC_FROM_WORLD] for a y-up TRC.
TRC_FROM_WORLD = (1, 2, 0)
#: world = trc[..., WORLD_FROM_TRC]
WORLD_FROM_TRC = (2, 0, 1)

_UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}

#: Pose2Sim / OpenPose BODY_25(B) marker names that are not ``L``/``R`` + a CamelCase body part,
#: and their canonical keypoint names (:mod:`trophies_graph.body.layouts`).
POSE2SIM_MARKERS: dict[str, str] = {"Nose": "nose", "Neck": "neck", "Head": "head_top", "MidHip": "mid_hip"}


def canonical_marker_name(name: str) -> str:
    """Canonical keypoint name of a Pose2Sim marker: ``LBigToe`` → ``left_big_toe``, ``RHeel`` →
    ``right_heel``, ``Head`` → ``head_top`` (BODY_25B's head top), ``Neck`` → ``neck``; a name
    that follows neither rule is returned in snake case (``Foo`` → ``foo``)."""
    if name in POSE2SIM_MARKERS:
        return POSE2SIM_MARKERS[name]
    side = ""
    if len(name) > 1 and name[0] in "LR" and name[1].isupper():
        side, name = ("left_" if name[0] == "L" else "right_"), name[1:]
    snake = "".join(("_" + c.lower()) if c.isupper() and i else c.lower() for i, c in enumerate(name))
    return side + snake


@dataclass
class TRCData:
    """Marker trajectories read from a TRC file.

    ``points`` (T, K, 3) world z-up metres (NaN = missing), ``names`` (K,), ``rate`` (Hz),
    ``frames`` (T,) int frame numbers, ``times`` (T,) s, ``source`` the file.
    """

    points: np.ndarray
    names: tuple[str, ...]
    rate: float
    frames: np.ndarray
    times: np.ndarray
    source: str | None = None

    def in_layout(self, layout: str) -> np.ndarray:
        """(T, K, 3) the markers in the order of keypoint ``layout`` (canonical names through
        :func:`canonical_marker_name`); NaN for layout keypoints the file lacks. InputError when
        no marker belongs to the layout."""
        names = layout_names(layout)
        col = {canonical_marker_name(n): i for i, n in enumerate(self.names)}
        out = np.full((len(self.points), len(names), 3), np.nan)
        hit = [k for k, n in enumerate(names) if n in col]
        if not hit:
            raise InputError(f"{self.source or 'TRC'}: no marker of layout {layout!r}; markers: {list(self.names)}")
        for k in hit:
            out[:, k] = self.points[:, col[names[k]]]
        return out

    def index(self, names: Sequence[str]) -> np.ndarray:
        """Column index of each of ``names`` (InputError listing what the file has)."""
        missing = [n for n in names if n not in self.names]
        if missing:
            raise InputError(f"{self.source or 'TRC'}: no markers {missing}; markers: {list(self.names)}")
        return np.array([self.names.index(n) for n in names])


def _fmt(x: float) -> str:
    return "" if not math.isfinite(x) else repr(float(x))


def write_trc(path, points, names: Sequence[str], rate: float, *, y_up: bool = True,
              start_frame: int = 1, units: str = "m", times=None) -> Path:
    """Write ``points`` (T, K, 3) (world z up, metres; NaN = missing) as a TRC, atomically.

    ``y_up=True`` writes Pose2Sim's y-up axes (TRC (X, Y, Z) = world (Y, Z, X)). ``units`` "m"
    or "mm" (values scaled accordingly). Frame numbers start at ``start_frame``; the time
    column is ``times`` (T,) s when given, else ``n / rate`` for frame number n, as Pose2Sim
    writes it.
    """
    path = Path(path)
    P = check_array(points, f"{path}: points (T, K, 3)", (None, None, 3), finite=False)
    T, K, _ = P.shape
    names = [str(n) for n in names]
    if len(names) != K:
        raise InputError(f"{path}: {len(names)} marker names for {K} markers")
    if any(not n or "\t" in n or "\n" in n for n in names):
        raise InputError(f"{path}: marker names must be non-empty without tabs or newlines: {names}")
    if units not in ("m", "mm"):
        raise InputError(f"{path}: units must be 'm' or 'mm', got {units!r}")
    if not (rate > 0 and math.isfinite(rate)):
        raise InputError(f"{path}: rate must be a positive number of Hz, got {rate}")
    if np.isinf(P).any():
        raise InputError(f"{path}: points contain inf (use NaN for missing)")
    if times is not None:
        times = check_array(times, f"{path}: times (T,)", (T,))
    data = P[..., list(TRC_FROM_WORLD)] if y_up else P
    data = data / _UNITS[units]
    r = f"{rate:g}"
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{r}\t{r}\t{T}\t{K}\t{units}\t{r}\t{start_frame}\t{T}",
        "Frame#\tTime\t" + "\t".join(f"{n}\t\t" for n in names),
        "\t\t" + "\t".join(f"X{k + 1}\tY{k + 1}\tZ{k + 1}" for k in range(K)),
    ]
    for t in range(T):
        n = start_frame + t
        tt = n / rate if times is None else float(times[t])
        lines.append(f"{n}\t{tt!r}\t" + "\t".join(_fmt(x) for x in data[t].ravel()))
    text = "\n".join(lines) + "\n"
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="\n") as f:
            f.write(text)
    return path


def write_person_trc(path, motion, rate: float, times=None, *, units: str = "m") -> Path:
    """A person's keypoints (:class:`~trophies_graph.io.motion.PersonMotion`, the session
    layout's names as markers; the model's joints without a session) as a y-up TRC; frames where
    the person is absent are empty fields."""
    pts = np.array(motion.keypoints, dtype=np.float64)
    pts[~np.asarray(motion.present, bool)] = np.nan
    return write_trc(path, pts, motion.keypoint_names, rate, y_up=True, units=units, times=times)


def read_trc(path, *, y_up: bool = True) -> TRCData:
    """Read a TRC file into our z-up world in metres (see the module docstring).

    Raises :class:`InputError` naming the file for a missing or malformed header, a row with the
    wrong number of columns, a NumFrames that disagrees with the rows, or unknown units.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such TRC file")
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read TRC ({exc})") from None
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise InputError(f"{path}: not a TRC file (expected 'PathFileType' and a 5-line header)")
    keys = lines[1].split("\t")
    vals = lines[2].split("\t")
    header = dict(zip([k.strip() for k in keys], [v.strip() for v in vals]))
    try:
        rate = float(header["DataRate"])
        n_frames = int(header["NumFrames"])
        n_markers = int(header["NumMarkers"])
    except (KeyError, ValueError) as exc:
        raise InputError(f"{path}: TRC header lacks a valid DataRate / NumFrames / NumMarkers ({exc})") from None
    units = header.get("Units", "m")
    if units not in _UNITS:
        raise InputError(f"{path}: unknown TRC units {units!r} (expected one of {list(_UNITS)})")
    names = tuple(n.strip() for n in lines[3].split("\t")[2:] if n.strip())
    if len(names) != n_markers:
        raise InputError(f"{path}: header says {n_markers} markers, the name line has {len(names)}")
    rows = [ln for ln in lines[5:] if ln.strip()]
    if len(rows) != n_frames:
        raise InputError(f"{path}: header says {n_frames} frames, the file has {len(rows)} data rows "
                         "(truncated file?)")
    ncol = 2 + 3 * n_markers
    frames = np.zeros(n_frames, dtype=np.int64)
    times = np.zeros(n_frames)
    data = np.full((n_frames, 3 * n_markers), np.nan)
    for t, ln in enumerate(rows):
        f = ln.split("\t")
        if len(f) > ncol and all(not x.strip() for x in f[ncol:]):
            f = f[:ncol]
        if len(f) != ncol:
            raise InputError(f"{path}: data row {t + 1} (line {t + 6}) has {len(f)} columns, expected {ncol}")
        try:
            frames[t] = int(float(f[0]))
            times[t] = float(f[1])
            data[t] = [float(x) if x.strip() else np.nan for x in f[2:]]
        except ValueError as exc:
            raise InputError(f"{path}: data row {t + 1} (line {t + 6}) is not numeric ({exc})") from None
    pts = data.reshape(n_frames, n_markers, 3) * _UNITS[units]
    if y_up:
        pts = pts[..., list(WORLD_FROM_TRC)]
    return TRCData(np.ascontiguousarray(pts), names, rate, frames, times, str(path))

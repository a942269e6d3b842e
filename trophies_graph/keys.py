"""The one place graph keys come from.

gtsam keys are a letter (8 bits) and an index (56 bits). Each variable kind has its own letter;
person / camera and frame are packed into the index as ``owner << 32 | frame`` so 26 letters are
never the limit. ``describe(key)`` inverts every key (tested round trip).

Letters: ``x`` root pose (person h, frame t) · ``q`` joint rotations θ (h, t) · ``b`` shape β
(h, or h and t for per-frame shape) · ``c`` camera pose (camera i, frame t; t = 0 for static) ·
``p`` scene point j · ``s`` Sim(3) of a source · ``g`` ground plane · ``o`` keypoint offsets (h)
· ``e`` head-to-camera offset (camera i) · ``a`` log-scale of a depth view (depth source, frame)
· ``l`` log-scale of a camera's trajectory (camera i; the online estimator's moving cameras) ·
``d`` keypoint displacements δ (person h, frame t).
"""

from __future__ import annotations

import gtsam

from trophies_graph.errors import InputError

_KINDS = {"x": "root", "q": "theta", "b": "shape", "c": "camera", "p": "point", "s": "sim3",
          "g": "plane", "o": "offsets", "e": "head_camera",
          "a": "depth_scale", "l": "trajectory_scale", "d": "displacement"}
_LETTER = {v: k for k, v in _KINDS.items()}
_FRAME_BITS = 32
_MAX_FRAME = (1 << _FRAME_BITS) - 1
_MAX_OWNER = (1 << (56 - _FRAME_BITS)) - 1


def _pack(kind: str, owner: int, frame: int = 0) -> int:
    if not (0 <= owner <= _MAX_OWNER and 0 <= frame <= _MAX_FRAME):
        raise InputError(f"{kind} key: owner {owner} or frame {frame} out of range")
    return gtsam.symbol(_LETTER[kind], (int(owner) << _FRAME_BITS) | int(frame))


def root(h: int, t: int) -> int:
    return _pack("root", h, t)


def theta(h: int, t: int) -> int:
    return _pack("theta", h, t)


def shape(h: int, t: int = 0) -> int:
    return _pack("shape", h, t)


def camera(i: int, t: int = 0) -> int:
    return _pack("camera", i, t)


def point(j: int) -> int:
    return _pack("point", 0, j)


def sim3(source: int) -> int:
    return _pack("sim3", source)


def plane(index: int = 0) -> int:
    return _pack("plane", index)


def offsets(h: int) -> int:
    return _pack("offsets", h)


def displacement(h: int, t: int) -> int:
    return _pack("displacement", h, t)


def head_camera(i: int) -> int:
    return _pack("head_camera", i)


def depth_scale(source: int, t: int = 0) -> int:
    return _pack("depth_scale", source, t)


def trajectory_scale(i: int) -> int:
    return _pack("trajectory_scale", i)


def describe(key: int) -> tuple[str, int, int]:
    """(kind, owner, frame) of a key made here; raises InputError for a foreign key."""
    s = gtsam.Symbol(key)
    letter = chr(s.chr())
    if letter not in _KINDS:
        raise InputError(f"key {gtsam.DefaultKeyFormatter(key)} was not made by trophies_graph.keys")
    idx = s.index()
    return _KINDS[letter], idx >> _FRAME_BITS, idx & _MAX_FRAME

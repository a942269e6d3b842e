"""C3D marker files (biomechanics: Vicon, Qualisys, OpenSim's C3D adapter, Mokka), written with
``ezc3d`` (optional extra ``c3d``).

Conventions of the files written here:

- axes: our world as it is, **z up** (x, y horizontal, right-handed) — the usual lab convention
  of C3D files; no axis permutation (unlike TRC, which Pose2Sim writes y up);
- units: **millimetres** (``POINT:UNITS = "mm"``), float32 storage (≈ 1e-4 mm rounding);
- rate: ``POINT:RATE`` = the estimate's frame rate (Hz); the header's first frame is 1;
- markers: ``POINT:LABELS`` = the session layout's keypoint names (the model's joint names
  without a session), in that order;
- missing: a frame where the person is absent is written as NaN coordinates (ezc3d's missing
  point), which ezc3d reads back as NaN.

Only points are written (no analog channels, no force plates).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from trophies_graph.errors import InputError, check_array, import_optional
from trophies_graph.storage import atomic_path

__all__ = ["write_c3d", "write_person_c3d", "C3D_UNITS"]

C3D_UNITS = "mm"


def write_c3d(path, points, names: Sequence[str], rate: float) -> Path:
    """Write ``points`` (T, K, 3) world z-up metres (NaN = missing) as a C3D in mm, atomically."""
    ezc3d = import_optional("ezc3d", "c3d", "C3D export")
    path = Path(path)
    P = check_array(points, f"{path}: points (T, K, 3)", (None, None, 3), finite=False)
    T, K, _ = P.shape
    names = [str(n) for n in names]
    if len(names) != K or len(set(names)) != K or any(not n for n in names):
        raise InputError(f"{path}: {K} markers need {K} distinct non-empty names, got {names}")
    if not (rate > 0 and np.isfinite(rate)):
        raise InputError(f"{path}: rate must be a positive number of Hz, got {rate}")
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(rate)]
    c["parameters"]["POINT"]["LABELS"]["value"] = names
    c.add_parameter("POINT", "UNITS", [C3D_UNITS])
    data = np.ones((4, K, T))
    data[:3] = np.transpose(P, (2, 1, 0)) * 1e3
    c["data"]["points"] = data
    with atomic_path(path) as tmp:
        c.write(str(tmp))
    return path


def write_person_c3d(path, motion, rate: float) -> Path:
    """A person's keypoints (:class:`~trophies_graph.io.motion.PersonMotion`) as a C3D; absent
    frames are missing points."""
    pts = np.array(motion.keypoints, dtype=np.float64)
    pts[~np.asarray(motion.present, bool)] = np.nan
    return write_c3d(path, pts, motion.keypoint_names, rate)

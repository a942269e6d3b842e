"""IMU gravity (Aria glasses, phones) → gravity direction in one camera's frame.

Fields read: readings (N, 3) in the IMU frame (array, tensor, or a ``.csv`` / ``.txt`` / ``.npy``
file whose rows are ``t x y z`` or ``x y z``), and how to read them:

- ``convention="specific_force"`` (default): what an accelerometer (and Android's
  ``TYPE_GRAVITY``) reports at rest, the reaction to gravity, pointing **up**;
  ``"gravity"``: a vector pointing **down** (iOS ``CMDeviceMotion.gravity``);
- ``c_R_imu`` (3×3): IMU axes → camera axes (OpenCV). ``"phone_back_camera"`` is the usual
  phone case (device x right, y up, z out of the screen; the back camera looks along −z):
  diag(1, −1, −1). Aria: from the device calibration (``T_camera_imu``'s rotation).

Output: the unit gravity direction in the camera frame, pointing down (the session's
``CameraInfo.gravity``): static cameras one (3,) vector (mean of all readings), moving cameras
(T, 3) per frame (mean of the readings within half a frame period of each frame time, NaN rows
where there is none; or one reading per frame), with ``sigma`` its one-sigma angular error (1°).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from trophies_graph.frontends._common import FrontendError, as_float, load_file

_DEG = np.pi / 180.0
PRESETS = {"identity": np.eye(3), "phone_back_camera": np.diag([1.0, -1.0, -1.0])}


@dataclass(frozen=True, eq=False)
class Gravity:
    """``gravity`` (3,) or (T, 3) unit vectors (down) in ``camera``'s frame; ``sigma`` rad."""

    frontend: str
    camera: str
    gravity: np.ndarray
    sigma: float


def read_gravity(readings, *, camera: str, frontend: str = "imu", c_R_imu="identity",
                 convention: str = "specific_force", static: bool = True, timestamps=None, times=None,
                 n_frames: int | None = None, sigma: float = 1.0 * _DEG) -> Gravity:
    """IMU readings of one camera's device → :class:`Gravity` (see the module docstring)."""
    fe = frontend
    if isinstance(readings, (str, Path)):
        readings = load_file(readings, fe)
    a = as_float(readings, fe, "readings", finite=True, fix="pass N×3 readings (or N×4 with timestamps first)")
    if a.ndim == 1 and a.shape == (3,):
        a = a[None]
    if a.ndim != 2 or a.shape[1] not in (3, 4):
        raise FrontendError(fe, "readings", f"expected N×3 or N×4, got {'×'.join(map(str, a.shape))}",
                            "pass one x y z reading per row (timestamps first for N×4)")
    if a.shape[1] == 4:
        if timestamps is None:
            timestamps = a[:, 0]
        a = a[:, 1:]
    if isinstance(c_R_imu, str):
        if c_R_imu not in PRESETS:
            raise FrontendError(fe, "c_R_imu", f"unknown preset {c_R_imu!r}", f"pass a 3×3 rotation or one of {list(PRESETS)}")
        R = PRESETS[c_R_imu]
    else:
        R = as_float(c_R_imu, fe, "c_R_imu", (3, 3), dims="3×3", finite=True)
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) <= 0:
            raise FrontendError(fe, "c_R_imu", "not a rotation matrix", "pass the IMU → camera rotation (3×3, det +1)")
    if convention not in ("specific_force", "gravity"):
        raise FrontendError(fe, "convention", f"unknown convention {convention!r}",
                            "pass 'specific_force' (reading points up, accelerometers) or 'gravity' (points down)")
    norm = np.linalg.norm(a, axis=1)
    if (norm < 1e-9).any():
        raise FrontendError(fe, "readings", f"zero reading at row {int(np.argmax(norm < 1e-9))}", "drop empty readings")
    down = (a if convention == "gravity" else -a) / norm[:, None]
    g = down @ R.T
    if static:
        m = g.mean(axis=0)
        if np.linalg.norm(m) < 0.5:
            raise FrontendError(fe, "readings", "readings disagree (their mean direction is ill-defined) for a static "
                                "camera", "pass readings of a static device, or static=False")
        return Gravity(fe, camera, m / np.linalg.norm(m), sigma)
    if n_frames is None:
        raise FrontendError(fe, "n_frames", "needed for a moving camera", "pass n_frames (and times with timestamps)")
    out = np.full((n_frames, 3), np.nan)
    if timestamps is None:
        if len(g) != n_frames:
            raise FrontendError(fe, "readings", f"{len(g)} readings for {n_frames} frames and no timestamps",
                                "pass one reading per frame, or timestamps= with times=")
        out[:] = g
    else:
        ts = as_float(timestamps, fe, "timestamps", (len(g),), finite=True, ints_ok=True)
        if times is None:
            raise FrontendError(fe, "times", "timestamps given without the session's frame times",
                                "pass times=(T,) seconds of the session frames")
        tm = as_float(times, fe, "times", (n_frames,), finite=True, ints_ok=True)
        half = 0.5 * (float(np.median(np.diff(tm))) if n_frames > 1 else 1.0)
        for t in range(n_frames):
            sel = np.abs(ts - tm[t]) <= half
            if sel.any():
                m = g[sel].mean(axis=0)
                out[t] = m / np.linalg.norm(m)
    return Gravity(fe, camera, out, sigma)

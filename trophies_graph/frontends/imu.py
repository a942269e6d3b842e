"""IMU gravity (Aria glasses, phones) → gravity direction in one camera's frame.

Fields read: readings (N, 3) in the IMU frame (array, tensor, ``.npy``, or a ``.csv`` / ``.txt``
file: rows ``t x y z`` or ``x y z`` without a header, or a header naming the columns,
:func:`read_imu_table`), and how to read them:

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

CSV headers (columns found by name and unit, in any order; the exports checked):

========================= ============================================ ==========================
app / dataset             header                                       read as
========================= ============================================ ==========================
phyphox "Acceleration     ``"Time (s)","Acceleration x (m/s^2)",``     t s, x y z m/s²,
with g" (Raw Data.csv)    ``"Acceleration y (m/s^2)",...,``            specific force
                          ``"Absolute acceleration (m/s^2)"``
phyphox "Acceleration     ``"Linear Acceleration x (m/s^2)"`` ...      refused (no gravity in it)
without g"
Sensor Logger             ``time,seconds_elapsed,z,y,x`` (``time`` ns  t = ``seconds_elapsed`` s,
(TotalAcceleration.csv,   since epoch; x y z m/s², awesome-sensor-     x y z m/s²; Gravity.csv
Gravity.csv)              logger UNITS.md / COORDINATES.md)            points up on Android, down
                                                                       on iOS unless "Standardise
                                                                       Units & Frames" is on:
                                                                       pass ``convention``
Sensor Logger             same header                                  refused when the readings
Accelerometer.csv                                                      average < 3 m/s² (gravity
                                                                       removed)
EuRoC / Kalibr            ``#timestamp [ns],w_RS_S_x [rad s^-1],...,`` t ns → s, a_RS_S_* m/s²
``imu0/data.csv``         ``a_RS_S_x [m s^-2],...``                    (gyroscope columns skipped)
========================= ============================================ ==========================

Units in a name's brackets: s, ms, us, ns for time (a time column without one is seconds);
m/s^2, m s^-2, m/s², g for acceleration (g = 9.80665 m/s²). ``columns=(time, x, y, z)`` names
the columns explicitly (``time`` may be None). A header whose columns cannot be identified, a
linear-acceleration export, and timestamps that are not strictly increasing are a
:class:`~trophies_graph.frontends._common.FrontendError` saying what was found.
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from trophies_graph.frontends._common import FrontendError, as_float, load_file

_DEG = np.pi / 180.0
PRESETS = {"identity": np.eye(3), "phone_back_camera": np.diag([1.0, -1.0, -1.0])}
G0 = 9.80665
_TIME_UNITS = {"s": 1.0, "sec": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9}
_ACC_UNITS = {"m/s^2": 1.0, "m s^-2": 1.0, "m/s²": 1.0, "m/s2": 1.0, "ms^-2": 1.0, "m*s^-2": 1.0, "g": G0}
_TIME_NAMES = ("time", "timestamp", "t", "seconds_elapsed", "time_s", "elapsed")
#: Sensor Logger's header (x y z in m/s², awesome-sensor-logger UNITS.md).
_SENSOR_LOGGER = {"time", "seconds_elapsed", "x", "y", "z"}


@dataclass(frozen=True, eq=False)
class ImuTable:
    """Accelerometer / gravity readings of one file: ``xyz`` (N, 3) (m/s² when ``units_known``),
    ``timestamps`` (N,) s or None, ``columns`` the names used (time, x, y, z)."""

    xyz: np.ndarray
    timestamps: np.ndarray | None
    columns: tuple
    units_known: bool


def _split_unit(name: str) -> tuple[str, str | None]:
    m = re.search(r"[\(\[]([^\)\]]*)[\)\]]\s*$", name)
    if not m:
        return name.strip(), None
    return name[:m.start()].strip(), m.group(1).strip()


def _axis_of(base: str) -> str | None:
    b = base.lower()
    m = re.search(r"(?:^|[\s_\-])(?:a|acc|accel|g|gf)?_?([xyz])$", b) or re.search(r"^(?:acc|accel|a|g|gf)([xyz])$", b)
    return m.group(1) if m else None


def _quantity(base: str, unit: str | None) -> str:
    b = base.lower()
    u = (unit or "").lower().replace(" ", "")
    if "linear" in b or "user" in b:
        return "linear"
    if b.startswith("w_") or "gyro" in b or "rot" in b or "rad" in u:
        return "gyro"
    if "mag" in b or "µt" in u or "ut" == u or "tesla" in u:
        return "magnetic"
    if "gravity" in b:
        return "gravity"
    return "acceleration"


def _is_number(x: str) -> bool:
    try:
        float(x)
        return True
    except ValueError:
        return False


def read_imu_table(path, frontend: str = "imu", columns: Sequence[str | None] | None = None) -> ImuTable:
    """A CSV / text file of IMU readings → :class:`ImuTable` (headers: module docstring)."""
    fe, p = frontend, Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise FrontendError(fe, str(p), f"unreadable ({type(exc).__name__}: {exc})", "check the file") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise FrontendError(fe, str(p), "empty file", "pass a file of IMU readings")
    delim = "," if "," in lines[0] or "," in lines[-1] else (";" if ";" in lines[0] else None)
    rows = [next(csv.reader(io.StringIO(ln), delimiter=delim)) if delim else ln.split() for ln in lines]
    rows = [[c.strip() for c in r] for r in rows]
    header = None
    first_data = 0
    for n, r in enumerate(rows):
        if r and all(_is_number(c) for c in r if c != ""):
            first_data = n
            break
        if r and r[0].startswith("#") and n + 1 < len(rows) and not all(_is_number(c.lstrip("#")) for c in r):
            header = [c.lstrip("#").strip() for c in r]
        elif r and not r[0].startswith("#"):
            header = r
    else:
        raise FrontendError(fe, str(p), "no numeric rows", "pass a file with one reading per row")
    data = rows[first_data:]
    width = len(data[0])
    bad = [n for n, r in enumerate(data) if len(r) != width or not all(_is_number(c) for c in r)]
    if bad:
        n = bad[0]
        raise FrontendError(fe, f"{p}:{first_data + n + 1}", f"row {data[n]!r} is not {width} numbers like the first row",
                            "remove the comment or broken rows")
    table = np.array([[float(c) for c in r] for r in data], dtype=np.float64)
    if header is None and columns is None:
        if table.shape[1] not in (3, 4):
            raise FrontendError(fe, str(p), f"{table.shape[1]} columns without a header",
                                "pass rows 'x y z' or 't x y z', or a header naming the columns")
        ts = table[:, 0] if table.shape[1] == 4 else None
        return ImuTable(table[:, -3:], ts, ("t", "x", "y", "z") if ts is not None else ("x", "y", "z"), False)
    if header is not None and len(header) != width:
        raise FrontendError(fe, str(p), f"a header of {len(header)} names for rows of {width} values ({header})",
                            "fix the header so that it names every column")
    names = header if header is not None else [f"column {i}" for i in range(width)]
    if columns is not None:
        return _explicit_columns(table, names, columns, fe, p)
    return _named_columns(table, names, fe, p)


def _explicit_columns(table, names, columns, fe, p) -> ImuTable:
    if len(columns) != 4:
        raise FrontendError(fe, "columns", f"expected (time, x, y, z), got {list(columns)}",
                            "name the time column (or None) and the x, y, z columns")
    idx = []
    for c in columns:
        if c is None:
            idx.append(None)
            continue
        if c not in names:
            raise FrontendError(fe, "columns", f"no column {c!r} in {p} (columns: {names})", "name columns of the header")
        idx.append(names.index(c))
    t_unit = 1.0
    if idx[0] is not None:
        _, u = _split_unit(names[idx[0]])
        t_unit = _TIME_UNITS.get((u or "s").lower(), 1.0)
    ts = None if idx[0] is None else table[:, idx[0]] * t_unit
    return ImuTable(table[:, idx[1:]], ts, tuple(columns), False)


def _named_columns(table, names, fe, p) -> ImuTable:
    parsed = []
    for i, name in enumerate(names):
        base, unit = _split_unit(name)
        parsed.append((i, name, base, unit))
    lower = {base.lower() for _, _, base, _ in parsed}
    sensor_logger = _SENSOR_LOGGER <= lower
    # time
    t_col = None
    for key in ("seconds_elapsed", "time", "timestamp", "t", "time_s", "elapsed"):
        hits = [c for c in parsed if c[2].lower() == key]
        if hits:
            t_col = hits[0]
            break
    ts = None
    if t_col is not None:
        unit = (t_col[3] or ("ns" if sensor_logger and t_col[2].lower() == "time" else "s")).lower()
        if unit not in _TIME_UNITS:
            raise FrontendError(fe, f"{p}:{t_col[1]!r}", f"unknown time unit {unit!r}", f"use one of {list(_TIME_UNITS)}")
        ts = table[:, t_col[0]] * _TIME_UNITS[unit]
    # axes
    groups: dict[str, dict[str, tuple]] = {}
    for i, name, base, unit in parsed:
        if t_col is not None and i == t_col[0] or base.lower() in _TIME_NAMES:
            continue
        axis = _axis_of(base)
        if axis is None:
            continue
        q = _quantity(base, unit)
        groups.setdefault(q, {})[axis] = (i, name, unit)
    if "linear" in groups:
        col = next(iter(groups["linear"].values()))[1]
        raise FrontendError(fe, f"{p}:{col!r}", "linear acceleration: gravity has been removed from these readings",
                            "export the accelerometer with gravity (phyphox 'Acceleration with g', Sensor Logger "
                            "TotalAcceleration.csv) or the gravity sensor")
    usable = {q: g for q, g in groups.items() if q in ("acceleration", "gravity") and set(g) == {"x", "y", "z"}}
    if len(usable) != 1:
        found = {q: sorted(g) for q, g in groups.items()}
        detail = (f"no complete x, y, z accelerometer / gravity columns (header {names}; found {found or 'none'})"
                  if not usable else f"both {sorted(usable)} columns (header {names})")
        raise FrontendError(fe, str(p), f"the columns cannot be identified: {detail}",
                            "name the columns like 'Acceleration x (m/s^2)' / 'a_x [m s^-2]', or pass "
                            "columns=(time, x, y, z) (imu --columns)")
    (q, g), = usable.items()
    cols = [g[a] for a in "xyz"]
    units = {(c[2] or "").lower().replace("²", "^2") if c[2] else None for c in cols}
    scale, known = 1.0, False
    if units == {None}:
        known = sensor_logger  # Sensor Logger: m/s² by its documentation
    elif len(units) == 1:
        u = units.pop().replace("²", "^2")
        norm = {k.replace("²", "^2"): v for k, v in _ACC_UNITS.items()}
        if u not in norm:
            raise FrontendError(fe, f"{p}:{cols[0][1]!r}", f"unknown acceleration unit {u!r}", f"use one of {list(_ACC_UNITS)}")
        scale, known = norm[u], True
    else:
        raise FrontendError(fe, str(p), f"the x, y, z columns have different units {sorted(map(str, units))}",
                            "give the three axes one unit")
    xyz = table[:, [c[0] for c in cols]] * scale
    if known and q == "acceleration" and len(xyz):
        med = float(np.median(np.linalg.norm(xyz, axis=1)))
        if med < 3.0:
            raise FrontendError(fe, str(p), f"the readings average |a| = {med:.3g} m/s², not gravity's 9.8: "
                                "acceleration with gravity removed (Sensor Logger's Accelerometer.csv, phyphox "
                                "'without g')", "export the accelerometer with gravity (Sensor Logger "
                                "TotalAcceleration.csv / Gravity.csv, phyphox 'Acceleration with g')")
    tname = None if t_col is None else t_col[1]
    return ImuTable(xyz, ts, (tname, *(c[1] for c in cols)), known)


@dataclass(frozen=True, eq=False)
class Gravity:
    """``gravity`` (3,) or (T, 3) unit vectors (down) in ``camera``'s frame; ``sigma`` rad."""

    frontend: str
    camera: str
    gravity: np.ndarray
    sigma: float


def _check_increasing(ts: np.ndarray, fe: str, what: str) -> None:
    d = np.diff(ts)
    if (d <= 0).any():
        n = int(np.argmax(d <= 0))
        kind = "duplicate" if d[n] == 0 else "decreasing"
        raise FrontendError(fe, what, f"{kind} timestamps at rows {n} and {n + 1} ({ts[n]!r}, {ts[n + 1]!r})",
                            "sort the readings by time and drop repeated rows")


def _offset_times(ts: np.ndarray, time_offset) -> np.ndarray:
    if isinstance(time_offset, str):
        if time_offset != "first":
            raise FrontendError("imu", "time_offset", f"unknown {time_offset!r}", "pass seconds or 'first'")
        return ts - ts[0]
    return ts - float(time_offset)


def read_gravity(readings, *, camera: str, frontend: str = "imu", c_R_imu="identity",
                 convention: str = "specific_force", static: bool = True, timestamps=None, times=None,
                 n_frames: int | None = None, sigma: float = 1.0 * _DEG, columns: Sequence[str | None] | None = None,
                 time_offset=0.0) -> Gravity:
    """IMU readings of one camera's device → :class:`Gravity` (see the module docstring).

    ``columns``: (time, x, y, z) column names of a CSV (default: found by name);
    ``time_offset``: seconds subtracted from the timestamps before matching them to ``times``,
    or "first" (the first reading is t = 0)."""
    fe = frontend
    if isinstance(readings, (str, Path)) and Path(readings).suffix.lower() in (".csv", ".txt"):
        tab = read_imu_table(readings, fe, columns)
        readings = tab.xyz
        if timestamps is None and tab.timestamps is not None:
            timestamps = tab.timestamps
    elif isinstance(readings, (str, Path)):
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
        ts = _offset_times(as_float(timestamps, fe, "timestamps", (len(g),), finite=True, ints_ok=True), time_offset)
        _check_increasing(ts, fe, "timestamps")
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

"""Camera calibrations: Pose2Sim / anipose TOML (read + write) and Qualisys ``.qca.txt`` (read).

Our convention: a :class:`Calibration` holds per camera an :class:`~trophies_graph.camera.Intrinsics`
and ``w_T_c`` (4×4, camera → world, OpenCV camera axes), metres and pixels, float64.

Pose2Sim / anipose TOML: one table per camera (any table name except ``metadata``) with
``name``, ``size = [width, height]`` (px), ``matrix`` (3×3 K), ``distortions`` (k1, k2, p1, p2
[, k3], OpenCV), ``rotation`` (Rodrigues vector) and ``translation`` (m) of the world → camera
transform ``x_c = R·X + t`` (i.e. ``c_T_w``), optional ``fisheye``. The extrinsics are converted
only here, through :func:`trophies_graph.camera.opencv_to_w_T_c` / ``w_T_c_to_opencv``.

Qualisys ``.qca.txt`` (XML, one ``cameras/camera`` element per camera): ``transform`` x, y, z is
the camera centre in the world (mm); r11..r33 read row by row give a matrix M whose transpose is
the (Qualisys camera) → world rotation; Qualisys' camera looks along −z with y up, so a rotation by
180° about the camera x axis gives the OpenCV camera: ``w_R_c = Mᵀ · Rx(π)``, ``centre = xyz / 1000``.
Intrinsics are in sensor sub-pixels (1/64 px): ``fx = focalLengthU / 64 / binning``,
``cx = centerPointU / 64 / binning − fov_video.left`` (same for v); the image size is the
``fov_video`` rectangle (``right − left + 1``, ``bottom − top + 1``) / binning. This is the
conversion Pose2Sim applies (``calibration.calib_qca_fun``), from which ``Calib_qualisys.toml``
of the demo data was produced.
"""

from __future__ import annotations

import math
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser, from PyPI
    import tomli as tomllib

from trophies_graph.camera import Intrinsics, opencv_to_w_T_c, w_T_c_to_opencv
from trophies_graph.errors import InputError
from trophies_graph.session import CameraInfo, CameraPoses

__all__ = [
    "Calibration", "read_calibration_toml", "write_calibration_toml", "read_qca",
    "read_calibration", "check_same_cameras", "check_image_size", "match_cameras", "camera_number",
]

_RX_PI = np.diag([1.0, -1.0, -1.0])


@dataclass
class Calibration:
    """Cameras of one calibration file, in file order.

    - ``names`` (C,): camera names as written in the file.
    - ``intrinsics`` (C,): :class:`Intrinsics` (px; width × height of the calibrated image).
    - ``w_T_c`` (C, 4, 4): camera → world (OpenCV camera axes), metres.
    - ``source``: the file read (or None), named in every error about this calibration.
    - ``fisheye`` (C,) bool: the TOML's fisheye flag (we only model pinhole + OpenCV distortion).
    """

    names: tuple[str, ...]
    intrinsics: list[Intrinsics]
    w_T_c: np.ndarray
    source: str | None = None
    fisheye: tuple[bool, ...] = ()
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        self.names = tuple(self.names)
        C = len(self.names)
        if C == 0:
            raise InputError(f"{self.source or 'calibration'}: no cameras")
        if len(set(self.names)) != C:
            raise InputError(f"{self.source or 'calibration'}: camera names appear twice: {list(self.names)}")
        self.w_T_c = np.asarray(self.w_T_c, dtype=np.float64)
        if self.w_T_c.shape != (C, 4, 4) or len(self.intrinsics) != C:
            raise InputError(f"{self.source or 'calibration'}: {C} names, {len(self.intrinsics)} intrinsics, "
                             f"w_T_c of shape {self.w_T_c.shape} (expected {C}×4×4)")
        self.fisheye = tuple(bool(f) for f in self.fisheye) or (False,) * C

    def __len__(self) -> int:
        return len(self.names)

    @property
    def sizes(self) -> np.ndarray:
        """(C, 2) int image sizes [width, height] in px."""
        return np.array([[k.width, k.height] for k in self.intrinsics], dtype=np.int64)

    @property
    def centres(self) -> np.ndarray:
        """(C, 3) camera centres in the world (m)."""
        return self.w_T_c[:, :3, 3].copy()

    def index(self, name: str) -> int:
        if name not in self.names:
            raise InputError(f"{self.source or 'calibration'}: no camera {name!r}; cameras: {list(self.names)}")
        return self.names.index(name)

    def subset(self, names: Sequence[str]) -> "Calibration":
        """The cameras ``names`` (exact names, in that order)."""
        idx = [self.index(n) for n in names]
        return Calibration(tuple(self.names[i] for i in idx), [self.intrinsics[i] for i in idx],
                           self.w_T_c[idx], self.source, tuple(self.fisheye[i] for i in idx), dict(self.metadata))

    def renamed(self, names: Sequence[str]) -> "Calibration":
        """Same cameras under new names (e.g. the detection folders' names)."""
        if len(names) != len(self):
            raise InputError(f"{self.source or 'calibration'}: {len(names)} new names for {len(self)} cameras")
        return Calibration(tuple(names), list(self.intrinsics), self.w_T_c.copy(), self.source,
                           self.fisheye, dict(self.metadata))

    def camera_infos(self, source: str = "calibration", sigma_rot: float = 1e-3,
                     sigma_trans: float = 1e-3):
        """:class:`~trophies_graph.session.CameraInfo` per camera (static), the calibration as
        one pose source with stated one-sigma errors ``sigma_rot`` (rad) and ``sigma_trans`` (m)."""
        return tuple(
            CameraInfo(n, k, static=True, poses=(CameraPoses(source, T, sigma_rot, sigma_trans),))
            for n, k, T in zip(self.names, self.intrinsics, self.w_T_c)
        )


# ============================================================================ helpers
def _where(path) -> str:
    return str(path) if path is not None else "calibration"


def camera_number(name: str) -> int | None:
    """The camera number in a name (``cam01_json`` → 1, ``int_cam01_img`` → 1, ``cam_01`` → 1):
    the last group of digits, or None. Used to pair cameras of files that name them differently."""
    digits = re.findall(r"\d+", name)
    return int(digits[-1]) if digits else None


def match_cameras(calib: Calibration, names: Sequence[str], what: str = "detections", *,
                  allow_unused: bool = False) -> Calibration:
    """The cameras of ``calib`` that correspond to ``names`` (e.g. OpenPose folder names), in
    that order and renamed to ``names``. Exact names first, else by camera number
    (:func:`camera_number`). A camera listed on one side and not the other raises
    :class:`InputError` naming the calibration file and both lists (calibration cameras
    without a counterpart are dropped instead with ``allow_unused``)."""
    src = _where(calib.source)
    if set(names) <= set(calib.names):
        idx = [calib.names.index(n) for n in names]
    else:
        num = {}
        for i, n in enumerate(calib.names):
            k = camera_number(n)
            if k is None or k in num:
                raise InputError(f"{src}: cannot pair cameras {list(calib.names)} with the {what}' cameras "
                                 f"{list(names)}: camera names differ and their numbers are missing or repeated")
            num[k] = i
        want = [camera_number(n) for n in names]
        missing = [n for n, k in zip(names, want) if k not in num]
        if missing or len(set(want)) != len(want):
            raise InputError(f"{src}: camera(s) {missing or list(names)} of the {what} not in the calibration "
                             f"(calibration cameras: {list(calib.names)}; {what}: {list(names)})")
        idx = [num[k] for k in want]
    extra = [calib.names[i] for i in range(len(calib)) if i not in idx]
    if extra and not allow_unused:
        raise InputError(f"{src}: calibration camera(s) {extra} have no {what} "
                         f"(calibration cameras: {list(calib.names)}; {what}: {list(names)}); "
                         f"pass only the cameras you use or add their {what}")
    sub = Calibration(tuple(calib.names[i] for i in idx), [calib.intrinsics[i] for i in idx], calib.w_T_c[idx],
                      calib.source, tuple(calib.fisheye[i] for i in idx), dict(calib.metadata))
    return sub.renamed(list(names))


def check_same_cameras(a: Calibration, b: Calibration, *, by_number: bool = True) -> list[tuple[int, int]]:
    """Pair the cameras of two calibrations and check they agree on image sizes.

    Returns index pairs (i in a, j in b). A camera listed in one file and not the other, or an
    image size that disagrees, raises :class:`InputError` naming both files and the camera.
    Pairing is by exact name, else (``by_number``) by camera number.
    """
    sa, sb = _where(a.source), _where(b.source)
    key = (lambda n: n) if not by_number or set(a.names) == set(b.names) else camera_number
    ka, kb = [key(n) for n in a.names], [key(n) for n in b.names]
    only_a = [n for n, k in zip(a.names, ka) if k not in kb]
    only_b = [n for n, k in zip(b.names, kb) if k not in ka]
    if only_a or only_b:
        raise InputError(f"cameras differ between {sa} and {sb}: only in {sa}: {only_a}; only in {sb}: {only_b}")
    pairs = [(i, kb.index(k)) for i, k in enumerate(ka)]
    for i, j in pairs:
        wa, ha = a.intrinsics[i].width, a.intrinsics[i].height
        wb, hb = b.intrinsics[j].width, b.intrinsics[j].height
        if (wa, ha) != (wb, hb):
            raise InputError(f"image size of camera {a.names[i]!r} disagrees: {wa}×{ha} px in {sa}, "
                             f"{wb}×{hb} px in {sb} (camera {b.names[j]!r})")
    return pairs


def check_image_size(calib: Calibration, camera: str, width: int, height: int, source: str) -> None:
    """Raise :class:`InputError` if ``source`` (a video, an image) of ``camera`` is not the
    calibrated width × height; the message names both files and both sizes."""
    k = calib.intrinsics[calib.index(camera)]
    if (int(width), int(height)) != (k.width, k.height):
        raise InputError(f"{source}: image size {width}×{height} px disagrees with camera {camera!r} "
                         f"of {_where(calib.source)} ({k.width}×{k.height} px); rescale the calibration "
                         f"or use the calibrated images")


# ============================================================================ TOML
def _num_list(value, n, where: str, key: str) -> np.ndarray:
    """``value`` as float64: ``n`` a shape tuple, an int length, or a list of allowed lengths."""
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: {key} is not numeric: {value!r}") from None
    if isinstance(n, tuple):
        ok = a.shape == n
    else:
        ok = a.ndim == 1 and len(a) in ((n,) if isinstance(n, int) else n)
    if not ok:
        want = "×".join(map(str, n)) if isinstance(n, tuple) else f"{n} values"
        raise InputError(f"{where}: {key} has shape {a.shape}, expected {want}")
    if not np.isfinite(a).all():
        raise InputError(f"{where}: {key} contains NaN or inf")
    return a


def read_calibration_toml(path) -> Calibration:
    """Read a Pose2Sim / anipose calibration TOML (format in the module docstring).

    Raises :class:`InputError` naming the file for unreadable TOML, a camera table without
    intrinsics (``matrix``, ``size``, ``distortions``) or extrinsics, or malformed values.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such calibration file")
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a readable TOML calibration ({exc})") from None
    names, intr, poses, fisheye = [], [], [], []
    for table, cam in doc.items():
        if table == "metadata" or not isinstance(cam, dict):
            continue
        where = f"{path} [{table}]"
        missing = [k for k in ("matrix", "size") if k not in cam]
        if missing:
            raise InputError(f"{where}: no intrinsics ({', '.join(missing)} missing); a Pose2Sim/anipose "
                             "camera table needs name, size, matrix, distortions, rotation, translation")
        if "distortions" not in cam:
            raise InputError(f"{where}: no distortions (k1, k2, p1, p2[, k3]); write [0, 0, 0, 0] for none")
        missing = [k for k in ("rotation", "translation") if k not in cam]
        if missing:
            raise InputError(f"{where}: no extrinsics ({', '.join(missing)} missing)")
        K = _num_list(cam["matrix"], (3, 3), where, "matrix")
        size = _num_list(cam["size"], 2, where, "size")
        if (size != np.round(size)).any() or (size <= 0).any():
            raise InputError(f"{where}: size must be two positive integers [width, height], got {cam['size']}")
        dist = _num_list(cam["distortions"], [4, 5], where, "distortions")
        rvec = _num_list(cam["rotation"], 3, where, "rotation")
        tvec = _num_list(cam["translation"], 3, where, "translation")
        try:
            k = Intrinsics.from_K(K, int(size[0]), int(size[1]), dist)
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
        names.append(str(cam.get("name", table)))
        intr.append(k)
        poses.append(opencv_to_w_T_c(rvec, tvec))
        fisheye.append(bool(cam.get("fisheye", False)))
    if not names:
        raise InputError(f"{path}: no camera tables (only {list(doc)}); not a Pose2Sim/anipose calibration")
    try:
        return Calibration(tuple(names), intr, np.stack(poses), str(path), tuple(fisheye),
                           dict(doc.get("metadata", {})))
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def write_calibration_toml(path, calib: Calibration, *, table_names: Sequence[str] | None = None) -> Path:
    """Write ``calib`` as a Pose2Sim / anipose TOML (tables named like the cameras unless
    ``table_names``), atomically. Extrinsics go back to ``x_c = R·X + t`` (Rodrigues ``rotation``);
    distortions are written as 4 values (k1, k2, p1, p2) when k3 = 0, else 5."""
    import tomli_w

    path = Path(path)
    tables = list(table_names) if table_names is not None else list(calib.names)
    if len(tables) != len(calib):
        raise InputError(f"{path}: {len(tables)} table names for {len(calib)} cameras")
    doc = {}
    for tab, name, k, T, fe in zip(tables, calib.names, calib.intrinsics, calib.w_T_c, calib.fisheye):
        rvec, tvec = w_T_c_to_opencv(T)
        dist = list(k.dist) if k.dist[4] != 0.0 else list(k.dist[:4])
        doc[tab] = {
            "name": name, "size": [float(k.width), float(k.height)], "matrix": k.K.tolist(),
            "distortions": [float(d) for d in dist], "rotation": [float(v) for v in rvec],
            "translation": [float(v) for v in tvec], "fisheye": bool(fe),
        }
    doc["metadata"] = dict(calib.metadata) or {"adjusted": False, "error": 0.0}
    data = tomli_w.dumps(doc).encode()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


# ============================================================================ Qualisys
def read_qca(path, *, binning_factor: int = 1, distortion_per_64: bool = True,
             active_only: bool = True) -> Calibration:
    """Read a Qualisys ``.qca.txt`` calibration (conventions in the module docstring).

    ``distortion_per_64=True`` divides the distortion coefficients by 64 (and by the binning) as
    Pose2Sim does, so the result equals Pose2Sim's conversion (``Calib_qualisys.toml``); False keeps
    Qualisys' coefficients as they are (dimensionless, like OpenCV's: on the demo data they are
    close to the ChArUco calibration's, while the /64 values are near zero). Cameras are returned
    in natural order of their ``serial``; with ``active_only`` inactive cameras are skipped.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such Qualisys calibration file")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise InputError(f"{path}: not a readable Qualisys .qca.txt (XML) file ({exc})") from None
    cams = root.findall("cameras/camera")
    if not cams:
        raise InputError(f"{path}: no cameras/camera elements; not a Qualisys calibration")
    b = float(binning_factor)
    rows = []
    for i, cam in enumerate(cams):
        serial = cam.get("serial") or f"camera{i + 1}"
        where = f"{path} camera {serial!r}"
        if active_only and cam.get("active", "1") == "0":
            continue
        fov, tr, it = cam.find("fov_video"), cam.find("transform"), cam.find("intrinsic")
        if it is None:
            raise InputError(f"{where}: no <intrinsic> element (no intrinsics)")
        if tr is None:
            raise InputError(f"{where}: no <transform> element (no extrinsics)")
        if fov is None:
            raise InputError(f"{where}: no <fov_video> element (no image size)")

        def num(el, key):
            v = el.get(key)
            try:
                x = float(v)
            except (TypeError, ValueError):
                raise InputError(f"{where}: attribute {el.tag}.{key} is missing or not a number ({v!r})") from None
            if not math.isfinite(x):
                raise InputError(f"{where}: attribute {el.tag}.{key} is not finite")
            return x

        left, top = num(fov, "left"), num(fov, "top")
        w = (num(fov, "right") - left + 1) / b
        h = (num(fov, "bottom") - top + 1) / b
        fx, fy = num(it, "focalLengthU") / 64 / b, num(it, "focalLengthV") / 64 / b
        cx, cy = num(it, "centerPointU") / 64 / b - left, num(it, "centerPointV") / 64 / b - top
        dscale = 64 * b if distortion_per_64 else 1.0
        dist = [num(it, k) / dscale for k in ("radialDistortion1", "radialDistortion2",
                                              "tangentalDistortion1", "tangentalDistortion2")]
        dist.append(num(it, "radialDistortion3") / dscale if it.get("radialDistortion3") is not None else 0.0)
        if w != round(w) or h != round(h):
            raise InputError(f"{where}: image size {w}×{h} px is not whole (binning_factor {binning_factor}?)")
        M = np.array([[num(tr, f"r{r}{c}") for c in (1, 2, 3)] for r in (1, 2, 3)])
        if np.abs(M @ M.T - np.eye(3)).max() > 1e-6 or np.linalg.det(M) <= 0:
            raise InputError(f"{where}: transform r11..r33 is not a rotation matrix")
        T = np.eye(4)
        T[:3, :3] = M.T @ _RX_PI
        T[:3, 3] = [num(tr, k) / 1000.0 for k in ("x", "y", "z")]
        try:
            k = Intrinsics(fx, fy, cx, cy, int(round(w)), int(round(h)), tuple(dist))
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
        rows.append((serial, k, T))
    if not rows:
        raise InputError(f"{path}: no active cameras")

    def natural(name):
        return [int(s) if s.isdigit() else s.lower() for s in re.split(r"(\d+)", name)]

    rows.sort(key=lambda r: natural(r[0]))
    return Calibration(tuple(r[0] for r in rows), [r[1] for r in rows], np.stack([r[2] for r in rows]), str(path))


def read_calibration(path, **kwargs) -> Calibration:
    """Read a calibration by extension: ``.toml`` (Pose2Sim / anipose) or ``.qca.txt`` / ``.qca``."""
    p = str(path).lower()
    if p.endswith(".toml"):
        return read_calibration_toml(path)
    if p.endswith(".qca.txt") or p.endswith(".qca"):
        return read_qca(path, **kwargs)
    raise InputError(f"{path}: unknown calibration format (expected .toml or .qca.txt)")

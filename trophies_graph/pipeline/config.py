"""``Config.toml`` of a batch: which options each take is solved with.

A take's **effective configuration** starts from the defaults of every option, then applies the
``Config.toml`` of ROOT, of each folder below it on the way down, and of the take folder itself
(down to its session folder): the nearest file wins, key by key (Pose2Sim's convention). A file
holds sections::

    [solve]                 # the options of `trophies-graph solve`
    model = "builtin"       # builtin, anny, or a SMPL/SMPL-X file (relative to this Config.toml)
    cameras = "variable"    # variable | frozen
    per_frame = false
    optimizer = "dogleg"    # dogleg | lm | lm_x10 | gtsam_dogleg
    sigma_px = 2.0          # keypoint noise (px)
    camera_source = "rig"   # pose source the cameras start from (default: the session's own)
    keypoint_offsets = "auto"  # auto | on | off: constant keypoint offsets (auto: where asked for)
    displacements = "auto"  # auto | on | off: per-frame keypoint displacements (auto: with offsets)
    export = ["trc"]        # export formats written beside the estimate (solve --export)
    videos = ["cam01.mp4"]  # one per camera, for the video / rerun exports (relative to this file)
    frame = 50              # frame of the gltf-scene export (default: the middle)
    units = "m"             # TRC units: m | mm

    [run]                   # the options of `trophies-graph run` (a take of videos + calibration)
    detector = "mediapipe-multi"
    fit = "exact"           # exact | letterbox
    max_people = 2
    cameras_from_people = false
    freeze_cameras = false
    model = "builtin"
    sigma_px = 5.0
    export = ["trc"]

``solve --out`` and ``--overwrite`` have no key: a take's outputs (exports included) live in its
own output folder, which every run of the take replaces. An unknown section or key, a wrong
type or a value outside the choices is an :class:`~trophies_graph.errors.InputError` naming the
file, the section and the key.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser, from PyPI
    import tomli as tomllib

from trophies_graph.config import SWITCHES, ProblemConfig
from trophies_graph.detect.frontend import DETECTORS
from trophies_graph.errors import InputError
from trophies_graph.io.exports import FORMATS
from trophies_graph.io.video import FITS
from trophies_graph.solvers.batch import OPTIMIZERS, SolverConfig

CONFIG_NAME = "Config.toml"
#: body models known by name (anything else is a model file)
MODEL_NAMES = ("builtin", "anny")

_TYPE_NAMES = {str: "a string", bool: "true or false", float: "a number", int: "an integer",
               list: "a list of strings"}


def _is(value, t) -> bool:
    if t is bool:
        return isinstance(value, bool)
    if t is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if t is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if t is list:
        return isinstance(value, list) and all(isinstance(v, str) for v in value)
    return isinstance(value, t)


@dataclass(frozen=True)
class Option:
    """One configuration key: its type (str, bool, float, int, or list of str), default, allowed
    values (of each item, for a list), whether a number must be > 0 and whether strings are paths
    (resolved relative to the Config.toml that sets them)."""

    name: str
    type: type
    default: object
    choices: tuple | None = None
    help: str = ""
    positive: bool = False
    paths: bool = False

    def check(self, value, where: str):
        """``value`` as this option's type; :class:`InputError` naming ``where`` if it is not one."""
        if not _is(value, self.type):
            raise InputError(f"{where}: expected {_TYPE_NAMES.get(self.type, self.type.__name__)}, got {value!r} "
                             f"({type(value).__name__})")
        value = float(value) if self.type is float else value
        if self.positive and value <= 0:
            raise InputError(f"{where}: expected a number > 0, got {value!r}")
        items = value if self.type is list else [value]
        bad = [v for v in items if self.choices is not None and v not in self.choices]
        if bad:
            raise InputError(f"{where}: {bad[0]!r} is not one of {', '.join(map(repr, self.choices))}")
        return list(value) if self.type is list else value


#: the options of ``trophies-graph solve`` (named as its flags, ``-`` → ``_``; a test checks them)
SOLVE_OPTIONS: dict[str, Option] = {o.name: o for o in (
    Option("model", str, "builtin", help="builtin, anny, or a SMPL/SMPL-X file (relative to its Config.toml)"),
    Option("cameras", str, "variable", ("variable", "frozen"), "cameras as variables or frozen at the rig"),
    Option("per_frame", bool, False, help="frames independent (baseline)"),
    Option("optimizer", str, OPTIMIZERS[0], OPTIMIZERS),
    Option("sigma_px", float, 2.0, help="keypoint noise (px)", positive=True),
    Option("camera_source", str, None, help="pose source the cameras start from (default: the session's own)"),
    Option("keypoint_offsets", str, "auto", tuple(SWITCHES), "constant keypoint offsets (auto: where asked for)"),
    Option("displacements", str, "auto", tuple(SWITCHES), "per-frame keypoint displacements (auto: with offsets)"),
    Option("export", list, [], tuple(FORMATS), "export formats written beside the estimate"),
    Option("videos", list, [], help="one video per session camera (video / rerun exports)", paths=True),
    Option("frame", int, None, help="frame of the gltf-scene export (default: the middle)"),
    Option("units", str, "m", ("m", "mm"), "TRC units"),
)}


#: the options of ``trophies-graph run`` (named as its flags; a test checks them)
RUN_OPTIONS: dict[str, Option] = {o.name: o for o in (
    Option("detector", str, "mediapipe-multi", tuple(DETECTORS)),
    Option("fit", str, "exact", tuple(FITS), "video vs calibrated image size"),
    Option("max_people", int, None, help="reconstruct at most N participants", positive=True),
    Option("cameras_from_people", bool, False, help="camera poses, floor and scale from the people"),
    Option("freeze_cameras", bool, False, help="keep the cameras at the calibration"),
    Option("model", str, "builtin", help="builtin, anny, or a SMPL/SMPL-X file (relative to its Config.toml)"),
    Option("sigma_px", float, 5.0, help="keypoint noise of the detector (px)", positive=True),
    Option("export", list, [], tuple(FORMATS), "export formats written beside the estimate"),
)}


def path_options(section: str) -> tuple[str, ...]:
    """The keys of ``section`` whose values are files (a model file is one too)."""
    opts = sections().get(section) or {}
    return tuple(k for k, o in opts.items() if o.paths or k == "model")


def sections() -> dict[str, dict[str, Option]]:
    """Section name → its options."""
    return {"solve": SOLVE_OPTIONS, "run": RUN_OPTIONS}


def defaults() -> dict[str, dict]:
    """Every option of every available section at its default."""
    return {s: {k: copy.copy(o.default) for k, o in opts.items()} for s, opts in sections().items()}


def _model_value(value: str, base: Path, where: str) -> str:
    """A model name stays a name; a model file becomes an absolute path (relative to ``base``)."""
    if value in MODEL_NAMES:
        return value
    path = (base / value).expanduser().resolve()
    if not path.is_file():
        raise InputError(f"{where}: model file {value!r} not found (looked at {path}); "
                         f"use {' or '.join(MODEL_NAMES)} or a SMPL/SMPL-X .pkl/.npz file")
    return str(path)


def _file_value(value: str, base: Path, where: str) -> str:
    path = (base / value).expanduser().resolve()
    if not path.is_file():
        raise InputError(f"{where}: file {value!r} not found (looked at {path})")
    return str(path)


def read_config(path) -> dict[str, dict]:
    """One ``Config.toml``: {section: {key: checked value}}; model files resolved to absolute paths."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None
    known = sections()
    out: dict[str, dict] = {}
    for section, table in raw.items():
        if section not in known:
            hint = next((f"; [{s}] has a key {section!r}" for s, o in known.items() if o and section in o), "")
            raise InputError(f"{path}: unknown section or key {section!r}; sections: "
                             f"{', '.join(f'[{s}]' for s in known)}{hint}")
        if not isinstance(table, dict):
            raise InputError(f"{path}: {section!r} must be a section ([{section}]), got {table!r}")
        options = known[section]
        checked = {}
        for key, value in table.items():
            where = f"{path}: [{section}] {key}"
            if key not in options:
                raise InputError(f"{where}: unknown key; [{section}] keys: {', '.join(options)}")
            value = options[key].check(value, where)
            if key == "model":
                value = _model_value(value, path.parent, where)
            elif options[key].paths:
                value = [_file_value(v, path.parent, where) for v in value]
            checked[key] = value
        out[section] = checked
    return out


class ConfigResolver:
    """Effective configuration of takes under ``root`` (each ``Config.toml`` read once)."""

    def __init__(self, root):
        self.root = Path(root)
        self._files: dict[Path, dict | None] = {}

    def _file(self, folder: Path) -> dict | None:
        if folder not in self._files:
            p = folder / CONFIG_NAME
            self._files[folder] = read_config(p) if p.is_file() else None
        return self._files[folder]

    def chain(self, take_folder) -> list[Path]:
        """ROOT, every folder below it down to ``take_folder`` (which must lie under ROOT)."""
        take_folder = Path(take_folder)
        rel = take_folder.relative_to(self.root)
        folders = [self.root]
        for part in rel.parts:
            folders.append(folders[-1] / part)
        return folders

    def resolve(self, take_folder) -> tuple[dict[str, dict], dict[str, str]]:
        """(effective {section: {key: value}}, {"section.key": the Config.toml that set it})."""
        cfg = defaults()
        source: dict[str, str] = {}
        for folder in self.chain(take_folder):
            data = self._file(folder)
            for section, table in (data or {}).items():
                cfg[section].update(table)
                source.update({f"{section}.{k}": str(folder / CONFIG_NAME) for k in table})
        return cfg, source


def solver_settings(options: dict):
    """(model name or file, :class:`SolverConfig`) of ``[solve]`` options, as ``trophies-graph
    solve`` builds them (no progress lines)."""
    o = {**{k: v.default for k, v in SOLVE_OPTIONS.items()}, **options}
    cfg = SolverConfig(ProblemConfig(per_frame=o["per_frame"], cameras=o["cameras"], sigma_px=o["sigma_px"],
                                     camera_source=o["camera_source"], keypoint_offsets=SWITCHES[o["keypoint_offsets"]],
                                     displacements=SWITCHES[o["displacements"]]), optimizer=o["optimizer"],
                       progress=False)
    return o["model"], cfg

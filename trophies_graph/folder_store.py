"""A folder of ``.npz`` array files and a JSON manifest, written atomically and read with checks.

The on-disk form of a session (and of anything else stored as several array files with one
manifest): :func:`write_folder` writes into a temp folder beside the target, fsyncs, then swaps
it in with a rename (atomically where the OS can, ``renameat2``), so an interrupted write leaves
the previous folder intact; same content → same bytes. :class:`Manifest` gives typed access to
manifest entries and :class:`ArrayReader` loads the declared arrays file by file, checking each
against its declared shape and dtype. Every error is a
:class:`~trophies_graph.errors.SessionFieldError` naming the file and the field path (an array
key ``cameras/1/poses/0/w_T_c`` is the field ``cameras[1].poses[0].w_T_c``).
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from trophies_graph.errors import InputError, SessionFieldError
from trophies_graph.storage import default_mode, fsync_dir, load_npz, save_npz, stale_entries, temp_prefix


def _shape_str(shape) -> str:
    return "×".join("N" if s is None else str(s) for s in shape) or "scalar"


def key_to_field(key: str) -> str:
    """``cameras/1/poses/0/w_T_c`` → ``cameras[1].poses[0].w_T_c``."""
    out = ""
    for part in key.split("/"):
        out += f"[{part}]" if part.isdigit() else (f".{part}" if out else part)
    return out


def field_to_key(fld: str) -> str:
    return re.sub(r"\[(\d+)\]", r"/\1", fld).replace(".", "/")


class Manifest:
    """Typed access to manifest entries; errors name manifest.json and the field."""

    def __init__(self, path: Path, manifest):
        self.path = path
        if not isinstance(manifest, dict):
            raise InputError(f"{path}: expected a JSON object, got {type(manifest).__name__}")

    def check(self, value, types, fld: str):
        types = types if isinstance(types, tuple) else (types,)
        ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
        if not ok:
            want = " or ".join("null" if t is type(None) else t.__name__ for t in types)
            raise SessionFieldError(fld, f"expected {want}, got {json.dumps(value)[:80]}", self.path)
        return value

    def get(self, d: dict, key: str, types, fld: str):
        if key not in d:
            raise SessionFieldError(fld, "missing from the manifest", self.path)
        return self.check(d[key], types, fld)


class ArrayReader:
    """Loads the manifest's declared arrays file by file and checks them against the declaration;
    ``file_of_group`` maps an array key's first part (its group) to the file holding it."""

    def __init__(self, folder: Path, m: Manifest, manifest: dict, file_of_group: dict[str, str]):
        self.folder, self.m, self.file_of_group = folder, m, file_of_group
        self.decl = m.get(manifest, "arrays", dict, "arrays")
        for file, entries in self.decl.items():
            m.check(entries, dict, f"arrays.{file}")
        self.cache: dict[str, dict[str, np.ndarray]] = {}

    def file_of(self, key: str) -> str | None:
        """The file declaring array ``key``; None for fields stored in the manifest."""
        return next((file for file, entries in self.decl.items() if key in entries), None)

    def has(self, key: str) -> bool:
        return key in self.decl.get(self.file_of_group[key.split("/")[0]], {})

    def get(self, key: str) -> np.ndarray:
        file = self.file_of_group[key.split("/")[0]]
        path = self.folder / file
        fld = key_to_field(key)
        if not self.has(key):
            raise SessionFieldError(fld, f"missing array {key!r}: manifest.json does not declare it in {file}", path)
        if file not in self.cache:
            self.cache[file] = self._load(file)
        data = self.cache[file]
        if key not in data:
            raise SessionFieldError(fld, f"missing array {key!r} (declared in manifest.json)", path)
        a = data[key]
        a.flags.writeable = False
        return a  # freshly read and owned: records take it without a copy

    def _load(self, file: str) -> dict[str, np.ndarray]:
        path = self.folder / file
        if not path.is_file():
            raise InputError(f"{path}: missing file; manifest.json declares arrays "
                             f"{', '.join(sorted(self.decl[file]))} in it")
        try:
            data = load_npz(path, "session array file")
        except InputError as exc:
            fields = ", ".join(key_to_field(k) for k in sorted(self.decl[file]))
            raise InputError(f"{exc}; it holds {fields}") from None
        for key, spec in self.decl[file].items():
            fld = key_to_field(key)
            if key not in data:
                continue  # reported when the field is read
            try:
                shape, dtype = tuple(spec["shape"]), np.dtype(spec["dtype"])
            except (KeyError, TypeError, ValueError) as exc:
                raise SessionFieldError(f"arrays.{file}.{key}", f"bad declaration {spec!r} ({exc})", self.m.path) from None
            a = data[key]
            if a.shape != shape or a.dtype != dtype:
                raise SessionFieldError(fld, f"array {key!r} is {a.dtype.name} {_shape_str(a.shape)}, manifest.json "
                                             f"declares {dtype.name} {_shape_str(shape)}", path)
        return data


def write_npz(path: Path, arrays: dict[str, np.ndarray], compress: bool = False) -> None:
    """Write one ``.npz`` deterministically and durably (:func:`trophies_graph.storage.save_npz`)."""
    save_npz(path, arrays, compress=compress)


def write_text(path: Path, text: str) -> None:
    """``text`` to ``path`` (inside a temp folder that is renamed as a whole), fsynced."""
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def exchange_paths(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux ``renameat2(RENAME_EXCHANGE)``); False if unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    at_fdcwd, rename_exchange = -100, 2
    return fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def swap_into_place(tmp: Path, target: Path) -> Path | None:
    """Put the finished folder ``tmp`` at ``target``; return the old session's folder to delete.

    An absent or empty target is replaced by one rename; an existing session is swapped
    atomically where the OS can (``renameat2``), else by two renames (a crash between them leaves
    the old session complete under ``.<name>.old-*`` and the new one under ``.<name>.tmp-*``)."""
    if not target.exists() or (target.is_dir() and not any(target.iterdir())):
        os.rename(tmp, target)
        fsync_dir(target.parent)
        return None
    if exchange_paths(tmp, target):
        fsync_dir(target.parent)
        return tmp
    old = Path(tempfile.mkdtemp(prefix=folder_temp_prefix(target.name, "old"), dir=target.parent))
    os.rename(target, old / "session")
    os.rename(tmp, target)
    fsync_dir(target.parent)
    return old


def folder_temp_prefix(name: str, kind: str = "tmp") -> str:
    """``.NAME.tmp-HOST-PID.`` (``kind`` "tmp": the folder being written) or ``.NAME.old-HOST-PID.``
    (a replaced folder on its way out): the start of the hidden folders a write of ``NAME`` makes."""
    return f".{name}.{kind}-" + temp_prefix("x")[len(".x."):]


def remove_stale_folders(folder) -> list[Path]:
    """Remove the hidden folders (``.NAME.tmp-HOST-PID.*``, ``.NAME.old-HOST-PID.*``) that an
    interrupted :func:`write_folder` of ``folder`` left beside it, when their writer is gone
    (:func:`trophies_graph.storage.remove_stale_temps`'s rule). Returns what was removed."""
    folder = Path(folder)
    pattern = re.compile(rf"\.{re.escape(folder.name)}\.(?:tmp|old)-([A-Za-z0-9_-]+)-(\d+)\.[A-Za-z0-9_]+")
    removed = []
    for e in stale_entries(folder.parent, pattern, folders=True):
        shutil.rmtree(e.path, ignore_errors=True)
        removed.append(Path(e.path))
    return removed


def write_folder(folder, files: dict[str, dict[str, np.ndarray]], manifest: dict, manifest_name: str,
                 compressed=frozenset(), what: str = "folder") -> Path:
    """Write ``files`` (file name → arrays) and ``manifest`` (JSON, as ``manifest_name``) to
    ``folder`` atomically. Replaces a previous folder of this kind there; refuses to replace a
    non-empty folder without ``manifest_name`` (``what`` names the kind in the error).

    Written in the hidden ``.NAME.tmp-HOST-PID.XXXXXXXX`` beside it (permissions as ``mkdir``
    would give), then swapped in (:func:`swap_into_place`); a write killed midway leaves the old
    folder complete and at most that hidden folder, which the next successful write of ``folder``
    removes (:func:`remove_stale_folders`)."""
    folder = Path(folder).absolute()
    if folder.exists():
        if not folder.is_dir():
            raise InputError(f"{folder}: exists and is not a folder; not overwriting it with a {what}")
        if any(folder.iterdir()) and not (folder / manifest_name).is_file():
            raise InputError(f"{folder}: non-empty folder without {manifest_name}; not overwriting it with a {what}")
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=folder_temp_prefix(folder.name), dir=folder.parent))
    try:
        os.chmod(tmp, default_mode(folder, directory=True))
        for fname, arrays in files.items():
            write_npz(tmp / fname, arrays, compress=fname in compressed)
        write_text(tmp / manifest_name, json.dumps(manifest, indent=2, allow_nan=False) + "\n")
        fsync_dir(tmp)
        old = swap_into_place(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    remove_stale_folders(folder)
    return folder


def read_manifest(folder, manifest_name: str, what: str = "folder") -> dict:
    """The JSON object ``folder/manifest_name``; :class:`InputError` naming the file otherwise."""
    folder = Path(folder)
    mpath = folder / manifest_name
    if not folder.is_dir():
        raise InputError(f"{folder}: no such {what} folder")
    if not mpath.is_file():
        raise InputError(f"{mpath}: missing; {folder} is not a {what} folder")
    try:
        return json.loads(mpath.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"{mpath}: unreadable or not JSON ({exc})") from None


__all__ = ["ArrayReader", "Manifest", "field_to_key", "key_to_field", "read_manifest", "write_folder"]

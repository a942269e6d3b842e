"""Deterministic, atomic ``.npz`` files: the one way this library writes arrays to disk.

``np.savez`` stamps each zip entry with the current time, so the same data written twice gives
different bytes; :func:`save_npz` writes fixed timestamps (same arrays → same bytes) into a temp
file beside the target, fsyncs it, then renames it over the target: a crash mid-write leaves the
previous file intact. Typed files (estimates, exports, checkpoints) add a JSON manifest with
their format name and version (:func:`save_npz_meta` / :func:`load_npz_meta`).

Every writer here (:func:`save_npz`, :func:`write_text`, :func:`write_json`, :func:`atomic_path`)
follows one protocol: the data goes to a hidden temp file beside the target, named after the
target and its writer (:func:`temp_prefix`)::

    .NAME.HOST-PID.XXXXXXXX.tmp          save_npz, write_text, write_json
    .STEM.HOST-PID.XXXXXXXX.tmpSUFFIX    atomic_path (writers that pick the format by extension)

it is fsynced, given the permissions a plain ``open(NAME, "w")`` would give (the old file's mode,
else 0o666 minus the umask), and renamed over ``NAME``. A process killed mid-write (SIGKILL,
power loss) leaves ``NAME`` as it was, complete, and at most such a temp file; the next
successful write of ``NAME`` removes the temp files of ``NAME`` whose writer is gone
(:func:`remove_stale_temps`: a process of this host that no longer runs, or any writer after
:data:`STALE_AFTER_S` without a change). Readers never see temp files under the real name.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import socket
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

from trophies_graph.errors import InputError

_EPOCH = (1980, 1, 1, 0, 0, 0)

#: A temp file whose writer is not a process of this host is stale after this long unchanged (s).
STALE_AFTER_S = 24 * 3600.0


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "_", socket.gethostname()) or "host"


def temp_prefix(name: str) -> str:
    """``.NAME.HOST-PID.``: the start of the temp names this process uses for the file ``name``."""
    return f".{name}.{_host()}-{os.getpid()}."


def _umask() -> int:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)  # no /proc: read it by setting it (and put it back at once)
    os.umask(mask)
    return mask


def default_mode(path, directory: bool = False) -> int:
    """The permissions ``path`` gets when written through a temp name: those of the file it
    replaces, else what ``open(path, "w")`` (``mkdir`` for a ``directory``) would give."""
    try:
        return os.stat(path).st_mode & 0o7777
    except OSError:
        return (0o777 if directory else 0o666) & ~_umask()


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True  # someone else's process (or a number that is no pid): leave its files alone
    return True


def temp_is_stale(entry: os.DirEntry, host: str, pid: int) -> bool:
    """Whether the temp file or folder ``entry``, named for writer ``host``-``pid``, is left over:
    its writer is a process of this host that no longer runs, or it has not changed for
    :data:`STALE_AFTER_S` (a writer elsewhere); never this process's own."""
    if pid == os.getpid():
        return False  # this process's own (another thread may be writing it)
    if host == _host() and not _process_alive(pid):
        return True
    try:
        return time.time() - entry.stat(follow_symlinks=False).st_mtime > STALE_AFTER_S
    except OSError:
        return False


def remove_stale_temps(path, *, suffix: str = ".tmp", stem: str | None = None) -> list[Path]:
    """Remove the temp files beside ``path`` that an interrupted write of it left behind: names
    ``.NAME.HOST-PID.XXXXXXXX.tmp`` (``stem``/``suffix`` for :func:`atomic_path`'s
    ``.STEM.HOST-PID.XXXXXXXX.tmpSUFFIX``) whose writer is gone (module docstring). Returns
    what was removed; errors (a file another process removed first) are ignored."""
    path = Path(path)
    name = path.name if stem is None else stem
    pattern = re.compile(rf"\.{re.escape(name)}\.([A-Za-z0-9_-]+)-(\d+)\.[A-Za-z0-9_]+{re.escape(suffix)}")
    removed = []
    for e in stale_entries(path.parent, pattern, folders=False):
        with contextlib.suppress(OSError):
            os.unlink(e.path)
            removed.append(Path(e.path))
    return removed


def stale_entries(directory, pattern: re.Pattern, folders: bool) -> list[os.DirEntry]:
    """The entries of ``directory`` (files, or with ``folders`` folders) whose names match
    ``pattern`` (groups 1, 2: the writer's host and pid) and that :func:`temp_is_stale` calls left
    over; [] when the directory cannot be read."""
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return []
    out = []
    for e in entries:
        m = pattern.fullmatch(e.name)
        if m and e.is_dir(follow_symlinks=False) == folders and temp_is_stale(e, m.group(1), int(m.group(2))):
            out.append(e)
    return out


def _finish(tmp: str | Path, path: Path) -> None:
    """fsync'd ``tmp`` → ``path``: the target's permissions, rename, directory fsync."""
    os.chmod(tmp, default_mode(path))
    os.replace(tmp, path)
    fsync_dir(path.parent)


def fsync_dir(path) -> None:
    """fsync a folder (its entries: a rename in it survives a power loss); best effort."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def save_npz(path, arrays: dict[str, np.ndarray], compress: bool = False) -> Path:
    """Write ``arrays`` to ``path`` atomically and deterministically (entries sorted by name);
    ``compress`` deflates the entries (worth it for label images and masks)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=temp_prefix(path.name), suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            with zipfile.ZipFile(f, "w", compression=mode, allowZip64=True) as zf:
                for name in sorted(arrays):
                    info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
                    info.compress_type = mode
                    info.external_attr = 0o644 << 16
                    with zf.open(info, "w", force_zip64=True) as entry:
                        np.lib.format.write_array(entry, np.asanyarray(arrays[name]), allow_pickle=False)
            f.flush()
            os.fsync(f.fileno())
        _finish(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    remove_stale_temps(path)
    return path


#: Largest expansion a deflated entry may claim (a zip bomb claims far more).
_MAX_DEFLATE_RATIO = 2000


@contextlib.contextmanager
def atomic_path(path):
    """Write a file through a temporary name: yields a fresh path beside ``path`` with the same
    suffix (for writers that pick the format by extension, e.g. OpenCV, ezc3d, rerun); on normal
    exit the written file is fsynced and renamed over ``path``, on an exception it is removed, so
    ``path`` is either the complete new file or what it was before. A writer that produced no file
    raises :class:`InputError`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=temp_prefix(path.stem), suffix=f".tmp{path.suffix}")
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        if not tmp.is_file() or tmp.stat().st_size == 0:
            raise InputError(f"{path}: the writer produced no data")
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        _finish(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    remove_stale_temps(path, stem=path.stem, suffix=f".tmp{path.suffix}")


def load_npz(path, what: str = "file") -> dict[str, np.ndarray]:
    """Read every array of ``path`` eagerly; a missing, truncated or corrupt file raises
    :class:`InputError` naming the file and ``what`` it was meant to be.

    Every entry's ``.npy`` header is checked against the entry's size before anything is
    allocated (numpy allocates the header's shape before reading a zip member, so a corrupt
    header could ask for gigabytes); object arrays are refused (no pickles)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such {what}")
    try:
        with open(path, "rb") as f, zipfile.ZipFile(f) as zf:
            return {_entry_name(info): _read_entry(zf, info) for info in zf.infolist()}
    except InputError as exc:
        raise InputError(f"{path}: {what} is truncated or corrupt ({exc})") from None
    except Exception as exc:  # zipfile.BadZipFile, ValueError, EOFError, OSError, zlib.error, ...
        raise InputError(f"{path}: {what} is truncated or corrupt ({type(exc).__name__}: {exc})") from None


def _entry_name(info: zipfile.ZipInfo) -> str:
    if not info.filename.endswith(".npy"):
        raise InputError(f"entry {info.filename!r} is not an array (.npy)")
    return info.filename[:-4]


def _read_entry(zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> np.ndarray:
    """One ``.npy`` entry, its declared shape and dtype checked against the entry's size first."""
    if info.compress_type == zipfile.ZIP_STORED and info.compress_size != info.file_size:
        raise InputError(f"entry {info.filename!r}: stored size {info.compress_size} ≠ its size {info.file_size}")
    if info.compress_type != zipfile.ZIP_STORED and info.file_size > _MAX_DEFLATE_RATIO * info.compress_size + (1 << 20):
        raise InputError(f"entry {info.filename!r}: claims {info.file_size} bytes from {info.compress_size}")
    with zf.open(info) as fp:
        version = np.lib.format.read_magic(fp)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(fp)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(fp)
        else:
            raise InputError(f"entry {info.filename!r}: unsupported .npy version {version}")
        if dtype.hasobject:
            raise InputError(f"entry {info.filename!r}: object arrays are not read (no pickles)")
        n_bytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if n_bytes != info.file_size - fp.tell():
            raise InputError(f"entry {info.filename!r}: header declares {dtype} {shape} ({n_bytes} bytes), "
                             f"the entry holds {info.file_size - fp.tell()}")
        data = bytearray(fp.read(n_bytes))
    if len(data) != n_bytes:
        raise InputError(f"entry {info.filename!r}: {len(data)} of {n_bytes} bytes")
    return np.frombuffer(data, dtype=dtype).reshape(shape, order="F" if fortran else "C")


def write_text(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically: a temp file beside it, fsync, rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=temp_prefix(path.name), suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        _finish(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    remove_stale_temps(path)
    return path


#: The entry of a typed ``.npz`` holding its JSON manifest (:func:`save_npz_meta`).
META_KEY = "meta"


def save_npz_meta(path, arrays: dict[str, np.ndarray], meta: dict, fmt: str, version: int,
                  compress: bool = False) -> Path:
    """:func:`save_npz` of ``arrays`` plus the JSON manifest ``meta`` under :data:`META_KEY`,
    stamped with its format name ``fmt`` and ``version`` (the one version rule: a reader accepts
    its own version and older ones, :func:`load_npz_meta`)."""
    if META_KEY in arrays:
        raise InputError(f"{path}: an array may not be called {META_KEY!r} (the manifest's entry)")
    manifest = {**meta, "format": fmt, "version": int(version)}
    text = json.dumps(manifest, sort_keys=True, default=_json_default)
    return save_npz(path, {**arrays, META_KEY: np.frombuffer(text.encode(), dtype=np.uint8)}, compress)


def load_npz_meta(path, fmt: str, version: int, what: str) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, manifest) of a file :func:`save_npz_meta` wrote with format ``fmt``. Raises
    :class:`InputError` naming the file for a missing / corrupt file, a missing or unreadable
    manifest, another format, or a version newer than ``version``."""
    data = load_npz(path, what)
    try:
        meta = json.loads(bytes(data.pop(META_KEY)).decode())
        if not isinstance(meta, dict):
            raise ValueError("the manifest is not a JSON object")
    except (KeyError, ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: {what} has no readable manifest {META_KEY!r} ({exc})") from None
    if meta.get("format") != fmt:
        raise InputError(f"{path}: not a {what} (format {meta.get('format')!r}, expected {fmt!r})")
    v = meta.get("version")
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise InputError(f"{path}: {what} has no valid format version ({v!r})")
    if v > version:
        raise InputError(f"{path}: {what} format version {v} is newer than this library's {version}; "
                         "upgrade trophies_graph")
    return data, meta


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def jsonable(x):
    """Plain JSON types: dict keys as strings, numpy scalars and arrays unwrapped, NaN/inf → None,
    anything else (paths, …) as its string."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):
        return jsonable(x.tolist())
    if isinstance(x, bool) or x is None or isinstance(x, (str, int)):
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    return str(x)


def write_json(path, data) -> Path:
    """``data`` as indented JSON at ``path``, atomically (:func:`write_text`); NaN → null."""
    return write_text(path, json.dumps(jsonable(data), indent=2, allow_nan=False) + "\n")

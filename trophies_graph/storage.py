"""Deterministic, atomic ``.npz`` files: the one way this library writes arrays to disk.

``np.savez`` stamps each zip entry with the current time, so the same data written twice gives
different bytes; :func:`save_npz` writes fixed timestamps (same arrays → same bytes) into a temp
file beside the target, fsyncs it, then renames it over the target: a crash mid-write leaves the
previous file intact.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from trophies_graph.errors import InputError

_EPOCH = (1980, 1, 1, 0, 0, 0)


def save_npz(path, arrays: dict[str, np.ndarray], compress: bool = False) -> Path:
    """Write ``arrays`` to ``path`` atomically and deterministically (entries sorted by name);
    ``compress`` deflates the entries (worth it for label images and masks)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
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
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


@contextlib.contextmanager
def atomic_path(path):
    """Write a file through a temporary name: yields a fresh path beside ``path`` with the same
    suffix (for writers that pick the format by extension, e.g. OpenCV, ezc3d, rerun); on normal
    exit the written file is fsynced and renamed over ``path``, on an exception it is removed, so
    ``path`` is either the complete new file or what it was before. A writer that produced no file
    raises :class:`InputError`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        if not tmp.is_file() or tmp.stat().st_size == 0:
            raise InputError(f"{path}: the writer produced no data")
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def load_npz(path, what: str = "file") -> dict[str, np.ndarray]:
    """Read every array of ``path`` eagerly; a missing, truncated or corrupt file raises
    :class:`InputError` naming the file and ``what`` it was meant to be."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such {what}")
    try:
        with open(path, "rb") as f, np.load(f, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except Exception as exc:  # zipfile.BadZipFile, ValueError, EOFError, OSError ...
        raise InputError(f"{path}: {what} is truncated or corrupt ({type(exc).__name__}: {exc})") from None

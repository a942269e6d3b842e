"""Deterministic, atomic ``.npz`` files: the one way this library writes arrays to disk.

``np.savez`` stamps each zip entry with the current time, so the same data written twice gives
different bytes; :func:`save_npz` writes fixed timestamps (same arrays → same bytes) into a temp
file beside the target, fsyncs it, then renames it over the target: a crash mid-write leaves the
previous file intact.
"""

from __future__ import annotations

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

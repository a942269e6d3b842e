"""Exceptions and input checks shared by every module.

Every check raises :class:`InputError` with a message that names the offending input, its
expected shape and what was found, so that bad input never reaches gtsam (where a wrong shape can
segfault the process).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np


class TrophiesGraphError(Exception):
    """Base class of every error this library raises on purpose."""


class InputError(TrophiesGraphError, ValueError):
    """An input (array, file, name, config) is malformed; the message says which and how."""


class MissingExtraError(TrophiesGraphError, ImportError):
    """An optional package is not installed; the message names the pip extra that brings it."""


def import_optional(module: str, extra: str, purpose: str):
    """Import ``module`` (an optional dependency) or raise :class:`MissingExtraError` saying which
    extra installs it: ``pip install 'trophies-graph[<extra>]'``."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(
            f"{purpose} needs the optional package {module.split('.')[0]!r}: "
            f"pip install 'trophies-graph[{extra}]' ({exc})") from None


def check_array(
    x,
    name: str,
    shape: Sequence[int | None],
    *,
    dtype=np.float64,
    finite: bool = True,
) -> np.ndarray:
    """Return ``x`` as a C-contiguous array of ``dtype`` after checking its shape.

    ``shape`` lists the expected sizes, ``None`` meaning any size, e.g. ``(None, 3)`` for N×3.
    ``finite=True`` rejects NaN and inf. Raises :class:`InputError` naming ``name``.
    """
    try:
        a = np.ascontiguousarray(x, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: cannot be read as a {np.dtype(dtype).name} array ({exc})") from None
    expected = "×".join("N" if s is None else str(s) for s in shape)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise InputError(f"{name}: expected shape {expected}, got {'×'.join(map(str, a.shape)) or 'scalar'}")
    if finite and a.dtype.kind == "f" and not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise InputError(f"{name}: contains NaN or inf (first at index {tuple(int(i) for i in bad)})")
    return a


def check_name(value: str, name: str, available: Sequence[str]) -> str:
    """Check that ``value`` is one of ``available``; the error lists every available choice."""
    if value not in available:
        raise InputError(f"unknown {name} {value!r}; available: {', '.join(available)}")
    return value

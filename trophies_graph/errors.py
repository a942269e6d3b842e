"""One error hierarchy, and the input checks every module shares.

Every error this library raises on purpose is a :class:`TrophiesGraphError`: :class:`InputError`
(bad input: an array, file, name or configuration — the message names it, its expected form and
what was found) with its kinds (:class:`SessionFieldError`; ``frontends.FrontendError``,
``detect.DetectorNotInstalled``), :class:`SolverError` (an optimisation that cannot go on), and
the leaf package's ``factors.errors.FactorShapeError`` (the base class lives in ``factors``, which
depends on gtsam and numpy only). Checks run where values enter,
so bad input never reaches gtsam (where a wrong shape can segfault the process). The command line
turns these into one line and exit code 2; anything else is a bug (exit 3).
"""

from __future__ import annotations

import os
from typing import Sequence

import numpy as np

from factors.errors import FactorShapeError, TrophiesGraphError


class InputError(TrophiesGraphError, ValueError):
    """An input (array, file, name, config) is malformed; the message says which and how."""


class SolverError(TrophiesGraphError, RuntimeError):
    """An optimisation that cannot go on (a NaN, a diverging step); the message says where."""


class SessionFieldError(InputError):
    """A session field is invalid. ``field`` is its path (``cameras[1].poses[0].w_T_c``),
    ``file`` the file it was read from (None in memory); the message names both."""

    def __init__(self, field: str, detail: str, file: str | os.PathLike | None = None):
        self.field, self.detail, self.file = field, detail, None if file is None else str(file)
        where = f"{self.file}: {field}" if file is not None else f"session {field}"
        super().__init__(f"{where}: {detail}")

    def within(self, prefix: str) -> "SessionFieldError":
        return SessionFieldError(f"{prefix}.{self.field}" if prefix else self.field, self.detail, self.file)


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
    kind = getattr(x, "dtype", None)
    if kind is not None and np.dtype(dtype).kind in "fiu" and np.asarray(x).dtype.kind in "cUSOVmM":
        raise InputError(f"{name}: expected real numbers, got {np.asarray(x).dtype.name} values")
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


__all__ = ["FactorShapeError", "InputError", "SessionFieldError", "SolverError", "TrophiesGraphError",
           "check_array", "check_name"]

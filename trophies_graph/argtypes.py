"""Command-line option types that check their values where they enter (argparse ``type=``).

Each converts the text or raises ``argparse.ArgumentTypeError`` with the accepted range, which
argparse turns into one line naming the option and exit code 2.
"""

from __future__ import annotations

import argparse
import math


def _number(text: str, kind, what: str):
    try:
        v = kind(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if isinstance(v, float) and not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return v


def positive_float(text: str) -> float:
    v = _number(text, float, "a positive number")
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def non_negative_float(text: str) -> float:
    v = _number(text, float, "a number ≥ 0")
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a number ≥ 0, got {text!r}")
    return v


def probability(text: str) -> float:
    v = _number(text, float, "a number in [0, 1]")
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return v


def positive_int(text: str) -> int:
    v = _number(text, int, "a positive integer")
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def non_negative_int(text: str) -> int:
    v = _number(text, int, "an integer ≥ 0")
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer ≥ 0, got {text!r}")
    return v


def frame_slice(text: str) -> slice:
    """``START:STOP[:STEP]`` (Python slice syntax, parts optional; video frame indices) → slice."""
    parts = text.split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        vals = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:STOP[:STEP] (video frame indices), got {text!r}") from None
    if vals[2:] and vals[2] is not None and vals[2] < 1:
        raise argparse.ArgumentTypeError(f"expected a positive STEP in START:STOP[:STEP], got {text!r}")
    return slice(*vals)


__all__ = ["frame_slice", "non_negative_float", "non_negative_int", "positive_float", "positive_int", "probability"]

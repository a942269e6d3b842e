"""Checkpoints of the online estimator: plain numpy + JSON, written atomically.

A checkpoint holds the configuration, the warm-up result and every frame's measurements since
the first (``storage.save_npz_meta``, format :data:`FORMAT`). iSAM2's state depends on the whole
sequence of updates, so :func:`load_checkpoint` *replays* it — the same factors and updates in
the same order, entries and restarts included — which reproduces the uninterrupted run; the
stored history and values check the replay.
"""

from __future__ import annotations

import numpy as np

from trophies_graph.errors import InputError
from trophies_graph.solvers.online.config import OnlineConfig
from trophies_graph.solvers.online.people import WarmUp
from trophies_graph.storage import load_npz_meta, save_npz_meta

FORMAT = "trophies_graph.online_checkpoint"
VERSION = 4


def save_checkpoint(est, path) -> None:
    """Write ``est`` (an ``OnlineEstimator``) to ``path`` (.npz) atomically."""
    meta = {"config": est.cfg.to_json(), "layout": est.layout, "people": list(est.people),
            "cameras": [c.name for c in est.cameras], "model": est.model.name,
            "first": est.first, "last": est.last, "warmed_up": est.warm is not None}
    a = est.log.arrays(est.C, est.Kp)
    if est.warm is not None:
        a.update({f"warm_{k}": v for k, v in est.warm.arrays().items()})
        for k, v in est.history().items():
            a[f"history_{k}"] = v
        for k, v in est.current_values().items():
            a[f"values_{k}"] = v
    save_npz_meta(path, a, meta, FORMAT, VERSION)


def load_checkpoint(cls, path, cameras, model=None, check: bool = True, depth=()):
    """An ``OnlineEstimator`` (class ``cls``) rebuilt from the checkpoint at ``path`` with the
    same ``cameras`` (CameraInfo tuple); with ``check`` the replayed values must equal the stored
    ones (else :class:`InputError`)."""
    a, meta = load_npz_meta(path, FORMAT, VERSION, "online checkpoint")
    if meta["version"] != VERSION:
        raise InputError(f"{path}: online checkpoint version {meta['version']}, expected {VERSION}")
    names = [c.name for c in cameras]
    if names != meta.get("cameras"):
        raise InputError(f"{path}: checkpoint cameras {meta.get('cameras')}, given {names}")
    try:
        est = cls(cameras, meta["layout"], meta["people"], model, OnlineConfig.from_json(meta["config"]), depth)
        first, last, warmed = meta["first"], meta["last"], bool(meta["warmed_up"])
    except (KeyError, TypeError) as exc:
        raise InputError(f"{path}: online checkpoint manifest is incomplete ({type(exc).__name__}: {exc})") from None
    if est.model.name != meta.get("model"):
        raise InputError(f"{path}: checkpoint body model {meta.get('model')!r}, given {est.model.name!r}")
    for k in ("uv", "conf"):
        if k not in a:
            raise InputError(f"{path}: online checkpoint has no {k!r} array")
    est.log.first = first
    frames = list(zip(a["uv"], a["conf"], a["slam"], a["gravity"])) if "slam" in a else list(zip(a["uv"], a["conf"]))
    warm = WarmUp.from_arrays({k[5:]: v for k, v in a.items() if k.startswith("warm_")}) if warmed else None
    W = warm.start + est.cfg.warmup if warm is not None else len(frames)
    est._replay(frames, warm, W)
    if warm is not None and check:
        cur, h = est.current_values(), est.history()
        err = max(_max_diff(cur["w_T_root"], a.get("values_w_T_root")), _max_diff(cur["theta"], a.get("values_theta")),
                  _max_diff(h["joints"], a.get("history_joints")),
                  0.0 if np.array_equal(h["present"], a.get("history_present")) else np.inf)
        if err > 1e-9:
            raise InputError(f"{path}: replaying the checkpoint gives values {err:.3g} away from the "
                             "stored ones (different library versions?)")
    if est.last != last:
        raise InputError(f"{path}: checkpoint holds frames up to {est.last}, its metadata says {last}")
    return est


def _max_diff(a, b) -> float:
    """Largest |a − b| over the finite entries; inf if shapes or NaN positions differ (or b missing)."""
    if b is None:
        return np.inf
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or not np.array_equal(np.isnan(a), np.isnan(b)):
        return np.inf
    m = ~np.isnan(a)
    return float(np.abs(a[m] - b[m]).max(initial=0.0))


__all__ = ["FORMAT", "VERSION", "load_checkpoint", "save_checkpoint"]

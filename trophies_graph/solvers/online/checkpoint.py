"""Checkpoints of the online estimator: plain numpy + JSON, written atomically.

A checkpoint holds the configuration, the warm-up result and every frame's measurements since
the first — keypoints and the checked cues (regressor views, contact, gravity, depth views; the
depth sources and the counts of skipped cues in the manifest), moving cameras' streamed
trajectory poses and their warm-up (per-frame cameras, trajectory scales, head offsets, the
camera source's Sim(3)) — (``storage.save_npz_meta``, format :data:`FORMAT`, version
:data:`VERSION`; every field and array is checked on load, a bad one an :class:`InputError`). iSAM2's state depends on the whole
sequence of updates, so :func:`load_checkpoint` *replays* it — the same factors and updates in
the same order, entries and restarts included — which reproduces the uninterrupted run; the
stored history and values check the replay.
"""

from __future__ import annotations

import numpy as np

from trophies_graph.errors import InputError, check_array
from trophies_graph.geometry import check_poses
from trophies_graph.solvers.online.config import OnlineConfig
from trophies_graph.solvers.online.cues import DepthSourceInfo
from trophies_graph.solvers.online.log import cues_from_arrays
from trophies_graph.solvers.online.people import WarmUp
from trophies_graph.storage import load_npz_meta, save_npz_meta

FORMAT = "trophies_graph.online_checkpoint"
VERSION = 5


def save_checkpoint(est, path) -> None:
    """Write ``est`` (an ``OnlineEstimator``) to ``path`` (.npz) atomically."""
    meta = {"config": est.cfg.to_json(), "layout": est.layout, "people": list(est.people),
            "cameras": [c.name for c in est.cameras], "model": est.model.name,
            "first": est.first, "last": est.last, "warmed_up": est.warm is not None,
            "depth_sources": [d.to_json() for d in est.checker.sources], "skipped": est.skipped}
    a = est.log.arrays(est.C, est.Kp, est.model.n_betas)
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
    first, last = _field(meta, "first", int, path), _field(meta, "last", int, path)
    warmed = _field(meta, "warmed_up", bool, path)
    people = _field(meta, "people", list, path)
    if not all(isinstance(p, str) for p in people):
        raise InputError(f"{path}: checkpoint people: expected a list of ids")
    config = _field(meta, "config", dict, path)
    try:
        cfg = OnlineConfig.from_json(config)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: checkpoint config is malformed ({type(exc).__name__}: {exc})") from None
    est = cls(cameras, _field(meta, "layout", str, path), people, model, cfg, depth)
    try:
        est.checker.sources = [DepthSourceInfo.from_json(d) for d in _field(meta, "depth_sources", list, path)]
        est.checker.skipped = {str(k): int(v) for k, v in _field(meta, "skipped", dict, path).items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: online checkpoint manifest is incomplete ({type(exc).__name__}: {exc})") from None
    if est.model.name != meta.get("model"):
        raise InputError(f"{path}: checkpoint body model {meta.get('model')!r}, given {est.model.name!r}")
    for k in ("uv", "conf"):
        if k not in a:
            raise InputError(f"{path}: online checkpoint has no {k!r} array")
    N = len(a["uv"])
    uv = check_array(a["uv"], f"{path}: checkpoint uv", (N, est.C, est.H, est.Kp, 2), finite=False)
    conf = check_array(a["conf"], f"{path}: checkpoint conf", (N, est.C, est.H, est.Kp), finite=False)
    if N and (last - first + 1 != N):
        raise InputError(f"{path}: checkpoint frames {first}–{last} but {N} frames logged")
    for d in est.depth:   # sources given up front: their later views
        est.checker.source_index(-1, d)
    est.log.first = first if N else None
    try:
        cues = cues_from_arrays(a, first)
    except (KeyError, IndexError, ValueError, TypeError) as exc:
        raise InputError(f"{path}: online checkpoint cue arrays are incomplete ({type(exc).__name__}: {exc})") from None
    slam = [None] * N
    if est.rig is not None:
        if "slam" not in a:
            raise InputError(f"{path}: online checkpoint of moving cameras has no 'slam' array")
        slam = check_array(a["slam"], f"{path}: checkpoint slam", (N, est.C, 4, 4), finite=False)
        ok = np.isfinite(slam).all(axis=(2, 3))
        if not (ok | np.isnan(slam).all(axis=(2, 3))).all():
            raise InputError(f"{path}: checkpoint slam: each pose is finite or all NaN (tracking lost)")
        check_poses(slam[ok], f"{path}: checkpoint slam", (int(ok.sum()),))
    elif "slam" in a:
        raise InputError(f"{path}: online checkpoint has moving cameras' 'slam' array, the cameras given are static")
    frames = [(*est._sanitize(u, c), est.checker.check_logged(q, f"{path}: logged row {n} cues"), sl)
              for n, (u, c, q, sl) in enumerate(zip(uv, conf, cues, slam))]
    warm = None
    if warmed:
        warm = WarmUp.from_arrays({k[5:]: v for k, v in a.items() if k.startswith("warm_")}, est.H, est.cfg.warmup,
                                  est.model.n_betas, est.A, est.C, str(path))
        if warm.start + est.cfg.warmup > N:
            raise InputError(f"{path}: checkpoint warm-up starts at row {warm.start}, {N} frames logged")
    W = warm.start + est.cfg.warmup if warm is not None else len(frames)
    try:
        est._replay(frames, warm, W)
    except RuntimeError as exc:   # gtsam's (an ill-posed system): values no run of this code wrote
        why = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"{path}: replaying the online checkpoint fails ({why}): its arrays are not "
                         "those of a run") from None
    if warm is not None and check:
        cur, h = est.current_values(), est.history()
        err = max(_max_diff(cur["w_T_root"], a.get("values_w_T_root")), _max_diff(cur["theta"], a.get("values_theta")),
                  _max_diff(h["joints"], a.get("history_joints")),
                  _max_diff(cur["w_T_c"], a.get("values_w_T_c")) if "w_T_c" in cur else 0.0,
                  0.0 if np.array_equal(h["present"], a.get("history_present")) else np.inf)
        if err > 1e-9:
            raise InputError(f"{path}: replaying the checkpoint gives values {err:.3g} away from the "
                             "stored ones (different library versions?)")
    if est.last != last:
        raise InputError(f"{path}: checkpoint holds frames up to {est.last}, its metadata says {last}")
    return est


def _field(meta: dict, key: str, kind, path):
    v = meta.get(key)
    if not isinstance(v, kind) or (kind is int and isinstance(v, bool)):
        raise InputError(f"{path}: online checkpoint manifest {key}: expected {kind.__name__}, got {v!r:.60}")
    return v


def _max_diff(a, b) -> float:
    """Largest |a − b| over the finite entries; inf if shapes or NaN positions differ (or b missing)."""
    if b is None or np.asarray(b).dtype.kind not in "fiu":
        return np.inf
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or not np.array_equal(np.isnan(a), np.isnan(b)):
        return np.inf
    m = ~np.isnan(a)
    return float(np.abs(a[m] - b[m]).max(initial=0.0))


__all__ = ["FORMAT", "VERSION", "load_checkpoint", "save_checkpoint"]

"""Benchmark of the fused forward kinematics + projection with all Jacobians.

Problem: the built-in body (24 joints), the ``coco23`` layout (23 keypoints), 4 distorted static
cameras, all Jacobians (root, θ, β, camera). Figures are medians of wall-clock times after a
warm-up (JIT compilation excluded), in µs:

- ``fk_single_us``: one frame through the prepared path a factor uses — ``prepare_body`` once,
  intrinsics packed once, then ``project_prepared(..., out=buffer)`` per linearisation
  (validation, dispatch and kernel included);
- ``fk_batched_us_per_frame``: 300 frames in one ``project_prepared`` call (fresh outputs, one
  thread), divided by 300.

Also reported: the same single frame with fresh outputs, through the one-off ``project_body``,
and the batch with reused outputs and with two threads. On a shared machine the figures move with
the load; ``load_average`` records it.
"""

from __future__ import annotations

import gc
import os
import platform
import time

import numba
import numpy as np

from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.kinematics import prepare_body
from trophies_graph.body.model import upright_rotation
from trophies_graph.body.projection import project_body, project_prepared
from trophies_graph.camera import Intrinsics, intrinsics_array
from trophies_graph.geometry import exp_so3

TARGETS = {"fk_single_us": 80.0, "fk_batched_us_per_frame": 25.0}
LAYOUT = "coco23"
FRAMES = 300
CAMERAS = 4


def _look_at(centre, target):
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = centre
    return T


def _problem(rng, T):
    intr = [Intrinsics(1100.0, 1100.0, 960.0, 540.0, 1920, 1080, (-0.1, 0.03, 1e-3, -5e-4, 0.0))
            for _ in range(CAMERAS)]
    cams = np.array([_look_at([4.0 * np.cos(a), 4.0 * np.sin(a), 1.6], [0.0, 0.0, 0.9])
                     for a in np.linspace(0, 2 * np.pi, CAMERAS, endpoint=False)])
    roots = np.tile(np.eye(4), (T, 1, 1))
    for t in range(T):
        roots[t, :3, :3] = upright_rotation(rng.uniform(-np.pi, np.pi)) @ exp_so3(rng.normal(0, 0.05, 3))
        roots[t, :3, 3] = [rng.normal(0, 0.3), rng.normal(0, 0.3), 0.95]
    return intr, cams, roots, rng.normal(0, 0.3, (T, 69))


def _median_us(fn, reps: int) -> float:
    fn()
    times = np.empty(reps)
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for i in range(reps):
            t0 = time.perf_counter_ns()
            fn()
            times[i] = time.perf_counter_ns() - t0
    finally:
        if gc_was:
            gc.enable()
    return float(np.median(times)) / 1e3


def run(quick: bool = False) -> dict:
    """Measure; returns the JSON-ready figures (µs) and the problem size."""
    rng = np.random.default_rng(0)
    model = BuiltinBody()
    betas = rng.normal(0, 1, model.n_betas)
    intr, cams, roots, thetas = _problem(rng, FRAMES)
    t0 = time.perf_counter()
    body = prepare_body(model, LAYOUT, betas)
    ia = intrinsics_array(intr)
    r1, th1 = roots[:1].copy(), thetas[:1].copy()
    buf1 = project_prepared(body, r1, th1, ia, cams)
    buf = project_prepared(body, roots, thetas, ia, cams)
    project_prepared(body, roots[:32], thetas[:32], ia, cams, threads=2)
    warmup_s = time.perf_counter() - t0

    n1, nb = (300, 5) if quick else (3000, 30)
    out = {
        "model": model.name,
        "layout": LAYOUT,
        "joints": model.n_joints,
        "keypoints": body.n_keypoints,
        "cameras": CAMERAS,
        "frames": FRAMES,
        "betas": model.n_betas,
        "repeats_single": n1,
        "repeats_batched": nb,
    }
    out["fk_single_us"] = _median_us(lambda: project_prepared(body, r1, th1, ia, cams, out=buf1), n1)
    out["fk_single_fresh_outputs_us"] = _median_us(lambda: project_prepared(body, r1, th1, ia, cams), n1)
    out["project_body_single_us"] = _median_us(
        lambda: project_body(model, r1, th1, betas, LAYOUT, intr, cams), n1)
    out["fk_batched_us_per_frame"] = _median_us(lambda: project_prepared(body, roots, thetas, ia, cams), nb) / FRAMES
    out["fk_batched_reused_outputs_us_per_frame"] = _median_us(
        lambda: project_prepared(body, roots, thetas, ia, cams, out=buf), nb) / FRAMES
    out["fk_batched_2_threads_us_per_frame"] = _median_us(
        lambda: project_prepared(body, roots, thetas, ia, cams, threads=2), nb) / FRAMES
    out.update(
        warmup_s=warmup_s,
        load_average=list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        cpu_count=os.cpu_count(),
        machine=platform.machine(),
        python=platform.python_version(),
        numpy=np.__version__,
        numba=numba.__version__,
        threading_layer=_threading_layer(),
        quick=bool(quick),
    )
    return out


def _threading_layer():
    try:
        return numba.threading_layer()
    except ValueError:
        return None


def format_table(result: dict) -> str:
    """A plain-text table of the figures against the issue's targets."""
    rows = [
        ("one frame, prepared, reused outputs (fk_single_us)", "fk_single_us"),
        ("one frame, prepared, fresh outputs", "fk_single_fresh_outputs_us"),
        ("one frame, project_body (one-off call)", "project_body_single_us"),
        (f"{result['frames']} frames, per frame (fk_batched_us_per_frame)", "fk_batched_us_per_frame"),
        (f"{result['frames']} frames, reused outputs, per frame", "fk_batched_reused_outputs_us_per_frame"),
        (f"{result['frames']} frames, 2 threads, per frame", "fk_batched_2_threads_us_per_frame"),
    ]
    head = (f"bench fk: {result['model']} body, {result['joints']} joints, {result['keypoints']} "
            f"keypoints ({result['layout']}), {result['cameras']} cameras, all Jacobians; "
            f"median µs; load average {result.get('load_average')}")
    w = max(len(r[0]) for r in rows)
    lines = [head, f"{'what':<{w}}  {'µs':>8}  {'target':>7}"]
    for label, key in rows:
        target = TARGETS.get(key)
        t = f"≤ {target:g}" if target else ""
        ok = "" if target is None else ("  ok" if result[key] <= target else "  MISSED")
        lines.append(f"{label:<{w}}  {result[key]:8.1f}  {t:>7}{ok}")
    return "\n".join(lines)


__all__ = ["format_table", "run"]

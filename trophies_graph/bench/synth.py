"""``trophies-graph bench synth``: how long generating each synthetic preset takes.

Times are wall-clock seconds in this process after one warm-up generation (imports and numba
kernels compiled), median of three runs for ``static4``; one run for the other presets.
"""

from __future__ import annotations

import time

import numpy as np

from trophies_graph import synth


def _time(preset, seed, frames=None):
    t0 = time.perf_counter()
    synth.generate(preset, seed=seed, frames=frames)
    return time.perf_counter() - t0


def run(quick: bool = False) -> dict:
    synth.generate("static4", seed=0, frames=10)  # warm-up: imports, JIT
    result = {"synth_static4_s": float(np.median([_time("static4", s) for s in range(1 if quick else 3)]))}
    if not quick:
        for preset in ("static4-2p", "ego4", "mono", "crowd"):
            result[f"synth_{preset.replace('-', '_')}_s"] = _time(preset, 0)
    result["frames"] = synth.PRESETS["static4"].frames
    return result


def format_table(result: dict) -> str:
    rows = [f"{'preset':<14}{'seconds':>10}"]
    for key, value in result.items():
        if key.startswith("synth_"):
            rows.append(f"{key[6:-2]:<14}{value:>10.2f}")
    return "bench synth (wall time per generated scene, 300 frames, warm)\n" + "\n".join(rows)

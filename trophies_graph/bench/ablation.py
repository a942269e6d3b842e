"""``trophies-graph bench ablation``: the alignment-and-optimisation stage, row by row.

The uncalibrated setting: cameras start from the DUSt3R-like up-to-scale poses only
(``camera_source="dust3r"``; SLAM-like trajectories for the moving cameras of ``ego4``), no rig
calibration; the world is placed by :func:`trophies_graph.init.world.initialize_world` and
refined in one graph (:mod:`trophies_graph.graph.world`). Presets ``static4`` (static ring, scene
depth) and ``ego4`` (head-mounted cameras), seeds 0–2, median over seeds. Rows (each differs from
``full`` only by what its name says):

- ``init``: the front-ends and the closed-form alignment, no optimisation: the cameras are the
  front-end's poses through the closed-form Sim(3)s, the bodies the initialisation's fit;
- ``per_frame``: HSfM-style, every frame its own problem (own shape, no temporal or contact
  terms) against the initial cameras, frozen — so without the camera-side groups either (Sim(3),
  scene, gravity: they act on cameras), only the bodies and the floor;
- ``full``: everything (scene points and depth, floor, contact, gravity, temporal terms);
- ``no_contact``: without the contact terms (planted feet do not slide, sole heights on the
  floor in contact; the penetration penalty stays);
- ``no_gravity``: without IMU gravity — neither in the initialisation (the up direction then
  comes from the people) nor as factors (camera attitude, floor normal vs up);
- ``no_temporal``: without the constant-velocity priors on roots and joint angles;
- ``per_frame_scale``: one metric-depth scale per frame (α_t) instead of one per video (each
  camera's depth source); identical to ``full`` for static cameras, whose depth has one frame;
- ``no_head_camera``: worn cameras not tied to their wearers' heads (only for presets with worn
  cameras, ``ego4``).

Every row starts from the same initialisation (``initialize_world``: it uses IMU gravity except
in ``no_gravity``, and the contact probabilities to find the floor).

Columns: the paper's metrics (``trophies_graph.evaluate`` names and conventions) plus
penetration, foot skating, gravity error and metric scale error; ``wall_s`` is the whole
``solve`` in this process (numba compiled beforehand).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from trophies_graph import synth
from trophies_graph.config import ProblemConfig
from trophies_graph.evaluate import evaluate
from trophies_graph.init import initial_estimate
from trophies_graph.solvers.batch import SolverConfig, solve

METRICS = ("w_mpjpe_se3_mm", "w_mpjpe_mm", "wa_mpjpe_mm", "pa_mpjpe_mm", "accel_mm", "te_m", "s_te_m",
           "rra_5", "cca_10", "s_cca_10", "penetration_p95_mm", "foot_skate_mm", "gravity_err_deg",
           "scale_err_pct", "wall_s")
ROWS = {
    "per_frame": {"per_frame": True},
    "full": {},
    "no_contact": {"contact": False},
    "no_gravity": {"gravity": False},
    "no_temporal": {"temporal": False},
    "per_frame_scale": {"depth_scale": "per_frame"},
    "no_head_camera": {"head_camera": False},
}
PRESETS = ("static4", "ego4")


def _config(**kw) -> SolverConfig:
    return SolverConfig(problem=ProblemConfig(camera_source="dust3r", **kw), progress=False)


def _row(estimate, truth, wall) -> dict:
    m = evaluate(estimate, truth)
    return {**{k: float(m[k]) for k in METRICS if k != "wall_s"}, "wall_s": float(wall)}


def _warm() -> None:
    """Compile the kernels outside the timed runs (once per process)."""
    warm = synth.generate("static4", seed=99, frames=20)
    solve(warm.session, config=_config())


def _seed_rows(preset: str, seed: int, frames: int, warm: bool = False, rows=None) -> dict:
    """The rows (default all) of one (preset, seed): {row: metrics}."""
    if warm:
        _warm()
    scene = synth.generate(preset, seed=seed, frames=frames)
    t0 = time.perf_counter()
    est = initial_estimate(scene.session, config=ProblemConfig(camera_source="dust3r"))
    out = {"init": _row(est, scene.truth, time.perf_counter() - t0)}
    worn = any(c.worn_by is not None for c in scene.session.cameras)
    for name, kw in ROWS.items():
        if (name == "no_head_camera" and not worn) or (rows is not None and name not in rows):
            continue
        t0 = time.perf_counter()
        res = solve(scene.session, config=_config(**kw))
        out[name] = r = _row(res.estimate, scene.truth, time.perf_counter() - t0)
        print(f"  {preset} seed {seed} {name}: W-MPJPE {r['w_mpjpe_se3_mm']:.1f} mm, {r['wall_s']:.1f} s",
              file=sys.stderr, flush=True)
    return out


def run(quick: bool = False, presets=PRESETS, seeds=None, frames: int | None = None, jobs: int = 1,
        rows=None) -> dict:
    """The ablation (module docstring). ``jobs`` > 1 runs the (preset, seed) cases in that many
    processes (each compiles its kernels first); wall times then carry the others' load.
    ``rows``: only these rows (and ``init``), e.g. to re-measure one."""
    unknown = sorted(set(rows or ()) - set(ROWS))
    if unknown:
        raise ValueError(f"bench ablation: unknown row(s) {unknown}; rows: {', '.join(ROWS)}")
    seeds = ([0] if quick else [0, 1, 2]) if seeds is None else list(seeds)
    frames = (100 if quick else 300) if frames is None else frames
    for preset in presets:
        if preset not in PRESETS:
            raise ValueError(f"bench ablation: unknown preset {preset!r}; presets: {', '.join(PRESETS)}")
    cases = [(p, s) for p in presets for s in seeds]
    if jobs > 1:
        import multiprocessing as mp

        order = sorted(cases, key=lambda c: c[0] != "ego4")  # the long cases first
        with mp.get_context("spawn").Pool(min(jobs, len(cases))) as pool:
            done = pool.starmap(_seed_rows, [(p, s, frames, True, rows) for p, s in order])
        results = dict(zip(order, done))
    else:
        _warm()
        results = {c: _seed_rows(*c, frames, False, rows) for c in cases}
    out = {"seeds": seeds, "frames": frames, "jobs": jobs}
    for preset in presets:
        per_seed = [results[(preset, s)] for s in seeds]
        rows = {name: [r[name] for r in per_seed if name in r] for name in ("init", *ROWS)}
        out[preset] = {name: {k: float(np.median([r[k] for r in rs])) for k in METRICS}
                       for name, rs in rows.items() if rs}
        out[preset]["_per_seed"] = {name: rs for name, rs in rows.items() if rs}
    return out


_SHOW = (("w_mpjpe_se3_mm", "W-MPJPE", ".1f"), ("wa_mpjpe_mm", "WA-MPJPE", ".1f"), ("pa_mpjpe_mm", "PA-MPJPE", ".1f"),
         ("accel_mm", "Accel", ".2f"), ("te_m", "TE m", ".3f"), ("s_te_m", "s-TE m", ".3f"), ("rra_5", "RRA@5", ".2f"),
         ("cca_10", "CCA@10", ".2f"), ("penetration_p95_mm", "pen p95", ".1f"), ("foot_skate_mm", "skate", ".2f"),
         ("gravity_err_deg", "grav °", ".2f"), ("scale_err_pct", "scale %", ".2f"), ("wall_s", "wall s", ".1f"))


def format_table(result: dict) -> str:
    lines = [f"bench ablation: uncalibrated (DUSt3R-like cameras, SLAM-like trajectories), seeds "
             f"{result['seeds']}, {result['frames']} frames, {result.get('jobs', 1)} process(es), median. W-MPJPE: HSfM (SE(3) of the cameras, "
             "no scale); WA: WHAM chunks; mm, mm/frame² (Accel), mm/frame (skate)"]
    for preset in PRESETS:
        if preset not in result:
            continue
        lines.append(f"\n{preset}")
        lines.append(f"{'':<16}" + "".join(f"{label:>10}" for _, label, _ in _SHOW))
        for row, vals in result[preset].items():
            if row.startswith("_"):
                continue
            lines.append(f"{row:<16}" + "".join(f"{vals[k]:>10{fmt}}" for k, _, fmt in _SHOW))
        r = result[preset]
        if not {"full", "per_frame", "no_contact", "init"} <= set(r):
            continue
        f, p, nc, i = r["full"], r["per_frame"], r["no_contact"], r["init"]
        lines.append(f"full ÷ per_frame: W-MPJPE {f['w_mpjpe_se3_mm'] / p['w_mpjpe_se3_mm']:.3f}, Accel "
                     f"{f['accel_mm'] / p['accel_mm']:.3f};  full ÷ init s-TE {f['s_te_m'] / i['s_te_m']:.3f};  "
                     f"skate full ÷ no_contact {f['foot_skate_mm'] / nc['foot_skate_mm']:.3f}")
    return "\n".join(lines)

"""``trophies-graph bench model-error``: people the estimator's body model did not generate.

Every take has 3D truth keypoints that are *not* the estimator's body model, projected into
calibrated cameras; the estimate is scored against that truth, next to plain triangulation of
the same pixels. Benchmarks (``CASES``):

- ``pose2sim``: the Pose2Sim balancing trial's triangulated markers (``pose-3d/*_filt_butterworth.trc``
  of the vendored demo, ``tests/data/pose2sim_demo``, BSD-3-Clause: a real person, 21 BODY_25B
  markers, 100 frames at 60 fps) in layout ``body25b`` (no eyes and ears: never observed, never
  scored), projected through the real rig ``Calib_scene.toml`` (4 cameras, 1088×1920, OpenCV
  distortion), estimated with the built-in body;
- ``A>B``: a synthetic ``static4`` take (:func:`trophies_graph.synth.generate`, 4 cameras, layout
  ``coco23``, 30 fps) whose person body model A generated (``model=A``, shapes inside A's bounds),
  estimated with body model B: ``anny`` (optional extra), ``builtin``, ``smpl`` (a SMPL-format file
  built by ``tests/smpl_fixture.py`` with anatomically placed keypoint vertices; skipped with a
  note without the repository's tests). ``builtin>builtin`` is the control (no model error).

Pixels (one seed = one draw; synthetic takes: also a different person per seed): the noise-free
projection of every truth keypoint in front of a camera and inside its image, plus isotropic
Gaussian noise σ px per coordinate, confidence ``CONF`` for every detection (outliers included:
the detector does not know), ``MISS_RATE`` of the detections dropped; condition ``outliers`` also
replaces ``OUTLIER_RATE`` of them by outliers (half a random pixel in the image, half the
left/right mirror keypoint's pixel). The cameras are known exactly (the calibration the pixels
were made with), stated σ 0.005 rad / 0.01 m.

Methods, on the same pixels:

- ``dlt``: plain linear triangulation (:func:`dlt_triangulate`: undistorted normalised
  coordinates, every view that sees the keypoint, unweighted, SVD), ≥ 2 views;
- ``anipose``: aniposelib's ``CameraGroup.triangulate_optim`` with its defaults (extra ``peers``);
- ``ours``: our batch solve with the estimator's body, **rig frozen at the calibration**:
  :func:`~trophies_graph.init.people.initialize_people` in the given cameras
  (``refine_cameras=False``), then :func:`~trophies_graph.solvers.batch.solve` with
  ``people_init`` and ``ProblemConfig(cameras="frozen", sigma_px=σ)`` (the true noise), the
  other options at their defaults; its keypoints are the body's keypoints of the layout (or
  the estimate's own, when its person track carries ``keypoints``).
  ``rejected``: the fraction of detections the robust loss rejects (weight < 0.5,
  ``BatchResult.residuals``), with its per-keypoint split;
- ``ours_cli``: what ``trophies-graph solve SESSION --cameras frozen --sigma-px σ --model B``
  does (``solve`` initialising itself: static cameras are refined in the initialisation, then
  frozen); σ = 2 px only;
- ``floor``: inverse kinematics of the estimator's body straight to the noise-free truth
  keypoints (:func:`~trophies_graph.init.bodyfit.fit_body`, every frame, one shape, its robust
  schedule with more iterations; about 1 mm for the model's own people, from fit_body's pose
  priors): the model's own error, the floor of any estimate that is a body of this model
  (seed-independent for ``pose2sim``).

Error: mean Euclidean distance (mm) between estimate and truth over the scored keypoints: truth
present and at least two cameras detecting the keypoint in that frame (so every method places
a point), per joint group (``GROUPS``) and over all; the median over seeds of each seed's
mean. Failures (e.g. a body model's initialisation raising) are reported with their message,
never hidden.
"""

from __future__ import annotations

import importlib.util
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from trophies_graph import synth
from trophies_graph.bench.real_pose2sim import anipose_camera_group, anipose_optim
from trophies_graph.body import load_model
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.body.layouts import layout_names, mirror_index
from trophies_graph.camera import undistort_pixels
from trophies_graph.config import ProblemConfig
from trophies_graph.errors import InputError, check_array
from trophies_graph.init.bodyfit import fit_body
from trophies_graph.io.calibration import read_calibration
from trophies_graph.io.trc import read_trc
from trophies_graph.metrics import rotation_angle_deg
from trophies_graph.session import CameraInfo, CameraPoses, Session
from trophies_graph.solvers.batch import SolverConfig, solve
from trophies_graph.synth.render import project_visible

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "tests" / "data" / "pose2sim_demo"
MARKERS = (DEMO / "S00_P00_SingleParticipant" / "S00_P00_T01_BalancingTrial" / "pose-3d"
           / "S00_P00_T01_BalancingTrial_0-100_filt_butterworth.trc")
CALIBRATION = DEMO / "calibration" / "Calib_scene.toml"
SMPL_FIXTURE = REPO / "tests" / "smpl_fixture.py"

SIGMAS = (1.0, 2.0, 5.0, 10.0)
SEEDS = 5
CONF = 0.9
MISS_RATE = 0.05
OUTLIER_RATE = 0.10
#: Stated one-sigma error of the (exact) calibration in the sessions (rad, m).
CAMERA_SIGMA = (0.005, 0.01)
#: σ (px) at which ``ours_cli`` (the solve command's own initialisation) also runs.
CLI_SIGMA = 2.0

#: Joint groups (canonical keypoint names; a layout scores those it has).
GROUPS: dict[str, tuple[str, ...]] = {
    "head": ("nose", "left_eye", "right_eye", "left_ear", "right_ear", "head_top", "neck"),
    "arms": ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist"),
    "hips": ("left_hip", "right_hip", "mid_hip"),
    "legs": ("left_knee", "right_knee", "left_ankle", "right_ankle"),
    "feet": ("left_big_toe", "left_small_toe", "left_heel", "right_big_toe", "right_small_toe", "right_heel"),
}


@dataclass(frozen=True)
class Case:
    """One benchmark: where its truth comes from and which body model estimates it."""

    name: str
    truth: str          # "pose2sim" or a body model name: "builtin", "anny", "smpl"
    estimator: str      # "builtin", "anny", "smpl"
    sigmas: tuple[float, ...]
    outliers: bool      # also the condition with OUTLIER_RATE outliers


CASES: tuple[Case, ...] = (
    Case("pose2sim", "pose2sim", "builtin", SIGMAS, True),
    Case("anny>builtin", "anny", "builtin", (2.0, 10.0), False),
    Case("builtin>anny", "builtin", "anny", (2.0, 10.0), False),
    Case("smpl>builtin", "smpl", "builtin", (2.0, 10.0), False),
    Case("builtin>smpl", "builtin", "smpl", (2.0, 10.0), False),
    Case("anny>smpl", "anny", "smpl", (2.0,), False),
    Case("smpl>anny", "smpl", "anny", (2.0,), False),
    Case("builtin>builtin", "builtin", "builtin", (2.0, 10.0), False),
)
QUICK_CASES = ("pose2sim", "anny>builtin", "builtin>anny")


# ============================================================================ takes
@dataclass
class Take:
    """Truth and cameras of one benchmark take (one person).

    ``points`` (T, K, 3) world z-up metres in ``layout`` (NaN = no truth), ``intrinsics`` (C,),
    ``w_T_c`` (C, 4, 4), ``names`` camera names, ``fps``.
    """

    name: str
    layout: str
    points: np.ndarray
    intrinsics: list
    w_T_c: np.ndarray
    names: tuple[str, ...]
    fps: float

    @property
    def calibration(self):
        """A calibration-like record (names, intrinsics, w_T_c) for aniposelib."""
        return SimpleNamespace(names=self.names, intrinsics=self.intrinsics, w_T_c=self.w_T_c)


def pose2sim_take(frames: int | None = None, markers=MARKERS, calibration=CALIBRATION) -> Take:
    """The balancing trial's markers (first ``frames``) in layout ``body25b`` and ``Calib_scene``."""
    for f in (markers, calibration):
        if not Path(f).is_file():
            raise InputError(f"{f}: missing (the Pose2Sim demo is vendored under tests/data/pose2sim_demo)")
    trc = read_trc(markers)
    cal = read_calibration(calibration)
    pts = trc.in_layout("body25b")
    if frames is not None:
        pts = pts[:frames]
    return Take("pose2sim", "body25b", pts, list(cal.intrinsics), np.asarray(cal.w_T_c), tuple(cal.names),
                float(trc.rate))


def synthetic_take(truth_model, seed: int, frames: int) -> Take:
    """A ``static4`` take whose person ``truth_model`` generated (noise-free: the truth only)."""
    sc = synth.generate("static4", seed=seed, frames=frames, model=truth_model,
                        outlier_rate=0.0, miss_rate=0.0)
    s = sc.session
    return Take(f"static4/{sc.truth.people[0].model}", s.layout, sc.extras["keypoints_world"][0],
                [c.intrinsics for c in s.cameras], sc.truth.w_T_c[0], tuple(s.camera_names), float(s.info["fps"]))


def project_take(take: Take) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free pixels (C, T, K, 2) of the truth keypoints and ``visible`` (C, T, K): in front
    of the camera (depth > 0.1 m) and inside the image; NaN elsewhere."""
    P = check_array(take.points, "truth points (T×K×3)", (None, None, 3), finite=False)
    T, K = P.shape[:2]
    C = len(take.intrinsics)
    uv = np.full((C, T, K, 2), np.nan)
    vis = np.zeros((C, T, K), bool)
    ok = np.isfinite(P).all(-1).reshape(-1)
    for i in range(C):
        u, v = project_visible(take.intrinsics[i], take.w_T_c[i], np.where(ok[:, None], P.reshape(-1, 3), 0.0))
        v &= ok
        uv[i] = np.where(v[:, None], u, np.nan).reshape(T, K, 2)
        vis[i] = v.reshape(T, K)
    return uv, vis


def render_pixels(rng, uv_clean, visible, sigma_px: float, miss_rate: float, outlier_rate: float,
                  mirror, sizes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Detections from noise-free pixels ``uv_clean`` (C, T, K, 2) where ``visible`` (C, T, K).

    Gaussian noise σ px per coordinate; ``outlier_rate`` of the visible keypoints become
    outliers (half: the ``mirror`` keypoint's pixel plus noise when it is visible and not the
    keypoint itself, else a uniform pixel in the image of ``sizes`` (C, 2) = (width, height));
    ``miss_rate`` of the others are dropped. Returns uv (NaN = none), conf (``CONF``, 0 = none)
    and the outlier mask, (C, T, K, 2), (C, T, K), (C, T, K).
    """
    C, T, K, _ = uv_clean.shape
    mirror = np.asarray(mirror)
    noise = sigma_px * rng.standard_normal(uv_clean.shape)
    uv = uv_clean + noise
    outlier = visible & (rng.random((C, T, K)) < outlier_rate)
    swap = outlier & (rng.random((C, T, K)) < 0.5) & visible[..., mirror] & (mirror != np.arange(K))
    rand = outlier & ~swap
    wh = np.asarray(sizes, dtype=float)[:, None, None, :]
    uv = np.where(swap[..., None], uv_clean[..., mirror, :] + noise, uv)
    uv = np.where(rand[..., None], rng.random((C, T, K, 2)) * wh, uv)
    miss = visible & ~outlier & (rng.random((C, T, K)) < miss_rate)
    keep = visible & ~miss
    uv = np.where(keep[..., None], uv, np.nan)
    return uv, np.where(keep, CONF, 0.0), outlier & keep


def make_session(take: Take, uv, conf):
    """A Session of one person (``uv`` (C, T, K, 2), ``conf`` (C, T, K)), the cameras as the
    pose source ``calibration`` with the stated σ ``CAMERA_SIGMA``; no per-view bodies, no contact."""
    cams = tuple(CameraInfo(n, k, static=True, poses=(CameraPoses("calibration", T, *CAMERA_SIGMA),))
                 for n, k, T in zip(take.names, take.intrinsics, take.w_T_c))
    T = uv.shape[1]
    return Session(cams, ("person0",), take.layout, uv[:, :, None], conf[:, :, None],
                   times=np.arange(T) / take.fps, info={"generator": "bench model-error", "take": take.name})


# ============================================================================ methods
def dlt_triangulate(uv, intrinsics, w_T_c) -> np.ndarray:
    """(T, K, 3) plain DLT of ``uv`` (C, T, K, 2) (NaN = missing) in cameras ``w_T_c`` (C, 4, 4).

    Pixels are undistorted to normalised coordinates x = (X_c/Z_c, Y_c/Z_c); each view adds the
    rows x·P₃ − P₁, y·P₃ − P₂ of its projection P = [R | t] (x_c = R·X + t); the point is the
    right singular vector of the smallest singular value, unweighted. NaN with fewer than 2 views.
    """
    uv = check_array(uv, "uv (C×T×K×2 px)", (None, None, None, 2), finite=False)
    C, T, K, _ = uv.shape
    w_T_c = check_array(w_T_c, f"w_T_c ({C}×4×4)", (C, 4, 4))
    if len(intrinsics) != C:
        raise InputError(f"intrinsics: {len(intrinsics)} for {C} cameras")
    N = T * K
    A = np.zeros((N, 2 * C, 4))
    seen = np.zeros((C, N), bool)
    for i in range(C):
        z = uv[i].reshape(N, 2)
        ok = np.isfinite(z).all(-1)
        if not ok.any():
            continue
        rays = undistort_pixels(intrinsics[i], z[ok]).rays
        x = rays[:, :2] / rays[:, 2:3]
        R, c = w_T_c[i, :3, :3], w_T_c[i, :3, 3]
        P = np.hstack([R.T, (-R.T @ c)[:, None]])
        rows = np.zeros((ok.sum(), 2, 4))
        rows[:, 0] = x[:, :1] * P[2] - P[0]
        rows[:, 1] = x[:, 1:] * P[2] - P[1]
        A[ok, 2 * i:2 * i + 2] = rows
        seen[i] = ok
    out = np.full((N, 3), np.nan)
    good = seen.sum(0) >= 2
    if good.any():
        _, _, Vt = np.linalg.svd(A[good])
        X = Vt[:, -1]
        with np.errstate(divide="ignore", invalid="ignore"):
            out[good] = X[:, :3] / X[:, 3:]
    return out.reshape(T, K, 3)


def anipose_triangulate(take: Take, uv) -> np.ndarray:
    """(T, K, 3) aniposelib ``triangulate_optim`` (defaults) of ``uv`` (C, T, K, 2); keypoints no
    camera ever sees are left NaN (aniposelib needs every column observed somewhere)."""
    cg = anipose_camera_group(take.calibration)
    used = np.isfinite(uv[..., 0]).any(axis=(0, 1))
    out = np.full(uv.shape[1:3] + (3,), np.nan)
    out[:, used] = anipose_optim(cg, np.ascontiguousarray(uv[:, :, used]))
    return out


def _keypoints(model, people, layout) -> np.ndarray:
    """(T, K, 3) the first person's keypoints of ``layout``: the estimate's own keypoints when its
    track carries them (a ``keypoints`` (T, K, 3) field, e.g. from estimated keypoint offsets or
    displacements), else the body's forward kinematics."""
    p = people[0]
    own = getattr(p, "keypoints", None)
    if own is not None:
        return np.asarray(own, dtype=float)
    return forward_kinematics(model, p.w_T_root, p.theta, p.betas, layout=layout).points


def solve_ours(session, model, w_T_c, sigma_px: float, **problem) -> dict:
    """Ours with the rig frozen at the calibration ``w_T_c`` (see the module docstring; further
    :class:`~trophies_graph.config.ProblemConfig` fields in ``problem``): ``points`` (T, K, 3),
    ``rejected``, ``rejected_per_keypoint``, ``iterations``, ``wall_s``."""
    t0 = time.perf_counter()
    cfg = SolverConfig(ProblemConfig(cameras="frozen", camera_source="calibration", sigma_px=float(sigma_px),
                                     **problem), progress=False)
    res = solve(session, model, cfg)
    return _ours_result(res, model, session, t0, w_T_c)


def solve_cli(session, model, sigma_px: float) -> dict:
    """What ``trophies-graph solve --cameras frozen --sigma-px σ`` does: ``solve`` initialising
    itself (static cameras refined there, then frozen)."""
    t0 = time.perf_counter()
    cfg = SolverConfig(ProblemConfig(cameras="frozen", camera_source="calibration", sigma_px=float(sigma_px)),
                       progress=False)
    res = solve(session, model, cfg)
    return _ours_result(res, model, session, t0, np.stack([c.pose("calibration").w_T_c for c in session.cameras]))


def _ours_result(res, model, session, t0, w_T_c_given) -> dict:
    est = res.estimate
    cams = est.w_T_c[0]
    return {
        "points": _keypoints(model, est.people, session.layout),
        "rejected": float(res.residuals["rejected_fraction"]),
        "rejected_per_keypoint": {k: v["rejected"] for k, v in res.residuals["per_keypoint"].items()},
        "iterations": int(res.iterations),
        "wall_s": time.perf_counter() - t0,
        "betas": [float(b) for b in est.people[0].betas],
        "model_error": {k: (est.info.get("body", {}).get("model_error") or {}).get(k)
                        for k in ("keypoint_offsets", "displacements", "noise_model")},
        "camera_change_deg": float(np.max(rotation_angle_deg(cams[:, :3, :3], w_T_c_given[:, :3, :3]))),
        "camera_change_mm": float(1000 * np.max(np.linalg.norm(cams[:, :3, 3] - w_T_c_given[:, :3, 3], axis=1))),
    }


def model_floor(model, take: Take) -> np.ndarray:
    """(T, K, 3) the estimator body's keypoints fitted straight to the truth (one shape)."""
    fit = fit_body(model, take.points, take.layout, iterations=(10, 10, 20))
    ok = fit.valid
    out = np.full(take.points.shape, np.nan)
    if ok.any():
        out[ok] = forward_kinematics(model, fit.w_T_root[ok], fit.theta[ok], fit.betas, layout=take.layout).points
    return out


# ============================================================================ scoring
def scored_mask(take: Take, uv) -> np.ndarray:
    """(T, K) keypoints scored: truth present and detected by ≥ 2 cameras in ``uv`` (C, T, K, 2)."""
    return np.isfinite(take.points).all(-1) & (np.isfinite(uv[..., 0]).sum(0) >= 2)


def errors_mm(points, take: Take, mask) -> dict:
    """Mean error (mm) over ``mask`` (T, K) of ``points`` (T, K, 3) against the truth: ``mean`` and
    per group (None for a group without scored keypoints); a point the method left NaN on a
    scored keypoint counts as missing (``missing``) and is left out."""
    e = 1000.0 * np.linalg.norm(np.asarray(points) - take.points, axis=-1)
    names = layout_names(take.layout)
    fin = mask & np.isfinite(e)
    out = {"mean": float(e[fin].mean()) if fin.any() else None, "missing": int((mask & ~np.isfinite(e)).sum())}
    for g, members in GROUPS.items():
        cols = [k for k, n in enumerate(names) if n in members]
        m = fin[:, cols]
        out[g] = float(e[:, cols][m].mean()) if m.any() else None
    return out


def per_keypoint_mm(points, take: Take, mask) -> dict:
    """Mean error (mm) per keypoint name over ``mask``."""
    e = 1000.0 * np.linalg.norm(np.asarray(points) - take.points, axis=-1)
    fin = mask & np.isfinite(e)
    return {n: float(e[:, k][fin[:, k]].mean()) for k, n in enumerate(layout_names(take.layout)) if fin[:, k].any()}


# ============================================================================ models
def load_estimator(name: str, workdir: Path):
    """The body model ``name``: 'builtin', 'anny' or 'smpl' (a SMPL-format fixture file)."""
    if name == "smpl":
        return load_model(str(smpl_fixture_file(workdir)))
    return load_model(name)


def smpl_fixture_file(workdir: Path) -> Path:
    """A SMPL-format model file (6,890 vertices, no licensed data) made by the repository's
    ``tests/smpl_fixture.py`` with anatomically placed keypoint vertices."""
    path = Path(workdir) / "smpl_fixture.npz"
    if path.exists():
        return path
    if not SMPL_FIXTURE.is_file():
        raise InputError(f"{SMPL_FIXTURE}: the SMPL fixture generator is missing (repository tests/)")
    spec = importlib.util.spec_from_file_location("_bench_smpl_fixture", SMPL_FIXTURE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.write_model(mod.make_model("smpl", 0, anatomical_keypoints=True), path, "npz")
    return path


# ============================================================================ the benchmark
def _run_condition(take, model, sigma, outliers, seed, with_cli) -> dict:
    uv_clean, vis = project_take(take)
    rng = np.random.default_rng([int(seed), int(round(10 * sigma)), int(outliers), 2024])
    sizes = [(k.width, k.height) for k in take.intrinsics]
    uv, conf, out_mask = render_pixels(rng, uv_clean, vis, sigma, MISS_RATE, OUTLIER_RATE if outliers else 0.0,
                                       mirror_index(take.layout), sizes)
    mask = scored_mask(take, uv)
    r = {"n_scored": int(mask.sum()), "n_detections": int(np.isfinite(uv[..., 0]).sum()),
         "n_outliers": int(out_mask.sum())}
    p_dlt = dlt_triangulate(uv, take.intrinsics, take.w_T_c)
    r["dlt"] = errors_mm(p_dlt, take, mask)
    try:
        r["anipose"] = errors_mm(anipose_triangulate(take, uv), take, mask)
    except ImportError as exc:
        r["anipose"] = {"error": f"aniposelib not installed ({exc}): pip install -e '.[peers]'"}
    session = make_session(take, uv, conf)
    methods = [("ours", lambda: solve_ours(session, model, take.w_T_c, sigma))]
    if with_cli:
        methods.append(("ours_cli", lambda: solve_cli(session, model, sigma)))
    for key, fn in methods:
        try:
            o = fn()
        except Exception as exc:  # a failure of the estimator is a result here, not a crash
            r[key] = {"error": f"{type(exc).__name__}: {exc}"}
            continue
        pts = o.pop("points")
        r[key] = {**errors_mm(pts, take, mask), **o}
        if key == "ours":
            r["ours_per_keypoint_mm"] = per_keypoint_mm(pts, take, mask)
            r["dlt_per_keypoint_mm"] = per_keypoint_mm(p_dlt, take, mask)
    return r


def _median(values):
    v = [x for x in values if x is not None and np.isfinite(x)]
    return float(np.median(v)) if v else None


def _summary(seed_runs: list[dict]) -> dict:
    """Median over seeds of every method's mean / group errors and of ours' rejection rate."""
    out = {}
    for key in ("dlt", "anipose", "ours", "ours_cli", "floor"):
        runs = [r[key] for r in seed_runs if key in r]
        if not runs:
            continue
        errs = [r["error"] for r in runs if "error" in r]
        ok = [r for r in runs if "error" not in r]
        s = {f: _median([r.get(f) for r in ok]) for f in ("mean", *GROUPS)}
        if key.startswith("ours"):
            s["rejected"] = _median([r.get("rejected") for r in ok])
            s["camera_change_deg"] = _median([r.get("camera_change_deg") for r in ok])
            s["camera_change_mm"] = _median([r.get("camera_change_mm") for r in ok])
        s["n_ok"] = len(ok)
        if errs:
            s["errors"] = sorted(set(errs))
        out[key] = s
    return out


def run(quick: bool = False, rows=None, seeds: int | None = None) -> dict:
    """The figures (module docstring). ``quick``: the cases ``QUICK_CASES``, σ 2 and 10 px
    (cross-model: 2 px), one seed, 40 Pose2Sim / 30 synthetic frames, no ``ours_cli``.
    ``rows``: only these cases (names of ``CASES``); ``seeds``: only seeds 0 … seeds − 1
    (default ``SEEDS``; quick: 1)."""
    wanted = rows or (QUICK_CASES if quick else [c.name for c in CASES])
    unknown = set(wanted) - {c.name for c in CASES}
    if unknown:
        raise InputError(f"bench model-error: unknown case(s) {sorted(unknown)}; cases: {[c.name for c in CASES]}")
    seeds = range(seeds if seeds is not None else (1 if quick else SEEDS))
    notes: list[str] = []
    out = {"quick": quick, "seeds": len(seeds), "conf": CONF, "miss_rate": MISS_RATE, "outlier_rate": OUTLIER_RATE,
           "groups": {g: list(v) for g, v in GROUPS.items()}, "cases": {}}
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        models = {}
        for case in CASES:
            if case.name not in wanted:
                continue
            sigmas = case.sigmas
            if quick:
                sigmas = tuple(s for s in case.sigmas if s in ((2.0, 10.0) if case.truth == "pose2sim" else (2.0,)))
            c_out = {"truth": case.truth, "estimator": case.estimator, "conditions": {}}
            try:
                for name in {case.truth, case.estimator} - {"pose2sim"}:
                    if name not in models:
                        models[name] = load_estimator(name, Path(tmp))
            except InputError as exc:
                notes.append(f"{case.name}: skipped ({exc})")
                c_out["skipped"] = str(exc)
                out["cases"][case.name] = c_out
                continue
            model = models[case.estimator]
            frames = (40 if quick else None) if case.truth == "pose2sim" else (30 if quick else 90)
            takes = {}

            def take_of(seed):
                if case.truth == "pose2sim":
                    if "p" not in takes:
                        takes["p"] = pose2sim_take(frames)
                    return takes["p"]
                return synthetic_take(models[case.truth], seed, frames)

            floors = []
            conds = [(s, False) for s in sigmas] + ([(s, True) for s in sigmas] if case.outliers else [])
            if quick and case.outliers:
                conds = [(s, False) for s in sigmas] + [(2.0, True)]
            runs: dict[str, list] = {}
            for seed in seeds:
                take = take_of(seed)
                if case.truth != "pose2sim" or seed == 0:
                    try:
                        fl = model_floor(model, take)
                        floors.append(errors_mm(fl, take, np.isfinite(take.points).all(-1)))
                    except Exception as exc:
                        floors.append({"error": f"{type(exc).__name__}: {exc}"})
                for sigma, outl in conds:
                    key = f"{'outliers' if outl else 'clean'}@{sigma:g}px"
                    r = _run_condition(take, model, sigma, outl, seed, with_cli=(not quick and sigma == CLI_SIGMA
                                                                                  and not outl))
                    runs.setdefault(key, []).append(r)
            c_out["frames"] = int(take.points.shape[0])
            c_out["layout"] = take.layout
            c_out["floor"] = _summary([{"floor": f} for f in floors])["floor"]
            for key, rs in runs.items():
                c_out["conditions"][key] = {"median": _summary(rs), "seeds": rs}
            out["cases"][case.name] = c_out
    out["targets"] = targets(out)
    out["wall_s"] = time.perf_counter() - t_start
    out["load_average_1min"] = float(os.getloadavg()[0])
    out["notes"] = notes
    return out


# ============================================================================ targets and table
def _ratio(a, b):
    return None if a is None or b is None or b == 0 else a / b


def targets(r: dict) -> list:
    """(label, value, bound) of the targets measurable on these figures (Pose2Sim markers)."""
    rows = []
    p = r["cases"].get("pose2sim", {}).get("conditions", {})

    def med(key, method, field="mean"):
        return p.get(key, {}).get("median", {}).get(method, {}).get(field)

    for s, bound in ((2, 1.0), (5, 0.8), (10, 0.65)):
        k = f"clean@{s}px"
        if k in p:
            rows.append((f"pose2sim σ={s} px: ours ÷ DLT", _ratio(med(k, "ours"), med(k, "dlt")), bound))
    for s in SIGMAS:
        k = f"clean@{s:g}px"
        if k in p:
            rows.append((f"pose2sim σ={s:g} px: ours ÷ aniposelib", _ratio(med(k, "ours"), med(k, "anipose")), 1.0))
    if "clean@2px" in p:
        worst = [(_ratio(med("clean@2px", "ours", g), med("clean@2px", "dlt", g)), g) for g in GROUPS]
        worst = [w for w in worst if w[0] is not None]
        if worst:
            v, g = max(worst)
            rows.append((f"pose2sim σ=2 px: worst group ({g}) ÷ DLT's", v, 1.3))
    rej = [med(k, "ours", "rejected") for k in p if k.startswith("clean")]
    rej = [x for x in rej if x is not None]
    if rej:
        rows.append(("pose2sim: rejected on outlier-free data (worst σ)", max(rej), 0.02))
    for s in SIGMAS:
        a, b = f"outliers@{s:g}px", f"clean@{s:g}px"
        if a in p and b in p:
            rows.append((f"pose2sim σ={s:g} px: ours with 10 % outliers ÷ without", _ratio(med(a, "ours"), med(b, "ours")),
                         1.2))
    for name in ("anny>builtin", "builtin>anny"):
        c = r["cases"].get(name, {}).get("conditions", {}).get("clean@2px")
        if c:
            rows.append((f"{name} σ=2 px: ours ÷ DLT", _ratio(c["median"].get("ours", {}).get("mean"),
                                                             c["median"]["dlt"].get("mean")), 1.0))
    return rows


def _f(v, fmt=".1f"):
    return "—" if v is None else format(v, fmt)


def format_table(r: dict) -> str:
    lines = [
        f"bench model-error: truth the estimator's body did not generate; mean keypoint error (mm) over "
        f"keypoints seen by ≥ 2 cameras; median over {r['seeds']} seed(s); conf {r['conf']}, "
        f"{100 * r['miss_rate']:.0f} % misses, 'outliers' adds {100 * r['outlier_rate']:.0f} %; "
        "ours = rig frozen at the calibration, σ_px = the true σ; floor = IK of the estimator's body to the truth",
    ]
    gnames = list(GROUPS)
    for name, c in r["cases"].items():
        lines.append("")
        if "skipped" in c:
            lines.append(f"{name}: skipped — {c['skipped']}")
            continue
        fl = c.get("floor") or {}
        lines.append(f"{name}: truth {c['truth']}, estimated by {c['estimator']}, {c.get('frames')} frames, "
                     f"layout {c.get('layout')}; floor {_f(fl.get('mean'))} mm "
                     f"(" + ", ".join(f"{g} {_f(fl.get(g))}" for g in gnames) + ")"
                     + (f"  [floor failed: {fl['errors'][0]}]" if fl.get("errors") else ""))
        lines.append(f"  {'condition':<15}{'DLT':>7}{'anip':>7}{'ours':>7}{'o/DLT':>7}{'o/anip':>7}{'rej %':>7}"
                     f"{'cli':>7}   per group ours / DLT (" + ", ".join(gnames) + ")")
        for key, cond in c["conditions"].items():
            m = cond["median"]
            d, a, o, cli = (m.get(k, {}) for k in ("dlt", "anipose", "ours", "ours_cli"))
            groups = "  ".join(f"{_f(o.get(g), '.0f')}/{_f(d.get(g), '.0f')}" for g in gnames)
            lines.append(f"  {key:<15}{_f(d.get('mean')):>7}{_f(a.get('mean')):>7}{_f(o.get('mean')):>7}"
                         f"{_f(_ratio(o.get('mean'), d.get('mean')), '.2f'):>7}"
                         f"{_f(_ratio(o.get('mean'), a.get('mean')), '.2f'):>7}"
                         f"{_f(None if o.get('rejected') is None else 100 * o['rejected']):>7}"
                         f"{_f(cli.get('mean')):>7}   {groups}")
            for k in ("ours", "ours_cli", "anipose"):
                for e in m.get(k, {}).get("errors", []):
                    lines.append(f"    {k} failed: {e[:200]}")
    lines.append("")
    lines.append("targets:")
    for label, v, bound in r.get("targets", []):
        ok = "n/a" if v is None else ("met" if v <= bound else "MISSED")
        lines.append(f"  {label:<60} {_f(v, '.3f'):>8}  (≤ {bound:g})  {ok}")
    lines.append(f"wall {r.get('wall_s', 0):.0f} s, load average {r.get('load_average_1min', float('nan')):.1f} "
                 f"on {os.cpu_count()} cores")
    for n in r.get("notes", []):
        lines.append(f"note: {n}")
    return "\n".join(lines)

"""``trophies-graph bench real-pose2sim``: the Pose2Sim balancing trial, ours and aniposelib side by side.

Data: the vendored Pose2Sim demo (``tests/data/pose2sim_demo``, BSD-3-Clause): 4 cameras
(1088×1920, 60 fps), OpenPose BODY_25B detections, 100 frames, calibration ``Calib_scene.toml``
("calibration given"). World z up, metres; pixels of the distorted images.

Shared inputs, computed once and given to both sides:

- **person selection**: :func:`trophies_graph.init.association.associate` (multi-view geometry +
  temporal continuity; keypoints with confidence < ``THRESHOLD`` ignored while associating);
- **confidence threshold** ``THRESHOLD`` = 0.3 (Pose2Sim's default): the associated keypoints
  with confidence ≤ 0.3 are missing for everybody (:func:`trophies_graph.io.to_session`'s rule);
- **observations** O: every associated keypoint detection left (camera, frame, keypoint) whose
  (frame, keypoint) is seen by at least two cameras, so every method places a point there.
  ``n_observations`` counts them. Reprojection error: pixel distance between the detection and
  the method's 3D keypoint projected by :func:`trophies_graph.camera.project` (OpenCV
  distortion) through the estimate's cameras (the calibration; the refined cameras for
  ``ours_ba``). Every figure ``*_reproj_median_px`` is the median over O — outliers a robust
  loss down-weights included.
- **accel**: median over frames t = 1 … T−2 and keypoints of ‖X(t+1) − 2X(t) + X(t−1)‖ of the 3D
  keypoints (mm/frame²; keypoints finite in all three frames).

Ours (:func:`solve_ours`): one body (built-in model, one shape over time) per person, its keypoint
offsets and per-frame displacements where the initial fit asks for them (the model-error terms
of :mod:`trophies_graph.init.model_error`: on this trial BODY_25B's conventions sit 1–5 cm off
the built-in body's, e.g. its neck ≈ 5 cm above the shoulders' midpoint), the batch solve
(:func:`trophies_graph.solvers.batch.solve`) with the options of :class:`OursConfig` (σ 3 px,
Geman–McClure, relative tolerance 1 %). ``ours_*``: cameras frozen at the calibration;
``ours_ba_*``: cameras are variables under a prior at the calibration (σ 0.02 rad, 0.05 m: the
scene and Qualisys calibrations disagree by 1–3°, 5–14 cm).

aniposelib (the peer, ``pip install aniposelib``): a ``CameraGroup`` built from the same
calibration; ``CameraGroup.triangulate`` (DLT) and ``triangulate_optim`` with its defaults, on the
same associated, thresholded pixels.

Timing: ``ours_wall_s`` is the whole of :func:`solve_ours` (initialisation, offsets, graph, LM)
from the session, ``anipose_optim_wall_s_warm`` one ``triangulate_optim`` call, both in this
process after imports and after a warm-up call of each (numba and jax compiled), the median of
``REPEATS`` alternating calls. ``anipose_optim_wall_s_cold``: the first ``triangulate_optim``
call in a fresh Python process (aniposelib imported before the clock starts; its lazy jax
import, jit and numba compilation inside the call, as a user running it once per trial sees it).

Other helpers' figures, when their modules are there: ``selfcal_*`` from
:func:`trophies_graph.init.selfcal.self_calibrate` on the same session (cameras from the people
alone) compared with ``Calib_scene.toml`` (``compare_to_calibration``), ``video_*`` from
:func:`trophies_graph.detect.run_video_pipeline` on the trial's videos; null (with a note) when
a module or its optional dependency is missing.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.body.model import BodyModel
from trophies_graph.camera import project, w_T_c_to_opencv
from trophies_graph.config import ProblemConfig
from trophies_graph.errors import InputError, TrophiesGraphError, check_array
from trophies_graph.geometry import rotation_angle_deg
from trophies_graph.init.association import associate
from trophies_graph.init.selfcal import compare_to_calibration, self_calibrate
from trophies_graph.io import read_pose2sim_trial, to_session
from trophies_graph.pipeline.video import run_video_pipeline
from trophies_graph.solvers.batch import SolverConfig, solve

#: The vendored Pose2Sim demo and the balancing trial.
DEMO = Path(__file__).resolve().parents[2] / "tests" / "data" / "pose2sim_demo"
TRIAL = DEMO / "S00_P00_SingleParticipant" / "S00_P00_T01_BalancingTrial"
CALIBRATION = DEMO / "calibration" / "Calib_scene.toml"
VIDEOS = DEMO / "videos_single_person"
FPS = 60.0
#: Keypoint confidence threshold shared by both sides (Pose2Sim's default likelihood threshold).
THRESHOLD = 0.3
#: Timed calls per side (median reported), after one warm-up call each.
REPEATS = 3
#: Stated one-sigma error of the given calibration for the camera-refining solve (rad, m).
CAMERA_SIGMA = (0.02, 0.05)


# ============================================================================ shared inputs
@dataclass
class RealTrial:
    """The trial's detections, calibration, association and the session both sides use."""

    detections: object
    calibration: object
    association: object
    session: object
    association_wall_s: float

    @property
    def uv(self) -> np.ndarray:
        """(C, T, K, 2) the associated, thresholded pixels (NaN = missing)."""
        return self.session.uv[:, :, 0]


def load_trial(frames: int | None = None, threshold: float = THRESHOLD, trial=TRIAL,
               calibration=CALIBRATION) -> RealTrial:
    """Read the trial (first ``frames`` frames), associate the person, build the Session."""
    if not Path(trial).is_dir():
        raise InputError(f"{trial}: the Pose2Sim balancing trial is missing (vendored under tests/data/pose2sim_demo)")
    tr = read_pose2sim_trial(trial, calibration, frames=None if frames is None else slice(0, int(frames)))
    cal = tr.calibration
    t0 = time.perf_counter()
    assoc = associate(tr.detections, cal.intrinsics, cal.w_T_c, n_people=1, min_confidence=threshold)
    wall = time.perf_counter() - t0
    infos = cal.camera_infos(sigma_rot=CAMERA_SIGMA[0], sigma_trans=CAMERA_SIGMA[1])
    session = to_session(tr.detections, infos, person=assoc, fps=FPS, min_confidence=threshold,
                         info={"calibration": str(cal.source)})
    return RealTrial(tr.detections, cal, assoc, session, wall)


def observation_mask(uv) -> np.ndarray:
    """(C, T, K) bool: the observations O — detections present in ``uv`` (C, T, K, 2) whose
    (frame, keypoint) at least two cameras see."""
    uv = check_array(uv, "uv (C×T×K×2 px)", (None, None, None, 2), finite=False)
    seen = np.isfinite(uv).all(-1)
    return seen & (seen.sum(0) >= 2)[None]


def reprojection(points, uv, intrinsics, w_T_c, mask) -> tuple[float, np.ndarray]:
    """Median over ``mask`` (C, T, K) of the pixel error of 3D ``points`` (T, K, 3) projected
    into cameras ``w_T_c`` (C, 4, 4) against ``uv`` (C, T, K, 2); and the (C, T, K) errors (NaN
    where the point is missing or behind the camera). An observation without a point raises."""
    P = check_array(points, "points (T×K×3 m)", (None, None, 3), finite=False)
    T, K = P.shape[:2]
    uv = check_array(uv, f"uv (C×{T}×{K}×2 px)", (None, T, K, 2), finite=False)
    C = uv.shape[0]
    w_T_c = check_array(w_T_c, f"w_T_c ({C}×4×4)", (C, 4, 4))
    err = np.full((C, T, K), np.nan)
    good = np.isfinite(P).all(-1).reshape(-1)
    for i in range(C):
        pr = project(intrinsics[i], w_T_c[i], np.where(good[:, None], P.reshape(-1, 3), 0.0))
        e = np.linalg.norm(pr.uv - uv[i].reshape(-1, 2), axis=-1)
        e[~(good & pr.valid)] = np.nan
        err[i] = e.reshape(T, K)
    if np.isnan(err[mask]).any():
        c, t, k = np.argwhere(mask & np.isnan(err))[0]
        raise InputError(f"points: no 3D keypoint {k} in frame {t} for an observation of camera {c}; "
                         "every method must place a point at every observation")
    return float(np.median(err[mask])), err


def accel_mm(points) -> float:
    """Median ‖X(t+1) − 2X(t) + X(t−1)‖ over frames and keypoints, mm/frame² (``points`` (T, K, 3) m;
    second differences with a NaN are left out)."""
    P = check_array(points, "points (T×K×3 m)", (None, None, 3), finite=False)
    if len(P) < 3:
        raise InputError(f"points: accel needs at least 3 frames, got {len(P)}")
    a = np.linalg.norm(P[2:] - 2.0 * P[1:-1] + P[:-2], axis=-1)
    a = a[np.isfinite(a)]
    if not a.size:
        raise InputError("points: no keypoint is finite in three consecutive frames")
    return float(1000.0 * np.median(a))


# ============================================================================ ours
@dataclass
class OursConfig:
    """Options of our solve on real data (pixels, rad, m); ``keypoint_offsets`` and
    ``displacements`` as :class:`~trophies_graph.config.ProblemConfig` (None: decided on the
    initial fit, :mod:`trophies_graph.init.model_error`)."""

    sigma_px: float = 3.0
    loss: str = "geman_mcclure"
    relative_tol: float = 0.01
    max_iterations: int = 30
    keypoint_offsets: bool | None = None
    displacements: bool | None = None
    problem: dict = field(default_factory=dict)   # further ProblemConfig fields


@dataclass
class OursResult:
    points: np.ndarray        # (T, K, 3) the estimate's keypoints of the session layout, world m
    w_T_c: np.ndarray         # (C, 4, 4) the cameras of the estimate
    estimate: object
    model: BodyModel
    iterations: int
    delta: np.ndarray         # (K, 3) keypoint offsets estimated (zeros without)


def solve_ours(session, calibration, cameras: str = "frozen", config: OursConfig | None = None,
               model: BodyModel | None = None) -> OursResult:
    """Our body estimate of the session's first person with ``calibration``'s cameras given
    (``cameras="frozen"``) or refined in the graph under the session's stated camera prior
    (``"variable"``; not refined in the initialisation): :func:`trophies_graph.solvers.batch.solve`
    with the options of ``config``."""
    cfg = config or OursConfig()
    base = model or BuiltinBody()
    source = session.cameras[0].pose_sources[0]
    problem = ProblemConfig(cameras=cameras, camera_source=source, refine_cameras=False, sigma_px=cfg.sigma_px,
                            loss=cfg.loss, keypoint_offsets=cfg.keypoint_offsets, displacements=cfg.displacements,
                            **cfg.problem)
    res = solve(session, base, SolverConfig(problem, max_iterations=cfg.max_iterations,
                                            relative_tol=cfg.relative_tol, progress=False))
    p = res.estimate.people[0]
    pts = p.keypoints if p.keypoints is not None else forward_kinematics(
        base, p.w_T_root, p.theta, p.betas, layout=session.layout).points
    delta = p.keypoint_offsets if p.keypoint_offsets is not None else np.zeros((session.n_keypoints, 3))
    return OursResult(pts, res.estimate.w_T_c[0], res.estimate, base, res.iterations, delta)


# ============================================================================ aniposelib
def anipose_camera_group(calibration):
    """aniposelib ``CameraGroup`` of ``calibration`` (intrinsics, distortion, x_c = R·X + t)."""
    from aniposelib.cameras import Camera, CameraGroup

    cams = []
    for n, k, T in zip(calibration.names, calibration.intrinsics, calibration.w_T_c):
        rvec, tvec = w_T_c_to_opencv(T)
        cams.append(Camera(matrix=k.K, dist=np.array(k.dist), size=(k.width, k.height), rvec=rvec, tvec=tvec, name=n))
    return CameraGroup(cams)


def anipose_dlt(cgroup, uv) -> np.ndarray:
    """(T, K, 3) ``CameraGroup.triangulate`` (DLT on undistorted points) of ``uv`` (C, T, K, 2)."""
    C, T, K, _ = uv.shape
    return np.asarray(cgroup.triangulate(np.ascontiguousarray(uv.reshape(C, T * K, 2)))).reshape(T, K, 3)


def anipose_optim(cgroup, uv) -> np.ndarray:
    """(T, K, 3) ``CameraGroup.triangulate_optim`` (defaults) of ``uv`` (C, T, K, 2); numba's
    object-mode fallback warnings of aniposelib are silenced."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.asarray(cgroup.triangulate_optim(np.ascontiguousarray(uv)))


_COLD = r"""
import json, sys, time, warnings
import numpy as np
warnings.simplefilter("ignore")
from aniposelib.cameras import Camera, CameraGroup
d = np.load(sys.argv[1])
cams = [Camera(matrix=d["K"][i], dist=d["dist"][i], size=tuple(d["size"][i]), rvec=d["rvec"][i],
               tvec=d["tvec"][i], name=str(i)) for i in range(len(d["K"]))]
cg = CameraGroup(cams)
t0 = time.perf_counter()
p = cg.triangulate_optim(np.ascontiguousarray(d["uv"]))
wall = time.perf_counter() - t0
np.save(sys.argv[2], p)
print(json.dumps({"wall_s": wall}))
"""


def anipose_optim_cold(calibration, uv) -> tuple[float, np.ndarray]:
    """Wall time (s) of the first ``triangulate_optim`` call in a fresh Python process, and its
    points (T, K, 3)."""
    rv, tv = zip(*(w_T_c_to_opencv(T) for T in calibration.w_T_c))
    with tempfile.TemporaryDirectory() as tmp:
        src, out = Path(tmp) / "in.npz", Path(tmp) / "out.npy"
        np.savez(src, K=np.stack([k.K for k in calibration.intrinsics]),
                 dist=np.array([k.dist for k in calibration.intrinsics]),
                 size=np.array([[k.width, k.height] for k in calibration.intrinsics]),
                 rvec=np.array(rv), tvec=np.array(tv), uv=uv)
        run = subprocess.run([sys.executable, "-c", _COLD, str(src), str(out)], capture_output=True, text=True)
        if run.returncode != 0:
            raise RuntimeError(f"aniposelib cold run failed: {run.stderr.strip().splitlines()[-1:]}")
        wall = json.loads(run.stdout.strip().splitlines()[-1])["wall_s"]
        return float(wall), np.load(out)


def _timed(fn, repeats):
    walls, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t0)
    return out, walls


# ============================================================================ self-calibration and videos
def _selfcal(session, calibration, notes) -> dict:
    keys = ("selfcal_rot_err_deg", "selfcal_center_err_cm", "selfcal_floor_normal_err_deg")
    try:
        t0 = time.perf_counter()
        sc = self_calibrate(session)
    except TrophiesGraphError as exc:  # reported in the table's notes; the other figures stand
        notes.append(f"selfcal: {exc}")
        return dict.fromkeys(keys)
    out = {k: float(v) for k, v in compare_to_calibration(sc, calibration.w_T_c).items() if k in keys}
    out["selfcal_wall_s"] = time.perf_counter() - t0
    return {**dict.fromkeys(keys), **out}


def _video(calibration, frames, notes) -> dict:
    keys = ("video_reproj_median_px", "video_frontend_ms_per_frame")
    videos = [VIDEOS / f"{n}.mp4" for n in calibration.names]
    try:
        r = run_video_pipeline(videos, calibration, frames=frames)
    except TrophiesGraphError as exc:  # e.g. MediaPipe not installed (DetectorNotInstalled)
        notes.append(f"video: {exc}")
        return dict.fromkeys(keys)
    return {k: (float(r[k]) if r.get(k) is not None else None) for k in keys}


# ============================================================================ the benchmark
def run(quick: bool = False) -> dict:
    """The figures (module docstring). ``quick``: 40 frames, one timed call per side, no cold
    aniposelib run, no self-calibration and no video pipeline."""
    frames = 40 if quick else None
    repeats = 1 if quick else REPEATS
    trial = load_trial(frames)
    s, cal, uv = trial.session, trial.calibration, trial.uv
    mask = observation_mask(uv)
    notes: list[str] = []
    best = trial.detections.select("best")
    out = {
        "frames": int(s.n_frames), "cameras": int(s.n_cameras), "layout": s.layout, "fps": FPS,
        "confidence_threshold": THRESHOLD, "n_observations": int(mask.sum()),
        "association_changed_views": int(trial.association.differs_from(best).sum()),
        "association_fragment_keypoints": int(trial.association.merged.sum()),
        "association_wall_s": trial.association_wall_s,
    }
    # ---- ours, calibration given; ours with cameras refined
    solve_ours(s, cal)  # warm-up: numba kernels compiled, caches filled
    cg = None
    try:
        cg = anipose_camera_group(cal)
    except ImportError as exc:
        notes.append(f"aniposelib not installed ({exc}): pip install -e '.[peers]'")
    if cg is not None:
        anipose_optim(cg, uv)  # warm-up
    ours_walls, anip_walls, ours, p_opt = [], [], None, None
    for _ in range(repeats):  # alternate, so both sides see the same machine load
        ours, w = _timed(lambda: solve_ours(s, cal), 1)
        ours_walls += w
        if cg is not None:
            p_opt, w = _timed(lambda: anipose_optim(cg, uv), 1)
            anip_walls += w
    intr = [c.intrinsics for c in s.cameras]
    out["ours_reproj_median_px"], _ = reprojection(ours.points, uv, intr, cal.w_T_c, mask)
    out["ours_accel_mm"] = accel_mm(ours.points)
    out["ours_wall_s"] = float(np.median(ours_walls))
    out["ours_wall_s_runs"] = ours_walls
    out["ours_iterations"] = ours.iterations
    out["ours_keypoint_offset_cm_median"] = float(100 * np.median(np.linalg.norm(ours.delta, axis=1)))
    ba = solve_ours(s, cal, cameras="variable")
    out["ours_ba_reproj_median_px"], _ = reprojection(ba.points, uv, intr, ba.w_T_c, mask)
    out["ours_ba_accel_mm"] = accel_mm(ba.points)
    out["ours_ba_camera_change_deg"] = [float(x) for x in rotation_angle_deg(ba.w_T_c[:, :3, :3], cal.w_T_c[:, :3, :3])]
    moved = np.linalg.norm(ba.w_T_c[:, :3, 3] - cal.w_T_c[:, :3, 3], axis=1)
    out["ours_ba_camera_change_cm"] = [float(x) for x in 100 * moved]
    # ---- aniposelib
    keys = ("anipose_dlt_reproj_median_px", "anipose_dlt_accel_mm", "anipose_optim_reproj_median_px",
            "anipose_optim_accel_mm", "anipose_optim_wall_s_warm", "anipose_optim_wall_s_cold")
    out.update(dict.fromkeys(keys))
    if cg is not None:
        p_dlt = anipose_dlt(cg, uv)
        out["anipose_dlt_reproj_median_px"], _ = reprojection(p_dlt, uv, intr, cal.w_T_c, mask)
        out["anipose_dlt_accel_mm"] = accel_mm(p_dlt)
        out["anipose_optim_reproj_median_px"], _ = reprojection(p_opt, uv, intr, cal.w_T_c, mask)
        out["anipose_optim_accel_mm"] = accel_mm(p_opt)
        out["anipose_optim_wall_s_warm"] = float(np.median(anip_walls))
        out["anipose_optim_wall_s_warm_runs"] = anip_walls
        if not quick:
            try:
                cold, p_cold = anipose_optim_cold(cal, uv)
                out["anipose_optim_wall_s_cold"] = cold
                out["anipose_cold_same_points"] = bool(np.allclose(p_cold, p_opt, atol=1e-6, equal_nan=True))
            except RuntimeError as exc:
                notes.append(str(exc))
        out["wall_ratio_ours_over_anipose_warm"] = out["ours_wall_s"] / out["anipose_optim_wall_s_warm"]
    # ---- other helpers' modules
    if quick:
        out.update(dict.fromkeys(("selfcal_rot_err_deg", "selfcal_center_err_cm", "selfcal_floor_normal_err_deg",
                                  "video_reproj_median_px", "video_frontend_ms_per_frame")))
        notes.append("quick: self-calibration and video pipeline skipped")
    else:
        out.update(_selfcal(s, cal, notes))
        out.update(_video(cal, None, notes))
    out["timing_repeats"] = repeats
    out["load_average_1min"] = float(os.getloadavg()[0])  # other processes on the machine while it ran
    out["notes"] = notes
    return out


TARGETS = (  # (key, upper bound, label)
    ("ours_reproj_median_px", 8.5, "ours, calibration given: median reprojection (px)"),
    ("ours_accel_mm", 4.0, "ours: accel of 3D keypoints (mm/frame²)"),
    ("ours_ba_reproj_median_px", 7.5, "ours, cameras refined: median reprojection (px)"),
    ("wall_ratio_ours_over_anipose_warm", 1.0, "wall time ours ÷ aniposelib triangulate_optim warm"),
    ("selfcal_rot_err_deg", 2.0, "cameras from people vs Calib_scene (Sim(3)): rotation (°)"),
    ("selfcal_center_err_cm", 5.0, "cameras from people: centre (cm)"),
    ("selfcal_floor_normal_err_deg", 3.0, "floor normal from people vs +z (°)"),
    ("video_reproj_median_px", 15.0, "videos → MediaPipe → ours: median reprojection (px)"),
)


def _f(v, fmt=".3g"):
    return "—" if v is None else format(v, fmt)


def format_table(r: dict) -> str:
    lines = [
        f"bench real-pose2sim: Pose2Sim balancing trial, {r['frames']} frames × {r['cameras']} cameras, "
        f"{r['layout']}, {r['fps']:.0f} fps, Calib_scene.toml; confidence > {r['confidence_threshold']}, "
        f"same association for both; medians over the same {r['n_observations']} observations",
        f"{'method':<34}{'reproj median px':>18}{'accel mm/f²':>14}{'wall s':>10}",
        f"{'ours (body, calibration given)':<34}{_f(r['ours_reproj_median_px'], '.2f'):>18}"
        f"{_f(r['ours_accel_mm'], '.2f'):>14}{_f(r['ours_wall_s'], '.2f'):>10}",
        f"{'ours (body, cameras refined)':<34}{_f(r['ours_ba_reproj_median_px'], '.2f'):>18}"
        f"{_f(r['ours_ba_accel_mm'], '.2f'):>14}{'':>10}",
        f"{'aniposelib triangulate (DLT)':<34}{_f(r['anipose_dlt_reproj_median_px'], '.2f'):>18}"
        f"{_f(r.get('anipose_dlt_accel_mm'), '.2f'):>14}{'':>10}",
        f"{'aniposelib triangulate_optim':<34}{_f(r['anipose_optim_reproj_median_px'], '.2f'):>18}"
        f"{_f(r['anipose_optim_accel_mm'], '.2f'):>14}{_f(r['anipose_optim_wall_s_warm'], '.2f'):>10}"
        f"  (cold {_f(r['anipose_optim_wall_s_cold'], '.2f')} s)",
        f"association: {r['association_changed_views']} camera-frames differ from highest confidence, "
        f"{r['association_fragment_keypoints']} fragment keypoints merged, {r['association_wall_s']:.2f} s; "
        f"ours: {r['ours_iterations']} LM iterations, keypoint offsets median "
        f"{r['ours_keypoint_offset_cm_median']:.1f} cm; "
        f"timings: median of {r['timing_repeats']} alternating warm calls, load average "
        f"{r.get('load_average_1min', float('nan')):.1f} on {os.cpu_count()} cores",
        "targets:",
    ]
    for key, target, label in TARGETS:
        v = r.get(key)
        ok = "n/a" if v is None else ("met" if v <= target else "MISSED")
        lines.append(f"  {label:<62} {_f(v, '.3g'):>8}  (≤ {target:g})  {ok}")
    for n in r.get("notes", []):
        lines.append(f"note: {n}")
    return "\n".join(lines)

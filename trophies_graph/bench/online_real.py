"""The online estimator on real detections: the Pose2Sim balancing trial (``bench online-real``, also part of ``bench online``).

Data and conventions of :mod:`trophies_graph.bench.real_pose2sim` (4 calibrated cameras, camera
prior σ 0.02 rad / 5 cm, OpenPose BODY_25B, 100 frames, σ 3 px, Geman–McClure). The body is the
built-in one with constant keypoint offsets (:class:`KeypointOffsetBody`) estimated from the
online warm-up's frames only (what a live stream has when it starts); the batch it is compared
with is ``bench real-pose2sim``'s "cameras refined" (its offsets estimated as shape entries over
the whole trial).

Figures (``real_`` keys): the median reprojection over the trial's observations (each frame's
estimate as returned right after its update, with the cameras it was estimated with) with the
cameras variable and frozen after the warm-up, and of ``finalize()``; the per-frame medians
(``real_curve_px``, also the batch's); drift = the median of the last 20 frames ÷ the first 20;
the final cameras against the batch's and the calibration (cm, degrees); update latency (ms,
frames after the warm-up); the self-check's ratio (recent ÷ warm-up reprojection). ``real_loop_``:
the trial looped forward and back to ``LOOP`` frames (1000) — drift and the cameras' largest
departure from the calibration over every camera step, in units of its σ.
"""

from __future__ import annotations

import numpy as np

from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.model import BodyModel, LinearBodyModel
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.bench import real_pose2sim as rp
from trophies_graph.camera import project
from trophies_graph.config import ProblemConfig
from trophies_graph.errors import InputError, check_array
from trophies_graph.geometry import rotation_angle_deg
from trophies_graph.init import initialize_people
from trophies_graph.solvers.online import OnlineConfig, OnlineEstimator

LOOP = 1000


class KeypointOffsetBody(LinearBodyModel):
    """A linear body model whose keypoints of ``layout`` are moved by per-keypoint offsets.

    ``delta`` (K, 3) m, in the frame of the keypoint's joint (canonical orientation at rest:
    +y up, +z forward, +x left). Keypoints the base model places as a weighted sum over several
    joints (the built-in ``neck`` and ``mid_hip`` are midpoints of the shoulders / hips) are
    re-attached rigidly to those joints' nearest common ancestor (``neck`` → ``spine3``), so an
    offset does not swing with one arm. Joints, shape basis and every other keypoint are the
    base model's. ``delta`` = 0 gives the base model's keypoints at rest.
    """

    def __init__(self, base: LinearBodyModel, layout: str, delta=None):
        if not isinstance(base, LinearBodyModel) or type(base).keypoint_offsets is not BodyModel.keypoint_offsets:
            raise InputError(f"KeypointOffsetBody: base model {getattr(base, 'name', base)!r} must be a "
                             "LinearBodyModel with offsets linear in β (e.g. the built-in body)")
        names = base.keypoints(layout).names
        K = len(names)
        delta = np.zeros((K, 3)) if delta is None else check_array(delta, f"keypoint offsets delta ({K}×3 m)", (K, 3))
        self.base, self.layout, self.delta = base, layout, delta
        self.name = f"{base.name}+offsets"
        self.joint_names, self.parents, self.n_betas = base.joint_names, base.parents, base.n_betas
        self.beta_names = getattr(base, "beta_names", ())
        self.joints0, self.joint_dirs = base.joints0, base.joint_dirs
        table = base.attachments()
        idx = {n: i for i, n in enumerate(base.joint_names)}
        for k, n in enumerate(names):
            entries = table[n]
            if len(entries) > 1:  # a blend: one rigid attachment at the common ancestor
                j = self._common_ancestor([idx[e[0]] for e in entries])
                p0 = sum(w * (base.joints0[idx[jn]] + o) for jn, w, o, _ in entries) - base.joints0[j]
                d = sum(w * (base.joint_dirs[idx[jn]] + od) for jn, w, _, od in entries) - base.joint_dirs[j]
                entries = [(base.joint_names[j], 1.0, p0, d)]
            table[n] = [(jn, w, np.asarray(o, float) + delta[k], np.asarray(od, float)) for jn, w, o, od in entries]
        self._table = table

    def _common_ancestor(self, joints) -> int:
        chains = []
        for j in joints:
            c = []
            while j >= 0:
                c.append(int(j))
                j = int(self.parents[j])
            chains.append(c)
        common = set(chains[0]).intersection(*chains[1:])
        return next(j for j in chains[0] if j in common)

    def attachments(self):
        return {k: [(j, w, o.copy(), d.copy()) for j, w, o, d in v] for k, v in self._table.items()}


def estimate_keypoint_offsets(model: KeypointOffsetBody, w_T_root, theta, betas, points, *,
                              min_frames: int = 10, max_offset: float = 0.10) -> np.ndarray:
    """(K, 3) offsets (m, joint frame) to add to ``model.delta``: per keypoint the median over
    frames of Rᵀ(X − p), X its triangulated position (``points`` (T, K, 3), NaN = none), p and R
    the model keypoint and its joint's world rotation for the body (``w_T_root`` (T,4,4),
    ``theta`` (T,69), ``betas``). Keypoints with fewer than ``min_frames`` points get 0; an
    offset is shortened to ``max_offset`` m."""
    kin = forward_kinematics(model, w_T_root, theta, betas, layout=model.layout)
    rot = forward_kinematics(model, w_T_root, theta, betas).rotations       # (T, J, 3, 3)
    km = model.keypoints(model.layout)
    X = check_array(points, f"points (T×{km.n_keypoints}×3)", (len(kin.points), km.n_keypoints, 3), finite=False)
    out = np.zeros((km.n_keypoints, 3))
    for k in range(km.n_keypoints):
        j = km.joint[km.kp == k]
        ok = np.isfinite(X[:, k]).all(-1) & np.isfinite(kin.points[:, k]).all(-1)
        if len(j) != 1 or ok.sum() < min_frames:
            continue
        local = np.einsum("tji,tj->ti", rot[ok, j[0]], X[ok, k] - kin.points[ok, k])
        d = np.median(local, axis=0)
        n = np.linalg.norm(d)
        out[k] = d if n <= max_offset else d * (max_offset / n)
    return out




def warmup_body(session, calibration, frames: int):
    """The keypoint-offset body with offsets from the first ``frames`` frames of ``session``
    (the initial fit's triangulated keypoints against the body's: what a live stream has when it
    starts; the batch solve estimates its offsets as shape entries instead)."""
    base = BuiltinBody()
    body = KeypointOffsetBody(base, session.layout)
    intr = [c.intrinsics for c in session.cameras]
    r = initialize_people(session.subset(frames=range(frames)), body, calibration.w_T_c, intr)[0]
    return KeypointOffsetBody(base, session.layout, estimate_keypoint_offsets(body, r.w_T_root, r.theta,
                                                                              r.betas, r.points))


def looped(n_frames: int, length: int) -> np.ndarray:
    """Frame indices 0, 1, …, T−1, T−2, …, 0, 1, … (forward and back) of ``length`` frames."""
    idx, f, d = [], 0, 1
    while len(idx) < length:
        idx.append(f)
        if not 0 <= f + d < n_frames:
            d = -d
        f += d
    return np.asarray(idx)


def frame_errors(estimate, model, layout, uv, intrinsics) -> np.ndarray:
    """(C,T,K) pixel errors of the estimate's keypoints in each frame's cameras (``w_T_c`` (T,C,4,4))."""
    p = estimate.people[0]
    pts = forward_kinematics(model, p.w_T_root, p.theta, p.betas, layout=layout).points
    C, T = uv.shape[:2]
    err = np.full(uv.shape[:3], np.nan)
    for t in range(T):
        for i in range(C):
            pr = project(intrinsics[i], estimate.w_T_c[t, i], pts[t])
            e = np.linalg.norm(pr.uv - uv[i, t], axis=-1)
            err[i, t] = np.where(pr.valid, e, np.nan)
    return err


def _stream(session, model, config, idx):
    est = OnlineEstimator.from_session(session, model, config)
    res = [est.add_frame(t, session.uv[:, f], session.conf[:, f]) for t, f in enumerate(idx)]
    ms = np.array([r.update_ms for r in res if r is not None][1:])   # the first: the warm-up's solve
    return est, ms


def _drift(err, mask) -> float:
    return float(np.median(err[:, -20:][mask[:, -20:]]) / np.median(err[:, :20][mask[:, :20]]))


def _camera_change(a, b) -> tuple[list, list]:
    cm = 100 * np.linalg.norm(a[:, :3, 3] - b[:, :3, 3], axis=1)
    return [float(x) for x in cm], [float(x) for x in rotation_angle_deg(a[:, :3, :3], b[:, :3, :3])]


def run(quick: bool = False) -> dict:
    trial = rp.load_trial()
    s, cal, uv = trial.session, trial.calibration, trial.uv
    mask = rp.observation_mask(uv)
    intr = [c.intrinsics for c in s.cameras]
    problem = ProblemConfig(camera_source=s.cameras[0].pose_sources[0], sigma_px=3.0, loss="geman_mcclure")
    cfg = OnlineConfig(problem=problem)
    model = warmup_body(s, cal, cfg.warmup)
    out = {}
    idx = np.arange(s.n_frames)
    for mode in ("variable", "frozen"):
        est, ms = _stream(s, model, OnlineConfig(problem=problem, cameras=mode), idx)
        on = est.online_estimate()
        err = frame_errors(on, model, s.layout, uv, intr)
        sfx = "" if mode == "variable" else "_frozen"
        out[f"real_reproj_median_px_online{sfx}"] = float(np.median(err[mask]))
        out[f"real_drift{sfx}"] = _drift(err, mask)
        out[f"real_update_ms_median{sfx}"] = float(np.median(ms))
        out[f"real_update_ms_p95{sfx}"] = float(np.percentile(ms, 95))
        fin = frame_errors(est.finalize(), model, s.layout, uv, intr)
        out[f"real_reproj_median_px_finalize{sfx}"] = float(np.median(fin[mask]))
        out[f"real_curve_px{sfx}"] = [float(x) for x in np.nanmedian(np.where(mask, err, np.nan), axis=(0, 2))]
        if mode == "variable":
            cams = est.frozen_cameras()
            c = est.self_check()
            out["real_self_check_ratio"] = None if c is None else c["ratio"]
            out["real_self_check_warnings"] = len(est.warnings)
            cm, deg = _camera_change(cams, cal.w_T_c)
            out["real_camera_vs_calibration_cm"], out["real_camera_vs_calibration_deg"] = cm, deg
    out["real_finalize_over_online"] = out["real_reproj_median_px_finalize"] / out["real_reproj_median_px_online"]
    ba = rp.solve_ours(s, cal, cameras="variable")
    out["real_reproj_median_px_batch"], berr = rp.reprojection(ba.points, uv, intr, ba.w_T_c, mask)
    out["real_curve_px_batch"] = [float(x) for x in np.nanmedian(np.where(mask, berr, np.nan), axis=(0, 2))]
    out["real_drift_batch"] = _drift(berr, mask)
    out["real_online_over_batch"] = out["real_reproj_median_px_online"] / out["real_reproj_median_px_batch"]
    out["real_camera_vs_batch_cm"], out["real_camera_vs_batch_deg"] = _camera_change(cams, ba.w_T_c)
    # ---- the trial looped forward and back
    n = 300 if quick else LOOP
    loop = looped(s.n_frames, n)
    est, ms = _stream(s, model, cfg, loop)
    on = est.online_estimate()
    uvl = uv[:, loop]
    ml = rp.observation_mask(uvl)
    err = frame_errors(on, model, s.layout, uvl, intr)
    out["real_loop_frames"] = n
    out["real_loop_reproj_median_px"] = float(np.median(err[ml]))
    out["real_loop_drift"] = _drift(err, ml)
    out["real_loop_reproj_px_per_100"] = [float(np.median(err[:, a:a + 100][ml[:, a:a + 100]]))
                                          for a in range(0, n, 100)]
    sets = np.stack(est.camera_track.sets)
    s_rot, s_tr = est.cam_sigmas
    rot = np.radians(rotation_angle_deg(sets[..., :3, :3], cal.w_T_c[None, :, :3, :3])) / s_rot
    tr = np.linalg.norm(sets[..., :3, 3] - cal.w_T_c[None, :, :3, 3], axis=-1) / s_tr
    out["real_loop_camera_max_sigma"] = float(max(rot.max(), tr.max()))
    out["real_loop_update_ms_median"] = float(np.median(ms))
    out["real_loop_update_ms_p95"] = float(np.percentile(ms, 95))
    return out


TARGETS = (("real_online_over_batch", "≤ 1.15"), ("real_drift", "≤ 1.2"), ("real_finalize_over_online", "≤ 1.0"),
           ("real_update_ms_median", "≤ 3"), ("real_update_ms_p95", "≤ 6"), ("real_loop_drift", "≤ 1.2"),
           ("real_loop_camera_max_sigma", "≤ 3"))


def format_lines(r: dict) -> list[str]:
    lines = ["real Pose2Sim balancing trial (offset body from the warm-up; batch = cameras refined):"]
    for k, target in TARGETS:
        lines.append(f"  {k:<34} {r[k]:>9.3f}   target {target}")
    for k in ("real_reproj_median_px_online", "real_reproj_median_px_online_frozen", "real_reproj_median_px_batch",
              "real_reproj_median_px_finalize", "real_drift_frozen", "real_drift_batch", "real_update_ms_median_frozen",
              "real_update_ms_p95_frozen", "real_loop_reproj_median_px", "real_loop_update_ms_median",
              "real_loop_update_ms_p95"):
        lines.append(f"  {k:<34} {r[k]:>9.3f}")
    lines.append("  cameras vs batch (cm / °)         " + " ".join(
        f"{a:.1f}/{b:.2f}" for a, b in zip(r["real_camera_vs_batch_cm"], r["real_camera_vs_batch_deg"]))
        + "   target ≤ 2 / 0.3")
    lines.append("  cameras vs calibration (cm / °)   " + " ".join(
        f"{a:.1f}/{b:.2f}" for a, b in zip(r["real_camera_vs_calibration_cm"], r["real_camera_vs_calibration_deg"])))
    return lines


def format_table(r: dict) -> str:
    return "\n".join(format_lines(r))


__all__ = ["LOOP", "format_lines", "format_table", "frame_errors", "looped", "run", "warmup_body"]

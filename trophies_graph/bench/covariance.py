"""``bench covariance``: are the marginal covariances calibrated (NEES), and how fast are they?

Protocol. ``static4`` sessions with Gaussian keypoint noise only (``outlier_rate=0``,
``miss_rate=0``), short (``FRAMES`` frames) and many seeds (``SEEDS``). Each is solved in batch
with the *calibrated* measurement model (:func:`calibrated_config`, :func:`calibrated_session`):
plain least squares (``loss="l2"``: a robust loss is the right choice with outliers, but its
down-weighting of large Gaussian residuals makes the Laplace covariance optimistic and is not
what NEES tests), keypoint weights from a confidence → pixel-variance map and θ prior σ from
the joint-angle statistics, both fitted on separate calibration seeds (:func:`fit_calibration`),
and the shape prior σ equal to the generator's β spread. Then

    NEES = eᵀ Σ⁻¹ e,   e = estimated − true position (world, m),   Σ from ``BatchCovariances``

for every camera centre (3 dof) and the root position of every ``ROOT_STRIDE``-th frame (3 dof),
reported as mean NEES ÷ dof over all samples of all seeds (consistent ⇔ ≈ 1). Errors are taken in
the true world frame with no alignment: the rig prior defines the world, and the covariances are
absolute (they include that gauge uncertainty), so the two are comparable. All samples of a seed
share the gauge error (the rig), so the seed is the independent unit; ``*_sem`` is the standard
error of the seed means. Also reported, each ÷ dof: the joint NEES of all camera centres (3C dof,
cross-covariances), the root relative to the camera centroid, the root in each camera's frame
(3 dof) and the shape β (B dof).

``ablations`` repeat the NEES on the first seeds with the default model (confidence as weight,
σ = 2 px, shape σ 1, default θ prior, geman_mcclure) and with only the θ prior left at its
default, to show which term miscalibrates. The absolute NEES is dominated by the rig gauge (it
barely sees the measurement model); ``root in cam`` (root position in each camera's frame,
translation and rotation gauge cancelled) and the shape β are what expose the body-side terms.

Timings: ``marginals_build_s`` (gtsam.Marginals of a whole session), ``marginal_newest_ms`` /
``_p95`` (over frames, the newest frame's root + θ covariance query on the online estimator right
after each ``add_frame``, cameras frozen after warm-up: its default), and
``marginal_newest_ms_cams_variable`` (cameras kept as variables: they sit in the root clique, so
the query inverts a bigger clique). Without ``solvers.online`` the same is measured on an ISAM2
fed the batch graph frame by frame (:func:`~trophies_graph.solvers.marginals.isam_replay`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from trophies_graph import keys as K
from trophies_graph import synth
from trophies_graph.config import ProblemConfig
from trophies_graph.solvers.batch import SolverConfig, solve
from trophies_graph.solvers.marginals import BatchCovariances, isam_replay
from trophies_graph.solvers.online import OnlineConfig, OnlineEstimator

SEEDS = tuple(range(20))
CALIBRATION_SEEDS = (1000, 1001, 1002)    # disjoint from the evaluation seeds
FRAMES = 50
ROOT_STRIDE = 5
#: The generator's shape distribution β ~ N(0, 0.7²) (``trophies_graph.synth``): the prior σ.
SHAPE_SIGMA = 0.7


@dataclass(frozen=True)
class ConfidenceModel:
    """Per-coordinate pixel variance of a detection of confidence c: σ²(c) = a + b·(1/c − 1) px².

    The form follows the detector model (``synth.render``: c ≈ 1/(1 + (σ_obs/2σ)²), i.e.
    σ_obs² = 4σ²(1/c − 1)); ``a`` absorbs the confidence jitter near c = 1. Graph use: σ_px = √a and
    weight w = a / σ²(c) ∈ (0, 1], so that the whitened residual √w·e/σ_px has unit variance.
    """

    a: float
    b: float

    def variance(self, conf) -> np.ndarray:
        c = np.clip(np.asarray(conf, float), 1e-6, 1.0)
        return self.a + self.b * (1.0 / c - 1.0)

    def weights(self, conf) -> np.ndarray:
        conf = np.asarray(conf, float)
        return np.where(conf > 0, self.a / self.variance(conf), 0.0)


def fit_confidence_model(scenes) -> ConfidenceModel:
    """Least-squares fit of E[e²|c] = a + b(1/c − 1) on true detection errors e = uv − uv_clean
    (per coordinate) of synthetic scenes: the detector calibration one would do on labelled data."""
    xs, ys = [], []
    for sc in scenes:
        conf = sc.session.conf
        ok = (conf > 0) & ~sc.extras["outlier"]
        e = sc.session.uv - sc.extras["uv_clean"]
        xs.append(1.0 / conf[ok] - 1.0)
        ys.append(0.5 * (e[ok] ** 2).sum(-1))
    x, y = np.concatenate(xs), np.concatenate(ys)
    A = np.column_stack([np.ones_like(x), x])
    a, b = np.linalg.lstsq(A, y, rcond=None)[0]
    a = max(float(a), 0.05)   # a variance floor; the fit gives ≈ 0.6 px²
    return ConfidenceModel(a, float(b))


POSE_PRIOR_FLOOR = 0.05   # rad: no θ component's prior σ below this


def fit_pose_prior(scenes, floor: float = POSE_PRIOR_FLOOR) -> np.ndarray:
    """(69,) θ prior σ per component: the rms about 0 of the true joint angles of ``scenes`` (the
    zero-mean Gaussian matching the motion data's second moment; the builder's θ prior has mean
    0), floored at ``floor`` rad so components the data never moves are not clamped."""
    q = np.concatenate([p.theta for sc in scenes for p in sc.truth.people])
    return np.maximum(np.sqrt((q ** 2).mean(0)), floor)


@dataclass(frozen=True)
class Calibration:
    """What the NEES protocol calibrates on its calibration seeds: the detector's confidence →
    variance map and the pose prior σ."""

    confidence: ConfidenceModel
    theta_sigmas: np.ndarray

    @property
    def a(self) -> float:
        return self.confidence.a

    def weights(self, conf) -> np.ndarray:
        return self.confidence.weights(conf)


def fit_calibration(scenes) -> Calibration:
    """:func:`fit_confidence_model` and :func:`fit_pose_prior` on the same (calibration) scenes."""
    return Calibration(fit_confidence_model(scenes), fit_pose_prior(scenes))


def whitened_stats(scene, sigma_px: float, weights) -> dict:
    """Mean and 95th percentile of the squared whitened true error per coordinate, w·e²/σ²
    (calibrated ⇔ mean ≈ 1), overall and in confidence quartiles."""
    conf = scene.session.conf
    ok = conf > 0
    e2 = 0.5 * ((scene.session.uv - scene.extras["uv_clean"]) ** 2).sum(-1)
    z = (np.asarray(weights) * e2 / sigma_px**2)[ok]
    c = conf[ok]
    q = np.quantile(c, [0.25, 0.5, 0.75])
    bins = np.digitize(c, q)
    return {"mean": float(z.mean()), "p95": float(np.quantile(z, 0.95)),
            "by_conf_quartile": [float(z[bins == k].mean()) for k in range(4)]}


def calibrated_session(session, cal):
    """``session`` with its confidences replaced by the calibrated weights a/σ²(c) (in [0, 1]);
    ``cal`` a :class:`Calibration` or a :class:`ConfidenceModel`."""
    return replace(session, conf=cal.weights(session.conf))


def calibrated_config(cal: Calibration, **kw) -> SolverConfig:
    """Solver config of the NEES protocol: l2, σ_px = √a, shape σ = 0.7, θ prior σ fitted
    (:func:`fit_pose_prior`), converged LM, no model-error terms (the protocol's people come from
    the estimator's own body: the covariances are of that model). ``kw`` override ProblemConfig fields."""
    kw = {"loss": "l2", "sigma_px": float(np.sqrt(cal.a)), "shape_sigma": SHAPE_SIGMA,
          "theta_sigmas": np.asarray(cal.theta_sigmas), "keypoint_offsets": False, "displacements": False, **kw}
    prob = ProblemConfig(**kw)
    return SolverConfig(problem=prob, progress=False, relative_tol=1e-6, max_iterations=50)


def default_config(**kw) -> SolverConfig:
    return SolverConfig(problem=ProblemConfig(**kw), progress=False, relative_tol=1e-6, max_iterations=50)


def nees_of(result, truth, root_stride: int = ROOT_STRIDE) -> dict:
    """NEES ÷ dof samples of one solved session: camera centres and root positions (world, no
    alignment; absolute covariances). Also the joint NEES of all camera centres together (3C dof,
    cross-covariances included) ÷ 3C."""
    cov = BatchCovariances(result)
    est = result.estimate
    C = est.w_T_c.shape[1]
    cam, root = [], []
    for i in range(C):
        e = est.w_T_c[0, i, :3, 3] - truth.w_T_c[0, i, :3, 3]
        cam.append(float(e @ np.linalg.solve(cov.camera_center(i), e)) / 3.0)
    e_all = (est.w_T_c[0, :, :3, 3] - truth.w_T_c[0, :, :3, 3]).reshape(-1)
    joint = float(e_all @ np.linalg.solve(cov.camera_centers(), e_all)) / (3.0 * C)
    rel, in_cam = [], []
    c_est, c_true = est.w_T_c[0, :, :3, 3].mean(0), truth.w_T_c[0, :, :3, 3].mean(0)
    R_c = [cov.values.atPose3(K.camera(i)).rotation().matrix() for i in range(C)]
    for h in result.problem.people:
        for t in range(0, est.n_frames, root_stride):
            e = est.people[h].w_T_root[t, :3, 3] - truth.people[h].w_T_root[t, :3, 3]
            root.append(float(e @ np.linalg.solve(cov.root_position(h, t), e)) / 3.0)
            # root relative to the camera centroid: the translation gauge cancels
            S = cov.joint([K.root(h, t)] + [K.camera(i) for i in range(C)])
            J = np.zeros((3, 6 * (C + 1)))
            J[:, 3:6] = cov.values.atPose3(K.root(h, t)).rotation().matrix()
            for i in range(C):
                J[:, 6 * (i + 1) + 3:6 * (i + 2)] = -R_c[i] / C
            e_rel = e - (c_est - c_true)
            rel.append(float(e_rel @ np.linalg.solve(J @ S @ J.T, e_rel)) / 3.0)
            # root in each camera's frame: translation and rotation gauge cancel, what is left is
            # set by the detections (and the scale by the rig and β prior)
            for i in range(C):
                in_cam.append(_nees_in_camera(cov, est, truth, h, t, i))
    shape = []
    for h in result.problem.people:
        e = est.people[h].betas - truth.people[h].betas
        shape.append(float(e @ np.linalg.solve(cov.shape(h), e)) / len(e))
    return {"cam": cam, "root": root, "root_rel": rel, "shape": shape, "root_in_cam": in_cam, "cam_joint": joint, "build_s": cov.build_s, "cov": cov}


def _nees_in_camera(cov, est, truth, h, t, i) -> float:
    """NEES ÷ 3 of the root position in camera i's frame, p_c = R_cᵀ(p − c); joint marginal of
    (root, camera): ∂p_c/∂ξ_root = [0, R_cᵀR_root], ∂p_c/∂ξ_cam = [[p_c]×, −I]."""
    def in_cam(w_T_c, p):
        return w_T_c[:3, :3].T @ (p - w_T_c[:3, 3])

    pe = in_cam(est.w_T_c[0, i], est.people[h].w_T_root[t, :3, 3])
    e = pe - in_cam(truth.w_T_c[0, i], truth.people[h].w_T_root[t, :3, 3])
    R_c = est.w_T_c[0, i, :3, :3]
    J = np.zeros((3, 12))
    J[:, 3:6] = R_c.T @ est.people[h].w_T_root[t, :3, :3]
    J[:, 6:9] = np.array([[0, -pe[2], pe[1]], [pe[2], 0, -pe[0]], [-pe[1], pe[0], 0]])
    J[:, 9:12] = -np.eye(3)
    S = cov.joint([K.root(h, t), K.camera(i)])
    return float(e @ np.linalg.solve(J @ S @ J.T, e)) / 3.0


def _summary(per_seed: list[dict]) -> dict:
    cam = np.array([np.mean(s["cam"]) for s in per_seed])
    root = np.array([np.mean(s["root"]) for s in per_seed])
    joint = np.array([s["cam_joint"] for s in per_seed])
    rel = np.array([np.mean(s["root_rel"]) for s in per_seed])
    inc = np.array([np.mean(s["root_in_cam"]) for s in per_seed])
    shp = np.array([np.mean(s["shape"]) for s in per_seed])
    n = len(per_seed)
    return {"nees_cam_mean": float(cam.mean()), "nees_cam_sem": float(cam.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0,
            "nees_root_mean": float(root.mean()), "nees_root_sem": float(root.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0,
            "nees_cam_joint_mean": float(joint.mean()), "nees_root_rel_mean": float(rel.mean()),
            "nees_root_rel_sem": float(rel.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0,
            "nees_root_in_cam_mean": float(inc.mean()), "nees_shape_mean": float(shp.mean()),
            "nees_root_in_cam_sem": float(inc.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0}


def newest_query_ms(result, cov: BatchCovariances) -> float:
    """Median ms of the newest frame's root + θ covariance query right after each ISAM2 update
    (frames ≥ 5, past the warm-up of the tree)."""
    times = []

    def on_frame(isam, t):
        t0 = time.perf_counter()
        for h in result.problem.people:
            isam.marginalCovariance(K.root(h, t))
            isam.marginalCovariance(K.theta(h, t))
        if t >= 5:
            times.append(1e3 * (time.perf_counter() - t0))

    isam_replay(result.problem, cov.values, on_frame)
    return float(np.median(times))


def online_newest_ms(frames: int = 100, cameras: str = "frozen", seed: int = 0) -> tuple[float, float]:
    """(median, p95) ms of the newest frame's root + θ covariance query on the online estimator
    (``OnlineEstimator``, warm-up 30 frames), right after each ``add_frame``; static4, ``frames``."""
    sc = synth.generate("static4", seed, frames=frames, outlier_rate=0.0, miss_rate=0.0)
    est = OnlineEstimator.from_session(sc.session, config=OnlineConfig(cameras=cameras))
    ms = []
    for t in range(frames):
        est.add_frame(t, sc.session.uv[:, t], sc.session.conf[:, t])
        if est.warmed_up and t > 32:
            t0 = time.perf_counter()
            for h in range(len(sc.session.people)):
                est.isam.marginalCovariance(K.root(h, t))
                est.isam.marginalCovariance(K.theta(h, t))
            ms.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(ms)), float(np.percentile(ms, 95))


def run(quick: bool = False) -> dict:
    seeds = SEEDS[:4] if quick else SEEDS
    frames = 40 if quick else FRAMES
    t_start = time.perf_counter()
    calib = [synth.generate("static4", s, frames=frames, outlier_rate=0.0, miss_rate=0.0)
             for s in CALIBRATION_SEEDS[: 1 if quick else 3]]
    cm = fit_calibration(calib)
    cfg = calibrated_config(cm)
    per_seed, builds = [], []
    ablations = {"default": [], "default_pose_prior": []}
    last = None
    for n, seed in enumerate(seeds):
        sc = synth.generate("static4", seed, frames=frames, outlier_rate=0.0, miss_rate=0.0)
        res = solve(calibrated_session(sc.session, cm), config=cfg)
        r = nees_of(res, sc.truth)
        per_seed.append(r)
        builds.append(r["build_s"])
        if n < (2 if quick else 10):
            ablations["default"].append(nees_of(solve(sc.session, config=default_config()), sc.truth))
            ablations["default_pose_prior"].append(nees_of(
                solve(calibrated_session(sc.session, cm),
                      config=calibrated_config(cm, theta_sigmas=ProblemConfig().theta_sigmas)), sc.truth))
        last = (sc, res, r["cov"])
    out = _summary(per_seed)
    sc, res, cov = last
    out["whitened_e2_calibrated"] = whitened_stats(sc, np.sqrt(cm.a), cm.weights(sc.session.conf))
    out["whitened_e2_default"] = whitened_stats(sc, 2.0, sc.session.conf)
    out["confidence_model"] = {"a_px2": cm.confidence.a, "b_px2": cm.confidence.b}
    out["ablations"] = {k: {**_summary(v), "seeds": len(v)} for k, v in ablations.items()}
    out["marginals_build_s"] = float(np.median(builds))
    try:
        n_online = 60 if quick else 200
        out["marginal_newest_ms"], out["marginal_newest_ms_p95"] = online_newest_ms(n_online)
        out["marginal_newest_ms_cams_variable"], _ = online_newest_ms(n_online, cameras="variable")
        out["marginal_newest_source"] = f"OnlineEstimator, static4 T={n_online}"
    except ImportError:   # no online estimator: an ISAM2 fed the batch graph frame by frame
        out["marginal_newest_ms_cams_variable"] = newest_query_ms(res, cov)
        frozen = solve(calibrated_session(sc.session, cm), config=calibrated_config(cm, cameras="frozen"))
        out["marginal_newest_ms"] = newest_query_ms(frozen, BatchCovariances(frozen))
        out["marginal_newest_ms_p95"] = float("nan")
        out["marginal_newest_source"] = "isam_replay of the batch graph"
    if not quick:   # the size DESIGN.md quotes: T = 300
        big = synth.generate("static4", 0, frames=300, outlier_rate=0.0, miss_rate=0.0)
        cov300 = BatchCovariances(solve(calibrated_session(big.session, cm), config=cfg))
        cov300.marginals
        out["marginals_build_s_T300"] = cov300.build_s
    out["seeds"], out["frames"] = len(seeds), frames
    out["wall_s"] = time.perf_counter() - t_start
    return out


def format_table(r: dict) -> str:
    def row(label, d):
        return (f"{label:<40}{d['nees_cam_mean']:>12.2f}{d['nees_root_mean']:>12.2f}"
                f"{d['nees_cam_joint_mean']:>12.2f}{d['nees_root_rel_mean']:>12.2f}{d['nees_root_in_cam_mean']:>12.2f}"
                f"{d['nees_shape_mean']:>12.2f}")

    ab = r["ablations"]
    wc, wd = r["whitened_e2_calibrated"], r["whitened_e2_default"]
    rows = [
        f"NEES ÷ dof, static4, {r['seeds']} seeds × {r['frames']} frames, Gaussian noise only (no alignment)",
        f"{'model':<40}{'cam centre':>12}{'root pos':>12}{'cams joint':>12}{'root−cams':>12}{'root in cam':>12}{'shape β':>12}",
        row("calibrated (l2, conf map, θ/β priors)", r),
        f"{'  ± sem over seeds':<40}{r['nees_cam_sem']:>12.2f}{r['nees_root_sem']:>12.2f}{'':>12}"
        f"{r['nees_root_rel_sem']:>12.2f}{r['nees_root_in_cam_sem']:>12.2f}",
        row(f"  … default θ prior ({ab['default_pose_prior']['seeds']} seeds)", ab["default_pose_prior"]),
        row(f"default model ({ab['default']['seeds']} seeds)", ab["default"]),
        f"whitened true e² per coordinate: calibrated {wc['mean']:.2f} (conf quartiles "
        f"{', '.join(f'{x:.2f}' for x in wc['by_conf_quartile'])}); default {wd['mean']:.2f} "
        f"({', '.join(f'{x:.2f}' for x in wd['by_conf_quartile'])})",
        f"confidence model σ²(c) = {r['confidence_model']['a_px2']:.2f} + {r['confidence_model']['b_px2']:.2f}·(1/c − 1) px²",
        f"Marginals build {r['marginals_build_s'] * 1e3:.0f} ms (T={r['frames']}); newest-frame root+θ query "
        f"{r['marginal_newest_ms']:.2f} ms median, {r['marginal_newest_ms_p95']:.2f} ms p95 (cameras frozen), "
        f"{r['marginal_newest_ms_cams_variable']:.2f} ms (cameras variable) [{r['marginal_newest_source']}]",
        (f"Marginals build T=300: {r['marginals_build_s_T300']:.2f} s; " if "marginals_build_s_T300" in r else "")
        + f"wall {r['wall_s']:.0f} s",
    ]
    return "\n".join(rows)


__all__ = ["Calibration", "ConfidenceModel", "fit_calibration", "fit_pose_prior", "calibrated_config", "calibrated_session", "fit_confidence_model", "format_table",
           "nees_of", "run", "whitened_stats"]

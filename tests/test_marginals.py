"""Marginal covariances: well posed, propagated correctly, monotone in the data, online = batch,
and calibrated (a small NEES check; the ≥ 20-seed figure is ``bench covariance``)."""

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from trophies_graph import keys as K
from trophies_graph import synth
from trophies_graph.bench import covariance as bench
from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.errors import InputError
from trophies_graph.graph.builder import build_problem
from trophies_graph.init import initialize
from trophies_graph.solvers.batch import solve
from trophies_graph.solvers.marginals import (
    BatchCovariances,
    isam_from_problem,
    isam_replay,
    newest_frame_keys,
    online_marginals,
)

T = 24


def _scene(seed, frames=T):
    return synth.generate("static4", seed, frames=frames, outlier_rate=0.0, miss_rate=0.0)


@pytest.fixture(scope="module")
def calib():
    return bench.fit_calibration([_scene(1000, frames=50)])


@pytest.fixture(scope="module")
def solved(calib):
    sc = _scene(3)
    session = bench.calibrated_session(sc.session, calib)
    model = BuiltinBody()
    init = initialize(session, model, bench.calibrated_config(calib).problem)
    res = solve(session, model, bench.calibrated_config(calib))
    return sc, session, model, init, res, BatchCovariances(res, model=model)


def _assert_spd(S, name):
    assert np.all(np.isfinite(S)), name
    np.testing.assert_allclose(S, S.T, atol=1e-14 * max(1.0, np.abs(S).max()), err_msg=name)
    assert np.linalg.eigvalsh(S).min() > 0, name


def test_covariances_are_spd_and_shaped(solved):
    _, session, model, _, res, cov = solved
    B = model.n_betas
    for i in range(session.n_cameras):
        assert cov.camera_pose(i).shape == (6, 6)
        _assert_spd(cov.camera_pose(i), f"camera {i} pose")
        _assert_spd(cov.camera_center(i), f"camera {i} centre")
    for t in (0, T // 2, T - 1):
        _assert_spd(cov.root_pose(0, t), "root pose")
        _assert_spd(cov.root_position(0, t), "root position")
        _assert_spd(cov.body_state(0, t), "body state")
        th = cov.theta(0, t)
        a = res.problem.active
        assert th.shape == (69, 69)
        _assert_spd(th[np.ix_(a, a)], "theta active")
        inactive = np.setdiff1d(np.arange(69), a)
        assert np.isnan(th[inactive]).all()
        thp = cov.theta(0, t, inactive="prior")
        _assert_spd(thp, "theta with prior entries")
    assert cov.shape(0).shape == (B, B)
    _assert_spd(cov.shape(0), "shape")
    _assert_spd(cov.camera_centers(), "all camera centres")
    assert cov.build_s > 0


def test_joint_blocks_match_marginals(solved):
    *_, cov = solved
    keys = [K.camera(1), K.root(0, 5), K.shape(0)]
    S = cov.joint(keys)
    np.testing.assert_allclose(S[:6, :6], cov.camera_pose(1), rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(S[6:12, 6:12], cov.root_pose(0, 5), rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(S[12:, 12:], cov.shape(0), rtol=1e-8, atol=1e-14)
    _assert_spd(S, "joint")
    # the rig gauge correlates cameras: cross-covariance is not negligible
    C = cov.camera_centers()
    corr = C[0, 3] / np.sqrt(C[0, 0] * C[3, 3])
    assert abs(corr) > 0.05


def test_frozen_cameras_have_no_covariance(solved, calib):
    _, session, model, init, _, _ = solved
    cfg = bench.calibrated_config(calib, cameras="frozen").problem
    prob = build_problem(session, model, init, cfg)
    cov = BatchCovariances(problem=prob, values=prob.values, model=model)
    with pytest.raises(InputError, match="frozen"):
        cov.camera_pose(0)
    _assert_spd(cov.root_position(0, 3), "root with frozen cameras")


def _perturbed_points(model, root, theta, betas, dx):
    """FK of the state x ⊕ dx, dx = [ξ_root (right perturbation), δθ (69), δβ] (N, n)."""
    pose = gtsam.Pose3(root)
    roots = np.stack([pose.retract(d[:6]).matrix() for d in dx])
    B = len(betas)
    out = [forward_kinematics(model, roots[n:n + 1], (theta + d[6:75])[None], betas + d[75:75 + B]).joints[0]
           for n, d in enumerate(dx)]
    return np.stack(out)


def test_propagation_matches_finite_differences_and_sampling(solved):
    _, _, model, _, res, cov = solved
    h, t = 0, T // 2
    pc = cov.points(h, t, full=True)
    p = res.estimate.people[h]
    root, theta, betas = p.w_T_root[t], p.theta[t], p.betas
    fk = forward_kinematics(model, root[None], theta[None], betas, jacobians=True)
    J = np.concatenate([fk.d_root[0], fk.d_theta[0], fk.d_beta[0]], axis=-1)
    # 1. the Jacobian used: central differences on the manifold
    n = J.shape[-1]
    eps = 1e-6
    rng = np.random.default_rng(0)
    cols = rng.choice(n, 12, replace=False)
    dx = np.zeros((2 * len(cols), n))
    for m, c in enumerate(cols):
        dx[2 * m, c], dx[2 * m + 1, c] = eps, -eps
    P = _perturbed_points(model, root, theta, betas, dx)
    num = (P[0::2] - P[1::2]) / (2 * eps)          # (len(cols), K, 3)
    np.testing.assert_allclose(np.moveaxis(num, 0, -1), J[..., cols], atol=1e-6)
    # 2. J Σ Jᵀ against pushing samples of Σ_x through FK. At the actual Σ for the joints the
    # layout observes; the hands hang below the wrists, which coco23 does not observe (their θ
    # keeps its 0.6 rad prior: a nonlinear regime where first order overstates the spread by
    # ~25 %), so all joints are checked at Σ/100, where first order must hold.
    S = cov.body_state(h, t)
    N = 3000
    L = np.linalg.cholesky(S + 1e-18 * np.eye(n))
    z = rng.standard_normal((N, n)) @ L.T
    observed = np.arange(22)
    for scale, joints in ((1.0, observed), (0.01, np.arange(24))):
        P = _perturbed_points(model, root, theta, betas, np.sqrt(scale) * z)
        mc = np.einsum("nki,nkj->kij", P - P.mean(0), P - P.mean(0)) / (N - 1)
        tr_mc = np.trace(mc, axis1=1, axis2=2)[joints]
        tr_lin = scale * np.trace(pc.cov, axis1=1, axis2=2)[joints]
        np.testing.assert_allclose(tr_mc, tr_lin, rtol=0.12)   # sampling error ≈ √(2/N)·few
        assert abs(np.mean(tr_mc / tr_lin) - 1) < 0.04
        # full 3×3 blocks, not just traces: relative Frobenius error
        err = np.linalg.norm(mc[joints] - scale * pc.cov[joints], axis=(1, 2)) / np.linalg.norm(scale * pc.cov[joints], axis=(1, 2))
        assert np.median(err) < 0.1
    assert pc.full.shape == (3 * len(pc.cov), 3 * len(pc.cov))
    np.testing.assert_allclose(pc.full[:3, :3], pc.cov[0], rtol=1e-10)
    # keypoints of the session's layout too
    kp = cov.points(h, t, layout="coco23")
    assert kp.cov.shape == (23, 3, 3)
    assert np.all(np.linalg.eigvalsh(kp.cov) > 0)


def _without_cameras(session, drop):
    uv, conf = np.array(session.uv), np.array(session.conf)
    uv[list(drop)] = np.nan
    conf[list(drop)] = 0.0
    return replace(session, uv=uv, conf=conf)


def test_uncertainty_shrinks_with_views_and_grows_when_a_camera_drops(solved, calib):
    _, session, model, init, res, cov_all = solved
    cfg = bench.calibrated_config(calib).problem
    covs = [cov_all]
    for drop in ([3], [2, 3]):
        prob = build_problem(_without_cameras(session, drop), model, init, cfg)
        covs.append(BatchCovariances(problem=prob, values=cov_all.values, model=model))
    t = T // 2
    # same linearisation point, fewer factors ⇒ Σ grows in the PSD order
    for a, b in zip(covs[:-1], covs[1:]):
        for S_more, S_less in ((a.root_pose(0, t), b.root_pose(0, t)), (a.shape(0), b.shape(0)),
                               (a.camera_pose(0), b.camera_pose(0))):
            assert np.linalg.eigvalsh(S_less - S_more).min() > -1e-12 * np.abs(S_less).max()
    sig_mm = [c.points(0, t).sigma_mm().mean() for c in covs]
    assert sig_mm[0] < sig_mm[1] < sig_mm[2]
    # the camera whose detections are gone falls back towards its prior
    assert np.trace(covs[1].camera_pose(3)) > 1.5 * np.trace(covs[0].camera_pose(3))


def test_online_marginals_equal_batch(solved):
    *_, res, cov = solved
    seen = []
    isam = isam_replay(res.problem, cov.values, lambda isam, t: seen.append(t))
    assert seen == list(range(T))
    newest = newest_frame_keys(0, T - 1)
    got, ms = online_marginals(isam, newest)
    assert ms > 0
    for k in newest:
        np.testing.assert_allclose(got[k], cov.marginal(k), rtol=1e-6, atol=1e-12 * np.abs(cov.marginal(k)).max())
    got, _ = online_marginals(isam, [K.camera(0)])
    np.testing.assert_allclose(got[K.camera(0)], cov.camera_pose(0), rtol=1e-6, atol=1e-14)
    # an ISAM2 given the whole graph in one update, linearised at the same point
    one = isam_from_problem(res.problem, cov.values)
    np.testing.assert_allclose(online_marginals(one, [newest[0]])[0][newest[0]], cov.root_pose(0, T - 1),
                               rtol=1e-6, atol=1e-14)


def test_confidence_model_whitens(calib):
    sc = _scene(7)
    st = bench.whitened_stats(sc, np.sqrt(calib.a), calib.weights(sc.session.conf))
    assert 0.9 < st["mean"] < 1.1
    assert all(0.8 < x < 1.2 for x in st["by_conf_quartile"])
    default = bench.whitened_stats(sc, 2.0, sc.session.conf)
    assert default["by_conf_quartile"][0] > 1.2 > 0.8 > default["by_conf_quartile"][3]


def test_nees_small(calib):
    cams, roots = [], []
    for seed in (11, 12, 13):
        sc = _scene(seed)
        res = solve(bench.calibrated_session(sc.session, calib), config=bench.calibrated_config(calib))
        r = bench.nees_of(res, sc.truth, root_stride=6)
        cams.append(np.mean(r["cam"]))
        roots.append(np.mean(r["root"]))
    # 3 seeds share few independent gauge draws: a loose bound (the 20-seed figure is the benchmark)
    assert 0.25 < np.mean(cams) < 3.0, cams
    assert 0.25 < np.mean(roots) < 3.0, roots


def test_covariance_arrays_persist(solved, tmp_path):
    from trophies_graph.estimate import Estimate
    from trophies_graph.solvers.marginals import covariance_arrays

    _, session, _, _, res, cov = solved
    arrays = covariance_arrays(cov)
    assert arrays["camera_pose"].shape == (session.n_cameras, 6, 6)
    assert arrays["person0/points"].shape == (T, 24, 3, 3)
    np.testing.assert_allclose(arrays["person0/root_position"][5], cov.root_position(0, 5))
    est = res.estimate
    est.covariances.update(arrays)
    back = Estimate.load(est.save(tmp_path / "est.npz"))
    np.testing.assert_array_equal(back.covariances["person0/points"], arrays["person0/points"])


def test_online_estimator_newest_marginal_matches_its_graph():
    online = pytest.importorskip("trophies_graph.solvers.online")
    sc = _scene(5, frames=26)
    est = online.OnlineEstimator.from_session(sc.session, config=online.OnlineConfig(warmup=20))
    for t in range(26):
        est.add_frame(t, sc.session.uv[:, t], sc.session.conf[:, t])
    keys = newest_frame_keys(0, 25)
    got, ms = online_marginals(est.isam, keys)
    assert ms < 50
    # batch Marginals of iSAM2's own factors at its linearisation point: the same system
    M = gtsam.Marginals(est.isam.getFactorsUnsafe(), est.isam.getLinearizationPoint())
    for k in keys:
        ref = np.asarray(M.marginalCovariance(k))
        _assert_spd(got[k], "online")
        np.testing.assert_allclose(got[k], ref, rtol=1e-6, atol=1e-9 * np.abs(ref).max())


def test_covariances_with_the_model_error_terms(calib):
    """With keypoint offsets and displacements the covariances come from the solver's own values
    (the Estimate holds no displacements): SPD, and the joints' uncertainty is not below the
    model's without those terms."""
    sc = _scene(3)
    session = bench.calibrated_session(sc.session, calib)
    model = BuiltinBody()
    plain = solve(session, model, bench.calibrated_config(calib))
    res = solve(session, model, bench.calibrated_config(calib, keypoint_offsets=True, displacements=True))
    assert any(K.describe(k)[0] == "displacement" for k in res.values.keys())
    cov = BatchCovariances(res, model=model)
    t = T // 2
    _assert_spd(cov.root_position(0, t), "root position")
    _assert_spd(cov.camera_center(1), "camera centre")
    base = BatchCovariances(plain, model=model)
    assert np.trace(cov.root_position(0, t)) >= 0.99 * np.trace(base.root_position(0, t))

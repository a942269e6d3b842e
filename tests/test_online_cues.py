"""The stream with every front-end cue: body regressor (θ per frame, β accumulated), contact, the
floor, IMU gravity, depth, in the uncalibrated setting; the global information a frame hands to
the camera step; bad cues skipped and counted; checkpoints with the cues."""

from __future__ import annotations

import dataclasses
import logging

import gtsam
import numpy as np
import pytest

from trophies_graph import keys as K
from trophies_graph import synth
from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.config import ProblemConfig
from trophies_graph.evaluate import evaluate
from trophies_graph.graph.groups import regressed_shape
from trophies_graph.solvers.batch import SolverConfig, solve
from trophies_graph.solvers.online import OnlineConfig, OnlineEstimator
from trophies_graph.solvers.online import frames as online_frames
from trophies_graph.solvers.online.cues import frame_cues

T = 60
PC = ProblemConfig(camera_source="dust3r")


@pytest.fixture(scope="module")
def model():
    return BuiltinBody()


@pytest.fixture(scope="module")
def scene():
    """static4 with per-frame IMU readings (1° noise each) instead of one per camera."""
    sc = synth.generate("static4", seed=2, frames=T)
    rng = np.random.default_rng(0)
    cams = []
    for c in sc.session.cameras:
        g = np.repeat(c.gravity[None], T, axis=0) + rng.normal(0.0, 0.017, (T, 3))
        g /= np.linalg.norm(g, axis=1, keepdims=True)
        g[::7] = np.nan  # frames without a reading
        cams.append(dataclasses.replace(c, gravity=g))
    return dataclasses.replace(sc, session=dataclasses.replace(sc.session, cameras=tuple(cams)))


@pytest.fixture(scope="module")
def stream(scene, model):
    """One uninterrupted uncalibrated run with every cue, the global information of every
    streamed frame captured: (estimator, per-frame results, captured)."""
    captured = []
    real = online_frames.FrameFactors.linear

    def spy(self, point, terms, blocks, keys, graph, h, anchored=False, collect=None, extra=None):
        out = real(self, point, terms, blocks, keys, graph, h, anchored, collect, extra)
        if collect is None and not anchored:
            captured.append((point, terms, blocks, h, out))
        return out

    online_frames.FrameFactors.linear = spy
    try:
        est = OnlineEstimator.from_session(scene.session, model, OnlineConfig(problem=PC))
        results = list(est.stream(scene.session))
    finally:
        online_frames.FrameFactors.linear = real
    return est, results, captured


def test_every_cue_enters_and_the_globals_move(scene, model, stream):
    """Every frame after the warm-up has the regressor's θ prior, the floor block and (feet planted)
    the stationary contact; β, the floor and the world's Sim(3) are refined by the camera steps
    (not frozen at the warm-up); the stream is as accurate as the batch solve of the same
    measurements within a stated factor, and finalize(batch=True) is that batch solve."""
    est, results, captured = stream
    terms = [c[1] for c in captured]
    assert len(terms) == T - est.cfg.warmup
    assert all(len(tm.theta) == 2 and tm.floor is not None for tm in terms)
    assert sum(tm.pair is not None for tm in terms) > len(terms) // 2
    assert est.world.variable and est.world.plane is not None and est.world.sim3 is not None
    assert est.world.floor_folded > 0     # the floor updated from its own evidence
    assert not np.allclose(est.roster.betas[0], est.warm.betas[0], atol=1e-3)
    assert abs(est.world.sim3.scale() / float(est.warm.world["sim3"][0]) - 1) > 1e-5
    assert est.skipped == {}
    times = scene.session.times
    batch = solve(scene.session, model, SolverConfig(PC, progress=False)).estimate
    m_b = evaluate(batch, scene.truth)
    m_on = evaluate(est.online_estimate(times), scene.truth)
    m_fin = evaluate(est.finalize(batch=True, times=times), scene.truth)
    print({k: round(float(v), 3) for k, v in (("batch", m_b["w_mpjpe_se3_mm"]), ("online", m_on["w_mpjpe_se3_mm"]),
                                              ("final", m_fin["w_mpjpe_se3_mm"]),
                                              ("scale batch", m_b["scale_err_pct"]), ("scale online", m_on["scale_err_pct"]))})
    assert m_on["w_mpjpe_se3_mm"] < 2.5 * m_b["w_mpjpe_se3_mm"] + 5.0
    assert m_on["scale_err_pct"] < 2.0 and m_on["gravity_err_deg"] < 1.0
    assert m_fin["w_mpjpe_se3_mm"] < 1.3 * m_b["w_mpjpe_se3_mm"] + 1.0
    fin = est.finalize(times=times)
    assert fin.floor is not None and fin.info["skipped"] == {}


def test_frame_global_information_is_the_exact_marginal(stream):
    """A streamed frame's information on the global variables (cameras, β, the world's Sim(3)) is
    the Schur complement of its single-frame linear system, body eliminated densely — the root
    prior (centred on the prediction) left out, the planted feet (held at frame t−1) in; the
    floor's own information is the same elimination onto the plane, the others held."""
    est, _, captured = stream
    point, terms, blocks, h, ((S, s, f), (Sp, sp, fp, n_soles)) = captured[-1]
    ff = est.factors
    n = 6 + ff.A
    rows_b, rows_g, rows_p, res = [], [], [], []
    r, Jb = blocks[0].evaluate(point, True)
    Jg = np.hstack(blocks[1].evaluate(point, True)[1])
    n_g = Jg.shape[1] + 7
    rows_b.append(np.hstack(Jb))
    rows_g.append(np.hstack([Jg, np.zeros((len(r), 7))]))
    rows_p.append(np.zeros((len(r), 3)))
    res.append(r)
    for fac in [*terms.theta, terms.limits]:
        A, rr = online_frames.rows(fac, point)
        rows_b.append(np.hstack([np.zeros((len(rr), 6)), A]))
        rows_g.append(np.zeros((len(rr), n_g)))
        rows_p.append(np.zeros((len(rr), 3)))
        res.append(rr)
    # the floor block through its gtsam factor (units included), columns by key
    rf, A = online_frames.split(terms.exact["floor"](), point, ff.dims)
    xk, qk = terms.prior.keys()[0], terms.theta[0].keys()[0]
    rows_b.append(np.hstack([A[xk], A[qk]]))
    rows_g.append(np.hstack([np.zeros((len(rf), 6 * est.C)), A[K.shape(h)], A[K.sim3(0)]]))
    rows_p.append(A[K.plane(0)])
    res.append(rf)
    if terms.pair is not None:   # the planted feet, frame t−1 held (their t columns)
        r_pair, Js = terms.pair.evaluate(point, True)
        rows_b.append(terms.u_pair * np.hstack(Js[2:4]))
        rows_g.append(np.zeros((len(r_pair), n_g)))
        rows_p.append(np.zeros((len(r_pair), 3)))
        res.append(terms.u_pair * r_pair)
    JB, JG, JP, R = np.vstack(rows_b), np.vstack(rows_g), np.vstack(rows_p), np.concatenate(res)
    for Jglob, want in ((JG, (S, s)), (JP, (Sp, sp))):
        J = np.hstack([JB, Jglob])
        H, g = J.T @ J, -(J.T @ R)
        S_ref = H[n:, n:] - H[n:, :n] @ np.linalg.solve(H[:n, :n], H[:n, n:])
        s_ref = g[n:] - H[n:, :n] @ np.linalg.solve(H[:n, :n], g[:n])
        np.testing.assert_allclose(want[0], S_ref, rtol=1e-8, atol=1e-8 * np.abs(S_ref).max())
        np.testing.assert_allclose(want[1], s_ref, rtol=1e-8, atol=1e-8 * np.abs(s_ref).max())
    assert n_soles == int((terms.floor.wc > 0).sum())


def test_shape_prior_accumulates_over_frames_and_views(scene, stream):
    """The regressor's β prior in iSAM2 (the sum of its exact updates) is the batch's prior over
    every view and frame streamed so far: ½w‖β − m‖² with (m, σ) = regressed_shape of the log."""
    est, _, _ = stream
    session = est._window_session(slice(0, len(est.log)), [0])
    m, sigma = regressed_shape(session, est.model)[0]
    np.testing.assert_allclose(est.world.prior[0][0], m, rtol=0, atol=1e-12)
    assert est.world.prior[0][1] == pytest.approx(1.0 / sigma ** 2, rel=1e-12)
    factors = est.isam.getFactorsUnsafe()
    deltas = [factors.at(i) for i in range(factors.size()) if factors.at(i) is not None
              and list(factors.at(i).keys()) == [K.shape(0)] and isinstance(factors.at(i), gtsam.LinearContainerFactor)]
    assert len(deltas) >= 2   # the warm-up's prior and at least one update
    b0 = np.asarray(est.isam.getLinearizationPoint().atVector(K.shape(0)))
    rng = np.random.default_rng(1)
    e = []
    for b in (b0 + rng.normal(0, 0.1, len(b0)), b0 + rng.normal(0, 0.1, len(b0))):
        v = gtsam.Values()
        v.insert(K.shape(0), b)
        e.append((sum(f.error(v) for f in deltas), 0.5 * est.world.prior[0][1] * np.sum((b - m) ** 2)))
    assert e[0][0] - e[1][0] == pytest.approx(e[0][1] - e[1][1], rel=1e-9)


def test_gravity_readings_enter_as_their_mean(scene, stream):
    """Per-frame IMU readings of a static camera: iSAM2 holds the attitude factor at the mean of
    the readings so far (the warm-up's factor plus the exact linearised updates)."""
    est, _, _ = stream
    mean = est.log.gravity(est.cameras)
    for i in range(est.C):
        np.testing.assert_allclose(est.world.gravity_in[i], mean[i], atol=1e-12)
    lp = est.isam.getLinearizationPoint()
    i, k = 1, K.camera(1)
    factors = est.isam.getFactorsUnsafe()
    mine = [factors.at(n) for n in range(factors.size()) if factors.at(n) is not None
            and list(factors.at(n).keys()) == [k]]
    assert any(isinstance(f, gtsam.AttitudeFactorPose3) for f in mine)
    point = gtsam.Values()
    point.insert(k, lp.atPose3(k))
    want = online_frames.rows(online_frames_gravity(k, mean[i], est.cameras[i].gravity_sigma), point)
    have = gtsam.GaussianFactorGraph()
    for f in mine:
        if not isinstance(f, gtsam.PriorFactorPose3):
            have.push_back(f.linearize(point))
    o = gtsam.Ordering()
    o.push_back(k)
    H, eta = have.hessian(o)
    A, r = want
    np.testing.assert_allclose(H, A.T @ A, rtol=1e-9, atol=1e-9 * np.abs(H).max())
    np.testing.assert_allclose(eta, -(A.T @ r), rtol=1e-9, atol=1e-9 * np.abs(eta).max() + 1e-12)


def online_frames_gravity(key, g, sigma):
    from trophies_graph.graph.world import gravity_factor
    return gravity_factor(key, g, sigma)


def test_bad_cues_are_skipped_and_counted(scene, model, caplog):
    """A regressor output for an unknown person, with NaN or of the wrong shape, contact outside
    [0, 1], a gravity reading that is no unit vector, a depth map of another size or on an
    unknown camera: skipped for that frame, counted in the estimate's info, never raised."""
    s = scene.session
    est = OnlineEstimator.from_session(s, model, OnlineConfig(problem=PC))
    pid = s.people[0]
    depth0 = s.depth[1]
    small = dataclasses.replace(depth0, frames=np.array([40]), values=depth0.values[:, :10, :10],
                                conf=depth0.conf[:, :10, :10], )
    alien = dataclasses.replace(depth0, frames=np.array([41]), camera="nope")
    with caplog.at_level(logging.WARNING, logger="trophies_graph.solvers.online"):
        for t in range(T):
            kw = frame_cues(s, t)
            if t == 35:
                kw["body"] = {**kw["body"], "stranger": kw["body"][pid]}
            if t == 36:
                b = dict(kw["body"][pid])
                b["theta"] = b["theta"].copy()
                b["theta"][np.isfinite(b["theta"][:, 0]).argmax(), 5] = np.nan
                kw["body"] = {pid: b}
            if t == 37:
                kw["body"] = {pid: {**kw["body"][pid], "betas": np.zeros((2, 3))}}
            if t == 38:
                kw["contact"] = kw["contact"] + 2.0
                kw["gravity"] = np.ones((s.n_cameras, 3))
            if t == 39:
                kw["contact"] = kw["contact"][:, :3]
                kw["body"] = "not a mapping"
            if t == 40:
                kw["depth"] = [small]
            if t == 41:
                kw["depth"] = [alien, "junk"]
            r = est.add_frame(t, s.uv[:, t], s.conf[:, t], **kw)
            assert t < est.cfg.warmup - 1 or (r is not None and np.isfinite(r.joints).all())
    sk = est.skipped
    assert sk == {"body_unknown_person": 1, "body_nan": 1, "body_missing": 2, "contact_range": 1,
                  "gravity_bad": 1, "contact_shape": 1, "depth_size": 1, "depth_camera": 1, "depth_bad": 1}, sk
    assert est.online_estimate().info["skipped"] == sk
    assert sum("skipped" in r.message for r in caplog.records) == len(sk)   # one warning per reason
    # the bad view was dropped, the other views of that frame kept
    body = est.log.cue(36).body
    assert body is not None and np.isfinite(body["theta"][:, 0, 0]).sum() == \
        np.isfinite(s.body_init.theta[:, 36, 0, 0]).sum() - 1


def test_checkpoint_with_every_cue_resumes_exactly(scene, model, stream, tmp_path):
    """A checkpoint after the warm-up holds the cues (regressor views, contact, gravity, depth
    views, skipped counts): resumed, the stream continues with the values of the uninterrupted run."""
    ref, ref_results, _ = stream
    s = scene.session
    est = OnlineEstimator.from_session(s, model, OnlineConfig(problem=PC))
    for t in range(45):
        kw = frame_cues(s, t)
        if t == 40:
            kw["contact"] = kw["contact"] + 2.0   # a skipped cue (the reference run had it: count only)
        est.add_frame(t, s.uv[:, t], s.conf[:, t], **kw)
    est.save_checkpoint(tmp_path / "c.npz")
    again = OnlineEstimator.resume(tmp_path / "c.npz", s.cameras, model, depth=s.depth)
    assert again.skipped == {"contact_range": 1} and len(again.checker.sources) == len(est.checker.sources)
    assert len(again.log.depth) == len(est.log.depth) == len(s.depth)
    out = [again.add_frame(t, s.uv[:, t], s.conf[:, t], **frame_cues(s, t)) for t in range(45, T)]
    cont = [est.add_frame(t, s.uv[:, t], s.conf[:, t], **frame_cues(s, t)) for t in range(45, T)]
    for r, q in zip(out, cont):
        np.testing.assert_allclose(r.joints, q.joints, atol=1e-6, rtol=0)
    np.testing.assert_allclose(again.roster.betas, est.roster.betas, atol=1e-9)
    np.testing.assert_allclose(again.frozen_cameras(), est.frozen_cameras(), atol=1e-9)

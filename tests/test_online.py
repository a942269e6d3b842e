"""Online iSAM2 estimation: accuracy against batch, checkpoint → resume, faults, flat update structure."""

from __future__ import annotations

import logging

import gtsam
import numpy as np
import pytest

from trophies_graph import synth
from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.errors import InputError
from trophies_graph.evaluate import evaluate
from trophies_graph.graph import keys as K
from trophies_graph.solvers.batch import SolverConfig, solve
from trophies_graph.solvers.online import OnlineConfig, OnlineEstimator, run_session

T = 80


@pytest.fixture(scope="module")
def scene():
    return synth.generate("static4", seed=3, frames=T)


@pytest.fixture(scope="module")
def model():
    return BuiltinBody()


@pytest.fixture(scope="module")
def online(scene, model):
    """One uninterrupted run: (estimator, per-frame results, counters after each frame)."""
    est = OnlineEstimator.from_session(scene.session, model)
    results, counters = [], []
    for r in est.stream(scene.session):
        results.append(r)
        counters.append(dict(est.counter))
    return est, results, counters


def test_online_close_to_batch(scene, model, online):
    est, results, _ = online
    W = est.cfg.warmup
    assert all(r is None for r in results[:W - 1]) and all(r is not None for r in results[W - 1:])
    assert [r.t for r in results[W - 1:]] == list(range(W - 1, T))
    for r in results[W - 1:]:
        assert r.joints.shape == (1, 24, 3) and np.all(np.isfinite(r.joints)) and r.accepted
    times = scene.session.times
    m_on = evaluate(est.online_estimate(times), scene.truth)["w_mpjpe_se3_mm"]
    m_smooth = evaluate(est.finalize(times=times), scene.truth)["w_mpjpe_se3_mm"]
    m_lm = evaluate(est.finalize(batch=True, times=times), scene.truth)["w_mpjpe_se3_mm"]
    m_batch = evaluate(solve(scene.session, model, SolverConfig(progress=False)).estimate,
                       scene.truth)["w_mpjpe_se3_mm"]
    assert m_on < 1.4 * m_batch, (m_on, m_batch)
    assert m_smooth < 1.4 * m_batch and m_lm < 1.4 * m_batch
    # the history of returned estimates is what add_frame returned
    np.testing.assert_array_equal(est.history()["joints"][-1], results[-1].joints)


def test_update_structure_does_not_grow_with_t(online):
    """Per frame after warm-up: two projector kernel calls of one frame (at the prediction for
    the pre-fit, at the pre-fitted point for the linearisation), the same factors, and the same
    number of re-eliminated variables early and late (no relinearisation path back to old
    frames); iSAM2 holds no Python factor of an online frame (it would copy all Values per call)."""
    est, _, counters = online
    W = est.cfg.warmup
    d = lambda a, b, k: counters[b][k] - counters[a][k]  # noqa: E731
    early, late = (W + 5, W + 15), (T - 11, T - 1)
    assert d(*early, "kernel_calls") == d(*late, "kernel_calls") == 20
    assert d(*early, "factors_added") == d(*late, "factors_added") == 10 * 6
    re_early = [c["reeliminated_last"] for c in counters[early[0]:early[1]]]
    re_late = [c["reeliminated_last"] for c in counters[late[0]:late[1]]]
    assert max(re_late) <= max(re_early) <= 16  # a few frames near the top of the tree, never the history
    factors = est.isam.getFactorsUnsafe()
    custom = [i for i in range(factors.size()) if isinstance(factors.at(i), gtsam.CustomFactor)]
    n_warm = len([i for i in range(est.graph_all.size()) if isinstance(est.graph_all.at(i), gtsam.CustomFactor)])
    assert 0 < len(custom) < n_warm  # only the warm-up frames' factors stay nonlinear


def test_graph_is_well_posed(online):
    """Priors everywhere: a Gauss–Newton step on the whole online graph and iSAM2 marginals exist."""
    est, _, _ = online
    values = est.isam.calculateEstimate()
    params = gtsam.GaussNewtonParams()
    params.setMaxIterations(1)
    gtsam.GaussNewtonOptimizer(est.graph_all, values, params).optimize()
    cov = est.isam.marginalCovariance(K.root(0, T - 1))
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def _feed(est, session, frames):
    return [est.add_frame(t, session.uv[:, t], session.conf[:, t]) for t in frames]


@pytest.mark.parametrize("stop", [12, 50])
def test_checkpoint_resume_equals_uninterrupted(scene, model, online, tmp_path, stop):
    ref, ref_results, _ = online
    est = OnlineEstimator.from_session(scene.session, model)
    _feed(est, scene.session, range(stop))
    path = tmp_path / "online.npz"
    est.save_checkpoint(path)
    del est
    again = OnlineEstimator.resume(path, scene.session.cameras, model)
    results = _feed(again, scene.session, range(stop, T))
    for r, q in zip(results, ref_results[stop:]):
        if q is None:
            assert r is None
            continue
        np.testing.assert_allclose(r.w_T_root, q.w_T_root, atol=1e-6, rtol=0)
        np.testing.assert_allclose(r.theta, q.theta, atol=1e-6, rtol=0)
        np.testing.assert_allclose(r.joints, q.joints, atol=1e-6, rtol=0)
    a, b = again.current_values(), ref.current_values()
    np.testing.assert_allclose(a["w_T_root"], b["w_T_root"], atol=1e-6, rtol=0)
    np.testing.assert_allclose(a["theta"], b["theta"], atol=1e-6, rtol=0)


def test_kill_during_checkpoint_write_keeps_previous(scene, model, tmp_path, monkeypatch):
    est = OnlineEstimator.from_session(scene.session, model)
    _feed(est, scene.session, range(40))
    path = tmp_path / "online.npz"
    est.save_checkpoint(path)
    before = path.read_bytes()
    _feed(est, scene.session, range(40, 45))
    real = np.lib.format.write_array
    calls = {"n": 0}

    def dying(fp, array, *a, **kw):  # the process "dies" half-way through the entries
        calls["n"] += 1
        if calls["n"] > 3:
            raise KeyboardInterrupt("killed")
        return real(fp, array, *a, **kw)

    monkeypatch.setattr(np.lib.format, "write_array", dying)
    with pytest.raises(KeyboardInterrupt):
        est.save_checkpoint(path)
    monkeypatch.setattr(np.lib.format, "write_array", real)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["online.npz"]
    back = OnlineEstimator.resume(path, scene.session.cameras, model)
    assert back.last == 39 and back.history()["joints"].shape[0] == 40
    # a truncated file is a clear error, not a crash
    bad = tmp_path / "bad.npz"
    bad.write_bytes(before[: len(before) // 2])
    with pytest.raises(InputError, match="truncated or corrupt"):
        OnlineEstimator.resume(bad, scene.session.cameras, model)


def test_faults_are_handled(scene, model, caplog):
    s = scene.session
    uv, conf = s.uv.copy(), s.conf.copy()
    uv[1, 40:50], conf[1, 40:50] = np.nan, 0.0            # camera 1 disappears and comes back
    uv[:, 55:61], conf[:, 55:61] = np.nan, 0.0            # a burst of frames with nobody
    uv[1:, 62:68], conf[1:, 62:68] = np.nan, 0.0          # seen in one view only
    est = OnlineEstimator.from_session(s, model)
    out = {}
    with caplog.at_level(logging.WARNING, logger="trophies_graph.solvers.online"):
        for t in list(range(36)) + [35, 20] + list(range(36, 70)) + [73, 74]:   # repeat, out of order, skip 70–72
            out.setdefault(t, []).append(est.add_frame(t, uv[:, t], conf[:, t]))
        rejected = out[35][1], out[20][1]
        assert not rejected[0].accepted and not rejected[1].accepted and rejected[1].t == 35
        for t in range(75, T):
            out[t] = [est.add_frame(t, uv[:, t], conf[:, t])]
    assert any("rejected" in r.message for r in caplog.records)
    assert any("missing" in r.message for r in caplog.records)
    hist = est.history()
    assert hist["joints"].shape[0] == T and np.all(np.isfinite(hist["joints"]))
    truth = scene.truth.people[0].joints
    err = np.linalg.norm(hist["joints"] - truth[:, None], axis=-1).mean(axis=(1, 2))  # (T,) m
    assert err[44:50].max() < 0.1          # three cameras keep it on track
    assert err[T - 5:].max() < 0.08        # recovered after the empty burst and the gap
    assert err[55:61].max() < 0.5          # carried by smoothness, no jump to nowhere
    # wrong shapes are the caller's error, with the reason
    with pytest.raises(InputError, match="uv"):
        est.add_frame(T, uv[:, 0, :, :3], conf[:, 0])


def test_cameras_variable_and_fixed_lag_run(scene, model):
    sub = scene.session.subset(frames=range(45))
    for cfg in (OnlineConfig(cameras="variable"), OnlineConfig(lag=10)):
        est, res = run_session(sub, model, cfg)
        assert np.all(np.isfinite(res[-1].joints))
        e = evaluate(est.online_estimate(sub.times), scene.truth.subset(frames=range(45))
                     if hasattr(scene.truth, "subset") else _truth_head(scene.truth, 45))
        assert e["w_mpjpe_se3_mm"] < 40.0


def _truth_head(truth, n):
    import dataclasses

    people = [dataclasses.replace(p, w_T_root=p.w_T_root[:n], theta=p.theta[:n], joints=p.joints[:n],
                                  present=p.present[:n], contact=None if p.contact is None else p.contact[:n])
              for p in truth.people]
    return dataclasses.replace(truth, w_T_c=truth.w_T_c[:n], people=people, times=truth.times[:n])


def test_moving_cameras_and_bad_config_are_refused(model):
    ego = synth.generate("ego4", seed=0, frames=10).session
    with pytest.raises(InputError, match="not yet"):
        OnlineEstimator.from_session(ego, model)
    with pytest.raises(InputError, match="cameras"):
        OnlineConfig(cameras="sometimes")


def test_resume_through_faults_and_recovery(scene, model, tmp_path):
    """Checkpoint in the middle of a burst / re-acquisition: the replay reproduces rejected
    frames, inserted gaps, re-fits and the forced relinearisations after them."""
    s = scene.session
    uv, conf = s.uv.copy(), s.conf.copy()
    uv[:, 50:58], conf[:, 50:58] = np.nan, 0.0
    seq = list(range(50)) + [49] + list(range(50, 62)) + [65] + list(range(66, T))
    ref = OnlineEstimator.from_session(s, model)
    ref_out = [ref.add_frame(t, uv[:, t], conf[:, t]) for t in seq]
    assert ref.counter.get("reinit", 0) >= 1
    cut = seq.index(60)
    est = OnlineEstimator.from_session(s, model)
    for t in seq[:cut]:
        est.add_frame(t, uv[:, t], conf[:, t])
    est.save_checkpoint(tmp_path / "c.npz")
    again = OnlineEstimator.resume(tmp_path / "c.npz", s.cameras, model)
    out = [again.add_frame(t, uv[:, t], conf[:, t]) for t in seq[cut:]]
    for r, q in zip(out, ref_out[cut:]):
        np.testing.assert_allclose(r.joints, q.joints, atol=1e-6, rtol=0)
    np.testing.assert_allclose(again.history()["joints"], ref.history()["joints"], atol=1e-6, rtol=0)

"""Online iSAM2 estimation: accuracy against batch, the linear factors iSAM2 holds, checkpoint →
resume, faults, people entering and leaving, cameras as variables."""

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
from trophies_graph.errors import InputError
from trophies_graph.evaluate import evaluate
from trophies_graph.solvers.batch import SolverConfig, solve
from trophies_graph.bench.real_pose2sim import load_trial
from trophies_graph.solvers.online import OnlineConfig, OnlineEstimator
from trophies_graph.solvers.online.cameras import transport
from trophies_graph.solvers.online.cues import frame_cues
from trophies_graph.solvers.online.moving import frame_inputs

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


def _frames(estimate, a, b):
    """Frames a … b−1 of ``estimate`` as an estimate of its own."""
    people = [dataclasses.replace(p, w_T_root=p.w_T_root[a:b], theta=p.theta[a:b], joints=p.joints[a:b],
                                  present=p.present[a:b], contact=None if p.contact is None else p.contact[a:b])
              for p in estimate.people]
    times = None if estimate.times is None else estimate.times[a:b]
    return dataclasses.replace(estimate, w_T_c=estimate.w_T_c[a:b], people=people, times=times)


def _truth_head(truth, n):
    people = [dataclasses.replace(p, w_T_root=p.w_T_root[:n], theta=p.theta[:n], joints=p.joints[:n],
                                  present=p.present[:n], contact=None if p.contact is None else p.contact[:n])
              for p in truth.people]
    return dataclasses.replace(truth, w_T_c=truth.w_T_c[:n], people=people, times=truth.times[:n])


def test_online_close_to_batch(scene, model, online):
    est, results, _ = online
    W = est.cfg.warmup
    assert all(r is None for r in results[:W - 1]) and all(r is not None for r in results[W - 1:])
    assert [r.t for r in results[W - 1:]] == list(range(W - 1, T))
    for r in results[W - 1:]:
        assert r.joints.shape == (1, 24, 3) and np.all(np.isfinite(r.joints)) and r.accepted and r.present.all()
    times = scene.session.times
    online_est, smooth_est = est.online_estimate(times), est.finalize(times=times)
    m_lm = evaluate(est.finalize(batch=True, times=times), scene.truth)["w_mpjpe_se3_mm"]
    # the same measurements: the stream takes every cue of the session (regressor, contact)
    batch = solve(scene.session, model, SolverConfig(ProblemConfig(), progress=False)).estimate
    m_batch = evaluate(batch, scene.truth)["w_mpjpe_se3_mm"]
    # As returned, frame t knows frames ≤ t only. The W warm-up frames are the batch solve of the
    # warm-up window: as accurate as a batch over those frames alone (measured: 12.7 against
    # 12.7 mm; the whole take's batch: 5.9 mm on them, a batch over the first 50 frames 8.9 mm).
    # So on this short take the returned estimate is bounded by its warm-up (3/8 of the frames;
    # measured over all 80 frames: online 10.9, smoothed 10.9, batch 5.9 mm); the frames after
    # the warm-up are compared with the batch's same frames (measured: online 9.9, smoothed 9.6,
    # batch 5.9 mm). T=1000 is measured by bench online.
    window = solve(scene.session.subset(frames=slice(0, W)), model, SolverConfig(ProblemConfig(), progress=False))
    m_on_warm = evaluate(_frames(online_est, 0, W), _frames(scene.truth, 0, W))["w_mpjpe_se3_mm"]
    m_window = evaluate(window.estimate, _frames(scene.truth, 0, W))["w_mpjpe_se3_mm"]
    assert m_on_warm < 1.05 * m_window + 0.5, (m_on_warm, m_window)
    after = lambda e: evaluate(_frames(e, W, T), _frames(scene.truth, W, T))["w_mpjpe_se3_mm"]  # noqa: E731
    m_on, m_smooth, m_batch_after = after(online_est), after(smooth_est), after(batch)
    assert m_on < 1.75 * m_batch_after and m_smooth < 1.75 * m_batch_after, (m_on, m_smooth, m_batch_after)
    assert m_smooth < 1.02 * m_on, (m_smooth, m_on)   # smoothing over the later frames does not lose
    assert m_lm < 1.05 * m_batch + 0.5, (m_lm, m_batch)   # finalize(batch=True): the batch solve of the log
    # the history of returned estimates is what add_frame returned
    np.testing.assert_array_equal(est.history()["joints"][-1], results[-1].joints)


def test_update_structure_does_not_grow_with_t(online):
    """Per frame after warm-up: two projector kernel calls of one frame (at the prediction for
    the pre-fit, at the pre-fitted point for the linearisation), three native factors, and the
    same number of re-eliminated variables early and late (no path back to old frames); iSAM2
    holds no Python factor at all (it would copy all Values per call)."""
    est, _, counters = online
    W = est.cfg.warmup
    d = lambda a, b, k: counters[b][k] - counters[a][k]  # noqa: E731
    early, late = (W + 5, W + 15), (T - 11, T - 1)
    assert d(*early, "kernel_calls") == d(*late, "kernel_calls") == 20
    assert d(*early, "factors_added") == d(*late, "factors_added") == 10 * 3
    re_early = [c["reeliminated_last"] for c in counters[early[0]:early[1]]]
    re_late = [c["reeliminated_last"] for c in counters[late[0]:late[1]]]
    assert max(re_late) <= max(re_early) <= 16  # a few frames near the top of the tree, never the history
    factors = est.isam.getFactorsUnsafe()
    kinds = {type(factors.at(i)).__name__ for i in range(factors.size()) if factors.at(i) is not None}
    assert "CustomFactor" not in kinds and "LinearContainerFactor" in kinds, kinds


def _hessian(graph, point, keys):
    order = gtsam.Ordering()
    for k in keys:
        order.push_back(k)
    lin = graph.linearize(point)
    return lin.hessian(order)


def test_linear_factors_are_the_linearised_graph(online):
    """The native factors iSAM2 got for frame t are the nonlinear factors of that frame (robust
    loss included) linearised at frame t's pre-fitted point and the returned estimates of t−1,
    t−2: same information matrix and vector."""
    est, _, _ = online
    t = T - 7
    keys = [K.root(0, s) for s in (t - 2, t - 1, t)] + [K.theta(0, s) for s in (t - 1, t)]
    hist = est.history()
    point = gtsam.Values()
    lp = est.isam.getLinearizationPoint()
    point.insert(K.root(0, t), lp.atPose3(K.root(0, t)))
    point.insert(K.theta(0, t), lp.atVector(K.theta(0, t)))
    for s in (t - 2, t - 1):
        point.insert(K.root(0, s), gtsam.Pose3(hist["w_T_root"][s, 0]))
        point.insert(K.theta(0, s), hist["theta"][s, 0][est.active])
    factors = est.isam.getFactorsUnsafe()
    ours = gtsam.NonlinearFactorGraph()
    for i in range(factors.size()):
        f = factors.at(i)
        if f is not None and all(K.describe(k)[0] in ("root", "theta") for k in f.keys()) and \
                max(K.describe(k)[2] for k in f.keys()) == t:
            ours.add(f)
    assert ours.size() == 3
    prior, _ = est._vars[(0, t)]
    z, w = est.log.meas(t, 0)
    graph = gtsam.NonlinearFactorGraph()
    for f in est.nonlinear_factors(0, t, prior, est.frame_cameras(t), z, w, hold_past=True):
        graph.add(f)
    L1, e1 = _hessian(ours, point, keys)
    L2, e2 = _hessian(graph, point, keys)
    np.testing.assert_allclose(L1, L2, rtol=1e-8, atol=1e-8 * np.abs(L2).max())
    np.testing.assert_allclose(e1, e2, rtol=1e-8, atol=1e-8 * np.abs(e2).max())


def test_graph_is_well_posed(online):
    """Priors everywhere: a Gauss–Newton step on the whole nonlinear graph of the frames (the
    global variables held) and iSAM2 marginals exist."""
    est, _, _ = online
    cur = est.current_values()
    values = gtsam.Values()
    for (h, t) in est._vars:
        values.insert(K.root(h, t), gtsam.Pose3(cur["w_T_root"][t - est.first, h]))
        values.insert(K.theta(h, t), cur["theta"][t - est.first, h])
    params = gtsam.GaussNewtonParams()
    params.setMaxIterations(1)
    gtsam.GaussNewtonOptimizer(est.nonlinear_graph(), values, params).optimize()
    cov = est.isam.marginalCovariance(K.root(0, T - 1))
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def _feed(est, session, frames):
    return [est.add_frame(t, session.uv[:, t], session.conf[:, t], **frame_cues(session, t)) for t in frames]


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
    assert hist["joints"].shape[0] == T and np.all(np.isfinite(hist["joints"])) and hist["present"].all()
    truth = scene.truth.people[0].joints
    err = np.linalg.norm(hist["joints"] - truth[:, None], axis=-1).mean(axis=(1, 2))  # (T,) m
    assert err[44:50].max() < 0.1          # three cameras keep it on track
    assert err[T - 5:].max() < 0.08        # recovered after the empty burst and the gap
    assert err[55:61].max() < 0.5          # carried by smoothness, no jump to nowhere
    # wrong shapes are the caller's error, with the reason
    with pytest.raises(InputError, match="uv"):
        est.add_frame(T, uv[:, 0, :, :3], conf[:, 0])


@pytest.fixture(scope="module")
def scene2():
    return synth.generate("static4-2p", seed=0, frames=130)


def _person_error_mm(joints, truth_joints, mask):
    err = np.linalg.norm(joints - truth_joints, axis=-1).mean(-1) * 1000
    return float(err[mask].mean())


def test_people_enter_after_warmup_leave_and_return(scene2, model):
    """Person 1 is first detected at frame 50 (after the 30-frame warm-up), leaves at 80 and
    comes back at 100: it is absent until its entry (shape estimated over its first 10 good
    frames), tracked as accurately as a person seen from the start, dropped after ``lost_frames``
    undetected frames (the coasted frames marked absent), and re-enters with the same shape."""
    s = scene2.session
    uv, conf = s.uv.copy(), s.conf.copy()
    uv[:, :50, 1], conf[:, :50, 1] = np.nan, 0.0
    uv[:, 80:100, 1], conf[:, 80:100, 1] = np.nan, 0.0
    est = OnlineEstimator.from_session(s, model)
    res = [est.add_frame(t, uv[:, t], conf[:, t]) for t in range(s.n_frames)]
    E, L = est.cfg.entry_frames, est.cfg.lost_frames
    assert est.counter["entries"] == 2 and est.counter["lost"] == 1
    p1 = est.history()["present"][:, 1]
    expected = np.zeros(s.n_frames, bool)
    expected[50:80] = expected[100:] = True
    np.testing.assert_array_equal(p1, expected)
    # as returned: absent before the entry, present from the entry frame on, coasting, then absent
    assert not res[50 + E - 2].present[1] and res[50 + E - 1].present[1]
    assert res[80 + L - 1].present[1] and not res[80 + L + 1].present[1]
    assert np.isnan(res[40].joints[1]).all() and np.isfinite(res[70].joints).all()
    ref = solve(s, model, SolverConfig(ProblemConfig(body_prior=False), progress=False)).estimate  # saw person 1 from frame 0
    truth = np.stack([p.joints for p in scene2.truth.people], 1)
    joints = est.history()["joints"]
    for seg in (slice(60, 80), slice(110, 130)):
        m = np.zeros(s.n_frames, bool)
        m[seg] = True
        ours = _person_error_mm(joints[:, 1], truth[:, 1], m)
        batch = _person_error_mm(ref.people[1].joints, truth[:, 1], m)
        assert ours < 1.35 * batch, (seg, ours, batch)
    # person 0 is undisturbed, and the whole stream evaluates
    assert _person_error_mm(joints[:, 0], truth[:, 0], np.ones(s.n_frames, bool)) < 50
    on = est.online_estimate(s.times)
    assert not on.people[1].present[:50].any()
    assert np.isfinite(evaluate(on, scene2.truth)["w_mpjpe_se3_mm"])


def test_a_new_person_seen_in_one_view_only_waits(scene2, model):
    """A person only one camera ever sees cannot be triangulated: it never enters, nothing raises,
    and the other person is tracked as usual."""
    s = scene2.session.subset(frames=range(60))
    uv, conf = s.uv.copy(), s.conf.copy()
    uv[1:, :, 1], conf[1:, :, 1] = np.nan, 0.0
    est = OnlineEstimator.from_session(s, model)
    res = [est.add_frame(t, uv[:, t], conf[:, t]) for t in range(60)]
    assert est.counter["entries"] == 0 and not any(r.present[1] for r in res if r is not None)
    assert all(r.present[0] for r in res if r is not None)
    err = np.linalg.norm(est.history()["joints"][:, 0] - scene2.truth.people[0].joints[:60], axis=-1).mean()
    assert err < 0.06, err


def test_frames_with_nobody_before_and_during_the_stream(scene, model):
    """Frames with nobody advance time: before anybody is seen the warm-up has not started
    (None); it starts at the first frame where someone is seen by two views; a later stretch
    with nobody at all is coasted, one frame per call."""
    s = scene.session
    uv, conf = s.uv.copy(), s.conf.copy()
    uv[:, :15], conf[:, :15] = np.nan, 0.0
    uv[:, 60:66], conf[:, 60:66] = np.nan, 0.0
    est = OnlineEstimator.from_session(s, model)
    res = [est.add_frame(t, uv[:, t], conf[:, t]) for t in range(T)]
    W = est.cfg.warmup
    assert all(r is None for r in res[:15 + W - 1])
    assert [r.t for r in res[15 + W - 1:]] == list(range(15 + W - 1, T))
    p = est.history()["present"][:, 0]
    assert not p[:15].any() and p[15:].all()
    err = np.linalg.norm(est.history()["joints"][T - 10:, 0] - scene.truth.people[0].joints[T - 10:], axis=-1)
    assert err.mean() < 0.06, err.mean()


def test_cameras_variable_stay_out_of_the_cliques(scene, model):
    """Cameras as variables: per frame the same re-elimination count as with frozen cameras (the
    camera keys are in no frame's clique), camera steps every ``camera_every`` frames, each
    frame linearised with the cameras of the latest step; the cameras' marginal exists."""
    cfg = OnlineConfig(cameras="variable", camera_every=10)
    est = OnlineEstimator.from_session(scene.session, model, cfg)
    re = []
    for r in est.stream(scene.session):
        re.append(est.counter.get("reeliminated_last"))
    W = cfg.warmup
    assert est.counter["camera_steps"] == 1 + (T - W) // 10
    assert max(re[T - 20:]) <= 16
    cams = est.online_estimate().w_T_c
    changed = [t for t in range(1, T) if not np.array_equal(cams[t], cams[t - 1])]
    assert changed == list(range(W, T, 10))         # the steps after frames W−1, W+9, …
    assert not np.allclose(cams[W - 1], cams[-1], atol=1e-4)   # the cameras moved with the information
    cov = est.camera_track.covariance(est.isam)
    assert cov.shape == (6 * est.C, 6 * est.C) and np.all(np.linalg.eigvalsh(cov) > 0)
    # iSAM2 holds the cameras' information at one point, the warm-up's cameras (the transport's reference)
    lp = est.isam.getLinearizationPoint()
    for i in range(est.C):
        np.testing.assert_array_equal(lp.atPose3(K.camera(i)).matrix(), est.camera_track.ref[i])
    # finalize gives every frame the cameras it was estimated with, and says which
    fin = est.finalize()
    np.testing.assert_array_equal(fin.w_T_c, cams)
    np.testing.assert_array_equal(fin.info["camera_sets"][fin.info["frame_camera_set"]], cams)
    e_var = evaluate(est.online_estimate(scene.session.times), scene.truth)["w_mpjpe_se3_mm"]
    assert e_var < 40.0
    frozen = OnlineEstimator.from_session(scene.session, model, OnlineConfig(cameras="frozen", shapes="frozen"))
    list(frozen.stream(scene.session))
    cams_f = frozen.online_estimate().w_T_c
    assert frozen.counter["camera_steps"] == 0 and (cams_f == frozen.warm.cams).all()
    # cameras frozen, shapes variable: the steps refine β only
    shapes = OnlineEstimator.from_session(scene.session, model, OnlineConfig(cameras="frozen"))
    list(shapes.stream(scene.session))
    assert shapes.counter["camera_steps"] == 1 + (T - W) // 10 and (shapes.online_estimate().w_T_c == shapes.warm.cams).all()
    assert not np.allclose(shapes.roster.betas[0], shapes.warm.betas[0], atol=1e-4)


def test_window_restarts_change_nothing_but_the_tree_size(scene, model, online):
    """Restarting iSAM2 every 15 frames from the exact marginal of the boundary gives the same
    returned estimates as one tree (nothing is relinearised), with a bounded tree."""
    ref, ref_results, _ = online
    assert ref.cfg.window is None or ref.cfg.window >= T     # the fixture ran with one tree
    est = OnlineEstimator.from_session(scene.session, model, OnlineConfig(window=15))
    sizes = []
    for t, r in enumerate(est.stream(scene.session)):
        if r is not None:
            q = ref_results[t]
            np.testing.assert_allclose(r.joints, q.joints, atol=1e-6, rtol=0)
            sizes.append(est.isam.getLinearizationPoint().size())
    assert est.counter["restarts"] == (T - est.cfg.warmup) // 15
    # frames since the restart + boundary + the global component (cameras, shapes)
    assert max(sizes[-30:]) <= 2 * (15 + 2) + est.C + est.H
    assert ref.isam.getLinearizationPoint().size() == 2 * T + est.C + est.H
    np.testing.assert_allclose(est.current_values()["theta"][-1], ref.current_values()["theta"][-1], atol=1e-6)
    assert np.all(np.isfinite(est.current_values()["w_T_root"]))


def test_moving_cameras_and_bad_config_are_refused(model):
    ego = synth.generate("ego4", seed=0, frames=10).session
    with pytest.raises(InputError, match="variables per frame"):
        OnlineEstimator.from_session(ego, model, OnlineConfig(cameras="frozen"))
    rig = synth.generate("static4", seed=0, frames=10).session
    with pytest.raises(InputError, match="static cameras or moving ones, not both"):
        OnlineEstimator(ego.cameras[:3] + rig.cameras[:1], ego.layout, ego.people, model)
    with pytest.raises(InputError, match="cameras"):
        OnlineConfig(cameras="sometimes")
    with pytest.raises(InputError, match="entry_frames"):
        OnlineConfig(entry_frames=1)


def test_resume_through_faults_and_recovery(scene, model, tmp_path):
    """Checkpoint in the middle of a burst / re-acquisition: the replay reproduces rejected
    frames, inserted gaps and re-fits."""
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


def test_resume_with_people_entering(scene2, model, tmp_path):
    """A checkpoint while a person waits for its entry window, resumed: the same entries and
    estimates as the uninterrupted run."""
    s = scene2.session.subset(frames=range(75))
    uv, conf = s.uv.copy(), s.conf.copy()
    uv[:, :45, 1], conf[:, :45, 1] = np.nan, 0.0
    ref = OnlineEstimator.from_session(s, model)
    ref_out = [ref.add_frame(t, uv[:, t], conf[:, t]) for t in range(75)]
    est = OnlineEstimator.from_session(s, model)
    for t in range(50):
        est.add_frame(t, uv[:, t], conf[:, t])
    est.save_checkpoint(tmp_path / "c.npz")
    again = OnlineEstimator.resume(tmp_path / "c.npz", s.cameras, model)
    out = [again.add_frame(t, uv[:, t], conf[:, t]) for t in range(50, 75)]
    assert again.counter["entries"] == 1
    for r, q in zip(out, ref_out[50:]):
        np.testing.assert_array_equal(r.present, q.present)
        np.testing.assert_allclose(np.nan_to_num(r.joints), np.nan_to_num(q.joints), atol=1e-6, rtol=0)


def test_online_with_up_to_scale_cameras(model, tmp_path):
    """DUSt3R-like cameras (up to scale): the warm-up runs the alignment stage (IMU gravity, the
    static cameras' metric depth, the bones) and the stream continues in that metric world;
    before the warm-up there are no metric cameras (a named error); a checkpoint taken after
    the warm-up resumes to the same values."""
    scene = synth.generate("static4", seed=1, frames=90)
    s = scene.session
    cfg = OnlineConfig(problem=ProblemConfig(camera_source="dust3r", body_prior=False))
    est = OnlineEstimator.from_session(s, model, cfg)
    assert est.up_to_scale and len(est.depth) == len(s.depth)
    with pytest.raises(InputError, match="up-to-scale source"):
        est.frozen_cameras()
    results = list(est.stream(s, range(60)))
    assert results[cfg.warmup - 1] is not None
    path = tmp_path / "u.npz"
    est.save_checkpoint(path)
    results += list(est.stream(s, range(60, 90)))
    m = evaluate(est.finalize(), scene.truth)
    print({k: round(float(m[k]), 3) for k in ("w_mpjpe_se3_mm", "pa_mpjpe_mm", "scale_err_pct", "gravity_err_deg")})
    assert m["scale_err_pct"] < 3.0 and m["gravity_err_deg"] < 1.0
    assert m["w_mpjpe_se3_mm"] < 40.0 and m["pa_mpjpe_mm"] < 10.0
    again = OnlineEstimator.resume(path, s.cameras, model, depth=s.depth)
    list(again.stream(s, range(60, 90)))
    np.testing.assert_allclose(again.current_values()["w_T_root"], est.current_values()["w_T_root"], atol=1e-6)
    np.testing.assert_allclose(again.frozen_cameras(), est.frozen_cameras(), atol=1e-6)
    with pytest.raises(InputError, match=r"depth\[0\]: camera 'nope' is not one of"):
        OnlineEstimator(s.cameras, s.layout, s.people, model, cfg, depth=(dataclasses.replace(s.depth[0], camera="nope"),))


# ---------------------------------------------------------------------------- cameras that do not walk
def _rigid_basis(cams):
    """(6C, 6) the world's rigid motions in the cameras' right perturbations: Ad(c_i⁻¹) per camera."""
    return np.vstack([gtsam.Pose3(np.linalg.inv(c)).AdjointMap() for c in cams])


def test_transport_keeps_information_off_the_world_motion():
    """A quadratic with no information on the world's rigid motions at ``at`` has none at ``to``
    once transported (the identity map would leak some), and it equals the original to first
    order at the same cameras."""
    rng = np.random.default_rng(0)
    at = np.stack([gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 1, 3)), rng.normal(0, 4, 3)).matrix() for _ in range(3)])
    V = _rigid_basis(at)
    P = np.eye(18) - V @ np.linalg.pinv(V)             # projector off the rigid motions
    L = rng.normal(size=(30, 18)) @ P
    S, s = L.T @ L, P.T @ rng.normal(size=18)
    to = np.stack([c @ gtsam.Pose3.Expmap(rng.normal(0, 0.02, 6)).matrix() for c in at])
    S2, s2, f2 = transport(S, s, 1.0, at, to)
    V2 = _rigid_basis(to)
    assert np.abs(S2 @ V2).max() < 1e-9 * np.abs(S2).max() and np.abs(V2.T @ s2).max() < 1e-9 * np.abs(s2).max()
    leak = np.abs(S @ V2).max() / np.abs(S).max()       # the identity map's leak, for scale
    assert leak > 1e-3
    # same cost at the same cameras (first order in the small motion between the two points)
    x = rng.normal(0, 1e-3, 18)
    cams = [to[i] @ gtsam.Pose3.Expmap(x[6 * i:6 * i + 6]).matrix() for i in range(3)]
    xi = np.concatenate([gtsam.Pose3.Logmap(gtsam.Pose3(at[i]).between(gtsam.Pose3(cams[i]))) for i in range(3)])
    e1 = 0.5 * (1.0 - 2 * xi @ s + xi @ S @ xi)
    e2 = 0.5 * (f2 - 2 * x @ s2 + x @ S2 @ x)
    assert abs(e1 - e2) < 2e-2 * abs(e1)


def test_frame_camera_information_has_none_on_the_world_motion(scene, model):
    """A frame's camera information (its body marginalised, the root prior left out) says
    nothing about moving the whole world: S·V ≈ 0 and Vᵀs ≈ 0 (V: the world's rigid motions of
    the cameras, nothing of the other global variables — β — that follow them in the layout).
    Without contact: the planted feet held at frame t−1's estimate are, by design, a measurement
    of where the world is (they hold its scale, :meth:`FrameFactors.linear`; measured here 4 %
    of the information on the world's motion with them)."""
    est = OnlineEstimator.from_session(scene.session, model, OnlineConfig(problem=ProblemConfig(contact=False)))
    seen = []
    orig = est.camera_track.add
    est.camera_track.add = lambda info: (seen.append((info, est.camera_track.current.copy())), orig(info))[1]
    _feed(est, scene.session, range(40))
    (S, s, _), cams = seen[-1]
    V = np.zeros((len(s), 6))
    V[:6 * len(cams)] = _rigid_basis(cams)
    assert np.abs(S @ V).max() < 1e-8 * np.abs(S).max() and np.abs(V.T @ s).max() < 1e-8 * np.abs(s).max()


@pytest.fixture(scope="module")
def real_trial():
    return load_trial(frames=80)


def _world_motion_to_prior(cams, measured, sigmas):
    """The rigid motion m (6,) of the whole world that best moves ``cams`` onto the camera prior
    (one Gauss–Newton step in the prior's metric): 0 when nothing but the prior places the rig."""
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigmas[0]] * 3 + [sigmas[1]] * 3))
    H, g = np.zeros((6, 6)), np.zeros(6)
    for c, m in zip(cams, measured):
        point = gtsam.Values()
        point.insert(K.camera(0), gtsam.Pose3(c))
        A, b = gtsam.PriorFactorPose3(K.camera(0), gtsam.Pose3(m), noise).linearize(point).jacobian()
        AV = np.asarray(A) @ gtsam.Pose3(np.linalg.inv(c)).AdjointMap()
        H += AV.T @ AV
        g += AV.T @ np.asarray(b).reshape(-1)
    return np.linalg.solve(H, g)


def test_cameras_do_not_walk_on_real_detections(real_trial, model):
    """The real Pose2Sim trial (biased detections) with a least-squares loss, where the camera
    information is largest and least consistent: the frames' information does not move the
    whole rig — the prior alone places it, so the world motion that would fit the prior better
    is small (it was 41 cm and 3.8° at 100 frames when each frame's information leaked into it) —
    and the frames' reprojection does not grow. Streamed frames are rigid-free (|V·s|/|s| ≈ 1e-15);
    what remains (measured 0.075°, 4.7 mm) comes from the warm-up window's information: the root
    prior of its frames and the Gauss–Newton Hessian of root smoothness (a world-frame residual), which
    a world rotation does not leave unchanged. Projecting the rigid motions out of the warm-up costs
    accuracy elsewhere (online ÷ batch on static4 1.67 → 1.82), so it stays, bounded here."""
    s = real_trial.session
    cfg = OnlineConfig(problem=ProblemConfig(camera_source="calibration", sigma_px=3, loss="l2"))
    est = OnlineEstimator.from_session(s, model, cfg)
    _feed(est, s, range(s.n_frames))
    assert est.counter["camera_steps"] >= 5
    m = _world_motion_to_prior(est.frozen_cameras(), est.measured, est.cam_sigmas)
    assert np.linalg.norm(m[:3]) < np.radians(0.1) and np.linalg.norm(m[3:]) < 0.006, m
    px = est.reprojection_px
    W0 = est.first + est.warm.start + cfg.warmup
    assert np.median([px[t] for t in range(s.n_frames - 20, s.n_frames)]) < 1.5 * np.median(
        [px[t] for t in range(W0, W0 + 20)])
    c = est.online_estimate().info["self_check"]
    assert c is not None and c["ratio"] < est.cfg.check_ratio and not est.warnings


def test_self_check_warns_when_the_reprojection_grows(scene, model, caplog):
    """Detections that stop matching the model after frame 45 (every camera's shifted by 40 px):
    the self-check warns once, in the log and in the estimate's info; before, nothing."""
    s = scene.session
    uv = s.uv.copy()
    uv[:, 45:] += 40.0
    est = OnlineEstimator.from_session(s, model, OnlineConfig(cameras="frozen"))
    with caplog.at_level(logging.WARNING, logger="trophies_graph.solvers.online"):
        for t in range(T):
            est.add_frame(t, uv[:, t], s.conf[:, t])
            if t == 44:
                assert not est.warnings and est.self_check()["ratio"] < 1.3
    assert len(est.warnings) == 1 and 45 < est.warnings[0]["frame"] < T
    assert sum("self-check" in r.message for r in caplog.records) == 1
    info = est.finalize().info
    assert info["warnings"] == est.warnings and info["self_check"]["ratio"] > est.cfg.check_ratio


# ---------------------------------------------------------------------------- moving cameras
@pytest.fixture(scope="module")
def ego():
    return synth.generate("ego4", seed=1, frames=36)


def test_moving_cameras_stream_resume_and_lose_tracking(ego, model, tmp_path, caplog):
    """ego4 (4 people wearing 4 SLAM-tracked cameras): every frame after the warm-up returns the
    bodies and the frame's cameras, near the truth; a checkpoint (restarts every 8 frames in
    between) resumes to the same estimates; a camera whose SLAM stops keeps streaming — a
    warning, no frame lost, the camera still near the uninterrupted run's."""
    s = ego.session
    cfg = OnlineConfig(problem=ProblemConfig(camera_source="dust3r", body_prior=False), warmup=16,
                       warmup_iterations=4, window=8)
    ref = OnlineEstimator.from_session(s, model, cfg)
    out = list(ref.stream(s))
    W = ref.first + ref.warm.start + cfg.warmup
    assert all(r is not None and r.w_T_c.shape == (4, 4, 4) for r in out[W - 1:]) and ref.counter["restarts"] >= 2
    m = evaluate(ref.online_estimate(s.times), ego.truth)
    assert m["te_m"] < 0.1 and m["rra_5"] > 0.9, m
    est = OnlineEstimator.from_session(s, model, cfg)
    list(est.stream(s, range(26)))
    path = tmp_path / "ego.npz"
    est.save_checkpoint(path)
    again = OnlineEstimator.resume(path, s.cameras, model, depth=s.depth)
    for r, q in zip(again.stream(s, range(26, 36)), out[26:]):
        np.testing.assert_allclose(r.joints, q.joints, atol=1e-6, rtol=0)
        np.testing.assert_allclose(r.w_T_c, q.w_T_c, atol=1e-6, rtol=0)
    lost = OnlineEstimator.resume(path, s.cameras, model, depth=s.depth)
    # a camera whose wearer is tracked and took part in the warm-up (its head offset from the
    # warm-up's batch). A wearer who entered later (here person 0, at frame 21) has an offset
    # learnt from its entry frames only: its camera, lost at frame 26, was measured 0.26 m from
    # the uninterrupted run's after 10 frames (not covered: moving cameras of late entries)
    i = next(i for h, i in sorted(lost.rig.worn.items()) if lost.roster.tracked[h] and lost.warm.part[h])
    with caplog.at_level(logging.WARNING, logger="trophies_graph.solvers.online"):
        res = []
        for t in range(26, 36):
            slam, grav = frame_inputs(s.cameras, t)
            slam[i] = np.nan
            cues = {**frame_cues(s, t), "gravity": grav}   # the uninterrupted run's cues, but one camera lost
            res.append(lost.add_frame(t, s.uv[:, t], s.conf[:, t], **cues, slam=slam))
    assert sum("tracking lost at frame 26" in r.message for r in caplog.records) == 1
    for r, q in zip(res, out[26:]):
        assert r is not None and r.accepted and np.isfinite(r.w_T_c).all()
        np.testing.assert_array_equal(r.present, q.present)
        assert np.isfinite(r.joints[r.present]).all()
    gap = [np.linalg.norm(r.w_T_c[i, :3, 3] - q.w_T_c[i, :3, 3]) for r, q in zip(res, out[26:])]
    assert max(gap) < 0.15, gap      # it follows its wearer (who walks ≈ 5 cm a frame)
    with pytest.raises(InputError, match="slam"):
        lost.add_frame(36, s.uv[:, 0], s.conf[:, 0], slam=np.zeros((3, 4, 4)))
    # the whole take: smoothed bodies and cameras, and the LM pass over the bodies with them
    fin, lm = ref.finalize(), ref.finalize(batch=True, max_iterations=2)
    assert fin.w_T_c.shape == (36, 4, 4, 4) and np.isfinite(fin.w_T_c).all()
    for p, q in zip(fin.people, lm.people):
        assert np.isfinite(p.joints[p.present]).all() and np.isfinite(q.joints[q.present]).all()

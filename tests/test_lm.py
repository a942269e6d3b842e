"""The batch solvers' loops (Nielsen LM, dogleg, classic LM), their NaN handling, the factor
families of the profile and the batched keypoint blocks."""

import gtsam
import numpy as np
import pytest

from factors.jacobians import custom_factor
from trophies_graph import keys as K
from trophies_graph import synth
from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.config import ProblemConfig
from trophies_graph.evaluate import evaluate
from trophies_graph.graph.builder import build_problem
from trophies_graph.init import initialize
from trophies_graph.solvers import batch
from trophies_graph.solvers.batch import SolverConfig, elimination_ordering, optimize, to_estimate
from trophies_graph.solvers.lm import SolverWarning, dogleg, levenberg_marquardt
from trophies_graph.solvers.profile import factor_family, family_costs, split_by_family


def _problem(preset="static4", source="rig", frames=12, seed=1):
    scene = synth.generate(preset, seed=seed, frames=frames)
    model = BuiltinBody()
    config = ProblemConfig(camera_source=source)
    prob = build_problem(scene.session, model, initialize(scene.session, model, config), config)
    return scene, model, prob


@pytest.fixture(scope="module")
def static_problem():
    return _problem()


@pytest.fixture(scope="module")
def ego_problem():
    return _problem("ego4", "dust3r", frames=21)


def test_every_loop_reaches_the_same_optimum(static_problem):
    scene, model, prob = static_problem
    out = {}
    for name in ("lm", "lm_x10", "dogleg"):
        values, it, e0, e1 = optimize(prob, SolverConfig(prob.config, optimizer=name, relative_tol=1e-6,
                                                         max_iterations=60, progress=False))
        rep = prob.solver_report
        assert rep.converged and not rep.message and e1 < 0.05 * e0
        assert set(rep.timings) == {"linearize", "eliminate", "retract", "error", "model"}
        out[name] = (e1, evaluate(to_estimate(prob, values, scene.session, model), scene.truth))
    ref = out["lm_x10"][0]
    for name, (e1, m) in out.items():
        assert abs(e1 - ref) < 1e-4 * ref, name
        assert abs(m["w_mpjpe_se3_mm"] - out["lm_x10"][1]["w_mpjpe_se3_mm"]) < 0.05, name


def test_nielsen_needs_no_more_solves_than_the_classic_schedule(static_problem):
    _, _, prob = static_problem
    solves = {}
    for schedule in ("nielsen", "x10"):
        _, rep = levenberg_marquardt(prob.graph, prob.values, elimination_ordering(prob), schedule=schedule)
        solves[schedule] = rep.solves
    assert solves["nielsen"] <= solves["x10"]
    _, rep = dogleg(prob.graph, prob.values, elimination_ordering(prob))
    assert rep.solves == rep.iterations  # one elimination per iteration, rejections cost evaluations only


def _poisoned(prob, evaluate):
    """The problem's graph plus one factor on θ of person 0, frame 3 ("joint limits" family)."""
    g = gtsam.NonlinearFactorGraph()
    g.push_back(prob.graph)
    key = K.theta(0, 3)
    dim = prob.values.atVector(key).size
    g.add(custom_factor([key], 1, (dim,), evaluate, "poison"))
    return g, key


@pytest.mark.parametrize("loop", ["lm", "dogleg"])
def test_nan_at_every_trial_stops_with_the_best_estimate_and_names_the_family(static_problem, loop):
    _, _, prob = static_problem
    x0 = prob.values.atVector(K.theta(0, 3)).copy()

    def nan_once_moved(values, jacobians):  # finite only at the initial values
        x = values.atVector(K.theta(0, 3))
        r = np.array([0.0 if np.array_equal(x, x0) else np.nan])
        return r, ([np.zeros((1, len(x)))] if jacobians else None)

    g, key = _poisoned(prob, nan_once_moved)
    run = levenberg_marquardt if loop == "lm" else dogleg
    with pytest.warns(SolverWarning, match=r"iteration 1: no step lowers the cost.*joint limits"):
        values, rep = run(g, prob.values, elimination_ordering(prob))
    assert not rep.converged and rep.iterations == 0
    assert "joint limits" in rep.message and "theta 0/3" in rep.message
    np.testing.assert_array_equal(values.atVector(key), x0)  # the best estimate so far: the initial one
    assert np.isfinite(rep.final_error) and rep.final_error == rep.initial_error


def test_nan_jacobian_stops_at_its_iteration_and_names_the_family(static_problem):
    _, _, prob = static_problem
    calls = {"n": 0}

    def nan_jacobian_later(values, jacobians):
        x = values.atVector(K.theta(0, 3))
        J = np.zeros((1, len(x)))
        if jacobians:
            calls["n"] += 1
            if calls["n"] >= 2:  # the second linearisation: iteration 2
                J[0, 0] = np.nan
        return np.array([0.0]), ([J] if jacobians else None)

    g, _ = _poisoned(prob, nan_jacobian_later)
    with pytest.warns(SolverWarning, match=r"iteration 2: the linearised system is not finite.*joint limits"):
        values, rep = levenberg_marquardt(g, prob.values, elimination_ordering(prob))
    assert rep.iterations == 1 and rep.final_error < rep.initial_error
    assert rep.final_error == pytest.approx(g.error(values))


def test_nan_initial_cost_is_iteration_zero(static_problem):
    _, _, prob = static_problem
    g, _ = _poisoned(prob, lambda values, jac: (np.array([np.nan]), [np.zeros((1, 57))] if jac else None))
    with pytest.warns(SolverWarning, match=r"iteration 0: the cost at the initial values is nan.*joint limits"):
        values, rep = levenberg_marquardt(g, prob.values, elimination_ordering(prob))
    assert rep.iterations == 0 and values is prob.values


def test_optimize_warns_through_the_batch_entry_point(static_problem):
    _, _, prob = static_problem
    g, _ = _poisoned(prob, lambda values, jac: (np.array([np.nan]), [np.zeros((1, 57))] if jac else None))
    poisoned = batch.Problem(g, prob.values, prob.config, prob.frames, prob.people, prob.blocks, prob.projectors,
                             prob.w_T_c_fixed, prob.active, prob.world)
    with pytest.warns(SolverWarning, match="iteration 0"):
        values, it, e0, e1 = optimize(poisoned, SolverConfig(prob.config, progress=False))
    assert it == 0 and poisoned.solver_report.message


def test_every_factor_of_an_ego4_graph_has_a_family(ego_problem):
    _, _, prob = ego_problem
    fams = split_by_family(prob.graph)
    assert "other" not in fams
    assert {"keypoints", "head tie", "trajectory", "camera source", "scene projection", "scene depth",
            "floor contact", "stationary contact", "root smoothing", "theta smoothing", "priors"} <= set(fams)
    assert sum(g.size() for g in fams.values()) == prob.graph.size()
    costs = family_costs(prob.graph, prob.values)
    assert costs["keypoints"]["factors"] == len(prob.blocks)
    assert costs["keypoints"]["rows"] == sum(b.rows for b in prob.blocks.values())
    assert factor_family(gtsam.PriorFactorPose3(K.root(0, 0), gtsam.Pose3(), gtsam.noiseModel.Unit.Create(6))) == "priors"


@pytest.mark.parametrize("which", ["static", "ego"])
def test_batched_keypoint_blocks_equal_the_per_block_evaluation(static_problem, ego_problem, which):
    _, _, prob = static_problem if which == "static" else ego_problem
    values = prob.values
    step = gtsam.VectorValues()
    for k in values.keys():
        step.insert(k, np.full(values.zeroVectors().at(k).size, 1e-3))
    moved = values.retract(step)
    for v in (values, moved, values):  # alternate points: the shared cache must follow
        for (h, t), block in list(prob.blocks.items())[::3]:
            r_ref, J_ref = block.evaluate(v, True)
            lin = block.factor().linearize(v)
            A, b = lin.jacobian()
            np.testing.assert_allclose(A, np.hstack(J_ref), rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(-b, r_ref, rtol=1e-12, atol=1e-9)
            assert block.factor().error(v) == pytest.approx(0.5 * r_ref @ r_ref, rel=1e-12)


def test_moving_cameras_are_ordered_by_colamd(ego_problem, static_problem):
    _, _, ego = ego_problem
    o = elimination_ordering(ego)
    assert o.size() == ego.values.size()
    col = gtsam.Ordering.ColamdNonlinearFactorGraph(ego.graph)
    assert [o.at(i) for i in range(o.size())] == [col.at(i) for i in range(col.size())]
    _, _, st = static_problem
    o = elimination_ordering(st)
    assert o.size() == st.values.size() and o.at(0) == K.root(0, 0)


def test_elimination_cost_counts_a_chain_exactly():
    from trophies_graph.solvers.profile import elimination_cost

    g, v, o = gtsam.NonlinearFactorGraph(), gtsam.Values(), gtsam.Ordering()
    noise = gtsam.noiseModel.Unit.Create(2)
    for j in range(3):
        v.insert(j, np.zeros(2))
        o.push_back(j)
    g.add(gtsam.BetweenFactorVector(0, 1, np.zeros(2), noise))
    g.add(gtsam.BetweenFactorVector(1, 2, np.zeros(2), noise))
    # 0: d=2, s=2 → 8/3 + 8 + 8; 1: s=2 (only 2 left) → same; 2: s=0 → 8/3
    assert elimination_cost(g, v, o)["gflop"] == pytest.approx((3 * 8 / 3 + 32) / 1e9)
    assert elimination_cost(g, v, o)["max_separator"] == 2

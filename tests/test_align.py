"""The alignment stage: closed-form world, the uncalibrated graph, bad input.

Sessions come from ``trophies_graph.synth`` with their DUSt3R-like (up-to-scale) camera poses as
the only camera source; tolerances are stated per assertion.
"""

from __future__ import annotations

import dataclasses
import warnings

import gtsam
import numpy as np
import pytest

from trophies_graph import keys as K
from trophies_graph import synth
from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.config import ProblemConfig
from trophies_graph.errors import InputError
from trophies_graph.evaluate import evaluate
from trophies_graph.geometry import rotation_between
from trophies_graph.graph.builder import build_problem
from trophies_graph.init import initialize
from trophies_graph.init.floor import fit_floor
from trophies_graph.init.world import floor_height_scale, initialize_world
from trophies_graph.metrics import align_cameras
from trophies_graph.solvers.batch import SolverConfig, solve
from trophies_graph.synth.scene import head_T_camera

MODEL = BuiltinBody()


@pytest.fixture(scope="module")
def static4():
    return synth.generate("static4", seed=0, frames=60)


def _cfg(**kw):
    return SolverConfig(ProblemConfig(camera_source="dust3r", **kw), progress=False)


def test_rotation_between_is_exact():
    rng = np.random.default_rng(0)
    for _ in range(5):
        a, b = rng.normal(size=3), rng.normal(size=3)
        R = rotation_between(a, b)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-12)
    R = rotation_between(np.array([0, 0, 1.0]), np.array([0, 0, -1.0]))  # antipodal
    np.testing.assert_allclose(R @ [0, 0, 1.0], [0, 0, -1.0], atol=1e-12)


def test_fit_floor_finds_the_lowest_horizontal_plane_and_warns_without_one():
    rng = np.random.default_rng(1)
    floor = np.column_stack([rng.uniform(-2, 2, (200, 2)), rng.normal(0.1, 0.003, 200)])
    table = np.column_stack([rng.uniform(-0.5, 0.5, (150, 2)), np.full(150, 0.8)])
    n, d, inl = fit_floor(np.vstack([floor, table]))
    assert np.degrees(np.arccos(n[2])) < 0.5 and -d == pytest.approx(0.1, abs=0.003)
    assert inl[:200].mean() > 0.95 and not inl[200:].any()
    with pytest.warns(UserWarning, match="floor"):
        assert fit_floor(rng.normal(size=(2, 3))) is None
    wall = np.column_stack([np.zeros(50), rng.uniform(0, 2, (50, 2))])  # vertical only
    with pytest.warns(UserWarning, match="no near-horizontal plane"):
        assert fit_floor(wall) is None


def test_floor_height_scale_recovers_the_metric_depth_scale(static4):
    """With the true cameras squeezed by 0.8, the camera heights above the floor against the
    metric depth give back 1/0.8 times the mean depth-scale error (each view's ZoeDepth-like
    scale error averages out)."""
    w = static4.truth.w_T_c.copy()
    w[..., :3, 3] *= 0.8
    k, info = floor_height_scale(static4.session, w, (np.array([0.0, 0.0, 1.0]), 0.0))
    e = static4.extras["metric_depth_scale"].ravel()
    assert info["used"]
    assert k == pytest.approx(np.exp(np.mean(np.log(e))) / 0.8, rel=2e-3)


def test_initialize_world_is_metric_and_upright(static4):
    w = initialize_world(static4.session, MODEL)
    al = align_cameras(w.w_T_c, static4.truth.w_T_c, with_scale=True)
    assert abs(al.s - 1) < 0.03                             # metric depth, 4 views of ±4 %
    # world up in each camera's frame (third row of R = w_R_c): IMU gravity, 1° noise per camera
    up_est, up_true = w.w_T_c[0, :, 2, :3], static4.truth.w_T_c[0, :, 2, :3]
    ang = np.degrees(np.arccos(np.clip(np.sum(up_est * up_true, axis=1), -1, 1)))
    assert np.all(ang < 2.0)
    n, d = w.floor
    assert np.degrees(np.arccos(n[2])) < 1.0
    # the floor is z = 0 in this world: camera heights above it match the true ones (3 % scale)
    h_est = w.w_T_c[0, :, :3, 3] @ n + d
    h_true = static4.truth.w_T_c[0, :, 2, 3]
    np.testing.assert_allclose(h_est, h_true, rtol=0.04, atol=0.03)
    assert w.scene is not None and len(w.scene.points) > 50
    assert w.info["alignment"]["gravity_from"] == "imu"
    assert w.info["alignment"]["scale_from"] == "metric depth"


@pytest.mark.parametrize("kw", [{}, {"contact": False}, {"gravity": False}, {"cameras": "frozen"},
                                {"scene": False, "temporal": False}])
def test_uncalibrated_graph_is_well_posed(static4, kw):
    """A Gauss–Newton step on the uncalibrated graph (Sim(3), scene points, depth scales, plane,
    gravity, people; and with groups switched off) succeeds: every variable is determined
    (DESIGN.md gauge rule: LM's damping would hide an undetermined one)."""
    s = static4.session.subset(frames=np.arange(12))
    cfg = ProblemConfig(camera_source="dust3r", **kw)
    prob = build_problem(s, MODEL, initialize(s, MODEL, cfg), cfg)
    kinds = {K.describe(k)[0] for k in prob.values.keys()}
    assert {"plane", "root", "theta", "shape"} <= kinds
    if not kw:
        assert {"sim3", "point", "depth_scale", "camera"} <= kinds
    params = gtsam.GaussNewtonParams()
    params.setMaxIterations(1)
    gtsam.GaussNewtonOptimizer(prob.graph, prob.values, params).optimize()


def test_uncalibrated_solve_static4(static4):
    """Cameras from the DUSt3R-like poses only: the world comes out metric (scale within 3 %),
    upright (gravity within 1°), cameras right (RRA@5° = 1), bodies near the truth."""
    res = solve(static4.session, config=_cfg())
    m = evaluate(res.estimate, static4.truth)
    assert m["rra_5"] == 1.0 and m["rot_err_deg"] < 1.0
    assert m["scale_err_pct"] < 3.0 and m["gravity_err_deg"] < 1.0 and m["floor_normal_err_deg"] < 1.0
    assert m["pa_mpjpe_mm"] < 10.0
    assert m["w_mpjpe_se3_mm"] < 60.0  # follows the scale: 3 % of the people's ~1.5 m from the cameras
    assert m["penetration_p95_mm"] < 10.0
    assert res.estimate.floor is not None
    assert set(res.estimate.info["source_scales"]) == {"dust3r"}


def test_uncalibrated_solve_moving_cameras():
    """ego4: head-mounted cameras from SLAM-like trajectories through their Sim(3) and the
    DUSt3R-like keyframes; the per-frame cameras come out within 10 cm (TE) and 3° (RRA@5°
    ≥ 0.9), the people within 60 mm (W-MPJPE, HSfM)."""
    scene = synth.generate("ego4", seed=0, frames=60)
    res = solve(scene.session, config=_cfg())
    m = evaluate(res.estimate, scene.truth)
    assert not res.estimate.camera_static.any()
    assert m["te_m"] < 0.10 and m["rra_5"] >= 0.9
    assert m["w_mpjpe_se3_mm"] < 60.0
    assert {f"slam/{c}" for c in scene.session.camera_names} <= set(res.estimate.info["source_scales"])
    # each worn camera's head-to-camera offset, estimated once, near the rig's true one
    offsets = res.estimate.info["head_camera"]
    assert set(offsets) == set(scene.session.camera_names)
    true = head_T_camera()
    for E in offsets.values():
        dR = E[:3, :3].T @ true[:3, :3]
        angle = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
        print(f"offset error {1000 * np.linalg.norm(E[:3, 3] - true[:3, 3]):.1f} mm, {angle:.2f} deg")
        assert np.linalg.norm(E[:3, 3] - true[:3, 3]) < 0.05 and angle < 5.0


def test_no_imu_falls_back_to_the_people_with_a_warning(static4):
    s = static4.session
    cams = tuple(dataclasses.replace(c, gravity=None, gravity_sigma=None) for c in s.cameras)
    s2 = dataclasses.replace(s, cameras=cams)
    with pytest.warns(UserWarning, match="no IMU gravity"):
        w = initialize_world(s2, MODEL)
    assert w.info["alignment"]["gravity_from"] != "imu"
    up_est, up_true = w.w_T_c[0, :, 2, :3], static4.truth.w_T_c[0, :, 2, :3]
    ang = np.degrees(np.arccos(np.clip(np.sum(up_est * up_true, axis=1), -1, 1)))
    assert np.all(ang < 5.0)   # the people's up: a few degrees


def test_no_imu_up_from_the_planted_feet_floor():
    """ego4 without IMU: the people's up is ~10° off from moving cameras; the floor of the
    planted feet (each keypoint at its own height, the balance cue where the feet do not span
    it) is the better up and the world is turned to it (floor normal = +z): within 2° of the
    truth after 60 frames, within 0.5° after 300."""
    for frames, tol in ((60, 2.0), (300, 0.5)):
        scene = synth.generate("ego4", seed=0, frames=frames)
        with pytest.warns(UserWarning, match="no IMU gravity"):
            w = initialize_world(scene.session, MODEL, use_imu=False)
        assert w.info["alignment"]["up_from"] == "floor"
        np.testing.assert_allclose(w.floor[0], [0.0, 0.0, 1.0], atol=1e-12)
        A = align_cameras(w.w_T_c, scene.truth.w_T_c, with_scale=True)
        up = A.R.T @ np.array([0.0, 0.0, 1.0])  # the truth's up in the estimate's world
        assert np.degrees(np.arccos(np.clip(up[2], -1, 1))) < tol


def test_empty_depth_and_no_floor_are_documented_fallbacks(static4):
    """Depth maps whose valid region is empty: no scene points (a warning), the metric scale
    from the bones; no contact probabilities either: no floor — the solve still runs and says
    so (``floor`` None)."""
    s = static4.session.subset(frames=np.arange(20))
    depth = tuple(dataclasses.replace(d, values=np.full_like(d.values, np.nan), conf=np.zeros_like(d.conf))
                  for d in s.depth)
    s2 = dataclasses.replace(s, depth=depth, contact=None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        w = initialize_world(s2, MODEL)
        res = solve(s2, config=_cfg())
    msgs = " ".join(str(c.message) for c in caught)
    assert "floor" in msgs
    assert w.scene is None and w.floor is None
    assert w.info["alignment"]["scale_from"] == "bones"
    assert res.estimate.floor is None


def test_short_trajectory_and_bad_contact_are_named_errors():
    scene = synth.generate("ego4", seed=1, frames=20)
    s = scene.session
    cam = s.cameras[0]
    poses = tuple(dataclasses.replace(p, w_T_c=p.w_T_c[:15]) if p.source == "slam" else p for p in cam.poses)
    with pytest.raises(InputError, match=r"cameras\[0\]\.poses\[1\]\.w_T_c: expected one pose per frame, 20×4×4, got 15×4×4"):
        dataclasses.replace(s, cameras=(dataclasses.replace(cam, poses=poses),) + s.cameras[1:])
    bad = np.array(s.contact)
    bad[0, 0, 0] = 1.5
    with pytest.raises(InputError, match="contact"):
        dataclasses.replace(s, contact=bad)

"""Seeded synthetic sessions with complete ground truth: the benchmark we judge ourselves by.

``generate(preset, seed, frames=None, **overrides)`` is fully determined by its arguments (same
arguments → byte-identical files). Presets (``PRESETS``):

========== ======= ======= ========================================================
preset     cameras people  setting
========== ======= ======= ========================================================
static4    4       1       static ring r 4–5 m, h 1.5–2.5 m, f≈1000 px, 1920×1080
static4-2p 4       2       the same, two people
ego4       4       4       each person wears a head-mounted camera that sees the others
mono       1       1       one static camera
crowd      6       3       six static cameras, three people
========== ======= ======= ========================================================

All: 30 fps, 300 frames, σ = 2 px keypoint noise, 10 % outliers, 5 % missed detections,
layout ``coco23``. Overrides: ``frames, fps, sigma_px, outlier_rate, miss_rate, distortion, slope,
layout, depth_grid``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.body.layouts import mirror_index
from trophies_graph.body.model import SMPL24_JOINTS
from trophies_graph.camera import Intrinsics
from trophies_graph.errors import InputError, check_name
from trophies_graph.estimate import Estimate, PersonTrack
from trophies_graph.session import Session
from trophies_graph.storage import load_npz, save_npz
from trophies_graph.synth import render
from trophies_graph.synth.frontends import build_session
from trophies_graph.synth.motion import Floor, synthesize
from trophies_graph.synth.scene import StaticScene, head_T_camera, ring_cameras


@dataclass(frozen=True)
class Preset:
    cameras: int
    people: int
    ego: bool = False
    frames: int = 300
    fps: float = 30.0
    sigma_px: float = 2.0
    outlier_rate: float = 0.10
    miss_rate: float = 0.05
    distortion: bool = False
    slope: float = 0.0
    layout: str = "coco23"
    depth_grid: tuple[int, int] = (48, 27)
    area_radius: float = 1.8


PRESETS: dict[str, Preset] = {
    "static4": Preset(cameras=4, people=1),
    "static4-2p": Preset(cameras=4, people=2),
    "ego4": Preset(cameras=4, people=4, ego=True, area_radius=3.0),
    "mono": Preset(cameras=1, people=1),
    "crowd": Preset(cameras=6, people=3, area_radius=2.2),
}

#: Foot joints whose contact with the floor is labelled (SMPL-24 names).
CONTACT_JOINTS = ("left_ankle", "right_ankle", "left_foot", "right_foot")
#: Layout keypoints that belong to each foot (for contact probabilities).
_FOOT_KEYPOINTS = {
    side: tuple(f"{side}_{n}" for n in ("ankle", "heel", "big_toe", "small_toe", "foot_index"))
    for side in ("left", "right")
}


@dataclass
class SyntheticScene:
    """A generated session, its ground truth, and the hidden truths of each front-end.

    ``extras`` holds arrays only the generator knows: ``uv_clean`` (C,T,H,K,2) noise-free pixels,
    ``visible`` and ``outlier`` (C,T,H,K), ``keypoints_world`` (H,T,K,3), ``scene_points`` (N,3),
    ``contact_keypoints`` (T,H,K), ``depth_scale`` (C,) per-view pointmap scales,
    ``metric_depth_scale`` (C,), ``dust3r_sim`` (7,) [s, rotvec, t] of the DUSt3R frame.
    """

    preset: str
    seed: int
    session: object
    truth: Estimate
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    def save(self, folder) -> Path:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        self.session.save(folder / "session")
        self.truth.save(folder / "truth.npz")
        meta = np.frombuffer(json.dumps({"preset": self.preset, "seed": self.seed}).encode(), np.uint8)
        save_npz(folder / "extras.npz", {**self.extras, "meta": meta})
        return folder

    @classmethod
    def load(cls, folder) -> "SyntheticScene":
        folder = Path(folder)
        extras = load_npz(folder / "extras.npz", "synthetic scene extras")
        meta = json.loads(bytes(extras.pop("meta")).decode())
        return cls(meta["preset"], meta["seed"], Session.load(folder / "session"),
                   Estimate.load(folder / "truth.npz"), extras)


class _Wanderer:
    """Waypoints of a walk that stays in a disc and never turns back by more than ``max_turn``."""

    def __init__(self, rng, start, heading, radius, step=(1.2, 2.2), max_turn=np.radians(100), ring=False):
        self.rng, self.pos, self.dir = rng, np.asarray(start, float), float(heading)
        self.radius, self.step, self.max_turn, self.ring = radius, step, max_turn, ring

    def next(self):
        for _ in range(200):
            d = self.dir + self.rng.uniform(-self.max_turn, self.max_turn)
            p = self.pos + self.rng.uniform(*self.step) * np.array([np.cos(d), np.sin(d)])
            r = np.linalg.norm(p)
            if r <= self.radius and (not self.ring or r >= 0.55 * self.radius):
                break
        else:  # boxed in: head for the centre (or across the ring)
            d = np.arctan2(-self.pos[1], -self.pos[0])
            p = self.pos + 0.5 * self.radius * np.array([np.cos(d), np.sin(d)])
        self.dir = float(np.arctan2(*(p - self.pos)[::-1]))
        self.pos = p
        return (float(p[0]), float(p[1]))

    def path(self, n):
        return [self.next() for _ in range(n)]


def _script(rng, start, heading, radius, duration):
    """A random action script: walks on curves, a stand, a squat, a jump, more walking; longer
    sessions (``duration`` s) continue with walks and pauses."""
    w = _Wanderer(rng, start, heading, radius)
    script = [
        ("walk", {"path": w.path(2), "speed": rng.uniform(0.9, 1.2)}),
        ("stand", {"duration": rng.uniform(0.4, 0.8)}),
        ("squat", {"duration": rng.uniform(1.6, 2.2), "depth": rng.uniform(0.25, 0.38)}),
        ("walk", {"path": w.path(2), "speed": rng.uniform(0.9, 1.2)}),
        ("jump", {"height": rng.uniform(0.1, 0.18)}),
        ("walk", {"path": w.path(3), "speed": rng.uniform(0.9, 1.2)}),
    ]
    return _extend(script, rng, w, duration, 11.0)


def _ego_script(rng, start, heading, radius, duration):
    """Walks around a ring of the capture area (people watch each other across it)."""
    w = _Wanderer(rng, start, heading, radius, ring=True)
    script = [
        ("walk", {"path": w.path(3), "speed": rng.uniform(0.8, 1.1)}),
        ("stand", {"duration": rng.uniform(0.5, 1.0)}),
        ("walk", {"path": w.path(3), "speed": rng.uniform(0.8, 1.1)}),
    ]
    return _extend(script, rng, w, duration, 10.0)


def _extend(script, rng, wanderer, duration, covered):
    """Append walks and pauses (≈ 4.5 s each pair) until the script covers ``duration`` s."""
    while covered < duration:
        script += [("walk", {"path": wanderer.path(2), "speed": rng.uniform(0.9, 1.2)}),
                   ("stand", {"duration": rng.uniform(0.4, 1.0)})]
        covered += 4.5
    return script


def contact_labels(joints, floor: Floor, fps, sole_points, height_tol=0.02, speed_tol=0.1):
    """Ground-truth contact of the foot joints, (T, J) bool.

    A foot is in contact in frame t when its lowest sole point (heel or toe keypoints,
    ``sole_points`` (2, T, P, 3) for left/right) is within ``height_tol`` m of the floor and its
    ankle moves slower than ``speed_tol`` m/s (central differences). Both joints of the foot
    (ankle and foot) get the label.
    """
    T, J, _ = joints.shape
    out = np.zeros((T, J), bool)
    idx = {n: i for i, n in enumerate(SMPL24_JOINTS)}
    n = floor.normal
    for k, side in enumerate(("left", "right")):
        h = (sole_points[k] @ n).min(axis=1)
        ankle = joints[:, idx[f"{side}_ankle"]]
        v = np.gradient(ankle, axis=0) * fps
        c = (h < height_tol) & (np.linalg.norm(v, axis=1) < speed_tol)
        out[:, idx[f"{side}_ankle"]] = c
        out[:, idx[f"{side}_foot"]] = c
    return out


def generate(preset: str, seed: int = 0, frames: int | None = None, **overrides) -> SyntheticScene:
    """Generate a synthetic scene; see the module docstring for presets and overrides."""
    check_name(preset, "synthetic preset", tuple(PRESETS))
    cfg = PRESETS[preset]
    unknown = set(overrides) - set(Preset.__dataclass_fields__)
    if unknown:
        raise InputError(f"unknown override(s) {sorted(unknown)}; available: {sorted(Preset.__dataclass_fields__)}")
    cfg = replace(cfg, **overrides, **({"frames": frames} if frames is not None else {}))
    if isinstance(cfg.frames, bool) or not isinstance(cfg.frames, (int, np.integer)) or cfg.frames < 3:
        raise InputError(f"frames: an integer ≥ 3, got {cfg.frames!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed: an integer ≥ 0, got {seed!r}")
    rng = np.random.default_rng([int(seed), sum(map(ord, preset))])
    T, fps, H, C = cfg.frames, cfg.fps, cfg.people, cfg.cameras
    model = BuiltinBody()
    floor = Floor(cfg.slope)
    scene = StaticScene.random(rng, floor)
    names = model.keypoints(cfg.layout).names
    K = len(names)
    sole_idx = {
        side: [names.index(f"{side}_{n}") for n in ("heel", "big_toe") if f"{side}_{n}" in names]
        for side in ("left", "right")
    }
    if not all(sole_idx.values()):
        raise InputError(f"layout {cfg.layout!r} has no heel/toe keypoints; contact labels need them")

    # ---------------------------------------------------------------- people
    people, kp_world, fk_all = [], np.zeros((H, T, K, 3)), []
    for h in range(H):
        betas = np.clip(rng.normal(0.0, 0.7, model.n_betas), -2.0, 2.0)
        a0 = 2 * np.pi * h / H + rng.uniform(-0.4, 0.4)
        start = cfg.area_radius * 0.6 * np.array([np.cos(a0), np.sin(a0)])
        heading = a0 + np.pi / 2 + rng.uniform(-0.5, 0.5)  # roughly tangential to start with
        script = (_ego_script if cfg.ego else _script)(rng, start, heading, cfg.area_radius, T / fps)
        w_T_root, theta, _ = synthesize(model, betas, script, T, fps, start_xy=start,
                                        start_heading=heading, floor=floor,
                                        seed=int(rng.integers(1 << 31)),
                                        look_at=(0.0, 0.0) if cfg.ego else None)
        fk = forward_kinematics(model, w_T_root, theta, betas, layout=cfg.layout)
        joints = forward_kinematics(model, w_T_root, theta, betas, layout="joints")
        kp_world[h] = fk.points
        sole = np.stack([fk.points[:, sole_idx[s]] for s in ("left", "right")])
        contact = contact_labels(joints.points, floor, fps, sole)
        people.append(PersonTrack(f"person{h}", model.name, w_T_root, theta, betas, joints.points,
                                  np.ones(T, bool), contact))
        fk_all.append(joints)

    # ---------------------------------------------------------------- cameras
    if cfg.ego:
        head = SMPL24_JOINTS.index("head")
        intr = [Intrinsics(600.0, 600.0, 640.0, 360.0, 1280, 720,
                           (-0.05, 0.01, 0, 0, 0) if cfg.distortion else (0.0,) * 5) for _ in range(C)]
        w_T_c = np.zeros((T, C, 4, 4))
        hTc = head_T_camera()
        for i in range(C):
            G = np.tile(np.eye(4), (T, 1, 1))
            G[:, :3, :3] = fk_all[i].rotations[:, head]
            G[:, :3, 3] = fk_all[i].joints[:, head]
            w_T_c[:, i] = G @ hTc
        static = np.zeros(C, bool)
        worn_by = [f"person{i}" for i in range(C)]
    else:
        intr, poses = ring_cameras(rng, C, distortion=cfg.distortion)
        w_T_c = np.repeat(poses[None], T, axis=0)
        static = np.ones(C, bool)
        worn_by = [None] * C

    # ---------------------------------------------------------------- keypoints
    uv_clean = np.full((C, T, H, K, 2), np.nan)
    visible = np.zeros((C, T, H, K), bool)
    for i in range(C):
        for h in range(H):
            if worn_by[i] == f"person{h}":
                continue  # a head-mounted camera does not see its wearer's keypoints
            for t in range(T):
                uv_clean[i, t, h], visible[i, t, h] = render.project_visible(intr[i], w_T_c[t, i], kp_world[h, t])
    sizes = [(c.width, c.height) for c in intr]
    uv, conf, outlier = render.render_keypoints(
        rng, uv_clean, visible, cfg.sigma_px, cfg.outlier_rate, cfg.miss_rate, list(mirror_index(cfg.layout)), sizes)

    truth = Estimate(tuple(f"cam{i}" for i in range(C)), w_T_c, static, people, np.arange(T) / fps,
                     floor.plane, np.array([0.0, 0.0, -1.0]))
    extras = {
        "uv_clean": uv_clean, "visible": visible, "outlier": outlier, "keypoints_world": kp_world,
        "scene_points": scene.sample_points(rng),
    }
    measurements = dict(uv=uv, conf=conf, intr=intr, static=static, worn_by=worn_by, cfg=cfg,
                        scene=scene, model=model, rng=rng, names=names)
    session = _session(truth, extras, measurements)
    return SyntheticScene(preset, int(seed), session, truth, extras)


def _session(truth, extras, m):
    """Build the Session (front-end view of the scene) and fill the front-end truths in extras."""
    return build_session(truth, extras, m)

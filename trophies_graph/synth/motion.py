"""Believable human motion for synthetic scenes: scripted walks, turns, squats, jumps, standing.

Motion is built the way an animator would, so that ground truth is physically consistent:
foot trajectories are laid down first (footprints planted on the floor during stance, smooth
swing arcs in between), the pelvis follows the path, and each leg is solved by exact two-bone
inverse kinematics so the ankle lands *exactly* on its planted position and the foot keeps its
planted orientation: planted feet do not slide at all. The upper body (spine lean, arm swing,
elbows, head) follows the gait phase.

Output per person: ``w_T_root`` (T, 4, 4) and ``theta`` (T, 69) for the SMPL-24 skeleton of any
:class:`~trophies_graph.body.BodyModel` (canonical frame +y up, +z forward, +x left). World z up,
floor ``z = 0`` (optionally a gentle slope ``z = slope · x``). Units metres, seconds, radians.
The motion is written for the T-pose rest of the built-in body (SMPL's); legs are solved on the
model's own skeleton, and the arm rotations are carried over to a model whose rest arms point
elsewhere (Anny's A-pose) by :func:`to_model_theta`, so every model strikes the same posture.

A script is a list of segments: ``("walk", {"path": [(x, y), ...], "speed": 1.1})``,
``("stand", {"duration": 1.0})``, ``("squat", {"duration": 2.0, "depth": 0.35})``,
``("jump", {"height": 0.15})``; a walk with a tight path is a turn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d, minimum_filter1d, uniform_filter1d
from scipy.spatial.transform import Rotation

from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.body.model import SMPL24_JOINTS, SMPL24_PARENTS, BodyModel, upright_rotation
from trophies_graph.errors import InputError

_J = {n: i for i, n in enumerate(SMPL24_JOINTS)}
_SIDES = ("left", "right")


def _rot_x(a):
    """Rotations about canonical +x (the body's left axis) by angles a (...,) → (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0] = 1.0
    R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2] = c, -s, s, c
    return R


def _rot_y(a):
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 1, 1] = 1.0
    R[..., 0, 0], R[..., 0, 2], R[..., 2, 0], R[..., 2, 2] = c, s, -s, c
    return R


def _rot_z(a):
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 2, 2] = 1.0
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
    return R


def _normalize(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _smoothstep(x):
    """C²-continuous ramp 0 → 1 on [0, 1] (zero velocity and acceleration at both ends)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def _bump(x):
    """C²-continuous bump on [0, 1]: 0 at both ends with zero slope and curvature, 1 at 0.5."""
    x = np.clip(x, 0.0, 1.0)
    return 64.0 * (x * (1.0 - x)) ** 3


def _angle_lerp(a, b, w):
    return a + w * np.angle(np.exp(1j * (b - a)))


@dataclass
class Floor:
    """The ground ``z = slope · x`` (slope 0 = level); unit normal pointing up."""

    slope: float = 0.0

    @property
    def normal(self) -> np.ndarray:
        return _normalize(np.array([-self.slope, 0.0, 1.0]))

    @property
    def plane(self) -> np.ndarray:
        """(4,) plane [n, d] with n·x + d = 0."""
        return np.array([*self.normal, 0.0])

    def height(self, xy) -> np.ndarray:
        return self.slope * np.asarray(xy)[..., 0]

    @property
    def rotation(self) -> np.ndarray:
        """World rotation taking +z to the floor normal (rotation about world y)."""
        a = np.arctan(self.slope)
        return np.array([[np.cos(a), 0.0, -np.sin(a)], [0.0, 1.0, 0.0], [np.sin(a), 0.0, np.cos(a)]])


@dataclass
class _Track:
    """Per-frame plan of one person before inverse kinematics (all arrays length T)."""

    pelvis_xy: np.ndarray      # (T, 2)
    heading: np.ndarray        # (T,)
    pelvis_drop: np.ndarray    # (T,) metres below the nominal standing height
    pelvis_lift: np.ndarray    # (T,) metres above (flight)
    lean: np.ndarray           # (T,) forward lean of the trunk (rad)
    foot_pos: np.ndarray       # (2, T, 3) ankle targets, left/right
    foot_yaw: np.ndarray       # (2, T)
    planted: np.ndarray        # (2, T) bool
    swing_phase: np.ndarray    # (T,) gait phase (rad) for arm swing, NaN when not walking
    arm_forward: np.ndarray    # (T,) extra shoulder flexion (squat, jump), rad


class _Planner:
    """Lays down footprints and pelvis motion segment by segment."""

    def __init__(self, body: "BodyGeometry", start_xy, start_heading, fps, floor: Floor):
        self.g, self.fps, self.floor = body, fps, floor
        self.xy = np.asarray(start_xy, dtype=float)
        self.heading = float(start_heading)
        self.rows: list[dict] = []
        left = self._normal(self.heading)
        self.feet = [self.xy + self.g.stance_half_width * left, self.xy - self.g.stance_half_width * left]
        self.feet_yaw = [self.heading, self.heading]

    @staticmethod
    def _normal(h):
        return np.array([-np.sin(h), np.cos(h)])

    def _emit(self, n, **kw):
        self.rows.append({"n": n, **kw})

    def _ankle(self, xy):
        xy = np.asarray(xy)
        return np.concatenate([xy, [self.floor.height(xy) + self.g.ankle_height]])

    # ---------------------------------------------------------------- segments
    def stand(self, duration):
        n = max(1, int(round(duration * self.fps)))
        self._still(n, drop=np.zeros(n), lift=np.zeros(n), lean=np.zeros(n), arms=np.zeros(n))

    def squat(self, duration, depth=0.35):
        n = max(2, int(round(duration * self.fps)))
        s = np.sin(np.pi * np.arange(n) / (n - 1)) ** 2
        self._still(n, drop=depth * s, lift=np.zeros(n), lean=0.5 * s, arms=1.1 * s)

    def jump(self, height=0.15, crouch=0.12):
        g = 9.81
        t_flight = 2.0 * np.sqrt(2.0 * height / g)
        n_prep, n_land = int(0.4 * self.fps), int(0.4 * self.fps)
        n_fl = max(2, int(round(t_flight * self.fps)))
        prep = crouch * np.sin(0.5 * np.pi * np.arange(n_prep) / n_prep) ** 2
        land = crouch * np.sin(0.5 * np.pi * (1.0 - np.arange(n_land) / n_land)) ** 2
        self._still(n_prep, drop=prep, lift=np.zeros(n_prep), lean=2.0 * prep, arms=-3.0 * prep)
        tt = (np.arange(n_fl) + 1.0) / (n_fl + 1.0) * t_flight
        # flight: pelvis follows a ballistic arc from the crouch; feet move rigidly with it
        z = np.maximum(0.5 * g * tt * (t_flight - tt), 0.0)
        self._emit(
            n_fl, kind="flight", xy=np.repeat(self.xy[None], n_fl, 0), heading=np.full(n_fl, self.heading),
            drop=crouch * (1.0 - np.sin(np.pi * tt / t_flight)), lift=z, lean=np.full(n_fl, 0.1),
            arms=np.full(n_fl, 0.8), feet=[np.array(f) for f in self.feet], feet_yaw=list(self.feet_yaw),
        )
        self._still(n_land, drop=land, lift=np.zeros(n_land), lean=2.0 * land, arms=0.5 * land / crouch)

    def walk(self, path, speed=1.1, cycle=1.05, step_width=None):
        pts = np.vstack([self.xy[None], np.asarray(path, dtype=float)])
        curve = _smooth_path(pts)
        seg = np.linalg.norm(np.diff(curve, axis=0), axis=1)
        s_cum = np.concatenate([[0.0], np.cumsum(seg)])
        length = s_cum[-1]
        if length < 0.2:
            raise InputError(f"walk segment too short ({length:.2f} m)")
        # speed profile with 0.6 s ease in/out
        ease = 0.6
        duration = length / speed + ease
        n = int(np.ceil(duration * self.fps))
        t = np.arange(n) / self.fps
        # s(t): accelerate over `ease`, cruise, decelerate; integral of a trapezoid-like profile
        v = speed * np.minimum(1.0, np.minimum(_smoothstep(t / ease) * 1.0, _smoothstep((duration - t) / ease)))
        s = np.concatenate([[0.0], np.cumsum(v[:-1]) / self.fps])
        s *= length / max(s[-1], 1e-9)
        xy = np.stack([np.interp(s, s_cum, curve[:, 0]), np.interp(s, s_cum, curve[:, 1])], 1)
        tang = np.gradient(xy, axis=0)
        moving = np.linalg.norm(tang, axis=1) > 1e-6
        heading = np.unwrap(np.arctan2(tang[:, 1], tang[:, 0]))
        if not moving.all():
            idx = np.flatnonzero(moving)
            heading = np.interp(np.arange(n), idx, heading[idx])
        heading += 2.0 * np.pi * np.round((self.heading - heading[0]) / (2.0 * np.pi))
        heading = gaussian_filter1d(heading, 0.15 * self.fps, mode="nearest")
        # blend the first frames from the current heading
        w = _smoothstep(np.arange(n) / max(1, int(0.3 * self.fps)))
        heading = _angle_lerp(np.full(n, self.heading), heading, w)

        width = self.g.stance_half_width if step_width is None else step_width
        n_cyc = max(1, int(np.round(duration / cycle)))
        cycle = duration / n_cyc
        fps = self.fps
        feet_xy = [np.repeat(self.feet[k][None], n, 0) for k in range(2)]
        feet_yaw = [np.full(n, self.feet_yaw[k]) for k in range(2)]
        planted = [np.ones(n, bool), np.ones(n, bool)]
        # swing windows: left in [c, c+0.4], right in [c+0.5, c+0.9] (fractions of a cycle)
        for k, offset in ((0, 0.0), (1, 0.5)):
            cur_xy, cur_yaw = self.feet[k].copy(), self.feet_yaw[k]
            side = 1.0 if k == 0 else -1.0
            starts = [(c + offset) * cycle for c in range(n_cyc)]
            for j, t0 in enumerate(starts):
                t1 = t0 + 0.4 * cycle
                last = j == len(starts) - 1
                t_land_ref = duration if last else min(duration, t1 + 0.3 * cycle)
                i_ref = min(n - 1, int(round(t_land_ref * fps)))
                tgt_xy = xy[i_ref] + side * width * self._normal(heading[i_ref])
                tgt_yaw = heading[i_ref]
                i0, i1 = int(round(t0 * fps)), min(n - 1, int(round(t1 * fps)))
                if i1 <= i0 + 1:
                    continue
                tau = (np.arange(i0, i1 + 1) - i0) / (i1 - i0)
                wgt = _smoothstep(tau)
                feet_xy[k][i0:i1 + 1] = cur_xy + wgt[:, None] * (tgt_xy - cur_xy)
                feet_yaw[k][i0:i1 + 1] = _angle_lerp(cur_yaw, tgt_yaw, wgt)
                planted[k][i0 + 1:i1] = False
                feet_xy[k][i1 + 1:] = tgt_xy
                feet_yaw[k][i1 + 1:] = tgt_yaw
                cur_xy, cur_yaw = tgt_xy, tgt_yaw
            self.feet[k], self.feet_yaw[k] = cur_xy, cur_yaw
        lift = np.zeros((2, n))
        for k in range(2):
            # lift arcs over each swing run
            sw = ~planted[k]
            idx = np.flatnonzero(np.diff(np.concatenate([[0], sw.astype(int), [0]])))
            for a, b in zip(idx[::2], idx[1::2]):
                m = b - a + 2
                lift[k, a - 1:b + 1] = self.g.step_height * _bump(np.arange(m) / (m - 1))
        phase = 2.0 * np.pi * t / cycle
        self._emit(
            n, kind="walk", xy=xy, heading=heading, drop=np.full(n, 0.02), lift=np.zeros(n),
            lean=np.full(n, 0.05), arms=np.zeros(n), feet_xy=feet_xy, feet_yaw=feet_yaw,
            feet_lift=lift, planted=planted, phase=phase,
        )
        self.xy, self.heading = xy[-1].copy(), float(heading[-1])

    def _still(self, n, drop, lift, lean, arms):
        self._emit(
            n, kind="still", xy=np.repeat(self.xy[None], n, 0), heading=np.full(n, self.heading),
            drop=drop, lift=lift, lean=lean, arms=arms,
            feet=[np.array(f) for f in self.feet], feet_yaw=list(self.feet_yaw),
        )

    # ---------------------------------------------------------------- assemble
    def track(self, n_frames) -> _Track:
        rows, T = self.rows, sum(r["n"] for r in self.rows)
        if T < n_frames:  # pad with standing
            self.stand((n_frames - T) / self.fps + 1e-9)
            rows = self.rows
        pelvis_xy, heading, drop, lift, lean, arms, phase = [], [], [], [], [], [], []
        foot_pos = [[], []]
        foot_yaw = [[], []]
        planted = [[], []]
        for r in rows:
            n = r["n"]
            pelvis_xy.append(r["xy"])
            heading.append(r["heading"])
            drop.append(r["drop"])
            lift.append(r["lift"])
            lean.append(r["lean"])
            arms.append(r["arms"])
            phase.append(r.get("phase", np.full(n, np.nan)))
            for k in range(2):
                if r["kind"] == "walk":
                    xy = r["feet_xy"][k]
                    z = self.floor.height(xy) + self.g.ankle_height + r["feet_lift"][k]
                    foot_pos[k].append(np.column_stack([xy, z]))
                    foot_yaw[k].append(r["feet_yaw"][k])
                    planted[k].append(r["planted"][k])
                else:
                    base = self._ankle(r["feet"][k])
                    foot_pos[k].append(np.repeat(base[None], n, 0))  # flight lift added later
                    foot_yaw[k].append(np.full(n, r["feet_yaw"][k]))
                    planted[k].append(np.full(n, True))
        cat = lambda xs: np.concatenate(xs)[:n_frames]  # noqa: E731
        return _Track(
            cat(pelvis_xy), np.unwrap(cat(heading)), cat(drop), cat(lift), cat(lean),
            np.stack([cat(foot_pos[0]), cat(foot_pos[1])]), np.stack([cat(foot_yaw[0]), cat(foot_yaw[1])]),
            np.stack([cat(planted[0]), cat(planted[1])]), cat(phase), cat(arms),
        )


def _smooth_path(pts, samples_per_m=50):
    """Catmull-Rom through the waypoints (first and last kept), densely sampled."""
    pts = np.asarray(pts, dtype=float)
    if len(pts) == 2:
        n = max(2, int(np.linalg.norm(pts[1] - pts[0]) * samples_per_m))
        return pts[0] + np.linspace(0, 1, n)[:, None] * (pts[1] - pts[0])
    P = np.vstack([2 * pts[0] - pts[1], pts, 2 * pts[-1] - pts[-2]])
    out = []
    for i in range(1, len(P) - 2):
        p0, p1, p2, p3 = P[i - 1], P[i], P[i + 1], P[i + 2]
        n = max(2, int(np.linalg.norm(p2 - p1) * samples_per_m))
        u = np.linspace(0, 1, n, endpoint=False)[:, None]
        out.append(0.5 * ((2 * p1) + (-p0 + p2) * u + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u**2
                          + (-p0 + 3 * p1 - 3 * p2 + p3) * u**3))
    out.append(pts[-1][None])
    return np.vstack(out)


@dataclass
class BodyGeometry:
    """What the motion synthesis needs from a body's rest skeleton (canonical frame)."""

    joints: np.ndarray          # (24, 3) rest joints, root at origin
    ankle_height: float         # ankle joint above the sole, m
    pelvis_height: float        # pelvis above the sole standing straight, m
    leg_reach: tuple[float, float]  # max hip-to-ankle distance per side (slightly bent), m
    stance_half_width: float
    step_height: float = 0.09

    @classmethod
    def of(cls, model: BodyModel, betas) -> "BodyGeometry":
        J, _ = model.rest_joints(betas)
        fk = forward_kinematics(model, np.eye(4)[None], np.zeros((1, 69)), betas, layout="coco23")
        names = model.keypoints("coco23").names
        sole = [names.index(n) for n in ("left_heel", "right_heel", "left_big_toe", "right_big_toe")]
        sole_y = fk.points[0, sole, 1].min()
        ankle_h = float(J[_J["left_ankle"], 1] - sole_y)
        reach = []
        for side in _SIDES:
            l1 = np.linalg.norm(J[_J[f"{side}_knee"]] - J[_J[f"{side}_hip"]])
            l2 = np.linalg.norm(J[_J[f"{side}_ankle"]] - J[_J[f"{side}_knee"]])
            reach.append(float(0.985 * (l1 + l2)))
        half_w = float(abs(J[_J["left_hip"], 0] - J[_J["right_hip"], 0]) / 2.0)
        return cls(J, ankle_h, float(-sole_y), (reach[0], reach[1]), half_w)


def _leg_ik(g: BodyGeometry, side: str, R_pelvis, hip_w, ankle_w, R_foot):
    """Exact two-bone IK of one leg for T frames.

    Solves knee flexion φ (about the thigh's +x axis) with |u1 + R_x(φ) u2| = |A − H| in closed
    form, then the hip's world rotation R_h mapping w = u1 + R_x(φ) u2 onto A − H with the knee
    axis as close as possible to the foot's left axis, and the ankle rotation that gives the foot
    its world orientation R_foot. Returns local rotations (hip, knee, ankle), each (T, 3, 3).
    """
    J = g.joints
    u1 = J[_J[f"{side}_knee"]] - J[_J[f"{side}_hip"]]
    u2 = J[_J[f"{side}_ankle"]] - J[_J[f"{side}_knee"]]
    D = ankle_w - hip_w
    d = np.linalg.norm(D, axis=1)
    l1, l2 = np.linalg.norm(u1), np.linalg.norm(u2)
    a = u1[0] * u2[0]
    b = u1[1] * u2[1] + u1[2] * u2[2]
    c = u1[2] * u2[1] - u1[1] * u2[2]
    m = 0.5 * (d**2 - l1**2 - l2**2)
    r, delta = np.hypot(b, c), np.arctan2(c, b)
    cosarg = (m - a) / r
    if np.any(cosarg > 1.0 + 1e-9) or np.any(cosarg < -1.0):
        raise InputError("leg IK: target out of reach (motion plan error)")
    phi = delta + np.arccos(np.clip(cosarg, -1.0, 1.0))
    Rk = _rot_x(phi)
    w = u1 + np.einsum("tij,j->ti", Rk, u2)
    x_t = R_foot[:, :, 0]
    a1 = _normalize(w)
    a2 = _normalize(np.array([1.0, 0.0, 0.0]) - a1[:, [0]] * a1)  # thigh knee axis ⟂ w
    a3 = np.cross(a1, a2)
    b1 = _normalize(D)
    b2 = _normalize(x_t - np.sum(x_t * b1, axis=1, keepdims=True) * b1)
    b3 = np.cross(b1, b2)
    A = np.stack([a1, a2, a3], axis=2)
    B = np.stack([b1, b2, b3], axis=2)
    R_h = B @ np.transpose(A, (0, 2, 1))
    hip_local = np.transpose(R_pelvis, (0, 2, 1)) @ R_h
    ankle_local = np.transpose(R_h @ Rk, (0, 2, 1)) @ R_foot
    return hip_local, Rk, ankle_local


def synthesize(model: BodyModel, betas, script, n_frames, fps=30.0, start_xy=(0.0, 0.0),
               start_heading=0.0, floor: Floor | None = None, seed=0, look_at=None):
    """Root poses (T, 4, 4) and joint rotations (T, 69) of one person following ``script``.

    ``look_at`` (x, y): the person turns trunk, neck and head (up to ±70° in all) to look at
    that world point, as people do when they watch others. Also returns the per-frame
    ``planted`` (2, T) plan of the left/right foot.
    """
    floor = floor or Floor()
    rng = np.random.default_rng(seed)
    g = BodyGeometry.of(model, betas)
    plan = _Planner(g, start_xy, start_heading, fps, floor)
    for kind, params in script:
        if kind not in ("walk", "stand", "squat", "jump"):
            raise InputError(f"unknown motion segment {kind!r}; available: walk, stand, squat, jump")
        getattr(plan, kind)(**params)
    tr = plan.track(n_frames)
    T = n_frames
    # jumps: smooth the ballistic lift (push-off and landing take time) and carry the feet with it
    tr.pelvis_lift = gaussian_filter1d(tr.pelvis_lift, 0.05 * fps, mode="nearest")
    airborne = tr.pelvis_lift > 1e-4
    tr.foot_pos[:, :, 2] += np.where(airborne, tr.pelvis_lift, 0.0)[None]
    tr.planted &= ~airborne[None]
    sig = 0.12 * fps
    lean = gaussian_filter1d(tr.lean, sig, mode="nearest")
    arms = gaussian_filter1d(tr.arm_forward, sig, mode="nearest")
    heading = tr.heading
    drop = gaussian_filter1d(tr.pelvis_drop, 0.05 * fps, mode="nearest")
    # gait bob and sway while walking
    walking = np.isfinite(tr.swing_phase)
    ph = np.where(walking, tr.swing_phase, 0.0)
    wgt = gaussian_filter1d(walking.astype(float), sig, mode="nearest")
    bob = 0.015 * wgt * (1.0 - np.cos(2.0 * ph))
    R_pelvis = np.stack([upright_rotation(h) for h in heading]) @ _rot_x(0.4 * lean) @ _rot_y(0.08 * wgt * np.sin(ph))

    def pelvis_pos(h_drop):
        z = floor.height(tr.pelvis_xy) + g.pelvis_height - h_drop - bob + tr.pelvis_lift
        return np.column_stack([tr.pelvis_xy, z])

    R_foot = np.stack([
        np.stack([floor.rotation @ upright_rotation(y) for y in tr.foot_yaw[k]]) for k in range(2)
    ])
    # lower the pelvis where a leg would have to over-stretch; the envelope keeps reach exact
    need = drop.copy()
    for k, side in enumerate(_SIDES):
        P = pelvis_pos(np.zeros(T))
        H = P + np.einsum("tij,j->ti", R_pelvis, g.joints[_J[f"{side}_hip"]])
        Dxy = tr.foot_pos[k, :, :2] - H[:, :2]
        rr = g.leg_reach[k] ** 2 - np.sum(Dxy**2, axis=1)
        if np.any(rr <= 0):
            raise InputError("motion plan: a foot target is farther than the leg's reach")
        max_z_gap = np.sqrt(rr)
        gap = H[:, 2] - tr.foot_pos[k, :, 2]
        need = np.maximum(need, gap - max_z_gap + 0.015)  # 1.5 cm short of a locked knee
    # smooth upper envelope: a max filter of width w, then three box filters of width w/6
    # (support w/2 in all), so the result is C² and never below `need`
    win = 6 * max(1, int(0.1 * fps)) + 1
    env = _maximum_filter(need, win)
    for _ in range(3):
        env = uniform_filter1d(env, (win - 1) // 6, mode="nearest")
    need = env
    P = pelvis_pos(need)
    theta = np.zeros((T, 23, 3))
    for k, side in enumerate(_SIDES):
        H = P + np.einsum("tij,j->ti", R_pelvis, g.joints[_J[f"{side}_hip"]])
        hip, knee, ankle = _leg_ik(g, side, R_pelvis, H, tr.foot_pos[k], R_foot[k])
        theta[:, _J[f"{side}_hip"] - 1] = log_so3(hip)
        theta[:, _J[f"{side}_knee"] - 1] = log_so3(knee)
        theta[:, _J[f"{side}_ankle"] - 1] = log_so3(ankle)
    # trunk: counter the pelvis lean partly, arms swing against the legs, head looks ahead
    swing = 0.35 * wgt * np.sin(ph)
    spine = _rot_x(0.2 * lean) @ _rot_y(-0.1 * wgt * np.sin(ph))
    yaw = np.zeros(T)
    if look_at is not None:
        d = np.asarray(look_at, dtype=float)[None] - P[:, :2]
        yaw = np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - heading)))
        yaw = gaussian_filter1d(np.clip(yaw, -1.2, 1.2), 0.3 * fps, mode="nearest")
    for name in ("spine1", "spine2"):
        theta[:, _J[name] - 1] = log_so3(spine)
    theta[:, _J["spine3"] - 1] = log_so3(spine @ _rot_y(0.3 * yaw))
    theta[:, _J["neck"] - 1] = log_so3(_rot_x(-0.5 * lean) @ _rot_y(0.4 * yaw))
    theta[:, _J["head"] - 1] = log_so3(_rot_x(-0.4 * lean) @ _rot_y(0.3 * yaw))
    jitter = rng.normal(0.0, 0.05, 4)
    for sgn, side, sw in ((1.0, "left", swing), (-1.0, "right", -swing)):
        lower = _rot_z(-sgn * (1.25 + jitter[0]))
        flex = _rot_x(-(sw + arms))  # negative about +x raises the arm forward
        theta[:, _J[f"{side}_shoulder"] - 1] = log_so3(flex @ lower)
        elbow = 0.35 + 0.8 * np.clip(arms, 0, None) + 0.15 * wgt * (1 + np.sin(ph))
        theta[:, _J[f"{side}_elbow"] - 1] = log_so3(_rot_y(-sgn * elbow))  # forearm forward
    w_T_root = np.tile(np.eye(4), (T, 1, 1))
    w_T_root[:, :3, :3] = R_pelvis
    w_T_root[:, :3, 3] = P
    theta = to_model_theta(theta.reshape(T, 69), arm_rest_alignment(model, betas))
    return w_T_root, theta, tr.planted


#: Arm joints whose rest bone direction differs between models (Anny's A-pose against the
#: T-pose): joint → the child joint its bone points to.
ARM_BONES: dict[str, str] = {
    f"{side}_{a}": f"{side}_{b}" for side in _SIDES
    for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("wrist", "hand"))
}


def _min_rotation(a, b) -> np.ndarray:
    """The smallest rotation (3×3) taking direction ``a`` onto direction ``b``."""
    a, b = _normalize(np.asarray(a, float)), _normalize(np.asarray(b, float))
    axis = np.cross(a, b)
    ang = np.arctan2(np.linalg.norm(axis), a @ b)
    if ang < 1e-9:
        return np.eye(3)
    if np.pi - ang < 1e-9:  # opposite: any perpendicular axis
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    return Rotation.from_rotvec(_normalize(axis) * ang).as_matrix()


def arm_rest_alignment(model: BodyModel, betas) -> np.ndarray:
    """(24, 3, 3) per joint j the rest rotation A_j taking ``model``'s rest bone of j onto the
    built-in body's T-pose bone (the convention the motion is written in; SMPL's rest pose).

    Only the arm joints of :data:`ARM_BONES` get a rotation (Anny rests in an A-pose: its upper
    arms hang ≈ 46° lower); every other A_j is the identity, and all are exactly the identity
    for a model whose rest arms point like the built-in body's (the built-in body itself, any β).
    """
    J, _ = model.rest_joints(betas)
    ref = _reference_rest_joints(BuiltinBody)
    A = np.tile(np.eye(3), (len(SMPL24_JOINTS), 1, 1))
    for joint, child in ARM_BONES.items():
        j, c = _J[joint], _J[child]
        A[j] = _min_rotation(J[c] - J[j], ref[c] - ref[j])
    return A


_REF_CACHE: dict = {}


def _reference_rest_joints(cls) -> np.ndarray:
    if cls not in _REF_CACHE:
        m = cls()
        _REF_CACHE[cls] = m.rest_joints(np.zeros(m.n_betas))[0]
    return _REF_CACHE[cls]


def to_model_theta(theta_ref, A) -> np.ndarray:
    """θ (…, 69) of a model with rest alignment ``A`` (:func:`arm_rest_alignment`) that poses
    its bones like ``theta_ref`` (…, 69) poses the reference T-pose body.

    With G_j the world rotation of joint j, the model's joint frame is G_j·A_j (its rest bone
    then points where the reference bone points), so R_j = A_parentᵀ · R_ref,j · A_j.
    """
    return _conjugate(theta_ref, A, inverse=False)


def to_reference_theta(theta, A) -> np.ndarray:
    """Inverse of :func:`to_model_theta`: R_ref,j = A_parent · R_j · A_jᵀ."""
    return _conjugate(theta, A, inverse=True)


def _conjugate(theta, A, inverse: bool) -> np.ndarray:
    theta = np.asarray(theta, dtype=float)
    moved = [j for j in range(1, len(SMPL24_JOINTS))
             if not (np.array_equal(A[j], np.eye(3)) and np.array_equal(A[SMPL24_PARENTS[j]], np.eye(3)))]
    if not moved:
        return theta.copy()
    out = theta.reshape(theta.shape[:-1] + (23, 3)).copy()
    for j in moved:
        Ap, Aj = A[SMPL24_PARENTS[j]], A[j]
        R = Rotation.from_rotvec(out[..., j - 1, :].reshape(-1, 3)).as_matrix()
        R = Ap @ R @ Aj.T if inverse else Ap.T @ R @ Aj
        out[..., j - 1, :] = log_so3(R).reshape(out.shape[:-2] + (3,))
    return out.reshape(theta.shape)


def log_so3(R):
    """Axis-angle (..., 3) of rotation matrices (..., 3, 3)."""
    R = np.asarray(R)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))


def _maximum_filter(x, win):
    return -minimum_filter1d(-x, win, mode="nearest")

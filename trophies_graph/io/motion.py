"""What every export needs of an estimate, computed once: posed people, frame rate, checks.

:func:`prepare_people` turns each :class:`~trophies_graph.estimate.PersonTrack` into a
:class:`PersonMotion`: the body model it was estimated with, the posed world joints and joint
rotations (forward kinematics of ``trophies_graph.body.kinematics``), the session layout's
keypoints, the rest skeleton J(β) in the canonical frame (+y up, +z forward, +x left, root at the
origin) and its colour. Shapes: T frames, J joints, K keypoints; world z up, metres.

Checks (each an :class:`InputError` naming what disagrees):

- :func:`check_session_matches`: an estimate and a session belong together when they have the
  same cameras (names, order, static flags), the same people and the same frames (count, and
  times within 1 µs when the session has times);
- :func:`resolve_model`: the model given (or the one named in the estimate) is the one the person
  was estimated with, and its forward kinematics reproduces the estimate's joints within 1 mm;
- :func:`frame_rate`: the frames are evenly spaced (every interval within 25 % of the median),
  as the fixed-rate formats (TRC, C3D, BVH, video) require.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from trophies_graph.body import load_model
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.body.layouts import JOINTS_LAYOUT
from trophies_graph.body.model import BodyModel
from trophies_graph.camera import project
from trophies_graph.errors import InputError
from trophies_graph.io.colors import person_color

__all__ = ["PersonMotion", "check_session_matches", "file_stems", "frame_rate", "prepare_people", "project_track",
           "resolve_model", "JOINT_TOLERANCE_M"]

#: Largest difference (m) between the estimate's joints and the model's FK accepted as "the same model".
JOINT_TOLERANCE_M = 1e-3
_BUILTIN_NAMES = ("builtin", "anny")


@dataclass
class PersonMotion:
    """One person, posed for every frame (see the module docstring for frames and units).

    ``joints`` (T,J,3) and ``rotations`` (T,J,3,3): world joint centres and joint-frame rotations;
    ``keypoints`` (T,K,3) of ``layout`` (names ``keypoint_names``); ``rest_joints`` (J,3) J(β) in
    the canonical frame; ``present`` (T,) frames where the person is estimated; ``stem`` a
    file-name-safe form of ``person_id``; ``index`` the person's position in the estimate.
    """

    person_id: str
    index: int
    stem: str
    model: BodyModel
    betas: np.ndarray
    w_T_root: np.ndarray
    theta: np.ndarray
    present: np.ndarray
    joints: np.ndarray
    rotations: np.ndarray
    keypoints: np.ndarray
    keypoint_names: tuple[str, ...]
    layout: str
    rest_joints: np.ndarray
    color: tuple[int, int, int]

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.model.joint_names)

    @property
    def parents(self) -> np.ndarray:
        return np.asarray(self.model.parents, dtype=np.int64)

    @property
    def n_frames(self) -> int:
        return len(self.w_T_root)

    def held_frames(self) -> np.ndarray:
        """(T,) for each frame the nearest present frame (itself when present): formats that
        cannot mark a frame as missing (BVH, glTF animation) hold the nearest estimated pose."""
        idx = np.flatnonzero(self.present)
        if idx.size == 0:
            raise InputError(f"person {self.person_id}: not present in any frame")
        t = np.arange(self.n_frames)
        pos = np.clip(np.searchsorted(idx, t), 0, len(idx) - 1)
        prev = idx[np.clip(pos - 1, 0, len(idx) - 1)]
        nxt = idx[pos]
        return np.where(np.abs(t - prev) <= np.abs(nxt - t), prev, nxt)


def check_session_matches(estimate, session) -> None:
    """Raise :class:`InputError` unless ``estimate`` and ``session`` have the same cameras, people
    and frames (see the module docstring)."""
    if tuple(estimate.camera_names) != tuple(session.camera_names):
        raise InputError(f"estimate and session do not belong together: cameras {list(estimate.camera_names)} "
                         f"in the estimate, {list(session.camera_names)} in the session")
    if not np.array_equal(np.asarray(estimate.camera_static, bool), np.asarray(session.static, bool)):
        raise InputError(f"estimate and session do not belong together: static cameras "
                         f"{np.asarray(estimate.camera_static, bool).tolist()} in the estimate, "
                         f"{np.asarray(session.static, bool).tolist()} in the session")
    est_people = [p.person_id for p in estimate.people]
    if sorted(est_people) != sorted(session.people):
        raise InputError(f"estimate and session do not belong together: people {est_people} in the estimate, "
                         f"{list(session.people)} in the session")
    if estimate.n_frames != session.n_frames:
        raise InputError(f"estimate and session do not belong together: {estimate.n_frames} frames in the "
                         f"estimate, {session.n_frames} in the session")
    if session.times is not None:
        diff = np.abs(np.asarray(estimate.times) - np.asarray(session.times))
        if (diff > 1e-6).any():
            t = int(np.argmax(diff > 1e-6))
            raise InputError(f"estimate and session do not belong together: frame {t} is at "
                             f"{float(estimate.times[t])!r} s in the estimate, {float(session.times[t])!r} s "
                             "in the session")


def frame_rate(times, fallback: float = 30.0) -> float:
    """Frames per second of evenly spaced ``times`` (s): 1 / median interval; ``fallback`` for
    a single frame. Raises :class:`InputError` when an interval is off the median by > 25 %."""
    t = np.asarray(times, dtype=np.float64)
    if len(t) < 2:
        return float(fallback)
    dt = np.diff(t)
    med = float(np.median(dt))
    if not med > 0:
        raise InputError(f"estimate times: not increasing (median interval {med} s)")
    bad = np.abs(dt - med) > 0.25 * med
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(f"estimate times: frames are not evenly spaced (frames {k}→{k + 1}: {dt[k]:.4g} s, median "
                         f"{med:.4g} s); TRC, C3D, BVH and video need one fixed frame rate")
    return 1.0 / med


def resolve_model(person, model=None, cache: dict | None = None) -> BodyModel:
    """The :class:`BodyModel` ``person`` (a PersonTrack) was estimated with.

    ``model``: None (load the model named in the estimate: ``builtin`` or ``anny``; a SMPL file
    must be given), a name / path for :func:`trophies_graph.body.load_model`, or a BodyModel.
    Raises :class:`InputError` when the names differ or when the model's forward kinematics does
    not reproduce the estimate's joints within :data:`JOINT_TOLERANCE_M`.
    """
    cache = {} if cache is None else cache
    if model is None:
        if person.model not in _BUILTIN_NAMES:
            raise InputError(f"person {person.person_id} was estimated with body model {person.model!r}: pass that "
                             "model file (--model PATH)")
        model = person.model
    if isinstance(model, str):
        if model not in cache:
            cache[model] = load_model(model)
        model = cache[model]
    if not isinstance(model, BodyModel):
        raise InputError(f"model: expected a body model name, path or BodyModel, got {type(model).__name__}")
    if model.name != person.model:
        raise InputError(f"person {person.person_id} was estimated with body model {person.model!r}, not "
                         f"{model.name!r}: pass the model it was estimated with")
    if len(person.betas) != model.n_betas or person.theta.shape[1] != 3 * (model.n_joints - 1):
        raise InputError(f"person {person.person_id}: {len(person.betas)} shape parameters and {person.theta.shape[1]} "
                         f"pose entries, model {model.name!r} has {model.n_betas} and {3 * (model.n_joints - 1)}")
    return model


def file_stems(person_ids) -> list[str]:
    """File-name-safe, distinct forms of ``person_ids`` (characters outside [A-Za-z0-9_.-] → _)."""
    used: set = set()
    out = []
    for pid in person_ids:
        s = re.sub(r"[^A-Za-z0-9_.-]", "_", str(pid)).strip(".") or "person"
        base, n = s, 1
        while s in used:
            n += 1
            s = f"{base}_{n}"
        used.add(s)
        out.append(s)
    return out


def prepare_people(estimate, session=None, model=None) -> list[PersonMotion]:
    """One :class:`PersonMotion` per person of ``estimate`` (keypoints in ``session``'s layout,
    the model's joints without a session or for the ``joints`` layout); checks as in
    :func:`resolve_model`."""
    cache: dict = {}
    stems = file_stems([p.person_id for p in estimate.people])
    out = []
    for h, p in enumerate(estimate.people):
        m = resolve_model(p, model, cache)
        fk = forward_kinematics(m, p.w_T_root, p.theta, p.betas)
        pres = np.asarray(p.present, bool)
        if p.joints.shape != fk.joints.shape:
            worst = np.inf
        elif pres.any():
            worst = float(np.linalg.norm(fk.joints[pres] - p.joints[pres], axis=-1).max())
        else:  # never present: nothing to compare (and nothing per person will be written)
            worst = 0.0
        if worst > JOINT_TOLERANCE_M:
            raise InputError(f"person {p.person_id}: body model {m.name!r} does not reproduce the estimate's joints "
                             f"(largest difference {1e3 * worst:.1f} mm; joints {p.joints.shape}, model "
                             f"{fk.joints.shape}): was the estimate made with another model or shape?")
        layout = JOINTS_LAYOUT if session is None else session.layout
        if layout == JOINTS_LAYOUT:
            kp, names = fk.joints, tuple(m.joint_names)
        elif p.keypoints is not None and p.keypoints.shape[1] == session.n_keypoints:
            kp, names = p.keypoints, tuple(session.keypoint_names)  # the estimate's own (offsets, displacements)
        else:
            kfk = forward_kinematics(m, p.w_T_root, p.theta, p.betas, layout=layout)
            kp, names = kfk.points, tuple(session.keypoint_names)
        rest, _ = m.rest_joints(p.betas)
        out.append(PersonMotion(
            p.person_id, h, stems[h], m, np.asarray(p.betas, float), p.w_T_root, p.theta, pres,
            fk.joints, fk.rotations, kp, names, layout, np.asarray(rest, float), person_color(h)))
    return out


def project_track(intrinsics, w_T_c, points) -> tuple[np.ndarray, np.ndarray]:
    """Project ``points`` (T,N,3) world m into one camera with poses ``w_T_c`` (T,4,4)
    (:func:`trophies_graph.camera.project`, distortion included) → uv (T,N,2) px, valid (T,N)
    (in front of the camera). A camera whose pose never changes is projected in one call."""
    P = np.asarray(points, dtype=np.float64)
    C = np.asarray(w_T_c, dtype=np.float64)
    T, N, _ = P.shape
    if T and np.array_equal(C, np.broadcast_to(C[:1], C.shape)):
        pr = project(intrinsics, C[0], P.reshape(-1, 3))
        return pr.uv.reshape(T, N, 2), pr.valid.reshape(T, N)
    uv, valid = np.empty((T, N, 2)), np.empty((T, N), dtype=bool)
    for t in range(T):
        pr = project(intrinsics, C[t], P[t])
        uv[t], valid[t] = pr.uv, pr.valid
    return uv, valid

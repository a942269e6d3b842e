"""Shared inputs of the export and viewer tests: a small synthetic take and readers' helpers.

``scene()`` is generated once per process: ``static4`` seed 0, 24 frames (4 cameras, 1 person),
its ground truth as the estimate (with the scene's points, 1σ covariances of the joints and camera
centres so the uncertainty outputs have something to show), and its session.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

FRAMES = 24


@functools.lru_cache(maxsize=1)
def _scene():
    from trophies_graph import synth

    return synth.generate("static4", seed=0, frames=FRAMES)


def scene():
    """(estimate, session) — the estimate is a fresh copy (tests may change it)."""
    s = _scene()
    est = copy_estimate(s.truth)
    est.info["scene_points"] = s.extras["scene_points"].copy()
    T, J = est.n_frames, est.people[0].joints.shape[1]
    rng = np.random.default_rng(3)
    A = rng.normal(size=(T, J, 3, 3)) * 0.01
    est.covariances["person0/points"] = A @ np.swapaxes(A, -1, -2) + 1e-5 * np.eye(3)
    B = rng.normal(size=(len(est.camera_names), 3, 3)) * 0.02
    est.covariances["camera_center"] = B @ np.swapaxes(B, -1, -2) + 1e-5 * np.eye(3)
    return est, s.session


def copy_estimate(est, **changes):
    """A deep copy of ``est`` (arrays copied), with dataclass fields replaced by ``changes``."""
    from trophies_graph.estimate import Estimate, PersonTrack

    people = [PersonTrack(p.person_id, p.model, p.w_T_root.copy(), p.theta.copy(), p.betas.copy(), p.joints.copy(),
                          p.present.copy(), None if p.contact is None else p.contact.copy()) for p in est.people]
    base = Estimate(tuple(est.camera_names), est.w_T_c.copy(), est.camera_static.copy(), people, est.times.copy(),
                    None if est.floor is None else est.floor.copy(), est.gravity.copy(),
                    {k: v.copy() for k, v in est.covariances.items()}, dict(est.info))
    return dataclasses.replace(base, **changes) if changes else base


def subset(est, session, frames=None, cameras=None):
    """The estimate and session restricted to ``frames`` (indices) and ``cameras`` (names)."""
    s = session.subset(frames=frames, cameras=cameras)
    fi = np.arange(est.n_frames) if frames is None else np.asarray(list(frames))
    ci = [list(est.camera_names).index(c) for c in (cameras or est.camera_names)]
    from trophies_graph.estimate import Estimate, PersonTrack

    people = [PersonTrack(p.person_id, p.model, p.w_T_root[fi], p.theta[fi], p.betas, p.joints[fi], p.present[fi])
              for p in est.people]
    e = Estimate(tuple(est.camera_names[i] for i in ci), est.w_T_c[fi][:, ci], est.camera_static[ci], people,
                 est.times[fi], est.floor, est.gravity, {}, dict(est.info))
    return e, s


def gltf_accessor(gltf, index: int) -> np.ndarray:
    """The data of accessor ``index`` of a pygltflib GLB (its binary chunk), shape (count, n)."""
    a = gltf.accessors[index]
    v = gltf.bufferViews[a.bufferView]
    dt = {5126: np.float32, 5121: np.uint8, 5123: np.uint16, 5125: np.uint32}[a.componentType]
    n = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[a.type]
    return np.frombuffer(gltf.binary_blob(), dtype=dt, count=a.count * n,
                         offset=(v.byteOffset or 0) + (a.byteOffset or 0)).reshape(a.count, n)


def gltf_world_positions(gltf, t: int) -> dict[str, np.ndarray]:
    """{node name: world position} of every node at animation key ``t`` (glTF axes): node TRS,
    the animation's channels sampled at their key t, composed parent · child."""
    from scipy.spatial.transform import Rotation

    anim = gltf.animations[0]
    keyed = {}
    for ch in anim.channels:
        keyed[(ch.target.node, ch.target.path)] = gltf_accessor(gltf, anim.samplers[ch.sampler].output)[t]

    def local(i):
        n = gltf.nodes[i]
        tr = np.asarray(keyed.get((i, "translation"), n.translation or [0, 0, 0]), float)
        q = np.asarray(keyed.get((i, "rotation"), n.rotation or [0, 0, 0, 1]), float)
        M = np.eye(4)
        M[:3, :3] = Rotation.from_quat(q).as_matrix()
        M[:3, 3] = tr
        return M

    parent = {c: i for i, n in enumerate(gltf.nodes) for c in (n.children or [])}
    out = {}
    for i, n in enumerate(gltf.nodes):
        M, j = local(i), i
        while j in parent:
            j = parent[j]
            M = local(j) @ M
        out[n.name] = M[:3, 3]
    return out

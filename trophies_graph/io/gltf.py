"""glTF 2.0 binary files (``.glb``: Blender, three.js, game engines, any glTF viewer).

Two exports:

- :func:`write_animated_glb` — one person's **animated skeleton** over the whole take: an
  armature of joint nodes (the model's tree, SMPL-24 names) driven by one animation, and a
  capsule mesh skinned to it (each bone's capsule bound with weight 1 to the bone's parent
  joint), so Blender imports an armature with its action. Written by hand (JSON + binary chunk),
  no dependency.
- :func:`write_scene_glb` — **the scene at one frame** (trimesh): each person's body — Anny's
  mesh where the model has one, else capsules between the joints and a sphere on every joint —,
  the floor plane, the scene points, and each camera as a frustum of lines.

Conventions (both files):

- **axes: glTF's y up.** glTF (x, y, z) = our world (x, z, −y) (:data:`Y_UP_FROM_WORLD`, the
  axes Blender's glTF importer converts back to its z up, so an import shows our world as it
  is). The animated file puts this rotation on the person's top node (``<person>``), so the
  joint nodes below it move in our z-up world; the scene file applies it to every geometry.
- **units: metres; time: seconds** from the first estimate frame (animation key t at
  ``times[t] − times[0]``), one key per frame, ``LINEAR`` interpolation (slerp for rotations).
- **armature:** joint node j has the rest translation J_j(β) − J_parent(β) (canonical frame,
  metres) and the animated rotation Exp(θ_j) as a quaternion (x, y, z, w); the root joint node
  is animated with ``w_T_root`` (translation and rotation). Node transforms compose as glTF
  says, parent · T · R, which is our forward kinematics ``G_j = G_p [Exp(θ_j) | J_j − J_p]``.
  The skin's bind pose is the rest pose with the root at the origin (inverse bind matrices
  ``[I | −J_j(β)]``). Frames where the person is absent hold the nearest estimated pose.
- **scene at a frame:** geometry names ``<person>/body`` (a mesh), ``<person>/joint/<name>``
  (spheres centred on the joints, capsule models), ``floor``, ``scene_points``,
  ``camera/<name>`` (frustum lines: apex at the camera centre, the image corners at
  ``FRUSTUM_DEPTH`` m along the optical axis).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from trophies_graph.errors import InputError
from trophies_graph.geometry import exp_so3
from trophies_graph.io.bvh import Y_UP_FROM_WORLD
from trophies_graph.io.colors import CAMERA_COLOR, FLOOR_COLOR, SCENE_POINT_COLOR
from trophies_graph.storage import atomic_path

__all__ = ["Y_UP_FROM_WORLD", "FRUSTUM_DEPTH", "capsule_mesh", "floor_frame", "floor_square", "write_animated_glb",
           "write_scene_glb"]

#: Depth (m) of the image plane drawn for a camera frustum.
FRUSTUM_DEPTH = 0.3
_JOINT_RADIUS = 0.03
_FLOAT, _UBYTE, _UINT = 5126, 5121, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def _bone_radius(length: float) -> float:
    return float(np.clip(0.16 * length, 0.018, 0.045))


def capsule_mesh(joints, parents, *, radius=None, count=(8, 8)):
    """Capsules between every joint and its parent, ``joints`` (J,3) in any frame.

    Returns ``(vertices (V,3), faces (F,3), normals (V,3), bone (V,) int)``: ``bone[v]`` is the
    joint the vertex belongs to (the capsule of bone p→j belongs to the parent p), for skinning.
    """
    import trimesh

    J = np.asarray(joints, dtype=np.float64)
    par = np.asarray(parents, dtype=np.int64)
    verts, faces, normals, owner = [], [], [], []
    n = 0
    for j in range(1, len(par)):
        a, b = J[par[j]], J[j]
        d = b - a
        L = float(np.linalg.norm(d))
        if L < 1e-6:
            continue
        r = _bone_radius(L) if radius is None else float(radius)
        cap = trimesh.creation.capsule(height=L, radius=r, count=list(count))
        M = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], d / L)
        M[:3, 3] = 0.5 * (a + b)
        cap.apply_transform(M)
        verts.append(cap.vertices)
        normals.append(cap.vertex_normals)
        faces.append(cap.faces + n)
        owner.append(np.full(len(cap.vertices), par[j]))
        n += len(cap.vertices)
    if not verts:
        raise InputError("capsule skeleton: every bone has zero length")
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(normals), np.concatenate(owner)


# ---------------------------------------------------------------------------------- GLB by hand


class _GLB:
    """Accumulates a glTF JSON document and its binary buffer."""

    def __init__(self):
        self.doc = {"asset": {"version": "2.0", "generator": "trophies_graph"}, "buffers": [],
                    "bufferViews": [], "accessors": []}
        self.blob = bytearray()

    def accessor(self, array, component: int, kind: str, target: int | None = None, minmax: bool = False) -> int:
        a = np.ascontiguousarray(array, dtype={_FLOAT: np.float32, _UBYTE: np.uint8, _UINT: np.uint32}[component])
        while len(self.blob) % 4:
            self.blob.append(0)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": a.nbytes}
        if target is not None:
            view["target"] = target
        self.blob += a.tobytes()
        self.doc["bufferViews"].append(view)
        ncomp = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[kind]
        acc = {"bufferView": len(self.doc["bufferViews"]) - 1, "componentType": component,
               "count": int(a.size // ncomp), "type": kind}
        if minmax:
            flat = a.reshape(-1, ncomp)
            acc["min"] = [float(x) for x in flat.min(axis=0)]
            acc["max"] = [float(x) for x in flat.max(axis=0)]
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def write(self, path: Path) -> None:
        while len(self.blob) % 4:
            self.blob.append(0)
        self.doc["buffers"] = [{"byteLength": len(self.blob)}]
        js = json.dumps(self.doc, separators=(",", ":")).encode()
        js += b" " * (-len(js) % 4)
        total = 12 + 8 + len(js) + 8 + len(self.blob)
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            f.write(struct.pack("<4sII", b"glTF", 2, total))
            f.write(struct.pack("<I4s", len(js), b"JSON") + js)
            f.write(struct.pack("<I4s", len(self.blob), b"BIN\x00") + bytes(self.blob))


def _quat_xyzw(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()  # (x, y, z, w)
    q = q.reshape(R.shape[:-2] + (4,))
    # keep consecutive keys on the same hemisphere (linear interpolation takes the short way)
    if q.ndim >= 2 and len(q) > 1:
        flip = np.cumprod(np.where(np.sum(q[1:] * q[:-1], axis=-1) < 0, -1.0, 1.0), axis=0)
        q[1:] *= flip[..., None]
    return q


def write_animated_glb(path, motion, times) -> Path:
    """One person (:class:`~trophies_graph.io.motion.PersonMotion`) as an animated, skinned
    capsule skeleton (conventions in the module docstring), atomically."""
    path = Path(path)
    keep = motion.held_frames()
    par = motion.parents
    J = len(par)
    rest = np.asarray(motion.rest_joints, dtype=np.float64)
    roots = np.asarray(motion.w_T_root)[keep]
    T = len(roots)
    t = np.asarray(times, dtype=np.float64)
    t = t - t[0]
    local = exp_so3(np.ascontiguousarray(np.asarray(motion.theta)[keep].reshape(T * (J - 1), 3))).reshape(T, J - 1, 3, 3)

    g = _GLB()
    doc = g.doc
    # nodes: 0 person (the y-up axes), 1..J joints below it, J+1 the skinned mesh (a scene root)
    qA = _quat_xyzw(Y_UP_FROM_WORLD[None])[0]
    nodes = [{"name": motion.person_id, "rotation": [float(x) for x in qA], "children": [1]}]
    for j in range(J):
        node = {"name": motion.joint_names[j]}
        kids = [c + 1 for c in np.flatnonzero(par == j)]
        if kids:
            node["children"] = [int(c) for c in kids]
        if j == 0:
            node["translation"] = [float(x) for x in roots[0, :3, 3]]
            node["rotation"] = [float(x) for x in _quat_xyzw(roots[0, :3, :3][None])[0]]
        else:
            node["translation"] = [float(x) for x in rest[j] - rest[par[j]]]
            node["rotation"] = [float(x) for x in _quat_xyzw(local[0, j - 1][None])[0]]
        nodes.append(node)
    nodes.append({"name": f"{motion.person_id}_capsules", "mesh": 0, "skin": 0})
    doc["nodes"] = nodes
    doc["scene"] = 0
    doc["scenes"] = [{"name": motion.person_id, "nodes": [0, J + 1]}]  # a skinned mesh node is a root

    V, F, N, owner = capsule_mesh(rest, par)
    joints4 = np.zeros((len(V), 4), dtype=np.uint8)
    joints4[:, 0] = owner
    weights4 = np.zeros((len(V), 4), dtype=np.float32)
    weights4[:, 0] = 1.0
    attrs = {
        "POSITION": g.accessor(V, _FLOAT, "VEC3", _ARRAY_BUFFER, minmax=True),
        "NORMAL": g.accessor(N, _FLOAT, "VEC3", _ARRAY_BUFFER),
        "JOINTS_0": g.accessor(joints4, _UBYTE, "VEC4", _ARRAY_BUFFER),
        "WEIGHTS_0": g.accessor(weights4, _FLOAT, "VEC4", _ARRAY_BUFFER),
    }
    idx = g.accessor(F.reshape(-1), _UINT, "SCALAR", _ELEMENT_ARRAY_BUFFER)
    r, gg, b = (c / 255.0 for c in motion.color)
    doc["materials"] = [{"name": f"{motion.person_id}_material", "pbrMetallicRoughness": {
        "baseColorFactor": [r, gg, b, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.7}}]
    doc["meshes"] = [{"name": f"{motion.person_id}_capsules",
                      "primitives": [{"attributes": attrs, "indices": idx, "material": 0}]}]
    ibm = np.tile(np.eye(4), (J, 1, 1))
    ibm[:, :3, 3] = -rest
    ibm_acc = g.accessor(np.transpose(ibm, (0, 2, 1)).reshape(J, 16), _FLOAT, "MAT4")  # column-major
    doc["skins"] = [{"name": f"{motion.person_id}_armature", "joints": list(range(1, J + 1)),
                     "skeleton": 1, "inverseBindMatrices": ibm_acc}]

    t_acc = g.accessor(t, _FLOAT, "SCALAR", minmax=True)
    samplers, channels = [], []

    def animate(node: int, kind: str, values: np.ndarray) -> None:
        acc = g.accessor(values, _FLOAT, "VEC4" if kind == "rotation" else "VEC3")
        samplers.append({"input": t_acc, "output": acc, "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": kind}})

    animate(1, "translation", roots[:, :3, 3])
    animate(1, "rotation", _quat_xyzw(roots[:, :3, :3]))
    q_local = _quat_xyzw(local)  # (T, J-1, 4)
    for j in range(1, J):
        animate(j + 1, "rotation", q_local[:, j - 1])
    doc["animations"] = [{"name": f"{motion.person_id}_take", "samplers": samplers, "channels": channels}]
    g.write(path)
    return path


# ---------------------------------------------------------------------------------- scene


def _frustum(w_T_c, intrinsics, depth: float) -> np.ndarray:
    """(8, 2, 3) line segments of a camera frustum in the world (apex → 4 corners, the rectangle)."""
    if intrinsics is None:
        fx = fy = 1000.0
        W, H, cx, cy = 1920, 1080, 959.5, 539.5
    else:
        fx, fy, cx, cy, W, H = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, intrinsics.width, intrinsics.height
    corners = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [W - 0.5, H - 0.5], [-0.5, H - 0.5]])
    rays = np.column_stack([(corners[:, 0] - cx) / fx, (corners[:, 1] - cy) / fy, np.ones(4)]) * depth
    P = rays @ w_T_c[:3, :3].T + w_T_c[:3, 3]
    c = w_T_c[:3, 3]
    segs = [(c, P[k]) for k in range(4)] + [(P[k], P[(k + 1) % 4]) for k in range(4)]
    return np.array(segs)


def floor_frame(floor, center) -> tuple[np.ndarray, np.ndarray]:
    """A frame on the plane ``floor`` (n·x + d = 0): origin = the projection of ``center`` (3,),
    rotation (3,3) whose columns are two in-plane axes a, b and the unit normal n (det +1)."""
    n = np.asarray(floor[:3], dtype=np.float64)
    n = n / np.linalg.norm(n)
    c = np.asarray(center, dtype=np.float64)
    c = c - (n @ c + floor[3]) * n
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    return c, np.column_stack([a, np.cross(n, a), n])


def floor_square(floor, center, half: float) -> tuple[np.ndarray, np.ndarray]:
    """A square (4 vertices, 2 triangles facing +n) of half-size ``half`` m on the plane
    ``floor`` around the projection of ``center``."""
    c, R = floor_frame(floor, center)
    a, b = R[:, 0], R[:, 1]
    V = np.array([c + half * (sa * a + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    return V, np.array([[0, 1, 2], [0, 2, 3]])


def write_scene_glb(path, estimate, people, frame: int, session=None, notes: list | None = None) -> Path:
    """The scene at ``frame`` (conventions in the module docstring), atomically. ``people``:
    :class:`~trophies_graph.io.motion.PersonMotion` list; ``session`` gives the cameras'
    intrinsics (else a 60° frustum); ``notes`` collects what was drawn instead of what."""
    import trimesh

    notes = [] if notes is None else notes
    T = estimate.n_frames
    if not 0 <= int(frame) < T:
        raise InputError(f"scene frame {frame} out of range (the estimate has {T} frames, 0..{T - 1})")
    t = int(frame)
    A = np.eye(4)
    A[:3, :3] = Y_UP_FROM_WORLD
    scene = trimesh.Scene()

    def add(geom, name):
        geom.apply_transform(A)
        scene.add_geometry(geom, geom_name=name, node_name=name)

    pts_all = []
    for m in people:
        if not m.present[t]:
            notes.append(f"scene: {m.person_id} is not present at frame {t}")
            continue
        rgba = list(m.color) + [255]
        pts_all.append(m.joints[t])
        if hasattr(m.model, "anny_forward"):
            out = m.model.anny_forward(m.w_T_root[t:t + 1], m.theta[t:t + 1], m.betas)
            body = trimesh.Trimesh(out["vertices"][0], m.model.faces, process=False)
            body.visual.face_colors = rgba
            add(body, f"{m.person_id}/body")
        else:
            V, F, _, _ = capsule_mesh(m.joints[t], m.parents)
            body = trimesh.Trimesh(V, F, process=False)
            body.visual.face_colors = rgba
            add(body, f"{m.person_id}/body")
            for j, name in enumerate(m.joint_names):
                s = trimesh.creation.icosphere(subdivisions=1, radius=_JOINT_RADIUS)
                s.apply_translation(m.joints[t, j])
                s.visual.face_colors = rgba
                add(s, f"{m.person_id}/joint/{name}")
            notes.append(f"scene: body model {m.model.name!r} has no mesh; {m.person_id} drawn as capsules")
    cams = estimate.w_T_c[t]
    intr = [c.intrinsics for c in session.cameras] if session is not None else [None] * len(cams)
    for i, name in enumerate(estimate.camera_names):
        segs = _frustum(cams[i], intr[i], FRUSTUM_DEPTH)
        path3 = trimesh.load_path(segs)
        path3.colors = np.tile(list(CAMERA_COLOR) + [255], (len(path3.entities), 1))
        add(path3, f"camera/{name}")
    sp = estimate.info.get("scene_points")
    if sp is not None and len(np.asarray(sp)):
        sp = np.asarray(sp, dtype=np.float64).reshape(-1, 3)
        add(trimesh.PointCloud(sp, colors=np.tile(list(SCENE_POINT_COLOR) + [255], (len(sp), 1))), "scene_points")
    if estimate.floor is not None:
        centre = np.mean(pts_all, axis=(0, 1)) if pts_all else cams[:, :3, 3].mean(axis=0)
        half = max(2.0, 1.2 * float(np.max(np.linalg.norm(cams[:, :3, 3] - centre, axis=1))))
        V, F = floor_square(estimate.floor, centre, half)
        fl = trimesh.Trimesh(V, F, process=False)
        fl.visual.face_colors = list(FLOOR_COLOR) + [255]
        add(fl, "floor")
    else:
        notes.append("scene: the estimate has no floor plane; none drawn")
    data = scene.export(file_type="glb")
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)
    return Path(path)

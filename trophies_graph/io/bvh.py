"""BVH skeleton animation (Biovision Hierarchy: Blender, MotionBuilder, Maya, game engines).

Conventions of the files written here:

- **axes: y up.** BVH world (x, y, z) = our world (x, z, −y) (``Y_UP_FROM_WORLD``), the
  conversion Blender's BVH importer undoes with its defaults (forward −Z, up Y), so an import
  shows our z-up world as it is;
- **units: metres** (offsets and root positions; Blender's importer scale 1.0);
- **hierarchy:** the model's joint tree (SMPL-24 names) in depth-first order; ``OFFSET`` of a joint
  is its rest bone vector J_j(β) − J_parent(β) in the canonical rest frame (+y up, +z forward,
  +x left: already y up), the root's offset is 0; every leaf gets an ``End Site`` half its
  bone's length further along the bone;
- **channels:** the root ``Xposition Yposition Zposition Zrotation Yrotation Xrotation``, every
  other joint ``Zrotation Yrotation Xrotation``, degrees: a joint's local rotation is
  ``R = Rz(z)·Ry(y)·Rx(x)`` (intrinsic Z, then Y, then X); the root's is ``Y_UP_FROM_WORLD ·
  w_R_root`` and its position ``Y_UP_FROM_WORLD · w_t_root``; the other joints' are Exp(θ_j).
  Joint j's world transform is ``G_parent · [I | offset_j] · [R_j | 0]``, which is exactly our
  forward kinematics ``G_j = G_p [Exp(θ_j) | J_j − J_p]`` seen in the y-up axes;
- **frames:** ``Frame Time`` = 1 / the estimate's frame rate; every estimate frame is one BVH
  frame. BVH cannot mark a frame as missing: where the person is absent, the nearest estimated
  pose is held (:meth:`PersonMotion.held_frames`). Angles are unwrapped over time (no 360° jumps).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from trophies_graph.errors import InputError, check_array
from trophies_graph.geometry import exp_so3
from trophies_graph.storage import atomic_path

__all__ = ["Y_UP_FROM_WORLD", "write_bvh", "write_person_bvh", "EULER_ORDER"]

#: BVH / glTF y-up axes from our z-up world: (x, y, z)_yup = (x, z, −y)_world.
Y_UP_FROM_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
#: Rotation channel order (R = Rz·Ry·Rx).
EULER_ORDER = "ZYX"


def _children(parents: np.ndarray) -> list[list[int]]:
    ch: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            ch[p].append(j)
    return ch


def _dfs(parents: np.ndarray) -> list[int]:
    ch = _children(parents)
    order, stack = [], [0]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(ch[j]))
    return order


def write_bvh(path, joint_names: Sequence[str], parents, offsets, root_positions, rotations, rate: float,
              end_sites: dict[int, np.ndarray] | None = None) -> Path:
    """Write a BVH, atomically.

    ``parents`` (J,) a tree (root 0 with parent −1, parents before children), ``offsets`` (J,3)
    m, ``root_positions`` (T,3) m, ``rotations`` (T,J,3,3) local joint rotations (the root's in
    the BVH world), ``rate`` Hz, ``end_sites`` {leaf joint: offset (3,)} (default: none).
    """
    path = Path(path)
    names = [str(n) for n in joint_names]
    par = np.asarray(parents, dtype=np.int64)
    J = len(names)
    if len(par) != J or par[0] != -1 or any(not 0 <= par[j] < j for j in range(1, J)):
        raise InputError(f"{path}: parents must be a tree with joint 0 as root and parents before children")
    if any(not n or any(c.isspace() for c in n) for n in names) or len(set(names)) != J:
        raise InputError(f"{path}: joint names must be distinct and without spaces: {names}")
    off = check_array(offsets, f"{path}: offsets (J,3)", (J, 3))
    pos = check_array(root_positions, f"{path}: root positions (T,3)", (None, 3))
    T = len(pos)
    R = check_array(rotations, f"{path}: rotations (T,J,3,3)", (T, J, 3, 3))
    if T == 0:
        raise InputError(f"{path}: no frames")
    if not (rate > 0 and np.isfinite(rate)):
        raise InputError(f"{path}: rate must be a positive number of Hz, got {rate}")
    end_sites = end_sites or {}
    ch = _children(par)
    order = _dfs(par)

    out = io.StringIO()
    w = out.write
    w("HIERARCHY\n")

    def emit(j: int, depth: int) -> None:
        ind = "\t" * depth
        w(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {names[j]}\n{ind}{{\n")
        o = np.zeros(3) if j == 0 else off[j]
        w(f"{ind}\tOFFSET {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}\n")
        if j == 0:
            w(f"{ind}\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n")
        else:
            w(f"{ind}\tCHANNELS 3 Zrotation Yrotation Xrotation\n")
        for c in ch[j]:
            emit(c, depth + 1)
        if not ch[j] and j in end_sites:
            e = np.asarray(end_sites[j], dtype=np.float64)
            w(f"{ind}\tEnd Site\n{ind}\t{{\n{ind}\t\tOFFSET {e[0]:.6f} {e[1]:.6f} {e[2]:.6f}\n{ind}\t}}\n")
        w(f"{ind}}}\n")

    emit(0, 0)
    eul = Rotation.from_matrix(R[:, order].reshape(-1, 3, 3)).as_euler(EULER_ORDER).reshape(T, J, 3)
    eul = np.degrees(np.unwrap(eul, axis=0))  # [z, y, x] per joint
    values = np.concatenate([pos, eul.reshape(T, 3 * J)], axis=1)
    w(f"MOTION\nFrames: {T}\nFrame Time: {1.0 / rate:.8f}\n")
    np.savetxt(out, values, fmt="%.6f", delimiter=" ")
    with atomic_path(path) as tmp:
        tmp.write_text(out.getvalue())
    return path


def write_person_bvh(path, motion, rate: float) -> Path:
    """A person (:class:`~trophies_graph.io.motion.PersonMotion`) as a BVH (conventions in the
    module docstring); absent frames hold the nearest estimated pose."""
    keep = motion.held_frames()
    A = Y_UP_FROM_WORLD
    par = motion.parents
    J = len(par)
    offsets = np.zeros((J, 3))
    offsets[1:] = motion.rest_joints[1:] - motion.rest_joints[par[1:]]
    roots = np.asarray(motion.w_T_root)[keep]
    T = len(roots)
    R = np.empty((T, J, 3, 3))
    R[:, 0] = A @ roots[:, :3, :3]
    R[:, 1:] = exp_so3(np.ascontiguousarray(np.asarray(motion.theta)[keep].reshape(T * (J - 1), 3))).reshape(
        T, J - 1, 3, 3)
    ends = {}
    for j in range(1, J):
        if not (par == j).any():
            ends[j] = 0.5 * offsets[j] if np.linalg.norm(offsets[j]) > 1e-6 else np.array([0.0, 0.05, 0.0])
    return write_bvh(path, motion.joint_names, par, offsets, roots[:, :3, 3] @ A.T, R, rate, ends)

"""Priors on the SMPL-24 joint rotations θ shared by the initialisation and the graph.

θ is the (69,) vector of axis-angle rotations (rad) of the 23 non-root joints, each in its
parent's frame (:data:`~trophies_graph.body.model.N_THETA`). Three tables, each a decision:

- :func:`theta_sigmas`: the graph's prior θ ~ N(0, diag σ²) — loose on ball joints, tight
  off-axis on the hinges (knee flexion about x only, elbow about y only), which keeps their
  unobservable twists well posed;
- :func:`theta_smoothing_sigmas`: constant-velocity σ (rad/frame²) — legs swing fast in gait,
  the rest of the body moves more slowly (arm swing at walking pace is ≈ 0.006 rad/frame²);
- :func:`ik_theta_sigmas` (:data:`IK_THETA_SIGMA`): the inverse-kinematics fit's anatomical
  ranges for joints that detector keypoints leave unobserved (spine, neck, collars: a spine bend
  trades against the root's pitch and the shape; wrists and hands carry no keypoint in most
  layouts);
- :func:`hinge_spec`: one-sided limits against knee and elbow hyperextension, σ
  :data:`HINGE_SIGMA`.
"""

from __future__ import annotations

import numpy as np

from trophies_graph.body.model import SMPL24_JOINTS

#: σ (rad) of the hinge limits' one-sided residual.
HINGE_SIGMA = 0.02

#: Prior one-sigma (rad) of each joint's local rotation θ_j around 0 in the inverse-kinematics
#: fit (SMPL-24 names; other joints 1 rad).
IK_THETA_SIGMA: dict[str, float] = {
    "spine1": 0.25, "spine2": 0.25, "spine3": 0.25, "neck": 0.3, "head": 0.4,
    "left_collar": 0.15, "right_collar": 0.15, "left_wrist": 0.5, "right_wrist": 0.5,
    "left_hand": 0.3, "right_hand": 0.3, "left_foot": 0.3, "right_foot": 0.3,
}

_JOINT = {n: i - 1 for i, n in enumerate(SMPL24_JOINTS) if i > 0}  # joint name → θ block


def theta_sigmas() -> np.ndarray:
    """(69,) prior σ (rad) of each θ component in the graph."""
    s = np.full((23, 3), 0.8)
    for side in ("left", "right"):
        s[_JOINT[f"{side}_knee"], 1:] = 0.08      # knee: flexion about x only
        s[_JOINT[f"{side}_elbow"], [0, 2]] = 0.15  # elbow: flexion about y only
        s[_JOINT[f"{side}_foot"]] = 0.3
        s[_JOINT[f"{side}_hand"]] = 0.4
        s[_JOINT[f"{side}_collar"]] = 0.3
        s[_JOINT[f"{side}_wrist"]] = 0.6
    for n in ("spine1", "spine2", "spine3", "neck"):
        s[_JOINT[n]] = 0.4
    return s.reshape(-1)


def theta_smoothing_sigmas() -> np.ndarray:
    """(69,) constant-velocity σ (rad/frame²): 0.03 on hips, knees and ankles, 0.005 elsewhere."""
    s = np.full((23, 3), 0.005)
    for i, n in enumerate(SMPL24_JOINTS[1:]):
        if n.endswith(("_hip", "_knee", "_ankle")):
            s[i] = 0.03
    return s.reshape(-1)


def ik_theta_sigmas(joint_names, default: float = 1.0) -> np.ndarray:
    """(3(J−1),) inverse-kinematics prior σ (rad) per θ entry of a model with ``joint_names``."""
    return np.repeat([IK_THETA_SIGMA.get(n, default) for n in joint_names[1:]], 3).astype(np.float64)


def hinge_spec() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(index into θ, sign, bound rad): knee flexion θx ≥ −0.05; elbow flexion −θy (left), θy
    (right) ≥ −0.05; the limit holds s·θ_i ≥ bound."""
    index, sign = [], []
    for side, s_el in (("left", -1.0), ("right", 1.0)):
        index += [3 * _JOINT[f"{side}_knee"] + 0, 3 * _JOINT[f"{side}_elbow"] + 1]
        sign += [1.0, s_el]
    return np.array(index), np.array(sign), np.full(len(index), -0.05)


def reduced_hinge_spec(active: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The limits of :func:`hinge_spec` on a reduced θ vector (the entries ``active``): (index into
    the reduced vector, sign, bound rad); limits on inactive entries are dropped."""
    h_index, h_sign, h_bound = hinge_spec()
    pos = {int(a): n for n, a in enumerate(active)}
    keep = [n for n, a in enumerate(h_index) if int(a) in pos]
    return (np.array([pos[int(h_index[n])] for n in keep], dtype=np.int64), h_sign[keep], h_bound[keep])


__all__ = ["HINGE_SIGMA", "IK_THETA_SIGMA", "hinge_spec", "ik_theta_sigmas", "reduced_hinge_spec",
           "theta_sigmas", "theta_smoothing_sigmas"]

"""The floor from the people: planted feet, and plane fits.

- :func:`floor_from_keypoints`: the floor plane from world keypoints of people — planted feet
  (foot keypoints in contact by the front-end's contact probabilities, or without them foot
  keypoints that stay put for a tenth of a second) lie on the floor, each (person, keypoint) at its own height above it, so heel / toe
  detector offsets and a raised beam do not tilt it; where the planted feet do not span the floor
  (a person standing in one place or stepping along a line) the centre of mass over the support
  (quasi-static balance) fills the missing direction.
- :func:`fit_floor`: a RANSAC plane near horizontal through dense points (scene points, a depth
  view's points), refined by least squares on its inliers.

Plane n·x + d = 0, unit normal n pointing up; world metres.
"""

from __future__ import annotations

import warnings

import numpy as np

from trophies_graph.body.layouts import FOOT_PARTS, HEAD_KEYPOINTS, layout_names
from trophies_graph.errors import InputError, check_array

#: Segment masses (fraction of body mass, Winter's tables) and where each segment's centre of mass
#: lies between its proximal and distal keypoints (fraction from proximal).
_SEGMENTS: tuple[tuple[str, str, float, float], ...] = (
    ("{s}_shoulder", "{s}_elbow", 0.028, 0.436),
    ("{s}_elbow", "{s}_wrist", 0.022, 0.682),
    ("{s}_hip", "{s}_knee", 0.100, 0.433),
    ("{s}_knee", "{s}_ankle", 0.0465, 0.433),
)


def _static_mask(p: np.ndarray, half: int, tol: float) -> np.ndarray:
    """(T,) True where the track p (T,3) stays within ``tol`` of its window median (80 % of the
    frames t−half … t+half with a point), the frame itself observed."""
    T = len(p)
    out = np.zeros(T, bool)
    fin = np.isfinite(p[:, 0])
    for t in np.flatnonzero(fin):
        w = p[max(0, t - half):t + half + 1]
        w = w[np.isfinite(w[:, 0])]
        if len(w) < max(3, half):
            continue
        d = np.linalg.norm(w - np.median(w, axis=0), axis=1)
        out[t] = np.percentile(d, 80) < tol and np.linalg.norm(p[t] - np.median(w, axis=0)) < tol
    return out


def _centre_of_mass(P: np.ndarray, names) -> np.ndarray:
    """(T,3) centre of mass of one person's keypoints P (T,K,3) from segment masses (Winter):
    head, trunk, upper arms, forearms + hands, thighs, shanks; NaN where less than 80 % of the
    mass is observed."""
    T = len(P)
    idx = {n: i for i, n in enumerate(names)}
    parts = []
    head = [idx[n] for n in HEAD_KEYPOINTS if n in idx]
    if head:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            parts.append((np.nanmean(P[:, head], axis=1), 0.081))
    sh = [idx.get(f"{s}_shoulder") for s in ("left", "right")]
    hp = [idx.get(f"{s}_hip") for s in ("left", "right")]
    if None not in sh and None not in hp:
        parts.append((0.25 * (P[:, sh[0]] + P[:, sh[1]] + P[:, hp[0]] + P[:, hp[1]]), 0.497))
    for s in ("left", "right"):
        for a, b, m, f in _SEGMENTS:
            ia, ib = idx.get(a.format(s=s)), idx.get(b.format(s=s))
            if ia is not None and ib is not None:
                parts.append((P[:, ia] + f * (P[:, ib] - P[:, ia]), m))
    num, mass = np.zeros((T, 3)), np.zeros(T)
    for x, m in parts:
        ok = np.isfinite(x[:, 0])
        num[ok] += m * x[ok]
        mass[ok] += m
    total = sum(m for _, m in parts)
    com = np.full((T, 3), np.nan)
    good = (mass >= 0.8 * total) & (mass > 0)
    com[good] = num[good] / mass[good, None]
    return com


def floor_from_keypoints(points, layout: str, *, fps: float = 30.0, body_size: float = 1.7,
                         contact=None, contact_threshold: float = 0.5, window_s: float = 0.1,
                         static_tol: float = 0.02,
                         sigma_foot: float = 0.02, sigma_balance: float = 0.1,
                         min_span: float = 0.1) -> tuple[np.ndarray, dict]:
    """Floor plane n·x + d = 0 (unit n up) from world keypoints ``points`` (T,H,K,3) (NaN = missing).

    Planted feet: a foot keypoint (ankle, heel, toes) that stays within ``static_tol``·``body_size``
    of its median over ±``window_s`` — or, when ``contact`` (T,H,K) probabilities are given, one
    with contact ≥ ``contact_threshold`` — is on the floor, at a height of its own: each (person, keypoint) gets its
    own offset, so only its displacement between planted positions constrains the normal
    (Σ (x − x̄_g)(x − x̄_g)ᵀ / σ_foot², σ_foot = ``sigma_foot``·body_size/1.7). Balance: in every
    frame with a planted foot the centre of mass lies above the support (mean planted foot
    point), Σ (I − u uᵀ) / σ_balance² with u the unit support → centre-of-mass direction. The
    normal is the least eigenvector of the sum, pointing from the feet to the head; d puts the
    floor at the lowest (person, keypoint) median planted height. Then the fit is repeated once
    without the (person, keypoint) groups planted more than 0.15·body_size above that and the
    samples more than 0.04·body_size above their group's median (a raised foot held still).

    Returns (plane (4,), info): ``feet_span`` (m) twice the RMS spread of the planted keypoints
    about their group means along the weakest in-floor direction, ``feet_only_deg`` /
    ``balance_only_deg`` (each cue's own normal against the fused one), ``weak`` (True when
    ``feet_span`` < ``min_span``·body_size: the normal's tilt across the feet's line then rests on
    the balance cue), ``planted_keypoints`` and ``balance_frames``. Raises InputError for a layout
    without foot keypoints or when no foot is ever planted.
    """
    P = check_array(points, "points (T×H×K×3)", (None, None, None, 3), finite=False)
    names = layout_names(layout)
    T, H, K, _ = P.shape
    if contact is not None:
        contact = check_array(contact, "contact (T×H×K)", (T, H, K), finite=False)
    foot = [(k, side) for k, n in enumerate(names) for side in ("left", "right")
            if n in tuple(f"{side}_{f}" for f in FOOT_PARTS)]
    if not foot:
        raise InputError(f"floor: layout {layout!r} has no foot keypoints ({', '.join(FOOT_PARTS)})")
    half = max(2, int(round(window_s * fps)))
    planted = _planted(P, foot, contact, contact_threshold, half, static_tol * body_size)
    coms = np.stack([_centre_of_mass(P[:, h], names) for h in range(H)], axis=1)  # (T,H,3)
    heads = [names.index(n) for n in HEAD_KEYPOINTS if n in names]
    s_f = sigma_foot * body_size / 1.7
    for rnd in range(2):
        Mf, groups = _feet_cue(P, planted, foot)
        Mb, n_bal = _balance_cue(P, planted, foot, coms, body_size)
        if not groups and n_bal == 0:
            raise InputError("floor: no planted foot found (no foot keypoint stays in place for "
                             f"{2 * half + 1} frames); the floor cannot be found from these people")
        n = np.linalg.eigh(Mf / s_f ** 2 + Mb / sigma_balance ** 2)[1][:, 0]
        # up: from the feet to the heads
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            up = np.nanmean(P[:, :, heads].reshape(-1, 3), axis=0) - np.nanmean(
                np.concatenate([g[2] for g in groups]) if groups else coms.reshape(-1, 3), axis=0)
        if np.isfinite(up).all() and n @ up < 0:
            n = -n
        heights = {(h, k): float(np.median(x @ n)) for h, k, x in groups}
        if not heights or rnd == 1:
            break
        # a raised foot held still: drop keypoints planted well above the lowest, and samples
        # well above their own median
        low = min(heights.values())
        for h, k in [(h, k) for (h, k), z in heights.items() if z > low + 0.15 * body_size]:
            planted[:, h, k] = False
        for h, k, x in groups:
            z = P[:, h, k] @ n
            with np.errstate(invalid="ignore"):
                planted[:, h, k] &= ~(z > heights[(h, k)] + 0.04 * body_size)
    d = -min(heights.values()) if heights else -float(np.nanmin(P.reshape(-1, 3) @ n))
    info = _floor_info(n, Mf, Mb, groups, planted, n_bal)
    info["weak"] = bool(info["feet_span"] < min_span * body_size)
    return np.r_[n, d], info


def _planted(P, foot, contact, contact_threshold: float, half: int, tol: float) -> np.ndarray:
    """(T,H,K) planted foot keypoints: in contact by the probabilities, else static."""
    T, H, K, _ = P.shape
    planted = np.zeros((T, H, K), bool)
    for h in range(H):
        for k, _ in foot:
            if contact is not None:
                planted[:, h, k] = (np.nan_to_num(contact[:, h, k], nan=0.0) >= contact_threshold) \
                    & np.isfinite(P[:, h, k, 0])
            else:
                planted[:, h, k] = _static_mask(P[:, h, k], half, tol)
    return planted


def _feet_cue(P, planted, foot):
    """Σ (x − x̄_g)(x − x̄_g)ᵀ over the planted samples of every (person, keypoint) group g (its
    own height: only displacements between planted positions constrain the normal), and the
    groups (h, k, samples (N,3)) with ≥ 2 samples."""
    Mf, groups = np.zeros((3, 3)), []
    for h in range(P.shape[1]):
        for k, _ in foot:
            x = P[planted[:, h, k], h, k]
            if len(x) >= 2:
                groups.append((h, k, x))
                xc = x - x.mean(0)
                Mf += xc.T @ xc
    return Mf, groups


def _balance_cue(P, planted, foot, coms, body_size: float):
    """Σ (I − u uᵀ) over the frames with a planted foot, u the unit support → centre-of-mass
    direction (the centre of mass lies above the support), and the number of such frames."""
    T, H = P.shape[:2]
    Mb, n_bal = np.zeros((3, 3)), 0
    sides = {s: [k for k, sd in foot if sd == s] for s in ("left", "right")}
    for h in range(H):
        for t in range(T):
            sup = [P[t, h, ks][planted[t, h, ks]].mean(0) for ks in sides.values() if planted[t, h, ks].any()]
            if not sup or not np.isfinite(coms[t, h, 0]):
                continue
            u = coms[t, h] - np.mean(sup, axis=0)
            if np.linalg.norm(u) < 0.2 * body_size:
                continue
            u /= np.linalg.norm(u)
            Mb += np.eye(3) - np.outer(u, u)
            n_bal += 1
    return Mb, n_bal


def _floor_info(n, Mf, Mb, groups, planted, n_bal) -> dict:
    """Diagnostics: the planted feet's extent across their weakest in-floor direction, each cue's
    own normal against the fused one ``n``."""
    n_f = sum(len(g[2]) for g in groups)
    Q = np.eye(3) - np.outer(n, n)
    lam = np.linalg.eigvalsh(Q @ Mf @ Q)  # [≈0 (normal), weak, strong]

    def cue(Mx):
        if not np.isfinite(Mx).all() or np.allclose(Mx, 0):
            return float("nan")
        m = np.linalg.eigh(Mx)[1][:, 0]
        return float(np.degrees(np.arccos(min(1.0, abs(m @ n)))))

    return {"planted_keypoints": int(planted.sum()), "balance_frames": int(n_bal),
            "feet_span": float(2.0 * np.sqrt(max(lam[1], 0.0) / max(n_f, 1))),
            "feet_only_deg": cue(Mf), "balance_only_deg": cue(Mb)}


def fit_floor(points: np.ndarray, up=(0.0, 0.0, 1.0), *, threshold: float = 0.03, max_tilt_deg: float = 10.0,
              iterations: int = 300, min_inliers: int = 8, seed: int = 0):
    """RANSAC plane (n, d) with n·x + d = 0, n within ``max_tilt_deg`` of ``up`` and pointing up,
    refined by least squares on the inliers; the lowest such plane wins ties (a floor, not a
    table top). Returns (n, d, inlier mask) or None (with a warning) when no plane has
    ``min_inliers`` inliers."""
    P = np.asarray(points, dtype=np.float64)
    P = P[np.isfinite(P).all(1)]
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    if len(P) < max(3, min_inliers):
        warnings.warn(f"floor: {len(P)} candidate points (scene points and planted feet), need "
                      f"{max(3, min_inliers)}; no floor plane (fallback: no plane factors)", stacklevel=2)
        return None
    rng = np.random.default_rng(seed)
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    best, best_score = None, (-1, 0.0)
    for _ in range(iterations):
        a, b, c = P[rng.choice(len(P), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-9:
            continue
        n /= np.linalg.norm(n)
        if n @ up < 0:
            n = -n
        if n @ up < cos_tilt:
            continue
        d = -n @ a
        inl = np.abs(P @ n + d) < threshold
        score = (int(inl.sum()), d)  # more inliers; then the lower plane (larger d for n up)
        if score > best_score:
            best, best_score = (n, d, inl), score
    if best is None or best_score[0] < min_inliers:
        warnings.warn("floor: RANSAC found no near-horizontal plane with enough support; no floor "
                      "plane (fallback: no plane factors)", stacklevel=2)
        return None
    n, d, inl = best
    Q = P[inl]
    mu = Q.mean(0)
    _, _, Vt = np.linalg.svd(Q - mu)
    n = Vt[2] if Vt[2] @ up > 0 else -Vt[2]
    d = -n @ mu
    inl_all = np.zeros(len(np.asarray(points)), bool)
    finite = np.isfinite(np.asarray(points, dtype=np.float64)).all(1)
    inl_all[np.where(finite)[0]] = np.abs(P @ n + d) < threshold
    return n, float(d), inl_all


__all__ = ["fit_floor", "floor_from_keypoints"]

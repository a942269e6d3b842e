"""Cameras from people: static camera poses, gravity, floor and metric scale from body keypoints.

Intrinsics known (``session.cameras[i].intrinsics``), extrinsics unknown: the session's camera
poses are ignored. :func:`self_calibrate` recovers every static camera's ``w_T_c`` (camera →
world, OpenCV axes, metres) up to a similarity from the people's keypoints, and the shared world
stage (:mod:`trophies_graph.init.world`) does the rest — z up along the floor normal, the floor
at z = 0, a metric scale:

1. Correspondences: every (frame, person, keypoint) detected (confidence > ``min_confidence``) in
   two views, undistorted to normalised coordinates.
2. Relative pose of every camera pair with enough *distinct* correspondences: essential matrix by
   RANSAC (``cv2.findEssentialMat`` on normalised coordinates, threshold ``threshold_px`` / f),
   ``cv2.recoverPose`` (cheirality), then the confidence-weighted Sampson error of every
   correspondence minimised under a Cauchy loss (the RANSAC model alone is 2–26° off on the real
   trial, the refined one 1–5°: a body seen from 3–4 m is a shallow calibration object).
3. Rotations: maximum spanning tree of the view graph (edge weight = inliers), then robust
   rotation averaging over every edge (gtsam ``BetweenFactorRot3``, Huber); an edge more than
   ``max_edge_deg`` from the average is dropped and the average redone.
4. Centres: the best pair's baseline direction from its correspondences given the rotations,
   its points triangulated, then every other camera's centre from its rays to those points
   (2-point RANSAC, least squares), most shared points first. The world is then scaled so that
   the limb lengths match the body model's mean adult (:func:`~trophies_graph.init.world.bone_scale`),
   so every later threshold is in metres.
5. Bundle adjustment of cameras and free points (gtsam ``GenericProjectionFactorCal3_S2`` on
   undistorted pixels, every detection, σ = ``sigma_px`` / confidence, Cauchy loss at 2σ), the
   points started by the robust triangulation, twice (inlier threshold 3·``threshold_px``, then
   ``threshold_px``).
6. The world stage: gravity and floor from the planted feet
   (:func:`~trophies_graph.init.world.level`), the metric scale from ``height_m`` (the stature of
   the body model fitted to the first person) or, without it, the bone prior of 4
   (``scale_source`` says which).

The output world: z up along the floor normal, floor at z = 0, origin below the first person's
mean position, +x along camera 0's horizontal viewing direction. Units: metres, radians, pixels.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import cv2
import gtsam
import networkx as nx
import numpy as np
from scipy.optimize import least_squares

from trophies_graph import keys as KEY
from trophies_graph.body.builtin import BuiltinBody  # the default model, built only when none is given
from trophies_graph.body.model import BodyModel
from trophies_graph.camera import undistort_pixels
from trophies_graph.errors import InputError, check_array
from trophies_graph.geometry import Similarity, exp_so3, rotation_angle_deg
from trophies_graph.init.cameras import with_poses
from trophies_graph.init.people import initialize_people
from trophies_graph.init.triangulation import triangulate
from trophies_graph.init.world import level, model_bone_scale, stature
from trophies_graph.metrics import align_cameras
from trophies_graph.session import Session

#: Pose source name of the cameras this module writes into a session copy.
SOURCE = "selfcal"


class SelfCalibrationWarning(UserWarning):
    """A self-calibration result rests on a weak cue (e.g. the floor normal on body posture)."""


@dataclass
class SelfCalibration:
    """Result of :func:`self_calibrate`.

    - ``w_T_c`` (C,4,4): camera → world (OpenCV camera axes; world z up, floor z = 0, metres).
    - ``floor`` (4,): plane n·x + d = 0 in that world (unit n pointing up): (0, 0, 1, 0).
    - ``scale_source``: "height" (``height_m`` given) or "bone_prior" (mean adult limb lengths).
    - ``people``: one :class:`~trophies_graph.init.result.PersonInit` per session person, the
      body initialisation in these cameras.
    - ``info``: pairs used (inliers, shared correspondences), rotation-averaging residuals,
      bundle-adjustment reprojection errors, floor cue details, scale factors, warnings.
    """

    w_T_c: np.ndarray
    floor: np.ndarray
    scale_source: str
    people: dict
    info: dict = field(default_factory=dict)


def _number(v, name: str, lo: float, hi: float, what: str) -> float:
    """``v`` as a float in [lo, hi], else InputError naming ``name`` and what it should be."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected {what}, got {v!r}") from None
    if not (np.isfinite(x) and lo <= x <= hi):
        raise InputError(f"{name}: expected {what} ({lo:g}–{hi:g}), got {x:g}")
    return x


@dataclass
class _Obs:
    """Normalised undistorted observations of every (frame, person, keypoint) as N = T·H·K points.

    ``xy`` (C,N,2) normalised coordinates (NaN = missing); ``uv`` (C,N,2) undistorted pixels;
    ``w`` (C,N) confidence (0 = missing); ``f`` (C,) mean focal length (px)."""

    xy: np.ndarray
    uv: np.ndarray
    w: np.ndarray
    f: np.ndarray
    shape: tuple

    @property
    def seen(self) -> np.ndarray:
        return self.w > 0

    def rays(self, i: int) -> np.ndarray:
        """(N,3) unit rays of camera i in its own frame (NaN where missing)."""
        r = np.concatenate([self.xy[i], np.ones((self.xy.shape[1], 1))], axis=1)
        return r / np.linalg.norm(r, axis=1, keepdims=True)


def _observations(session, min_confidence: float) -> _Obs:
    C, T, H, K = session.n_cameras, session.n_frames, session.n_people, session.n_keypoints
    N = T * H * K
    xy = np.full((C, N, 2), np.nan)
    uvu = np.full((C, N, 2), np.nan)
    w = np.zeros((C, N))
    f = np.zeros(C)
    for i, cam in enumerate(session.cameras):
        k = cam.intrinsics
        f[i] = 0.5 * (k.fx + k.fy)
        uv = session.uv[i].reshape(N, 2)
        conf = np.asarray(session.conf[i], dtype=np.float64).reshape(N)
        m = np.isfinite(uv[:, 0]) & (conf > min_confidence)
        if not m.any():
            continue
        und = undistort_pixels(k, uv[m])
        idx = np.flatnonzero(m)[und.converged]
        uvu[i, idx] = und.uv[und.converged]
        xy[i, idx, 0] = (und.uv[und.converged, 0] - k.cx) / k.fx
        xy[i, idx, 1] = (und.uv[und.converged, 1] - k.cy) / k.fy
        w[i, idx] = np.clip(conf[idx], 1e-3, 1.0)
    return _Obs(xy, uvu, w, f, (T, H, K))


def _distinct(xa: np.ndarray, xb: np.ndarray, m: np.ndarray, n_tracks: int, cell: float = 0.02) -> float:
    """How many distinct correspondences two views share: every (person, keypoint) track counts
    1 + (extent of its positions) / ``cell``, at most its number of detections in both views
    (``m``), the extent being the larger over both views of the diagonal of twice the
    interquartile box of its normalised positions (robust to a few outliers). A person standing
    still counts about one per keypoint, however many frames; noise does not add up."""
    T = m.size // n_tracks
    mm = m.reshape(T, n_tracks)
    ext = np.zeros(n_tracks)
    for x in (xa, xb):
        X = np.where(mm[..., None], x.reshape(T, n_tracks, 2), np.nan)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            lo, hi = np.nanpercentile(X, 25, axis=0), np.nanpercentile(X, 75, axis=0)
        ext = np.maximum(ext, np.nan_to_num(2.0 * np.linalg.norm(hi - lo, axis=-1)))
    return float(np.minimum(mm.sum(0), 1.0 + ext / cell).sum())


def _relative_pose(x1: np.ndarray, x2: np.ndarray, thr: float):
    """Essential matrix by RANSAC and cheirality: (R, t, inlier mask) with x2 ≃ R·x1 + t
    (R = c2_R_c1, ‖t‖ = 1) from normalised coordinates x1, x2 (N,2); ``thr`` normalised units."""
    a = np.ascontiguousarray(x1, dtype=np.float64)
    b = np.ascontiguousarray(x2, dtype=np.float64)
    E, mask = cv2.findEssentialMat(a, b, np.eye(3), method=cv2.RANSAC, prob=0.9999, threshold=thr,
                                   maxIters=2000)
    if E is None or mask is None:
        return None
    best = None
    for j in range(0, E.shape[0] - E.shape[0] % 3, 3):  # several solutions may be stacked
        n, R, t, m = cv2.recoverPose(np.ascontiguousarray(E[j:j + 3]), a, b, np.eye(3), mask=mask.copy())
        if best is None or n > best[0]:
            best = (n, R, t.ravel(), m.ravel() > 0)
    if best is None or best[0] < 8:
        return None
    return best[1], best[2] / np.linalg.norm(best[2]), best[3]


def _sampson(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Sampson distances (normalised units) of correspondences x1, x2 (N,2) to E = [t]× R."""
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    E = tx @ R
    h1 = np.c_[x1, np.ones(len(x1))]
    h2 = np.c_[x2, np.ones(len(x2))]
    Ex1 = h1 @ E.T
    Etx2 = h2 @ E
    num = (h2 * Ex1).sum(1)
    den = Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2
    return num / np.sqrt(np.maximum(den, 1e-300))


def _refine_pair(R0, t0, x1, x2, w, thr):
    """Relative pose (R, unit t) minimising the confidence-weighted Sampson error of every
    correspondence under a Cauchy loss at ``thr`` (normalised units), from (R0, t0)."""
    t0 = t0 / np.linalg.norm(t0)
    B = np.linalg.svd(t0[None])[2][1:]  # (2,3) tangent basis of the unit sphere at t0
    sw = np.sqrt(w)

    def unpack(p):
        t = t0 + p[3:] @ B
        return R0 @ exp_so3(p[:3]), t / np.linalg.norm(t)

    def fun(p):
        R, t = unpack(p)
        return sw * _sampson(R, t, x1, x2)

    res = least_squares(fun, np.zeros(5), loss="cauchy", f_scale=thr, method="trf", x_scale="jac", max_nfev=100)
    return unpack(res.x)


def _pairs(obs: _Obs, threshold_px: float, min_shared: int) -> tuple[list, dict]:
    """Relative pose of every camera pair with ≥ ``min_shared`` distinct correspondences."""
    C = obs.xy.shape[0]
    edges, shared = [], {}
    for i in range(C):
        for j in range(i + 1, C):
            m = obs.seen[i] & obs.seen[j]
            n_dist = int(_distinct(obs.xy[i], obs.xy[j], m, obs.shape[1] * obs.shape[2]))
            shared[(i, j)] = shared[(j, i)] = (int(m.sum()), n_dist)
            if n_dist < min_shared:
                continue
            thr = threshold_px / np.sqrt(obs.f[i] * obs.f[j])
            res = _relative_pose(obs.xy[i, m], obs.xy[j, m], thr)
            if res is None:
                continue
            R, t, _ = res
            both = np.flatnonzero(m)
            wi, wj = obs.w[i, both], obs.w[j, both]
            R, t = _refine_pair(R, t, obs.xy[i, both], obs.xy[j, both], 2.0 / (wi ** -2 + wj ** -2), thr)
            idx = both[np.abs(_sampson(R, t, obs.xy[i, both], obs.xy[j, both])) < thr]
            edges.append({"pair": (i, j), "R": R, "t": t, "points": idx, "inliers": int(len(idx)),
                          "shared": int(m.sum()), "distinct": n_dist})
    return edges, shared


def _average_rotations(C: int, edges: list, root: int) -> tuple[np.ndarray, np.ndarray]:
    """c_R_w (C,3,3) of every camera from the relative rotations of ``edges`` (cj_R_ci):
    maximum spanning tree (weights = inliers) from ``root``, then robust averaging (gtsam Rot3,
    Huber) over every edge. Returns rotations and the residual (deg) of every edge."""
    G = nx.Graph()
    G.add_nodes_from(range(C))
    for e, ed in enumerate(edges):
        G.add_edge(*ed["pair"], weight=ed["inliers"], e=e)
    tree = nx.maximum_spanning_tree(G)
    R = np.full((C, 3, 3), np.nan)
    R[root] = np.eye(3)
    for a, b in nx.bfs_edges(tree, root):
        ed = edges[G.edges[a, b]["e"]]
        Rij = ed["R"] if ed["pair"] == (a, b) else ed["R"].T  # c_b R c_a
        R[b] = Rij @ R[a]
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for i in range(C):
        values.insert(KEY.camera(i), gtsam.Rot3(R[i].T))  # w_R_c
    graph.add(gtsam.PriorFactorRot3(KEY.camera(root), gtsam.Rot3(), gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
    for ed in edges:
        i, j = ed["pair"]
        sigma = 0.01 * np.sqrt(500.0 / max(ed["inliers"], 10))
        noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345),
                                               gtsam.noiseModel.Isotropic.Sigma(3, sigma))
        # between(w_R_ci, w_R_cj) = ci_R_cj = (cj_R_ci)ᵀ
        graph.add(gtsam.BetweenFactorRot3(KEY.camera(i), KEY.camera(j), gtsam.Rot3(ed["R"].T), noise))
    out = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams()).optimize()
    Rw = np.stack([out.atRot3(KEY.camera(i)).matrix().T for i in range(C)])
    res = np.array([rotation_angle_deg(ed["R"].T @ Rw[ed["pair"][1]] @ Rw[ed["pair"][0]].T) for ed in edges])
    return Rw, res


def _triangulate_two(d1, c1, d2, c2):
    """Midpoints of ray pairs (world unit directions d (N,3) from centres c (3,)) and the ray angle."""
    w0 = c1 - c2
    a, b, c = (d1 * d1).sum(1), (d1 * d2).sum(1), (d2 * d2).sum(1)
    d, e = (d1 * w0).sum(1), (d2 * w0).sum(1)
    den = a * c - b * b
    with np.errstate(invalid="ignore", divide="ignore"):
        s = (b * e - c * d) / den
        u = (a * e - b * d) / den
    X = 0.5 * (c1 + s[:, None] * d1 + c2 + u[:, None] * d2)
    return X, s, u, np.degrees(np.arccos(np.clip(b, -1, 1)))


def _centre_from_rays(X: np.ndarray, d: np.ndarray, thr: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """Camera centre c with known orientation from world points X (N,3) and world unit rays d
    (N,3) towards them: (I − d dᵀ)(X − c) = 0, 2-point RANSAC on the angular error (``thr`` rad),
    then weighted least squares (1/depth²) over the inliers, twice. Returns (c, inliers)."""
    N = len(X)
    Q = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    q = np.einsum("nij,nj->ni", Q, X)

    def solve(sel, wts):
        A = np.einsum("n,nij->ij", wts, Q[sel])
        b = np.einsum("n,ni->i", wts, q[sel])
        return np.linalg.lstsq(A, b, rcond=None)[0]

    def errors(c):
        v = X - c
        dist = np.linalg.norm(v, axis=1)
        cosang = (v * d).sum(1) / np.maximum(dist, 1e-12)
        return np.arccos(np.clip(cosang, -1, 1)), dist

    best, best_n = None, -1
    for _ in range(min(300, N * (N - 1) // 2)):
        s = rng.choice(N, 2, replace=False)
        c = solve(s, np.ones(2))
        n = int((errors(c)[0] < thr).sum())
        if n > best_n:
            best, best_n = c, n
    c = best
    for _ in range(3):
        err, dist = errors(c)
        inl = err < thr
        if inl.sum() < 3:
            break
        c = solve(np.flatnonzero(inl), 1.0 / np.maximum(dist[inl], 1e-6) ** 2)
    return c, errors(c)[0] < thr


def _initial_centres(obs: _Obs, Rcw: np.ndarray, edges: list, thr: float, min_points: int, names) -> tuple:
    """Camera centres (C,3) (unit baseline for the best pair) and triangulated points (N,3)."""
    C, N = obs.xy.shape[:2]
    rng = np.random.default_rng(0)
    ed = max(edges, key=lambda e: e["inliers"])
    i, j = ed["pair"]
    idx = ed["points"]
    di = obs.rays(i)[idx] @ Rcw[i]  # world directions Rᵀ·ray (row form)
    dj = obs.rays(j)[idx] @ Rcw[j]
    nrm = np.cross(di, dj)
    wts = obs.w[i, idx] * obs.w[j, idx]
    b = np.linalg.eigh(np.einsum("n,ni,nj->ij", wts, nrm, nrm))[1][:, 0]
    centres = np.full((C, 3), np.nan)
    best = None
    for sgn in (1.0, -1.0):
        X, s, u, ang = _triangulate_two(di, np.zeros(3), dj, sgn * b)
        front = int(((s > 0) & (u > 0)).sum())
        if best is None or front > best[0]:
            best = (front, sgn, X, (s > 0) & (u > 0) & (ang > 1.0))
    _, sgn, X, good = best
    centres[i], centres[j] = 0.0, sgn * b
    pts = np.full((N, 3), np.nan)
    pts[idx[good]] = X[good]
    registered = [i, j]
    order = [i, j]
    while len(registered) < C:
        have = np.isfinite(pts[:, 0])
        counts = [(int((obs.seen[k] & have).sum()), k) for k in range(C) if k not in registered]
        n_best, k = max(counts)
        if n_best < min_points:
            raise InputError(f"camera {names[k]!r}: sees only {n_best} of the points triangulated by cameras "
                             f"{[names[r] for r in registered]} (need {min_points}); it cannot be placed")
        sel = np.flatnonzero(obs.seen[k] & have)
        d = obs.rays(k)[sel] @ Rcw[k]
        centres[k], _ = _centre_from_rays(pts[sel], d, thr, rng)
        # points k shares with a registered camera and nobody triangulated yet
        for r in registered:
            new = np.flatnonzero(obs.seen[k] & obs.seen[r] & ~np.isfinite(pts[:, 0]))
            if len(new):
                X, s, u, ang = _triangulate_two(obs.rays(k)[new] @ Rcw[k], centres[k],
                                                obs.rays(r)[new] @ Rcw[r], centres[r])
                ok = (s > 0) & (u > 0) & (ang > 1.0)
                pts[new[ok]] = X[ok]
        registered.append(k)
        order.append(k)
    return centres, pts, order


def _poses(Rcw: np.ndarray, centres: np.ndarray) -> np.ndarray:
    C = len(Rcw)
    w_T_c = np.tile(np.eye(4), (C, 1, 1))
    w_T_c[:, :3, :3] = Rcw.transpose(0, 2, 1)
    w_T_c[:, :3, 3] = centres
    return w_T_c


def _robust_points(session, w_T_c, threshold_px: float):
    """Robust triangulation (:func:`~trophies_graph.init.triangulation.triangulate`) of every
    person: points (T,H,K,3) and inliers (C,T,H,K) in the cameras ``w_T_c`` (approximately metric)."""
    intr = [c.intrinsics for c in session.cameras]
    pts, inl = [], []
    for h in range(session.n_people):
        tri = triangulate(session, w_T_c, intr, h, threshold_px=threshold_px, self_calibrate=False)
        pts.append(tri.points)
        inl.append(tri.inliers)
    return np.stack(pts, axis=1), np.stack(inl, axis=2)


def _bundle_adjust(session, obs: _Obs, w_T_c: np.ndarray, points: np.ndarray, inliers: np.ndarray,
                   sigma_px: float, scale: float, cauchy_c: float = 2.0,
                   max_iterations: int = 50) -> tuple[np.ndarray, np.ndarray, dict]:
    """Cameras (C,4,4) and free points (N,3) minimising the robust reprojection error (px,
    undistorted image, σ = ``sigma_px``/confidence, Cauchy at ``cauchy_c``·σ) of every detection of
    the points with ≥ 2 ``inliers`` (C,N) views. Gauge: the first camera held (σ 1e-6), the others
    under a loose prior (0.3 rad, ``scale`` m) that fixes the overall scale near the initial one.
    Returns cameras, points (NaN where not adjusted) and info (median px, robust σ estimate)."""
    C, N = inliers.shape
    pts_ok = ((inliers & obs.seen).sum(0) >= 2) & np.isfinite(points[:, 0])
    use = obs.seen & pts_ok[None]
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    cal = []
    for i, cam in enumerate(session.cameras):
        k = cam.intrinsics
        cal.append(gtsam.Cal3_S2(k.fx, k.fy, 0.0, k.cx, k.cy))
        values.insert(KEY.camera(i), gtsam.Pose3(w_T_c[i]))
        sig = np.r_[np.full(3, 1e-6), np.full(3, 1e-6)] if i == 0 else np.r_[np.full(3, 0.3), np.full(3, scale)]
        graph.add(gtsam.PriorFactorPose3(KEY.camera(i), gtsam.Pose3(w_T_c[i]), gtsam.noiseModel.Diagonal.Sigmas(sig)))
    loss = gtsam.noiseModel.mEstimator.Cauchy.Create(float(cauchy_c))
    noise_cache = {}
    for n in np.flatnonzero(pts_ok):
        values.insert(KEY.point(int(n)), points[n])
    ci, ni = np.nonzero(use)
    for i, n in zip(ci, ni):
        s = round(float(sigma_px / obs.w[i, n]), 2)
        if s not in noise_cache:
            noise_cache[s] = gtsam.noiseModel.Robust.Create(loss, gtsam.noiseModel.Isotropic.Sigma(2, s))
        graph.add(gtsam.GenericProjectionFactorCal3_S2(obs.uv[i, n], noise_cache[s], KEY.camera(int(i)),
                                                       KEY.point(int(n)), cal[i]))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(1e-5)
    e0 = graph.error(values)
    out = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    cams = np.stack([out.atPose3(KEY.camera(i)).matrix() for i in range(C)])
    P = np.full_like(points, np.nan)
    for n in np.flatnonzero(pts_ok):
        P[n] = out.atPoint3(KEY.point(int(n)))
    err = _reprojection_errors(obs, cams, P)
    info = {"observations": int(use.sum()), "points": int(pts_ok.sum()), "cost_before": float(e0),
            "cost_after": float(graph.error(out)),
            "median_px": float(np.median(err[use])) if use.any() else float("nan"),
            # σ at confidence 1 from the median whitened error (2-D Gaussian: median ‖e‖ = 1.177 σ)
            "sigma_px": float(np.median(err[use] * obs.w[use]) / 1.177) if use.any() else float("nan"),
            "median_px_per_camera": [float(np.median(err[i][use[i]])) if use[i].any() else float("nan")
                                     for i in range(C)]}
    return cams, P, info


def _reprojection_errors(obs: _Obs, w_T_c: np.ndarray, P: np.ndarray) -> np.ndarray:
    """(C,N) pixel error (undistorted image) of points P (N,3) in every camera (inf if missing/behind)."""
    C = len(w_T_c)
    err = np.full(obs.w.shape, np.inf)
    for i in range(C):
        pc = (P - w_T_c[i, :3, 3]) @ w_T_c[i, :3, :3]
        with np.errstate(invalid="ignore", divide="ignore"):
            x = pc[:, :2] / pc[:, 2:3]
            e = np.linalg.norm((x - obs.xy[i]) * obs.f[i], axis=1)
        ok = obs.seen[i] & np.isfinite(e) & (pc[:, 2] > 0)
        err[i, ok] = e[ok]
    return err


def _check_session(session):
    if not isinstance(session, Session):
        raise InputError(f"session: expected a trophies_graph Session, got {type(session).__name__}")
    if session.n_cameras < 2:
        raise InputError(f"self-calibration needs at least 2 cameras that see the same people; the session has "
                         f"{session.n_cameras} ({list(session.camera_names)})")
    if not np.all(session.static):
        moving = [c.name for c in session.cameras if not c.static]
        raise InputError(f"self-calibration recovers static cameras only; cameras {moving} are moving")


def _cameras_from_keypoints(session, model, *, min_confidence, threshold_px, min_shared, max_edge_deg,
                            sigma_px) -> tuple[np.ndarray, np.ndarray, dict]:
    """Stages 1–5: cameras (C,4,4) in an arbitrary world at the bone-prior scale, the robust
    points (T,H,K,3) in them, and info."""
    names = session.camera_names
    C = session.n_cameras
    T, H, K = session.n_frames, session.n_people, session.n_keypoints
    obs = _observations(session, min_confidence)
    edges, shared = _pairs(obs, threshold_px, min_shared)
    info: dict = {"pairs": {}}
    for i in range(C):
        mine = [e for e in edges if i in e["pair"]]
        if not mine:
            best = max((shared[(i, j)][1], j) for j in range(C) if j != i)
            raise InputError(
                f"camera {names[i]!r} shares too few keypoints with every other camera: at most {best[0]} "
                f"distinct correspondences (with {names[best[1]]!r}; {shared[(i, best[1])][0]} detections above "
                f"confidence {min_confidence} in both), need {min_shared} (min_shared). A person standing still "
                "gives the same few correspondences in every frame: people must move through the shared views. "
                "Otherwise check that the camera sees the same people at the same time (synchronisation, "
                "person association) or lower min_confidence")
    G = nx.Graph([e["pair"] for e in edges])
    if not nx.is_connected(G) or G.number_of_nodes() < C:
        comps = [[names[i] for i in sorted(c)] for c in nx.connected_components(G)]
        raise InputError(f"cameras form separate groups with no shared people between them: {comps}; every group "
                         "must share keypoints with another")
    root = max(range(C), key=lambda i: sum(e["inliers"] for e in edges if i in e["pair"]))
    Rcw, res = _average_rotations(C, edges, root)
    dropped = []
    while res.max() > max_edge_deg:
        e = int(np.argmax(res))
        trial = edges[:e] + edges[e + 1:]
        Gt = nx.Graph([x["pair"] for x in trial])
        if Gt.number_of_nodes() < C or not nx.is_connected(Gt):
            break
        dropped.append(edges[e]["pair"])
        edges = trial
        Rcw, res = _average_rotations(C, edges, root)
    for e, r in zip(edges, res):
        i, j = e["pair"]
        info["pairs"][f"{names[i]}-{names[j]}"] = {"shared": e["shared"], "distinct": e["distinct"],
                                                   "inliers": e["inliers"], "rotation_residual_deg": float(r)}
    info["pairs_dropped"] = [f"{names[i]}-{names[j]}" for i, j in dropped]
    info["pairs_unused"] = [f"{names[i]}-{names[j]}" for i in range(C) for j in range(i + 1, C)
                            if f"{names[i]}-{names[j]}" not in info["pairs"] and (i, j) not in dropped]
    thr = threshold_px / float(np.median(obs.f))
    centres, pts, order = _initial_centres(obs, Rcw, edges, 2.0 * thr, 8, names)
    s = model_bone_scale(pts.reshape(T, H, K, 3), session.layout, model)
    w_T_c = _poses(Rcw, s * centres)
    info["registration_order"] = [names[i] for i in order]
    ba = []
    for tau in (3.0 * threshold_px, threshold_px):
        P, inl = _robust_points(session, w_T_c, tau)
        w_T_c, Pn, bi = _bundle_adjust(session, obs, w_T_c, P.reshape(-1, 3), inl.reshape(C, -1), sigma_px,
                                       scale=1.0)
        bi["threshold_px"] = tau
        ba.append(bi)
        s = model_bone_scale(Pn.reshape(T, H, K, 3), session.layout, model)
        w_T_c = Similarity(s, np.eye(3), np.zeros(3)).apply_poses(w_T_c)
    info["bundle_adjustment"] = ba
    P, _ = _robust_points(session, w_T_c, threshold_px)
    return w_T_c, P, info



def calibrated_session(session, w_T_c, *, source: str = SOURCE, sigma_rot: float = 0.05, sigma_trans: float = 0.1):
    """A copy of ``session`` whose cameras carry ``w_T_c`` (C,4,4) as their only pose source
    ``source`` (metric, stated σ ``sigma_rot`` rad / ``sigma_trans`` m), e.g. to pass
    :func:`self_calibrate`'s cameras to ``solvers.batch.solve`` (``camera_source=source``)."""
    return with_poses(session, w_T_c, source, sigma_rot, sigma_trans)


def _people(session, model, w_T_c) -> list:
    return initialize_people(session, model, w_T_c, [c.intrinsics for c in session.cameras])


def _check_options(height_m, min_confidence, threshold_px, sigma_px, max_edge_deg, min_shared):
    if height_m is not None:
        height_m = _number(height_m, "height_m", 0.5, 2.6, "the first person's stature in metres")
    _number(min_confidence, "min_confidence", 0.0, 0.999, "a detector confidence")
    _number(threshold_px, "threshold_px", 0.1, 1e3, "a threshold in pixels")
    _number(sigma_px, "sigma_px", 0.1, 1e3, "a keypoint σ in pixels")
    _number(max_edge_deg, "max_edge_deg", 0.1, 90.0, "an angle in degrees")
    _number(min_shared, "min_shared", 8, 1e9, "a number of correspondences")
    return height_m


def self_calibrate(session, model: BodyModel | None = None, *, height_m: float | None = None,
                   min_confidence: float = 0.5, threshold_px: float = 12.0, min_shared: int = 50,
                   max_edge_deg: float = 5.0, sigma_px: float = 3.0) -> SelfCalibration:
    """Static camera poses, floor and metric scale of ``session`` from its people alone.

    ``session``: a :class:`~trophies_graph.session.Session` with ≥ 2 static cameras whose
    intrinsics are known; its camera poses are ignored. ``model``: body model (default
    :class:`~trophies_graph.body.builtin.BuiltinBody`). ``height_m``: the first person's stature
    (m) for the metric scale; None uses the bone prior (mean adult limb lengths).
    ``min_confidence``: detections at or below it are ignored. ``threshold_px``: RANSAC / inlier
    threshold (px). ``min_shared``: distinct correspondences a camera pair needs.
    ``max_edge_deg``: a pair whose relative rotation disagrees more with the averaged rotations is
    dropped. ``sigma_px``: keypoint σ (px, at confidence 1) of the free-point bundle adjustment
    (Cauchy loss at 2σ). Refining the cameras further with the bodies as the calibration object is
    a batch solve with the cameras as variables (``camera_source="selfcal"`` on
    :func:`calibrated_session`).

    Raises :class:`InputError` for fewer than 2 cameras, moving cameras, a camera that shares
    fewer than ``min_shared`` distinct correspondences with every other (named, with the count; a
    person standing still gives the same few), cameras in groups that share nobody, no planted
    foot. Warns (:class:`SelfCalibrationWarning`, also in ``info["warnings"]``) when the planted
    feet do not span the floor, so that the floor normal rests partly on the body's balance (see
    :func:`~trophies_graph.init.floor.floor_from_keypoints`).
    """
    _check_session(session)
    model = model or BuiltinBody()
    if not isinstance(model, BodyModel):
        raise InputError(f"body model: expected a BodyModel, got {type(model).__name__}")
    height_m = _check_options(height_m, min_confidence, threshold_px, sigma_px, max_edge_deg, min_shared)
    w_T_c, P, info = _cameras_from_keypoints(session, model, min_confidence=min_confidence,
                                             threshold_px=threshold_px, min_shared=int(min_shared),
                                             max_edge_deg=max_edge_deg, sigma_px=sigma_px)
    # the world stage: floor → z = 0 (normal +z), then the metric scale about the origin (on the floor)
    S, _, finfo = level(P, session, w_T_c, stature(model, np.zeros(model.n_betas)))
    w_T_c = S.apply_poses(w_T_c)
    if height_m is not None:
        s = height_m / stature(model, _people(calibrated_session(session, w_T_c), model, w_T_c)[0].betas)
    else:
        Pt, _ = _robust_points(session, w_T_c, threshold_px)
        s = model_bone_scale(Pt, session.layout, model)
    info["level_free_points"] = {"floor": finfo, "scale_factor": float(s)}
    w_T_c = Similarity(s, np.eye(3), np.zeros(3)).apply_poses(w_T_c)
    info["warnings"] = []
    if finfo["weak"]:
        msg = (f"self-calibration: the planted feet span only {finfo['feet_span']:.3f} m across their line, so the "
               "floor normal's tilt in that direction comes from the body's balance (centre of mass over the "
               "support); expect a few degrees of floor error. People walking around the floor fix it.")
        info["warnings"].append(msg)
        warnings.warn(msg, SelfCalibrationWarning, stacklevel=2)
    people = _people(calibrated_session(session, w_T_c), model, w_T_c)
    info["init"] = [r.summary for r in people]
    if height_m is not None:
        info["stature_m"] = stature(model, people[0].betas)
    return SelfCalibration(w_T_c, np.array([0.0, 0.0, 1.0, 0.0]), "height" if height_m is not None else "bone_prior",
                           people, info)


def compare_to_calibration(selfcal: SelfCalibration, w_T_c_ref) -> dict:
    """The benchmark figures of a self-calibration against reference cameras ``w_T_c_ref`` (C,4,4),
    e.g. ``Calib_scene.toml``: the Sim(3) that best maps our camera centres onto the reference
    (``metrics.align_cameras(..., with_scale=True)``), then

    - ``selfcal_rot_err_deg``: mean over cameras of the angle between aligned and reference
      camera rotations (deg);
    - ``selfcal_center_err_cm``: mean over cameras of the aligned camera-centre error (cm);
    - ``selfcal_floor_normal_err_deg``: angle between our floor normal, rotated by the alignment,
      and the reference world's +z (deg).
    """
    if not isinstance(selfcal, SelfCalibration):
        raise InputError(f"selfcal: expected a SelfCalibration, got {type(selfcal).__name__}")
    C = len(selfcal.w_T_c)
    ref = check_array(w_T_c_ref, f"reference camera poses w_T_c_ref ({C}×4×4)", (C, 4, 4))
    S = align_cameras(selfcal.w_T_c, ref, with_scale=True)
    R = S.R @ selfcal.w_T_c[:, :3, :3]
    rot = rotation_angle_deg(np.einsum("cji,cjk->cik", R, ref[:, :3, :3]))
    centres = S.s * selfcal.w_T_c[:, :3, 3] @ S.R.T + S.t
    cen = np.linalg.norm(centres - ref[:, :3, 3], axis=1)
    n = S.R @ (selfcal.floor[:3] / np.linalg.norm(selfcal.floor[:3]))
    return {"selfcal_rot_err_deg": float(rot.mean()),
            "selfcal_center_err_cm": float(100.0 * cen.mean()),
            "selfcal_floor_normal_err_deg": float(np.degrees(np.arccos(np.clip(n[2], -1.0, 1.0))))}


__all__ = ["SOURCE", "SelfCalibration", "SelfCalibrationWarning", "calibrated_session", "compare_to_calibration",
           "self_calibrate"]

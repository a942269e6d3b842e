"""Which 2D detection is which person: multi-view, temporally consistent association.

Input: every detection of a detector (OpenPose keeps several per image), ``keypoints``
(C, T, P, K, 3) = [u, v, c] in pixels of the distorted image and confidence, NaN (or c = 0) =
missing, for C calibrated static cameras (:class:`~trophies_graph.camera.Intrinsics` and
``w_T_c`` (C, 4, 4), camera → world, OpenCV axes, metres). World z up.

1. **Hypotheses per frame** (multi-view geometry). Every pair of detections in two different
   views seeds a hypothesis: its keypoints are triangulated (confidence-weighted least-squares
   intersection of the undistorted rays) and kept when both views reproject within τ
   (``threshold_px``, median over the keypoints they share). The hypothesis then takes, in each
   other view, the detection that reprojects best (median error < τ over ≥ ``min_keypoints``
   keypoints), is re-triangulated without the keypoint observations that miss by τ or more, and
   drops views whose median error reached τ (twice). Its cost, in "views", is MSAC's: Σ over the
   C cameras of min((e_i/τ)², 1), with e_i the view's median error and 1 for a view without a
   detection — so a view where the person is not detected (or only a bystander is) costs the
   same as leaving it out, and cannot corrupt the triangulation.
2. **Tracking over frames** (temporal continuity). A shortest path through the hypotheses of all
   frames (dynamic programming): unary cost as above, a frame without the person costs C (no
   view explained), and consecutive hypotheses g frames apart cost
   min((δ / (g·``sigma_move``))², ``max_move_cost``), δ the median over the keypoints both
   triangulated of their displacement (m). The person is the path of least total cost: the one
   most views explain over the most frames, moving little between frames.
3. **Fragments**: a detector sometimes splits one person into two detections in a view (upper and
   lower body). Unused detections of the same view whose keypoints reproject within τ of the
   person's triangulated keypoints fill the keypoints the chosen detection lacks.
4. **Several people** (``n_people``): greedy — the first person's detections are removed and
   the next path is found among the rest, until ``n_people`` people or (``n_people=None``) no
   path with at least ``min_frames`` frames remains.

:func:`associate` returns an :class:`Association`: the detection chosen per camera, frame and
person (and per keypoint, where fragments were merged), the associated keypoints ready for a
:class:`~trophies_graph.session.Session`, the triangulated keypoints and the per-view errors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trophies_graph.camera import Intrinsics, project, undistort_pixels
from trophies_graph.errors import InputError, check_array
from trophies_graph.io.openpose import session_cameras, to_session

__all__ = ["Association", "associate", "associated_session", "nanmedian", "reprojection_errors", "triangulate_views"]


@dataclass(frozen=True)
class Association:
    """Result of :func:`associate` for C cameras, T frames, H people, K keypoints.

    - ``index`` (C, T, H) int: detection (slot of the input's P axis) chosen for each person in
      each camera and frame; −1 = none (not detected there, or only by detections that do not
      fit the other views).
    - ``keypoint_index`` (C, T, H, K) int: detection each keypoint was taken from (differs from
      ``index`` where a fragment filled it); −1 = missing.
    - ``uv`` (C, T, H, K, 2) px and ``conf`` (C, T, H, K): the associated keypoints (NaN / 0 where
      missing), the layout a Session takes.
    - ``points`` (T, H, K, 3) m: keypoints triangulated from the associated detections (NaN with
      fewer than two views).
    - ``view_error_px`` (C, T, H): median reprojection error of each associated detection against
      ``points`` (NaN where none).
    - ``cost`` (T, H): the frame's hypothesis cost in views (0 … C; NaN where absent);
      ``present`` (T, H) bool: the person was found in that frame.
    - ``merged`` (C, T, H) int: keypoints filled from fragment detections.
    """

    index: np.ndarray
    keypoint_index: np.ndarray
    uv: np.ndarray
    conf: np.ndarray
    points: np.ndarray
    view_error_px: np.ndarray
    cost: np.ndarray
    present: np.ndarray
    merged: np.ndarray

    @property
    def n_people(self) -> int:
        return self.index.shape[2]

    def differs_from(self, selection, person: int = 0) -> np.ndarray:
        """(C, T) bool: where ``selection`` (C, T) (e.g. ``OpenPoseDetections.select("best")``)
        picks another detection than this association does for ``person``."""
        sel = check_array(selection, "selection (C×T detection indices)", self.index.shape[:2], dtype=np.int64)
        return sel != self.index[:, :, person]

    def summary(self) -> dict:
        """Per person: frames present, views used per frame (median), detections per camera,
        views left out, fragment keypoints merged."""
        out = {}
        for h in range(self.n_people):
            idx = self.index[:, :, h]
            pres = self.present[:, h]
            out[h] = {
                "frames_present": int(pres.sum()),
                "views_per_frame_median": float(np.median((idx[:, pres] >= 0).sum(0))) if pres.any() else 0.0,
                "detections_per_camera": [int(n) for n in (idx >= 0).sum(1)],
                "views_left_out": int(((idx < 0) & pres[None]).sum()),
                "fragment_keypoints": int(self.merged[:, :, h].sum()),
            }
        return out


# ============================================================================ geometry helpers
def triangulate_views(rays: np.ndarray, weights: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Weighted least-squares intersection of rays.

    ``rays`` (..., V, K, 3) unit world directions, ``weights`` (..., V, K) ≥ 0 (0 = ray not
    used), ``centres`` (..., V, 3) ray origins (camera centres, m). Minimises
    Σ_v w_v ‖(I − d_v d_vᵀ)(X − o_v)‖² per keypoint; returns X (..., K, 3), NaN where fewer
    than two rays are used or they are (nearly) parallel.
    """
    d = rays
    w = weights
    Q = np.eye(3) - d[..., :, None] * d[..., None, :]                   # (..., V, K, 3, 3)
    A = np.einsum("...vk,...vkij->...kij", w, Q)
    b = np.einsum("...vk,...vkij,...vj->...ki", w, Q, centres)
    n = (w > 0).sum(axis=-2)
    tr = np.trace(A, axis1=-2, axis2=-1) / 3.0
    det = np.linalg.det(A)
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = (n >= 2) & (tr > 0) & (det > 1e-6 * tr ** 3)
    X = np.full(A.shape[:-1], np.nan)
    if ok.any():
        X[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
    return X


def reprojection_errors(intrinsics: Intrinsics, w_T_c, points, uv) -> np.ndarray:
    """Pixel distance between ``uv`` (..., 2) detections and the projections of ``points``
    (..., 3) (broadcast to the same leading shape) in one camera; NaN where either is missing or
    the point is behind the camera."""
    P = np.asarray(points, dtype=np.float64)
    Z = np.asarray(uv, dtype=np.float64)
    shape = np.broadcast_shapes(P.shape[:-1], Z.shape[:-1])
    P = np.broadcast_to(P, shape + (3,)).reshape(-1, 3)
    Z = np.broadcast_to(Z, shape + (2,)).reshape(-1, 2)
    good = np.isfinite(P).all(-1)
    pr = project(intrinsics, w_T_c, np.where(good[:, None], P, 0.0))
    e = np.linalg.norm(pr.uv - Z, axis=-1)
    e[~(good & pr.valid)] = np.nan
    return e.reshape(shape)


def nanmedian(a: np.ndarray, axis: int) -> np.ndarray:
    """Median along ``axis`` ignoring NaN (NaN where all are NaN); a sort, not np.nanmedian's
    masked-array path, which is 20× slower on the many small arrays here."""
    s = np.sort(np.moveaxis(np.asarray(a, dtype=np.float64), axis, -1), axis=-1)  # NaN sort last
    if s.shape[-1] == 0:
        return np.full(s.shape[:-1], np.nan)
    n = np.isfinite(s).sum(-1)
    lo = np.maximum((n - 1) // 2, 0)[..., None]
    hi = (n // 2)[..., None]                        # ≤ size − 1 for size ≥ 1
    m = 0.5 * (np.take_along_axis(s, lo, -1) + np.take_along_axis(s, hi, -1))[..., 0]
    return np.where(n > 0, m, np.nan)


# ============================================================================ the association
class _Frames:
    """Per-camera geometry of every detection: world rays, weights, pixels."""

    def __init__(self, kp, intrinsics, w_T_c, min_confidence):
        C, T, P, K, _ = kp.shape
        self.C, self.T, self.P, self.K = C, T, P, K
        self.intr, self.w_T_c = intrinsics, w_T_c
        self.centres = w_T_c[:, :3, 3].copy()
        self.uv = kp[..., :2]
        c = np.nan_to_num(kp[..., 2], nan=0.0)
        self.conf = c
        self.obs = np.isfinite(kp[..., :2]).all(-1) & (c > 0) & (c >= min_confidence)
        self.rays = np.zeros((C, T, P, K, 3))
        for i, k in enumerate(intrinsics):
            m = self.obs[i]
            if not m.any():
                continue
            und = undistort_pixels(k, self.uv[i][m])
            d = und.rays @ w_T_c[i, :3, :3].T
            d[~und.converged] = 0.0
            self.rays[i][m] = d
            sub = self.obs[i]
            sub[m] = und.converged
        self.w = np.where(self.obs, np.maximum(c, 1e-3), 0.0)

    def triangulate(self, t, sel, extra=None):
        """Points (S, K, 3) of hypotheses ``sel`` (S, C) (detection per camera, −1 none) in frame t;
        ``extra`` (S, C, K) bool restricts the keypoints used per view."""
        S = len(sel)
        cams = np.arange(self.C)
        a = np.maximum(sel, 0)
        d = self.rays[cams[None, :], t, a]                          # (S, C, K, 3)
        w = self.w[cams[None, :], t, a] * (sel >= 0)[..., None]     # (S, C, K)
        if extra is not None:
            w = w * extra
        return triangulate_views(d, w, np.broadcast_to(self.centres, (S, self.C, 3)))

    def errors(self, t, X, i):
        """(S, P, K) px: errors of every detection of camera i in frame t against points X (S, K, 3);
        NaN where not observed."""
        e = reprojection_errors(self.intr[i], self.w_T_c[i], X[:, None], self.uv[i, t][None])
        return np.where(self.obs[i, t][None], e, np.nan)


def _view_errors(F, t, X, sel):
    """Errors of each hypothesis's member views against its points X (S, K, 3): per keypoint
    (S, C, K) px (NaN where unobserved, no point, or not a member), and per view the median
    (S, C) and the number of keypoints it was taken over (S, C)."""
    S = len(sel)
    err = np.full((S, F.C, F.K), np.nan)
    for i in range(F.C):
        m = sel[:, i] >= 0
        if m.any():
            err[m, i] = F.errors(t, X[m], i)[np.arange(m.sum()), sel[m, i]]
    return err, nanmedian(err, 2), np.isfinite(err).sum(2)


def _refit(F, t, sel, tau):
    """Points of hypotheses ``sel`` triangulated from the keypoints that fit (error < τ per
    keypoint after a first fit over all); returns (X, err, med, cnt) as :func:`_view_errors`."""
    X = F.triangulate(t, sel)
    err, _, _ = _view_errors(F, t, X, sel)
    X = F.triangulate(t, sel, extra=~(err >= tau))  # NaN (no point yet) keeps the ray
    return (X, *_view_errors(F, t, X, sel))


def _grow(F, t, sel, X, avail, tau, mk):
    """Give every hypothesis, in each view it lacks, the available detection that fits best
    (median error < τ over ≥ ``mk`` keypoints)."""
    sel = sel.copy()
    for i in range(F.C):
        free = sel[:, i] < 0
        if not free.any() or not avail[i].any():
            continue
        e = F.errors(t, X[free], i)                                 # (S_f, P, K)
        n = np.isfinite(e).sum(-1)
        m = np.where((n >= mk) & avail[i][None], nanmedian(e, 2), np.inf)
        best = m.argmin(1)
        take = m[np.arange(len(best)), best] < tau
        sel[np.flatnonzero(free)[take], i] = best[take]
    return sel


def _hypotheses(F, t, used, cfg):
    """Hypotheses of frame t among detections not ``used`` (C, P): (sel (S, C), cost (S,),
    points (S, K, 3))."""
    C, tau, mk = F.C, cfg["threshold_px"], cfg["min_keypoints"]
    avail = (F.obs[:, t].sum(-1) >= mk) & ~used                     # (C, P)
    seeds = []
    for i in range(C):
        for j in range(i + 1, C):
            for a in np.flatnonzero(avail[i]):
                for b in np.flatnonzero(avail[j]):
                    if (F.obs[i, t, a] & F.obs[j, t, b]).sum() >= mk:
                        s = np.full(C, -1)
                        s[i], s[j] = a, b
                        seeds.append(s)
    empty = (np.zeros((0, C), int), np.zeros(0), np.zeros((0, F.K, 3)))
    if not seeds:
        return empty
    sel = np.array(seeds)
    X, _, med, cnt = _refit(F, t, sel, tau)
    members = sel >= 0
    ok = (np.where(members, med, 0.0) < tau).all(1) & (np.where(members, cnt, mk) >= mk).all(1)
    sel, X = sel[ok], X[ok]
    for _ in range(2):  # grow, refit, drop the views that no longer fit
        if not len(sel):
            return empty
        sel = _grow(F, t, sel, X, avail, tau, mk)
        X, _, med, _ = _refit(F, t, sel, tau)
        sel = np.where((sel >= 0) & ~(med < tau), -1, sel)
        sel = np.unique(sel[(sel >= 0).sum(1) >= 2], axis=0)
        if len(sel):
            X, _, med, _ = _refit(F, t, sel, tau)
    if not len(sel):
        return empty
    ok = ((sel < 0) | (med < tau)).all(1) & (np.isfinite(X).all(-1).sum(1) >= mk)
    sel, X, med = sel[ok], X[ok], med[ok]
    cost = np.where(sel >= 0, np.minimum((np.nan_to_num(med, nan=tau) / tau) ** 2, 1.0), 1.0).sum(1)
    return sel, cost, X


def _motion(Xa, Xb):
    """(M, N) displacement (m) between hypotheses: median over the keypoints both triangulated
    of ‖Xa − Xb‖ (Xa (M, K, 3), Xb (N, K, 3)); inf where they share none."""
    d = np.linalg.norm(Xa[:, None] - Xb[None], axis=-1)            # (M, N, K), NaN where either lacks it
    m = nanmedian(d, 2)
    return np.where(np.isfinite(m), m, np.inf)


def _track(hyps, T, C, cfg):
    """Shortest path through the hypotheses of all frames: list of (frame, hypothesis index)."""
    absent = float(C)
    sigma, cap, G = cfg["sigma_move"], cfg["max_move_cost"], cfg["max_gap"]
    frame = np.concatenate([np.full(len(h[1]), t) for t, h in enumerate(hyps)]).astype(int)
    local = np.concatenate([np.arange(len(h[1])) for h in hyps]).astype(int)
    unary = np.concatenate([h[1] for h in hyps])
    points = np.concatenate([h[2] for h in hyps])
    N = len(frame)
    if N == 0:
        return []
    starts = np.searchsorted(frame, np.arange(T + 1))
    V = np.full(N, np.inf)
    back = np.full(N, -1)
    run_min, run_arg = np.inf, -1  # min over nodes older than G frames of V − (frame + 1)·absent
    for t in range(T):
        lo, hi = starts[t], starts[t + 1]
        if t - G - 1 >= 0:
            a, b = starts[t - G - 1], starts[t - G]
            if b > a:
                k = a + int(np.argmin(V[a:b] - (frame[a:b] + 1) * absent))
                if V[k] - (frame[k] + 1) * absent < run_min:
                    run_min, run_arg = V[k] - (frame[k] + 1) * absent, k
        if hi == lo:
            continue
        best = np.full(hi - lo, t * absent)          # the path starts here
        arg = np.full(hi - lo, -1)
        p0 = starts[max(0, t - G)]
        if lo > p0:
            g = (t - frame[p0:lo]).astype(float)
            d = _motion(points[p0:lo], points[lo:hi])
            move = np.minimum((d / (g[:, None] * sigma)) ** 2, cap)
            tot = V[p0:lo, None] + (g[:, None] - 1) * absent + move
            k = tot.argmin(0)
            v = tot[k, np.arange(hi - lo)]
            better = v < best
            best[better], arg[better] = v[better], p0 + k[better]
        if run_arg >= 0:
            v = run_min + t * absent + cap
            better = v < best
            best[better], arg[better] = v, run_arg
        V[lo:hi] = unary[lo:hi] + best
        back[lo:hi] = arg
    total = V + (T - 1 - frame) * absent
    n = int(np.argmin(total))
    if total[n] >= T * absent:
        return []
    path = []
    while n >= 0:
        path.append((int(frame[n]), int(local[n])))
        n = int(back[n])
    return path[::-1]


def _merge_fragments(F, t, sel, X, used, cfg):
    """(C, K) detection per keypoint after filling from fragments; marks merged detections used."""
    tau = cfg["threshold_px"]
    src = np.where(F.obs[np.arange(F.C), t, np.maximum(sel, 0)] & (sel >= 0)[:, None], sel[:, None], -1)
    for i in range(F.C):
        cand = [a for a in range(F.P) if a != sel[i] and not used[i, a] and F.obs[i, t, a].any()]
        if not cand:
            continue
        e = F.errors(t, X[None], i)[0]                              # (P, K)
        med = nanmedian(e, 1)
        for a in sorted(cand, key=lambda a: np.inf if np.isnan(med[a]) else med[a]):
            if not med[a] < tau:
                break  # sorted: the rest fit worse
            if np.isfinite(e[a]).sum() < 2:
                continue
            fill = (src[i] < 0) & (e[a] < tau)
            if fill.any():
                src[i, fill] = a
                used[i, a] = True
    return src


def associate(keypoints, intrinsics, w_T_c, *, n_people: int | None = 1, threshold_px: float = 60.0,
              min_keypoints: int = 5, min_confidence: float = 0.0, sigma_move: float = 0.15,
              max_move_cost: float = 25.0, max_gap: int = 30, min_frames: int = 3,
              merge_fragments: bool = True) -> Association:
    """Associate detections to people across views and frames (see the module docstring).

    ``keypoints`` (C, T, P, K, 3) [u, v, c] px (or an ``OpenPoseDetections``), ``intrinsics``
    C :class:`Intrinsics`, ``w_T_c`` (C, 4, 4) static cameras (camera → world, m).
    ``threshold_px`` τ: a view whose median reprojection error reaches τ does not see that person;
    ``min_keypoints``: keypoints two views must share to seed or join a hypothesis;
    ``min_confidence``: keypoints below it are ignored when associating (they are still copied
    into the result with their detection); ``sigma_move`` (m per frame) and ``max_move_cost``
    (views) weigh the keypoints' motion between frames; ``max_gap`` frames of absence are bridged
    with motion costs, longer gaps at ``max_move_cost``; ``n_people`` people (None: every
    track with ≥ ``min_frames`` frames).
    """
    kp = getattr(keypoints, "keypoints", keypoints)
    kp = check_array(kp, "detections keypoints (C×T×P×K×3 [u, v, c])", (None, None, None, None, 3), finite=False)
    C, T, P, K, _ = kp.shape
    if isinstance(intrinsics, Intrinsics):
        intrinsics = [intrinsics]
    intrinsics = list(intrinsics)
    if len(intrinsics) != C or not all(isinstance(k, Intrinsics) for k in intrinsics):
        raise InputError(f"intrinsics: expected {C} Intrinsics (one per camera of the detections), "
                         f"got {len(intrinsics)}")
    w_T_c = check_array(w_T_c, f"camera poses w_T_c ({C}×4×4, camera → world)", (C, 4, 4))
    if C < 2:
        raise InputError("associate: multi-view association needs at least 2 calibrated cameras; with one "
                         "camera select a detection by index or by confidence (OpenPoseDetections.select)")
    if n_people is not None and (not isinstance(n_people, (int, np.integer)) or n_people < 1):
        raise InputError(f"n_people: expected a positive integer or None, got {n_people!r}")
    for name, v in (("threshold_px", threshold_px), ("sigma_move", sigma_move), ("max_move_cost", max_move_cost)):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"{name}: must be positive and finite, got {v}")
    if int(min_keypoints) < 2:
        raise InputError(f"min_keypoints: need at least 2, got {min_keypoints}")
    cfg = dict(threshold_px=float(threshold_px), min_keypoints=int(min_keypoints), sigma_move=float(sigma_move),
               max_move_cost=float(max_move_cost), max_gap=max(1, int(max_gap)))
    F = _Frames(kp, intrinsics, w_T_c, float(min_confidence))
    used = np.zeros((C, T, P), bool)
    people = []
    H_max = n_people if n_people is not None else C * P
    while len(people) < H_max:
        hyps = [_hypotheses(F, t, used[:, t], cfg) for t in range(T)]
        path = _track(hyps, T, C, cfg)
        if n_people is None and len(path) < min_frames:
            break
        index = np.full((C, T), -1)
        src = np.full((C, T, K), -1)
        cost = np.full(T, np.nan)
        for t, n in path:
            sel, c = hyps[t][0][n], hyps[t][1][n]
            index[:, t], cost[t] = sel, c
            used[np.arange(C)[sel >= 0], t, sel[sel >= 0]] = True
        for t, n in path:
            sel, X = hyps[t][0][n], hyps[t][2][n]
            if merge_fragments:
                src[:, t] = _merge_fragments(F, t, sel, X, used[:, t], cfg)
                for i in np.flatnonzero((sel < 0) & (src[:, t] >= 0).any(1)):  # a view seen by fragments only
                    index[i, t] = np.bincount(src[i, t][src[i, t] >= 0]).argmax()
            else:
                src[:, t] = np.where(F.obs[np.arange(C), t, np.maximum(sel, 0)] & (sel >= 0)[:, None], sel[:, None], -1)
        people.append((index, src, cost))
        if not path:
            break
    while n_people is not None and len(people) < n_people:  # nobody left: absent everywhere
        people.append((np.full((C, T), -1), np.full((C, T, K), -1), np.full(T, np.nan)))
    return _result(F, kp, people)


def _result(F, kp, people) -> Association:
    C, T, K = F.C, F.T, F.K
    H = len(people)
    index = np.full((C, T, H), -1)
    src = np.full((C, T, H, K), -1)
    cost = np.full((T, H), np.nan)
    for h, (ix, s, c) in enumerate(people):
        index[:, :, h], src[:, :, h], cost[:, h] = ix, s, c
    # the chosen detections' own keypoints (all of them, c > 0); fragments' where merged
    seen = np.isfinite(kp[..., :2]).all(-1) & (np.nan_to_num(kp[..., 2], nan=0.0) > 0)     # (C, T, P, K)
    cc = np.arange(C)[:, None, None, None]
    tt = np.arange(T)[None, :, None, None]
    kk = np.arange(K)[None, None, None, :]
    own = index[..., None]                                                          # (C, T, H, 1)
    base = np.where((own >= 0) & seen[cc, tt, np.maximum(own, 0), kk], own, -1)     # (C, T, H, K)
    kidx = np.where((src >= 0) & (src != own), src, base)
    g = np.where((kidx >= 0)[..., None], kp[cc, tt, np.maximum(kidx, 0), kk], np.nan)  # (C, T, H, K, 3)
    uv = g[..., :2].copy()
    conf = np.nan_to_num(g[..., 2], nan=0.0)
    merged = ((kidx >= 0) & (kidx != index[..., None])).sum(-1)
    # final triangulation of every person from the associated keypoints
    points = np.full((T, H, K, 3), np.nan)
    verr = np.full((C, T, H), np.nan)
    for h in range(H):
        w = np.zeros((T, C, K))
        d = np.zeros((T, C, K, 3))
        for i, k in enumerate(F.intr):
            m = kidx[i, :, h] >= 0
            if not m.any():
                continue
            und = undistort_pixels(k, uv[i, :, h][m])
            rays = und.rays @ F.w_T_c[i, :3, :3].T
            wi = np.where(und.converged, np.maximum(conf[i, :, h][m], 1e-3), 0.0)
            d[:, i][m], w[:, i][m] = rays, wi
        points[:, h] = triangulate_views(d, w, np.broadcast_to(F.centres, (T, C, 3)))
        for i, k in enumerate(F.intr):
            e = reprojection_errors(k, F.w_T_c[i], points[:, h], uv[i, :, h])
            verr[i, :, h] = np.where(index[i, :, h] >= 0, nanmedian(e, 1), np.nan)
    present = np.isfinite(cost)
    return Association(index, kidx, uv, conf, points, verr, cost, present, merged)


def associated_session(dets, calibration, *, n_people: int | None = 1, person_id="p0", fps: float | None = None,
                       min_confidence: float = 0.0, info: dict | None = None, **options):
    """The :class:`~trophies_graph.session.Session` of the people :func:`associate` finds in
    ``dets`` (an ``OpenPoseDetections``, or anything with its ``keypoints`` / ``camera_names`` /
    ``files`` / ``frame_numbers``) with the static cameras of ``calibration`` (see
    :func:`trophies_graph.io.openpose.session_cameras`); ``options`` go to :func:`associate`,
    the rest to :func:`trophies_graph.io.openpose.to_session`."""
    cameras, _ = session_cameras(dets, calibration)
    for cam in cameras:
        if not cam.static or not cam.poses or cam.poses[0].w_T_c.ndim != 2:
            raise InputError(f"association: camera {cam.name!r} needs a static calibrated pose")
    assoc = associate(dets, [c.intrinsics for c in cameras], np.stack([c.poses[0].w_T_c for c in cameras]),
                      n_people=n_people, min_confidence=min_confidence, **options)
    return to_session(dets, cameras, person=assoc, person_id=person_id, fps=fps, min_confidence=min_confidence,
                      info={"person_policy": "associate", **(info or {})})

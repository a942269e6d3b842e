"""Who is who across views when only the intrinsics are known (``run --cameras-from-people``).

Without camera poses the people cannot be matched by triangulation, so they are matched by the
epipolar geometry they imply:

1. **2D tracks per camera**: each detection joins the track whose last detection (within
   ``max_gap`` frames) has its keypoints closest — median distance over the confident keypoints
   both have, under ``link_fraction`` of the box height.
2. **Tracks matched across a camera pair**: for two tracks a (camera i) and b (camera j), the
   keypoints both see in the same frames are correspondences of one moving 3D point set; if a
   and b are one person, and every other matched pair is too, all of them satisfy the one
   essential matrix of the two cameras (normalised coordinates, the intrinsics' undistortion).
   Every one-to-one matching of the two cameras' tracks (the largest ones, at most
   ``max_matchings``) is scored by the inliers of one RANSAC essential matrix on the union of
   its pairs' correspondences (``cv2.findEssentialMat``, threshold ``threshold_px`` / f); the
   best matching wins, and where a second matching scores within ``margin`` of it only the pairs
   both share are kept. A pair needs ≥ ``min_inliers`` inliers of its own.
3. **Identities**: the matched pairs are joined, most inliers first, into groups that never hold
   two tracks of one camera at the same frame. Groups seen by ≥ 2 cameras are the people the
   self-calibration uses.

The result is a session (one person per group, the calibration's intrinsics, no poses used)
that :func:`trophies_graph.init.selfcal.self_calibrate` takes; with the cameras it returns, the
calibrated association (:func:`trophies_graph.init.participants.find_people`) then runs as usual.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from trophies_graph.camera import undistort_pixels
from trophies_graph.errors import InputError
from trophies_graph.init.association import Association
from trophies_graph.io.openpose import to_session

__all__ = ["associate_uncalibrated", "tracks_2d"]


def tracks_2d(keypoints: np.ndarray, min_confidence: float = 0.5, link_fraction: float = 0.3,
              max_gap: int = 5, min_keypoints: int = 5) -> np.ndarray:
    """(C, T, P) int: 2D track id of each detection per camera (−1 = no detection); ids are
    unique over cameras. ``keypoints`` (C, T, P, K, 3)."""
    C, T, P, K, _ = keypoints.shape
    uv = keypoints[..., :2]
    conf = np.nan_to_num(keypoints[..., 2], nan=0.0)
    good = np.isfinite(uv).all(-1) & (conf >= min_confidence)
    out = np.full((C, T, P), -1)
    nid = 0
    for c in range(C):
        last = {}                                           # track id → (t, uv, good, height)
        for t in range(T):
            js = [j for j in range(P) if good[c, t, j].sum() >= min_keypoints]
            cand = []
            for j in js:
                p = uv[c, t, j][good[c, t, j]]
                height = max(float(p[:, 1].max() - p[:, 1].min()), 1.0)
                for tid, (tt, u2, g2, h2) in last.items():
                    if t - tt > max_gap:
                        continue
                    both = good[c, t, j] & g2
                    if both.sum() < min_keypoints:
                        continue
                    d = float(np.median(np.linalg.norm(uv[c, t, j][both] - u2[both], axis=-1)))
                    if d < link_fraction * max(height, h2) * (t - tt):
                        cand.append((d, j, tid, height))
            taken_j, taken_t = set(), set()
            for d, j, tid, height in sorted(cand):
                if j in taken_j or tid in taken_t:
                    continue
                out[c, t, j] = tid
                taken_j.add(j)
                taken_t.add(tid)
            for j in js:
                if j not in taken_j:
                    out[c, t, j] = nid
                    nid += 1
                p = uv[c, t, j][good[c, t, j]]
                last[int(out[c, t, j])] = (t, uv[c, t, j], good[c, t, j], max(float(p[:, 1].max() - p[:, 1].min()), 1.0))
    return out


def _inliers(xa, xb, threshold: float):
    """(count, mask (N,) bool) of the inliers of one essential matrix (RANSAC) between normalised
    points xa, xb (N, 2)."""
    import cv2

    if len(xa) < 8:
        return 0, np.zeros(len(xa), bool)
    E, mask = cv2.findEssentialMat(xa, xb, np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=threshold)
    if E is None or mask is None:
        return 0, np.zeros(len(xa), bool)
    m = mask.ravel()[:len(xa)].astype(bool)
    return int(m.sum()), m


def _matchings(A, B, allowed: set, limit: int):
    """Track matchings between cameras: one-to-one sets of allowed pairs (a, b), the largest
    first, at most ``limit`` of them (enumerated by depth-first search)."""
    import itertools

    A, B = list(A), list(B)
    out = []
    for k in range(min(len(A), len(B)), 0, -1):
        for sa in itertools.combinations(A, k):
            for sb in itertools.permutations(B, k):
                m = tuple(zip(sa, sb))
                if all(p in allowed for p in m):
                    out.append(m)
                    if len(out) >= limit:
                        return out
        if out:
            return out  # the largest matchings only: a smaller one explains fewer correspondences
    return out


@dataclass
class _Tracks:
    """The 2D tracks of :func:`tracks_2d`, indexed for matching.

    - ``ids``: camera c → its track ids (sorted); ``camera``: track id → its camera.
    - ``frames``: track id → {frame index t: detection index j of that frame}.
    """

    ids: dict
    camera: dict
    frames: dict

    @classmethod
    def of(cls, tid: np.ndarray) -> _Tracks:
        """From the (C, T, P) track ids of :func:`tracks_2d` (−1 = no detection)."""
        C = len(tid)
        ids = {c: sorted(set(tid[c][tid[c] >= 0].tolist())) for c in range(C)}
        cam_of = {t_: c for c in range(C) for t_ in ids[c]}
        frames_of = {}
        for c in range(C):
            for t_ in ids[c]:
                ts, js = np.nonzero(tid[c] == t_)
                frames_of[t_] = dict(zip(ts.tolist(), js.tolist()))
        return cls(ids, cam_of, frames_of)


def _normalised_keypoints(keypoints: np.ndarray, cameras, min_confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """(good (C, T, P, K) bool, normalised coordinates (C, T, P, K, 2), NaN where not good):
    a keypoint is good when finite and at least ``min_confidence``; its pixels (``keypoints``
    (C, T, P, K, 3) [u, v, c]) undistorted by its camera's intrinsics to x / z, y / z (OpenCV axes)."""
    conf = np.nan_to_num(keypoints[..., 2], nan=0.0)
    good = np.isfinite(keypoints[..., :2]).all(-1) & (conf >= min_confidence)
    norm = np.full(keypoints.shape[:-1] + (2,), np.nan)
    for c, cam in enumerate(cameras):
        m = good[c]
        if m.any():
            und = undistort_pixels(cam.intrinsics, keypoints[c][..., :2][m])
            norm[c][m] = und.rays[:, :2] / und.rays[:, 2:]
    return good, norm


def _correspondences(i: int, j: int, a: int, b: int, tracks: _Tracks, good: np.ndarray, norm: np.ndarray,
                     min_frames: int, max_correspondences: int, rng: np.random.Generator):
    """(xa, xb) (N, 2) normalised coordinates of the keypoints track a (camera i) and track b
    (camera j) both see well in their common frames, at most ``max_correspondences`` of them
    (a random subset drawn from ``rng``); None with fewer than ``min_frames`` common frames."""
    fa, fb = tracks.frames[a], tracks.frames[b]
    common = sorted(set(fa) & set(fb))
    if len(common) < min_frames:
        return None
    xa, xb = [], []
    for t in common:
        ja, jb = fa[t], fb[t]
        both = good[i, t, ja] & good[j, t, jb]
        xa.append(norm[i, t, ja][both])
        xb.append(norm[j, t, jb][both])
    xa, xb = np.concatenate(xa), np.concatenate(xb)
    if len(xa) > max_correspondences:
        pick = rng.choice(len(xa), max_correspondences, replace=False)
        xa, xb = xa[pick], xb[pick]
    return xa, xb


def _best_matching(corr: dict, ids_i: list, ids_j: list, threshold: float, margin: float, max_matchings: int):
    """(matching, inliers per pair): of the one-to-one matchings of two cameras' tracks
    (:func:`_matchings` over the pairs of ``corr``, (a, b) → (xa, xb)), the one whose pairs'
    correspondences one essential matrix explains best (``threshold`` in normalised units);
    where the runner-up scores within ``margin`` only the pairs both share. None without a matching."""
    scored = []
    for m in _matchings(ids_i, ids_j, set(corr), max_matchings):
        xa = np.concatenate([corr[p][0] for p in m])
        xb = np.concatenate([corr[p][1] for p in m])
        n, inl = _inliers(xa, xb, threshold)
        sizes = np.cumsum([0] + [len(corr[p][0]) for p in m])
        per = [int(inl[sizes[k]:sizes[k + 1]].sum()) for k in range(len(m))]
        scored.append((n, m, per))
    if not scored:
        return None
    scored.sort(key=lambda x: -x[0])
    n, m, per = scored[0]
    if len(scored) > 1 and n < margin * scored[1][0] and set(m) != set(scored[1][1]):
        # two matchings explain about as much: keep only the pairs both agree on
        m_keep = [p for p in m if p in set(scored[1][1])]
        per = [q for p, q in zip(m, per) if p in m_keep]
        m = m_keep
    return m, per


def _epipolar_matches(tracks: _Tracks, good: np.ndarray, norm: np.ndarray, cameras, *, threshold_px: float,
                      min_inliers: int, margin: float, min_frames: int, max_correspondences: int,
                      max_matchings: int, rng: np.random.Generator) -> list[tuple[int, int, int]]:
    """(inliers, track a, track b) of every track pair matched by :func:`_best_matching` on
    every camera pair with ≥ ``min_inliers`` inliers of its own, most inliers first.
    ``threshold_px`` (px) becomes normalised units by the mean focal length (px) of camera i,
    the pair's first."""
    edges = []
    C = len(good)
    for i in range(C):
        f = np.mean([cameras[i].intrinsics.fx, cameras[i].intrinsics.fy])
        for j in range(i + 1, C):
            corr = {(a, b): _correspondences(i, j, a, b, tracks, good, norm, min_frames, max_correspondences, rng)
                    for a in tracks.ids[i] for b in tracks.ids[j]}
            corr = {k: v for k, v in corr.items() if v is not None and len(v[0]) >= min_inliers // 2}
            best = _best_matching(corr, tracks.ids[i], tracks.ids[j], threshold_px / f, margin, max_matchings)
            if best is None:
                continue
            m, per = best
            edges += [(q, a, b) for (a, b), q in zip(m, per) if q >= min_inliers]
    edges.sort(reverse=True)
    return edges


def _identities(edges: list, tracks: _Tracks) -> list[list[int]]:
    """Groups of track ids (each sorted), one per person seen by ≥ 2 cameras: the ``edges``
    joined in order unless a group would hold two tracks of one camera at the same frame;
    the groups with the most detections first. :class:`InputError` when there is none."""
    cam_of, frames_of = tracks.camera, tracks.frames
    group = {t_: {t_} for t_ in cam_of}

    def clash(ga, gb):
        return any(cam_of[x] == cam_of[y] and set(frames_of[x]) & set(frames_of[y]) for x in ga for y in gb)

    def join(ga, gb):
        merged = ga | gb
        for x in merged:
            group[x] = merged

    for n, a, b in edges:
        if group[a] is not group[b] and not clash(group[a], group[b]):
            join(group[a], group[b])
    groups = []
    for g in {id(g): g for g in group.values()}.values():
        if len({cam_of[x] for x in g}) >= 2:
            groups.append(sorted(g))
    if not groups:
        raise InputError("cameras from people: no person could be matched between two cameras by the epipolar "
                         "geometry (too few shared keypoints); check that the cameras see the same people at the "
                         "same time, or give a calibration with camera poses")
    groups.sort(key=lambda g: -sum(len(frames_of[x]) for x in g))
    return groups


def _association(keypoints: np.ndarray, groups: list, tracks: _Tracks) -> Association:
    """The :class:`~trophies_graph.init.association.Association` of the H ``groups``: person h's
    detection index (C, T, H) (−1 = none) and its keypoints uv (C, T, H, K, 2) px / conf
    (C, T, H, K) where seen; no 3D points (NaN), no view errors, cost 0 where present."""
    C, T, _P, K, _ = keypoints.shape
    H = len(groups)
    index = np.full((C, T, H), -1)
    for h, g in enumerate(groups):
        for x in g:
            for t, jx in tracks.frames[x].items():
                index[tracks.camera[x], t, h] = jx
    cc = np.arange(C)[:, None, None]
    tt = np.arange(T)[None, :, None]
    sel = keypoints[cc, tt, np.maximum(index, 0)]                                  # (C, T, H, K, 3)
    ok = (index >= 0)[..., None] & np.isfinite(sel[..., :2]).all(-1) & (np.nan_to_num(sel[..., 2]) > 0)
    uv = np.where(ok[..., None], sel[..., :2], np.nan)
    cf = np.where(ok, np.nan_to_num(sel[..., 2]), 0.0)
    return Association(index=index, keypoint_index=np.where(ok, index[..., None], -1), uv=uv, conf=cf,
                       points=np.full((T, H, K, 3), np.nan), view_error_px=np.full((C, T, H), np.nan),
                       cost=np.where((index >= 0).any(0), 0.0, np.nan), present=(index >= 0).any(0),
                       merged=np.zeros((C, T, H), int))


def associate_uncalibrated(raw, people_options: dict | None = None, *, min_confidence: float = 0.5,
                           threshold_px: float = 8.0, min_inliers: int = 60, margin: float = 1.1,
                           min_frames: int = 10, max_correspondences: int = 2000, max_matchings: int = 24,
                           seed: int = 0):
    """(Session, None): the people of ``raw`` (:class:`~trophies_graph.detect.frontend.RawDetections`)
    matched across views without camera poses (module docstring); the session's cameras carry
    the intrinsics only (no pose source)."""
    dets = raw.detections
    kp = dets.keypoints
    C, _T, _P, _K, _ = kp.shape                                          # (C, T, P, K, 3)
    if C < 2:
        raise InputError("cameras from people: needs at least 2 cameras")
    tracks = _Tracks.of(tracks_2d(kp, min_confidence))
    good, norm = _normalised_keypoints(kp, raw.cameras, min_confidence)
    edges = _epipolar_matches(tracks, good, norm, raw.cameras, threshold_px=threshold_px, min_inliers=min_inliers,
                              margin=margin, min_frames=min_frames, max_correspondences=max_correspondences,
                              max_matchings=max_matchings, rng=np.random.default_rng(seed))
    groups = _identities(edges, tracks)
    H = len(groups)
    cameras = tuple(dataclasses.replace(c, poses=()) for c in raw.cameras)
    session = to_session(dets, cameras, person=_association(kp, groups, tracks),
                         person_id=tuple(f"g{h}" for h in range(H)), fps=raw.fps,
                         info={"source": raw.detector, "person_policy": "epipolar tracks (no camera poses)",
                               "epipolar_matches": len(edges), "tracks_2d": len(tracks.camera)})
    return session, None

"""Multi-view tracks repaired: cut at switches into tracklets, duplicates merged, relinked over gaps.

Input: an :class:`~trophies_graph.init.association.Association` of every track (points (T, N, K, 3)
m, world z up; ``present`` (T, N)), the frame rate ``fps`` (frames per second) and optionally
``perm`` (K,), the layout's left/right exchange. Stage 2 of
:mod:`trophies_graph.init.participants`:

- **Cut**: each track's keypoints are followed over its present frames; between consecutive
  present frames t₁ < t₂ a move d > ``max_speed`` · (t₂ − t₁)/fps + ``jump_margin`` is a switch
  (d: :func:`keypoint_move`, m), and the track is cut there into tracklets.
- **Merged**: tracklets that overlap in time with a median move below ``same_person_m`` over the
  shared frames are one person seen twice (per frame, the one explained by more views).
- **Linked**: end to start (overlapping by at most 5 frames) where the gap g ≤ ``max_gap_s``·fps
  frames and the move fits the speed bound; greedily, smallest move first (each tracklet one
  predecessor, one successor).

The result, :class:`TrackletLinks`, says per candidate person and frame which track it takes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TrackletLinks", "chain_sources", "cut_tracklets", "frame_sources", "keypoint_move", "link_ends",
           "link_tracklets", "merge_duplicates", "person_frames", "person_points", "track_centres"]

#: Frames by which a tracklet may overlap the end of the one it continues.
MAX_OVERLAP = 5


@dataclass
class TrackletLinks:
    """Result of :func:`link_tracklets`.

    - ``sources`` (N, T) int: candidate person n takes, in frame t, track ``sources[n, t]`` of the
      association (−1: absent).
    - ``n_tracklets``: tracklets after cutting; ``n_links``: end-to-start links made.
    """

    sources: np.ndarray
    n_tracklets: int
    n_links: int


def track_centres(points: np.ndarray) -> np.ndarray:
    """(T, 3) median of each frame's triangulated keypoints (m, NaN where none); points (T, K, 3)."""
    out = np.full((points.shape[0], 3), np.nan)
    ok = np.isfinite(points).all(-1)
    for t in np.flatnonzero(ok.any(-1)):
        out[t] = np.median(points[t][ok[t]], axis=0)
    return out


def keypoint_move(Pa: np.ndarray, Pb: np.ndarray, min_shared: int = 3, perm=None) -> np.ndarray:
    """Displacement (m) between keypoint sets Pa, Pb (..., K, 3): the median over the keypoints
    both have of their distance (the subset a frame triangulates changes, its centre with it),
    the smaller of Pb as it is and with left and right exchanged (``perm``: a frame whose sides
    were triangulated the other way round has not moved); the distance of the centres where
    fewer than ``min_shared`` are shared. Shape (...)."""
    def med_of(Q):
        d = np.linalg.norm(Pa - Q, axis=-1)                        # (..., K), NaN where either lacks it
        ok = np.isfinite(d)
        with np.errstate(all="ignore"):
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                return np.where(ok.sum(-1) >= min_shared, np.nanmedian(np.where(ok, d, np.nan), axis=-1), np.nan)

    med = med_of(Pb)
    if perm is not None:
        med = np.fmin(med, med_of(Pb[..., perm, :]))
    ca = np.nanmedian(np.where(np.isfinite(Pa), Pa, np.nan), axis=-2) if np.isfinite(Pa).any() else np.nan
    cb = np.nanmedian(np.where(np.isfinite(Pb), Pb, np.nan), axis=-2) if np.isfinite(Pb).any() else np.nan
    return np.where(np.isfinite(med), med, np.linalg.norm(np.asarray(ca) - np.asarray(cb), axis=-1))


def cut_tracklets(assoc, fps: float, max_speed: float, jump_margin: float, perm=None) -> list:
    """Every track cut at its switches: list of (track h, frames (N,) ascending). ``max_speed``
    m/s, ``jump_margin`` m."""
    out = []
    for h in range(assoc.n_people):
        c = track_centres(assoc.points[:, h])
        pres = np.flatnonzero(assoc.present[:, h] & np.isfinite(c[:, 0]))
        if not len(pres):
            continue
        start = 0
        P = assoc.points[:, h]
        for i in range(1, len(pres)):
            g = pres[i] - pres[i - 1]
            if keypoint_move(P[pres[i]], P[pres[i - 1]], perm=perm) > max_speed * g / fps + jump_margin:
                out.append((h, pres[start:i]))
                start = i
        out.append((h, pres[start:]))
    return out


def person_frames(person) -> np.ndarray:
    """Sorted frames of a person (a list of (track h, frames))."""
    return np.unique(np.concatenate([f for _, f in person]))


def person_points(person, points: np.ndarray) -> np.ndarray:
    """(T, K, 3) m: a person's keypoints per frame (NaN where absent); ``points`` (T, N, K, 3) the
    association's."""
    T, _, K, _ = points.shape
    out = np.full((T, K, 3), np.nan)
    for h, f in person:
        out[f] = points[f, h]
    return out


def merge_duplicates(pieces, points: np.ndarray, same_person_m: float, perm=None) -> list:
    """People from tracklets ``pieces`` (list of (track h, frames)): one per tracklet, then any two
    overlapping in time whose median move (m) over the shared frames is below ``same_person_m``
    merged, until none is left. Returns a list of people, each a list of (track h, frames)."""
    persons = [[(h, f)] for h, f in pieces]
    merged = True
    while merged:  # duplicates: overlapping in time, same place
        merged = False
        for a in range(len(persons)):
            for b in range(a + 1, len(persons)):
                fa, fb = person_frames(persons[a]), person_frames(persons[b])
                both = np.intersect1d(fa, fb)
                if not len(both):
                    continue
                d = keypoint_move(person_points(persons[a], points)[both], person_points(persons[b], points)[both],
                                  perm=perm)
                if np.median(d) < same_person_m:
                    persons[a] = persons[a] + persons[b]
                    del persons[b]
                    merged = True
                    break
            if merged:
                break
    return persons


def _views(assoc, h, frames) -> np.ndarray:
    return (assoc.index[:, frames, h] >= 0).sum(0)


def frame_sources(persons, assoc) -> list:
    """Per person, (T,) int: the track it takes per frame (−1 none); where its pieces overlap, the
    one seen by more views."""
    T = assoc.index.shape[1]
    out = []
    for p in persons:
        src = np.full(T, -1)
        best = np.zeros(T)
        for h, f in p:
            v = _views(assoc, h, f)
            better = v > best[f]
            src[f[better]], best[f[better]] = h, v[better]
        out.append(src)
    return out


def link_ends(srcs, persons, points: np.ndarray, fps: float, max_speed: float, jump_margin: float,
              max_gap_s: float, perm=None) -> dict:
    """Links end → start between people (``srcs``: their (T,) sources; ``persons``: their pieces;
    ``points`` (T, N, K, 3) m): b continues a where b starts after a starts and ends after a ends,
    overlapping a's end by ≤ :data:`MAX_OVERLAP` frames, across a gap g ≤ ``max_gap_s``·fps frames
    with a move ≤ ``max_speed``·g/fps + ``jump_margin``; greedily, smallest move first, each person
    one predecessor and one successor. Returns {a: b}."""
    max_gap = max(1, int(round(max_gap_s * fps)))
    order = []
    for a, sa in enumerate(srcs):
        fa = np.flatnonzero(sa >= 0)
        pa = person_points(persons[a], points)
        for b, sb in enumerate(srcs):
            if a == b:
                continue
            fb = np.flatnonzero(sb >= 0)
            # b starts after a starts and ends after a ends, overlapping a's end by ≤ MAX_OVERLAP frames
            if not (fb[0] > fa[0] and fb[-1] > fa[-1] and fb[0] > fa[-1] - MAX_OVERLAP):
                continue
            pb = person_points(persons[b], points)
            options = []                       # (frame of a, frame of b): just before b starts, just after a ends
            before = fa[fa < fb[0]]
            if len(before):
                options.append((int(before[-1]), int(fb[0])))
            after = fb[fb > fa[-1]]
            if len(after):
                options.append((int(fa[-1]), int(after[0])))
            for ta, tb in options:
                g = tb - ta
                if g > max_gap:
                    continue
                d = float(keypoint_move(pb[tb], pa[ta], perm=perm))
                if d <= max_speed * g / fps + jump_margin:
                    order.append((d, a, b))
                    break
    nxt, prv = {}, {}
    for d, a, b in sorted(order):
        if a in nxt or b in prv:
            continue
        # no cycles possible: links go forward in time
        nxt[a], prv[b] = b, a
    return nxt


def chain_sources(srcs, nxt: dict, T: int) -> np.ndarray:
    """(N, T) int: the chains of linked people (``nxt`` {a: b}), each taking per frame the track
    of the chain member present there (a later member wins)."""
    prv = {b: a for a, b in nxt.items()}
    chains = []
    for a in range(len(srcs)):
        if a in prv:
            continue
        chain, x = [a], a
        while x in nxt:
            x = nxt[x]
            chain.append(x)
        chains.append(chain)
    sources = []
    for chain in chains:
        s = np.full(T, -1)
        for a in chain:
            s = np.where(srcs[a] >= 0, srcs[a], s)
        sources.append(s)
    return np.array(sources).reshape(-1, T)


def link_tracklets(assoc, *, fps: float, max_speed: float, jump_margin: float, same_person_m: float,
                   max_gap_s: float, perm=None) -> TrackletLinks:
    """The association's tracks cut, merged and relinked (module docstring); speeds m/s,
    distances m, ``max_gap_s`` s, ``fps`` frames per second."""
    T = assoc.index.shape[1]
    pieces = cut_tracklets(assoc, fps, max_speed, jump_margin, perm)
    persons = merge_duplicates(pieces, assoc.points, same_person_m, perm)
    srcs = frame_sources(persons, assoc)
    nxt = link_ends(srcs, persons, assoc.points, fps, max_speed, jump_margin, max_gap_s, perm)
    return TrackletLinks(chain_sources(srcs, nxt, T), len(pieces), len(nxt))

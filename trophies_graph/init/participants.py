"""Who is who: the participants of a multi-view recording, with stable ids, and the bystanders.

Input: every detection of every calibrated static camera (``OpenPoseDetections``-like
keypoints (C, T, P, K, 3) [u, v, c] px of the calibrated image), the cameras
(:class:`~trophies_graph.session.CameraInfo` with a static ``w_T_c``), optionally each
detection's box (C, T, P, 4). World z up, metres; ``fps`` frames per second.

1. **Multi-view tracks**: :func:`trophies_graph.init.association.associate` with every track
   (``n_people=None``) — per frame, hypotheses of detections in ≥ 2 views that triangulate
   consistently, linked over frames by a shortest path.
2. **Track switches repaired**: that path may jump from one person to another (through a few
   frames where neither is seen well, or from a leftover detection). Each track's centre
   c_t (median of its triangulated keypoints, m) is followed; between consecutive present
   frames t₁ < t₂ a move ‖c_t₂ − c_t₁‖ > ``max_speed`` · (t₂ − t₁)/fps + ``jump_margin`` is a
   switch: the track is cut there into *tracklets*. Tracklets that overlap in time with centres
   within ``same_person_m`` (median over the shared frames) are one person seen twice: merged
   (per frame, the one explained by more views). Tracklets are then linked into people, end to
   start (overlapping by at most 5 frames), where the gap g ≤ ``max_gap_s``·fps frames and the
   move fits the speed bound; greedily, smallest move first (each tracklet one predecessor, one
   successor).
3. **Capture volume**: a person is a participant when, in at least half of its frames, its centre
   projects inside the images of ≥ ``volume_views`` cameras (default min(3, C)) — the region the
   rig covers; and it is seen by ≥ 2 cameras in ≥ ``min_frames`` frames. Others (a bystander in
   the background that two cameras happen to see) are not reconstructed, and are listed.
4. **Views assigned**: the association gives each person, greedily one person after the other,
   every detection that lies within its threshold of that person — so where one participant
   stands behind the other in a view, the first found may take the other's detection. Each view
   and frame is therefore assigned again, jointly: the cost of detection j for participant h is
   the median pixel distance of j's keypoints to h's triangulated keypoints projected into the
   view (at t, or the nearest frame with points within ``near_frames``); the assignment of least
   total cost (each detection to one participant) keeps the pairs under ``assign_px`` (default
   half the association's ``threshold_px``) whose cost is below ``ambiguity`` × the detection's
   cost for the next participant (a detection that fits two people about equally — a mixture of
   both, or one hidden behind the other — is nobody's).
5. **Outlier keypoints**: a keypoint more than half ``threshold_px`` from the point that the
   other views triangulate (at least two of them agreeing) is dropped from the participant's
   detection (a limb of the other person, a guess behind an occluder) — unless
   ``drop_outliers`` is off. This also
   gives a participant the views where no consistent pair seeded a hypothesis.
6. **Ids**: ``p0, p1, …`` by first appearance (ties: more frames first); at most ``max_people``
   participants (the most observed; the others are listed with a warning).
7. **Bystanders**: the detections (≥ ``min_keypoints`` keypoints with confidence ≥
   ``min_confidence``) no participant took and whose box does not overlap a participant's
   projected box (IoU < 0.3: those are the participant's unusable detections), linked per camera over frames by box overlap into
   2D tracks: ``{"camera", "frames", "box"}`` (box: the median [u_min, v_min, u_max, v_max] px),
   plus ``reason`` and, for a multi-view person outside the capture volume, ``seen_by``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from trophies_graph.body.layouts import mirror_index
from trophies_graph.camera import project, undistort_pixels
from trophies_graph.detect.frontend import session_from_detections
from trophies_graph.detect.protocol import boxes_from_keypoints
from trophies_graph.errors import InputError
from trophies_graph.init.association import Association, associate, nanmedian, reprojection_errors, triangulate_views
from trophies_graph.init.tracklets import link_tracklets, track_centres

__all__ = ["NobodyFound", "People", "find_people", "mirror_permutation", "people_session", "select_people",
           "triangulate_robust"]


class NobodyFound(InputError):
    """No participant: nobody is seen consistently by two or more cameras."""


@dataclass
class People:
    """Result of :func:`find_people`.

    - ``association``: :class:`~trophies_graph.init.association.Association` of the H
      participants (index (C, T, H) detection per camera and frame, −1 none; uv, conf, points …).
    - ``ids`` (H,): ``p0, p1, …``.
    - ``bystanders``: list of dicts ``camera``, ``frames`` (video-frame-free session frame
      indices), ``box``, ``reason``, optional ``seen_by`` (cameras of a multi-view bystander).
    - ``bystander_detections`` (C, T, P) bool: the detections reported as bystanders.
    - ``warnings``: messages naming cameras and frames (nobody in a frame, a camera that never
      sees a participant, people over ``max_people``).
    - ``info``: tracklets, links, per-person summary.
    """

    association: object
    ids: tuple[str, ...]
    bystanders: list
    bystander_detections: np.ndarray
    warnings: list = field(default_factory=list)
    info: dict = field(default_factory=dict)

    @property
    def n_people(self) -> int:
        return len(self.ids)


def _ranges(frames) -> str:
    """'0-3, 7, 9-12' for sorted integer frames."""
    frames = sorted(int(f) for f in frames)
    if not frames:
        return "none"
    out, start, prev = [], frames[0], frames[0]
    for f in frames[1:] + [None]:
        if f is not None and f == prev + 1:
            prev = f
            continue
        out.append(f"{start}" if start == prev else f"{start}-{prev}")
        if f is not None:
            start = prev = f
    return ", ".join(out)


def select_people(assoc, sources) -> object:
    """A new Association whose person h takes, in frame t, person ``sources[h][t]`` of ``assoc``
    (−1: absent). ``sources`` (H, T) int."""
    src = np.asarray(sources, dtype=np.int64).reshape(-1, assoc.index.shape[1])
    H, T = src.shape
    C, _, _, K = assoc.keypoint_index.shape
    ok = src >= 0
    s = np.maximum(src, 0)
    tt = np.arange(T)[None, :]

    def pick(a, frame_axis, fill):
        a = np.moveaxis(a, (frame_axis, frame_axis + 1), (0, 1))       # (T, H_old, ...)
        out = a[tt, s]                                                  # (H, T, ...)
        out = np.where(ok.reshape(ok.shape + (1,) * (out.ndim - 2)), out, fill)
        return np.moveaxis(out, (1, 0), (frame_axis, frame_axis + 1))

    return Association(
        index=pick(assoc.index, 1, -1), keypoint_index=pick(assoc.keypoint_index, 1, -1),
        uv=pick(assoc.uv, 1, np.nan), conf=pick(assoc.conf, 1, 0.0), points=pick(assoc.points, 0, np.nan),
        view_error_px=pick(assoc.view_error_px, 1, np.nan), cost=pick(assoc.cost, 0, np.nan),
        present=pick(assoc.present, 0, False), merged=pick(assoc.merged, 1, 0))


@dataclass
class _Views:
    """What :func:`find_people` works on: C calibrated static cameras, T frames, P detections of
    K keypoints.

    - ``kp`` (C, T, P, K, 3) [u, v, c] calibrated px; ``layout``: the keypoints' or None.
    - ``names`` (C,) camera names; ``intr`` (C,) intrinsics; ``w_T_c`` (C, 4, 4) camera → world.
    - ``seen`` (C, T, P, K) bool: keypoint finite with confidence ≥ ``min_confidence``;
      ``real`` (C, T, P) bool: a detection with ≥ ``min_keypoints`` seen keypoints.
    - ``boxes`` (C, T, P, 4) [u_min, v_min, u_max, v_max] px; ``fps`` frames per second.
    """

    kp: np.ndarray
    layout: str | None
    names: tuple[str, ...]
    intr: list
    w_T_c: np.ndarray
    seen: np.ndarray
    real: np.ndarray
    boxes: np.ndarray
    fps: float


def _read_views(detections, cameras, layout, boxes, fps, max_people, min_confidence, min_keypoints) -> _Views:
    """The checked input of :func:`find_people` (its arguments of the same names)."""
    kp = np.asarray(getattr(detections, "keypoints", detections), dtype=np.float64)
    layout = getattr(detections, "layout", layout)
    if kp.ndim != 5 or kp.shape[-1] != 3:
        raise InputError(f"detections: expected keypoints C×T×P×K×3, got shape {kp.shape}")
    C, T, P, K, _ = kp.shape
    names = tuple(c.name for c in cameras)
    if len(names) != C:
        raise InputError(f"cameras: {len(names)} for detections of {C} cameras")
    for cam in cameras:
        if not cam.static or cam.w_T_c is None or np.asarray(cam.w_T_c).ndim != 2:
            raise InputError(f"find_people: camera {cam.name!r} needs a static calibrated pose (a calibration file)")
    if C < 2:
        raise InputError("find_people: people are matched across views; this needs at least 2 calibrated cameras")
    if max_people is not None and (not isinstance(max_people, (int, np.integer)) or max_people < 1):
        raise InputError(f"max_people: a positive integer or None, got {max_people!r}")
    fps = float(fps) if fps else 30.0
    intr = [c.intrinsics for c in cameras]
    w_T_c = np.stack([np.asarray(c.w_T_c, dtype=np.float64) for c in cameras])
    conf = np.nan_to_num(kp[..., 2], nan=0.0)
    seen = np.isfinite(kp[..., :2]).all(-1) & (conf >= min_confidence)
    real = seen.sum(-1) >= min_keypoints                                        # (C, T, P)
    if boxes is None:
        boxes = np.stack([np.stack([boxes_from_keypoints(kp[c, t, :, :, :2]) for t in range(T)]) for c in range(C)])
    boxes = np.asarray(boxes, dtype=np.float64)
    return _Views(kp, layout, names, intr, w_T_c, seen, real, boxes, fps)


def _multi_view_tracks(views: _Views, min_confidence, threshold_px, min_keypoints, association_options) -> Association:
    """Stage 1: every multi-view track of :func:`~trophies_graph.init.association.associate`, its
    points triangulated robustly (the association's own triangulation takes every keypoint, wrong
    ones too; inliers within half ``threshold_px``)."""
    assoc = associate(views.kp, views.intr, views.w_T_c, n_people=None, min_confidence=min_confidence,
                      threshold_px=threshold_px, min_keypoints=min_keypoints, min_frames=2,
                      **(association_options or {}))
    if assoc.n_people:
        assoc = _retriangulate(assoc, views.intr, views.w_T_c, 0.5 * threshold_px, min_confidence)
    return assoc


@dataclass
class _Candidates:
    """Stage 3's verdict on the N relinked candidates.

    - ``info``: per candidate a dict (``frames``, ``views_median``, ``frames_two_views``,
      ``in_volume_fraction``, ``cameras``, ``centre_m`` (3,) m, ``status``).
    - ``keep``: the participants (candidate indices); ``outside``: the others seen by ≥ 2 cameras
      in some frame; ``volume_views``: cameras the centre must project into.
    """

    info: list
    keep: list
    outside: list
    volume_views: int


def _capture_volume(cand, sources: np.ndarray, views: _Views, volume_views, min_frames) -> _Candidates:
    """Stage 3: a candidate (person n of ``cand``, present where ``sources`` (N, T) ≥ 0) is a
    participant when its centre projects inside ≥ ``volume_views`` images in at least half of its
    frames and it is seen by ≥ 2 cameras in ≥ min(``min_frames``, T) frames."""
    C, T = views.kp.shape[:2]
    vv = min(3, C) if volume_views is None else int(volume_views)
    info_people, keep, outside = [], [], []
    for h in range(len(sources)):
        pres = np.flatnonzero(sources[h] >= 0)
        views_h = (cand.index[:, pres, h] >= 0).sum(0)
        c = track_centres(cand.points[:, h])
        inside = np.zeros(len(pres), dtype=int)
        for i, k in enumerate(views.intr):
            good = np.isfinite(c[pres]).all(-1)
            pj = project(k, views.w_T_c[i], np.where(good[:, None], c[pres], 0.0))
            u, v = pj.uv[:, 0], pj.uv[:, 1]
            inside += (good & pj.valid & (u >= 0) & (v >= 0) & (u <= k.width - 1) & (v <= k.height - 1)).astype(int)
        in_volume = float(np.mean(inside >= vv)) if len(pres) else 0.0
        multi = int((views_h >= 2).sum())
        cams_seen = [views.names[i] for i in range(C) if (cand.index[i, pres, h] >= 0).any()]
        rec = {"frames": [int(f) for f in pres], "views_median": float(np.median(views_h)) if len(pres) else 0.0,
               "frames_two_views": multi, "in_volume_fraction": in_volume, "cameras": cams_seen,
               "centre_m": np.nanmedian(c[pres], axis=0).tolist() if len(pres) else [np.nan] * 3}
        info_people.append(rec)
        rec["status"] = ("participant" if multi >= min(min_frames, T) and in_volume >= 0.5 else
                         "outside the capture volume" if in_volume < 0.5 else
                         f"seen by two or more cameras in fewer than {min_frames} frames")
        if rec["status"] == "participant":
            keep.append(h)
        elif multi >= 1:
            outside.append(h)
    return _Candidates(info_people, keep, outside, vv)


def _choose_ids(cands: _Candidates, max_people) -> tuple[list, list, list]:
    """Stage 6: (participants in id order (by first appearance, ties: more frames first), those
    over ``max_people`` (the least observed), one warning per person over)."""
    info_people = cands.info
    keep = sorted(cands.keep, key=lambda h: -len(info_people[h]["frames"]))
    over, warnings = [], []
    if max_people is not None and len(keep) > max_people:
        over = keep[max_people:]
        keep = keep[:max_people]
        for h in over:
            r = info_people[h]
            warnings.append(f"more people than max_people={max_people}: a person seen by {', '.join(r['cameras'])} "
                            f"in frames {_ranges(r['frames'])} is not reconstructed (raise --max-people to keep it)")
    keep.sort(key=lambda h: (info_people[h]["frames"][0], -len(info_people[h]["frames"])))
    return keep, over, warnings


@dataclass
class _Assigned:
    """Stages 4–5: the participants' association (H people, or None without any) after the joint
    view assignment, side fixes and outlier removal; ``used`` (C, T, P) bool: detections a
    participant takes (whole or some keypoints); ``near`` (C, T, P) bool: detections nobody took
    that overlap a participant's projected box; counts of views reassigned, views mirrored and
    keypoints dropped."""

    people: object
    used: np.ndarray
    near: np.ndarray
    filled: int = 0
    flipped: int = 0
    dropped: int = 0


def _unmirror(people, perm, views: _Views, tau, min_confidence, min_keypoints):
    """(association, views flipped) by :func:`_fix_mirrored`; unchanged without a layout."""
    if perm is None:
        return people, 0
    return _fix_mirrored(people, perm, views.intr, views.w_T_c, tau, min_confidence, min_keypoints)


def _refine_views(people, views: _Views, perm, *, threshold_px, assign_px, min_confidence, min_keypoints,
                  near_frames, ambiguity, drop_outliers):
    """Stages 4–5 on the participants: twice (sides put right, points from the kept views, views
    from the points), then sides once more and the points with outlier keypoints dropped.
    Returns (association, views reassigned, views mirrored, keypoints dropped)."""
    tau = 0.5 * threshold_px if assign_px is None else assign_px
    half = 0.5 * threshold_px
    filled = flipped = 0
    for _ in range(2):  # sides, then points from the kept views, then views from the points
        people, n = _unmirror(people, perm, views, half, min_confidence, min_keypoints)
        flipped += n
        people = _retriangulate(people, views.intr, views.w_T_c, half, min_confidence)
        people, n = _assign_views(people, views.kp, views.seen, views.real, views.intr, views.w_T_c, tau, near_frames,
                                  min_keypoints, ambiguity, perm)
        filled += n
    people, n = _unmirror(people, perm, views, half, min_confidence, min_keypoints)
    flipped += n
    people, dropped = _retriangulate(people, views.intr, views.w_T_c, half, min_confidence, True) \
        if drop_outliers else (_retriangulate(people, views.intr, views.w_T_c, half, min_confidence), 0)
    return people, filled, flipped, dropped


def _taken_detections(people, shape) -> np.ndarray:
    """(C, T, P) bool: the detections the participants take, whole or some of their keypoints."""
    C = shape[0]
    used = np.zeros(shape, bool)
    for c in range(C):
        for h in range(people.n_people):
            for t in np.flatnonzero(people.keypoint_index[c, :, h].max(-1) >= 0):
                used[c, t, np.unique(people.keypoint_index[c, t, h][people.keypoint_index[c, t, h] >= 0])] = True
            ts = np.flatnonzero(people.index[c, :, h] >= 0)
            used[c, ts, people.index[c, ts, h]] = True
    return used


def _assign_participants(people, views: _Views, perm, **options) -> _Assigned:
    """Stages 4–5 (``options``: :func:`_refine_views`'s), and which detections are then taken or
    near a participant (ambiguous: nobody's, and no bystander either)."""
    shape = views.real.shape
    if people is None or not people.n_people:
        return _Assigned(people, np.zeros(shape, bool), np.zeros(shape, bool))
    people, filled, flipped, dropped = _refine_views(people, views, perm, **options)
    used = _taken_detections(people, shape)
    # near a participant but nobody's (ambiguous): not a bystander either
    near = _near_participants(people, views.boxes, views.real & ~used, views.intr, views.w_T_c)
    return _Assigned(people, used, near, filled, flipped, dropped)


def _bystanders(views: _Views, assigned: _Assigned, cand, cands: _Candidates, over, max_people):
    """Stage 7: (bystander tracks, the bystander detections (C, T, P) bool): what nobody took and
    no participant is near; a multi-view candidate's detections say why (``cand``: the candidates'
    association; ``over``: candidates over ``max_people``)."""
    C = views.real.shape[0]
    bystander = views.real & ~assigned.used & ~assigned.near
    reason = {}
    for h in cands.outside + over:
        for c in range(C):
            for t in np.flatnonzero(cand.index[c, :, h] >= 0):
                j = cand.index[c, t, h]
                if bystander[c, t, j]:
                    reason[(c, t, j)] = ((cands.info[h]["status"] if h in cands.outside else
                                          f"over max_people={max_people}"), cands.info[h]["cameras"])
    return _bystander_tracks(bystander, views.boxes, views.names, reason), bystander


def _coverage_warnings(people, n_people: int, views: _Views) -> list:
    """Warnings: nobody at all, frames with no participant, cameras that never see one."""
    warnings = []
    if n_people == 0:
        warnings.append("nobody is seen consistently by two or more cameras: no participant to reconstruct")
        return warnings
    nobody = np.flatnonzero(~(people.index >= 0).any(axis=(0, 2)))
    if len(nobody):
        warnings.append(f"frames with no participant in any camera: {_ranges(nobody)}")
    for c in range(len(views.names)):
        if not (people.index[c] >= 0).any():
            warnings.append(f"camera {views.names[c]!r} never sees a participant"
                            + (" (no detection at all)" if not views.real[c].any() else ""))
    return warnings


def find_people(detections, cameras, *, layout: str | None = None, boxes=None, fps: float | None = None, max_people: int | None = None,
                min_confidence: float = 0.3, threshold_px: float = 60.0, min_keypoints: int = 5,
                max_speed: float = 3.0, jump_margin: float = 0.25, same_person_m: float = 0.3,
                max_gap_s: float = 1.0, min_frames: int = 5, volume_views: int | None = None,
                assign_px: float | None = None, ambiguity: float = 0.7, near_frames: int = 3,
                drop_outliers: bool = True, association_options: dict | None = None) -> People:
    """The participants and the bystanders of ``detections`` (module docstring).

    ``detections``: an ``OpenPoseDetections`` (or (C, T, P, K, 3) keypoints) in calibrated
    pixels; ``cameras``: C ``CameraInfo`` with static poses (their first pose source), in the
    detections' order. ``layout``: the keypoints' layout (default the detections'; needed to put
    left/right swaps right). ``boxes`` (C, T, P, 4) or None (the keypoints' boxes). ``fps``: frame
    rate (default 30). ``min_frames``: frames with ≥ 2 views a participant needs (at most T). ``min_confidence``,
    ``threshold_px``, ``min_keypoints``: as :func:`~trophies_graph.init.association.associate`
    (``association_options`` adds others). Speeds in m/s, distances in m, times in s.
    """
    views = _read_views(detections, cameras, layout, boxes, fps, max_people, min_confidence, min_keypoints)
    # 1. multi-view tracks; 2. cut at switches, duplicates merged, relinked over gaps
    assoc = _multi_view_tracks(views, min_confidence, threshold_px, min_keypoints, association_options)
    perm = mirror_permutation(views.layout) if views.layout is not None else None
    links = link_tracklets(assoc, fps=views.fps, max_speed=max_speed, jump_margin=jump_margin,
                           same_person_m=same_person_m, max_gap_s=max_gap_s, perm=perm)
    cand = select_people(assoc, links.sources) if len(links.sources) else None
    # 3. capture volume; 6. ids (at most max_people)
    cands = _capture_volume(cand, links.sources, views, volume_views, min_frames)
    keep, over, warnings = _choose_ids(cands, max_people)
    ids = tuple(f"p{i}" for i in range(len(keep)))
    people = select_people(cand, _identity_sources(links.sources, keep)) if keep else None
    # 4.–5. each view's detections assigned jointly, sides put right, outlier keypoints dropped
    assigned = _assign_participants(people, views, perm, threshold_px=threshold_px, assign_px=assign_px,
                                    min_confidence=min_confidence, min_keypoints=min_keypoints,
                                    near_frames=near_frames, ambiguity=ambiguity, drop_outliers=drop_outliers)
    # 7. bystanders: what nobody took and no participant is near
    bystanders, bystander = _bystanders(views, assigned, cand, cands, over, max_people)
    warnings += _coverage_warnings(assigned.people, len(ids), views)
    info = {"tracks": assoc.n_people, "ambiguous_detections": int(assigned.near.sum()),
            "tracklets": links.n_tracklets, "links": links.n_links, "views_reassigned": int(assigned.filled),
            "views_mirrored": int(assigned.flipped), "outlier_keypoints_dropped": int(assigned.dropped),
            "candidates": cands.info, "kept": [int(h) for h in keep], "outside_volume": [int(h) for h in cands.outside],
            "volume_views": cands.volume_views}
    return People(assigned.people, ids, bystanders, bystander, warnings, info)


def people_session(raw, *, min_confidence: float = 0.0, **options):
    """(Session, :class:`People`): every participant of ``raw`` (a
    :class:`~trophies_graph.detect.frontend.RawDetections` with calibrated static cameras),
    found by :func:`find_people` (``options``: its keywords; ``fps`` defaults to the videos'),
    as one session with masks (:func:`~trophies_graph.detect.frontend.session_from_detections`).
    Raises :class:`NobodyFound` when nobody is seen consistently by two or more cameras."""
    if raw.calibration is None:
        raise InputError("every participant: people are matched across views by the cameras' geometry, which "
                         "needs a calibration file")
    options.setdefault("fps", raw.fps)
    people = find_people(raw.detections, raw.cameras, boxes=raw.boxes, **options)
    if people.n_people == 0:
        raise NobodyFound("nobody is seen consistently by two or more cameras, so there is no one to reconstruct"
                          + (f" ({'; '.join(people.warnings)})" if people.warnings else ""))
    session = session_from_detections(raw, people.association, person_id=people.ids, min_confidence=min_confidence)
    return session, people


def _identity_sources(sources, keep):
    """(len(keep), T) rows of an identity selection: person i of the new association takes,
    in each frame where candidate ``keep[i]`` is present, that candidate."""
    T = sources.shape[1]
    out = np.full((len(keep), T), -1)
    for i, h in enumerate(keep):
        out[i, sources[h] >= 0] = h
    return out


def triangulate_robust(uv, conf, intrinsics, w_T_c, *, threshold_px: float = 30.0, min_confidence: float = 0.3):
    """Keypoints triangulated per frame, robust to wrong views and wrong keypoints.

    ``uv`` (C, T, K, 2) px (NaN = missing), ``conf`` (C, T, K), C static cameras. For every
    frame and keypoint, each pair of views seeds a point (confidence-weighted ray intersection);
    the seed of least Σ_views min(e², τ²) (e its reprojection error, τ = ``threshold_px``) wins
    and is refitted over its inliers (e < τ), twice. Returns (points (T, K, 3) m, NaN with fewer
    than two inliers; inlier (C, T, K) bool; errors (C, T, K) px against the points, NaN where
    unobserved)."""
    C, T, K, _ = uv.shape
    obs = np.isfinite(uv).all(-1) & (conf >= min_confidence) & (conf > 0)
    rays = np.zeros((T, C, K, 3))
    for i, k in enumerate(intrinsics):
        m = obs[i]
        if m.any():
            und = undistort_pixels(k, uv[i][m])
            d = und.rays @ w_T_c[i, :3, :3].T
            r = rays[:, i]
            r[m] = np.where(und.converged[:, None], d, 0.0)
            rays[:, i] = r
            obs[i][m] &= und.converged
    w = np.transpose(np.where(obs, np.maximum(conf, 1e-3), 0.0), (1, 0, 2))      # (T, C, K)
    centres = np.broadcast_to(w_T_c[:, :3, 3], (T, C, 3))

    def errors(X):
        return np.stack([reprojection_errors(intrinsics[i], w_T_c[i], X, uv[i]) for i in range(C)])  # (C, T, K)

    tau = float(threshold_px)
    best_score = np.full((T, K), np.inf)
    best = np.full((T, K, 3), np.nan)
    for i in range(C):
        for j in range(i + 1, C):
            m = np.zeros((1, C, 1))
            m[0, [i, j]] = 1.0
            X = triangulate_views(rays, w * m, centres)
            e = errors(X)
            score = np.where(obs, np.minimum(np.nan_to_num(e, nan=tau) ** 2, tau ** 2), 0.0).sum(0)
            score = np.where(np.isfinite(X).all(-1), score, np.inf)
            better = score < best_score
            best_score[better], best[better] = score[better], X[better]
    X = best
    for _ in range(2):
        inl = obs & (errors(X) < tau)
        X2 = triangulate_views(rays, w * np.transpose(inl, (1, 0, 2)), centres)
        X = np.where(np.isfinite(X2), X2, np.nan)
    e = errors(X)
    inl = obs & (e < tau)
    X[inl.sum(0) < 2] = np.nan
    return X, inl, np.where(obs, e, np.nan)


def _retriangulate(people, intr, w_T_c, tau, min_confidence, drop_outliers: bool = False):
    """The participants' points from their assigned keypoints (:func:`triangulate_robust`) and
    each view's median error against them; ``drop_outliers``: keypoints farther than ``tau``
    from a point that two other views agree on are removed (uv NaN, conf 0)."""
    pts = np.full(people.points.shape, np.nan)
    verr = np.full(people.view_error_px.shape, np.nan)
    dropped = 0
    for h in range(people.n_people):
        X, inl, e = triangulate_robust(people.uv[:, :, h], people.conf[:, :, h], intr, w_T_c, threshold_px=tau,
                                       min_confidence=min_confidence)
        pts[:, h] = X
        if drop_outliers:
            others = inl.sum(0)[None] - inl                                   # inliers among the other views
            bad = np.isfinite(e) & (e >= tau) & (others >= 2)
            if bad.any():
                uv, conf, kidx = people.uv.copy(), people.conf.copy(), people.keypoint_index.copy()
                uv[:, :, h][bad] = np.nan
                conf[:, :, h][bad] = 0.0
                kidx[:, :, h][bad] = -1
                people = dataclasses.replace(people, uv=uv, conf=conf, keypoint_index=kidx)
                dropped += int(bad.sum())
                e = np.where(bad, np.nan, e)
        verr[:, :, h] = np.where(people.index[:, :, h] >= 0, nanmedian(e, 2), np.nan)
    people = dataclasses.replace(people, points=pts, view_error_px=verr)
    return (people, dropped) if drop_outliers else people


def mirror_permutation(layout: str) -> np.ndarray:
    """(K,) index array that swaps the left and right keypoints of ``layout`` (others stay)."""
    return np.asarray(mirror_index(layout), dtype=np.int64)


def _fix_mirrored(people, perm, intr, w_T_c, tau, min_confidence, min_keypoints):
    """Views whose left and right keypoints are swapped (a detector seeing a person from behind
    may label the sides the other way round): per camera, frame and participant, the detection's
    median error against the points triangulated from the *other* views, as given and with
    left/right exchanged (``perm``); the exchange is kept where it halves the error. Returns
    (association, views flipped)."""
    C, T, H, K = people.conf.shape
    uv, conf = people.uv.copy(), people.conf.copy()
    kidx = people.keypoint_index.copy()
    if (perm == np.arange(K)).all():
        return people, 0
    n = 0
    for h in range(H):
        for c in range(C):
            rows = np.flatnonzero(people.index[c, :, h] >= 0)
            if not len(rows):
                continue
            others = np.ones(C, bool)
            others[c] = False
            if (people.index[others][:, rows, h] >= 0).sum(0).max(initial=0) < 2:
                continue
            X, _, _ = triangulate_robust(uv[others][:, rows, h], conf[others][:, rows, h],
                                         [k for i, k in enumerate(intr) if i != c], w_T_c[others],
                                         threshold_px=tau, min_confidence=min_confidence)
            z = uv[c, rows, h]
            ok = conf[c, rows, h] >= min_confidence
            e0 = np.where(ok, reprojection_errors(intr[c], w_T_c[c], X, z), np.nan)
            e1 = np.where(ok[:, perm], reprojection_errors(intr[c], w_T_c[c], X, z[:, perm]), np.nan)
            for r, t in enumerate(rows):
                a, b = e0[r][np.isfinite(e0[r])], e1[r][np.isfinite(e1[r])]
                if len(a) >= min_keypoints and len(b) >= min_keypoints and np.median(b) < 0.5 * np.median(a):
                    uv[c, t, h], conf[c, t, h], kidx[c, t, h] = uv[c, t, h, perm], conf[c, t, h, perm], kidx[c, t, h, perm]
                    n += 1
    return dataclasses.replace(people, uv=uv, conf=conf, keypoint_index=kidx), n


def _assign_views(people, kp, seen, real, intr, w_T_c, tau, near_frames, min_keypoints, ambiguity: float = 0.7,
                  perm=None):
    """Every view's detections given to the participants by one assignment per camera and frame
    (module docstring, step 4): cost = median pixel error of the detection's keypoints against the
    participant's triangulated keypoints projected into the view (at t, else the nearest frame
    within ``near_frames``), the smaller of the detection as given and with left and right
    exchanged (``perm``); pairs below ``tau`` px and below ``ambiguity`` × the detection's cost
    for the next participant, each detection to one participant at most (the Hungarian method on
    the costs). Returns (association, views changed)."""
    from scipy.optimize import linear_sum_assignment

    C, T, P, K, _ = kp.shape
    H = people.n_people
    index, kidx = people.index.copy(), people.keypoint_index.copy()
    uv, conf = people.uv.copy(), people.conf.copy()
    has_pts = np.isfinite(people.points).all(-1).sum(-1) >= min_keypoints      # (T, H)
    variants = [np.arange(K)] + ([np.asarray(perm)] if perm is not None and (np.asarray(perm) != np.arange(K)).any()
                                 else [])
    changed = 0
    for t in range(T):
        src = np.full(H, -1)
        for h in range(H):
            for dt in range(near_frames + 1):
                hit = [tt for tt in (t - dt, t + dt) if 0 <= tt < T and has_pts[tt, h]]
                if hit:
                    src[h] = hit[0]
                    break
        hs = np.flatnonzero(src >= 0)
        if not len(hs):
            continue
        for c in range(C):
            js = np.flatnonzero(real[c, t])
            cost = np.full((len(hs), max(len(js), 1)), np.inf)
            flip = np.zeros(cost.shape, dtype=int)
            for a, h in enumerate(hs):
                if not len(js):
                    break
                for v, order in enumerate(variants):
                    e = reprojection_errors(intr[c], w_T_c[c], people.points[src[h], h][None],
                                            kp[c, t, js][:, order, :2])
                    e = np.where(seen[c, t, js][:, order], e, np.nan)             # (n, K)
                    for b in range(len(js)):
                        ok = np.isfinite(e[b])
                        if ok.sum() >= min_keypoints:
                            m = float(np.median(e[b][ok]))
                            if m < cost[a, b]:
                                cost[a, b], flip[a, b] = m, v
            pick = {}
            if len(js) and np.isfinite(cost).any():
                rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e6))
                # a detection that fits another participant nearly as well is ambiguous (a mixture of
                # two people, or one hidden behind the other): nobody takes it
                second = np.array([np.sort(cost[:, q])[1] if len(hs) > 1 else np.inf for q in range(cost.shape[1])])
                pick = {int(hs[r]): (int(js[q]), int(flip[r, q])) for r, q in zip(rows, cols)
                        if cost[r, q] < tau and cost[r, q] < ambiguity * second[q]}
            for h in hs:
                d, v = pick.get(int(h), (-1, 0))
                if d == index[c, t, h] and v == 0:
                    continue
                changed += 1
                index[c, t, h] = d
                if d < 0:
                    kidx[c, t, h], uv[c, t, h], conf[c, t, h] = -1, np.nan, 0.0
                    continue
                order = variants[v]
                z = kp[c, t, d][order]
                ok = np.isfinite(z[:, :2]).all(-1) & (np.nan_to_num(z[:, 2]) > 0)
                kidx[c, t, h] = np.where(ok, d, -1)
                uv[c, t, h] = np.where(ok[:, None], z[:, :2], np.nan)
                conf[c, t, h] = np.where(ok, np.nan_to_num(z[:, 2]), 0.0)
    present = (index >= 0).any(0)
    return dataclasses.replace(people, index=index, keypoint_index=kidx, uv=uv, conf=conf, present=present), changed


def _near_participants(people, boxes, cand, intr, w_T_c, min_iou: float = 0.3) -> np.ndarray:
    """(C, T, P) bool: candidate detections ``cand`` whose box overlaps (IoU ≥ ``min_iou``)
    the box of some participant's projected points at that frame — a participant's detection
    too poor to use, not a bystander."""
    out = np.zeros(cand.shape, bool)
    for c, t, j in zip(*np.nonzero(cand)):
        for h in range(people.n_people):
            X = people.points[t, h]
            ok = np.isfinite(X).all(-1)
            if ok.sum() < 3:
                continue
            pr = project(intr[c], w_T_c[c], X[ok])
            q = pr.uv[pr.valid]
            if len(q) < 3:
                continue
            if _iou(np.r_[q.min(0), q.max(0)], boxes[c, t, j]) >= min_iou:
                out[c, t, j] = True
                break
    return out


def _iou(a, b) -> float:
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        return 0.0
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _bystander_tracks(mask, boxes, names, reason, max_gap: int = 5, min_iou: float = 0.3) -> list:
    """Per camera, the bystander detections ``mask`` (C, T, P) linked over frames by box
    overlap (≥ ``min_iou`` with the track's last box, within ``max_gap`` frames)."""
    C, T, P = mask.shape
    out = []
    for c in range(C):
        tracks = []                               # each: frames, boxes, last index
        for t in range(T):
            for j in np.flatnonzero(mask[c, t]):
                b = boxes[c, t, j]
                best, score = None, min_iou
                for tr in tracks:
                    if t - tr["frames"][-1] > max_gap or tr["frames"][-1] == t:
                        continue
                    s = _iou(tr["boxes"][-1], b)
                    if s >= score:
                        best, score = tr, s
                if best is None:
                    best = {"frames": [], "boxes": [], "keys": []}
                    tracks.append(best)
                best["frames"].append(t)
                best["boxes"].append(b)
                best["keys"].append((c, t, int(j)))
        for tr in tracks:
            why = [reason[k] for k in tr["keys"] if k in reason]
            rec = {"camera": names[c], "frames": [int(f) for f in tr["frames"]],
                   "box": np.nanmedian(np.array(tr["boxes"]), axis=0).round(1).tolist(),
                   "reason": why[0][0] if why else "seen by one camera only"}
            if why:
                rec["seen_by"] = list(why[0][1])
            out.append(rec)
    return out

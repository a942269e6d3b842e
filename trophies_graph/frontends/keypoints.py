"""2D keypoint detectors (ViTPose, RTMPose / mmpose, OpenPose, AlphaPose, COCO results) → session keypoints.

Fields read, per camera (one detector run per video):

- mmpose 0.x / ViTPose ``pose_results`` (one list per frame): instance dicts with
  ``keypoints`` (K, 3) = [x, y, score] (or (K, 2) with ``keypoint_scores`` (K,)), ``bbox``
  [x1, y1, x2, y2(, score)], optional ``track_id``;
- mmpose 1.x ``MMPoseInferencer`` predictions, as ``BaseMMPoseInferencer.postprocess`` /
  ``_finalize_video_processing`` write them (open-mmlab/mmpose,
  ``mmpose/apis/inferencers/base_mmpose_inferencer.py`` and ``split_instances`` in
  ``mmpose/structures/utils.py``, commit 759b39c13fea6ba094afc1fa932f51dc1b11cbf9): per image a
  file holding the list of its instances ``{keypoints (K, 2), keypoint_scores (K,), bbox
  [[x1, y1, x2, y2]], bbox_score}`` (one file per image in ``predictions/``: pass the file or
  the folder), per video one file ``[{frame_id, instances: [...]}, ...]``, or the returned
  dict's ``predictions`` (a list of per-image instance lists);
- OpenPose ``--write_json`` files ``{"people": [{pose_keypoints_2d: [x, y, c] · K, person_id}]}``:
  one file (one frame) or the folder (one file per frame);
- COCO keypoint results / annotations: records ``image_id``, flat ``keypoints`` [x, y, s] · K,
  ``score``, ``bbox`` [x, y, w, h], optional ``track_id``; COCO-WholeBody's 133-vector, or its
  body ``keypoints`` (17 × 3) with separate ``foot_kpts`` (6), ``face_kpts`` (68),
  ``lefthand_kpts`` and ``righthand_kpts`` (21 each), as mmpose's ``CocoWholeBodyMetric`` writes
  them; a COCO annotation file (``annotations`` + ``images``) orders its images by ``images``;
- AlphaPose results (MVIG-SJTU/AlphaPose ``alphapose/utils/pPose_nms.py`` ``write_json`` and
  ``alphapose/utils/writer.py``, commit c60106d19afb443e964df6f06ed1842962f5f1f7): COCO-style
  records with ``image_id`` the image's file name (``"9.jpg"``), ``score`` (the
  ``proposal_score``: mean + 1.25 × max keypoint score + box score), ``box`` [x, y, w, h], and
  ``idx``: a track id when it is a number (``--pose_track`` / PoseFlow), the box indices merged
  by pose NMS when it is a list (no identity then);
- arrays (numpy or torch, any device): ``keypoints`` (T, P, K, 2 | 3), ``keypoint_scores``
  (T, P, K), ``track_ids`` (T, P) (−1 = empty slot), ``bboxes`` (T, P, 4 | 5).

Frames: per-frame lists and arrays are frames in order (``frame_id`` when given); per-image files
(COCO / AlphaPose results, per-image folders) map images to frames explicitly (:mod:`.images`:
``image_ids``, else the distinct images in sorted order), never by taking an id as a frame number.

Pixels are those of the image the detector saw, mapped to the original image by ``to_image``
(2×3 affine, e.g. a resize) when given. Native layouts (:data:`NATIVE_LAYOUTS`): ``coco17``,
``coco_wholebody`` (133: body 17, feet 6, face 68, hands 2 × 21), ``halpe26``, ``body25``,
``body25b``, ``coco18``; they are mapped by keypoint name onto a session layout (default
:data:`DEFAULT_TARGET`: WholeBody → ``coco23`` = body + feet).

Score → confidence: a keypoint is missing when its score ≤ ``min_score`` (or its pixel is not
finite, or its box score < ``min_box_score``), else ``conf = clip(score · score_scale, 0, 1)``
(RTMPose's SimCC scores can exceed 1; COCO annotations' visibility 1 / 2 reads as 1).

People: detections carry a ``track_id`` (from a tracker) mapped to person ids by ``ids``
(a dict track id → person for every camera, or camera → dict; unmapped tracks are dropped), or
``str(track_id)`` without ``ids``. Without track ids, ``max_people=1`` keeps one detection per
(camera, frame) as ``person`` (:func:`pick_detection`: the detector's own score when every
detection has one, else the mean keypoint confidence); several people without ids are an error
(who is who across frames is unknown: a tracker's ids, or the multi-view association of
``trophies_graph.init.association.associated_session`` for OpenPose folders, decide).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from trophies_graph.body.layouts import LAYOUTS
from trophies_graph.frontends._common import FrontendError, as_float, per_camera
from trophies_graph.frontends.images import MAX_EMPTY_FRAMES, mapping_from
from trophies_graph.frontends.keypoint_files import NATIVE_LAYOUTS, Detections, parse_camera, sniff_layout
from trophies_graph.session import apply_affine

#: Session layout each native layout maps to by default.
DEFAULT_TARGET = {"coco17": "coco17", "coco_wholebody": "coco23", "halpe26": "halpe26",
                  "body25": "body25", "body25b": "body25b", "coco18": "coco18"}


@dataclass(frozen=True, eq=False)
class Keypoints2D:
    """Detections assigned to people, in a session layout (the keypoint arrays of a Session).

    ``uv`` (C, T, H, K, 2) original-image pixels, NaN = missing; ``conf`` (C, T, H, K) in [0, 1];
    ``boxes`` (C, T, H, 4) [x1, y1, x2, y2] original-image pixels (NaN without a box);
    cameras and people name the C and H axes. ``frame_images``: camera → the image (id or file
    name) of each frame, for cameras read from per-image files ('' = no image)."""

    frontend: str
    layout: str
    camera_names: tuple[str, ...]
    people: tuple[str, ...]
    uv: np.ndarray
    conf: np.ndarray
    boxes: np.ndarray
    frame_images: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return self.uv.shape[1]

    def reindex(self, cameras: Sequence[str], people: Sequence[str], n_frames: int) -> tuple[np.ndarray, np.ndarray]:
        """(uv, conf) over ``cameras`` × ``n_frames`` × ``people`` (absent entries missing)."""
        C, H, K = len(cameras), len(people), self.uv.shape[3]
        uv = np.full((C, n_frames, H, K, 2), np.nan)
        conf = np.zeros((C, n_frames, H, K))
        unknown = [c for c in self.camera_names if c not in cameras]
        if unknown:
            raise FrontendError(self.frontend, "cameras", f"detections for cameras {unknown} the session does not have "
                                f"(cameras: {list(cameras)})", "pass the session's camera names")
        if self.n_frames > n_frames:
            raise FrontendError(self.frontend, "frames", f"detections for {self.n_frames} frames, the session has {n_frames}",
                                "pass n_frames / times for every frame")
        T = self.n_frames
        for i, c in enumerate(self.camera_names):
            ci = list(cameras).index(c)
            for h, p in enumerate(self.people):
                if p not in people:
                    continue
                hi = list(people).index(p)
                uv[ci, :T, hi] = self.uv[i, :, h]
                conf[ci, :T, hi] = self.conf[i, :, h]
        return uv, conf


# ====================================================================== parsing


# ====================================================================== assignment
def _assign(dets: Detections, cam: str, fe: str, ids, max_people, person: str):
    """(T, P) person id per detection slot ('' = dropped)."""
    T, P = dets.tid.shape
    valid = np.isfinite(dets.kp[..., 0]).any(axis=-1) & (dets.score > 0).any(axis=-1)
    out = np.full((T, P), "", dtype=object)
    tracked = dets.tid >= 0
    if tracked[valid].any():
        if (valid & ~tracked).any():
            t, p = (int(i) for i in np.argwhere(valid & ~tracked)[0])
            raise FrontendError(fe, f"{cam}.track_id", f"frame {t} detection {p} has no track id while others do",
                                "give every detection a track id (or none, with max_people=1)")
        mapping = ids.get(cam, ids) if isinstance(ids, Mapping) else None
        if isinstance(mapping, Mapping) and mapping and all(isinstance(v, Mapping) for v in mapping.values()):
            raise FrontendError(fe, "ids", f"no track-id mapping for camera {cam!r}", "give ids[camera] for every camera")
        for t, p in np.argwhere(valid):
            k = int(dets.tid[t, p])
            if mapping is None:
                out[t, p] = str(k)
            elif k in mapping:
                out[t, p] = str(mapping[k])
        for t in range(T):
            names = [n for n in out[t] if n]
            dup = {n for n in names if names.count(n) > 1}
            if dup:
                raise FrontendError(fe, f"{cam}.track_id", f"frame {t}: person {sorted(dup)[0]!r} detected twice",
                                    "give each person one track id per frame (check the ids mapping)")
        return out
    if max_people is None and (valid.sum(axis=1) > 1).any():
        t = int(np.argmax(valid.sum(axis=1) > 1))
        raise FrontendError(fe, f"{cam}.track_id", f"frame {t} has {int(valid[t].sum())} detections and none has a "
                            "track id, so who is who is unknown",
                            "pass track ids (a tracker's output) with ids=..., or max_people=1 to keep the best detection")
    if max_people not in (None, 1):
        raise FrontendError(fe, "max_people", f"only 1 is supported without track ids, got {max_people}",
                            "pass track ids for several people")
    for t in range(T):
        p = pick_detection(dets.score[t], dets.det[t], valid[t])
        if p is not None:
            out[t, p] = person
    return out


def pick_detection(scores: np.ndarray, det: np.ndarray, valid: np.ndarray) -> int | None:
    """The single person among one frame's detections: the highest detector score (COCO /
    AlphaPose ``score``, mmpose ``bbox_score``) when every valid detection has one, else the
    highest mean keypoint confidence (over keypoints with a score > 0); ties go to the higher
    mean keypoint confidence, then to the first. ``scores`` (P, K), ``det`` (P,) NaN = none,
    ``valid`` (P,) bool. None when no detection is valid."""
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return None
    s = scores[idx]
    with np.errstate(invalid="ignore"):
        mean_kp = np.nan_to_num(np.nanmean(np.where(s > 0, s, np.nan), axis=-1), nan=0.0)
    d = det[idx]
    primary = d if np.isfinite(d).all() else mean_kp
    order = np.lexsort((-np.arange(idx.size), mean_kp, primary))  # last key sorts first; the winner is last
    return int(idx[order[-1]])


def _layout_index(detections, layout: str, target_layout: str | None, fill_missing: bool, fe: str,
                  allow_pickle: bool):
    """The detector's layout (given, or sniffed from the first camera's output) and the session
    layout → ``(target, index, K)``: the session layout's name, ``index`` (Kt,) int the detector
    keypoint of each session keypoint (−1 = missing, only with ``fill_missing``), K the detector's
    keypoint count."""
    if isinstance(detections, Mapping):
        first = next(iter(detections.values()), None)
    else:
        first = next(iter(detections), None) if isinstance(detections, (list, tuple)) else None
    if layout == "auto":
        layout = sniff_layout(first, fe, allow_pickle)
    if layout not in NATIVE_LAYOUTS:
        raise FrontendError(fe, "layout", f"unknown detector layout {layout!r}",
                            f"pass one of {', '.join(NATIVE_LAYOUTS)} or 'auto'")
    target = target_layout or DEFAULT_TARGET[layout]
    if target not in LAYOUTS:
        raise FrontendError(fe, "target_layout", f"unknown session layout {target!r}", f"pass one of {', '.join(LAYOUTS)}")
    src_names, dst_names = NATIVE_LAYOUTS[layout], LAYOUTS[target]
    missing = [n for n in dst_names if n not in src_names]
    if missing and not fill_missing:
        raise FrontendError(fe, "target_layout", f"{layout} has no {missing} of layout {target!r}",
                            f"pass target_layout={DEFAULT_TARGET[layout]!r}, or fill_missing=True to leave them missing")
    index = np.array([src_names.index(n) if n in src_names else -1 for n in dst_names])
    return target, index, len(src_names)


def _camera_outputs(detections, cameras: Sequence[str] | None, fe: str) -> tuple[list, list]:
    """``detections`` (dict camera → output, or a sequence with ``cameras``) → ``(cams, outputs)``,
    two lists of the same length in camera order."""
    if isinstance(detections, Mapping):
        cams = list(cameras) if cameras is not None else list(detections)
        missing_c = [c for c in cams if c not in detections]
        if missing_c:
            raise FrontendError(fe, "detections", f"no detections for cameras {missing_c}", "give every camera's output")
        return cams, [detections[c] for c in cams]
    if cameras is None:
        raise FrontendError(fe, "cameras", "detections given as a sequence without camera names",
                            "pass cameras=[...] (one name per entry) or a dict camera → detections")
    cams, outputs = list(cameras), list(detections)
    if len(cams) != len(outputs):
        raise FrontendError(fe, "cameras", f"{len(cams)} names for {len(outputs)} detection sets",
                            "pass one camera name per detection set")
    return cams, outputs


def _people_order(assigned: list, people: Sequence[str] | None, fe: str) -> tuple:
    """Person ids of the H axis: ``people``, or the sorted ids found in ``assigned`` (per camera
    (T, P) person id per detection, "" = none); every id found must be listed."""
    found = sorted({n for a in assigned for n in a.ravel() if n})
    order = tuple(people) if people is not None else tuple(found)
    extra = [p for p in found if p not in order]
    if extra:
        raise FrontendError(fe, "people", f"detections of people {extra} not in people={list(order)}",
                            "list every person, or map the extra tracks away with ids")
    return order


def _session_arrays(parsed: list, assigned: list, affines: list, cams: list, order: tuple, index: np.ndarray,
                    T: int, fe: str, min_score: float, score_scale: float, min_box_score: float):
    """Parsed detections of C cameras, their person assignment and ``to_image`` affines →
    ``(uv (C, T, H, Kt, 2) original pixels, NaN = missing; conf (C, T, H, Kt) in [0, 1];
    boxes (C, T, H, 4) [x1, y1, x2, y2] original pixels, NaN = none)`` in the session layout."""
    C, H, Kt = len(cams), len(order), len(index)
    uv = np.full((C, T, H, Kt, 2), np.nan)
    conf = np.zeros((C, T, H, Kt))
    boxes = np.full((C, T, H, 4), np.nan)
    for i, (d, a, A) in enumerate(zip(parsed, assigned, affines)):
        if A is not None:
            A = as_float(A, fe, f"to_image[{cams[i]}]", (2, 3), dims="2×3", finite=True, ints_ok=True)
        for t, p in np.argwhere(a != ""):
            h = order.index(a[t, p])
            xy, sc = d.kp[t, p], d.score[t, p]
            ok = np.isfinite(xy).all(axis=-1) & (sc > min_score) & (d.box_score[t, p] >= min_box_score)
            if A is not None:
                xy = apply_affine(A, xy)
            sel = index >= 0
            src = index[sel]
            uv[i, t, h, sel] = np.where(ok[src, None], xy[src], np.nan)
            conf[i, t, h, sel] = np.where(ok[src], np.clip(sc[src] * score_scale, 0.0, 1.0), 0.0)
            b = d.box[t, p]
            if np.isfinite(b).all():
                corners = b.reshape(2, 2) if A is None else apply_affine(A, b.reshape(2, 2))
                boxes[i, t, h] = corners.ravel()
    return uv, conf, boxes


def read_keypoints(detections, *, layout: str = "auto", frontend: str = "vitpose", target_layout: str | None = None,
                   cameras: Sequence[str] | None = None, n_frames: int | None = None, ids=None,
                   max_people: int | None = None, person: str = "person0", people: Sequence[str] | None = None,
                   min_score: float = 0.0, score_scale: float = 1.0, min_box_score: float = 0.0,
                   to_image=None, image_ids=None, frames: str = "compact", max_empty_frames: int = MAX_EMPTY_FRAMES,
                   fill_missing: bool = False, allow_pickle: bool = False) -> Keypoints2D:
    """Detections of every camera → :class:`Keypoints2D` (see the module docstring).

    ``detections``: dict camera name → that camera's output (lists, arrays, tensors or a path:
    ``.json`` / ``.npz`` / ``.pt``, or a folder of per-frame JSON files), or a sequence with
    ``cameras``. ``layout``: the detector's layout (:data:`NATIVE_LAYOUTS`), or "auto" (from the
    keypoint count: :func:`sniff_layout`); ``target_layout``: the session layout (default
    :data:`DEFAULT_TARGET`). ``to_image``: (2, 3) affine detector pixels → original pixels, or
    dict camera → affine. Per-image files (COCO / AlphaPose results, folders) map images to frames
    by ``image_ids`` (dict, list in frame order, COCO annotation file; or dict camera → one of
    these), else ``frames`` ("compact": the images in sorted order; "number": the number in the
    id / name), refusing more than ``max_empty_frames`` empty frames (:mod:`.images`).
    ``people``: order of the H axis (default: sorted ids)."""
    fe = frontend
    target, index, K = _layout_index(detections, layout, target_layout, fill_missing, fe, allow_pickle)
    cams, outputs = _camera_outputs(detections, cameras, fe)
    affines = per_camera(to_image, cams, fe, "to_image")
    per_cam_ids = per_camera(image_ids, cams, fe, "image_ids") if not (isinstance(image_ids, Mapping)
                                                                       and "images" in image_ids) else [image_ids] * len(cams)
    parsed = []
    for c, x, im in zip(cams, outputs, per_cam_ids):
        kw = {"image_ids": None if im is None else mapping_from(im, fe), "frames": frames,
              "max_empty_frames": max_empty_frames}
        parsed.append(parse_camera(x, K, fe, c, kw, allow_pickle))
    T = n_frames if n_frames is not None else max((d.kp.shape[0] for d in parsed), default=0)
    if T == 0:
        raise FrontendError(fe, "detections", "no frames", "pass at least one frame of detections")
    assigned = []
    for c, d in zip(cams, parsed):
        if d.kp.shape[0] > T:
            raise FrontendError(fe, f"{c}.frames", f"{d.kp.shape[0]} frames of detections, n_frames = {T}",
                                "pass n_frames covering every detection")
        assigned.append(_assign(d, c, fe, ids if ids is not None else None, max_people, person))
    order = _people_order(assigned, people, fe)
    uv, conf, boxes = _session_arrays(parsed, assigned, affines, cams, order, index, T, fe,
                                      min_score, score_scale, min_box_score)
    images = {c: d.images for c, d in zip(cams, parsed) if d.images}
    return Keypoints2D(fe, target, tuple(cams), order, uv, conf, boxes, images)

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
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from trophies_graph.body.layouts import LAYOUTS
from trophies_graph.frontends._common import FrontendError, as_float, as_int, is_tensor, load_file, per_camera
from trophies_graph.frontends.images import MAX_EMPTY_FRAMES, frame_images, frame_index, image_key, mapping_from
from trophies_graph.session import apply_affine

_WHOLEBODY = (LAYOUTS["coco23"] + tuple(f"face_{i}" for i in range(68))
              + tuple(f"left_hand_{i}" for i in range(21)) + tuple(f"right_hand_{i}" for i in range(21)))

#: Detector output layouts (keypoint names in output order).
NATIVE_LAYOUTS: dict[str, tuple[str, ...]] = {
    "coco17": LAYOUTS["coco17"],
    "coco_wholebody": _WHOLEBODY,
    "halpe26": LAYOUTS["halpe26"],
    "body25": LAYOUTS["body25"],
    "body25b": LAYOUTS["body25b"],
    "coco18": LAYOUTS["coco18"],
}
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
_PARTS = (("foot_kpts", 6), ("face_kpts", 68), ("lefthand_kpts", 21), ("righthand_kpts", 21))
_TRACK_KEYS = ("track_id", "person_id", "idx")


class _Dets:
    """Per camera: kp (T,P,K,2), score (T,P,K), tid (T,P) int (−1 none), box (T,P,4), box_score
    (T,P), det (T,P) the detector's own score (NaN without one), images (T,) image key per frame
    ('' for frames that are not images, or have none)."""

    def __init__(self, kp, score, tid, box, box_score, det=None, images=()):
        self.kp, self.score, self.tid, self.box, self.box_score = kp, score, tid, box, box_score
        self.det = np.full(tid.shape, np.nan) if det is None else det
        self.images = tuple(images)


def _flat_keypoints(inst: Mapping, K: int, fe: str, fld: str) -> np.ndarray | None:
    """COCO-WholeBody with separate part fields → the 133 × 3 vector (None when not that form)."""
    present = [k for k, _ in _PARTS if k in inst]
    if K != 133 or not present:
        return None
    body = as_float(inst["keypoints"], fe, f"{fld}.keypoints").reshape(-1)
    if body.size != 17 * 3:
        raise FrontendError(fe, f"{fld}.keypoints", f"{body.size} values beside the part fields {present}, expected "
                            "17 × 3 = 51 (the body part)", "pass COCO-WholeBody's body keypoints (17 × [x, y, score])")
    parts = [body.reshape(17, 3)]
    for key, n in _PARTS:
        if key not in inst or inst[key] is None:
            parts.append(np.zeros((n, 3)))  # a part the tool did not write: not detected
            continue
        a = as_float(inst[key], fe, f"{fld}.{key}").reshape(-1)
        if a.size != 3 * n:
            raise FrontendError(fe, f"{fld}.{key}", f"{a.size} values, expected {n} × 3 = {3 * n}",
                                f"pass {key} as {n} × [x, y, score] (COCO-WholeBody), or the 133-keypoint vector")
        parts.append(a.reshape(n, 3))
    return np.concatenate(parts)


def _track_id(inst: Mapping, fe: str, fld: str):
    """The instance's tracker id, or None. AlphaPose's ``idx`` is a track id only as a number
    (``--pose_track`` / PoseFlow); as a list it holds the box indices merged by pose NMS."""
    for key in _TRACK_KEYS:
        if key not in inst:
            continue
        tid = inst[key]
        if is_tensor(tid):
            tid = tid.detach().cpu().numpy()
        if key == "idx" and isinstance(tid, (list, tuple, np.ndarray)):
            return None
        if isinstance(tid, (list, tuple, np.ndarray)):  # OpenPose person_id [-1], one-element arrays
            flat = np.ravel(np.asarray(tid, dtype=object))
            if flat.size != 1:
                raise FrontendError(fe, f"{fld}.{key}", f"expected one id, got {flat.size}", "pass one track id per detection")
            tid = flat[0]
        if tid is None:
            return None
        if isinstance(tid, np.generic):
            tid = tid.item()
        if isinstance(tid, bool) or not isinstance(tid, (int, float)) or not np.isfinite(tid) or float(tid) != int(tid):
            raise FrontendError(fe, f"{fld}.{key}", f"expected an integer track id, got {tid!r}", "pass integer track ids")
        tid = int(tid)
        return None if tid < 0 else tid  # OpenPose writes person_id −1 for "not tracked"
    return None


def _scalar(x, fe: str, fld: str) -> float:
    a = np.ravel(as_float(x, fe, fld, ints_ok=True))
    if a.size != 1:
        raise FrontendError(fe, fld, f"expected one number, got {a.size}", "pass a single score")
    return float(a[0])


def _instance_arrays(inst: Mapping, K: int, fe: str, fld: str):
    """One detection → (xy (K,2), score (K,), box (4,) x1y1x2y2, box score, detector score, track id)."""
    if "pose_keypoints_2d" in inst:
        flat = as_float(inst["pose_keypoints_2d"], fe, f"{fld}.pose_keypoints_2d").reshape(-1)
        if flat.size != 3 * K:
            raise FrontendError(fe, f"{fld}.pose_keypoints_2d", f"{flat.size} values, expected 3·{K} = {3 * K}",
                                "pass the layout the detector was run with")
        kp = flat.reshape(K, 3)
        xy, sc = kp[:, :2], kp[:, 2]
    else:
        if "keypoints" not in inst:
            raise FrontendError(fe, fld, f"instance without 'keypoints' (keys: {sorted(map(str, inst))})",
                                "pass mmpose / ViTPose / COCO / AlphaPose instances (keypoints with scores)")
        kp = _flat_keypoints(inst, K, fe, fld)
        if kp is None:
            kp = as_float(inst["keypoints"], fe, f"{fld}.keypoints")
            if kp.ndim == 1 and kp.size == 3 * K:  # COCO / AlphaPose results: flat [x, y, s] · K
                kp = kp.reshape(K, 3)
        if kp.ndim != 2 or kp.shape[0] != K or kp.shape[1] not in (2, 3):
            guess = [n for n, names in NATIVE_LAYOUTS.items() if kp.size in (2 * len(names), 3 * len(names))]
            hint = f" (looks like {' or '.join(guess)})" if guess else ""
            raise FrontendError(fe, f"{fld}.keypoints", f"expected shape {K}×2 or {K}×3 for this layout, got "
                                f"{'×'.join(map(str, kp.shape))}{hint}", "pass the layout the detector was run with")
        xy = kp[:, :2]
        if "keypoint_scores" in inst:
            sc = as_float(inst["keypoint_scores"], fe, f"{fld}.keypoint_scores").reshape(-1)
            if sc.shape != (K,):
                raise FrontendError(fe, f"{fld}.keypoint_scores", f"expected {K} scores, got {sc.size}",
                                    "pass one score per keypoint")
        elif kp.shape[1] == 3:
            sc = kp[:, 2]
        else:
            raise FrontendError(fe, f"{fld}.keypoint_scores", "no scores (keypoints are K×2)",
                                "pass keypoint_scores, or keypoints as K×3 [x, y, score]")
    coco_like = "image_id" in inst  # COCO / AlphaPose results: boxes are [x, y, w, h]
    box, bscore, det = np.full(4, np.nan), 1.0, np.nan
    b = inst.get("bbox", inst.get("box"))
    if b is not None:
        b = as_float(b, fe, f"{fld}.bbox", ints_ok=True).reshape(-1)
        if b.size not in (4, 5):
            raise FrontendError(fe, f"{fld}.bbox", f"expected 4 or 5 values, got {b.size}",
                                "pass [x1, y1, x2, y2(, score)] (COCO / AlphaPose: [x, y, w, h])")
        box = b[:4].copy()
        if coco_like:
            box[2:] += box[:2]
        if b.size == 5:
            bscore = det = float(b[4])
    if inst.get("bbox_score") is not None:
        bscore = det = _scalar(inst["bbox_score"], fe, f"{fld}.bbox_score")
    if inst.get("score") is not None:  # COCO results / AlphaPose: the detection's own score
        det = _scalar(inst["score"], fe, f"{fld}.score")
    return xy, sc, box, bscore, det, _track_id(inst, fe, f"{fld}")


def _is_instance(x) -> bool:
    return isinstance(x, Mapping) and ("keypoints" in x or "pose_keypoints_2d" in x) and "instances" not in x


def _frame_entries(frames: Sequence, fe: str, cam: str):
    """Per-frame detector output → [(t, [(field, instance), ...])] with explicit frame numbers."""
    out = []
    for t, entry in enumerate(frames):
        if isinstance(entry, Mapping) and "instances" in entry:
            ft = entry.get("frame_id", t)
            if isinstance(ft, bool) or not isinstance(ft, (int, np.integer)) or ft < 0:
                raise FrontendError(fe, f"{cam}[{t}].frame_id", f"expected a non-negative integer, got {ft!r}",
                                    "number frames from 0")
            t, insts = int(ft), entry["instances"]
        elif isinstance(entry, Mapping) and "people" in entry:  # an OpenPose JSON file's content
            insts = entry["people"]
        else:
            insts = entry
        if insts is None:
            insts = []
        if isinstance(insts, Mapping):
            raise FrontendError(fe, f"{cam}[{t}]", f"expected a list of instances per frame, got a dict with keys "
                                f"{sorted(map(str, insts))[:8]}", "pass one list of detections per frame")
        if not isinstance(insts, (list, tuple)):
            raise FrontendError(fe, f"{cam}[{t}]", f"expected a list of instances per frame, got {type(insts).__name__}",
                                "pass one list of detections per frame")
        out.append((t, [(f"{cam}[{t}][{p}]", inst) for p, inst in enumerate(insts)]))
    return out


def _per_image(records: Sequence, fe: str, cam: str, frame_kw: dict):
    """COCO results / annotations, AlphaPose results: records with ``image_id`` → frames."""
    keyed = []
    for n, r in enumerate(records):
        if not isinstance(r, Mapping):
            raise FrontendError(fe, f"{cam}[{n}]", f"expected a result dict, got {type(r).__name__}",
                                "pass a COCO / AlphaPose results list")
        if "image_id" not in r:
            raise FrontendError(fe, f"{cam}[{n}]", f"a result without 'image_id' among results that have one (keys: "
                                f"{sorted(map(str, r))})", "give every result its image_id")
        try:
            keyed.append((image_key(r["image_id"]), f"{cam}[{n}]", r))
        except (TypeError, ValueError) as exc:
            raise FrontendError(fe, f"{cam}[{n}].image_id", f"{r['image_id']!r} is not an image id ({exc})",
                                "pass integer ids or image file names") from None
    index, T = frame_index([k for k, _, _ in keyed], fe=fe, cam=cam, **frame_kw)
    per_frame: dict[int, list] = {}
    for k, fld, r in keyed:
        per_frame.setdefault(index[k], []).append((fld, r))
    return sorted(per_frame.items()), T, frame_images(index, T)


def _to_dets(entries, K: int, fe: str, T: int, images=()) -> _Dets:
    per_frame: dict[int, list] = {}
    for t, insts in entries:
        per_frame.setdefault(t, []).extend(insts)
    P = max((len(v) for v in per_frame.values()), default=0)
    kp = np.full((T, P, K, 2), np.nan)
    sc = np.zeros((T, P, K))
    tid = np.full((T, P), -1, np.int64)
    box = np.full((T, P, 4), np.nan)
    bs = np.ones((T, P))
    det = np.full((T, P), np.nan)
    for t, insts in per_frame.items():
        for p, (fld, inst) in enumerate(insts):
            if not isinstance(inst, Mapping):
                raise FrontendError(fe, fld, f"expected an instance dict, got {type(inst).__name__}",
                                    "pass mmpose / ViTPose / COCO / AlphaPose result dicts")
            try:
                xy, s, b, bsc, d, track = _instance_arrays(inst, K, fe, fld)
            except FrontendError:
                raise
            except (TypeError, ValueError, KeyError, IndexError, AttributeError) as exc:
                raise FrontendError(fe, fld, f"malformed detection ({type(exc).__name__}: {exc})",
                                    "pass the detector's output unchanged") from None
            kp[t, p], sc[t, p], box[t, p], bs[t, p], det[t, p] = xy, s, b, bsc, d
            if track is not None:
                tid[t, p] = track
    return _Dets(kp, sc, tid, box, bs, det, images)


def _from_list(x: Sequence, K: int, fe: str, cam: str, frame_kw: dict) -> _Dets:
    """A list: COCO / AlphaPose results, one image's instances (mmpose inferencer per-image file),
    or one entry per frame (lists of instances, ``{frame_id, instances}``, OpenPose dicts)."""
    x = list(x)
    if x and isinstance(x[0], Mapping) and "image_id" in x[0]:
        entries, T, images = _per_image(x, fe, cam, frame_kw)
        return _to_dets(entries, K, fe, T, images)
    if x and all(_is_instance(e) for e in x):  # one image's instances
        return _to_dets([(0, [(f"{cam}[0][{p}]", e) for p, e in enumerate(x)])], K, fe, 1)
    entries = _frame_entries(x, fe, cam)
    T = max((t for t, _ in entries), default=-1) + 1
    return _to_dets(entries, K, fe, T)


def _from_folder(folder: Path, K: int, fe: str, cam: str, frame_kw: dict) -> _Dets:
    """A folder of per-image JSON files (OpenPose ``--write_json``, mmpose per-image predictions):
    one frame per file, frames from the file names (:mod:`.images`)."""
    files = sorted(folder.glob("*.json"))
    if not files:
        raise FrontendError(fe, str(folder), "folder without .json files",
                            "pass an OpenPose / mmpose JSON folder (one file per frame) or one JSON file")
    by_key = {}
    for f in files:
        by_key[image_key(f.name)] = f
    index, T = frame_index(list(by_key), fe=fe, cam=cam, **frame_kw)
    entries = []
    for k, f in by_key.items():
        doc = load_file(f, fe)
        if isinstance(doc, Mapping) and "people" in doc:
            insts = doc["people"]
        elif isinstance(doc, list) and all(_is_instance(e) for e in doc):
            insts = doc
        elif isinstance(doc, Mapping) and _is_instance(doc):
            insts = [doc]
        else:
            raise FrontendError(fe, str(f), "not a per-image detection file (expected an OpenPose dict with 'people' or "
                                "a list of instances)", "pass a folder of OpenPose or mmpose per-image JSON files")
        if not isinstance(insts, (list, tuple)):
            raise FrontendError(fe, f"{f}.people", f"expected a list, got {type(insts).__name__}", "pass a list of people")
        entries.append((index[k], [(f"{f.name}[{p}]", inst) for p, inst in enumerate(insts)]))
    return _to_dets(entries, K, fe, T, frame_images(index, T))


def _from_arrays(d: Mapping, K: int, fe: str, cam: str) -> _Dets:
    kp = as_float(d.get("keypoints"), fe, f"{cam}.keypoints", (None, None, K, None), dims="T×P×K×(2|3)",
                  fix=f"pass the detector's float keypoints as T×P×{K}×2 (or ×3 with scores)")
    if kp.shape[-1] not in (2, 3):
        raise FrontendError(fe, f"{cam}.keypoints", f"last axis {kp.shape[-1]}, expected 2 or 3",
                            f"pass T×P×{K}×2 pixels (or ×3 with scores)")
    T, P = kp.shape[:2]
    if d.get("keypoint_scores") is not None:
        sc = as_float(d["keypoint_scores"], fe, f"{cam}.keypoint_scores", (T, P, K), dims="T×P×K")
    elif kp.shape[-1] == 3:
        sc = kp[..., 2]
    else:
        raise FrontendError(fe, f"{cam}.keypoint_scores", "no scores (keypoints are T×P×K×2)",
                            "pass keypoint_scores (T×P×K)")
    tid = np.full((T, P), -1, np.int64)
    if d.get("track_ids") is not None:
        tid = as_int(d["track_ids"], fe, f"{cam}.track_ids", (T, P), dims="T×P")
    box, bs, det = np.full((T, P, 4), np.nan), np.ones((T, P)), np.full((T, P), np.nan)
    if d.get("bboxes") is not None:
        b = as_float(d["bboxes"], fe, f"{cam}.bboxes", (T, P, None), dims="T×P×(4|5)", ints_ok=True)
        if b.shape[-1] not in (4, 5):
            raise FrontendError(fe, f"{cam}.bboxes", f"last axis {b.shape[-1]}, expected 4 or 5",
                                "pass [x1, y1, x2, y2(, score)] per detection")
        box = b[..., :4]
        if b.shape[-1] == 5:
            bs = det = b[..., 4]
    if d.get("bbox_scores") is not None:
        bs = det = as_float(d["bbox_scores"], fe, f"{cam}.bbox_scores", (T, P), dims="T×P")
    return _Dets(kp[..., :2], sc, tid, box, bs, det)


def _ndim(v) -> int:
    nd = getattr(v, "ndim", None)
    if nd is not None:
        return int(nd)
    try:
        return np.ndim(v)
    except (TypeError, ValueError):  # ragged nested lists
        return 1


def _load(x, fe: str, allow_pickle: bool):
    """A path → its loaded content (a folder stays a Path)."""
    if isinstance(x, (str, Path)):
        p = Path(x)
        return p if p.is_dir() else load_file(p, fe, allow_pickle)
    return x


def _parse_camera(x, K: int, fe: str, cam: str, frame_kw: dict, allow_pickle: bool) -> _Dets:
    x = _load(x, fe, allow_pickle)
    if isinstance(x, Path):  # OpenPose --write_json / mmpose per-image folder: one file per frame
        return _from_folder(x, K, fe, cam, frame_kw)
    if isinstance(x, Mapping):
        if "people" in x:  # one OpenPose frame file
            x = [x]
        elif "keypoints" in x and _ndim(x["keypoints"]) >= 3:
            return _from_arrays(x, K, fe, cam)
        elif _is_instance(x):
            x = [x]
        else:
            for key in ("predictions", "instance_info", "annotations"):
                if key in x:
                    if key == "annotations" and "images" in x and frame_kw.get("image_ids") is None:
                        frame_kw = dict(frame_kw, image_ids=mapping_from(x, fe, f"{cam}.images"))
                    x = x[key]
                    break
            else:
                raise FrontendError(fe, cam, f"a dict without detections (keys: {sorted(map(str, x))[:10]})",
                                    "pass arrays {keypoints, keypoint_scores, track_ids, bboxes}, per-frame lists, "
                                    "COCO / AlphaPose results, an OpenPose JSON file, or a folder of per-frame JSON files")
    if not isinstance(x, (list, tuple)):
        raise FrontendError(fe, cam, f"unsupported detections of type {type(x).__name__}",
                            "pass per-frame lists of instance dicts, arrays, or a file / folder")
    return _from_list(x, K, fe, cam, frame_kw)


def sniff_layout(x, fe: str = "keypoints", allow_pickle: bool = False) -> str:
    """The detector layout of one camera's detections, from the number of keypoints of its first
    instance: 17 coco17, 26 halpe26, 133 coco_wholebody (also with separate part fields), 18 coco18;
    25 (body25 or body25b) and other counts are an error asking for the layout."""
    x = _load(x, fe, allow_pickle)
    if isinstance(x, Path):
        files = sorted(x.glob("*.json"))
        x = load_file(files[0], fe) if files else []
    inst = _first_instance(x)
    if inst is None:
        what = (f"a dict with keys {sorted(map(str, x))[:8]}" if isinstance(x, Mapping)
                else f"a list of {len(x)} entries" if isinstance(x, (list, tuple)) else type(x).__name__)
        raise FrontendError(fe, "layout", f"no detection with keypoints to tell the layout from (got {what})",
                            "pass detections (COCO / AlphaPose results, mmpose / OpenPose files), or the layout "
                            "(layout=…, import --layout)")
    if isinstance(inst, Mapping) and inst.get("keypoints", 0) is None:
        raise FrontendError(fe, "keypoints", "the first detection's keypoints are null", "pass the detector's keypoints")
    try:
        if isinstance(inst, np.ndarray):
            n = inst.shape[-2]
        elif "pose_keypoints_2d" in inst:
            n = len(inst["pose_keypoints_2d"]) // 3
        elif any(k in inst for k, _ in _PARTS):
            n = 133
        else:
            kp = np.asarray(inst["keypoints"], dtype=np.float64)
            n = kp.shape[0] if kp.ndim == 2 else kp.size // 3
    except (TypeError, ValueError, KeyError, IndexError) as exc:
        raise FrontendError(fe, "layout", f"cannot count the keypoints of the first detection ({exc})",
                            "pass numeric keypoints, or the layout (layout=…, import --layout)") from None
    table = {17: "coco17", 26: "halpe26", 133: "coco_wholebody", 18: "coco18"}
    if n in table:
        return table[n]
    raise FrontendError(fe, "layout", f"{n} keypoints per detection"
                        + (" (OpenPose body25 or body25b)" if n == 25 else ""),
                        f"pass the layout explicitly (layout=…, import --layout; one of {', '.join(NATIVE_LAYOUTS)})")


def _first_instance(x, depth: int = 0):
    if depth > 4:
        return None
    if isinstance(x, Mapping):
        if "keypoints" in x and _ndim(x["keypoints"]) >= 3:
            shape = tuple(getattr(x["keypoints"], "shape", np.shape(x["keypoints"])))
            return np.zeros(shape[-2:]) if len(shape) >= 2 else None
        if _is_instance(x):
            return x
        for key in ("people", "instances", "predictions", "instance_info", "annotations"):
            if key in x:
                return _first_instance(x[key], depth + 1)
        return None
    if isinstance(x, (list, tuple)):
        for e in x:
            got = _first_instance(e, depth + 1)
            if got is not None:
                return got
    return None


# ====================================================================== assignment
def _assign(dets: _Dets, cam: str, fe: str, ids, max_people, person: str):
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
        parsed.append(_parse_camera(x, K, fe, c, kw, allow_pickle))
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

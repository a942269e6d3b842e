"""2D keypoint detectors (ViTPose, RTMPose / mmpose, OpenPose-style) → session keypoints.

Fields read, per camera (one detector run per video):

- mmpose 0.x / ViTPose ``pose_results`` (one list per frame): instance dicts with
  ``keypoints`` (K, 3) = [x, y, score] (or (K, 2) with ``keypoint_scores`` (K,)), ``bbox``
  [x1, y1, x2, y2(, score)], optional ``track_id``;
- mmpose 1.x inferencer predictions: per frame ``{"frame_id", "instances": [...]}`` with
  ``keypoints`` (K, 2), ``keypoint_scores`` (K,), ``bbox`` [[x1, y1, x2, y2]], ``bbox_score``,
  optional ``track_id``;
- OpenPose-style entries ``pose_keypoints_2d`` = [x, y, c] · K (flat), ``person_id``;
- COCO keypoint results (``results.json`` of a test run): ``image_id``, flat ``keypoints``
  [x, y, s] · K, ``score``, ``bbox`` [x, y, w, h], optional ``track_id``;
- arrays (numpy or torch, any device): ``keypoints`` (T, P, K, 2 | 3), ``keypoint_scores``
  (T, P, K), ``track_ids`` (T, P) (−1 = empty slot), ``bboxes`` (T, P, 4 | 5).

Pixels are those of the image the detector saw, mapped to the original image by ``to_image``
(2×3 affine, e.g. a resize) when given. Native layouts (:data:`NATIVE_LAYOUTS`): ``coco17``,
``coco_wholebody`` (133: body 17, feet 6, face 68, hands 2 × 21), ``halpe26``, ``body25``,
``body25b``, ``coco18``; they are mapped by keypoint name onto a session layout (default
:data:`DEFAULT_TARGET`: WholeBody → ``coco23`` = body + feet).

Score → confidence: a keypoint is missing when its score ≤ ``min_score`` (or its pixel is not
finite, or its box score < ``min_box_score``), else ``conf = clip(score · score_scale, 0, 1)``
(RTMPose's SimCC scores can exceed 1).

People: detections carry a ``track_id`` (from a tracker) mapped to person ids by ``ids``
(a dict track id → person for every camera, or camera → dict; unmapped tracks are dropped), or
``str(track_id)`` without ``ids``. Without track ids, ``max_people=1`` keeps the detection with
the highest mean keypoint score × box score per (camera, frame) as ``person``; several people
without ids are an error (there is no way to know who is who).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from trophies_graph.body.layouts import LAYOUTS
from trophies_graph.frontends._common import FrontendError, as_float, as_int, is_tensor, load_file, per_camera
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
    cameras and people name the C and H axes."""

    frontend: str
    layout: str
    camera_names: tuple[str, ...]
    people: tuple[str, ...]
    uv: np.ndarray
    conf: np.ndarray
    boxes: np.ndarray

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
class _Dets:
    """Per camera: kp (T,P,K,2), score (T,P,K), tid (T,P) int (−1 none), box (T,P,4), box_score (T,P)."""

    def __init__(self, kp, score, tid, box, box_score):
        self.kp, self.score, self.tid, self.box, self.box_score = kp, score, tid, box, box_score


def _instance_arrays(inst: Mapping, K: int, fe: str, fld: str):
    if "pose_keypoints_2d" in inst:
        flat = as_float(inst["pose_keypoints_2d"], fe, f"{fld}.pose_keypoints_2d")
        if flat.size != 3 * K:
            raise FrontendError(fe, f"{fld}.pose_keypoints_2d", f"{flat.size} values, expected 3·{K} = {3 * K}",
                                "pass the layout the detector was run with")
        kp = flat.reshape(K, 3)
        xy, sc = kp[:, :2], kp[:, 2]
    else:
        if "keypoints" not in inst:
            raise FrontendError(fe, fld, f"instance without 'keypoints' (keys: {sorted(inst)})",
                                "pass mmpose / ViTPose instances (keypoints, keypoint_scores, bbox)")
        kp = as_float(inst["keypoints"], fe, f"{fld}.keypoints")
        if kp.ndim == 1 and kp.size == 3 * K:  # COCO results: flat [x, y, s] · K
            kp = kp.reshape(K, 3)
        if kp.ndim != 2 or kp.shape[0] != K or kp.shape[1] not in (2, 3):
            raise FrontendError(fe, f"{fld}.keypoints", f"expected shape {K}×2 or {K}×3 for this layout, got "
                                f"{'×'.join(map(str, kp.shape))}", "pass the layout the detector was run with")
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
    box, bscore = np.full(4, np.nan), 1.0
    b = inst.get("bbox", inst.get("box"))
    if b is not None:
        b = as_float(b, fe, f"{fld}.bbox", ints_ok=True).reshape(-1)
        if b.size not in (4, 5):
            raise FrontendError(fe, f"{fld}.bbox", f"expected 4 or 5 values, got {b.size}", "pass [x1, y1, x2, y2(, score)]")
        box = b[:4].copy()
        if "image_id" in inst:  # COCO results: [x, y, w, h]
            box[2:] += box[:2]
        if b.size == 5:
            bscore = float(b[4])
    if inst.get("bbox_score") is not None:
        bscore = float(np.ravel(as_float(inst["bbox_score"], fe, f"{fld}.bbox_score"))[0])
    elif inst.get("score") is not None and "image_id" in inst:
        bscore = 1.0  # a COCO result's score is the instance's keypoint score, not a box score
    tid = inst.get("track_id", inst.get("person_id", None))
    if isinstance(tid, (list, tuple, np.ndarray)):
        tid = np.ravel(tid)[0] if np.size(tid) else None
    if is_tensor(tid):
        tid = int(tid.item())
    if tid is not None:
        if isinstance(tid, (bool, float, np.floating)) and float(tid) != int(tid):
            raise FrontendError(fe, f"{fld}.track_id", f"expected an integer, got {tid!r}", "pass integer track ids")
        tid = int(tid)
        if tid < 0:
            tid = None  # OpenPose writes person_id −1 for "not tracked"
    return xy, sc, box, bscore, tid


def _from_frames(frames: Sequence, K: int, fe: str, cam: str, frame_of_image=None) -> tuple[_Dets, int]:
    """Lists of instances per frame (or COCO results / inferencer entries) → arrays."""
    per_frame: dict[int, list] = {}
    if frames and isinstance(frames[0], Mapping) and "image_id" in frames[0]:  # COCO results
        for n, r in enumerate(frames):
            img = r["image_id"]
            t = int(frame_of_image[img]) if frame_of_image is not None else int(img)
            per_frame.setdefault(t, []).append((f"{cam}[{n}]", r))
    else:
        for t, entry in enumerate(frames):
            if isinstance(entry, Mapping) and "instances" in entry:
                t = int(entry.get("frame_id", t))
                insts = entry["instances"]
            elif isinstance(entry, Mapping) and "people" in entry:  # an OpenPose JSON file's content
                insts = entry["people"]
            else:
                insts = entry
            if insts is None:
                insts = []
            if isinstance(insts, Mapping):
                raise FrontendError(fe, f"{cam}[{t}]", "expected a list of instances per frame, got a dict",
                                    "pass one list of detections per frame")
            per_frame.setdefault(t, []).extend((f"{cam}[{t}][{p}]", inst) for p, inst in enumerate(insts))
    T = max(per_frame) + 1 if per_frame else 0
    if per_frame and min(per_frame) < 0:
        raise FrontendError(fe, f"{cam}.frame_id", "negative frame index", "number frames from 0")
    P = max((len(v) for v in per_frame.values()), default=0)
    kp = np.full((T, P, K, 2), np.nan)
    sc = np.zeros((T, P, K))
    tid = np.full((T, P), -1, np.int64)
    box = np.full((T, P, 4), np.nan)
    bs = np.ones((T, P))
    for t, insts in per_frame.items():
        for p, (fld, inst) in enumerate(insts):
            if not isinstance(inst, Mapping):
                raise FrontendError(fe, fld, f"expected an instance dict, got {type(inst).__name__}",
                                    "pass mmpose / ViTPose result dicts")
            xy, s, b, bsc, track = _instance_arrays(inst, K, fe, fld)
            kp[t, p], sc[t, p], box[t, p], bs[t, p] = xy, s, b, bsc
            if track is not None:
                tid[t, p] = track
    return _Dets(kp, sc, tid, box, bs), T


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
    box, bs = np.full((T, P, 4), np.nan), np.ones((T, P))
    if d.get("bboxes") is not None:
        b = as_float(d["bboxes"], fe, f"{cam}.bboxes", (T, P, None), dims="T×P×(4|5)", ints_ok=True)
        if b.shape[-1] not in (4, 5):
            raise FrontendError(fe, f"{cam}.bboxes", f"last axis {b.shape[-1]}, expected 4 or 5",
                                "pass [x1, y1, x2, y2(, score)] per detection")
        box = b[..., :4]
        if b.shape[-1] == 5:
            bs = b[..., 4]
    if d.get("bbox_scores") is not None:
        bs = as_float(d["bbox_scores"], fe, f"{cam}.bbox_scores", (T, P), dims="T×P")
    return _Dets(kp[..., :2], sc, tid, box, bs)


def _parse_camera(x, K: int, fe: str, cam: str, frame_of_image, allow_pickle: bool) -> _Dets:
    if isinstance(x, (str, Path)):
        p = Path(x)
        if p.is_dir():  # OpenPose --write_json folder: one file per frame
            files = sorted(p.glob("*.json"))
            if not files:
                raise FrontendError(fe, str(p), "folder without .json files", "pass an OpenPose JSON folder or a file")
            x = [load_file(f, fe) for f in files]
        else:
            x = load_file(p, fe, allow_pickle)
    if isinstance(x, Mapping):
        if "keypoints" in x:
            return _from_arrays(x, K, fe, cam)
        for key in ("predictions", "instance_info", "annotations"):
            if key in x:
                x = x[key]
                break
        else:
            raise FrontendError(fe, cam, f"a dict without 'keypoints' (keys: {sorted(map(str, x))})",
                                "pass arrays {keypoints, keypoint_scores, track_ids, bboxes} or per-frame lists")
    if not isinstance(x, (list, tuple)):
        raise FrontendError(fe, cam, f"unsupported detections of type {type(x).__name__}",
                            "pass per-frame lists of instance dicts, arrays, or a file")
    dets, _ = _from_frames(list(x), K, fe, cam, frame_of_image)
    return dets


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
    with np.errstate(invalid="ignore"):
        quality = np.where(valid, np.nanmean(np.where(dets.score > 0, dets.score, np.nan), axis=-1), -np.inf)
    quality = np.where(valid, np.nan_to_num(quality, nan=0.0) * np.nan_to_num(dets.box_score, nan=1.0), -np.inf)
    if P:
        best = np.argmax(quality, axis=1)
        for t in range(T):
            if valid[t, best[t]]:
                out[t, best[t]] = person
    return out


def read_keypoints(detections, *, layout: str, frontend: str = "vitpose", target_layout: str | None = None,
                   cameras: Sequence[str] | None = None, n_frames: int | None = None, ids=None,
                   max_people: int | None = None, person: str = "person0", people: Sequence[str] | None = None,
                   min_score: float = 0.0, score_scale: float = 1.0, min_box_score: float = 0.0,
                   to_image=None, image_ids=None, fill_missing: bool = False,
                   allow_pickle: bool = False) -> Keypoints2D:
    """Detections of every camera → :class:`Keypoints2D` (see the module docstring).

    ``detections``: dict camera name → that camera's output (lists, arrays, tensors or a path:
    ``.json`` / ``.npz`` / ``.pt`` or an OpenPose JSON folder), or a sequence with ``cameras``.
    ``layout``: the detector's layout (:data:`NATIVE_LAYOUTS`); ``target_layout``: the session
    layout (default :data:`DEFAULT_TARGET`). ``to_image``: (2, 3) affine detector pixels →
    original pixels, or dict camera → affine. ``image_ids``: COCO ``image_id`` → frame index
    (default: the id is the frame). ``people``: order of the H axis (default: sorted ids)."""
    fe = frontend
    if layout not in NATIVE_LAYOUTS:
        raise FrontendError(fe, "layout", f"unknown detector layout {layout!r}",
                            f"pass one of {', '.join(NATIVE_LAYOUTS)}")
    target = target_layout or DEFAULT_TARGET[layout]
    if target not in LAYOUTS:
        raise FrontendError(fe, "target_layout", f"unknown session layout {target!r}", f"pass one of {', '.join(LAYOUTS)}")
    src_names, dst_names = NATIVE_LAYOUTS[layout], LAYOUTS[target]
    missing = [n for n in dst_names if n not in src_names]
    if missing and not fill_missing:
        raise FrontendError(fe, "target_layout", f"{layout} has no {missing} of layout {target!r}",
                            f"pass target_layout={DEFAULT_TARGET[layout]!r}, or fill_missing=True to leave them missing")
    index = np.array([src_names.index(n) if n in src_names else -1 for n in dst_names])
    K = len(src_names)

    if isinstance(detections, Mapping):
        cams = list(cameras) if cameras is not None else list(detections)
        missing_c = [c for c in cams if c not in detections]
        if missing_c:
            raise FrontendError(fe, "detections", f"no detections for cameras {missing_c}", "give every camera's output")
        outputs = [detections[c] for c in cams]
    else:
        if cameras is None:
            raise FrontendError(fe, "cameras", "detections given as a sequence without camera names",
                                "pass cameras=[...] (one name per entry) or a dict camera → detections")
        cams, outputs = list(cameras), list(detections)
        if len(cams) != len(outputs):
            raise FrontendError(fe, "cameras", f"{len(cams)} names for {len(outputs)} detection sets",
                                "pass one camera name per detection set")
    affines = per_camera(to_image, cams, fe, "to_image")
    parsed = [_parse_camera(x, K, fe, c, image_ids, allow_pickle) for c, x in zip(cams, outputs)]
    T = n_frames if n_frames is not None else max((d.kp.shape[0] for d in parsed), default=0)
    if T == 0:
        raise FrontendError(fe, "detections", "no frames", "pass at least one frame of detections")
    assigned = []
    for c, d in zip(cams, parsed):
        if d.kp.shape[0] > T:
            raise FrontendError(fe, f"{c}.frames", f"{d.kp.shape[0]} frames of detections, n_frames = {T}",
                                "pass n_frames covering every detection")
        assigned.append(_assign(d, c, fe, ids if ids is not None else None, max_people, person))
    found = sorted({n for a in assigned for n in a.ravel() if n})
    order = tuple(people) if people is not None else tuple(found)
    extra = [p for p in found if p not in order]
    if extra:
        raise FrontendError(fe, "people", f"detections of people {extra} not in people={list(order)}",
                            "list every person, or map the extra tracks away with ids")
    C, H, Kt = len(cams), len(order), len(dst_names)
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
    return Keypoints2D(fe, target, tuple(cams), order, uv, conf, boxes)

"""Keypoint files as detectors write them, one camera at a time → :class:`Detections`.

What :func:`~trophies_graph.frontends.keypoints.read_keypoints` reads for each camera: a folder of
per-frame JSON files (OpenPose, mmpose), one per-image results file (COCO results, AlphaPose,
COCO-WholeBody, mmpose inferencer ``predictions``), a list of per-frame instances, or arrays
(``keypoints`` / ``scores``, numpy or torch). Every instance becomes rows of (K, 3) [u, v, c]
(pixels of the image the detector saw, confidence), with the detector's own score and track id
when the file has them; images map to frames by image (:mod:`.images`), never by id.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from trophies_graph.body.layouts import LAYOUTS
from trophies_graph.frontends._common import FrontendError, as_float, as_int, is_tensor, load_file
from trophies_graph.frontends.images import frame_images, frame_index, image_key, mapping_from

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
_PARTS = (("foot_kpts", 6), ("face_kpts", 68), ("lefthand_kpts", 21), ("righthand_kpts", 21))
_TRACK_KEYS = ("track_id", "person_id", "idx")


class Detections:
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


def _to_dets(entries, K: int, fe: str, T: int, images=()) -> Detections:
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
    return Detections(kp, sc, tid, box, bs, det, images)


def _from_list(x: Sequence, K: int, fe: str, cam: str, frame_kw: dict) -> Detections:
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


def _from_folder(folder: Path, K: int, fe: str, cam: str, frame_kw: dict) -> Detections:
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


def _from_arrays(d: Mapping, K: int, fe: str, cam: str) -> Detections:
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
    return Detections(kp[..., :2], sc, tid, box, bs, det)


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


def parse_camera(x, K: int, fe: str, cam: str, frame_kw: dict, allow_pickle: bool) -> Detections:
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


__all__ = ["Detections", "NATIVE_LAYOUTS", "parse_camera", "sniff_layout"]

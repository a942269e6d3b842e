"""Person segmenters (Grounded-SAM-2, SAM 2 video, DEVA) → label images → ``PersonMasks``.

Fields read, one camera (one video) at a time:

- label images (N, h, w) of object ids, 0 = background: Grounded-SAM-2's
  ``mask_data/mask_<frame>.npy`` (uint16; ``json_data/mask_<frame>.json`` lists
  ``labels: {id: {instance_id, class_name, x1, y1, x2, y2}}``, used to keep ``class_name``);
- per-frame object masks: SAM 2's ``propagate_in_video`` yields ``(frame_idx, obj_ids,
  mask_logits (n, 1, h, w))`` — pass ``{obj_id: mask}`` dicts or ``(obj_ids, masks)`` pairs per
  frame (logits > 0 or bools); where objects overlap the first listed wins.

Writers read (no real output file was found in a public repository): Grounded-SAM-2
(IDEA-Research/Grounded-SAM-2, commit 2c0178f77480f4b07107bcbfa8573fb3db3ebee8)
``grounded_sam2_tracking_demo_with_continuous_id.py``: per frame ``np.save(mask_data/mask_<frame>.npy,
mask_img.astype(np.uint16))`` (object id per pixel) and ``json_data/mask_<frame>.json`` from
``utils/mask_dictionary_model.py`` ``MaskDictionaryModel.to_dict`` (``labels`` by object id with
``instance_id``, ``class_name``, box); SAM 2 (facebookresearch/sam2, commit
2b90b9f5ceec907a1c18123530e92e794ad901a4) ``sam2/sam2_video_predictor.py``
``propagate_in_video`` yields ``frame_idx, obj_ids, video_res_masks`` (logits at the video's
resolution).

Identities: object ids are per video. ``ids`` maps object id → session person id (dict, or dict
camera → dict); unmapped objects are background. Without ``ids`` a person is ``str(obj_id)``.
:func:`check_identities` then checks the mapping across views against the 2D keypoints (whose
people are consistent across cameras): in each camera the keypoints of person h must fall in
h's mask, not in another person's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from trophies_graph.frontends._common import FrontendError, as_array, as_float, as_int, as_size, load_file
from trophies_graph.frontends.depth import resize_to_image
from trophies_graph.session import PersonMasks, apply_affine

FRONTENDS = ("sam2", "grounded_sam2", "deva", "masks")


@dataclass(frozen=True, eq=False)
class Segmentation:
    """One camera's masks: ``labels`` (N, h, w) int64 object ids (0 background) for ``frames``
    (N,), ``to_image`` (2, 3) grid → original pixels, ``ids`` object id → person id."""

    frontend: str
    camera: str
    frames: np.ndarray
    labels: np.ndarray
    to_image: np.ndarray
    ids: dict

    def to_person_masks(self, people: Sequence[str]) -> PersonMasks:
        """Label ``h + 1`` for ``people[h]``; objects of other people are an error."""
        lut = {}
        for obj, p in self.ids.items():
            if p not in people:
                raise FrontendError(self.frontend, "ids", f"camera {self.camera!r}: object {obj} → unknown person {p!r} "
                                    f"(people: {list(people)})", "map objects to the session's people")
            lut[obj] = list(people).index(p) + 1
        if len(people) > 255:
            raise FrontendError(self.frontend, "people", "more than 255 people", "split the session")
        out = np.zeros(self.labels.shape, np.uint8)
        for obj, lab in lut.items():
            out[self.labels == obj] = lab
        return PersonMasks(self.camera, self.frames, out, self.to_image)


def _frame_labels(entry, fe: str, fld: str) -> np.ndarray:
    """One frame → (h, w) int64 object-id image."""
    if isinstance(entry, Mapping):
        items = list(entry.items())
    elif isinstance(entry, tuple) and len(entry) == 2:  # SAM 2: (obj_ids, masks)
        obj_ids = np.ravel(as_array(entry[0], fe, f"{fld}.obj_ids", "int"))
        m = as_array(entry[1], fe, f"{fld}.masks", "float" if _is_float(entry[1]) else "int")
        items = list(zip(obj_ids.tolist(), m))
    else:
        lab = as_array(entry, fe, fld, "int", fix="pass label images of object ids (integers, 0 = background)")
        if lab.ndim != 2:
            raise FrontendError(fe, fld, f"expected an h×w label image, got shape {'×'.join(map(str, lab.shape))}",
                                "pass one label image per frame")
        return lab.astype(np.int64)
    out = None
    for obj, m in items:
        m = np.asarray(m)
        m = m.reshape(m.shape[-2:]) if m.ndim > 2 else m
        b = m > 0 if m.dtype.kind == "f" else m.astype(bool)
        if out is None:
            out = np.zeros(b.shape, np.int64)
        if b.shape != out.shape:
            raise FrontendError(fe, fld, f"object {obj}: mask {b.shape} differs from {out.shape}", "pass masks of one size")
        if int(obj) <= 0:
            raise FrontendError(fe, fld, f"object id {obj} ≤ 0", "object ids are positive (0 is background)")
        out[b & (out == 0)] = int(obj)
    if out is None:
        raise FrontendError(fe, fld, "no masks in this frame and no size", "pass a label image of zeros for an empty frame")
    return out


def _is_float(x) -> bool:
    dt = getattr(x, "dtype", None)
    return dt is not None and ("float" in str(dt))


def _grounded_sam2_folder(folder: Path, fe: str, class_name: str | None) -> tuple[list, set]:
    """Grounded-SAM-2's output folder → ``(entries, drop)``: the per-frame label images of
    ``mask_data/*.npy`` in file order, and the object ids whose ``json_data`` ``class_name``
    differs from ``class_name``."""
    mdir = folder / "mask_data" if (folder / "mask_data").is_dir() else folder
    files = sorted(mdir.glob("*.npy"))
    if not files:
        raise FrontendError(fe, str(mdir), "no .npy label images", "pass Grounded-SAM-2's output folder")
    entries = [load_file(f, fe) for f in files]
    drop: set[int] = set()
    jdir = folder / "json_data"
    if class_name is not None and jdir.is_dir():
        for f in files:
            j = jdir / (f.stem + ".json")
            if j.is_file():
                for k, v in load_file(j, fe).get("labels", {}).items():
                    if isinstance(v, Mapping) and v.get("class_name", class_name) != class_name:
                        drop.add(int(k))
    return entries, drop


def _label_stack(masks, fe: str) -> np.ndarray:
    """Per-frame entries (label image, ``{obj_id: mask}``, ``(obj_ids, masks)`` or a file) or an
    (N, h, w) / (h, w) label array → (N, h, w) int64 object ids, N ≥ 1."""
    if isinstance(masks, (list, tuple)):
        labs = [_frame_labels(load_file(e, fe) if isinstance(e, (str, Path)) else e, fe, f"masks[{n}]")
                for n, e in enumerate(masks)]
        if len({lab.shape for lab in labs}) > 1:
            raise FrontendError(fe, "masks", "label images of different sizes", "resize every frame's mask the same")
        L = np.stack(labs) if labs else None
    else:
        L = as_array(masks, fe, "masks", "int", fix="pass (N, h, w) label images of object ids")
        if L.ndim == 2:
            L = L[None]
        if L.ndim != 3:
            raise FrontendError(fe, "masks", f"expected N×h×w label images, got shape {'×'.join(map(str, L.shape))}",
                                "pass one label image per frame")
        L = L.astype(np.int64)
    if L is None or len(L) == 0:
        raise FrontendError(fe, "masks", "no frames", "pass at least one frame")
    return L


def _person_table(L: np.ndarray, fr: np.ndarray, camera: str, ids, fe: str) -> dict:
    """Object id → person id for the objects of the labels L (N, h, w) (``ids``, or ``str(obj)``);
    unmapped objects are set to background in L (in place). Two objects of one person are an
    error when they appear together in a frame (``fr`` (N,) names it)."""
    N = len(L)
    objs = sorted(int(o) for o in np.unique(L) if o > 0)
    mapping = ids.get(camera, ids) if isinstance(ids, Mapping) else None
    if isinstance(mapping, Mapping) and mapping and all(isinstance(v, Mapping) for v in mapping.values()):
        raise FrontendError(fe, "ids", f"no object-id mapping for camera {camera!r}", "give ids[camera] for every camera")
    if mapping is None:
        table = {o: str(o) for o in objs}
    else:
        table = {int(o): str(p) for o, p in mapping.items() if int(o) in objs}
        for o in objs:
            if o not in table:
                L[L == o] = 0
    persons = list(table.values())
    dup = {p for p in persons if persons.count(p) > 1}
    if dup:
        p = sorted(dup)[0]
        both = [o for o, q in table.items() if q == p]
        # two objects of one person: fine only if they never appear in the same frame
        together = [(int(fr[n])) for n in range(N) if all((L[n] == o).any() for o in both)]
        if together:
            raise FrontendError(fe, "ids", f"camera {camera!r}: objects {both} both map to person {p!r} and appear "
                                f"together in frame {together[0]}", "map each object to a different person")
    return table


def read_masks(masks, *, camera: str, frames=None, frontend: str = "sam2", ids=None, to_image=None,
               original_size=None, class_name: str | None = "person") -> Segmentation:
    """One camera's masks → :class:`Segmentation` (fields in the module docstring).

    ``masks``: (N, h, w) label images (array / tensor), a list of per-frame entries (label image,
    ``{obj_id: mask}``, ``(obj_ids, masks)`` or a file), or a Grounded-SAM-2 output folder
    (``mask_data/``, optional ``json_data/``; frames in file order unless ``frames`` is given;
    objects whose ``class_name`` differs from ``class_name`` are dropped)."""
    fe = frontend
    drop: set[int] = set()
    if isinstance(masks, (str, Path)) and Path(masks).is_dir():
        masks, drop = _grounded_sam2_folder(Path(masks), fe, class_name)
    elif isinstance(masks, (str, Path)):  # one file: a label stack (N, h, w) or one frame
        masks = load_file(masks, fe)
        if isinstance(masks, Mapping):
            masks = next(iter(masks.values()))
    L = _label_stack(masks, fe)
    N, h, w = L.shape
    fr = np.arange(N) if frames is None else as_int(frames, fe, "frames", (N,), fix=f"pass one frame index per mask ({N})")
    if (L < 0).any():
        raise FrontendError(fe, "masks", "negative object id", "object ids are ≥ 0 (0 = background)")
    for obj in drop:
        L[L == obj] = 0
    if to_image is not None:
        A = as_float(to_image, fe, "to_image", (2, 3), dims="2×3", finite=True, ints_ok=True)
    elif original_size is not None:
        A = resize_to_image((w, h), as_size(original_size, fe, "original_size"))
    else:
        raise FrontendError(fe, "to_image", "masks without their pixel transform",
                            "pass original_size=(W, H) of the images (identity when the masks have that size), or to_image=")
    table = _person_table(L, fr, camera, ids, fe)
    return Segmentation(fe, camera, fr, L, A, table)


def check_identities(masks: Sequence[PersonMasks], uv: np.ndarray, camera_names: Sequence[str],
                     people: Sequence[str], frontend: str = "masks", min_votes: int = 3,
                     max_disagreement: float = 0.5) -> dict:
    """Check that mask identities agree with the keypoint identities in every camera.

    For each camera, person h and masked frame with ≥ ``min_votes`` keypoints of h on some
    person's mask, the frame votes for the label most of them fall on. If more than
    ``max_disagreement`` of h's voting frames in a camera name another person g, the views
    disagree on who is who: :class:`FrontendError` naming the camera, h and g. Returns per
    (camera, person) the fraction of agreeing frames."""
    report = {}
    for rec in masks:
        i = list(camera_names).index(rec.camera)
        n_l, gh, gw = rec.labels.shape
        Ainv = np.linalg.inv(np.vstack([rec.to_image, [0.0, 0.0, 1.0]]))[:2]
        for h, person in enumerate(people):
            agree, disagree, other = 0, 0, {}
            for n, t in enumerate(rec.frames):
                pts = uv[i, t, h]
                pts = pts[np.isfinite(pts[:, 0])]
                if len(pts) == 0:
                    continue
                g = np.round(apply_affine(Ainv, pts)).astype(int)
                inside = (g[:, 0] >= 0) & (g[:, 0] < gw) & (g[:, 1] >= 0) & (g[:, 1] < gh)
                lab = rec.labels[n][g[inside, 1], g[inside, 0]]
                lab = lab[lab > 0]
                if len(lab) < min_votes:
                    continue
                vote = int(np.bincount(lab).argmax())
                if vote == h + 1:
                    agree += 1
                else:
                    disagree += 1
                    other[vote] = other.get(vote, 0) + 1
            total = agree + disagree
            if total == 0:
                continue
            report[(rec.camera, person)] = agree / total
            if disagree / total > max_disagreement:
                g = max(other, key=other.get) - 1
                raise FrontendError(
                    frontend, "ids", f"camera {rec.camera!r}: the keypoints of {person!r} lie on the mask of "
                    f"{people[g]!r} in {disagree} of {total} frames; the views disagree on who is who",
                    f"fix the object-id → person mapping of camera {rec.camera!r} (ids[{rec.camera!r}]), or the "
                    "detector's track ids there")
    return report

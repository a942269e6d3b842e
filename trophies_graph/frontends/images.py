"""Which frame each image is: per-image detector files (COCO results, AlphaPose, mmpose per-image
predictions, a folder of per-frame JSON files) → frame indices, never the ids themselves.

A per-image file names its images by an id (COCO's integer ``image_id``) or a file name
(AlphaPose's ``"9.jpg"``, an mmpose / OpenPose JSON file's stem). :func:`frame_index` turns the
distinct images of one camera into frames, by (first that applies):

1. ``image_ids``: a dict image → frame index, a list of images in frame order, a COCO annotation
   file (path or loaded dict: its ``images`` list in order; an image is matched by its ``id`` or
   its ``file_name``);
2. ``frames="compact"`` (default): the distinct images in sorted order are frames 0, 1, …
   (integer ids numerically; names by the number in them, ``"9.jpg"`` before ``"10.jpg"``);
3. ``frames="number"``: the id, or the number in the name (its last run of digits), is the frame
   (``"000123.jpg"`` → 123), keeping gaps for images without detections.

Images are matched as text and by file name (``"785"``, ``785`` and ``"a/b/000000000785.jpg"``'s
name ``"000000000785.jpg"`` are distinct keys; an integer id matches a name only through
``image_ids``). Names that cannot be ordered (no number, or two names with the same number), an
image missing from ``image_ids``, and a mapping that would create more than ``max_empty_frames``
frames without an image are :class:`~trophies_graph.frontends._common.FrontendError`.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from trophies_graph.frontends._common import FrontendError

#: Default bound on the frames without an image that numbering by id may create.
MAX_EMPTY_FRAMES = 10_000
FRAME_MODES = ("compact", "number")


def image_key(img) -> str:
    """The text an image is matched by: an integer id as its digits, a name without its folder."""
    if isinstance(img, (bool, np.bool_)):
        raise TypeError("a boolean is not an image id")
    if isinstance(img, (int, np.integer)):
        return str(int(img))
    if isinstance(img, (float, np.floating)):
        if not np.isfinite(img) or float(img) != int(img):
            raise ValueError(f"non-integer image id {img!r}")
        return str(int(img))
    if isinstance(img, str):
        return img.replace("\\", "/").rsplit("/", 1)[-1]
    raise TypeError(f"image id of type {type(img).__name__}")


def image_number(key: str) -> int | None:
    """The number in an image key: the key itself if all digits, else the last run of digits
    of its stem (``"cam1_000123.jpg"`` → 123); None without digits."""
    if key.isdigit():
        return int(key)
    stem = key.rsplit(".", 1)[0] if "." in key else key
    runs = re.findall(r"\d+", stem)
    return int(runs[-1]) if runs else None


def _annotation_images(doc, fe: str, what: str) -> list[tuple[str, ...]]:
    images = doc.get("images") if isinstance(doc, Mapping) else None
    if not isinstance(images, list) or not images:
        raise FrontendError(fe, what, "a COCO annotation file without an 'images' list",
                            "pass the annotation file the detections were run on, or a list of image ids in frame order")
    out = []
    for n, im in enumerate(images):
        if not isinstance(im, Mapping) or ("id" not in im and "file_name" not in im):
            raise FrontendError(fe, f"{what}.images[{n}]", "an image without 'id' or 'file_name'",
                                "pass COCO image records {id, file_name, ...}")
        try:
            out.append(tuple(image_key(im[k]) for k in ("id", "file_name") if k in im))
        except (TypeError, ValueError) as exc:
            raise FrontendError(fe, f"{what}.images[{n}]", f"unusable image id ({exc})",
                                "pass integer ids or file names") from None
    return out


def mapping_from(image_ids, fe: str, field: str = "image_ids") -> dict[str, int]:
    """``image_ids`` (dict, list, COCO annotation file or dict) → {image key: frame index}."""
    if isinstance(image_ids, (str, Path)):
        p = Path(image_ids)
        try:
            image_ids = json.loads(p.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise FrontendError(fe, field, f"cannot read {p} ({type(exc).__name__}: {exc})",
                                "pass a COCO annotation JSON file or a JSON list of image ids") from None
        field = str(p)
    out: dict[str, int] = {}
    try:
        if isinstance(image_ids, Mapping) and "images" in image_ids:
            for t, keys in enumerate(_annotation_images(image_ids, fe, field)):
                for k in keys:
                    out.setdefault(k, t)
        elif isinstance(image_ids, Mapping):
            for k, t in image_ids.items():
                if isinstance(t, (bool, np.bool_)) or not isinstance(t, (int, np.integer)) or t < 0:
                    raise FrontendError(fe, f"{field}[{k!r}]", f"frame index {t!r} is not a non-negative integer",
                                        "map each image to a frame index 0, 1, …")
                out[image_key(k)] = int(t)
        elif isinstance(image_ids, (list, tuple, np.ndarray)):
            for t, k in enumerate(image_ids):
                key = image_key(k.item() if isinstance(k, np.generic) else k)
                if key in out:
                    raise FrontendError(fe, field, f"image {k!r} is listed twice (positions {out[key]} and {t})",
                                        "list each image once, in frame order")
                out[key] = t
        else:
            raise FrontendError(fe, field, f"unsupported {type(image_ids).__name__}",
                                "pass a dict image → frame, a list of images in frame order, or a COCO annotation file")
    except (TypeError, ValueError) as exc:
        raise FrontendError(fe, field, f"unusable image id ({exc})", "pass integer ids or file names") from None
    return out


def frame_index(images: Sequence[str], *, fe: str, cam: str, image_ids=None, frames: str = "compact",
                max_empty_frames: int = MAX_EMPTY_FRAMES) -> tuple[dict[str, int], int]:
    """Distinct image keys of one camera → ({key: frame}, number of frames) (module docstring)."""
    if frames not in FRAME_MODES:
        raise FrontendError(fe, "frames", f"unknown mode {frames!r}", f"pass one of {', '.join(FRAME_MODES)}")
    keys = list(dict.fromkeys(images))
    if not keys:
        return {}, 0
    if image_ids is not None:
        table = image_ids if isinstance(image_ids, dict) and all(isinstance(v, int) for v in image_ids.values()) \
            and all(isinstance(k, str) for k in image_ids) else mapping_from(image_ids, fe)
        missing = [k for k in keys if k not in table]
        if missing:
            raise FrontendError(fe, f"{cam}.image_id", f"{len(missing)} image(s) not in image_ids, first {missing[0]!r} "
                                f"(image_ids has {len(table)} images, e.g. {next(iter(table))!r})",
                                "pass the image list / annotation file the detections were run on")
        index = {k: table[k] for k in keys}
    else:
        numbers = {k: image_number(k) for k in keys}
        bad = [k for k, n in numbers.items() if n is None]
        if bad:
            raise FrontendError(fe, f"{cam}.image_id", f"image names cannot be ordered: {bad[0]!r} has no number "
                                f"({len(bad)} of {len(keys)} names without one)",
                                "pass image_ids (a list of the images in frame order, or the COCO annotation file)")
        by_number: dict[int, str] = {}
        for k, n in numbers.items():
            if n in by_number:
                raise FrontendError(fe, f"{cam}.image_id", f"image names cannot be ordered: {by_number[n]!r} and {k!r} "
                                    f"both have the number {n}",
                                    "pass image_ids (a list of the images in frame order, or the COCO annotation file)")
            by_number[n] = k
        if frames == "compact":
            index = {by_number[n]: t for t, n in enumerate(sorted(by_number))}
        else:
            index = dict(numbers)
    T = max(index.values()) + 1
    empty = T - len(set(index.values()))
    if empty > max_empty_frames:
        lo, hi = min(index.values()), max(index.values())
        raise FrontendError(fe, f"{cam}.image_id", f"{len(keys)} images would become {T} frames ({empty} without an "
                            f"image; frames {lo} … {hi}), more than max_empty_frames = {max_empty_frames}",
                            "use frames='compact' (consecutive frames in image order), pass image_ids, or raise "
                            "max_empty_frames if the gaps are real")
    return index, T


def frame_images(index: Mapping[str, int], T: int) -> tuple[str, ...]:
    """The image key of each of ``T`` frames ('' for a frame without an image)."""
    out = [""] * T
    for k, t in index.items():
        out[t] = k if not out[t] else out[t]
    return tuple(out)

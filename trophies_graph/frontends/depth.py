"""Metric monocular depth (ZoeDepth, Depth-Anything metric, Metric3D) → ``DepthSource(kind="depth")``.

Fields read: one depth map per frame of one camera, metres along the camera z axis, as
(N, h, w) / (N, 1, h, w) arrays or tensors (``model.infer_pil(img)`` of ZoeDepth,
``infer_image(img)`` of Depth-Anything-V2 metric), a list of them, or files: ``.npy`` / ``.npz``
(first array) in metres, or 16-bit ``.png`` holding ``depth · png_scale`` (ZoeDepth's
``save_raw_16bit``: 256). A pixel has no value when its depth is not finite, ≤ ``min_depth``
(0: also what a masked map writes), ≥ ``max_depth`` (e.g. the model's range: ZoeDepth NYU 10 m,
KITTI 80 m), or where ``valid`` (N, h, w) is False. Confidence: ``conf`` if given, else 1 where
valid. ``to_image`` maps map pixels to original pixels; without it, ``original_size`` (W, H)
gives the pure resize affine (maps are usually at the original size: identity).

Writers read (no real output file was found in a public repository): ZoeDepth (isl-org/ZoeDepth,
commit d87f17b2f5fdcb174cf4fb115491f4a6c60de152) ``zoedepth/utils/misc.py`` ``save_raw_16bit``:
``(depth · 256).astype(np.uint16)`` saved as a PNG (truncation, so the read value is up to
1/256 m short), ``infer_pil`` returns metres; Depth-Anything metric depth (LiheYoung/Depth-Anything,
commit 1d03336771fe09c5398ffdd211441e33941a97dc) ``metric_depth/depth_to_pointcloud.py``: the
model's ``metric_depth`` output in metres (it writes ``.ply`` point clouds, which are not read
here; pass the depth array), and its vendored ``zoedepth/utils/misc.py`` has the same
``save_raw_16bit``.

The record is metric (``scale_known=True``) with the stated relative error ``rel_error``
(fraction of the depth, after the view's scale; 5 % is typical of these models indoors — pass
your own).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trophies_graph.frontends._common import FrontendError, as_float, as_int, as_size, is_tensor, load_file
from trophies_graph.session import DepthSource

FRONTENDS = ("zoedepth", "depth_anything", "metric3d", "depth")


def resize_to_image(grid_size, original_size) -> np.ndarray:
    """(2, 3) affine of a map of ``grid_size`` (w, h) resized from an image of ``original_size``
    (W, H), pixel centres aligned: ``x = (u + ½)·W/w − ½``."""
    (w, h), (W, H) = grid_size, original_size
    sx, sy = W / w, H / h
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5]])


def _read_map(x, fe: str, fld: str, png_scale: float) -> np.ndarray:
    if isinstance(x, (str, Path)):
        p = Path(x)
        if p.suffix.lower() == ".png":
            import cv2

            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise FrontendError(fe, str(p), "unreadable PNG", "check the file")
            if img.dtype != np.uint16 or img.ndim != 2:
                raise FrontendError(fe, str(p), f"expected a 16-bit single-channel PNG, got {img.dtype} "
                                    f"{'×'.join(map(str, img.shape))}",
                                    "pass the raw 16-bit depth (ZoeDepth's save_raw_16bit), not a colourised one")
            return img.astype(np.float64) / png_scale
        x = load_file(p, fe)
        if isinstance(x, dict):
            x = next(iter(x.values()))
    return as_float(x, fe, fld)


def read_depth(maps, *, camera: str, frames, frontend: str = "zoedepth", source: str | None = None,
               to_image=None, original_size=None, png_scale: float = 256.0, min_depth: float = 0.0,
               max_depth: float | None = None, valid=None, conf=None, rel_error: float = 0.05) -> DepthSource:
    """One camera's metric depth maps → :class:`~trophies_graph.session.DepthSource` (module docstring)."""
    fe = frontend
    fr = as_int(frames, fe, "frames", (None,), fix="pass one frame index per depth map")
    N = len(fr)
    if isinstance(maps, (list, tuple)) and not is_tensor(maps):
        D = np.stack([_read_map(m, fe, f"maps[{n}]", png_scale).squeeze() for n, m in enumerate(maps)]) if maps else None
    else:
        D = _read_map(maps, fe, "maps", png_scale)
    if D is None:
        raise FrontendError(fe, "maps", "no depth maps", "pass one map per frame")
    if D.ndim == 4 and D.shape[1] == 1:
        D = D[:, 0]
    if D.ndim == 2 and N == 1:
        D = D[None]
    if D.ndim != 3 or D.shape[0] != N:
        raise FrontendError(fe, "maps", f"expected shape N×h×w with N = {N} frames, got {'×'.join(map(str, D.shape))}",
                            "pass one depth map per entry of frames")
    h, w = D.shape[1:]
    if to_image is not None:
        A = as_float(to_image, fe, "to_image", (2, 3), dims="2×3", finite=True, ints_ok=True)
    elif original_size is not None:
        A = resize_to_image((w, h), as_size(original_size, fe, "original_size"))
    else:
        raise FrontendError(fe, "to_image", "depth maps without their pixel transform",
                            "pass original_size=(W, H) of the images (identity when the maps have that size), or to_image=")
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(D) & (D > min_depth)
        if max_depth is not None:
            ok &= D < max_depth
    if valid is not None:
        v = as_int(valid, fe, "valid", (N, h, w), dims="N×h×w").astype(bool)
        ok &= v
    if conf is not None:
        c = as_float(conf, fe, "conf", (N, h, w), dims="N×h×w")
        if (c[ok] < 0).any():
            raise FrontendError(fe, "conf", "negative confidence", "pass confidences ≥ 0")
        c = np.where(ok, c, 0.0)
    else:
        c = ok.astype(np.float64)
    return DepthSource(source or fe, camera, "depth", fr, np.where(ok, D, np.nan), c, A, True, rel_error)

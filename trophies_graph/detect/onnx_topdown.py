"""Top-down keypoint models in ONNX (RTMPose, ViTPose exports): person boxes → keypoints in our layouts.

Optional extra ``onnx`` (``onnxruntime``). No model ships with this library and none is
downloaded: the user gives the ``.onnx`` file of a model they have.

:class:`OnnxTopDown` (``model(frame_bgr, boxes) -> (uv, conf)``):

- **Input**: one image tensor N × 3 × H × W (NCHW, float32; N may be dynamic: all boxes go in
  one batch, else one box per call). Each box [u_min, v_min, u_max, v_max] (frame pixels, pixel
  centre origin) is enlarged by ``padding`` about its centre, widened or heightened to the
  input's aspect W / H, and warped to W × H (``cv2.warpAffine``, bilinear): with the box centre
  (c_u, c_v) and ``s`` frame pixels per input pixel, input pixel (i, j) shows frame pixel
  ``u = c_u + s·(i + ½ − W/2)``, ``v = c_v + s·(j + ½ − H/2)``. Pixels are RGB (``rgb=True``)
  or BGR, normalised as ``(x − mean) / std`` per channel (0–255 scale; the mmpose defaults).
- **Outputs**, recognised by shape: a heatmap N × K × h × w (ViTPose, SimpleBaseline), or two
  SimCC vectors N × K × W·r and N × K × H·r (RTMPose, r = ``simcc_split``, 2 by default).
  Heatmap: the peak cell, refined by a quarter cell towards the larger neighbour on each axis,
  mapped to input pixels by ``i = (x + ½)·W/w − ½``; confidence = the peak value. SimCC:
  ``i = argmax / r``, confidence = the smaller of the two maxima. Confidences are clipped to
  [0, 1].
- **Layout**: the model's K keypoints are those of ``layout`` (a name of
  :data:`trophies_graph.body.layouts.LAYOUTS`, e.g. ``coco17`` for RTMPose / ViTPose COCO
  models, ``halpe26`` for RTMPose body8-halpe26), in that order; a K that disagrees is an error.

:class:`OnnxPoseDetector` is a :class:`~trophies_graph.detect.protocol.Detector`: the boxes
(and the masks) come from a person detector (by default
:class:`~trophies_graph.detect.mediapipe_multi.MediaPipeMultiPose`), the keypoints from the
ONNX model.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trophies_graph.body.layouts import LAYOUTS
from trophies_graph.detect.mediapipe_multi import MediaPipeMultiPose
from trophies_graph.detect.protocol import DetectorNotInstalled, boxes_from_keypoints
from trophies_graph.errors import InputError, check_array, check_name

__all__ = ["OnnxPoseDetector", "OnnxTopDown"]

#: How to install the optional extra.
INSTALL = ".venv/bin/pip install -e '.[onnx]'  (onnxruntime)"


def _ort():
    try:
        import onnxruntime
    except ImportError as exc:
        raise DetectorNotInstalled(f"the ONNX top-down detector needs the optional extra 'onnx' (package onnxruntime), "
                                   f"which is not installed ({exc}); install it with: {INSTALL}") from None
    return onnxruntime


class OnnxTopDown:
    """A top-down keypoint model from an ONNX file (module docstring).

    ``model_path``: the ``.onnx`` file; ``layout``: its keypoints' layout; ``input_size``
    (W, H): only for a model whose input size is dynamic; ``mean``, ``std`` (per channel,
    0–255), ``rgb``, ``padding``, ``simcc_split``: pre/post-processing; ``providers``:
    onnxruntime execution providers."""

    def __init__(self, model_path, layout: str = "coco17", *, input_size: tuple[int, int] | None = None,
                 mean=(123.675, 116.28, 103.53), std=(58.395, 57.12, 57.375), rgb: bool = True,
                 padding: float = 1.25, simcc_split: float = 2.0, providers=("CPUExecutionProvider",)):
        ort = _ort()
        path = Path(model_path)
        if not path.is_file():
            raise InputError(f"{path}: no such ONNX model file")
        check_name(layout, "keypoint layout", tuple(LAYOUTS))
        self.layout, self.path = layout, str(path)
        K = len(LAYOUTS[layout])
        try:
            self._sess = ort.InferenceSession(str(path), providers=list(providers))
        except Exception as exc:  # onnxruntime raises its own exception types for invalid files
            raise InputError(f"{path}: onnxruntime cannot load this model ({type(exc).__name__}: {exc})") from None
        ins = self._sess.get_inputs()
        if len(ins) != 1:
            raise InputError(f"{path}: a top-down model takes one image input, this one has {len(ins)} "
                             f"({', '.join(i.name for i in ins)})")
        shape = list(ins[0].shape)
        if len(shape) != 4:
            raise InputError(f"{path}: input {ins[0].name!r} has shape {shape}; expected N×3×H×W (NCHW image batch)")
        if shape[1] != 3:
            raise InputError(f"{path}: input {ins[0].name!r} has shape {shape}: expected 3 colour channels in axis 1 "
                             "(N×3×H×W, NCHW); a model exported channels-last or for grey images does not fit")
        H, W = shape[2], shape[3]
        if not (isinstance(H, int) and isinstance(W, int)):
            if input_size is None:
                raise InputError(f"{path}: input {ins[0].name!r} has a dynamic size {shape}; pass input_size=(W, H), "
                                 "e.g. (192, 256) for RTMPose-m / ViTPose-B")
            W, H = int(input_size[0]), int(input_size[1])
        elif input_size is not None and (int(input_size[0]), int(input_size[1])) != (W, H):
            raise InputError(f"{path}: input_size {tuple(input_size)} disagrees with the model's fixed input "
                             f"{W}×{H} (W×H)")
        self.input_name, self.input_size = ins[0].name, (int(W), int(H))
        self.batch = None if isinstance(shape[0], int) and shape[0] == 1 else "dynamic"
        outs = self._sess.get_outputs()
        oshapes = [list(o.shape) for o in outs]
        if len(outs) == 1 and len(oshapes[0]) == 4:
            self.kind = "heatmap"
            k = oshapes[0][1]
        elif len(outs) == 2 and all(len(s) == 3 for s in oshapes):
            self.kind = "simcc"
            k = oshapes[0][1]
        else:
            raise InputError(f"{path}: outputs {oshapes}: expected one heatmap N×K×h×w or two SimCC vectors "
                             "N×K×(W·r) and N×K×(H·r)")
        if isinstance(k, int) and k != K:
            raise InputError(f"{path}: the model gives {k} keypoints, layout {layout!r} has {K}; pick the layout "
                             "of the model (coco17 for COCO models, halpe26 for body8-halpe26)")
        self.mean = np.asarray(mean, np.float32).reshape(1, 3, 1, 1)
        self.std = np.asarray(std, np.float32).reshape(1, 3, 1, 1)
        self.rgb, self.padding, self.simcc_split = bool(rgb), float(padding), float(simcc_split)
        self._K = K

    # ------------------------------------------------------------------ geometry
    def _scale_centre(self, box):
        W, H = self.input_size
        u0, v0, u1, v1 = box
        cu, cv = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
        bw, bh = max(u1 - u0, 1.0) * self.padding, max(v1 - v0, 1.0) * self.padding
        s = max(bw / W, bh / H)                      # frame pixels per input pixel
        return s, cu, cv

    def _crop(self, frame, box) -> np.ndarray:
        import cv2

        W, H = self.input_size
        s, cu, cv = self._scale_centre(box)
        # input pixel (i, j) ← frame pixel (cu + s·(i + ½ − W/2), cv + s·(j + ½ − H/2))
        A = np.array([[s, 0.0, cu + s * (0.5 - W / 2)], [0.0, s, cv + s * (0.5 - H / 2)]])
        return cv2.warpAffine(frame, A, (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))

    def _to_frame(self, ij: np.ndarray, box) -> np.ndarray:
        W, H = self.input_size
        s, cu, cv = self._scale_centre(box)
        return np.stack([cu + s * (ij[..., 0] + 0.5 - W / 2), cv + s * (ij[..., 1] + 0.5 - H / 2)], axis=-1)

    # ------------------------------------------------------------------ decoding
    def _decode_heatmap(self, hm: np.ndarray):
        W, H = self.input_size
        N, K, h, w = hm.shape
        flat = hm.reshape(N, K, -1)
        idx = flat.argmax(-1)
        conf = flat.max(-1)
        y, x = np.divmod(idx, w)
        xf, yf = x.astype(float), y.astype(float)
        n_, k_ = np.meshgrid(np.arange(N), np.arange(K), indexing="ij")
        right = np.where(x + 1 < w, hm[n_, k_, y, np.minimum(x + 1, w - 1)], -np.inf)
        left = np.where(x > 0, hm[n_, k_, y, np.maximum(x - 1, 0)], -np.inf)
        down = np.where(y + 1 < h, hm[n_, k_, np.minimum(y + 1, h - 1), x], -np.inf)
        up = np.where(y > 0, hm[n_, k_, np.maximum(y - 1, 0), x], -np.inf)
        xf += 0.25 * np.sign(np.nan_to_num(right - left, posinf=0.0, neginf=0.0))
        yf += 0.25 * np.sign(np.nan_to_num(down - up, posinf=0.0, neginf=0.0))
        ij = np.stack([(xf + 0.5) * W / w - 0.5, (yf + 0.5) * H / h - 0.5], axis=-1)
        return ij, conf

    def _decode_simcc(self, sx: np.ndarray, sy: np.ndarray):
        r = self.simcc_split
        ij = np.stack([sx.argmax(-1) / r, sy.argmax(-1) / r], axis=-1).astype(float)
        return ij, np.minimum(sx.max(-1), sy.max(-1))

    def __call__(self, frame_bgr: np.ndarray, boxes) -> tuple[np.ndarray, np.ndarray]:
        """Keypoints of each box: uv (N, K, 2) frame pixels, conf (N, K) in [0, 1]; boxes (N, 4)
        [u_min, v_min, u_max, v_max] px (rows with NaN give NaN keypoints, conf 0)."""
        b = check_array(boxes, "boxes ([u_min, v_min, u_max, v_max] per person)", (None, 4), finite=False)
        img = np.asarray(frame_bgr)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise InputError(f"frame: expected an h×w×3 uint8 BGR image, got {img.dtype} {img.shape}")
        N = len(b)
        uv, conf = np.full((N, self._K, 2), np.nan), np.zeros((N, self._K))
        ok = np.flatnonzero(np.isfinite(b).all(1))
        if not len(ok):
            return uv, conf
        crops = np.stack([self._crop(img, b[j]) for j in ok])                       # (n, H, W, 3) BGR
        if self.rgb:
            crops = crops[..., ::-1]
        x = (np.transpose(crops, (0, 3, 1, 2)).astype(np.float32) - self.mean) / self.std
        chunks = [x] if self.batch == "dynamic" else [x[i:i + 1] for i in range(len(x))]
        outs = [self._sess.run(None, {self.input_name: np.ascontiguousarray(c)}) for c in chunks]
        if self.kind == "heatmap":
            ij, cf = self._decode_heatmap(np.concatenate([o[0] for o in outs]))
        else:
            ij, cf = self._decode_simcc(np.concatenate([o[0] for o in outs]), np.concatenate([o[1] for o in outs]))
        if ij.shape[1] != self._K:
            raise InputError(f"{self.path}: the model gave {ij.shape[1]} keypoints, layout {self.layout!r} has {self._K}")
        for n, j in enumerate(ok):
            uv[j] = self._to_frame(ij[n], b[j])
            conf[j] = np.clip(cf[n], 0.0, 1.0)
        return uv, conf


class OnnxPoseDetector:
    """A :class:`~trophies_graph.detect.protocol.Detector`: person boxes and masks from
    ``person_detector`` (a Detector, default a new
    :class:`~trophies_graph.detect.mediapipe_multi.MediaPipeMultiPose`), keypoints from the ONNX
    top-down ``model`` (a path; ``layout`` and the other keywords go to :class:`OnnxTopDown`)."""

    name = "onnx"

    def __init__(self, model, layout: str = "coco17", person_detector=None, **options):
        self.model = model if isinstance(model, OnnxTopDown) else OnnxTopDown(model, layout, **options)
        self.layout = self.model.layout
        if person_detector is None:
            person_detector = MediaPipeMultiPose()
        self.person_detector = person_detector
        self.settings = {"model": self.model.path, "layout": self.layout, "kind": self.model.kind,
                         "input_size": list(self.model.input_size),
                         "person_detector": str(getattr(person_detector, "name", type(person_detector).__name__))}

    def detect(self, frame_bgr: np.ndarray):
        out = self.person_detector.detect(frame_bgr)
        boxes = out[3] if len(out) == 4 and out[3] is not None else boxes_from_keypoints(out[0], frame_bgr.shape[:2])
        uv, conf = self.model(frame_bgr, boxes)
        return uv, conf, out[2], np.asarray(boxes, dtype=np.float64)

    def close(self) -> None:
        self.person_detector.close()

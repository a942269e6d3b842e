"""trophies_graph.detect.onnx_topdown: loading, pre- and post-processing of a top-down ONNX model,
on small graphs this test builds with the onnx helper API (no weights shipped or downloaded).

The graphs are real models with known answers: a 1×1 convolution sends colour channel k % 3 of
the crop to keypoint k, so keypoint k peaks on the disc of that colour.

- heatmap model: conv → 4×4 average pooling → N×K×16×12 heatmap (ViTPose-like);
- SimCC model: conv → ×2 nearest upsampling → max over rows / columns → N×K×96 and N×K×128
  (RTMPose-like, split ratio 2).
"""

from __future__ import annotations

import numpy as np
import pytest

onnx = pytest.importorskip("onnx", reason="the onnx package (test extra) builds the test graphs")
pytest.importorskip("onnxruntime", reason="the optional extra 'onnx' (onnxruntime) is not installed")

from onnx import TensorProto, helper  # noqa: E402

from trophies_graph.body.layouts import LAYOUTS  # noqa: E402
from trophies_graph.errors import InputError  # noqa: E402

K = len(LAYOUTS["coco17"])
W_IN, H_IN = 48, 64


def _conv_weight():
    w = np.zeros((K, 3, 1, 1), np.float32)
    w[np.arange(K), np.arange(K) % 3] = 1.0 / 255.0
    return helper.make_tensor("w", TensorProto.FLOAT, w.shape, w.ravel())


def _save(graph, path):
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def heatmap_model(path, batch="N", channels=3):
    x = helper.make_tensor_value_info("image", TensorProto.FLOAT, [batch, channels, H_IN, W_IN])
    y = helper.make_tensor_value_info("heatmaps", TensorProto.FLOAT, [batch, K, H_IN // 4, W_IN // 4])
    nodes = [helper.make_node("Conv", ["image", "w"], ["c"]),
             helper.make_node("AveragePool", ["c"], ["heatmaps"], kernel_shape=[4, 4], strides=[4, 4])]
    w = _conv_weight()
    if channels != 3:
        a = np.zeros((K, channels, 1, 1), np.float32)
        w = helper.make_tensor("w", TensorProto.FLOAT, a.shape, a.ravel())
    return _save(helper.make_graph(nodes, "heatmap", [x], [y], [w]), path)


def simcc_model(path):
    x = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, H_IN, W_IN])
    sx = helper.make_tensor_value_info("simcc_x", TensorProto.FLOAT, [1, K, 2 * W_IN])
    sy = helper.make_tensor_value_info("simcc_y", TensorProto.FLOAT, [1, K, 2 * H_IN])
    scales = helper.make_tensor("scales", TensorProto.FLOAT, [4], [1.0, 1.0, 2.0, 2.0])
    nodes = [helper.make_node("Conv", ["image", "w"], ["c"]),
             helper.make_node("Resize", ["c", "", "scales"], ["up"], mode="nearest"),
             helper.make_node("ReduceMax", ["up"], ["simcc_x"], axes=[2], keepdims=0),
             helper.make_node("ReduceMax", ["up"], ["simcc_y"], axes=[3], keepdims=0)]
    return _save(helper.make_graph(nodes, "simcc", [x], [sx, sy], [_conv_weight(), scales]), path)


#: Disc centres (frame px) of the three colours for a person whose box is BOX.
BOX = np.array([200.0, 100.0, 296.0, 228.0])
DISCS = {0: (230.0, 130.0), 1: (270.0, 160.0), 2: (240.0, 200.0)}     # channel (RGB) → (u, v)


def frame_with_discs(shift=(0.0, 0.0)):
    import cv2

    img = np.zeros((300, 400, 3), np.uint8)
    for ch, (u, v) in DISCS.items():
        colour = [0, 0, 0]
        colour[2 - ch] = 255                                   # BGR image: RGB channel ch is BGR 2 − ch
        cv2.circle(img, (int(u + shift[0]), int(v + shift[1])), 5, colour, -1)
    return cv2.GaussianBlur(img, (0, 0), 4.0)   # one peak at each disc's centre, not a plateau


def expected(shift=(0.0, 0.0)):
    return np.array([DISCS[k % 3] for k in range(K)]) + np.asarray(shift)


@pytest.mark.parametrize("maker,tol", [(heatmap_model, 3.5), (simcc_model, 1.5)])
def test_keypoints_land_on_the_discs(tmp_path, maker, tol):
    from trophies_graph.detect.onnx_topdown import OnnxTopDown

    m = OnnxTopDown(maker(tmp_path / "m.onnx"), "coco17", mean=(0, 0, 0), std=(1, 1, 1))
    assert m.input_size == (W_IN, H_IN) and m.kind == ("heatmap" if maker is heatmap_model else "simcc")
    # the crop scale here is 2 frame px per input px (BOX 96×128 · padding 1.0 → 48×64)
    m.padding = 1.0
    for shift in ((0.0, 0.0), (-20.0, 35.0)):
        box = BOX + np.r_[shift, shift]
        uv, conf = m(frame_with_discs(shift), np.array([box, [np.nan] * 4]))
        assert uv.shape == (2, K, 2) and conf.shape == (2, K)
        np.testing.assert_allclose(uv[0], expected(shift), atol=tol)
        assert np.isnan(uv[1]).all() and (conf[1] == 0).all()
        assert ((conf[0] > 0.05) & (conf[0] <= 1.0)).all()


def test_padding_and_aspect_map_back_exactly(tmp_path):
    """A box of another aspect and padding 1.25: the warp and its inverse agree to the decoding's
    resolution, and several boxes go through one batch."""
    from trophies_graph.detect.onnx_topdown import OnnxTopDown

    m = OnnxTopDown(heatmap_model(tmp_path / "m.onnx"), "coco17", mean=(0, 0, 0), std=(1, 1, 1))
    wide = np.array([180.0, 110.0, 320.0, 220.0])             # wider than 3:4, padded 1.25
    uv, _ = m(frame_with_discs(), np.array([wide, wide]))
    s = max(140 * 1.25 / W_IN, 110 * 1.25 / H_IN)              # frame px per input px
    np.testing.assert_allclose(uv[0], expected(), atol=4 * s / 2 + 1.0)
    np.testing.assert_allclose(uv[0], uv[1])


def test_detector_wraps_a_person_detector(tmp_path):
    from trophies_graph.detect.onnx_topdown import OnnxPoseDetector
    from trophies_graph.detect.protocol import Detector, check_detections

    class Boxes:
        name, layout = "boxes", "coco17"

        def detect(self, frame):
            return np.zeros((1, K, 2)), np.zeros((1, K)), None, BOX[None].copy()

        def close(self):
            self.closed = True

    d = OnnxPoseDetector(heatmap_model(tmp_path / "m.onnx"), "coco17", person_detector=Boxes(), mean=(0, 0, 0),
                         std=(1, 1, 1), padding=1.0)
    assert isinstance(d, Detector)
    fd = check_detections(d.detect(frame_with_discs()), d.layout, (300, 400), "onnx")
    np.testing.assert_allclose(fd.uv[0], expected(), atol=3.5)
    np.testing.assert_allclose(fd.boxes[0], BOX)
    d.close()
    assert d.person_detector.closed


def test_bad_models_are_named(tmp_path):
    from trophies_graph.detect.onnx_topdown import OnnxTopDown

    with pytest.raises(InputError, match=r"grey\.onnx: input 'image' has shape \[1, 1, 64, 48\]: expected 3 colour"):
        OnnxTopDown(heatmap_model(tmp_path / "grey.onnx", batch=1, channels=1), "coco17")
    with pytest.raises(InputError, match=r"the model gives 17 keypoints, layout 'halpe26' has 26"):
        OnnxTopDown(heatmap_model(tmp_path / "m.onnx"), "halpe26")
    with pytest.raises(InputError, match=r"nope\.onnx: no such ONNX model file"):
        OnnxTopDown(tmp_path / "nope.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a protobuf" * 10)
    with pytest.raises(InputError, match=r"junk\.onnx: onnxruntime cannot load this model"):
        OnnxTopDown(junk)
    m = OnnxTopDown(heatmap_model(tmp_path / "ok.onnx"), "coco17")
    with pytest.raises(InputError, match=r"boxes .*expected shape N×4"):
        m(frame_with_discs(), np.zeros((2, 3)))


def test_missing_onnxruntime_names_the_extra(tmp_path, monkeypatch):
    import sys

    from trophies_graph.detect.onnx_topdown import OnnxTopDown
    from trophies_graph.detect.protocol import DetectorNotInstalled

    path = heatmap_model(tmp_path / "m.onnx")
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    with pytest.raises(DetectorNotInstalled, match=r"optional extra 'onnx' \(package onnxruntime\)"):
        OnnxTopDown(path)

"""The ONNX backend on a real onnxruntime session: a tiny model whose output is a fixed
YOLOv8 tensor, so the letterbox, decoding, thresholds and NMS are checked exactly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.conftest import IN_CI

if IN_CI:  # CI installs the test extras: no skipping there
    import onnx
else:
    onnx = pytest.importorskip("onnx", reason="pip install onnx onnxruntime")
from onnx import TensorProto, helper

from app.detect.onnx_backend import OnnxDetector, decode, letterbox

CLASSES = ["excavator", "truck", "bulldozer"]


def _model(path: Path, out: np.ndarray, v5: bool = False) -> None:
    """An ONNX graph: images (1, 3, 640, 640) -> out + 0 · mean(images)."""
    const = helper.make_tensor("c", TensorProto.FLOAT, out.shape, out.ravel().tolist())
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
        helper.make_node(
            "Constant", [], ["zero"], value=helper.make_tensor("z", TensorProto.FLOAT, [], [0.0])
        ),
        helper.make_node("Mul", ["m", "zero"], ["m0"]),
        helper.make_node("Constant", [], ["k"], value=const),
        helper.make_node("Add", ["k", "m0"], ["output0"]),
    ]
    g = helper.make_graph(
        nodes,
        "fixed",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 640, 640])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(out.shape))],
    )
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)])
    m.ir_version = 8
    onnx.save(m, str(path))


def test_yolov8_output_is_decoded_suppressed_and_mapped_back(tmp_path: Path) -> None:
    # three candidates in the 640 × 640 letterboxed input: a truck, a weaker overlapping
    # duplicate of it, and an excavator below the confidence threshold
    cand = np.array(
        [
            [320.0, 320.0, 40.0, 20.0, 0.05, 0.90, 0.01],
            [322.0, 321.0, 40.0, 20.0, 0.05, 0.60, 0.01],
            [100.0, 200.0, 30.0, 30.0, 0.20, 0.01, 0.01],
        ]
    )
    out = cand.T[None].astype(np.float32)  # (1, 4 + 3, 3)
    w = tmp_path / "m.onnx"
    _model(w, out)
    det = OnnxDetector(w, CLASSES, conf=0.35)
    img = np.zeros((720, 1280, 3), np.uint8)  # scale 0.5, 140 px of padding above and below
    found = det.detect(img)
    assert len(found) == 1
    d = found[0]
    assert d.cls == "truck" and d.confidence == pytest.approx(0.9)
    assert d.bbox == pytest.approx((600.0, 340.0, 680.0, 380.0))  # (300-0)/0.5, (310-140)/0.5 …
    assert det.detect(img)[0].track_id == d.track_id  # same place, same track


def test_yolov5_layout_and_letterbox() -> None:
    a = np.array([[[50.0, 60.0, 10.0, 10.0, 0.5, 0.2, 0.9, 0.1]]])
    _, score, cls = decode(a, 3, 0.3)
    assert cls.tolist() == [1] and score[0] == pytest.approx(0.45)
    assert decode(a, 3, 0.5)[0].shape == (0, 4)
    with pytest.raises(ValueError, match="does not fit"):
        decode(a, 5, 0.3)
    sq, s, px, py = letterbox(np.full((100, 300, 3), 255, np.uint8), 600)
    assert s == 2.0 and px == 0.0 and py == 200.0
    assert sq[199, 0].tolist() == [114, 114, 114] and sq[200, 0].tolist() == [255, 255, 255]


def test_missing_weights_are_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no ONNX weights"):
        OnnxDetector(tmp_path / "none.onnx", CLASSES)

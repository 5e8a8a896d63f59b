"""A YOLO-style ONNX detector run with onnxruntime (the optional `onnx` extra): letterbox
to the model's input, decode YOLOv8 (1, 4+C, N) or YOLOv5 (1, N, 5+C) outputs, class
scores thresholded, non-maximum suppression, boxes mapped back to the picture."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from app.detect.tracking import Box, CentroidTracker


def letterbox(image: np.ndarray, size: int) -> tuple[np.ndarray, float, float, float]:
    """The picture scaled into a size×size square (grey padding): image, scale, pad x, pad y."""
    h, w = image.shape[:2]
    s = min(size / w, size / h)
    nw, nh = int(round(w * s)), int(round(h * s))
    out = np.full((size, size, 3), 114, np.uint8)
    x0, y0 = (size - nw) // 2, (size - nh) // 2
    out[y0 : y0 + nh, x0 : x0 + nw] = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR)
    return out, s, float(x0), float(y0)


def decode(
    out: np.ndarray, n_classes: int, conf: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes (cx, cy, w, h), scores and class indices above `conf` from a raw output."""
    a = np.asarray(out, np.float32)
    if a.ndim == 3:
        a = a[0]
    if a.shape[0] == 4 + n_classes and a.shape[1] != 4 + n_classes:  # YOLOv8: (4+C, N)
        a = a.T
        scores_all = a[:, 4:]
    elif a.shape[1] == 5 + n_classes:  # YOLOv5: (N, 5+C), objectness × class score
        scores_all = a[:, 5:] * a[:, 4:5]
    elif a.shape[1] == 4 + n_classes:
        scores_all = a[:, 4:]
    else:
        raise ValueError(f"output shape {out.shape} does not fit {n_classes} classes")
    cls = scores_all.argmax(axis=1)
    score = scores_all[np.arange(len(a)), cls]
    keep = score >= conf
    return a[keep, :4], score[keep], cls[keep]


class OnnxDetector:
    """YOLO-style detector from an ONNX file."""

    def __init__(
        self, weights: Path, classes: list[str], conf: float = 0.35, iou: float = 0.45
    ) -> None:
        try:
            import onnxruntime as ort
        except ImportError as exc:  # the optional extra
            raise RuntimeError("the onnx backend needs: pip install 'pitwatch[onnx]'") from exc
        if not weights.is_file():
            raise FileNotFoundError(f"no ONNX weights at {weights}")
        self.session = ort.InferenceSession(str(weights), providers=["CPUExecutionProvider"])
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        side = inp.shape[2] if isinstance(inp.shape[2], int) else 640
        self.size = int(side)
        self.classes, self.conf, self.iou = classes, conf, iou
        self.tracker = CentroidTracker()

    def reset(self) -> None:
        """Forget the tracks (the camera moved to another PTZ)."""
        self.tracker = CentroidTracker()

    def detect(self, image: np.ndarray) -> list[Box]:
        """Objects in a BGR picture."""
        sq, s, px, py = letterbox(image, self.size)
        blob = cv2.cvtColor(sq, cv2.COLOR_BGR2RGB).astype(np.float32).transpose(2, 0, 1)[None] / 255
        out = self.session.run(None, {self.input_name: blob})[0]
        boxes, scores, cls = decode(out, len(self.classes), self.conf)
        if not len(boxes):
            self.tracker.update([])
            return []
        xywh = np.column_stack(
            [boxes[:, 0] - boxes[:, 2] / 2, boxes[:, 1] - boxes[:, 3] / 2, boxes[:, 2:]]
        )
        keep = cv2.dnn.NMSBoxes(xywh.tolist(), scores.tolist(), self.conf, self.iou)
        keep = np.asarray(keep, int).ravel()
        h, w = image.shape[:2]
        found = []
        for k in keep:
            x, y, bw, bh = xywh[k]
            x1 = float(np.clip((x - px) / s, -0.5, w - 0.5))
            y1 = float(np.clip((y - py) / s, -0.5, h - 0.5))
            x2 = float(np.clip((x + bw - px) / s, -0.5, w - 0.5))
            y2 = float(np.clip((y + bh - py) / s, -0.5, h - 0.5))
            found.append(((x1, y1, x2, y2), self.classes[int(cls[k])], float(scores[k])))
        ids = self.tracker.update([((b[0] + b[2]) / 2, (b[1] + b[3]) / 2) for b, _, _ in found])
        return [Box(b, f"o{i}", c, p) for (b, c, p), i in zip(found, ids, strict=True)]

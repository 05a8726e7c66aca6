"""MediaPipe's hand landmark model run on a region of interest we choose (no palm detector).

MediaPipe's video mode tracks a hand by feeding its landmark model the rotated square derived from
the previous frame's landmarks; but that region lives in the coordinates of the image it was given,
so moving the crop round a small hand made it look in the wrong place (and drop the hand), and a
dropped hand could only be taken up again by its palm detector (about twice a landmark call). Here
the region is kept in full-image pixels: each call cuts the window that holds it, and the graph is
MediaPipe's own ``HandLandmarkCpu`` subgraph (the same model, crop warp and projections as its
hand tracking), with the region as an input and the hand presence score as an output. The region
from landmarks follows MediaPipe's ``HandLandmarksToRectCalculator`` plus its tracking graph's
``RectTransformationCalculator`` (scale 2, shift -0.1, long side squared).

``LandmarkGraph.run`` blocks for one model call (MediaPipe releases the GIL meanwhile) and raises
``RuntimeError`` when the graph fails. One graph per view: it is not thread-safe.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from core.errors import NotAvailableError

log = logging.getLogger(__name__)

# MediaPipe's landmarks-to-rect uses these landmarks (wrist, thumb base, the MCP and PIP joints) ...
PARTIAL = (0, 1, 2, 3, 5, 6, 9, 10, 13, 14, 17, 18)
# ... and its tracking graph grows the rect so (hand_landmark_landmarks_to_roi.pbtxt).
ROI_SCALE, ROI_SHIFT_Y = 2.0, -0.1

_GRAPH = """
input_stream: "IMAGE:image"
input_stream: "ROI:roi"
input_side_packet: "MODEL_COMPLEXITY:model_complexity"
output_stream: "LANDMARKS:landmarks"
output_stream: "WORLD_LANDMARKS:world_landmarks"
output_stream: "HANDEDNESS:handedness"
node {
  calculator: "HandLandmarkCpu"
  input_stream: "IMAGE:image"
  input_stream: "ROI:roi"
  input_side_packet: "MODEL_COMPLEXITY:model_complexity"
  output_stream: "LANDMARKS:landmarks"
  output_stream: "WORLD_LANDMARKS:world_landmarks"
  output_stream: "HANDEDNESS:handedness"
}
"""
_PRESENCE = "handlandmarkcpu__hand_presence_score"  # the subgraph's presence stream, once expanded


@dataclass(frozen=True)
class Roi:
    """A rotated square in full-image pixels: centre, side, rotation (rad, MediaPipe's sign)."""

    cx: float
    cy: float
    side: float
    rotation: float

    def scaled(self, factor: float) -> "Roi":
        return Roi(self.cx, self.cy, self.side * factor, self.rotation)


@dataclass(frozen=True)
class LandmarkResult:
    presence: float
    landmarks_px: NDArray[np.float64]  # (21, 2) full-image pixels
    world_m: NDArray[np.float64] | None  # (21, 3)
    label: str  # MediaPipe's handedness label, lower case (as if mirrored)
    label_score: float


def _normalize_radians(a: float) -> float:
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


def roi_from_landmarks(landmarks_px: NDArray[np.floating], scale: float = ROI_SCALE,
                       shift_y: float = ROI_SHIFT_Y) -> Roi:
    """The next frame's region from this frame's landmarks, as MediaPipe's hand tracking computes it."""
    lm = np.asarray(landmarks_px, dtype=np.float64).reshape(21, 2)
    x0, y0 = lm[0]
    mid = 0.5 * (0.5 * (lm[5] + lm[13]) + lm[9])
    rotation = _normalize_radians(0.5 * math.pi - math.atan2(-(mid[1] - y0), mid[0] - x0))
    pts = lm[list(PARTIAL)]
    centre_axis = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    c, s = math.cos(-rotation), math.sin(-rotation)
    d = pts - centre_axis
    proj = np.stack([d[:, 0] * c - d[:, 1] * s, d[:, 0] * s + d[:, 1] * c], axis=1)
    lo, hi = proj.min(axis=0), proj.max(axis=0)
    pc = 0.5 * (lo + hi)
    cr, sr = math.cos(rotation), math.sin(rotation)
    cx = pc[0] * cr - pc[1] * sr + centre_axis[0]
    cy = pc[0] * sr + pc[1] * cr + centre_axis[1]
    width, height = float(hi[0] - lo[0]), float(hi[1] - lo[1])
    # RectTransformationCalculator: shift along the rotated y axis, square the long side, scale.
    cx += -height * shift_y * sr
    cy += height * shift_y * cr
    return Roi(float(cx), float(cy), max(width, height, 1.0) * scale, rotation)


def window_of(roi: Roi, width: int, height: int) -> tuple[int, int, int, int] | None:
    """The image window (x0, y0, x1, y1) that holds the rotated square, clipped to the image."""
    e = 0.5 * roi.side * (abs(math.cos(roi.rotation)) + abs(math.sin(roi.rotation))) + 2.0
    x0, y0 = max(0, int(math.floor(roi.cx - e))), max(0, int(math.floor(roi.cy - e)))
    x1, y1 = min(width, int(math.ceil(roi.cx + e))), min(height, int(math.ceil(roi.cy + e)))
    if x1 - x0 < 16 or y1 - y0 < 16:
        return None
    return x0, y0, x1, y1


class LandmarkGraph:
    """MediaPipe's ``HandLandmarkCpu`` on a given region. Not thread-safe: one per view.

    Driven as a ``mediapipe.CalculatorGraph`` directly (``SolutionBase.process`` builds a namedtuple
    class on every call, about a millisecond)."""

    def __init__(self, model_complexity: int = 0) -> None:
        try:
            import mediapipe as mp
            from google.protobuf import text_format
            from mediapipe.calculators.util import thresholding_calculator_pb2
            from mediapipe.framework import calculator_pb2
            from mediapipe.framework.formats import rect_pb2
            from mediapipe.python import packet_creator, packet_getter
        except ImportError as exc:
            raise NotAvailableError(f"hand.type mediapipe needs mediapipe 0.10.14 ({exc}); install it with: "
                                    f"pip install --no-deps mediapipe==0.10.14 (see the Makefile)") from None
        self._mp, self._create, self._get, self._rect = mp, packet_creator, packet_getter, rect_pb2.NormalizedRect
        # The models are named relative to the package root (as MediaPipe's solutions set it).
        mp.resource_util.set_resource_dir(str(Path(mp.__file__).resolve().parent.parent))
        validated = mp.ValidatedGraphConfig()
        validated.initialize(graph_config=text_format.Parse(_GRAPH, calculator_pb2.CalculatorGraphConfig()))
        config = calculator_pb2.CalculatorGraphConfig()
        config.ParseFromString(validated.binary_config)
        for node in config.node:  # landmarks of every call come out; the caller compares the presence score
            if node.name == "handlandmarkcpu__ThresholdingCalculator":
                node.options.Extensions[thresholding_calculator_pb2.ThresholdingCalculatorOptions.ext].threshold = 0.0
        self._graph = mp.CalculatorGraph(graph_config=config)
        self._out: dict[str, Any] = {}
        for name in ("landmarks", "world_landmarks", "handedness", _PRESENCE):
            self._graph.observe_output_stream(name, self._keep)
        self._graph.start_run({"model_complexity": packet_creator.create_int(int(model_complexity))})
        self._t = 0
        self._closed = False

    def _keep(self, stream: str, packet: Any) -> None:
        self._out[stream] = packet

    def run(self, image: NDArray[np.uint8], roi: Roi) -> LandmarkResult | None:
        """The landmarks in ``roi`` of an RGB image (None when the region leaves the image)."""
        h, w = image.shape[:2]
        win = window_of(roi, w, h)
        if win is None:
            return None
        x0, y0, x1, y1 = win
        crop = np.ascontiguousarray(image[y0:y1, x0:x1])
        cw, ch = x1 - x0, y1 - y0
        rect = self._rect(x_center=(roi.cx - x0) / cw, y_center=(roi.cy - y0) / ch, width=roi.side / cw,
                          height=roi.side / ch, rotation=roi.rotation)
        self._out.clear()
        self._t += 1
        frame = self._create.create_image_frame(image_format=self._mp.ImageFormat.SRGB, data=crop)
        self._graph.add_packet_to_input_stream("image", frame.at(self._t))
        self._graph.add_packet_to_input_stream("roi", self._create.create_proto(rect).at(self._t))
        self._graph.wait_until_idle()
        if "landmarks" not in self._out or _PRESENCE not in self._out:
            return None
        lms = self._get.get_proto(self._out["landmarks"]).landmark
        px = np.array([[p.x * cw + x0, p.y * ch + y0] for p in lms], dtype=np.float64)
        world = None
        if "world_landmarks" in self._out:
            wl = self._get.get_proto(self._out["world_landmarks"]).landmark
            world = np.array([[p.x, p.y, p.z] for p in wl], dtype=np.float64)
        label, score = "right", 0.0
        if "handedness" in self._out:
            cls = self._get.get_proto(self._out["handedness"]).classification
            if cls:
                label, score = cls[0].label.lower(), float(cls[0].score)
        return LandmarkResult(float(self._get.get_float(self._out[_PRESENCE])), px, world, label, score)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._graph.close()

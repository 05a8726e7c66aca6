"""The calibration board: its ``board.yaml`` description, detection in an image and PnP.

``board.yaml``: ``{type: charuco|chessboard, squares_x, squares_y, square_m, marker_m, dictionary}``
(``dictionary`` as OpenCV names it, e.g. ``DICT_6X6_100``; ``marker_m`` and ``dictionary`` only
for ChArUco; optional ``legacy_pattern: true`` for boards printed by OpenCV before 4.6). The board
frame is OpenCV's: origin at the outer corner of the top-left square, x along ``squares_x``, y along
``squares_y``, z into the board (away from a camera that sees its printed face).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from core.errors import InputError
from core.types import Mat4

logger = logging.getLogger(__name__)

BoardType = Literal["charuco", "chessboard"]


@dataclass(frozen=True)
class BoardSpec:
    """A printed board. Lengths in metres."""

    type: BoardType
    squares_x: int
    squares_y: int
    square_m: float
    marker_m: float = 0.0
    dictionary: str = ""
    legacy_pattern: bool = False

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": self.type, "squares_x": self.squares_x, "squares_y": self.squares_y,
                               "square_m": self.square_m}
        if self.type == "charuco":
            out.update(marker_m=self.marker_m, dictionary=self.dictionary)
            if self.legacy_pattern:
                out["legacy_pattern"] = True
        return out

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def centre_m(self) -> NDArray[np.float64]:
        """The board centre in the board frame."""
        w, h = self.size_m
        return np.array([w / 2.0, h / 2.0, 0.0])


def board_from_dict(data: Any, origin: str) -> BoardSpec:
    """Validate a ``board.yaml`` mapping. Raises ``InputError`` naming ``origin`` and the bad key."""
    if not isinstance(data, dict):
        raise InputError(f"{origin} must be a mapping with type, squares_x, squares_y, square_m")
    kind = data.get("type")
    if kind not in ("charuco", "chessboard"):
        raise InputError(f"{origin}: type must be charuco or chessboard, got {kind!r}")
    try:
        sx, sy = int(data["squares_x"]), int(data["squares_y"])
        square = float(data["square_m"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{origin}: squares_x and squares_y (integers) and square_m (metres) are required") from None
    if sx < 3 or sy < 3 or sx > 100 or sy > 100:
        raise InputError(f"{origin}: squares_x and squares_y must lie in 3..100, got {sx} x {sy}")
    if not 0.001 <= square <= 1.0:
        raise InputError(f"{origin}: square_m must lie in 0.001..1 m, got {square}")
    if kind == "chessboard":
        if sx % 2 == sy % 2:
            logger.warning("%s: a %d x %d chessboard looks the same turned by 180 deg; use one odd and one "
                           "even side, or a ChArUco board", origin, sx, sy)
        return BoardSpec("chessboard", sx, sy, square)
    try:
        marker = float(data["marker_m"])
        name = str(data["dictionary"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{origin}: a charuco board needs marker_m (metres) and dictionary (e.g. DICT_6X6_100)") from None
    if not 0.0 < marker < square:
        raise InputError(f"{origin}: marker_m ({marker}) must be positive and smaller than square_m ({square})")
    dictionary_id(name, origin)
    spec = BoardSpec("charuco", sx, sy, square, marker, name, bool(data.get("legacy_pattern", False)))
    needed = (sx * sy) // 2
    size = cv2.aruco.getPredefinedDictionary(dictionary_id(name, origin)).bytesList.shape[0]
    if needed > size:
        raise InputError(f"{origin}: a {sx} x {sy} ChArUco board needs {needed} markers but {name} has only {size}")
    return spec


def dictionary_id(name: str, origin: str) -> int:
    """OpenCV's id of a predefined ArUco dictionary named like ``DICT_6X6_100``."""
    value = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(value, int):
        raise InputError(f"{origin}: dictionary {name!r} is not an OpenCV ArUco dictionary (e.g. DICT_6X6_100, "
                         f"DICT_5X5_250, DICT_4X4_50)")
    return value


def load_board(path: Path) -> BoardSpec:
    """Read ``board.yaml``. Raises ``InputError`` for a missing, unreadable or invalid file."""
    if not path.is_file():
        raise InputError(f"{path} does not exist: a sample folder needs board.yaml describing the printed board")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"{path} cannot be read as YAML ({exc.__class__.__name__})") from None
    return board_from_dict(data, str(path))


def save_board(path: Path, spec: BoardSpec) -> None:
    path.write_text(yaml.safe_dump(spec.to_dict(), sort_keys=False), encoding="utf-8")


def make_charuco(spec: BoardSpec) -> cv2.aruco.CharucoBoard:
    board = cv2.aruco.CharucoBoard((spec.squares_x, spec.squares_y), spec.square_m, spec.marker_m,
                                   cv2.aruco.getPredefinedDictionary(dictionary_id(spec.dictionary, "board")))
    board.setLegacyPattern(spec.legacy_pattern)
    return board


def board_image(spec: BoardSpec, px_per_square: int, margin_px: int = 0) -> NDArray[np.uint8]:
    """The printable board (grey, 8 bit), ``px_per_square`` pixels per square, white margin around."""
    w, h = spec.squares_x * px_per_square, spec.squares_y * px_per_square
    if spec.type == "charuco":
        img = make_charuco(spec).generateImage((w, h), marginSize=0, borderBits=1)
    else:
        yy, xx = np.mgrid[0:h, 0:w]
        img = np.where(((xx // px_per_square) + (yy // px_per_square)) % 2 == 0, 0, 255).astype(np.uint8)
    if margin_px:
        img = cv2.copyMakeBorder(img, margin_px, margin_px, margin_px, margin_px, cv2.BORDER_CONSTANT, value=255)
    return img


@dataclass(frozen=True)
class BoardView:
    """The board found in one image: matched corners and the PnP pose ``T_cam_board``."""

    object_points: NDArray[np.float64]  # (N, 3) board frame
    image_points: NDArray[np.float64]  # (N, 2) pixels
    ids: NDArray[np.int32]  # (N,) corner ids (chessboard: running index)
    markers: int  # ArUco markers found (chessboard: 0)
    T_cam_board: Mat4
    pnp_rms_px: float

    @property
    def corners(self) -> int:
        return int(self.object_points.shape[0])


class BoardDetector:
    """Finds one board in images. ``detect`` never raises for an image without the board."""

    def __init__(self, spec: BoardSpec) -> None:
        self.spec = spec
        if spec.type == "charuco":
            self._board = make_charuco(spec)
            params = cv2.aruco.CharucoParameters()
            params.minMarkers = 1
            det = cv2.aruco.DetectorParameters()
            det.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE  # ChArUco corners are refined instead
            self._detector = cv2.aruco.CharucoDetector(self._board, params, det)
        self.last_markers = 0

    def find_corners(self, image: NDArray[np.uint8]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int32], int]:
        """(object points, image points, ids, markers found); empty arrays when the board is absent."""
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        empty = (np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, np.int32))
        if self.spec.type == "charuco":
            corners, ids, _marker_corners, marker_ids = self._detector.detectBoard(gray)
            markers = 0 if marker_ids is None else len(marker_ids)
            if corners is None or ids is None or len(ids) == 0:
                return (*empty, markers)
            corners = refine_charuco_corners(gray, np.asarray(corners, np.float32).reshape(-1, 2), self.spec)
            obj, img = self._board.matchImagePoints(corners.reshape(-1, 1, 2), ids)
            return (np.asarray(obj, np.float64).reshape(-1, 3), np.asarray(img, np.float64).reshape(-1, 2),
                    np.asarray(ids, np.int32).reshape(-1), markers)
        pattern = (self.spec.squares_x - 1, self.spec.squares_y - 1)
        found, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_ACCURACY)
        if not found:
            return (*empty, 0)
        s = self.spec.square_m
        gx, gy = np.meshgrid(np.arange(1, pattern[0] + 1), np.arange(1, pattern[1] + 1))
        obj = np.stack([gx.ravel() * s, gy.ravel() * s, np.zeros(gx.size)], axis=1)
        return obj, np.asarray(corners, np.float64).reshape(-1, 2), np.arange(obj.shape[0], dtype=np.int32), 0

    def detect(self, image: NDArray[np.uint8], K: NDArray[np.float64], dist: NDArray[np.float64],
               min_corners: int) -> BoardView | None:
        """The board's view and pose, or ``None`` with fewer than ``min_corners`` corners (or collinear)."""
        obj, img, ids, markers = self.find_corners(image)
        self.last_markers = markers
        if obj.shape[0] < max(4, min_corners):
            return None
        if self.spec.type == "charuco" and self._board.checkCharucoCornersCollinear(ids.reshape(-1, 1)):
            return None
        T, rms = solve_pnp(obj, img, K, dist)
        if T is None:
            return None
        return BoardView(obj, img, ids, markers, T, rms)


def refine_charuco_corners(gray: NDArray[np.uint8], corners: NDArray[np.float32], spec: BoardSpec) -> NDArray[np.float32]:
    """Saddle-point refinement of ChArUco corners, undoing OpenCV's +0.5 px bias.

    ``CharucoDetector.detectBoard`` (OpenCV 4.7 to 4.12) shifts its sub-pixel corners by +0.5 px
    (opencv/opencv#25539, fixed by #28380): a 0.7 px error on every corner, i.e. millimetres of
    PnP error. ``cornerSubPix`` converges to the saddle point whatever the starting offset, so
    running it again is right on fixed versions too. The window stays inside the gap between the
    corner and the nearest marker corner.
    """
    if corners.shape[0] < 2:
        return corners
    d = np.linalg.norm(corners[:, None, :] - corners[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    square_px = float(np.median(d.min(axis=1)))
    gap_px = (spec.square_m - spec.marker_m) / 2.0 / spec.square_m * square_px
    half = int(np.clip(np.floor(0.9 * gap_px), 2, 8))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    return cv2.cornerSubPix(gray, corners.reshape(-1, 1, 2).copy(), (half, half), (-1, -1), criteria).reshape(-1, 2)


def solve_pnp(obj: NDArray[np.float64], img: NDArray[np.float64], K: NDArray[np.float64],
              dist: NDArray[np.float64]) -> tuple[Mat4 | None, float]:
    """Planar PnP: IPPE's best solution refined by Levenberg-Marquardt; (None, inf) when it fails."""
    obj32, img32 = obj.reshape(-1, 1, 3).astype(np.float64), img.reshape(-1, 1, 2).astype(np.float64)
    try:
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj32, img32, K, dist, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return None, float("inf")
    if n == 0:
        return None, float("inf")
    best = int(np.argmin(np.asarray(errs).ravel()))
    rvec, tvec = cv2.solvePnPRefineLM(obj32, img32, K, dist, rvecs[best].copy(), tvecs[best].copy())
    proj, _ = cv2.projectPoints(obj32, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    if T[2, 3] <= 0 or not np.all(np.isfinite(T)):
        return None, float("inf")
    return T, rms


def project(T_cam_board: Mat4, points_board: NDArray[np.float64], K: NDArray[np.float64],
            dist: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pixels of board-frame points seen through ``T_cam_board`` (with distortion)."""
    rvec = cv2.Rodrigues(np.ascontiguousarray(T_cam_board[:3, :3]))[0]
    proj, _ = cv2.projectPoints(np.asarray(points_board, np.float64).reshape(-1, 1, 3), rvec,
                                T_cam_board[:3, 3].astype(np.float64), K, dist)
    return proj.reshape(-1, 2)

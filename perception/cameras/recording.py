"""Recording folders: the format, the cameras that play them back, the writer and ``record``.

A recording folder holds ``recording.yaml``::

    fps: 30.0
    cameras:
      - name: left
        source: left.mp4          # a video file, a folder of images (sorted by name) or a .db3/.bag
        K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
        dist: [k1, k2, p1, p2, k3]  # 5 or more (OpenCV order)
        width: 1280
        height: 720
        T_base_cam: [[...], [...], [...], [0, 0, 0, 1]]  # camera pose in the robot base frame
        timestamps: left.timestamps.txt  # optional: capture time (s) per frame, one a line
        depth: left_depth           # optional: folder of 16-bit PNGs, depth in mm aligned to colour
      - name: right
        ...

Paths are relative to the folder. Without ``timestamps`` frame ``i`` is at ``i / fps``. The views
of one recording share a ``PlaybackTimebase``: they keep their recorded relative timing, which
stereo sync pairs on, and are paced to it (``cameras.playback_speed``; 0: as fast as they read).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from core.errors import InputError
from perception.cameras.calibration_file import calibration_from_mapping
from core.types import CameraCalibration, CameraFrame
from perception.cameras.base import Camera, EndOfStream
from perception.cameras.timebase import PlaybackTimebase
# The writing half lives in recorder.py; its names stay importable from here.
from perception.cameras.recorder import (RECORDING_FILE, RecordingWriter, RecordSummary, record,  # noqa: F401
                                         recording_entry, write_recording_yaml)

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".m4v")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
REALSENSE_SUFFIXES = (".db3", ".bag")


# --------------------------------------------------------------------------------------- format
@dataclass(frozen=True)
class RecordedCamera:
    calibration: CameraCalibration
    source: Path  # absolute
    kind: str  # "video", "images" or "realsense"
    timestamps: Path | None = None
    depth: Path | None = None


@dataclass(frozen=True)
class RecordingInfo:
    root: Path
    fps: float
    cameras: tuple[RecordedCamera, ...]

    @property
    def names(self) -> list[str]:
        return [c.calibration.name for c in self.cameras]


def _source_kind(path: Path) -> str:
    if path.is_dir():
        return "images"
    suffix = path.suffix.lower()
    if suffix in VIDEO_SUFFIXES:
        return "video"
    if suffix in REALSENSE_SUFFIXES:
        return "realsense"
    raise InputError(f"recording source {path} is neither a video ({', '.join(VIDEO_SUFFIXES)}), a folder of "
                     f"images nor a RealSense recording ({', '.join(REALSENSE_SUFFIXES)})")


def _calibration_entry(entry: dict[str, Any], where: str) -> CameraCalibration:
    name = str(entry.get("name", "")).strip()
    if not name:
        raise InputError(f"{where}: a camera has no name")
    return calibration_from_mapping(entry, name, where)


def load_recording(path: str | Path) -> RecordingInfo:
    """Read and check a recording folder's ``recording.yaml``. Raises ``InputError`` naming what is wrong."""
    root = Path(path)
    if not root.exists():
        raise InputError(f"recording {root} does not exist")
    if root.is_file():
        what = " (a RealSense file holds one camera: list each camera's file with its calibration in a " \
               f"{RECORDING_FILE})" if root.suffix.lower() in REALSENSE_SUFFIXES else ""
        raise InputError(f"recording {root} is a file; pass the recording folder with {RECORDING_FILE}{what}")
    meta = root / RECORDING_FILE
    if not meta.is_file():
        raise InputError(f"recording {root} has no {RECORDING_FILE}")
    try:
        data = yaml.safe_load(meta.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"{meta} cannot be read, it is corrupt ({exc.__class__.__name__})") from None
    if not isinstance(data, dict):
        raise InputError(f"{meta} must be a mapping with fps and cameras")
    try:
        fps = float(data.get("fps"))
    except (TypeError, ValueError):
        raise InputError(f"{meta}: fps must be a number") from None
    if not 0 < fps <= 1000:
        raise InputError(f"{meta}: fps must be positive, got {fps}")
    entries = data.get("cameras")
    if not isinstance(entries, list) or not entries:
        raise InputError(f"{meta}: cameras must be a non-empty list")
    cams: list[RecordedCamera] = []
    for entry in entries:
        if not isinstance(entry, dict):
            raise InputError(f"{meta}: each camera must be a mapping")
        calib = _calibration_entry(entry, str(meta))
        src = entry.get("source")
        if not isinstance(src, str) or not src:
            raise InputError(f"{meta}: camera {calib.name} has no source")
        source = (root / src).resolve()
        if not source.exists():
            raise InputError(f"recording {root}: camera {calib.name}'s source {src} does not exist")
        kind = _source_kind(source)
        extra: dict[str, Path | None] = {}
        for key in ("timestamps", "depth"):
            value = entry.get(key)
            if value in (None, ""):
                extra[key] = None
                continue
            p = (root / str(value)).resolve()
            if not p.exists():
                raise InputError(f"recording {root}: camera {calib.name}'s {key} {value} does not exist")
            extra[key] = p
        cams.append(RecordedCamera(calib, source, kind, extra["timestamps"], extra["depth"]))
    names = [c.calibration.name for c in cams]
    if len(set(names)) != len(names):
        raise InputError(f"{meta}: camera names must be unique, got {names}")
    return RecordingInfo(root, fps, tuple(cams))


def _read_timestamps(path: Path, name: str) -> NDArray[np.float64]:
    try:
        values = np.loadtxt(path, dtype=np.float64, ndmin=1)
    except (OSError, ValueError) as exc:
        raise InputError(f"camera {name}: timestamps file {path} cannot be read ({exc.__class__.__name__})") from None
    if values.ndim != 1 or not np.all(np.isfinite(values)) or np.any(np.diff(values) < 0):
        raise InputError(f"camera {name}: timestamps file {path} must hold one increasing time (s) per line")
    return values


# --------------------------------------------------------------------------------------- cameras
class BadFrame(InputError):
    """One frame of a recording cannot be used (undecodable, wrong size); the rest may be fine."""


class _FileCamera(Camera):
    """Shared by the video and image-folder cameras: stamps from the timestamps file or ``i / fps``.

    A bad frame is skipped with a warning naming its file, or with ``strict`` raised (``InputError``).
    """

    def __init__(self, rec: RecordedCamera, fps: float, timebase: PlaybackTimebase, *, strict: bool = False) -> None:
        super().__init__(rec.calibration)
        self.rec = rec
        self.fps = fps
        self.timebase = timebase
        self.strict = strict
        self.skipped = 0
        self._index = 0
        self._stamps: NDArray[np.float64] | None = None
        self._depth_files: list[Path] | None = None
        self._depth_by_stem: dict[str, Path] = {}
        self._depth_named = True

    def _open_common(self) -> None:
        if self.rec.timestamps is not None:
            self._stamps = _read_timestamps(self.rec.timestamps, self.name)
        if self.rec.depth is not None:
            self._depth_files = sorted(p for p in self.rec.depth.iterdir() if p.suffix.lower() == ".png")
            self._depth_by_stem = {p.stem: p for p in self._depth_files}
            self._depth_named = any(self._frame_stem(k) in self._depth_by_stem for k in range(3))
        self.timebase.join(self.name)

    def _frame_stem(self, i: int) -> str:
        """The name frame ``i``'s depth image has (``record`` names both after the stereo frame number)."""
        return f"{i:06d}"

    def _depth(self, i: int) -> NDArray[np.float32] | None:
        """Frame ``i``'s depth (m) from the depth folder: the PNG named like the frame; in folders whose
        names follow no frame (made elsewhere), the i-th in name order. None where there is none."""
        if self._depth_files is None:
            return None
        if self._depth_named:
            path = self._depth_by_stem.get(self._frame_stem(i))
        else:
            path = self._depth_files[i] if i < len(self._depth_files) else None
        if path is None:
            return None
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.ndim != 2 or raw.dtype != np.uint16:
            raise BadFrame(f"camera {self.name}: depth image {path} cannot be decoded as a 16-bit depth PNG (mm)")
        self._check_size(raw, f"depth image {path.name}")
        return raw.astype(np.float32) * np.float32(0.001)

    def _check_size(self, image: NDArray[np.uint8], what: str) -> None:
        c = self.calibration
        if image.shape[:2] != (c.height, c.width):
            raise BadFrame(f"camera {self.name}: {what} is {image.shape[1]}x{image.shape[0]} but its calibration "
                           f"is for {c.width}x{c.height}")

    def _recorded_s(self, i: int) -> float:
        if self._stamps is None:
            return i / self.fps
        if i >= self._stamps.size:
            raise InputError(f"camera {self.name}: {self.rec.timestamps} has {self._stamps.size} times but the "
                             f"source has more frames")
        return float(self._stamps[i])

    def _my_turn(self) -> None:
        """Wait until this camera's next frame is the earliest of the recording's (ordered playback)."""
        if self._stamps is None or self._index < self._stamps.size:
            self.timebase.turn(self.name, self._recorded_s(self._index))

    def _skip(self, bad: BadFrame) -> None:
        """Skip the frame at ``_index`` (its stamp too), or raise it when strict."""
        if self.strict:
            self.timebase.leave(self.name)  # this view ends here: the others need not wait for it
            raise bad
        log.warning("%s; skipped (frame %d)", bad, self._index)
        self.skipped += 1
        self._index += 1

    def _ended(self, what: str) -> EndOfStream:
        self.timebase.leave(self.name)
        return EndOfStream(what)

    def _frame(self, image_rgb: NDArray[np.uint8]) -> CameraFrame:
        i = self._index
        rec_s = self._recorded_s(i)
        depth = self._depth(i)
        t_s = self.timebase.stamp(rec_s)
        self.timebase.wait(t_s)
        self._index += 1
        return CameraFrame(camera=self.name, index=i, t_s=t_s, image=image_rgb, depth_m=depth)

    def close(self) -> None:
        self.timebase.leave(self.name)


class VideoFileCamera(_FileCamera):
    """A video file (MP4 and whatever else OpenCV's FFmpeg decodes), frame by frame."""

    def __init__(self, rec: RecordedCamera, fps: float, timebase: PlaybackTimebase, *, strict: bool = False) -> None:
        super().__init__(rec, fps, timebase, strict=strict)
        self._cap: Any = None
        self._pending: NDArray[np.uint8] | None = None
        self._count = 0

    def open(self) -> None:
        path = self.rec.source
        if not path.is_file() or path.stat().st_size == 0:
            raise InputError(f"camera {self.name}: video {path} is missing or empty")
        cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
        ok, bgr = cap.read() if cap.isOpened() else (False, None)
        if not ok or bgr is None:
            cap.release()
            raise InputError(f"camera {self.name}: video {path} cannot be decoded")
        try:
            self._check_size(bgr, f"video {path.name}")
        except BadFrame as exc:  # the whole video, not one frame
            cap.release()
            raise InputError(str(exc)) from None
        self._count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self._cap = cap
        self._pending = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        self._open_common()

    def read(self, timeout_s: float) -> CameraFrame:
        if self._cap is None:
            raise InputError(f"camera {self.name}: read before open")
        while True:
            self._my_turn()
            if self._pending is not None:
                image, self._pending = self._pending, None
            else:
                ok, bgr = self._cap.read()
                if not ok or bgr is None:
                    if self._count and self._index < self._count - 1:
                        log.warning("camera %s: video %s stops decoding at frame %d of %d; treating it as its end",
                                    self.name, self.rec.source, self._index, self._count)
                    raise self._ended(f"{self.rec.source}: {self._index} frames")
                try:
                    self._check_size(bgr, f"frame {self._index} of {self.rec.source}")
                except BadFrame as bad:
                    self._skip(bad)
                    continue
                image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            try:
                return self._frame(image)
            except BadFrame as bad:
                self._skip(bad)

    def close(self) -> None:
        super().close()
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class ImageFolderCamera(_FileCamera):
    """A folder of images, played in name order."""

    def __init__(self, rec: RecordedCamera, fps: float, timebase: PlaybackTimebase, *, strict: bool = False) -> None:
        super().__init__(rec, fps, timebase, strict=strict)
        self._files: list[Path] = []

    def open(self) -> None:
        folder = self.rec.source
        self._files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not self._files:
            raise InputError(f"camera {self.name}: image folder {folder} holds no images ({', '.join(IMAGE_SUFFIXES)})")
        try:
            self._load(0)  # the first image must decode and have the calibrated size
        except BadFrame as exc:
            raise InputError(str(exc)) from None
        self._open_common()

    def _frame_stem(self, i: int) -> str:
        return self._files[i].stem if i < len(self._files) else f"{i:06d}"

    def _load(self, i: int) -> NDArray[np.uint8]:
        p = self._files[i]
        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if bgr is None:
            raise BadFrame(f"camera {self.name}: image {p} cannot be decoded")
        self._check_size(bgr, f"image {p}")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def read(self, timeout_s: float) -> CameraFrame:
        if not self._files:
            raise InputError(f"camera {self.name}: read before open")
        while True:
            if self._index >= len(self._files):
                raise self._ended(f"{self.rec.source}: {self._index} frames")
            self._my_turn()
            try:
                return self._frame(self._load(self._index))
            except BadFrame as bad:
                self._skip(bad)


def make_recording_cameras(path: str | Path, names: Sequence[str] | None = None, *,
                           clock: Callable[[], float] = time.monotonic, speed: float = 1.0,
                           strict: bool = False, ordered: bool = False) -> list[Camera]:
    """The cameras of a recording folder, sharing one timebase.

    ``names``: the configured views; when every one is in the recording those are played in that
    order, otherwise all the recording's cameras are (with a warning). ``speed``: 1 plays at the
    recorded rate, 0 as fast as frames are read. ``strict``: a bad frame raises ``InputError``
    instead of being skipped with a warning. ``ordered``: the views hand over their frames in
    recorded time order (for camera threads reading them at once; not for reading one after the other).
    """
    info = load_recording(path)
    recs = list(info.cameras)
    if names:
        by_name = {c.calibration.name: c for c in recs}
        if all(n in by_name for n in names):
            recs = [by_name[n] for n in names]
        else:
            log.warning("recording %s has cameras %s, not the configured %s: playing the recording's",
                        info.root, info.names, list(names))
    timebase = PlaybackTimebase(clock, speed, ordered=ordered)
    cams: list[Camera] = []
    for rec in recs:
        if rec.kind == "video":
            cams.append(VideoFileCamera(rec, info.fps, timebase, strict=strict))
        elif rec.kind == "images":
            cams.append(ImageFolderCamera(rec, info.fps, timebase, strict=strict))
        else:
            from perception.cameras.realsense_playback import RealSensePlaybackCamera

            cams.append(RealSensePlaybackCamera(rec.calibration, rec.source, timebase=timebase))
    return cams

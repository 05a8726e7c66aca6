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
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from control.errors import HardwareError
from handover.errors import InputError
from perception.cameras.calibration_file import calibration_from_mapping
from handover.types import CameraCalibration, CameraFrame, StereoFrame
from perception.cameras.base import Camera, EndOfStream
from perception.cameras.timebase import PlaybackTimebase

log = logging.getLogger(__name__)

RECORDING_FILE = "recording.yaml"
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

    def _open_common(self) -> None:
        if self.rec.timestamps is not None:
            self._stamps = _read_timestamps(self.rec.timestamps, self.name)
        if self.rec.depth is not None:
            self._depth_files = sorted(p for p in self.rec.depth.iterdir() if p.suffix.lower() == ".png")
        self.timebase.join(self.name)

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
        depth = None
        if self._depth_files is not None and i < len(self._depth_files):
            raw = cv2.imread(str(self._depth_files[i]), cv2.IMREAD_UNCHANGED)
            if raw is None or raw.ndim != 2:
                raise BadFrame(f"camera {self.name}: depth image {self._depth_files[i]} cannot be decoded")
            depth = raw.astype(np.float32) * np.float32(0.001)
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
            from perception.cameras.realsense import RealSensePlaybackCamera

            cams.append(RealSensePlaybackCamera(rec.calibration, rec.source, timebase=timebase))
    return cams


# --------------------------------------------------------------------------------------- writing
def recording_entry(calib: CameraCalibration, source: str, **extra: str) -> dict[str, Any]:
    entry: dict[str, Any] = {"name": calib.name, "source": source, "K": np.asarray(calib.K).tolist(),
                             "dist": np.asarray(calib.dist, dtype=np.float64).ravel().tolist(),
                             "width": int(calib.width), "height": int(calib.height),
                             "T_base_cam": np.asarray(calib.T_base_cam).tolist()}
    entry.update({k: v for k, v in extra.items() if v})
    return entry


def write_recording_yaml(root: str | Path, fps: float, entries: list[dict[str, Any]]) -> Path:
    path = Path(root) / RECORDING_FILE
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(yaml.safe_dump({"fps": float(fps), "cameras": entries}, sort_keys=False, default_flow_style=None),
                   encoding="utf-8")
    tmp.replace(path)
    return path


class RecordingWriter:
    """Writes stereo frames into a recording folder as they come.

    ``fmt``: ``mp4`` (H.264, fragmented so that a file cut short by a crash still plays), ``png``
    or ``jpg`` (a folder of images per camera). ``recording.yaml`` is written at the start, so a
    recording stopped at any point is readable; each camera's timestamps file is flushed every frame.
    """

    def __init__(self, out_dir: str | Path, calibrations: Sequence[CameraCalibration], fps: float, *,
                 fmt: str = "mp4", depth: bool = False) -> None:
        if fmt not in ("mp4", "png", "jpg"):
            raise InputError(f"recording format {fmt!r}: use mp4, png or jpg")
        self.root = Path(out_dir)
        if (self.root / RECORDING_FILE).exists():
            raise InputError(f"{self.root} already holds a recording; choose a new --out folder")
        self.root.mkdir(parents=True, exist_ok=True)
        self.fmt = fmt
        self.depth = depth
        self.calibrations = list(calibrations)
        self.frames = 0
        self._t0: float | None = None
        self._writers: dict[str, Any] = {}
        self._stamps: dict[str, Any] = {}
        entries = []
        for c in self.calibrations:
            source = f"{c.name}.mp4" if fmt == "mp4" else c.name
            if fmt != "mp4":
                (self.root / source).mkdir(exist_ok=True)
            depth_dir = f"{c.name}_depth" if depth else ""
            if depth:
                (self.root / depth_dir).mkdir(exist_ok=True)
            entries.append(recording_entry(c, source, timestamps=f"{c.name}.timestamps.txt", depth=depth_dir))
            self._stamps[c.name] = open(self.root / f"{c.name}.timestamps.txt", "w", encoding="utf-8")
        write_recording_yaml(self.root, fps, entries)
        self.fps = fps

    def _video(self, name: str) -> Any:
        w = self._writers.get(name)
        if w is None:
            import imageio.v2 as iio

            w = iio.get_writer(str(self.root / f"{name}.mp4"), format="FFMPEG", fps=self.fps, codec="libx264",
                               quality=8, macro_block_size=2, pixelformat="yuv420p",
                               output_params=["-movflags", "frag_keyframe+empty_moov"])
            self._writers[name] = w
        return w

    def write(self, stereo: StereoFrame) -> None:
        if self._t0 is None:
            self._t0 = stereo.t_s
        for f in stereo.frames:
            if self.fmt == "mp4":
                self._video(f.camera).append_data(np.ascontiguousarray(f.image))
            else:
                path = self.root / f.camera / f"{self.frames:06d}.{self.fmt}"
                cv2.imwrite(str(path), cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR))
            if self.depth and f.depth_m is not None:
                mm = np.clip(np.nan_to_num(f.depth_m) * 1000.0, 0, 65535).astype(np.uint16)
                cv2.imwrite(str(self.root / f"{f.camera}_depth" / f"{self.frames:06d}.png"), mm)
            fh = self._stamps[f.camera]
            fh.write(f"{f.t_s - self._t0:.6f}\n")
            fh.flush()
        self.frames += 1

    def close(self) -> None:
        for w in self._writers.values():
            try:
                w.close()
            except Exception:
                log.exception("closing a video writer failed")
        self._writers.clear()
        for fh in self._stamps.values():
            fh.close()
        self._stamps.clear()


@dataclass
class RecordSummary:
    out_dir: Path
    frames: int  # stereo frames written
    seconds: float
    unmatched: int  # frames without a partner within the sync tolerance
    frames_per_camera: dict[str, int] = field(default_factory=dict)
    stopped_by: str = ""


def record(cfg: Any, out_dir: str | Path, seconds: float | None = None, cameras: list[Camera] | None = None, *,
           stop: threading.Event | None = None, clock: Callable[[], float] = time.monotonic) -> RecordSummary:
    """Record every configured camera, synchronised, with its calibration into a recording folder.

    ``cfg``: the ``HandoverConfig`` (or its ``CamerasConfig``); ``cameras`` overrides the ones it
    would build. Runs for ``seconds`` (None: until ``stop`` is set or Ctrl-C), or until a recording
    source ends. What was written is always closed and readable; a camera fault is re-raised as
    ``HardwareError`` after that.
    """
    from perception.cameras.sync import StereoSync
    from perception.cameras.thread import CameraThread

    cams_cfg = getattr(cfg, "cameras", cfg)
    if seconds is not None and seconds <= 0:
        raise InputError(f"--seconds {seconds}: must be positive")
    if cameras is None:
        from perception.cameras.factory import make_cameras

        cameras = make_cameras(cams_cfg, clock=clock)
    fps = max(v.fps for v in cams_cfg.views) if getattr(cams_cfg, "views", None) else 30.0
    depth = any(getattr(v, "depth", False) for v in getattr(cams_cfg, "views", []))
    writer = RecordingWriter(out_dir, [c.calibration for c in cameras], fps,
                             fmt=getattr(cams_cfg, "record_format", "mp4"), depth=depth)
    sync = StereoSync([c.calibration for c in cameras], cams_cfg.sync_tolerance_s)
    frames: queue.Queue[CameraFrame | tuple[str, BaseException | None]] = queue.Queue(maxsize=256)
    threads: list[CameraThread] = []
    opened: list[Camera] = []
    stop = stop or threading.Event()
    summary = RecordSummary(Path(out_dir), 0, 0.0, 0)
    error: BaseException | None = None
    t_start = clock()
    try:
        for cam in cameras:
            cam.open()
            opened.append(cam)
        for cam in cameras:
            th = CameraThread(cam, frames.put, timeout_s=cams_cfg.frame_timeout_s,
                              on_end=lambda name, err: frames.put((name, err)))
            th.start()
            threads.append(th)
        t_start = clock()
        log.info("recording %d cameras into %s%s", len(cameras), out_dir,
                 f" for {seconds:.1f} s" if seconds else " until Ctrl-C")
        ended: set[str] = set()
        first_end: float | None = None
        while not stop.is_set():
            if seconds is not None and clock() - t_start >= seconds:
                summary.stopped_by = "duration"
                break
            try:
                item = frames.get(timeout=0.05)
            except queue.Empty:
                # After a camera ended (or failed), the frames already queued are still written.
                if first_end is not None and (len(ended) == len(cameras) or time.monotonic() - first_end > 0.5
                                              or error is not None):
                    break
                continue
            if isinstance(item, tuple):
                name, err = item
                ended.add(name)
                if not summary.stopped_by or err is not None:
                    summary.stopped_by = f"camera {name}: {err}" if err else f"camera {name}: end of stream"
                error = error or err
                first_end = first_end or time.monotonic()
                continue
            stereo = sync.push(item)
            if stereo is not None:
                writer.write(stereo)
        else:
            summary.stopped_by = summary.stopped_by or "stopped"
    except KeyboardInterrupt:
        summary.stopped_by = "interrupted (Ctrl-C)"
    finally:
        for th in threads:
            th.stop()
        for cam in opened:
            cam.close()
        writer.close()
        summary.frames = writer.frames
        summary.seconds = clock() - t_start
        summary.unmatched = sync.unmatched
        summary.frames_per_camera = {th.camera.name: th.frames for th in threads}
    log.info("recorded %d stereo frames in %.1f s into %s (%d unmatched)", summary.frames, summary.seconds,
             out_dir, summary.unmatched)
    if error is not None:
        if isinstance(error, (HardwareError, InputError)):
            raise error
        raise HardwareError(f"recording stopped after {summary.frames} frames: {error}") from error
    return summary

"""Writing recording folders: ``RecordingWriter`` and ``record`` (``handover record``).

The folder format is described in ``perception.cameras.recording``, which reads it back.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from core.errors import HardwareError, InputError
from core.types import CameraCalibration, StereoFrame
from perception.cameras.base import Camera

log = logging.getLogger(__name__)

RECORDING_FILE = "recording.yaml"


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


def record(cfg: Any, out_dir: str | Path, seconds: float | None = None, *, cameras: list[Camera],
           stop: threading.Event | None = None, clock: Callable[[], float] = time.monotonic) -> RecordSummary:
    """Record ``cameras``, synchronised, with their calibrations into a recording folder.

    ``cfg``: the ``HandoverConfig`` (or its ``CamerasConfig``) the cameras were made from (the
    caller builds them with ``perception.cameras.factory.make_cameras``, a simulated cell's with its
    world: ``handover record``). Blocks for ``seconds`` (None: until ``stop`` is set or Ctrl-C), or
    until a recording source ends. What was written is always closed and readable; a camera fault
    is re-raised as ``HardwareError`` after that.
    """
    from perception.cameras.stream import CameraStream

    cams_cfg = getattr(cfg, "cameras", cfg)
    if seconds is not None and seconds <= 0:
        raise InputError(f"--seconds {seconds}: must be positive")
    fps = max(v.fps for v in cams_cfg.views) if getattr(cams_cfg, "views", None) else 30.0
    depth = any(getattr(v, "depth", False) for v in getattr(cams_cfg, "views", []))
    writer = RecordingWriter(out_dir, [c.calibration for c in cameras], fps,
                             fmt=getattr(cams_cfg, "record_format", "mp4"), depth=depth)
    stop = stop or threading.Event()
    ended = threading.Event()
    end: list[tuple[str | None, BaseException | None]] = []

    def on_end(camera: str | None, error: BaseException | None) -> None:
        end.append((camera, error))
        ended.set()

    # Lossless: every paired frame is written (the writer runs on the stream's sync thread, so a
    # camera is read no faster than its frames are written).
    stream = CameraStream(cameras, sync_tolerance_s=cams_cfg.sync_tolerance_s,
                          frame_timeout_s=cams_cfg.frame_timeout_s, on_stereo=writer.write, on_end=on_end,
                          lossless=True)
    summary = RecordSummary(Path(out_dir), 0, 0.0, 0)
    t_start = clock()
    try:
        stream.open()
        stream.start()
        t_start = clock()
        log.info("recording %d cameras into %s%s", len(cameras), out_dir,
                 f" for {seconds:.1f} s" if seconds else " until Ctrl-C")
        summary.stopped_by = _wait_for_end(stop, ended, seconds, t_start, clock)
    except KeyboardInterrupt:
        summary.stopped_by = "interrupted (Ctrl-C)"
    finally:
        stream.close()
        writer.close()
        stats = stream.stats()
        summary.frames = writer.frames
        summary.seconds = clock() - t_start
        summary.unmatched = int(stats["unmatched_frames"])
        summary.frames_per_camera = dict(stats["frames_per_camera"])
    camera, error = end[0] if end else (None, None)
    if end:
        said = str(error) if error is not None else "end of stream"  # a camera's error may name it already
        summary.stopped_by = (said if camera is None or said.startswith(f"camera {camera}")
                              else f"camera {camera}: {said}")
    log.info("recorded %d stereo frames in %.1f s into %s (%d unmatched)", summary.frames, summary.seconds,
             out_dir, summary.unmatched)
    if error is not None:
        if isinstance(error, (HardwareError, InputError)):
            raise error
        raise HardwareError(f"recording stopped after {summary.frames} frames: {error}") from error
    return summary


def _wait_for_end(stop: threading.Event, ended: threading.Event, seconds: float | None, t_start: float,
                  clock: Callable[[], float]) -> str:
    """Block until the duration is over, ``stop`` is set or the stream ended; says which."""
    while not stop.is_set():
        if seconds is not None and clock() - t_start >= seconds:
            return "duration"
        if ended.wait(0.05):
            return "ended"
    return "stopped"

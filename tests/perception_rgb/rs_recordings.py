"""Real librealsense recordings made without a camera: ``rs.software_device`` + ``rs.recorder``.

A software device with a colour sensor (RGB8) and, optionally, a depth sensor (Z16, with its
depth units and the depth-to-colour extrinsics registered, as a D435i reports them) is recorded
by librealsense's own recorder. pyrealsense2 2.59 writes rosbag2 ``.db3`` only (its recorder
refuses any other extension); 2.58 and older write ROS1 ``.bag``: ``tests/data/make_realsense_bag.py``
runs this same function under such a pyrealsense2 to make the committed ``.bag`` fixture.

Run under pyrealsense2 of either generation; imports only numpy and pyrealsense2.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

FX, FY = 100.0, 100.0
DEPTH_UNITS_M = 0.001
# Depth camera -> colour camera: the D435i's colour imager sits 15 mm along +x of the depth origin.
DEPTH_TO_COLOR_T_M = (0.015, 0.0, 0.0)


def _intrinsics(rs: Any, w: int, h: int) -> Any:
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = w, h, FX, FY, w / 2, h / 2
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    return intr


def _stream(rs: Any, kind: Any, fmt: Any, bpp: int, w: int, h: int, fps: float, uid: int) -> Any:
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp = kind, 0, uid, w, h, int(fps), bpp
    vs.fmt, vs.intrinsics = fmt, _intrinsics(rs, w, h)
    return vs


def write_realsense_recording(path: str | Path, colour: list[np.ndarray], depth_mm: list[np.ndarray] | None = None, *,
                              fps: float = 30.0, t0_ms: float = 1000.0, serial: str = "TEST0001",
                              domain: str = "hardware_clock", paced: bool = False, rs: Any = None) -> None:
    """Record ``colour`` (RGB uint8, HxWx3) and ``depth_mm`` (uint16, HxW, same size) frame by frame.

    Frame ``i`` is stamped ``t0_ms + i * 1000 / fps`` in ``domain``; depth frames carry the stamp
    of their colour frame, as a D435i's do with hardware sync. ``paced``: write at ``fps`` in real
    time, so that the file's own message times (what real-time playback follows) are a camera's.
    """
    if rs is None:
        import pyrealsense2 as rs
    h, w = colour[0].shape[:2]
    dev = rs.software_device()
    dev.register_info(rs.camera_info.serial_number, serial)
    dev.register_info(rs.camera_info.name, "Software D435i")
    c_sensor = dev.add_sensor("RGB Camera")
    c_prof = c_sensor.add_video_stream(_stream(rs, rs.stream.color, rs.format.rgb8, 3, w, h, fps, 0))
    sensors = [(c_sensor, c_prof)]
    d_sensor = d_prof = None
    if depth_mm is not None:
        d_sensor = dev.add_sensor("Stereo Module")
        d_prof = d_sensor.add_video_stream(_stream(rs, rs.stream.depth, rs.format.z16, 2, w, h, fps, 1))
        d_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS_M)
        extr = rs.extrinsics()
        extr.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        extr.translation = list(DEPTH_TO_COLOR_T_M)
        d_prof.register_extrinsics_to(c_prof, extr)
        sensors.append((d_sensor, d_prof))
    dom = getattr(rs.timestamp_domain, domain)
    queue = rs.frame_queue(2 * len(colour) + 4)
    recorder = rs.recorder(str(path), dev)
    for s, p in sensors:
        s.open(p)
        s.start(queue)
    t_start = time.monotonic()
    for i, img in enumerate(colour):
        if paced:
            time.sleep(max(0.0, t_start + i / fps - time.monotonic()))
        stamp = t0_ms + i * 1000.0 / fps
        frames = [(c_sensor, c_prof, np.ascontiguousarray(img, np.uint8), 3)]
        if d_sensor is not None and depth_mm is not None:
            frames.append((d_sensor, d_prof, np.ascontiguousarray(depth_mm[i], np.uint16), 2))
        for sensor, prof, pixels, bpp in frames:
            f = rs.software_video_frame()
            f.pixels, f.stride, f.bpp = pixels, w * bpp, bpp
            f.timestamp, f.domain, f.frame_number = stamp, dom, i
            f.profile = prof.as_video_stream_profile()
            sensor.on_video_frame(f)
            queue.wait_for_frame()
    for s, _p in sensors:
        s.stop()
        s.close()
    del recorder


def colour_frames(n: int, w: int, h: int, offset: int = 0) -> list[np.ndarray]:
    """Frame ``i``: red channel ``10 i + offset`` (mod 256), a green box in the top-left quarter."""
    out = []
    for i in range(n):
        img = np.zeros((h, w, 3), np.uint8)
        img[..., 0] = (10 * i + offset) % 256
        img[h // 4: h // 2, w // 4: w // 2] = (0, 200, 50)
        out.append(img)
    return out


def depth_frames(n: int, w: int, h: int) -> list[np.ndarray]:
    """Frame ``i``: a wall at ``1000 + 10 i`` mm with a box 300 mm nearer in the middle."""
    out = []
    for i in range(n):
        d = np.full((h, w), 1000 + 10 * i, np.uint16)
        d[h // 3: 2 * h // 3, w // 3: 2 * w // 3] = 700 + 10 * i
        out.append(d)
    return out

"""The background plate: the empty cell from every camera (``handover record --background``).

Each configured camera delivers ``frames`` frames; their per-pixel median (people and the arm out
of view; the median also removes sensor noise and a passer-by in a few frames) is written as
``<out>/background/<camera>.png``. Point ``cameras.views[].background`` at it, or record into the
recording folder: a dry run of a recording uses its ``background/<camera>.png`` by itself.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from core.errors import HardwareError, InputError
from perception.cameras.base import Camera, EndOfStream

log = logging.getLogger(__name__)


def record_background(cfg: Any, out_dir: str | Path, frames: int = 30,
                      cameras: list[Camera] | None = None) -> dict[str, Path]:
    """Write one plate per camera; returns ``{camera: path}``. Raises ``HardwareError`` when a camera
    delivers nothing within ``cameras.frame_timeout_s``, ``InputError`` for a bad ``frames``."""
    if frames < 1:
        raise InputError(f"--frames {frames}: must be at least 1")
    cams_cfg = getattr(cfg, "cameras", cfg)
    if cameras is None:
        from perception.cameras.factory import make_cameras

        cameras = make_cameras(cams_cfg)
    out = Path(out_dir) / "background"
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    for cam in cameras:
        cam.open()
        try:
            images = []
            for _ in range(frames):
                try:
                    images.append(cam.read(timeout_s=cams_cfg.frame_timeout_s).image)
                except EndOfStream:
                    break
                except TimeoutError:
                    raise HardwareError(f"camera {cam.name}: no frame within {cams_cfg.frame_timeout_s} s for the "
                                        f"background plate") from None
        finally:
            cam.close()
        if not images:
            raise InputError(f"camera {cam.name}: no frame for the background plate")
        plate = np.median(np.stack(images), axis=0).astype(np.uint8)
        path = out / f"{cam.name}.png"
        cv2.imwrite(str(path), cv2.cvtColor(plate, cv2.COLOR_RGB2BGR))
        written[cam.name] = path
        log.info("background plate of %s from %d frames: %s", cam.name, len(images), path)
    return written

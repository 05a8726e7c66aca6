"""Makes ``realsense_colour_depth.bag``: a ROS1 .bag written by pyrealsense2's own recorder.

pyrealsense2 2.59 (the project's) records rosbag2 ``.db3`` only, so the .bag comes from an older
pyrealsense2 (2.55.1, the last line that wrote ROS1 bags by default) installed beside it, through
the same software-device recorder the tests use (``tests/perception_rgb/rs_recordings.py``):

    python -m pip install --no-deps --target /tmp/rs255 pyrealsense2==2.55.1.6486
    PYTHONPATH=/tmp/rs255:. python tests/data/make_realsense_bag.py

8 frames, 64x48, colour RGB8 and depth Z16 at 30 fps, stamps 1000 + i * 33.3 ms (hardware clock).
The frames are ``colour_frames`` / ``depth_frames`` of rs_recordings, so a test knows every pixel.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pyrealsense2 as rs

from tests.perception_rgb.rs_recordings import colour_frames, depth_frames, write_realsense_recording

OUT = Path(__file__).with_name("realsense_colour_depth.bag")
FRAMES, WIDTH, HEIGHT = 8, 64, 48

if __name__ == "__main__":
    version = getattr(rs, "__version__", "?")
    print(f"pyrealsense2 {version} from {rs.__file__}")
    if OUT.exists():
        OUT.unlink()
    try:
        write_realsense_recording(OUT, colour_frames(FRAMES, WIDTH, HEIGHT), depth_frames(FRAMES, WIDTH, HEIGHT),
                                  paced=True, serial="BAG00001", rs=rs)
    except RuntimeError as exc:
        sys.exit(f"this pyrealsense2 cannot write .bag ({exc}); use 2.58 or older as the docstring says")
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes)")

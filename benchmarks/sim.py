"""Cost of the MuJoCo cell: render time per frame, physics real-time factor, CPU share.

    MUJOCO_GL=egl    .venv/bin/python benchmarks/sim.py [seconds] [width height] [fps]
    MUJOCO_GL=osmesa .venv/bin/python benchmarks/sim.py

Runs the world thread, the control thread (holding the arm still) and both camera threads at the
configured rate for ``seconds`` of wall time with the person handing over a cup, then prints the
mean/p95 render time per camera (RGB + segmentation, one scene copy), the physics real-time
factor (sim seconds per second of stepping), the world's lag events and the process CPU share.
"""

from __future__ import annotations

import os
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from sim.world import World  # noqa: E402,F401  (first: sets MUJOCO_GL)

import numpy as np  # noqa: E402

from handover.cell import build_cell  # noqa: E402
from handover.config import load_config  # noqa: E402


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 8.0
    w, h = (int(sys.argv[2]), int(sys.argv[3])) if len(sys.argv) > 3 else (640, 480)
    fps = float(sys.argv[4]) if len(sys.argv) > 4 else 10.0
    cfg = load_config(overrides=[f"cameras.views=[{{name: left, width: {w}, height: {h}}}, "
                                 f"{{name: right, width: {w}, height: {h}}}]", f"sim.camera_fps={fps}",
                                 "sim.object=small_white_cup", "sim.location=1", "sim.style=hold", "run.seed=0"])
    cell = build_cell(cfg)
    stop = threading.Event()
    counts = {c.name: 0 for c in cell.cameras}

    def loop(cam) -> None:
        cam.open()
        try:
            while not stop.is_set():
                cam.read(2.0)
                counts[cam.name] += 1
        finally:
            cam.close()

    cell.arm.start()
    cell.scene.begin_trial(0)
    threads = [threading.Thread(target=loop, args=(c,), daemon=True) for c in cell.cameras]
    cpu0, t0 = time.process_time(), time.monotonic()
    for th in threads:
        th.start()
    time.sleep(seconds)
    stop.set()
    for th in threads:
        th.join(5.0)
    cpu, wall = time.process_time() - cpu0, time.monotonic() - t0
    cell.arm.close()
    stats = cell.world.world.realtime_stats()
    cell.close()
    print(f"MUJOCO_GL={os.environ.get('MUJOCO_GL')} {w}x{h} at {fps:g} Hz, {wall:.1f} s wall")
    for cam in cell.cameras:
        r = np.asarray(cam.render_s[1:]) * 1e3  # the first frame includes the GL set-up
        print(f"  camera {cam.name}: {counts[cam.name]} frames, render mean {r.mean():.1f} ms, p95 "
              f"{np.percentile(r, 95):.1f} ms")
    print(f"  physics: {stats['steps']:.0f} steps, real-time factor {stats['realtime_factor']:.1f} "
          f"(stepping only), lag events {stats['lag_events']:.0f}, skipped {stats['skipped_s']:.2f} s; "
          f"sim/wall {stats['steps'] * cell.world.world.dt / wall:.3f}")
    print(f"  control: {cell.arm.stats().get('period_p99_ms', float('nan')):.2f} ms p99 period")
    print(f"  process CPU {cpu / wall * 100:.0f} % of one core")


if __name__ == "__main__":
    main()

"""Control-loop timing on the simulator while another thread keeps the CPU busy with torch work.

Prints figures (not a timed test):
    .venv/bin/python benchmarks/control.py [--duration-s 60] [--rate-hz 500] [--no-load]

The arm tracks a target circling at 0.3 m/s, setpoints arrive at 30 Hz like perception's, and a
torch thread multiplies matrices back to back (a stand-in for the perception worker). Targets:
p99 period error <= 0.5 ms at 500 Hz, Ruckig update p99 <= 100 us.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from control.config import ControlConfig, SafetyConfig, SimRobotConfig  # noqa: E402
from control.factory import make_arm  # noqa: E402
from control.kinematics import fk  # noqa: E402
from control.motion import Motion  # noqa: E402

# Targets of the issue, printed beside the figures.
PERIOD_ERROR_P99_TARGET_MS = 0.5
RUCKIG_P99_TARGET_US = 100.0
SETPOINT_RATE_HZ = 30.0
CIRCLE_RADIUS_M = 0.15
CIRCLE_SPEED_MPS = 0.3


def torch_load(stop: threading.Event, counter: list[int]) -> None:
    import torch

    a = torch.randn(384, 384)
    b = torch.randn(384, 384)
    while not stop.is_set():
        c = a @ b
        a = torch.tanh(c) * 0.5
        counter[0] += 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--rate-hz", type=float, default=500.0)
    ap.add_argument("--model", default="ur5e", choices=["ur5", "ur5e"])
    ap.add_argument("--no-load", action="store_true", help="run without the torch thread")
    ap.add_argument("--torch-threads", type=int, default=0, help="torch intra-op threads (0: torch's default)")
    ap.add_argument("--realtime-priority", type=int, default=None, help="SCHED_FIFO priority of the control thread (0: off; default: the config's)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")

    q0 = [math.pi, -1.9, 1.9, -1.57, -1.57, 0.0]
    robot = SimRobotConfig(model=args.model, rate_hz=args.rate_hz, sim_start_joints_rad=q0)
    control = ControlConfig() if args.realtime_priority is None else ControlConfig(realtime_priority=args.realtime_priority)
    safety = SafetyConfig()
    stop = threading.Event()
    counter = [0]
    load = None
    if not args.no_load:
        import torch

        if args.torch_threads:
            torch.set_num_threads(args.torch_threads)
        load = threading.Thread(target=torch_load, args=(stop, counter), name="torch-load", daemon=True)
        load.start()
        time.sleep(0.5)  # let torch spin up its thread pool before timing starts

    arm = make_arm(robot, control, safety)
    arm.start()
    try:
        T0 = fk(q0, args.model, robot.tcp_offset_m)
        centre = T0[:3, 3].copy()
        omega = CIRCLE_SPEED_MPS / CIRCLE_RADIUS_M
        t_start = time.monotonic()
        lag = []
        while (now := time.monotonic()) - t_start < args.duration_s:
            t = now - t_start
            T = T0.copy()
            T[:3, 3] = centre + CIRCLE_RADIUS_M * np.array([1.0 - math.cos(omega * t), math.sin(omega * t), 0.0])
            v = CIRCLE_SPEED_MPS * np.array([math.sin(omega * t), math.cos(omega * t), 0.0])
            arm.move(Motion(T, stamp_s=now, v_base_mps=v, tracking=True))
            st = arm.state()
            if t > 2.0:
                lag.append(float(np.linalg.norm(st.T_base_tcp[:3, 3] - T[:3, 3])))
            time.sleep(1.0 / SETPOINT_RATE_HZ)
        s = arm.stats()
        events = arm.drain_events()
    finally:
        arm.close()
        stop.set()
    if load is not None:
        load.join(2.0)

    import torch

    print(f"control loop on the simulator ({args.model}) at {args.rate_hz:g} Hz for {args.duration_s:g} s, "
          f"load: {'none' if args.no_load else f'torch matmul thread ({torch.get_num_threads()} intra-op threads, {counter[0]} iterations)'}")
    print(f"  cycles               {s['cycles']:.0f}")
    print(f"  period p50/p99/max   {s['period_p50_ms']:.3f} / {s['period_p99_ms']:.3f} / {s['period_max_ms']:.3f} ms")
    print(f"  period error p99     {s['period_error_p99_ms']:.3f} ms   (target <= {PERIOD_ERROR_P99_TARGET_MS} ms)")
    print(f"  cycle work p50/p99/max {s['work_p50_ms']:.3f} / {s['work_p99_ms']:.3f} / {s['work_max_ms']:.3f} ms")
    print(f"  overruns (> {control.overrun_factor:g} periods) {s['overruns']:.0f}")
    print(f"  ruckig update p50/p99 {s['ruckig_p50_us']:.1f} / {s['ruckig_p99_us']:.1f} us   (target p99 <= {RUCKIG_P99_TARGET_US:g} us)")
    if lag:
        print(f"  tracking distance to the moving target p50/p99 {1e3 * np.percentile(lag, 50):.1f} / {1e3 * np.percentile(lag, 99):.1f} mm")
    print(f"  safety events        {len(events)} ({', '.join(sorted({e.kind for e in events})) or 'none'})")
    ok = s["period_error_p99_ms"] <= PERIOD_ERROR_P99_TARGET_MS and s["ruckig_p99_us"] <= RUCKIG_P99_TARGET_US
    print("  targets met" if ok else "  TARGETS MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())

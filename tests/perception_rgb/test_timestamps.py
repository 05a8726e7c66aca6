"""TimestampMapper against a simulated camera clock: drift, arrival jitter with spikes, clock jumps.

The camera's counter runs ``drift`` fast against the process clock and starts at an arbitrary
value; each frame arrives after a fixed transport latency plus jitter (exponential, with rare
USB spikes of tens of ms). The fixed part is common to every camera of a model and cannot be
seen in the stamps, so the truth a mapper can reach, and the one stereo sync needs, is capture
time plus that fixed latency.
"""

from __future__ import annotations

import numpy as np
import pytest

from perception.cameras.timebase import TimestampMapper

FPS = 30.0
FIXED_LATENCY_S = 0.004


class SimClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def simulate(mapper: TimestampMapper, clock: SimClock, capture_s: np.ndarray, hw_ms: np.ndarray,
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Feed the frames in capture order, as librealsense does (a late frame holds up the next one);
    returns (mapped, truth) per frame."""
    jitter = rng.exponential(0.003, capture_s.size)
    spikes = rng.random(capture_s.size) < 0.03
    jitter[spikes] += rng.uniform(0.02, 0.06, int(spikes.sum()))
    arrival = capture_s + FIXED_LATENCY_S + jitter
    mapped = np.empty_like(capture_s)
    for i in range(capture_s.size):
        clock.t = max(clock.t, arrival[i])
        mapped[i] = mapper.map(float(hw_ms[i]), "hardware_clock")
    return mapped, capture_s + FIXED_LATENCY_S


@pytest.mark.parametrize("drift_ppm", [-200.0, 0.0, 150.0])
def test_hardware_clock_with_drift_and_jitter(drift_ppm: float) -> None:
    rng = np.random.default_rng(7)
    clock = SimClock()
    mapper = TimestampMapper(clock)
    n = int(60 * FPS)
    capture = 100.0 + np.arange(n) / FPS + rng.normal(0, 0.0002, n)  # the sensor's own frame-time jitter
    hw_ms = 5_000_123.0 + (capture - capture[0]) * (1 + drift_ppm * 1e-6) * 1000.0
    mapped, truth = simulate(mapper, clock, capture, hw_ms, rng)
    assert np.all(np.diff(mapped) > 0)
    warm = int(2 * FPS)
    err_ms = np.abs(mapped[warm:] - truth[warm:]) * 1000.0
    assert err_ms.max() < 1.0, f"max {err_ms.max():.2f} ms, median {np.median(err_ms):.3f} ms"
    assert np.median(err_ms) < 0.3
    assert mapper.jumps == 0


@pytest.mark.parametrize("jump_ms", [-4_000_000.0, 7_000.0])
def test_a_clock_jump_is_detected_and_followed(jump_ms: float) -> None:
    """The counter restarts (backwards) or leaps forward mid-run (a firmware reset)."""
    rng = np.random.default_rng(3)
    clock = SimClock()
    mapper = TimestampMapper(clock)
    n = int(40 * FPS)
    capture = 100.0 + np.arange(n) / FPS
    hw_ms = 4_000_500.0 + (capture - capture[0]) * (1 + 100e-6) * 1000.0
    k = n // 2
    hw_ms[k:] += jump_ms
    mapped, truth = simulate(mapper, clock, capture, hw_ms, rng)
    assert mapper.jumps == 1
    assert np.all(np.diff(mapped) > 0)
    warm = int(2 * FPS)
    for lo, hi in ((warm, k), (k + warm, n)):
        err_ms = np.abs(mapped[lo:hi] - truth[lo:hi]) * 1000.0
        assert err_ms.max() < 1.0, f"frames {lo}-{hi}: max {err_ms.max():.2f} ms"
    # Right at the jump the estimate starts again from the arrival: late, never early or reordered.
    assert np.all(mapped[k:k + warm] >= truth[k:k + warm] - 0.001)


def test_host_clock_domains_use_the_wall_offset() -> None:
    clock = SimClock()
    mapper = TimestampMapper(clock, wall=lambda: clock.t + 1_700_000_000.0)
    clock.t = 200.0
    assert mapper.map((1_700_000_000.0 + 199.95) * 1000.0, "global_time") == pytest.approx(199.95)
    assert mapper.map((1_700_000_000.0 + 199.99) * 1000.0, "system_time") == pytest.approx(199.99)

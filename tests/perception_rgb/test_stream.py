"""The camera stream: threads, sync, end of stream and the lossless back-pressure, on fake cameras."""

from __future__ import annotations

import threading
import time

import numpy as np

from core.types import CameraFrame, StereoFrame
from perception.cameras.base import Camera
from perception.cameras.stream import Backpressure, CameraStream
from tests.perception_rgb.fakes import ArrayCamera

FRAMES = 20


def _cameras(small_stereo, n: int = FRAMES) -> list[ArrayCamera]:
    return [ArrayCamera(c, [np.zeros((120, 160, 3), np.uint8)] * n, delay_s=0.001) for c in small_stereo]


class _Ends:
    def __init__(self) -> None:
        self.calls: list[tuple[str | None, BaseException | None]] = []
        self.done = threading.Event()

    def __call__(self, camera: str | None, error: BaseException | None) -> None:
        self.calls.append((camera, error))
        self.done.set()


def test_lossless_every_pair_reaches_a_slow_consumer_before_the_end(small_stereo) -> None:
    got: list[StereoFrame] = []
    processed = [0]
    lock = threading.Lock()

    def consumer() -> None:  # a worker that takes a frame and needs 10 ms for it
        while True:
            with lock:
                todo = len(got) - processed[0]
            if todo > 0:
                time.sleep(0.01)
                processed[0] += 1
            elif ends.done.is_set():
                return
            else:
                time.sleep(0.001)

    ends = _Ends()
    stream = CameraStream(_cameras(small_stereo), sync_tolerance_s=0.005, frame_timeout_s=1.0,
                          on_stereo=lambda s: got.append(s), on_end=ends, lossless=True,
                          backpressure=Backpressure(taken=lambda: True, drained=lambda: processed[0] >= len(got)),
                          queue_frames=2)  # a small queue: the cameras must wait for the consumer
    worker = threading.Thread(target=consumer)
    worker.start()
    stream.open()
    stream.start()
    assert ends.done.wait(10.0)
    stream.close()
    worker.join(5.0)
    assert [s.index for s in got] == list(range(FRAMES))  # nothing dropped, in order
    assert processed[0] == FRAMES  # the end came after the consumer finished the last one
    assert len(ends.calls) == 1 and ends.calls[0][1] is None
    assert stream.stats()["stereo_frames"] == FRAMES and stream.stats()["unmatched_frames"] == 0
    assert stream.stats()["frames_per_camera"] == {"left": FRAMES, "right": FRAMES}


class _FailingCamera(ArrayCamera):
    def read(self, timeout_s: float) -> CameraFrame:
        if self.i == 3:
            raise OSError("USB gone")
        return super().read(timeout_s)


def test_live_the_first_camera_fault_ends_the_stream_at_once(small_stereo) -> None:
    left, right = small_stereo
    cams: list[Camera] = [_FailingCamera(left, [np.zeros((120, 160, 3), np.uint8)] * 100, delay_s=0.001),
                          ArrayCamera(right, [np.zeros((120, 160, 3), np.uint8)] * 100, delay_s=0.001)]
    ends = _Ends()
    stream = CameraStream(cams, sync_tolerance_s=0.005, frame_timeout_s=1.0, on_stereo=lambda s: None, on_end=ends)
    stream.open()
    stream.start()
    assert ends.done.wait(5.0)
    stream.close()
    camera, error = ends.calls[0]
    assert camera == "left" and isinstance(error, OSError) and len(ends.calls) == 1


def test_live_a_slow_consumer_never_blocks_the_cameras(small_stereo) -> None:
    """Live, the sync drops the oldest queued frames instead of making a camera wait."""
    ends = _Ends()
    stream = CameraStream(_cameras(small_stereo, 200), sync_tolerance_s=0.005, frame_timeout_s=1.0,
                          on_stereo=lambda s: time.sleep(0.02), on_end=ends, queue_frames=4)
    stream.open()
    t0 = time.monotonic()
    stream.start()
    assert ends.done.wait(10.0)
    elapsed = time.monotonic() - t0
    stream.close()
    stats = stream.stats()
    read = min(stats["frames_per_camera"].values())
    assert read > 100  # the cameras read on at their own pace (200 frames in about 0.2 s) ...
    assert stats["unmatched_frames"] > 0 and stats["stereo_frames"] < read / 2  # ... the behind frames dropped
    assert elapsed < 200 * 0.02 / 2  # nobody waited for the consumer's 20 ms per pair


def test_a_failing_consumer_ends_the_stream_with_its_error(small_stereo) -> None:
    ends = _Ends()

    def write(stereo: StereoFrame) -> None:
        raise OSError("disk full")

    stream = CameraStream(_cameras(small_stereo), sync_tolerance_s=0.005, frame_timeout_s=1.0, on_stereo=write,
                          on_end=ends, lossless=True)
    stream.open()
    stream.start()
    assert ends.done.wait(5.0)
    stream.close()
    assert ends.calls[0][0] is None and "disk full" in str(ends.calls[0][1])

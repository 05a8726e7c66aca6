"""A reconstructor on a thread of its own, so a slow backend does not hold up the targets.

``ChainPerceiver`` with ``perception.reconstruction.background`` offers every valid frame; one is
taken whenever the thread is idle and the others skip the reconstruction (they still re-anchor the
kept grasps on their own wrist pose). A finished result is collected by the next frame after it
and offered to the keep-best tracker there, on the perception worker thread, so the tracker and
the planner stay single-threaded. A reconstruction still running when the handover is reset
belongs to the old handover: its result is dropped.
"""

from __future__ import annotations

import concurrent.futures
import logging
from collections.abc import Callable

from core.types import Observation, StereoFrame
from perception.reconstruction.base import ReconstructionResult

logger = logging.getLogger(__name__)

Reconstruct = Callable[[StereoFrame, Observation], ReconstructionResult]


class BackgroundReconstruction:
    """One reconstruction at a time on a worker thread; ``offer`` and ``take`` never block."""

    def __init__(self, reconstruct: Reconstruct) -> None:
        self._reconstruct = reconstruct
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="reconstruction")
        self._future: concurrent.futures.Future[ReconstructionResult] | None = None

    def offer(self, frame: StereoFrame, obs: Observation) -> bool:
        """Start reconstructing this frame if the thread is idle and no result waits; True if it started."""
        if self._future is not None:
            return False
        self._future = self._pool.submit(self._reconstruct, frame, obs)
        return True

    def take(self) -> ReconstructionResult | None:
        """The finished result, once; None while one is running or none was started.
        Raises what the reconstructor raised (the perception worker then ends, as for one in line)."""
        if self._future is None or not self._future.done():
            return None
        future, self._future = self._future, None
        return future.result()

    def reset(self) -> None:
        """Forget the result of a reconstruction in flight (a new handover starts); does not wait for it."""
        if self._future is not None:
            # A running one cannot be cancelled: it finishes in the background and is never taken.
            self._future.cancel()
            self._future = None

"""The application: one asyncio process wiring cameras, perception, the state machine and control.

Concurrency (the design's picture): a thread per camera -> the stereo sync thread (both in
``perception.cameras.stream.CameraStream``) -> one perception worker thread -> the state machine
on the event loop -> the control thread. Hand-offs are ``Latest`` slots carrying capture
timestamps; consumers drop what is stale. The cell itself is built in ``handover.cell``.

Every exit path - success, a failed trial, Ctrl-C, SIGTERM, a device fault, a bug - stops the arm
first (``Arm.close``), then closes the other devices and flushes the run records.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from threadpoolctl import threadpool_limits

from core.errors import exit_code_for, ExitCode, HardwareError, InputError
from handover import interrupts
from handover.cell import Cell, build_cell
from handover.config import HandoverConfig
from handover.fsm import HandoverTask, TrialOutcome
from core.latest import Latest
from handover.records import RunRecords, TrialRecord
from core.scene import TrialMetrics, TrialSetup
from handover.scores import score_trial
from core.types import HandoverTarget, StereoFrame
from perception.cameras.stream import Backpressure, CameraStream
from perception.pipeline import PerceptionWorker

log = logging.getLogger(__name__)

FAULT_POLL_S = 0.1


def camera_reason(name: str, error: BaseException | str) -> str:
    """``camera NAME: what``, without saying the camera twice when the message already does."""
    text = str(error)
    return text if text.startswith(f"camera {name}") else f"camera {name}: {text}"


class Runtime:
    """Starts, runs and stops one cell. ``run()`` returns the process exit code."""

    def __init__(self, cfg: HandoverConfig, cell: Cell, records: RunRecords, *,
                 clock: Callable[[], float] = time.monotonic, first_trial: int = 0, lossless: bool = False,
                 end_of_stream_ok: bool = False) -> None:
        self.cfg = cfg
        # lossless: every stereo frame reaches the perception worker (dry runs of recordings);
        # live cells pass only the newest frame on.
        self.lossless = lossless
        # end_of_stream_ok: the end of a recording ends the run cleanly (exit 0), not as an abort.
        self.end_of_stream_ok = end_of_stream_ok
        self.first_trial = first_trial
        # Called on the worker thread after each processed frame (e.g. the video writer); must be quick.
        self.frame_hooks: list[Callable[[StereoFrame, HandoverTarget, str], None]] = []
        # Called once after the perception worker has stopped (flush writers); must not raise.
        self.close_hooks: list[Callable[[], None]] = []
        self._task: HandoverTask | None = None
        self.cell = cell
        self.records = records
        self.clock = clock
        self.frames: Latest[StereoFrame] = Latest("stereo_frames")
        self.targets: Latest[HandoverTarget] = Latest("targets")
        self.stream: CameraStream | None = None  # made by _start, once the perception worker exists
        self._worker: PerceptionWorker | None = None
        self._gripper_pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="gripper")
        self._stop = asyncio.Event()
        self._stop_reason = ""
        self._shutting_down = False
        self._camera_error: BaseException | None = None
        # A component failure that ends the run (the perception worker's); raised once the arm holds.
        self._fault: BaseException | None = None

    # ---------------------------------------------------------------- lifecycle
    def request_stop(self, reason: str) -> None:
        if not self._stop.is_set():
            log.warning("stopping: %s", reason)
            self._stop_reason = reason
            self.records.event("stop_requested", reason=reason)
            self._stop.set()

    async def _start(self) -> None:
        loop = asyncio.get_running_loop()
        cell = self.cell
        # The arm first: without a control thread nothing else is worth starting.
        await asyncio.to_thread(cell.arm.start)
        await loop.run_in_executor(self._gripper_pool, cell.gripper.activate)
        self._worker = worker = PerceptionWorker(
            cell.perceiver, self.frames, self.targets, lambda: cell.arm.state().T_base_tcp, clock=self.clock,
            on_result=self._on_result if self.frame_hooks else None,
            on_error=lambda exc: _call_soon(loop, self._worker_failed, exc), hand_points=cell.arm.set_hand_points)
        # Lossless: every stereo frame is processed - the stream waits for the worker to take each
        # one, and to finish the last before it reports the end of the recording.
        backpressure = Backpressure(
            taken=lambda: worker.error is not None or worker.taken_seq >= self.frames.seq,
            drained=lambda: worker.error is not None or worker.processed >= worker.taken_count)
        self.stream = CameraStream(
            cell.cameras, sync_tolerance_s=self.cfg.cameras.sync_tolerance_s,
            frame_timeout_s=self.cfg.cameras.frame_timeout_s,
            on_stereo=lambda stereo: self.frames.put(stereo, stereo.t_s),
            on_end=lambda name, error: _call_soon(loop, self._camera_ended, name, error),
            lossless=self.lossless, backpressure=backpressure if self.lossless else None,
            on_sync_change=lambda problem: self.records.event("camera_sync", problem=problem))
        worker.start()
        await asyncio.to_thread(self.stream.open)
        self.stream.start()

    def _on_result(self, frame: StereoFrame, target: HandoverTarget) -> None:
        state = self._task.state if self._task is not None else "idle"
        for hook in self.frame_hooks:
            try:
                hook(frame, target, state)
            except Exception:  # an overlay must never stop perception
                log.exception("frame hook failed")

    def _worker_failed(self, exc: BaseException) -> None:
        """The perception worker died (on the event loop, at once): stop the trial now."""
        if self._fault is None:
            self._fault = _as_fault(exc)
            self.request_stop(str(self._fault))

    def _camera_ended(self, name: str | None, error: BaseException | None) -> None:
        """The stream ended (on the event loop): a camera failed, or its recording ended."""
        if self._shutting_down or self._stop.is_set():
            return
        if error is None:
            self.request_stop(f"camera {name}: end of stream")
            return
        if self._camera_error is None:
            self._camera_error = error
        self.request_stop(camera_reason(name, error) if name is not None else f"the camera stream failed: {error}")

    async def _fault_watch(self) -> None:
        """Ends when a component failed (the worker's callback sets ``_fault`` at once; this poll
        is the backstop). The caller raises ``_fault``."""
        while self._fault is None:
            if self._worker is not None and self._worker.error is not None:
                self._worker_failed(self._worker.error)
                break
            await asyncio.sleep(FAULT_POLL_S)

    async def _shutdown(self) -> None:
        """Stop the arm first, then everything else. Never raises."""
        cell = self.cell
        self._shutting_down = True
        try:
            await asyncio.to_thread(cell.arm.close)
        except Exception:
            log.exception("stopping the arm failed")
        self.records.event("arm_stopped", stats=cell.arm.stats())
        if self.stream is not None:
            self.stream.stop()
        self.frames.close()
        if self._worker is not None:
            self._worker.stop()
        if self.stream is not None:
            self.stream.close()
        for hook in self.close_hooks:
            try:
                hook()
            except Exception:
                log.exception("close hook failed")
        try:
            await asyncio.get_running_loop().run_in_executor(self._gripper_pool, cell.gripper.close)
        except Exception:
            log.exception("closing the gripper failed")
        self._gripper_pool.shutdown(wait=False, cancel_futures=True)

    # ---------------------------------------------------------------- the run
    async def run(self) -> ExitCode:
        """Run the configured trials. Returns the exit code; re-raises bugs after stopping the arm.

        numpy's BLAS runs on ``run.blas_threads`` threads meanwhile (restored after): its pool
        spins after every small matrix product, and on 2 cores that took 3-6 s of CPU per 20 s
        trial from the control, perception and (in the sim) physics and render threads."""
        with threadpool_limits(limits=self.cfg.run.blas_threads, user_api="blas"):
            return await self._run_trials()

    async def _run_trials(self) -> ExitCode:
        loop = asyncio.get_running_loop()
        previous: dict[int, Any] = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                previous[sig] = signal.getsignal(sig)
                loop.add_signal_handler(sig, self.request_stop, f"signal {signal.Signals(sig).name}")
            except (NotImplementedError, RuntimeError, ValueError):  # not the main thread (tests)
                previous.pop(sig, None)
        # A signal raised before these handlers that a finalizer swallowed still stops the run.
        swallowed = interrupts.take_raised()
        if swallowed is not None:
            self.request_stop(swallowed)
        helpers: list[asyncio.Task[None]] = []
        code = ExitCode.OK
        try:
            await self._start()
            helpers = [asyncio.create_task(self._fault_watch(), name="fault-watch")]
            for i in range(self.first_trial, self.first_trial + self.cfg.run.trials):
                if self._stop.is_set():
                    break
                result = await self._run_one(i, helpers[0])
                if result is None:
                    break
                outcome, record = result
                if outcome.final_state == "stopped":
                    raise HardwareError("the robot is in a protective or emergency stop; clear it on the "
                                        "teach pendant before the next run")
                # The scored outcome, not the state machine's: a release the scene sees fall over is
                # "dropped", and the exit code must agree with what the summary prints.
                if record.outcome != "delivered":
                    code = ExitCode.TASK_FAILED
            if self._fault is not None:  # a component failed between trials (or before the first)
                raise self._fault
            if self._stop.is_set():
                # A dry run is done when its recording ended (its trials abort without a robot to
                # hand to); anything else that stopped the run - a signal, a stop request, a live
                # source that ended - is never a success, during a trial or before the first.
                ended = self._stop_reason.endswith("end of stream") and self.end_of_stream_ok
                code = ExitCode.OK if ended else ExitCode.TASK_FAILED
            if self._camera_error is not None:
                err = self._camera_error
                # A bad recording (undecodable frame) is bad input (exit 2); anything else from a
                # camera is the device (exit 3).
                raise err if isinstance(err, (HardwareError, InputError)) else HardwareError(str(err))
        except BaseException as exc:
            if not self._stop_reason:  # a fault in start-up or a trial: say why in stopped_by
                self._stop_reason = str(exc) or exc.__class__.__name__
            raise
        finally:
            for t in helpers:
                t.cancel()
            await self._shutdown()
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    loop.remove_signal_handler(sig)
                    if sig in previous:  # asyncio leaves the default; put the caller's back
                        signal.signal(sig, previous[sig])
                except (NotImplementedError, RuntimeError, ValueError):
                    pass
            self.records.extra["cameras"] = self.stream.stats() if self.stream is not None else {}
            self.records.extra["perception"] = self._worker.stats() if self._worker else {}
            self.records.extra["control"] = self.cell.arm.stats()
            self.records.extra["stopped_by"] = self._stop_reason
            world_stats = self.cell.world.stats() if self.cell.world is not None else {}
            if world_stats:
                self.records.extra["sim"] = world_stats
        return code

    @property
    def stop_reason(self) -> str:
        return self._stop_reason

    async def _run_one(self, index: int,
                       fault_watch: asyncio.Task[None]) -> tuple[TrialOutcome, TrialRecord] | None:
        """One trial, raced against a stop request and component faults. None when interrupted."""
        setup = self.cell.scene.begin_trial(index) if self.cell.scene is not None else None
        self.cell.perceiver.reset()
        self.records.event("trial_started", trial=index, **(setup.__dict__ if setup else {}))
        task = HandoverTask(cfg=self.cfg.task, arm=self.cell.arm, gripper=self.cell.gripper, targets=self.targets,
                            records=self.records, clock=self.clock, gripper_executor=self._gripper_pool,
                            perception_problem=lambda: self.stream.problem if self.stream else None)
        self._task = task
        trial = asyncio.create_task(task.run_trial(), name=f"trial-{index}")
        stopper = asyncio.create_task(self._stop.wait())
        done, _ = await asyncio.wait({trial, stopper, fault_watch}, return_when=asyncio.FIRST_COMPLETED)
        stopper.cancel()
        if trial not in done:
            # The arm holds before anything else (the trial's own cancellation holds it too).
            self.cell.arm.hold()
            trial.cancel()
            try:
                await trial
            except (asyncio.CancelledError, Exception):
                pass
            self.records.event("trial_interrupted", trial=index, state=task.state, reason=self._stop_reason)
            fault = self._fault
            self.records.add_trial(TrialRecord(
                trial=index, object=setup.object if setup else "", filled=bool(setup and setup.filled),
                location=setup.location if setup else None, style=setup.style if setup else "",
                seed=setup.seed if setup else self.cfg.run.seed + index,
                outcome="failed" if fault is not None else "aborted",
                failure=str(fault) if fault is not None else f"interrupted: {self._stop_reason}",
                scores=score_trial(grasped=task.outcome.grasped, delivered=False, t_s=None, d_mm=None,
                                   filled=bool(setup and setup.filled)).as_dict(),
                phases_s=task.outcome.phases_s, grasp_attempts=task.outcome.grasp_attempts))
            if fault is not None:
                raise fault  # a device fault: exit 3 (HardwareError), or a bug with its traceback
            return None
        try:
            outcome = trial.result()
        except Exception as exc:
            self.records.add_trial(TrialRecord(
                trial=index, object=setup.object if setup else "", filled=bool(setup and setup.filled),
                location=setup.location if setup else None, style=setup.style if setup else "",
                seed=setup.seed if setup else self.cfg.run.seed + index, outcome="failed", failure=str(exc),
                # A trial ended by a fault scores as not delivered (and as not grasped, unless it was).
                scores=score_trial(grasped=task.outcome.grasped, delivered=False, t_s=None, d_mm=None,
                                   filled=bool(setup and setup.filled)).as_dict(),
                phases_s=task.outcome.phases_s, grasp_attempts=task.outcome.grasp_attempts))
            raise
        record = self._trial_record(index, outcome, setup)
        self.records.add_trial(record)
        self.records.event("trial_finished", trial=index, outcome=record.outcome, failure=record.failure,
                           handover_t_s=outcome.t_s)
        return outcome, record

    def _trial_record(self, index: int, out: TrialOutcome, setup: TrialSetup | None) -> TrialRecord:
        scene = self.cell.scene
        m = scene.trial_metrics() if scene is not None else TrialMetrics()
        filled = bool(setup and setup.filled)
        delivered, outcome, failure = out.delivered, out.outcome, out.failure
        if delivered and m.placed is False:
            # The arm let go at the delivery pose, but the scene sees the object lying elsewhere:
            # it fell over or rolled away, which is not a delivery.
            delivered, outcome = False, "dropped"
            failure = "released at the delivery pose, but the object is not resting on the table (fell over or rolled)"
        scores = score_trial(grasped=out.grasped, delivered=delivered, t_s=out.t_s, d_mm=m.d_mm, filled=filled,
                             delivered_mass_ratio=m.delivered_mass_ratio)
        return TrialRecord(
            trial=index, object=setup.object if setup else "", filled=filled,
            location=setup.location if setup else None, style=setup.style if setup else "",
            seed=setup.seed if setup else self.cfg.run.seed + index, outcome=outcome, failure=failure,
            t_s=out.t_s, d_mm=m.d_mm if delivered else None, scores=scores.as_dict(),
            hand_contacts=m.hand_contacts, min_hand_clearance_m=m.min_hand_clearance_m, phases_s=out.phases_s,
            grasp_attempts=out.grasp_attempts, reconstruction_object_cd_cm2_p50=m.reconstruction_object_cd_cm2_p50,
        )


def _call_soon(loop: asyncio.AbstractEventLoop, fn: Callable[..., None], *args: Any) -> None:
    """Hand ``fn(*args)`` to the event loop from another thread; a loop already closed misses
    nothing (the run is over, and the fault watch's poll reports what it finds)."""
    try:
        loop.call_soon_threadsafe(fn, *args)
    except RuntimeError:
        pass


def _as_fault(exc: BaseException) -> BaseException:
    """A perception-worker failure as the run's error: a device fault stays one (exit 3: the
    scripted chain reads the gripper, a camera may drop); anything else is a bug in the chain."""
    if isinstance(exc, (HardwareError, InputError)):
        return exc
    err = RuntimeError(f"the perception chain failed: {exc}")
    err.__cause__ = exc
    return err


def run_handover(cfg: HandoverConfig, out_dir: Path, *, command: str, video_path: Path | None = None,
                 dry_run: bool = False, viz: bool = False, viz_save: str | None = None) -> tuple[ExitCode, RunRecords]:
    """Build the cell, run it on a fresh event loop, always write the records. Blocks for the run."""
    clock = time.monotonic
    records = RunRecords(out_dir, cfg, command=command, clock_s=clock)
    cells: list[Cell] = []
    try:
        return _run_cell(cfg, records, out_dir, clock=clock, video_path=video_path, dry_run=dry_run, viz=viz,
                         viz_save=viz_save, cell_out=lambda c: cells.append(c))
    except KeyboardInterrupt as exc:  # a signal before or after the runtime's own handlers
        reason = str(exc) or "signal SIGINT"
        records.event("stop_requested", reason=reason)
        records.extra["stopped_by"] = records.extra.get("stopped_by") or reason
        raise
    except Exception as exc:
        if exit_code_for(exc) is not None:  # the sentence the terminal gets goes into the records too
            records.fail(str(exc))
        else:
            records.fail(f"internal error: {exc.__class__.__name__}: {exc}")
        raise
    finally:
        for cell in cells:
            cell.close()
        records.close()


def _run_cell(cfg: HandoverConfig, records: RunRecords, out_dir: Path, *, clock: Callable[[], float],
              video_path: Path | None, dry_run: bool, viz: bool, viz_save: str | None,
              cell_out: Callable[[Cell], None]) -> tuple[ExitCode, RunRecords]:
    """Build the cell and run it on a fresh event loop. Blocks for the run."""
    cell = build_cell(cfg, clock=clock)
    cell_out(cell)
    runtime = Runtime(cfg, cell, records, clock=clock, lossless=dry_run, end_of_stream_ok=dry_run)
    if dry_run:
        from handover.dryrun import DryRunOutputs

        DryRunOutputs(runtime, out_dir, overlay_fps=min(v.fps for v in cfg.cameras.views))
    if video_path is not None:
        from handover.video import attach_video

        attach_video(runtime, video_path)
    if viz:
        from handover.liveview import attach_live_view

        attach_live_view(runtime, save=viz_save)
    code = asyncio.run(runtime.run())
    return code, records

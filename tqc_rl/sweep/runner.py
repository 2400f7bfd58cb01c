"""Executing a sweep's runs as Ray tasks: resources, retries, progress and interruption.

Ray is an optional extra, imported only when a sweep starts (:func:`import_ray`). Each
run is one task declaring ``num_cpus=cpus_per_run`` and ``num_gpus=gpus_per_run``; Ray
places it on a node with those resources free. The driver retries a failed task (an
exception in the run, or a crashed worker) ``retries`` times, resuming from the run's
checkpoint when there is one. A task holds its run directory's lock
(:func:`tqc_rl.train.rundir.hold_run`); a run that another process holds (a second sweep
on the same results) is skipped and reported as ``in use``, its files untouched.
SIGINT or SIGTERM to the driver cancels the tasks gracefully: Ray delivers the
cancellation to each worker as SIGINT, the training loop saves a checkpoint and returns
``interrupted``, and a re-launch resumes from there.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import socket
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from tqc_rl.sweep.plan import SweepRun
from tqc_rl.sweep.results import ERROR_FILE, RUNNING_FILE, RunState, run_state, write_json
from tqc_rl.train.config import config_from_dict, config_to_dict
from tqc_rl.train.loop import resume, train
from tqc_rl.train.rundir import CHECKPOINT_FILE, LOCK_FILE, SUMMARY_FILE, RunLockedError, hold_run

RAY_INSTALL_HINT = 'tqc-rl sweep needs Ray: pip install "tqc-rl[ray]" (or "ray[default]")'
CANCEL_GRACE_S = 120.0  # how long interrupted tasks may take to save their checkpoints
POLL_S = 0.5


def import_ray() -> Any:
    """The ``ray`` module, or ``ModuleNotFoundError`` with the install hint."""
    try:
        import ray
    except ModuleNotFoundError:
        raise ModuleNotFoundError(RAY_INSTALL_HINT) from None
    return ray


def execute_run(run_dir: str, config: dict[str, Any], cpus: int, attempt: int) -> dict[str, Any]:
    """Body of one Ray task: finish the run in ``run_dir`` and report how it ended.

    Holds the run directory's lock throughout, and reports ``in_use`` without touching
    the directory when another process holds it. Resumes from the checkpoint when there
    is one; otherwise starts afresh in an emptied ``run_dir``. A ``sweep_running.json``
    marker is held while it runs.
    """
    import torch

    torch.set_num_threads(cpus)
    directory = Path(run_dir)
    try:
        with hold_run(directory):
            return _finish_run(directory, config, attempt)
    except RunLockedError as error:
        return {"status": "in_use", "host": socket.gethostname(), "error": str(error)}


def _finish_run(directory: Path, config: dict[str, Any], attempt: int) -> dict[str, Any]:
    """:func:`execute_run` once the lock of ``directory`` is held."""
    if run_state(directory) is RunState.COMPLETED:
        return {"status": "completed", "host": socket.gethostname()}
    resumed = (directory / CHECKPOINT_FILE).is_file()
    if not resumed:  # remove the leftovers of a start that saved no checkpoint
        for entry in directory.iterdir():
            if entry.is_dir():
                shutil.rmtree(entry)
            elif entry.name != LOCK_FILE:
                entry.unlink()
    (directory / ERROR_FILE).unlink(missing_ok=True)
    marker = directory / RUNNING_FILE
    write_json(marker, {"host": socket.gethostname(), "pid": os.getpid(), "attempt": attempt,
                        "started": time.time()})  # fmt: skip
    try:
        result = resume(directory) if resumed else train(config_from_dict(config), directory)
    finally:
        marker.unlink(missing_ok=True)
    return {"status": result.status, "host": socket.gethostname()}


@dataclass
class SweepOutcome:
    """How a launch ended: run directories per final state, and the failures' errors."""

    completed: list[Path] = field(default_factory=list)
    skipped: list[Path] = field(default_factory=list)
    interrupted: list[Path] = field(default_factory=list)
    in_use: list[Path] = field(default_factory=list)
    failed: dict[Path, str] = field(default_factory=dict)
    signal_number: int | None = None


def _error_text(error: BaseException) -> str:
    """``Type: first line of the message`` of a task's exception (a Ray error's cause)."""
    cause = getattr(error, "cause", None) or error
    lines = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {lines[0]}" if lines else type(cause).__name__


class _StopRequest:
    """SIGINT/SIGTERM handlers that record the first signal; a second one aborts."""

    def __init__(self) -> None:
        self.signal_number: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _StopRequest:
        if threading.current_thread() is threading.main_thread():
            self._previous = {
                signum: signal.signal(signum, self._handle)
                for signum in (signal.SIGINT, signal.SIGTERM)
            }
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signal_number is not None:
            raise KeyboardInterrupt
        self.signal_number = signum

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


def init_ray(address: str | None, num_cpus: int | None) -> None:
    """Join the cluster at ``address``, or start a quiet local Ray with ``num_cpus`` CPUs.

    The local Ray has no dashboard and does not forward worker output (the sweep's own
    progress bar is the terminal output; worker logs stay in Ray's session folder).
    """
    ray = import_ray()
    if address is None:
        ray.init(address="local", num_cpus=num_cpus or os.cpu_count(), include_dashboard=False,
                 log_to_driver=False, logging_level=logging.WARNING)  # fmt: skip
    else:
        ray.init(address=address, logging_level=logging.WARNING)


def check_resources(
    cpus_per_run: int, gpus_per_run: float, retries: int, max_concurrent: int | None
) -> None:
    """``ValueError`` naming the first out-of-range sweep resource setting."""
    for name, value, minimum in (("cpus_per_run", cpus_per_run, 1),
                                 ("gpus_per_run", gpus_per_run, 0),
                                 ("retries", retries, 0),
                                 ("max_concurrent", max_concurrent, 1)):  # fmt: skip
        if value is not None and value < minimum:
            raise ValueError(f"{name} must be >= {minimum}, got {value}")


class _Driver:
    """Submits the runs, retries failures, shows progress and cancels on a signal."""

    def __init__(self, ray: Any, runs: Sequence[SweepRun], cpus_per_run: int,
                 gpus_per_run: float, retries: int, max_concurrent: int | None,
                 description: str) -> None:  # fmt: skip
        self.ray = ray
        self.task = ray.remote(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=0)(
            execute_run
        )
        self.cpus_per_run, self.retries = cpus_per_run, retries
        self.limit = max_concurrent or len(runs)
        self.outcome = SweepOutcome()
        self.queue: deque[tuple[SweepRun, int]] = deque()  # (run, attempt)
        for run in runs:
            if run_state(run.run_dir) is RunState.COMPLETED:
                self.outcome.skipped.append(run.run_dir)
            else:
                self.queue.append((run, 1))
        self.in_flight: dict[Any, tuple[SweepRun, int]] = {}  # ObjectRef -> (run, attempt)
        self.bar = tqdm(total=len(runs), initial=len(self.outcome.skipped), unit="run",
                        desc=description, dynamic_ncols=True)  # fmt: skip
        self.shown: dict[str, int] = {}

    def run(self, stop: _StopRequest) -> SweepOutcome:
        try:
            while (self.queue or self.in_flight) and stop.signal_number is None:
                while self.queue and len(self.in_flight) < self.limit:
                    run, attempt = self.queue.popleft()
                    reference = self.task.remote(str(run.run_dir), config_to_dict(run.config),
                                                 self.cpus_per_run, attempt)  # fmt: skip
                    self.in_flight[reference] = (run, attempt)
                self.show()
                ready, _ = self.ray.wait(list(self.in_flight), num_returns=1, timeout=POLL_S)
                for reference in ready:
                    self.finish(reference, cancelled=False)
            if stop.signal_number is not None:
                self.cancel(stop.signal_number)
        finally:
            self.show()
            self.bar.close()
        return self.outcome

    def show(self) -> None:
        """Update the bar's counts: running (a worker holds the run), failed, pending."""
        running = sum((run.run_dir / RUNNING_FILE).is_file() for run, _ in self.in_flight.values())
        counts = {"running": running, "failed": len(self.outcome.failed),
                  "pending": len(self.queue) + len(self.in_flight) - running}  # fmt: skip
        if counts != self.shown:
            self.shown = counts
            self.bar.set_postfix(counts)

    def finish(self, reference: Any, cancelled: bool) -> None:
        """Record how the task ended; requeue it while attempts are left."""
        run, attempt = self.in_flight.pop(reference)
        try:
            report = self.ray.get(reference)
        except self.ray.exceptions.TaskCancelledError:
            report = {"status": "interrupted"}  # cancelled before it started
        except self.ray.exceptions.RayError as error:
            if cancelled:
                report = {"status": "interrupted"}
            elif attempt <= self.retries:
                self.queue.appendleft((run, attempt + 1))
                return
            else:
                self.fail(run, attempt, _error_text(error))
                return
        if report["status"] == "completed":
            if not (run.run_dir / SUMMARY_FILE).is_file():
                self.bar.write(f"{run.run_dir} completed on {report['host']} but its files are "
                               "not visible here: is the results directory shared?")  # fmt: skip
            self.outcome.completed.append(run.run_dir)
            self.bar.update(1)
        elif report["status"] == "in_use":
            self.outcome.in_use.append(run.run_dir)
            self.bar.write(f"skipped: {report['error']}")
        elif not cancelled and attempt <= self.retries:  # a signal from outside the sweep
            self.queue.appendleft((run, attempt + 1))
        else:
            self.outcome.interrupted.append(run.run_dir)

    def fail(self, run: SweepRun, attempts: int, message: str) -> None:
        self.outcome.failed[run.run_dir] = message
        run.run_dir.mkdir(parents=True, exist_ok=True)
        (run.run_dir / RUNNING_FILE).unlink(missing_ok=True)  # left by a crashed worker
        write_json(run.run_dir / ERROR_FILE, {"error": message, "attempts": attempts})
        self.bar.write(f"failed after {attempts} attempts: {run.run_dir}: {message}")

    def cancel(self, signal_number: int) -> None:
        """Cancel the tasks (Ray raises SIGINT in each worker) and wait for their checkpoints."""
        self.outcome.signal_number = signal_number
        self.bar.write(f"signal {signal_number}: stopping {len(self.in_flight)} runs "
                       "(they save checkpoints)")  # fmt: skip
        for reference in self.in_flight:
            self.ray.cancel(reference, force=False)
        deadline = time.monotonic() + CANCEL_GRACE_S
        while self.in_flight and time.monotonic() < deadline:
            ready, _ = self.ray.wait(list(self.in_flight), num_returns=len(self.in_flight),
                                     timeout=POLL_S)  # fmt: skip
            for reference in ready:
                self.finish(reference, cancelled=True)
        self.outcome.interrupted.extend(run.run_dir for run, _ in self.in_flight.values())
        self.outcome.interrupted.extend(run.run_dir for run, _ in self.queue)


def run_sweep(
    runs: Sequence[SweepRun],
    cpus_per_run: int = 1,
    gpus_per_run: float = 0.0,
    retries: int = 1,
    max_concurrent: int | None = None,
    description: str = "sweep",
) -> SweepOutcome:
    """Execute the unfinished ``runs`` on the connected Ray; finished ones are skipped.

    At most ``max_concurrent`` tasks are submitted at a time (``None``: all; Ray queues
    what the cluster's resources cannot hold). Progress goes to a tqdm bar on stderr.
    The first SIGINT/SIGTERM cancels the tasks gracefully (up to ``CANCEL_GRACE_S``
    for their checkpoints), a second one raises ``KeyboardInterrupt``.
    """
    check_resources(cpus_per_run, gpus_per_run, retries, max_concurrent)
    driver = _Driver(import_ray(), runs, cpus_per_run, gpus_per_run, retries, max_concurrent,
                     description)  # fmt: skip
    with _StopRequest() as stop:
        return driver.run(stop)

"""One run of a sweep as a Ray Tune trial: what runs inside the trial's worker.

:func:`run_trial` is the function trainable of each trial of the sweep's Tune experiment
(:mod:`tqc_rl.sweep.driver` builds and runs it; Ray pickles this function by its module
path). It holds its run directory's lock (:func:`tqc_rl.train.rundir.hold_run`; a run
that another process holds fails its trial with :class:`RunLockedError`, its files
untouched), trains or resumes the run in its directory, alone or with the seeds packed
with it (vectorized), and reports every evaluation with ``tune.report``. A run stopped by
a stop request has saved its checkpoint; its trial then waits for Tune to end its worker.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import socket
import time
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

from tqc_rl.sweep.results import ERROR_FILE, RUNNING_FILE, RunState, run_state, write_json
from tqc_rl.train.config import config_from_dict
from tqc_rl.train.loop import resume, train
from tqc_rl.train.rundir import CHECKPOINT_FILE, LOCK_FILE, SUMMARY_FILE, hold_run
from tqc_rl.train.vectorized import resume_vectorized

METRIC = "return_mean"  # what each trial reports per evaluation, with "step" and "return_std"
STOPPED_TRIAL_WAIT_S = 120.0  # how long a trial stopped by a stop request waits for Tune


def trial_members(run: dict[str, Any]) -> list[dict[str, Any]]:
    """The runs (``{"run_dir", "config"}``) one trial trains: its own, then any ``packed``
    seeds that train with it, vectorized (``run_sweep(pack_seeds=S)``)."""
    return [run, *run.get("packed", [])]


def run_trial(spec: dict[str, Any]) -> None:
    """The Tune function trainable of one run: ``spec`` is ``{"run": {"run_dir", "config"}}``.

    Holds the run directory's lock throughout (:class:`RunLockedError`, the directory
    untouched, when another process holds it). A finished run reports its summary and
    returns. Otherwise it resumes from the checkpoint when there is one, or starts
    afresh in an emptied directory, reporting each evaluation (``step``, ``return_mean``,
    ``return_std``); the one at ``total_steps`` is reported once ``summary.json`` is
    written, with ``final_score``, so that a scheduler stopping the trial there (a
    ``SystemExit`` out of ``tune.report``) leaves a finished run. A
    ``sweep_running.json`` marker is held while it trains. A run that ends other than
    ``completed`` raises.

    The trial's ``multiprocessing`` locks are process-local
    (:func:`_process_local_semaphores`). A run stopped by a stop request (the sweep
    was interrupted) has saved its checkpoint; the trial then waits for Tune to end its
    worker (a ``RuntimeError`` after ``STOPPED_TRIAL_WAIT_S``).

    A spec with ``packed`` seeds (:func:`trial_members`) trains all its runs together
    (:class:`~tqc_rl.train.vectorized.VectorizedTrainer`), holding every lock, and
    reports its first run's evaluations and summary.
    """
    from ray import tune

    members = trial_members(spec["run"])
    directories = [Path(member["run_dir"]) for member in members]
    with _process_local_semaphores(), ExitStack() as locks:
        for directory in directories:
            locks.enter_context(hold_run(directory))
        skipped = all(run_state(d) is RunState.COMPLETED for d in directories)
        if not skipped:
            _train_runs(directories, [member["config"] for member in members], tune.report)
        summary = json.loads((directories[0] / SUMMARY_FILE).read_text())
        _, mean, std = summary["last_evaluation"] or (None, None, None)
        tune.report({"step": summary["env_steps"], METRIC: mean, "return_std": std,
                     "final_score": summary["final_score"], "skipped": skipped})  # fmt: skip


@contextmanager
def _process_local_semaphores() -> Iterator[None]:
    """Create the ``multiprocessing`` locks of the block unnamed (the ``fork`` method's).

    Under the ``spawn`` start method, which torchrl sets, each ``multiprocessing`` lock
    (tqdm's write lock, the replay buffer's shared counters) is a named semaphore in
    ``/dev/shm``, registered with a resource-tracker child process. Ray kills a worker's
    child processes as the worker exits, before Python's finalizers unregister the
    semaphores: the tracker is relaunched with warnings and ``KeyError`` tracebacks, and a
    killed worker leaks them. A trial's locks serve its own process only, so unnamed
    semaphores (removed at creation, gone with the process) need no tracker.
    """
    previous = multiprocessing.get_start_method(allow_none=True)
    multiprocessing.set_start_method("fork", force=True)
    try:
        yield
    finally:
        multiprocessing.set_start_method(previous, force=True)


def _await_worker_end(run_dirs: Sequence[Path]) -> None:
    """Wait for Tune to end this stopped trial's worker; ``RuntimeError`` if it does not."""
    time.sleep(STOPPED_TRIAL_WAIT_S)
    raise RuntimeError(f"{', '.join(map(str, run_dirs))}: stopped by a stop request, "
                       f"but Tune did not end the trial")  # fmt: skip


def _empty_run_dir(directory: Path) -> None:
    """Remove the leftovers of a start that saved no checkpoint (the lock file stays)."""
    for entry in directory.iterdir():
        if entry.is_dir():
            shutil.rmtree(entry)
        elif entry.name != LOCK_FILE:
            entry.unlink()


def _train_runs(directories: Sequence[Path], configs: Sequence[dict], report: Any) -> None:
    """Train or resume the runs in ``directories`` (their locks held) to the end: one run
    alone, several vectorized.

    A run without a checkpoint starts afresh in its emptied directory (:func:`_empty_run_dir`)
    and a run with one resumes from it. In a pack where only some seeds have a checkpoint
    (a kill between the seeds' first checkpoints) the others start afresh, catch up to that
    step and continue with them (:func:`~tqc_rl.train.vectorized.resume_vectorized`): no
    checkpoint is deleted.
    """
    resumable = [(directory / CHECKPOINT_FILE).is_file() for directory in directories]
    for directory, has_checkpoint in zip(directories, resumable, strict=True):
        if not has_checkpoint:
            _empty_run_dir(directory)
        (directory / ERROR_FILE).unlink(missing_ok=True)
    markers = [directory / RUNNING_FILE for directory in directories]
    for marker in markers:
        write_json(marker, {"host": socket.gethostname(), "pid": os.getpid(),
                            "started": time.time()})  # fmt: skip
    train_configs = [config_from_dict(config) for config in configs]
    total_steps = train_configs[0].total_steps

    def on_evaluation(step: int, mean: float, std: float) -> None:
        if step < total_steps:  # the last one comes with the summary, once it is written
            report({"step": step, METRIC: mean, "return_std": std})

    try:
        if len(directories) > 1:
            results = resume_vectorized(directories, configs=train_configs,
                                        on_evaluation=on_evaluation)  # fmt: skip
        elif resumable[0]:
            results = [resume(directories[0], on_evaluation=on_evaluation)]
        else:
            results = [train(train_configs[0], directories[0], on_evaluation=on_evaluation)]
    finally:
        for marker in markers:
            marker.unlink(missing_ok=True)
    if any(result.status == "interrupted" for result in results):  # by a stop request
        _await_worker_end(directories)
    for result in results:
        if result.status != "completed":
            raise RuntimeError(f"{result.run_dir} stopped {result.status} at step {result.step}")

"""Executing a sweep's runs as Ray Tune trials: resources, retries, restore and interruption.

Ray is an optional extra, imported only when a sweep starts (:func:`import_ray`). The
sweep is one Tune experiment: ``param_space={"run": tune.grid_search([...])}`` holds one
spec per run (its stable run directory and config, from :mod:`tqc_rl.sweep.plan`), and
each trial is :func:`~tqc_rl.sweep.trial.run_trial` (:mod:`tqc_rl.sweep.trial`: what runs
inside a trial), a function trainable declaring ``cpus_per_run`` CPUs and ``gpus_per_run``
GPUs, that trains or resumes the run in its directory and reports every evaluation with
``tune.report``. The run directories stay ours; Tune's experiment folder
(``<results>/<recipe>/tune/<name>``) only holds its bookkeeping. A re-launch of the same
sweep restores that experiment (``Tuner.restore``); ``FailureConfig(max_failures=retries)``
retries a failed trial, which resumes from the run's checkpoint. A trial holds its run
directory's lock (:func:`tqc_rl.train.rundir.hold_run`); a run that another process
holds fails its trial with :class:`RunLockedError`, its files untouched, and is reported
as ``in use``. The first SIGINT or SIGTERM writes a stop request in every unfinished run
directory (each trial's loop checkpoints at its next check and waits), waits for the
training runs' checkpoints and then stops the experiment through Tune (SIGUSR1, Tune's
handler): Tune saves its state and ends the trials' workers, and a re-launch resumes each
run from the step it reached.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from tqc_rl.sweep.plan import SweepRun
from tqc_rl.sweep.results import ERROR_FILE, RUNNING_FILE, RunState, run_state, write_json
from tqc_rl.sweep.trial import run_trial, trial_members
from tqc_rl.train.config import config_to_dict
from tqc_rl.train.rundir import STOP_FILE, RunLockedError, hold_run, write_stop_request
from tqc_rl.train.vectorized import check_vectorizable

RAY_INSTALL_HINT = 'tqc-rl sweep needs Ray Tune: pip install "tqc-rl[ray]" (or "ray[tune]")'
TUNE_DIR = "tune"  # <results>/<recipe>/tune/<experiment name>: Tune's bookkeeping
STALE_LOCK_WAIT_S = 30.0  # how long stopped trials' workers may take to release their runs
STOP_CHECKPOINT_WAIT_S = 120.0  # how long an interrupted sweep waits for its runs' checkpoints


def import_ray() -> Any:
    """The ``ray`` module with Tune, or ``ModuleNotFoundError`` with the install hint."""
    try:
        import ray
        import ray.tune  # noqa: F401
    except ModuleNotFoundError:
        raise ModuleNotFoundError(RAY_INSTALL_HINT) from None
    return ray


def pack_runs(runs: Sequence[SweepRun], pack_seeds: int) -> list[list[SweepRun]]:
    """The trials of a sweep: each run alone (``pack_seeds=1``), or the seeds of each
    variant and environment in order, ``pack_seeds`` to a trial (the last may hold fewer).

    Raises ``ValueError`` when a pack's runs cannot train vectorized
    (:func:`~tqc_rl.train.vectorized.check_vectorizable`).
    """
    if not isinstance(pack_seeds, int) or pack_seeds < 1:
        raise ValueError(f"pack_seeds must be an integer >= 1, got {pack_seeds!r}")
    if pack_seeds == 1:
        return [[run] for run in runs]
    by_variant: dict[tuple[str, str], list[SweepRun]] = {}
    for run in runs:
        by_variant.setdefault((run.variant, run.env_id), []).append(run)
    packs = [
        seeds[start : start + pack_seeds]
        for seeds in by_variant.values()
        for start in range(0, len(seeds), pack_seeds)
    ]
    for pack in packs:
        check_vectorizable([run.config for run in pack])
    return packs


@dataclass
class SweepOutcome:
    """How a launch ended: run directories per final state, the failures' errors, and
    Tune's ``ResultGrid`` (``results.get_dataframe()``: one row per trial)."""

    completed: list[Path] = field(default_factory=list)
    skipped: list[Path] = field(default_factory=list)
    interrupted: list[Path] = field(default_factory=list)
    in_use: list[Path] = field(default_factory=list)
    stopped: list[Path] = field(default_factory=list)  # by a scheduler, without a signal
    failed: dict[Path, str] = field(default_factory=dict)
    signal_number: int | None = None
    results: Any = None


def _root_cause(error: BaseException) -> BaseException:
    """The innermost exception behind a Tune/Ray error (``cause`` or ``__cause__``)."""
    seen = {id(error)}
    while True:
        cause = getattr(error, "cause", None) or error.__cause__
        if cause is None or id(cause) in seen:
            return error
        seen.add(id(cause))
        error = cause


def _error_text(error: BaseException) -> str:
    """``Type: first line of the message`` of a trial's root exception."""
    cause = _root_cause(error)
    lines = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {lines[0]}" if lines else type(cause).__name__


class _StopRequest:
    """The first SIGINT or SIGTERM: a stop request in each of ``run_dirs`` (unfinished ones),
    a wait for the runs training in this launch to checkpoint (:func:`_await_stopped_runs`),
    then SIGUSR1 to stop Tune (its SIGINT handler is off, ``TUNE_DISABLE_SIGINT_HANDLER``),
    which ends the trials' workers; a second signal (also during the wait), or one before
    Tune installed its SIGUSR1 handler, raises ``KeyboardInterrupt``. ``signal_number``:
    the first signal."""

    def __init__(self, run_dirs: Sequence[Path] = ()) -> None:
        self.signal_number: int | None = None
        self.run_dirs = list(run_dirs)
        self._previous: dict[int, Any] = {}
        self._tune_sigint: str | None = None
        self._started = 0.0  # when entered: the launch (older running markers are stale)

    def __enter__(self) -> _StopRequest:
        self._started = time.time()
        self._tune_sigint = os.environ.get("TUNE_DISABLE_SIGINT_HANDLER")
        os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"
        if threading.current_thread() is threading.main_thread():
            self._previous = {
                signum: signal.signal(signum, self._handle)
                for signum in (signal.SIGINT, signal.SIGTERM)
            }
            self._previous[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, signal.SIG_DFL)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signal_number is not None or signal.getsignal(signal.SIGUSR1) == signal.SIG_DFL:
            raise KeyboardInterrupt
        self.signal_number = signum
        requested = [
            run_dir
            for run_dir in self.run_dirs
            if run_dir.is_dir() and run_state(run_dir) is not RunState.COMPLETED
        ]
        for run_dir in requested:
            write_stop_request(run_dir, signum)
        _await_stopped_runs(requested, since=self._started)
        signal.raise_signal(signal.SIGUSR1)

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        if self._tune_sigint is None:
            os.environ.pop("TUNE_DISABLE_SIGINT_HANDLER", None)
        else:
            os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = self._tune_sigint


def _await_stopped_runs(run_dirs: Sequence[Path], since: float) -> None:
    """Wait, up to ``STOP_CHECKPOINT_WAIT_S``, until no run in ``run_dirs`` trains any more: each
    trial's ``sweep_running.json`` marker written at or after ``since`` (this launch's) is
    removed once its loop has seen the stop request and checkpointed, or has ended.

    Without it, Tune could end a trial's worker while its loop is between two stop checks
    (an evaluation), before its checkpoint: the run would go back to its last periodic one.
    """
    deadline = time.monotonic() + STOP_CHECKPOINT_WAIT_S

    def training(run_dir: Path) -> bool:
        try:
            return (run_dir / RUNNING_FILE).stat().st_mtime >= since
        except FileNotFoundError:
            return False

    waiting = [run_dir for run_dir in run_dirs if training(run_dir)]
    if waiting:
        print(f"stopping: waiting up to {STOP_CHECKPOINT_WAIT_S:.0f} s for {len(waiting)} "
              "run(s) to save a checkpoint (a second Ctrl-C aborts)", file=sys.stderr)  # fmt: skip
    while any(training(run_dir) for run_dir in waiting) and time.monotonic() < deadline:
        time.sleep(0.1)


@contextmanager
def _quiet_tune() -> Iterator[None]:
    """Silence Tune's terminal output (the progress bar and the summary replace it).

    Tune's tables and trial tracebacks stay in its experiment folder (each failed
    trial's ``error.txt``) and the summary prints one line per failed run.
    """
    tune_logger = logging.getLogger("ray.tune")
    level = tune_logger.level
    tune_logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        tune_logger.setLevel(level)


def init_ray(address: str | None, num_cpus: int | None) -> None:
    """Join the cluster at ``address``, or start a quiet local Ray with ``num_cpus`` CPUs.

    Worker output is not forwarded (the sweep's own progress bar is the terminal output;
    worker logs stay in Ray's session folder); the local Ray has no dashboard.
    """
    ray = import_ray()
    if address is None:
        ray.init(address="local", num_cpus=num_cpus or os.cpu_count(), include_dashboard=False,
                 log_to_driver=False, logging_level=logging.WARNING)  # fmt: skip
    else:
        ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)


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


def _progress_callback(tune: Any, runs: Sequence[SweepRun], description: str) -> Any:
    """A Tune callback showing a tqdm bar: runs finished, and counts running/failed/pending.

    Tune pickles it with the experiment (the bar is left out) and a restored experiment
    shows it again.
    """

    class Progress(tune.Callback):
        def setup(self, **info: Any) -> None:
            finished = sum(run_state(run.run_dir) is RunState.COMPLETED for run in runs)
            self.bar = tqdm(total=len(runs), initial=finished, unit="run", desc=description,
                            dynamic_ncols=True)  # fmt: skip
            self.shown: dict[str, int] = {}

        def __getstate__(self) -> dict[str, Any]:
            return {}

        def on_step_end(self, iteration: int, trials: list, **info: Any) -> None:
            statuses = [trial.status for trial in trials]
            counts = {"running": statuses.count("RUNNING"), "failed": statuses.count("ERROR"),
                      "pending": statuses.count("PENDING")}  # fmt: skip
            if counts != self.shown:
                self.shown = counts
                self.bar.set_postfix(counts)

        def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            if not trial.last_result.get("skipped"):
                self.bar.update(len(trial_members(trial.config["run"])))

        def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            self.bar.write(f"gave up after {trial.num_failures} attempts: "
                           f"{trial.config['run']['run_dir']}")  # fmt: skip

        def on_experiment_end(self, trials: list, **info: Any) -> None:
            self.bar.close()

    return Progress()


def release_stale_markers(run_dirs: Sequence[Path]) -> None:
    """Remove the ``sweep_running.json`` and stop requests that ended trials left, once
    their runs are free.

    Tune stops the trials of an interrupted experiment by ending their workers, which
    release the run directories' locks as they exit (a crashed worker too); this waits
    up to ``STALE_LOCK_WAIT_S`` for that, and leaves the marker of a run still held.
    """
    stale = [path for path in run_dirs
             if (path / RUNNING_FILE).is_file() or (path / STOP_FILE).is_file()]  # fmt: skip
    deadline = time.monotonic() + STALE_LOCK_WAIT_S
    while stale:
        try:
            with hold_run(stale[0]):
                (stale[0] / RUNNING_FILE).unlink(missing_ok=True)
                (stale[0] / STOP_FILE).unlink(missing_ok=True)
            stale.pop(0)
        except RunLockedError:
            if time.monotonic() > deadline:
                return
            time.sleep(0.2)


def _outcome(
    runs: Sequence[SweepRun],
    before: dict[Path, RunState],
    grid: Any,
    retries: int,
    signal_number: int | None,
) -> SweepOutcome:
    """Sort the runs by how this launch left them; write ``sweep_error.json`` of failures."""
    errors = {
        Path(member["run_dir"]): result.error
        for result in grid
        for member in trial_members(result.config["run"])
    }
    outcome = SweepOutcome(results=grid)
    for run in runs:
        error = errors.get(run.run_dir.resolve())
        if before[run.run_dir] is RunState.COMPLETED:
            outcome.skipped.append(run.run_dir)
        elif run_state(run.run_dir) is RunState.COMPLETED:
            outcome.completed.append(run.run_dir)
        elif error is not None and isinstance(_root_cause(error), RunLockedError):
            outcome.in_use.append(run.run_dir)
        elif error is not None:
            message = _error_text(error)
            outcome.failed[run.run_dir] = message
            write_json(run.run_dir / ERROR_FILE, {"error": message, "attempts": retries + 1})
        elif signal_number is None:
            outcome.stopped.append(run.run_dir)
        else:
            outcome.interrupted.append(run.run_dir)
    outcome.signal_number = signal_number
    return outcome


def _trial_spec(pack: Sequence[SweepRun]) -> dict[str, Any]:
    """A trial's ``run`` spec: its first run, and the other seeds of its pack."""
    first, *others = [
        {"run_dir": str(run.run_dir.resolve()), "config": config_to_dict(run.config)}
        for run in pack
    ]
    return {**first, "packed": others} if others else first


def trial_dirname(trial: Any) -> str:
    """A trial's folder in Tune's experiment: its run's ``<variant>_<env id>_seed<k>``."""
    return "_".join(Path(trial.config["run"]["run_dir"]).parts[-3:])


def experiment_name(runs: Sequence[SweepRun], settings: dict[str, Any]) -> str:
    """A name that is the same for the same runs and settings: a re-launch restores it."""
    text = json.dumps([[str(run.run_dir), config_to_dict(run.config)] for run in runs] +
                      [settings], sort_keys=True, default=str)  # fmt: skip
    return "sweep-" + hashlib.sha256(text.encode()).hexdigest()[:12]


def run_sweep(
    runs: Sequence[SweepRun],
    directory: str | Path,
    cpus_per_run: int = 1,
    gpus_per_run: float = 0.0,
    retries: int = 1,
    max_concurrent: int | None = None,
    description: str = "sweep",
    tune_config: Any = None,
    pack_seeds: int = 1,
) -> SweepOutcome:
    """Execute the unfinished ``runs`` as one Tune experiment stored in ``directory/tune``.

    Finished runs are skipped (their trials report their summary). At most
    ``max_concurrent`` trials run at a time (``None``: as many as the resources hold).
    ``tune_config`` is a ``ray.tune.TuneConfig`` (a scheduler, a search algorithm over
    ``{"run": grid_search([...])}``, ...); ``max_concurrent`` fills its
    ``max_concurrent_trials`` when it has none. ``pack_seeds`` > 1 trains that many seeds
    of a variant per trial, vectorized (:func:`pack_runs`; ``cpus_per_run`` and
    ``gpus_per_run`` are then per trial). The same runs and settings restore
    Tune's saved experiment. Progress goes to a tqdm bar on stderr. The first
    SIGINT/SIGTERM stops the experiment gracefully (:class:`_StopRequest`: each running
    run checkpoints first), a second one raises ``KeyboardInterrupt``.
    """
    check_resources(cpus_per_run, gpus_per_run, retries, max_concurrent)
    import_ray()
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # Tune's new output ignores verbose=0
    from ray import tune

    specs = [_trial_spec(pack) for pack in pack_runs(runs, pack_seeds)]
    settings = {"cpus": cpus_per_run, "gpus": gpus_per_run, "retries": retries,
                "max_concurrent": max_concurrent, "tune_config": repr(tune_config),
                **({"pack_seeds": pack_seeds} if pack_seeds > 1 else {})}  # fmt: skip
    storage = Path(directory).resolve() / TUNE_DIR
    name = experiment_name(runs, settings)
    trainable = tune.with_resources(run_trial, {"cpu": cpus_per_run, "gpu": gpus_per_run})
    param_space = {"run": tune.grid_search(specs)}
    before = {run.run_dir: run_state(run.run_dir) for run in runs}
    if tune.Tuner.can_restore(storage / name):
        tuner = tune.Tuner.restore(str(storage / name), trainable, restart_errored=True,
                                   param_space=param_space)  # fmt: skip
    else:
        config = tune_config or tune.TuneConfig()
        if config.max_concurrent_trials is None:
            config = dataclasses.replace(config, max_concurrent_trials=max_concurrent)
        if config.trial_dirname_creator is None:
            config = dataclasses.replace(config, trial_dirname_creator=trial_dirname)
        run_config = tune.RunConfig(
            name=name,
            storage_path=str(storage),
            failure_config=tune.FailureConfig(max_failures=retries),
            callbacks=[_progress_callback(tune, runs, description)],
            verbose=0,  # with RAY_AIR_NEW_OUTPUT=0: silent
        )
        tuner = tune.Tuner(trainable, param_space=param_space, tune_config=config,
                           run_config=run_config)  # fmt: skip
    with _StopRequest([run.run_dir for run in runs]) as stop, _quiet_tune():
        grid = tuner.fit()
    outcome = _outcome(runs, before, grid, retries, stop.signal_number)
    release_stale_markers([run.run_dir for run in runs])
    return outcome

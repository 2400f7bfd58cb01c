"""The training loop: one env step, then one gradient update, per iteration.

``train(config)`` starts a run in a new run directory, ``resume(run_dir)`` continues one
from its checkpoint; both return a :class:`TrainResult`. :class:`Trainer` holds the
pieces, and the run directory's lock (:func:`~tqc_rl.train.rundir.hold_run`), and its
:meth:`Trainer.run` is the loop.
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.record.loggers import CSVLogger, Logger, TensorboardLogger, WandbLogger
from tqdm import tqdm

from tqc_rl.train.algorithms import EnvSpecs, build_algorithm
from tqc_rl.train.checkpoint import (
    file_sizes,
    load_replay_buffer_state,
    replay_buffer_state,
    rng_state,
    save_checkpoint,
    seed_everything,
    set_rng_state,
    truncate_files,
)
from tqc_rl.train.config import (
    TrainConfig,
    config_to_dict,
    validate_config,
)
from tqc_rl.train.env import (
    TRANSITION_KEYS,
    TransitionStream,
    gym_rng_state,
    make_env,
    set_gym_rng_state,
)
from tqc_rl.train.evaluate import EVAL_SEED_OFFSET, cpu_policy, evaluate_policy
from tqc_rl.train.rundir import (
    CHECKPOINT_FILE,
    EVALUATIONS_FILE,
    METRICS_DIR,
    SUMMARY_FILE,
    hold_run,
    load_run,
    new_run_dir,
    write_config,
)


class TrainingDivergedError(RuntimeError):
    """A loss output became NaN or infinite; the last checkpoint is kept."""


class NonFiniteTransitionError(TrainingDivergedError):
    """The environment returned a NaN or infinite observation or reward; nothing was stored."""


@dataclass
class TrainResult:
    """How a call to :func:`train` or :func:`resume` ended.

    ``status`` is ``"completed"``, ``"interrupted"`` (by ``signal_number``, after
    saving a checkpoint) or ``"paused"`` (``Trainer.run(until=...)`` reached ``until``);
    ``final_score`` is the mean of the last ``eval.final_window``
    evaluations (``None`` before the first one).
    """

    run_dir: Path
    status: str
    step: int
    final_score: float | None
    signal_number: int | None = None


def _make_logger(config: TrainConfig, run_dir: Path) -> Logger:
    backend = config.logging.backend
    if backend == "csv":
        return CSVLogger(exp_name=METRICS_DIR, log_dir=str(run_dir))
    if backend == "tensorboard":
        return TensorboardLogger(exp_name=METRICS_DIR, log_dir=str(run_dir))
    # The run's resolved config is the W&B run config. torchrl would also write the
    # installed packages under the config key "env", over the config's own "env" section;
    # W&B records the Python environment itself.
    return WandbLogger(
        exp_name=f"{config.recipe}-{run_dir.name}",
        save_dir=str(run_dir),
        project=config.logging.wandb_project,
        log_env_packages=False,
        config=config_to_dict(config),
    )


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")


class Trainer:
    """The components of one run and the loop that trains them.

    Construction sets torch's CPU thread count when ``config.num_threads`` is not 0,
    seeds the torch, numpy and Python generators with ``config.seed``, builds the
    training and evaluation environments (the evaluation env is seeded with
    ``seed + EVAL_SEED_OFFSET``), the algorithm from the registry, the replay buffer on
    ``config.device`` and the logger. Bad config values raise ``ValueError`` before
    anything is written to ``run_dir``; ``None`` creates a new one (:func:`new_run_dir`)
    once the pieces are built. The run directory's lock is held until :meth:`close`
    (:class:`RunLockedError` when another process holds it). ``on_evaluation(step, mean,
    std)`` is called after each evaluation.
    """

    def __init__(
        self,
        config: TrainConfig,
        run_dir: Path | None = None,
        *,
        on_evaluation: Callable[[int, float, float], None] | None = None,
    ) -> None:
        validate_config(config)
        self.config = config
        self.on_evaluation = on_evaluation
        self.device = torch.device(config.device)
        if config.num_threads:
            torch.set_num_threads(config.num_threads)
        seed_everything(config.seed)
        self.env = make_env(config.env.id, seed=config.seed)
        self.eval_env = make_env(config.env.id, seed=config.seed + EVAL_SEED_OFFSET)
        specs = EnvSpecs(
            observation_dim=self.env.observation_spec["observation"].shape[-1],
            action_spec=self.env.action_spec,
        )
        self.algorithm = build_algorithm(config, specs)
        self.act = cpu_policy(self.algorithm.policy, self.device)
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(config.replay.capacity, device=self.device),
            batch_size=config.replay.batch_size,
        )
        self.stream = TransitionStream(self.env)
        self.step = 0
        self.evaluations: list[tuple[int, float, float]] = []
        self.wall_time = 0.0
        self.checkpoint_step: int | None = None
        self.non_finite_resets = 0  # episodes reset on a non-finite transition (env.non_finite)
        self._metric_sums: TensorDictBase | None = None
        self._metric_count = 0
        # First env step whose update gave a non-finite output (-1: none), kept on the
        # training device so that the per-step check needs no host synchronisation.
        self._non_finite_step = torch.tensor(-1, device=self.device)
        self._stop_signal: int | None = None
        self.run_dir = new_run_dir(config) if run_dir is None else Path(run_dir)
        self._lock = ExitStack()
        self._lock.enter_context(hold_run(self.run_dir))
        try:
            self.logger = _make_logger(config, self.run_dir)
        except BaseException:
            self._lock.close()
            raise
        self._rate_mark = (time.perf_counter(), 0, 0)  # (time, step, updates)
        self._clock = time.perf_counter()  # wall_time counts up to here

    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / CHECKPOINT_FILE

    @property
    def updates(self) -> int:
        """Gradient updates applied so far."""
        return max(0, self.step - self.config.learning_starts + 1)

    # ------------------------------------------------------------------ the loop
    def run(self, until: int | None = None) -> TrainResult:
        """Train until env step ``until`` (default: ``total_steps``) or a signal.

        SIGINT and SIGTERM finish the current iteration, save a checkpoint and return
        with ``status="interrupted"``. Raises :class:`TrainingDivergedError` on a
        non-finite loss output, and :class:`NonFiniteTransitionError` on a non-finite
        observation or reward with ``env.non_finite="stop"``, without saving.
        """
        config = self.config
        end = config.total_steps if until is None else min(until, config.total_steps)
        previous_handlers = self._install_signal_handlers()
        bar = tqdm(
            total=config.total_steps,
            initial=self.step,
            unit="step",
            dynamic_ncols=True,
            disable=not config.logging.progress_bar,
        )
        self._rate_mark = (time.perf_counter(), self.step, self.updates)
        self._clock = time.perf_counter()
        try:
            while self.step < end and self._stop_signal is None:
                self._iterate(bar)
        finally:
            self._advance_wall_time()
            bar.close()
            for signum, handler in previous_handlers.items():
                signal.signal(signum, handler)
        if self._stop_signal is not None:
            self.save_checkpoint()
            return self._result("interrupted")
        if self.step >= config.total_steps:
            self.save_checkpoint()
            self._write_summary()
            return self._result("completed")
        self._raise_if_diverged()
        return self._result("paused")

    def _iterate(self, bar: tqdm) -> None:
        """One env step, one gradient update (after ``learning_starts``), and bookkeeping."""
        config = self.config
        if self.step < config.random_steps:
            action = self.env.action_spec.rand()
        else:
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                action = self.act(self.stream.current.clone(False))["action"]
        transition = self.stream.step(action)
        if not self._is_finite(transition):
            return
        self.buffer.add(transition.select(*TRANSITION_KEYS))
        self.step += 1
        bar.update(1)
        if transition["next", "done"].any():
            self.logger.log_scalar(
                "train/episode_return", transition["next", "episode_reward"].item(), self.step
            )
            self.logger.log_scalar(
                "train/episode_length", transition["next", "step_count"].item(), self.step
            )
        if self.step >= config.learning_starts:
            outputs = self.algorithm.updater.step(self.buffer.sample())
            self._track_non_finite(outputs)
            self._metric_sums = (
                outputs if self._metric_sums is None else self._metric_sums + outputs
            )
            self._metric_count += 1
        if self.step % config.logging.interval == 0:
            self._log_training(bar)
        if self.step % config.eval.interval == 0:
            self._evaluate(bar)
        if self.step % config.checkpoint.interval == 0:
            self.save_checkpoint()

    def _is_finite(self, transition: TensorDictBase) -> bool:
        """Whether the step's observation and reward are finite (CPU tensors: no device sync).

        When not, raise :class:`NonFiniteTransitionError` (``env.non_finite="stop"``) or
        reset the episode and count it (``"reset"``); the transition is not stored.
        """
        observation, reward = transition["next", "observation"], transition["next", "reward"]
        if torch.cat([observation.flatten(), reward.flatten()]).isfinite().all():
            return True
        key = "reward" if observation.isfinite().all() else "observation"
        if self.config.env.non_finite == "stop":
            raise NonFiniteTransitionError(
                f"non-finite {key} from {self.config.env.id} at env step {self.step + 1}; "
                f"stopped before storing it, {self._last_checkpoint()}"
            )
        self.non_finite_resets += 1
        self.logger.log_scalar("train/non_finite_resets", self.non_finite_resets, self.step)
        self.stream.restart()
        return False

    def _last_checkpoint(self) -> str:
        """Where the last good checkpoint is, for error messages."""
        step = self.checkpoint_step
        if step is None:
            return "no checkpoint had been saved yet"
        return f"the last good checkpoint is {self.checkpoint_path} (env step {step})"

    def _advance_wall_time(self) -> None:
        """Add the time since the last call (or since :meth:`run` started) to ``wall_time``."""
        now = time.perf_counter()
        self.wall_time += now - self._clock
        self._clock = now

    def _track_non_finite(self, outputs: TensorDictBase) -> None:
        """Remember the first step with a non-finite loss output (no host sync)."""
        finite = torch.stack([value.isfinite().all() for value in outputs.values(True, True)])
        first = (self._non_finite_step < 0) & ~finite.all()
        self._non_finite_step = torch.where(first, self.step, self._non_finite_step)

    def _raise_if_diverged(self) -> None:
        """Stop on a non-finite loss output since the last log, before anything is written.

        Called before every log, evaluation and checkpoint, so a diverged run never
        overwrites the last good checkpoint. The metric named is one whose sum since the
        last log is non-finite (a non-finite term keeps the sum non-finite).
        """
        step = int(self._non_finite_step)
        if step < 0:
            return
        name = next(key for key, value in self._metric_sums.items(True, True)
                    if not value.isfinite().all())  # fmt: skip
        name = "/".join(name) if isinstance(name, tuple) else name
        raise TrainingDivergedError(
            f"non-finite {name} at env step {step}; stopped, {self._last_checkpoint()}"
        )

    def _log_training(self, bar: tqdm) -> None:
        """Log the loss outputs averaged since the last log, and the throughput."""
        self._raise_if_diverged()
        if self._metric_count:
            means = self._metric_sums / self._metric_count
            for key, value in means.items(True, True):
                name = "/".join(key) if isinstance(key, tuple) else key
                values = value.flatten().tolist()
                if len(values) == 1:
                    self.logger.log_scalar(f"train/{name}", values[0], self.step)
                else:
                    for index, item in enumerate(values):
                        self.logger.log_scalar(f"train/{name}/{index}", item, self.step)
            self._metric_sums, self._metric_count = None, 0
        now = time.perf_counter()
        then, step, updates = self._rate_mark
        elapsed = max(now - then, 1e-9)
        steps_per_s = (self.step - step) / elapsed
        updates_per_s = (self.updates - updates) / elapsed
        self._rate_mark = (now, self.step, self.updates)
        self.logger.log_scalar("time/env_steps_per_s", steps_per_s, self.step)
        self.logger.log_scalar("time/updates_per_s", updates_per_s, self.step)
        last_eval = f"{self.evaluations[-1][1]:.1f}" if self.evaluations else "-"
        bar.set_postfix(steps_s=f"{steps_per_s:.1f}", updates_s=f"{updates_per_s:.1f}",
                        eval=last_eval, refresh=False)  # fmt: skip

    def _evaluate(self, bar: tqdm) -> None:
        self._raise_if_diverged()
        returns = evaluate_policy(
            self.eval_env, self.algorithm.policy, self.config.eval.episodes, self.device
        )
        mean, std = returns.mean().item(), returns.std(unbiased=False).item()
        self.evaluations.append((self.step, mean, std))
        if self.on_evaluation is not None:
            self.on_evaluation(self.step, mean, std)
        self.logger.log_scalar("eval/return_mean", mean, self.step)
        self.logger.log_scalar("eval/return_std", std, self.step)
        with open(self.run_dir / EVALUATIONS_FILE, "a") as file:
            file.write(f"{self.step},{mean!r},{std!r}\n")
        bar.set_postfix(eval=f"{mean:.1f}", refresh=False)

    def _install_signal_handlers(self) -> dict[int, Any]:
        if threading.current_thread() is not threading.main_thread():
            return {}

        def request_stop(signum: int, frame: Any) -> None:
            self._stop_signal = signum

        return {
            signum: signal.signal(signum, request_stop)
            for signum in (signal.SIGINT, signal.SIGTERM)
        }

    # ------------------------------------------------------------- state & files
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit for bit (plain containers and tensors)."""
        metrics_dir = self.run_dir / METRICS_DIR
        logs_truncatable = self.config.logging.backend == "csv" and metrics_dir.is_dir()
        return {
            "config": config_to_dict(self.config),
            "step": self.step,
            "algorithm": self.algorithm.updater.state_dict(),
            "replay_buffer": replay_buffer_state(self.buffer),
            "stream": self.stream.state_dict(),
            "eval_env_rng": gym_rng_state(self.eval_env),
            "rng": rng_state(),
            "logger_files": file_sizes(metrics_dir) if logs_truncatable else {},
            "metric_sums": None if self._metric_sums is None else self._metric_sums.to_dict(),
            "metric_count": self._metric_count,
            "evaluations": [list(item) for item in self.evaluations],
            "wall_time": self.wall_time,
            "non_finite_resets": self.non_finite_resets,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; log files are cut back to their checkpointed size."""
        self.algorithm.updater.load_state_dict(state["algorithm"])
        load_replay_buffer_state(self.buffer, state["replay_buffer"])
        self.stream.load_state_dict(state["stream"])
        set_gym_rng_state(self.eval_env, state["eval_env_rng"])
        if self.config.logging.backend == "csv":
            truncate_files(self.run_dir / METRICS_DIR, state["logger_files"])
        self.step = self.checkpoint_step = state["step"]
        sums = state["metric_sums"]
        self._metric_sums = None if sums is None else TensorDict(sums, []).to(self.device)
        self._metric_count = state["metric_count"]
        self.evaluations = [(int(s), float(m), float(d)) for s, m, d in state["evaluations"]]
        lines = "".join(f"{s},{m!r},{d!r}\n" for s, m, d in self.evaluations)
        (self.run_dir / EVALUATIONS_FILE).write_text(lines)
        self.wall_time = state["wall_time"]
        self.non_finite_resets = state["non_finite_resets"]
        set_rng_state(state["rng"])

    def save_checkpoint(self) -> None:
        self._raise_if_diverged()
        self._advance_wall_time()
        save_checkpoint(self.checkpoint_path, self.state_dict())
        self.checkpoint_step = self.step

    def final_score(self) -> float | None:
        """Mean return of the last ``eval.final_window`` evaluations (paper protocol)."""
        window = self.evaluations[-self.config.eval.final_window :]
        return math.fsum(mean for _, mean, _ in window) / len(window) if window else None

    def _write_summary(self) -> None:
        window = self.evaluations[-self.config.eval.final_window :]
        _write_json(
            self.run_dir / SUMMARY_FILE,
            {
                "recipe": self.config.recipe,
                "env_id": self.config.env.id,
                "seed": self.config.seed,
                "env_steps": self.step,
                "final_score": self.final_score(),
                "final_score_evaluations": len(window),
                "evaluations": len(self.evaluations),
                "last_evaluation": list(self.evaluations[-1]) if self.evaluations else None,
                "wall_time_s": self.wall_time,
                "non_finite_resets": self.non_finite_resets,
                "config": config_to_dict(self.config),
            },
        )

    def _result(self, status: str) -> TrainResult:
        return TrainResult(self.run_dir, status, self.step, self.final_score(), self._stop_signal)

    def close(self) -> None:
        """Close the environments and release the run directory."""
        self.env.close()
        self.eval_env.close()
        self._lock.close()


def train(
    config: TrainConfig,
    run_dir: str | Path | None = None,
    *,
    on_evaluation: Callable[[int, float, float], None] | None = None,
) -> TrainResult:
    """Start a run of ``config`` in ``run_dir`` (default: :func:`new_run_dir`).

    ``on_evaluation(step, mean, std)`` is called after each evaluation. Raises
    :class:`RunLockedError` when another process holds ``run_dir``.
    """
    validate_config(config)
    trainer = Trainer(config, run_dir, on_evaluation=on_evaluation)
    try:
        write_config(trainer.run_dir, config)
        return trainer.run()
    finally:
        trainer.close()


def resume(
    run_dir: str | Path,
    overrides: Sequence[str] = (),
    *,
    on_evaluation: Callable[[int, float, float], None] | None = None,
) -> TrainResult:
    """Continue the run in ``run_dir`` from its checkpoint (see :func:`load_run`).

    ``on_evaluation(step, mean, std)`` is called after each evaluation. Raises
    :class:`RunLockedError`, before changing anything, when another process holds
    ``run_dir``.
    """
    config, state = load_run(run_dir, overrides)
    trainer = Trainer(config, Path(run_dir), on_evaluation=on_evaluation)
    try:
        trainer.load_state_dict(state)
        write_config(trainer.run_dir, config)
        return trainer.run()
    finally:
        trainer.close()

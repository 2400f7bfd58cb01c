"""A run's records besides its model: the logger, loss means, evaluations and summary.

:class:`RunRecord` writes ``metrics/`` (the logger), ``evaluations.csv`` and the
``summary.json`` data; its :meth:`RunRecord.state_dict` is the checkpoint's part of it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.record.loggers import CSVLogger, Logger, TensorboardLogger, WandbLogger

from tqc_rl.train.config import TrainConfig, config_to_dict


def file_sizes(root: str | Path) -> dict[str, int]:
    """Byte size of every file under ``root`` (relative paths): a log's position."""
    root = Path(root)
    return {
        str(path.relative_to(root)): path.stat().st_size
        for path in sorted(root.rglob("*"))
        if path.is_file()
    }


def truncate_files(root: str | Path, sizes: dict[str, int]) -> None:
    """Cut files under ``root`` back to ``sizes`` and delete files not listed there."""
    root = Path(root)
    for path in root.rglob("*"):
        if not path.is_file():
            continue
        size = sizes.get(str(path.relative_to(root)))
        if size is None:
            path.unlink()
        elif path.stat().st_size != size:
            with open(path, "r+b") as file:
                file.truncate(size)


def make_logger(config: TrainConfig, run_dir: Path, name: str) -> Logger:
    """The TorchRL logger of ``config.logging.backend``, writing to ``run_dir / name``."""
    backend = config.logging.backend
    if backend == "csv":
        return CSVLogger(exp_name=name, log_dir=str(run_dir))
    if backend == "tensorboard":
        return TensorboardLogger(exp_name=name, log_dir=str(run_dir))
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


def _evaluation_line(row: tuple[float, ...]) -> str:
    """An ``evaluations.csv`` line: the step, then the other values as ``repr`` (exact)."""
    return ",".join([str(row[0]), *map(repr, row[1:])]) + "\n"


def _metric_name(key: str | tuple[str, ...]) -> str:
    return "/".join(key) if isinstance(key, tuple) else key


class RunRecord:
    """What a run records besides its model, and the files it writes.

    The logger (:func:`make_logger`, in ``run_dir / metrics_dir``), the loss outputs summed
    on the device since the last log and the first env step with a non-finite one, the
    evaluations (appended to ``run_dir / evaluations_file`` as ``step,mean,std`` rows,
    ``step,mean,std,success_rate`` on a goal env, then passed to
    ``on_evaluation(step, mean, std)``), the throughput, the wall time and
    the count of episodes reset on a non-finite transition. :meth:`state_dict` is the
    checkpoint's part of it; :meth:`load_state_dict` also cuts CSV logs back to their
    checkpointed size and rewrites the evaluations file, so nothing is recorded twice.
    """

    def __init__(
        self,
        config: TrainConfig,
        run_dir: Path,
        metrics_dir: str,
        evaluations_file: str,
        on_evaluation: Callable[[int, float, float], None] | None = None,
    ) -> None:
        self.config = config
        self.logger = make_logger(config, run_dir, metrics_dir)
        self.metrics_dir = run_dir / metrics_dir
        self.evaluations_file = run_dir / evaluations_file
        self.on_evaluation = on_evaluation
        # (step, mean return, std return) or, on a goal env, (..., success rate)
        self.evaluations: list[tuple[float, ...]] = []
        self.wall_time = 0.0
        self.non_finite_resets = 0
        self._metric_sums: TensorDictBase | None = None
        self._metric_count = 0
        # First env step whose update gave a non-finite output (-1: none), kept on the
        # training device so that the per-step check needs no host synchronisation.
        self._non_finite_step = torch.tensor(-1, device=config.device)
        self.rates = (0.0, 0.0)  # (env steps/s, updates/s) at the last log
        self.start_clock(0, 0)

    def start_clock(self, step: int, updates: int) -> None:
        """Count wall time and throughput from now, at ``step`` after ``updates`` updates."""
        self._clock = time.perf_counter()  # wall_time counts up to here
        self._rate_mark = (self._clock, step, updates)

    def advance_wall_time(self) -> None:
        """Add the time since the last call (or :meth:`start_clock`) to ``wall_time``."""
        now = time.perf_counter()
        self.wall_time += now - self._clock
        self._clock = now

    def log_episodes(self, batch: TensorDictBase, step: int) -> None:
        """Log the return and length of each episode that ends in ``batch`` (``[]`` or
        ``[E]`` transitions, CPU)."""
        done = batch["next", "done"].reshape(-1)
        if not done.any():
            return
        returns = batch["next", "episode_reward"].reshape(-1)[done].tolist()
        lengths = batch["next", "step_count"].reshape(-1)[done].tolist()
        for episode_return, length in zip(returns, lengths):
            self.logger.log_scalar("train/episode_return", episode_return, step)
            self.logger.log_scalar("train/episode_length", length, step)

    def count_non_finite_reset(self, step: int) -> None:
        self.non_finite_resets += 1
        self.logger.log_scalar("train/non_finite_resets", self.non_finite_resets, step)

    def add_metrics(self, step: int, outputs: TensorDictBase) -> None:
        """Add one update's loss outputs to the sums; note a non-finite one (no host sync).

        A few operations whatever the number of outputs: one ``isfinite`` over them all,
        one foreach add into the sums (a copy of the first outputs since the last log).
        """
        if self._metric_sums is None:
            self._metric_sums = outputs.clone()
            values = list(outputs.values(True, True))
        else:
            keys = list(self._metric_sums.keys(True, True))
            values = [outputs.get(key) for key in keys]
            torch._foreach_add_([self._metric_sums.get(key) for key in keys], values)
        finite = torch.cat([value.reshape(-1) for value in values]).isfinite().all()
        first = (self._non_finite_step < 0) & ~finite
        self._non_finite_step = torch.where(first, step, self._non_finite_step)
        self._metric_count += 1

    def non_finite(self) -> tuple[int, str] | None:
        """``(env step, metric)`` of the first non-finite loss output since the last log.

        The metric named is one whose sum is non-finite (a non-finite term keeps the sum
        non-finite). Reads one device value.
        """
        step = int(self._non_finite_step)
        if step < 0:
            return None
        key = next(key for key, value in self._metric_sums.items(True, True)
                   if not value.isfinite().all())  # fmt: skip
        return step, _metric_name(key)

    def log_metrics(self, step: int, updates: int) -> tuple[float, float]:
        """Log the loss outputs averaged since the last log, and the throughput.

        Returns ``(env steps/s, updates/s)`` since the previous call.
        """
        if self._metric_count:
            means = self._metric_sums / self._metric_count
            for key, value in means.items(True, True):
                name, values = _metric_name(key), value.flatten().tolist()
                if len(values) == 1:
                    self.logger.log_scalar(f"train/{name}", values[0], step)
                else:
                    for index, item in enumerate(values):
                        self.logger.log_scalar(f"train/{name}/{index}", item, step)
            self._metric_sums, self._metric_count = None, 0
        now = time.perf_counter()
        then, last_step, last_updates = self._rate_mark
        elapsed = max(now - then, 1e-9)
        rates = (step - last_step) / elapsed, (updates - last_updates) / elapsed
        self._rate_mark, self.rates = (now, step, updates), rates
        self.logger.log_scalar("time/env_steps_per_s", rates[0], step)
        self.logger.log_scalar("time/updates_per_s", rates[1], step)
        return rates

    def add_evaluation(
        self, step: int, mean: float, std: float, success_rate: float | None = None
    ) -> None:
        """Record an evaluation (``success_rate`` on a goal env): logger, evaluations file,
        then ``on_evaluation``."""
        row = (step, mean, std) if success_rate is None else (step, mean, std, success_rate)
        self.evaluations.append(row)
        self.logger.log_scalar("eval/return_mean", mean, step)
        self.logger.log_scalar("eval/return_std", std, step)
        if success_rate is not None:
            self.logger.log_scalar("eval/success_rate", success_rate, step)
        with open(self.evaluations_file, "a") as file:
            file.write(_evaluation_line(row))
        if self.on_evaluation is not None:
            self.on_evaluation(step, mean, std)

    def final_score(self) -> float | None:
        """Mean return of the last ``eval.final_window`` evaluations (paper protocol)."""
        return self._final_mean(1)

    def final_success_rate(self) -> float | None:
        """Mean success rate of the last ``eval.final_window`` evaluations (a goal env's)."""
        return self._final_mean(3)

    def _final_mean(self, column: int) -> float | None:
        window = [row[column] for row in self.evaluations[-self.config.eval.final_window :]
                  if len(row) > column]  # fmt: skip
        return math.fsum(window) / len(window) if window else None

    def summary(self, step: int, updates: int) -> dict[str, Any]:
        """The run's ``summary.json`` at env step ``step``, after ``updates`` gradient updates."""
        config = self.config
        return {
            "recipe": config.recipe,
            "env_id": config.env.id,
            "seed": config.seed,
            "env_steps": step,
            "gradient_updates": updates,
            "final_score": self.final_score(),
            "final_success_rate": self.final_success_rate(),
            "final_score_evaluations": len(self.evaluations[-config.eval.final_window :]),
            "evaluations": len(self.evaluations),
            "last_evaluation": list(self.evaluations[-1]) if self.evaluations else None,
            "wall_time_s": self.wall_time,
            "non_finite_resets": self.non_finite_resets,
            "config": config_to_dict(config),
        }

    def _logs_truncatable(self) -> bool:
        return self.config.logging.backend == "csv"

    def state_dict(self) -> dict[str, Any]:
        sums = self._metric_sums
        truncatable = self._logs_truncatable() and self.metrics_dir.is_dir()
        return {
            "logger_files": file_sizes(self.metrics_dir) if truncatable else {},
            "metric_sums": None if sums is None else sums.to_dict(),
            "metric_count": self._metric_count,
            "evaluations": [list(item) for item in self.evaluations],
            "wall_time": self.wall_time,
            "non_finite_resets": self.non_finite_resets,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if self._logs_truncatable():
            truncate_files(self.metrics_dir, state["logger_files"])
        sums = state["metric_sums"]
        self._metric_sums = None if sums is None else TensorDict(sums, []).to(self.config.device)
        self._metric_count = state["metric_count"]
        self.evaluations = [(int(row[0]), *map(float, row[1:])) for row in state["evaluations"]]
        self.evaluations_file.write_text("".join(map(_evaluation_line, self.evaluations)))
        self.wall_time = state["wall_time"]
        self.non_finite_resets = state["non_finite_resets"]

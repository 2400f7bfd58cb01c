"""Safe, atomic checkpoint files, the state they capture, and a run's records.

:class:`RunRecord` is a run's logging and bookkeeping (logger, metric means, evaluations,
throughput, summary), :func:`run_state` and :func:`load_run_state` are what a training
checkpoint holds and how it is restored.

A checkpoint is one ``torch.save`` file of plain containers and tensors, read back with
``torch.load(weights_only=True)``: loading never runs code from the file, and a file that
holds anything else is rejected. Writes go to a temporary file in the same folder, are
fsynced, then ``os.replace``-d over the previous checkpoint, so a crash at any moment
leaves either the old or the new checkpoint, both complete.

Beside each checkpoint, ``<name>.sha256`` (``sha256sum`` format) records its SHA-256, and
loading refuses a file whose digest it does not list (bit rot, a partial copy) or that has
none. The record is replaced atomically before the checkpoint, listing the old and the
new digest, and rewritten with the new one only afterwards, so whichever file a crash
leaves in place verifies. :func:`file_digest`, :func:`write_checksums` and
:func:`verify_checksum` apply to any file.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import math
import os
import pickle
import random
import signal
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Protocol

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import ReplayBuffer
from torchrl.envs import TransformedEnv
from torchrl.record.loggers import CSVLogger, Logger, TensorboardLogger, WandbLogger

from tqc_rl.train.config import TrainConfig, config_to_dict
from tqc_rl.train.env import gym_rng_state, load_collector_state, set_gym_rng_state

# /2: the policy acts, and the critics and the replay buffer see actions, in [-1, 1].
# /3: the replay storage is in shard files beside the checkpoint (train/replay_store.py);
# /2, with the filled storage inline, is still read.
CHECKPOINT_FORMAT = "tqc_rl.checkpoint/3"
READABLE_FORMATS = (CHECKPOINT_FORMAT, "tqc_rl.checkpoint/2")
OLD_FORMATS = {
    "tqc_rl.checkpoint/1": "written by an older tqc_rl whose policy and critics act in the "
    "environment's own action bounds; this version acts in [-1, 1] (as the official TQC code "
    "does), so the checkpoint cannot be resumed or evaluated: train the run again"
}


KILL_AT_VARIABLE = "TQC_RL_TEST_KILL_AT"
_kill_passes: Counter[str] = Counter()


def kill_point(name: str) -> None:
    """Test hook: SIGKILL this process on its ``n``-th pass through point ``name``.

    Does nothing unless the environment variable ``TQC_RL_TEST_KILL_AT`` is ``name:n``
    (tests/test_replay_store.py kills runs inside checkpoint writes with it). The points:
    ``shard`` (a shard's temporary file partly written), ``shards-written`` (the new shards
    in place, checkpoint.pt not yet written), ``checkpoint`` (checkpoint.pt's temporary
    file partly written) and ``committed`` (checkpoint.pt in place, old shards not deleted).
    """
    point, _, count = os.environ.get(KILL_AT_VARIABLE, "").partition(":")
    if point == name:
        _kill_passes[name] += 1
        if _kill_passes[name] == int(count or 1):
            os.kill(os.getpid(), signal.SIGKILL)


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, unverified, unsafe or not a tqc_rl checkpoint."""


class CheckpointWriteError(OSError):
    """Writing a checkpoint failed (e.g. a full disk); the previous checkpoint is kept."""


def _fsync_directory(directory: Path) -> None:
    descriptor = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def _write_atomically(
    path: Path,
    write: Callable[[BinaryIO], object],
    before_replace: Callable[[Path], None] = lambda temporary: None,
) -> None:
    """``write`` a temporary file beside ``path``, fsync it and replace ``path`` with it.

    ``before_replace(temporary)`` runs once the temporary file is on disk. The temporary
    file is removed when anything fails.
    """
    temporary = path.with_name(f".{path.name}.tmp")
    try:
        with open(temporary, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        before_replace(temporary)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    _fsync_directory(path.parent)


def file_digest(path: str | Path) -> str:
    """Hex SHA-256 of the file at ``path``."""
    with open(path, "rb") as file:
        return hashlib.file_digest(file, "sha256").hexdigest()


def checksum_path(path: str | Path) -> Path:
    """Where the SHA-256 record of ``path`` is kept: ``<path>.sha256``."""
    path = Path(path)
    return path.with_name(f"{path.name}.sha256")


def recorded_digests(path: str | Path) -> list[str]:
    """The digests ``checksum_path(path)`` accepts for ``path`` (empty when it is missing)."""
    record = checksum_path(path)
    if not record.is_file():
        return []
    return [line.split()[0] for line in record.read_text().splitlines() if line.strip()]


def write_checksums(path: str | Path, digests: Sequence[str]) -> None:
    """Atomically record ``digests`` as the accepted SHA-256 digests of ``path``."""
    path = Path(path)
    text = "".join(f"{digest}  {path.name}\n" for digest in digests)
    _write_atomically(checksum_path(path), lambda file: file.write(text.encode()))


def verify_checksum(path: str | Path) -> None:
    """Raise :class:`CheckpointError` unless ``path``'s SHA-256 is recorded beside it."""
    path = Path(path)
    record = checksum_path(path)
    digests = recorded_digests(path)
    if not digests:
        raise CheckpointError(
            f"cannot verify {path}: its checksum file {record.name} is missing or empty "
            f"(copy it with the file; `sha256sum {path.name} > {record.name}` in its folder "
            "trusts the file as it is)"
        )
    if file_digest(path) not in digests:
        raise CheckpointError(
            f"checksum mismatch: {path} is not the file that was written (its SHA-256 is not "
            f"the one in {record.name}); it was changed or copied partially"
        )


def _os_error(error: BaseException) -> OSError | None:
    """The ``OSError`` behind ``error`` (``torch.save`` raises a ``RuntimeError`` for one)."""
    while error is not None and not isinstance(error, OSError):
        error = error.__cause__ or error.__context__
    return error


@contextlib.contextmanager
def checkpoint_write_errors(path: Path) -> Iterator[None]:
    """Turn an ``OSError`` in the block into :class:`CheckpointWriteError` naming ``path``."""
    try:
        yield
    except BaseException as error:
        cause = _os_error(error)
        if cause is None:
            raise
        reason = cause.strerror or str(cause)
        if cause.errno == errno.ENOSPC:
            reason = "the disk is full (no space left on device)"
        raise CheckpointWriteError(
            f"cannot write checkpoint {path}: {reason}; the previous checkpoint is kept"
        ) from None


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Atomically write ``state`` (plain containers and tensors) to ``path``, with its checksum.

    Raises :class:`CheckpointWriteError` naming ``path`` and the reason when the disk is
    full or another ``OSError`` occurs; the temporary file is removed and the previous
    checkpoint and its checksum stay valid.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    digests: list[str] = []

    def write(file: BinaryIO) -> None:
        torch.save({"format": CHECKPOINT_FORMAT, **state}, file)
        kill_point("checkpoint")  # the temporary file is partly written (not flushed)

    def record(temporary: Path) -> None:
        digests.append(file_digest(temporary))
        write_checksums(path, [*recorded_digests(path), *digests])  # the old file or the new

    with checkpoint_write_errors(path):
        _write_atomically(path, write, record)
    # The record already accepts the new file; dropping the old digest is tidying only.
    with contextlib.suppress(OSError):
        write_checksums(path, digests)


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint written by :func:`save_checkpoint` without executing any code.

    Raises :class:`CheckpointError` when the file is missing, truncated or corrupt, holds
    objects other than tensors and plain containers, or is not a tqc_rl checkpoint, and
    when its SHA-256 is not the one recorded beside it (:func:`verify_checksum`).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    verify_checksum(path)
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as error:
        first_line = str(error).strip().splitlines()[0]
        raise CheckpointError(
            f"refusing to load {path}: it contains objects other than tensors and plain "
            f"containers, which could run code ({first_line})"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError) as error:
        raise CheckpointError(f"corrupt checkpoint {path}: {error}") from None
    if isinstance(state, dict) and state.get("format") in OLD_FORMATS:
        raise CheckpointError(f"{path}: {OLD_FORMATS[state['format']]}")
    if not isinstance(state, dict) or state.get("format") not in READABLE_FORMATS:
        raise CheckpointError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint")
    return state


def rng_state() -> dict[str, Any]:
    """States of the torch (CPU and CUDA), numpy and Python global generators."""
    numpy_state = np.random.get_state(legacy=False)
    numpy_state["state"]["key"] = torch.from_numpy(numpy_state["state"]["key"].astype(np.int64))
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": numpy_state,
        "python": random.getstate(),
    }


def set_rng_state(state: dict[str, Any]) -> None:
    """Inverse of :func:`rng_state`."""
    torch.set_rng_state(state["torch"])
    if state["cuda"]:
        torch.cuda.set_rng_state_all(state["cuda"])
    numpy_state = dict(state["numpy"])
    numpy_state["state"] = {
        **numpy_state["state"],
        "key": numpy_state["state"]["key"].numpy().astype(np.uint32),
    }
    np.random.set_state(numpy_state)
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))


def seed_everything(seed: int) -> None:
    """Seed the torch, numpy and Python global generators."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def replay_buffer_state(buffer: ReplayBuffer) -> dict[str, Any]:
    """``buffer.state_dict()`` with the storage cut to its filled part, inline.

    The replay state of ``tqc_rl.checkpoint/2``, measured by bench/checkpoint_cost.py
    (checkpoints now keep the storage in shard files: train/replay_store.py). The filled
    part is copied: ``torch.save`` of a slice (a view) would write the whole underlying
    storage, capacity included.
    """
    state = buffer.state_dict()
    storage = state["_storage"]
    if storage["initialized"]:
        storage["_storage"] = buffer.storage[: storage["_len"]].clone().to_dict()
    return state


def load_replay_buffer_state(buffer: ReplayBuffer, state: dict[str, Any]) -> None:
    """Inverse of :func:`replay_buffer_state`: pad the storage back to capacity and load."""
    storage = dict(state["_storage"])
    if storage["initialized"]:
        data = TensorDict(storage["_storage"], batch_size=[storage["_len"]])
        missing = buffer.storage.max_size - data.shape[0]
        if missing:
            data = torch.cat([data, data[:1].expand(missing).clone().zero_()])
        storage["_storage"] = data.to(buffer.storage.device).state_dict()
    buffer.load_state_dict({**state, "_storage": storage})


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


def _metric_name(key: str | tuple[str, ...]) -> str:
    return "/".join(key) if isinstance(key, tuple) else key


class RunRecord:
    """What a run records besides its model, and the files it writes.

    The logger (:func:`make_logger`, in ``run_dir / metrics_dir``), the loss outputs summed
    on the device since the last log and the first env step with a non-finite one, the
    evaluations (appended to ``run_dir / evaluations_file`` as ``step,mean,std`` rows,
    then passed to ``on_evaluation(step, mean, std)``), the throughput, the wall time and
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
        self.evaluations: list[tuple[int, float, float]] = []
        self.wall_time = 0.0
        self.non_finite_resets = 0
        self._metric_sums: TensorDictBase | None = None
        self._metric_count = 0
        # First env step whose update gave a non-finite output (-1: none), kept on the
        # training device so that the per-step check needs no host synchronisation.
        self._non_finite_step = torch.tensor(-1, device=config.device)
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
        """Log the return and length of each episode that ends in ``batch`` (CPU)."""
        done = batch["next", "done"]
        if not done.any():
            return
        done = done.squeeze(-1)
        returns = batch["next", "episode_reward"][done].flatten().tolist()
        lengths = batch["next", "step_count"][done].flatten().tolist()
        for episode_return, length in zip(returns, lengths):
            self.logger.log_scalar("train/episode_return", episode_return, step)
            self.logger.log_scalar("train/episode_length", length, step)

    def count_non_finite_reset(self, step: int) -> None:
        self.non_finite_resets += 1
        self.logger.log_scalar("train/non_finite_resets", self.non_finite_resets, step)

    def add_metrics(self, step: int, outputs: TensorDictBase) -> None:
        """Add one update's loss outputs to the sums; note a non-finite one (no host sync)."""
        finite = torch.stack([value.isfinite().all() for value in outputs.values(True, True)])
        first = (self._non_finite_step < 0) & ~finite.all()
        self._non_finite_step = torch.where(first, step, self._non_finite_step)
        self._metric_sums = outputs if self._metric_sums is None else self._metric_sums + outputs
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
        self._rate_mark = (now, step, updates)
        self.logger.log_scalar("time/env_steps_per_s", rates[0], step)
        self.logger.log_scalar("time/updates_per_s", rates[1], step)
        return rates

    def add_evaluation(self, step: int, mean: float, std: float) -> None:
        """Record an evaluation: logger, evaluations file, then ``on_evaluation``."""
        self.evaluations.append((step, mean, std))
        self.logger.log_scalar("eval/return_mean", mean, step)
        self.logger.log_scalar("eval/return_std", std, step)
        with open(self.evaluations_file, "a") as file:
            file.write(f"{step},{mean!r},{std!r}\n")
        if self.on_evaluation is not None:
            self.on_evaluation(step, mean, std)

    def final_score(self) -> float | None:
        """Mean return of the last ``eval.final_window`` evaluations (paper protocol)."""
        window = self.evaluations[-self.config.eval.final_window :]
        return math.fsum(mean for _, mean, _ in window) / len(window) if window else None

    def summary(self, step: int) -> dict[str, Any]:
        """The run's ``summary.json`` at env step ``step``."""
        config = self.config
        return {
            "recipe": config.recipe,
            "env_id": config.env.id,
            "seed": config.seed,
            "env_steps": step,
            "final_score": self.final_score(),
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
        self.evaluations = [(int(s), float(m), float(d)) for s, m, d in state["evaluations"]]
        lines = "".join(f"{s},{m!r},{d!r}\n" for s, m, d in self.evaluations)
        self.evaluations_file.write_text(lines)
        self.wall_time = state["wall_time"]
        self.non_finite_resets = state["non_finite_resets"]


class ReplayCheckpointer(Protocol):
    """What saves a replay buffer into a checkpoint and restores it
    (:class:`~tqc_rl.train.replay_store.ReplayShards`)."""

    def state_dict(self, buffer: ReplayBuffer) -> dict[str, Any]: ...

    def load_state_dict(self, buffer: ReplayBuffer, state: dict[str, Any]) -> None: ...


@dataclass
class RunParts:
    """The pieces of a run whose state its checkpoint holds, besides the step.

    ``updater`` has ``state_dict`` and ``load_state_dict`` (networks, optimizers, step
    counters); ``replay`` saves ``buffer`` (shard files it writes as a side effect: commit
    them after the checkpoint is written); ``collector``'s ``state_dict`` carries the env's
    episode (:class:`~tqc_rl.train.env.EpisodeReplay`).
    """

    updater: Any
    replay: ReplayCheckpointer
    buffer: ReplayBuffer
    collector: Collector
    eval_env: TransformedEnv
    record: RunRecord


def run_state(step: int, parts: RunParts) -> dict[str, Any]:
    """A training run's checkpoint: everything needed to continue bit for bit."""
    return {
        "config": config_to_dict(parts.record.config),
        "step": step,
        "algorithm": parts.updater.state_dict(),
        "replay_buffer": parts.replay.state_dict(parts.buffer),
        "stream": parts.collector.state_dict(),
        "eval_env_rng": gym_rng_state(parts.eval_env),
        "rng": rng_state(),
        **parts.record.state_dict(),
    }


def load_run_state(state: dict[str, Any], parts: RunParts) -> int:
    """Restore :func:`run_state` into the pieces of a freshly built run; return its step.

    Raises :class:`CheckpointError`, before changing anything, for a checkpoint whose
    loop stepped the environment itself (before the collector): it can be evaluated, not
    resumed.
    """
    if "env_state_dict" not in state["stream"]:
        raise CheckpointError(
            "the checkpoint was written by an older tqc_rl whose loop stepped the environment "
            "without a TorchRL collector; it can be evaluated but not resumed"
        )
    parts.updater.load_state_dict(state["algorithm"])
    parts.replay.load_state_dict(parts.buffer, state["replay_buffer"])
    load_collector_state(parts.collector, state["stream"])
    set_gym_rng_state(parts.eval_env, state["eval_env_rng"])
    parts.record.load_state_dict(state)
    set_rng_state(state["rng"])
    return state["step"]

"""Safe, atomic checkpoint files and the state a training checkpoint holds.

:func:`run_state` and :func:`load_run_state` are what a training checkpoint holds and how
it is restored (the run's records are :class:`~tqc_rl.train.records.RunRecord`).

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
import os
import pickle
import random
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Protocol

import numpy as np
import torch
from torchrl.envs import TransformedEnv

from tqc_rl.envs import gym_rng_state, set_gym_rng_state
from tqc_rl.replay import UniformReplayBuffer
from tqc_rl.train.config import config_to_dict
from tqc_rl.train.records import RunRecord

CHECKPOINT_FORMAT = "tqc_rl.checkpoint/4"  # the replay storage in shard files beside it
# Older formats this version names in its error (format 3: TorchRL's replay buffer state).
OLDER_FORMATS = {"tqc_rl.checkpoint/3": "tqc_rl 0.1"}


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
    found = state.get("format") if isinstance(state, dict) else None
    if found in OLDER_FORMATS:
        raise CheckpointError(
            f"{path} is a {found} checkpoint, written by {OLDER_FORMATS[found]}; this version "
            f"reads {CHECKPOINT_FORMAT}: resume it with {OLDER_FORMATS[found]}"
        )
    if found != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path} is not a {CHECKPOINT_FORMAT} checkpoint (its format: {found!r}); this "
            "version of tqc_rl reads only its own format"
        )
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


class ReplayCheckpointer(Protocol):
    """What saves a replay buffer into a checkpoint and restores it
    (:class:`~tqc_rl.train.replay_store.ReplayShards`)."""

    def state_dict(self, buffer: UniformReplayBuffer) -> dict[str, Any]: ...

    def load_state_dict(self, buffer: UniformReplayBuffer, state: dict[str, Any]) -> None: ...


@dataclass
class RunParts:
    """The pieces of a run whose state its checkpoint holds, besides the step.

    ``updater`` has ``state_dict`` and ``load_state_dict`` (networks, optimizers, step
    counters); ``generator`` draws the loop's random numbers; ``replay`` saves ``buffer``
    (shard files it writes as a side effect: commit them after the checkpoint is written);
    each of ``envs``' ``state_dict`` carries its episode
    (:class:`~tqc_rl.envs.EpisodeReplay`), which its next reset replays;
    ``normalizer`` holds the observation statistics (``None`` without
    ``networks.normalize_observations``).
    """

    updater: Any
    generator: torch.Generator
    replay: ReplayCheckpointer
    buffer: UniformReplayBuffer
    envs: Sequence[TransformedEnv]
    eval_env: TransformedEnv
    record: RunRecord
    normalizer: torch.nn.Module | None = None


def run_state(step: int, parts: RunParts) -> dict[str, Any]:
    """A training run's checkpoint: everything needed to continue bit for bit."""
    return {
        "config": config_to_dict(parts.record.config),
        "step": step,
        "algorithm": parts.updater.state_dict(),
        "generator": parts.generator.get_state(),
        "replay_buffer": parts.replay.state_dict(parts.buffer),
        "env": parts.envs[0].state_dict(),
        "other_envs": [env.state_dict() for env in parts.envs[1:]],  # env.num_envs > 1
        "eval_env_rng": gym_rng_state(parts.eval_env),
        "normalizer": None if parts.normalizer is None else parts.normalizer.state_dict(),
        "rng": rng_state(),
        **parts.record.state_dict(),
    }


def load_run_state(state: dict[str, Any], parts: RunParts) -> int:
    """Restore :func:`run_state` into the pieces of a freshly built run; return its step."""
    parts.updater.load_state_dict(state["algorithm"])
    parts.generator.set_state(state["generator"])
    parts.replay.load_state_dict(parts.buffer, state["replay_buffer"])
    for env, env_state in zip(parts.envs, [state["env"], *state.get("other_envs", [])],
                              strict=True):  # fmt: skip
        env.load_state_dict(env_state)
    set_gym_rng_state(parts.eval_env, state["eval_env_rng"])
    if parts.normalizer is not None:
        parts.normalizer.load_state_dict(state["normalizer"])
    parts.record.load_state_dict(state)
    set_rng_state(state["rng"])
    return state["step"]

"""Safe, atomic checkpoint files and the process-wide state they must capture.

A checkpoint is one ``torch.save`` file of plain containers and tensors, read back with
``torch.load(weights_only=True)``: loading never runs code from the file, and a file that
holds anything else is rejected. Writes go to a temporary file in the same folder, are
fsynced, then ``os.replace``-d over the previous checkpoint, so a crash at any moment
leaves either the old or the new checkpoint, both complete.
"""

from __future__ import annotations

import os
import pickle
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import ReplayBuffer

# /2: the policy acts, and the critics and the replay buffer see actions, in [-1, 1].
CHECKPOINT_FORMAT = "tqc_rl.checkpoint/2"
OLD_FORMATS = {
    "tqc_rl.checkpoint/1": "written by an older tqc_rl whose policy and critics act in the "
    "environment's own action bounds; this version acts in [-1, 1] (as the official TQC code "
    "does), so the checkpoint cannot be resumed or evaluated: train the run again"
}


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, unsafe or not a tqc_rl checkpoint."""


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Atomically write ``state`` (plain containers and tensors) to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp")
    with open(temporary, "wb") as file:
        torch.save({"format": CHECKPOINT_FORMAT, **state}, file)
        file.flush()
        os.fsync(file.fileno())
    os.replace(temporary, path)
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint written by :func:`save_checkpoint` without executing any code.

    Raises :class:`CheckpointError` when the file is missing, truncated or corrupt, holds
    objects other than tensors and plain containers, or is not a tqc_rl checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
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
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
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
    """``buffer.state_dict()`` with the storage cut to its filled part (smaller files)."""
    state = buffer.state_dict()
    storage = state["_storage"]
    if storage["initialized"]:
        storage["_storage"] = buffer.storage[: storage["_len"]].to_dict()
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

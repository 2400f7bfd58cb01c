"""Incremental replay checkpoints: the storage as append-only shard files of the run.

The writes a :class:`~tqc_rl.replay.UniformReplayBuffer` receives are numbered ``0, 1, ...``
(its ``write_count``); write ``w`` lands in slot ``w % capacity``. :class:`ReplayShards` cuts
that stream into blocks of ``block`` writes (the checkpoint interval) and writes each block,
once it is complete, to its own shard file ``shard-<first>-<end>.pt`` (``torch.save`` of
plain tensors; temporary file, fsync, rename, directory fsync). A checkpoint thus writes
the blocks completed since the previous one, and keeps the writes of the unfinished block
(none at the periodic checkpoints) inline. Its state, saved in ``checkpoint.pt``, lists the
shards it needs in write order (name, SHA-256, first write, count): replaying them, then
the inline tail, into an empty buffer rebuilds every slot, and the write count comes with
the buffer's state. A shard whose writes have all been
overwritten (``start + count <= writes - capacity``) is no longer listed, and is deleted
once a checkpoint that does not list it is committed (:meth:`ReplayShards.commit`).

Crash safety: ``checkpoint.pt`` is replaced only after the shards it lists are on disk, and
no listed shard is changed or deleted before a checkpoint that no longer lists it is
committed; a shard rewritten after a crash has a name no committed checkpoint lists. So a
crash at any moment leaves the last committed checkpoint with all its shards, plus at most
a temporary file, shards that no checkpoint lists yet, or shards no longer listed: the
next :meth:`commit` deletes them. Why not an in-place ``LazyMemmapStorage``: once the
buffer wraps, the slots the last checkpoint needs are overwritten before the next one.
"""

from __future__ import annotations

import pickle
import sys
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from tqc_rl.replay import UniformReplayBuffer
from tqc_rl.train.checkpoint import (
    CheckpointError,
    _write_atomically,
    checkpoint_write_errors,
    file_digest,
)

SHARD_FORMAT = "tqc_rl.replay_shard/1"
SHARD_PATTERNS = ("shard-*.pt", ".shard-*.pt.tmp")  # the shards and their temporary files


class ReplayShards:
    """The replay storage of one run as shard files in ``directory``, ``block`` writes each.

    :meth:`state_dict` writes the blocks completed since its last call and returns the
    buffer's state with the storage as a list of shards; :meth:`load_state_dict` rebuilds a
    buffer from it;
    :meth:`commit`, called once ``checkpoint.pt`` holds the last :meth:`state_dict`, deletes
    the shard files it no longer lists.
    """

    def __init__(self, directory: str | Path, block: int) -> None:
        if block < 1:
            raise ValueError(f"block must be a positive number of writes, got {block}")
        self.directory = Path(directory)
        self.block = block
        self.shards: list[dict[str, Any]] = []  # in write order
        self.written = 0  # writes [0, written) are in self.shards or overwritten

    def state_dict(self, buffer: UniformReplayBuffer) -> dict[str, Any]:
        """``buffer``'s state with its contents as shards (plain containers and tensors).

        Writes the blocks completed since the last call to new shard files first; raises
        :class:`~tqc_rl.train.checkpoint.CheckpointWriteError` when that fails.
        """
        writes, capacity = buffer.write_count, buffer.capacity
        tail_start, tail = writes, None
        if writes:
            overwritten = max(0, writes - capacity)  # writes [0, overwritten) are gone
            complete = writes // self.block * self.block
            for first in range(self.written, complete, self.block):
                start = max(first, overwritten)
                if start < first + self.block:
                    name = f"shard-{first:012d}-{first + self.block:012d}.pt"
                    self.shards.append(self._write(buffer, name, start, first + self.block))
            self.written = max(self.written, complete)
            self.shards = [s for s in self.shards if s["start"] + s["count"] > overwritten]
            tail_start = max(self.written, overwritten)
            if tail_start < writes:
                tail = _slots(buffer, tail_start, writes)
        return {
            "buffer": buffer.state_dict(),
            "block": self.block,
            "written": self.written,
            "shards": [dict(shard) for shard in self.shards],
            "tail_start": tail_start,
            "tail": tail,
        }

    def _write(
        self, buffer: UniformReplayBuffer, name: str, start: int, end: int
    ) -> dict[str, Any]:
        """Write the slots of writes ``[start, end)`` to shard ``name``; its manifest entry."""
        data = {"format": SHARD_FORMAT, "start": start, "data": _slots(buffer, start, end)}
        path = self.directory / name
        digests: list[str] = []

        def write(file: Any) -> None:
            torch.save(data, file)

        self.directory.mkdir(parents=True, exist_ok=True)
        with checkpoint_write_errors(path):
            _write_atomically(path, write, lambda temporary: digests.append(file_digest(temporary)))
        return {"name": name, "digest": digests[0], "start": start, "count": end - start}

    def load_state_dict(self, buffer: UniformReplayBuffer, state: dict[str, Any]) -> None:
        """Rebuild ``buffer`` (empty, of the checkpoint's capacity) from :meth:`state_dict`'s
        state; nothing is written.

        Raises :class:`~tqc_rl.train.checkpoint.CheckpointError` when a listed shard is
        missing, is not the file that was written (SHA-256) or is not a shard.
        """
        self.block, self.written = state["block"], state["written"]
        self.shards = [dict(shard) for shard in state["shards"]]
        buffer_state = state["buffer"]
        for shard in self.shards:
            _put(buffer, shard["start"], self._read(shard))
        if state["tail"] is not None:
            length = buffer_state["write_count"] - state["tail_start"]
            _put(buffer, state["tail_start"], TensorDict(state["tail"], batch_size=[length]))
        buffer.load_state_dict(buffer_state)

    def _read(self, shard: dict[str, Any]) -> TensorDictBase:
        path = self.directory / shard["name"]
        if not path.is_file():
            raise CheckpointError(f"replay shard {path}, which the checkpoint lists, is missing")
        if file_digest(path) != shard["digest"]:
            raise CheckpointError(
                f"checksum mismatch: replay shard {path} is not the file that was written (its "
                "SHA-256 is not the one the checkpoint lists); it was changed or copied partially"
            )
        try:
            content = torch.load(path, weights_only=True, mmap=True)
        except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError) as error:
            raise CheckpointError(f"corrupt replay shard {path}: {error}") from None
        if content.get("format") != SHARD_FORMAT or content.get("start") != shard["start"]:
            raise CheckpointError(f"{path} is not the {SHARD_FORMAT} shard the checkpoint lists")
        return TensorDict(content["data"], batch_size=[shard["count"]])

    def commit(self) -> None:
        """Delete the shard and temporary files the last :meth:`state_dict` does not list.

        Call it only once ``checkpoint.pt`` holds that state.
        """
        listed = {shard["name"] for shard in self.shards}
        for pattern in SHARD_PATTERNS:
            for path in self.directory.glob(pattern):
                if path.name not in listed:
                    path.unlink(missing_ok=True)


def _slots(buffer: UniformReplayBuffer, start: int, end: int) -> dict[str, Any]:
    """A CPU copy of the slots of writes ``[start, end)``, in write order (leaves ``[n, ...]``).

    Its keys are interned, so that ``torch.save`` (whose pickle memoises strings by
    identity) writes the same bytes for the same slots, however the storage was built.
    """
    index = torch.arange(start, end) % buffer.capacity
    return _interned(buffer.data[index.to(buffer.device)].to("cpu"))


def _interned(data: TensorDictBase) -> dict[str, Any]:
    return {
        sys.intern(key): _interned(value) if isinstance(value, TensorDictBase) else value
        for key, value in data.items()
    }


def _put(buffer: UniformReplayBuffer, start: int, data: TensorDictBase) -> None:
    """Write ``data`` (``[n]``) to the slots of writes ``[start, start + n)``."""
    buffer.put(torch.arange(start, start + data.shape[0]) % buffer.capacity, data)

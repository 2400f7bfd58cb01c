"""The training loop's replay buffer: a ring of transitions, sampled uniformly.

:class:`UniformReplayBuffer` is a plain ring buffer of tensors, as SB3's and CleanRL's
buffers are: one preallocated ``[capacity]`` TensorDict (:attr:`~UniformReplayBuffer.data`,
built at the first write from that transition's keys, shapes and dtypes), a write count,
and uniform draws from the generator it is given. Everything it holds is public and its
own: the replay checkpoint (:class:`~tqc_rl.train.replay_store.ReplayShards`) and
hindsight relabelling (:class:`~tqc_rl.goals.HindsightRelabeller`) read ``data`` and
``write_count``. Its batches are TensorDicts with the keys TorchRL's losses read, so any
TorchRL ``LossModule`` trains on them.

Why not TorchRL's ``TensorDictReplayBuffer(LazyTensorStorage)``: through its public API
a one-transition write costs about 2.8x and a 256-row sample about 1.8x this buffer's
(``python -m bench.replay_speed``, docs/performance.md), and its checkpoint state is a
dict of private names. TorchRL's buffers still compose with the rest of the library:
the losses train on their batches and the relabeller relabels them.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor

INDEX_KEY = "index"  # the slot each sampled transition came from


class UniformReplayBuffer:
    """A round-robin buffer of ``capacity`` transitions on ``device``, sampled uniformly
    with replacement in batches of ``batch_size``, the slots drawn from ``generator``.

    Write ``w`` (counting from 0) lands in slot ``w % capacity``. A batch is a TensorDict
    ``[batch_size]`` of the stored entries plus ``"index"`` (each row's slot).

    Args:
        capacity: the number of transitions kept, ``>= 1``.
        batch_size: rows per :meth:`sample`, ``>= 1``.
        device: where the transitions are kept and batches are made.
        generator: draws the sampled slots (``None``: torch's global generator).
    """

    def __init__(
        self,
        capacity: int,
        batch_size: int,
        device: torch.device | str = "cpu",
        generator: torch.Generator | None = None,
    ) -> None:
        for name, value in (("capacity", capacity), ("batch_size", batch_size)):
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        self.capacity, self.batch_size = capacity, batch_size
        self.device, self.generator = torch.device(device), generator
        self.data: TensorDictBase | None = None  # [capacity], built at the first write
        self.write_count = 0
        self._keys: tuple[NestedKey, ...] = ()
        self._columns: tuple[Tensor, ...] = ()  # data's leaves, in the order of _keys

    def __len__(self) -> int:
        """The number of transitions stored (at most ``capacity``)."""
        return min(self.write_count, self.capacity)

    def add(self, transition: TensorDictBase) -> int:
        """Write one transition ``[]``; its slot."""
        slot = self.write_count % self.capacity
        self._write(transition, slot)
        self.write_count += 1
        return slot

    def extend(self, transitions: TensorDictBase) -> Tensor:
        """Write the transitions ``[n]`` in order; the slots of the last ``min(n, capacity)``
        (the others are overwritten by them)."""
        if transitions.batch_dims != 1:
            raise ValueError(
                f"extend takes a batch of transitions [n], got batch size "
                f"{tuple(transitions.batch_size)}"
            )
        count = transitions.shape[0]
        kept = min(count, self.capacity)
        first = self.write_count + count - kept
        slots = torch.arange(first, first + kept) % self.capacity
        self._write(transitions[count - kept :], slots)
        self.write_count += count
        return slots

    def _write(self, data: TensorDictBase, slots: int | Tensor) -> None:
        """Write ``data`` at ``slots`` (an int for one transition, else ``[n]``)."""
        if self.data is None:
            self._allocate(data if isinstance(slots, Tensor) else data.unsqueeze(0))
        values = [data[key] for key in self._keys]  # a missing key raises before a write
        if isinstance(slots, Tensor):
            slots = slots.to(self.device)
        for column, value in zip(self._columns, values, strict=True):
            column[slots] = value  # copies across devices (CPU transitions, CUDA storage)

    def _allocate(self, example: TensorDictBase) -> None:
        """The ``[capacity]`` storage, zeros, with ``example``'s (``[n]``) entries."""
        example = example.to(self.device)
        self.data = TensorDict(
            {key: torch.zeros(self.capacity, *value.shape[1:], dtype=value.dtype,
                              device=self.device)
             for key, value in example.items(include_nested=True, leaves_only=True)},
            batch_size=[self.capacity],
            device=self.device,
        )  # fmt: skip
        self._keys = tuple(self.data.keys(include_nested=True, leaves_only=True))
        self._columns = tuple(self.data.get(key) for key in self._keys)

    def sample_index(self) -> Tensor:
        """The slots ``[batch_size]`` of the next batch, uniform among the stored ones."""
        if self.write_count == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        return torch.randint(0, len(self), (self.batch_size,), generator=self.generator,
                             device=self.device)  # fmt: skip

    def sample(self) -> TensorDictBase:
        """A batch ``[batch_size]`` drawn uniformly with replacement, with its ``"index"``."""
        index = self.sample_index()
        return self.data[index].set(INDEX_KEY, index)

    def put(self, slots: Tensor, data: TensorDictBase) -> None:
        """Write ``data`` ``[n]`` at ``slots`` ``[n]`` without counting writes (to rebuild
        the contents of a checkpoint, with :meth:`load_state_dict`)."""
        self._write(data, slots)

    def state_dict(self) -> dict[str, Any]:
        """The write count and capacity; the contents are :attr:`data` (saved apart,
        :class:`~tqc_rl.train.replay_store.ReplayShards`)."""
        return {"capacity": self.capacity, "write_count": self.write_count}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (a buffer of the same capacity)."""
        if state["capacity"] != self.capacity:
            raise ValueError(
                f"the checkpoint's replay capacity is {state['capacity']}, this buffer's "
                f"{self.capacity}"
            )
        self.write_count = state["write_count"]

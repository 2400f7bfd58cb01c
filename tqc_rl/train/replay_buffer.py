"""The training loop's replay buffer: TorchRL's, with direct writes and uniform samples.

:class:`UniformReplayBuffer` is a ``TensorDictReplayBuffer`` over a ``LazyTensorStorage``
with TorchRL's defaults (a ``RandomSampler``, a round-robin ``TensorDictRoundRobinWriter``):
its state, checkpoints (:class:`~tqc_rl.train.replay_store.ReplayShards`) and contents are
TorchRL's. Once its storage exists (after the first write) and while no transform is
appended, :meth:`~UniformReplayBuffer.add`, :meth:`~UniformReplayBuffer.extend` and
:meth:`~UniformReplayBuffer.sample` skip TorchRL's per-call machinery (locks, readiness
notifications, the sampler and writer dispatch, collation: about 60% of a small
transition's write and 45% of a 256-row sample on CPU, docs/performance.md) and do what
it does on this configuration directly: the same slots written, the same writer, storage
and counter state, the same indices drawn from the same generator, the same batch.
``tests/test_replay_buffer.py`` checks each against ``TensorDictReplayBuffer`` itself.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer


class UniformReplayBuffer(TensorDictReplayBuffer):
    """A round-robin, uniformly sampled replay buffer of ``capacity`` transitions on
    ``device``, batches of ``batch_size``, indices drawn from ``generator``.

    Unlike TorchRL's, :meth:`add` takes one transition ``[]`` (TorchRL 0.15 cannot add a
    0-d tensordict to a lazy storage) and neither :meth:`add` nor :meth:`extend` writes
    ``"index"`` into the caller's tensordict (the storage holds it, as TorchRL's does).
    """

    def __init__(
        self,
        capacity: int,
        batch_size: int,
        device: torch.device | str = "cpu",
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__(
            storage=LazyTensorStorage(capacity, device=device),
            batch_size=batch_size,
            generator=generator,
        )
        self._stored_keys: tuple[NestedKey, ...] = ()  # the storage's leaves but "index"
        self._keys_of: TensorDictBase | None = None  # the storage tensordict they are of

    @property
    def direct(self) -> bool:
        """Whether the direct paths apply: the storage exists and no transform is appended."""
        return self._storage.initialized and not len(self._transform)

    def add(self, data: TensorDictBase) -> int:
        """Write one transition ``data`` ``[]`` at the writer's cursor; its slot."""
        if not self.direct:
            return int(super().extend(data.unsqueeze(0))[0])
        slot = self._writer._cursor
        self._write(data, slot, 1)
        return slot

    def extend(self, data: TensorDictBase, **kwargs) -> Tensor:
        """Write the transitions ``data`` ``[n]`` at the next ``n`` slots; those slots ``[n]``."""
        if kwargs or not self.direct or data.batch_dims != 1:
            return super().extend(data, **kwargs)
        count, cursor = data.shape[0], self._writer._cursor
        slots = torch.arange(cursor, cursor + count) % self._storage.max_size
        self._write(data, slots, count)
        return slots

    def _write(self, data: TensorDictBase, slots: int | Tensor, count: int) -> None:
        """What TorchRL's round-robin extend does to this buffer, for ``count`` writes of
        ``data`` at ``slots`` (an int or a CPU tensor: the writer's cursor on)."""
        storage, writer = self._storage, self._writer
        stored = storage._storage
        if data.device != stored.device:
            data = data.to(stored.device)
        keys = self._keys(stored)
        values = [data[key] for key in keys]  # a missing key raises KeyError before any write
        index = torch.as_tensor(slots, device=stored.device)
        for key, value in zip(keys, values):
            stored.get(key)[index] = value
        stored.get("index")[index] = index
        writer._cursor = (writer._cursor + count) % storage.max_size
        writer._write_count += count
        storage._set_last_cursor(slots)  # on the CPU: no device sync
        storage._len = min(storage._len + count, storage.max_size)
        storage._bump_mutation_revision()
        self._notify_replay_state_change()

    def _keys(self, stored: TensorDictBase) -> tuple[NestedKey, ...]:
        """The leaves of the storage tensordict ``stored`` that a write fills from its data."""
        if self._keys_of is not stored:  # built once per storage tensordict (a load swaps it)
            leaves = stored.keys(include_nested=True, leaves_only=True)
            self._stored_keys = tuple(key for key in leaves if key != "index")
            self._keys_of = stored
        return self._stored_keys

    def sample(self, batch_size: int | None = None, return_info: bool = False, **kwargs):
        """A batch ``[batch_size]`` drawn uniformly with replacement from the stored
        transitions (TorchRL's ``RandomSampler``: the same draws from the same generator),
        with each one's slot as ``"index"``."""
        if batch_size is not None or return_info or kwargs or not self.direct:
            return super().sample(batch_size, return_info, **kwargs)
        return self._storage._storage[self.sample_index()]

    def sample_index(self) -> Tensor:
        """The slots ``[batch_size]`` of the next batch, drawn and counted as :meth:`sample`
        draws and counts them (for a caller that gathers the batch itself, on the direct
        path: :attr:`direct`)."""
        storage = self._storage
        index = torch.randint(0, len(storage), (self._batch_size,), generator=storage._rng,
                              device=storage.device)  # fmt: skip
        self._increment_counter("_sample_call_count_value", 1)
        self._increment_counter("_sampled_item_count_value", self._batch_size)
        return index

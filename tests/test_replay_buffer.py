"""UniformReplayBuffer's direct writes and samples against TorchRL's TensorDictReplayBuffer:
the same state after every write, the same batches from the same generator."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from test_replay_store import filled_state
from test_train_resume import assert_same_state
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import RenameTransform

from tqc_rl.train.replay_buffer import UniformReplayBuffer

CAPACITY, BATCH = 7, 5


def transitions(count: int, start: int) -> TensorDict:
    """``count`` distinct transitions ``[count]`` (nested keys, several dtypes)."""
    value = torch.arange(start, start + count)
    return TensorDict(
        {
            "observation": value[:, None].float().expand(count, 3).clone(),
            "action": -value[:, None].float(),
            "step_count": value[:, None],
            "next": {"reward": value[:, None] * 0.5, "done": (value % 2 == 0)[:, None]},
        },
        batch_size=[count],
    )


def pair(seed: int = 0, device: str = "cpu") -> tuple[TensorDictReplayBuffer, UniformReplayBuffer]:
    """TorchRL's buffer and ours on ``device``, alike, each with its own generator there
    seeded ``seed``."""
    torchrl = TensorDictReplayBuffer(
        storage=LazyTensorStorage(CAPACITY, device=device),
        batch_size=BATCH,
        generator=torch.Generator(device).manual_seed(seed),
    )
    ours = UniformReplayBuffer(CAPACITY, BATCH, device,
                               torch.Generator(device).manual_seed(seed))  # fmt: skip
    return torchrl, ours


CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=CUDA)])
def test_writes_and_samples_equal_torchrls_through_wrapping(device):
    """CPU transitions into a storage on ``device`` (the loop's case on a GPU)."""
    torchrl, ours = pair(device=device)
    written = 0
    # single adds and extends of 1-3, until the storage has wrapped twice
    for step, count in enumerate([1, 3, 1, 1, 2, 3, 1, 3, 2, 1, 3, 1]):
        data = transitions(count, written)
        if count == 1 and step % 2 == 0:
            slot = ours.add(data[0].clone())
            torchrl_slot = torchrl.extend(data.clone())
            assert slot == int(torchrl_slot[0])
        else:
            slots = ours.extend(data.clone())
            assert torch.equal(slots, torchrl.extend(data.clone()))
        written += count
        assert_same_state(filled_state(torchrl), filled_state(ours), f"after {written} writes")
        for _ in range(2):
            assert_same_state(torchrl.sample().to_dict(), ours.sample().to_dict(), "sample")
        assert_same_state(filled_state(torchrl), filled_state(ours), "after sampling")
        assert len(ours) == min(written, CAPACITY) and ours.write_count == written
        for name in ("_last_cursor_index", "_mutation_revision"):  # not in the state dict
            assert getattr(ours.storage, name) == getattr(torchrl.storage, name), name
    assert written > 2 * CAPACITY


def test_the_first_write_and_a_transform_go_through_torchrl():
    torchrl, ours = pair()
    assert not ours.direct  # no storage before the first write
    ours.add(transitions(1, 0)[0])
    torchrl.extend(transitions(1, 0))
    assert ours.direct
    for buffer in (torchrl, ours):
        buffer.append_transform(RenameTransform(["observation"], ["renamed"]))
    assert not ours.direct
    assert_same_state(torchrl.sample().to_dict(), ours.sample().to_dict(), "transformed sample")


def test_a_loaded_state_is_written_and_sampled_alike():
    """After ``load_state_dict`` (a new storage tensordict) the direct paths write into it."""
    torchrl, ours = pair()
    for buffer in (torchrl, ours):
        buffer.extend(transitions(4, 0))
    restored = UniformReplayBuffer(CAPACITY, BATCH, generator=torch.Generator())
    restored.extend(transitions(1, 100))
    restored.load_state_dict(ours.state_dict())
    for buffer in (torchrl, restored):
        buffer.extend(transitions(5, 4))
    assert_same_state(filled_state(torchrl), filled_state(restored), "after the load")
    assert_same_state(torchrl.sample().to_dict(), restored.sample().to_dict(), "sample")


@pytest.mark.parametrize("call", ["add", "extend"])
def test_a_missing_key_is_refused_and_nothing_is_written(call):
    _, ours = pair()
    ours.extend(transitions(2, 0))
    before = filled_state(ours)
    bad = transitions(1, 2).exclude(("next", "reward"))
    with pytest.raises(KeyError, match="reward"):
        getattr(ours, call)(bad[0] if call == "add" else bad)
    assert_same_state(before, filled_state(ours), "after the refused write")

"""UniformReplayBuffer: round-robin slots, uniform draws from its generator, its state."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from tqc_rl.replay import UniformReplayBuffer


def transition(value: float) -> TensorDict:
    value = float(value)
    return TensorDict(
        {"observation": torch.full((3,), value), "action": torch.full((2,), -value),
         "next": {"reward": torch.tensor([value]), "done": torch.tensor([value > 5])}},
        batch_size=[],
    )  # fmt: skip


def test_write_w_lands_in_slot_w_mod_capacity_through_two_wraps() -> None:
    buffer = UniformReplayBuffer(5, batch_size=4)
    written = []
    for w in range(12):
        if w % 3 == 2:  # an extend of two, then adds
            slots = buffer.extend(torch.stack([transition(w), transition(w + 0.5)]))
            written += [w, w + 0.5]
            assert slots.tolist() == [(len(written) - 2) % 5, (len(written) - 1) % 5]
        else:
            assert buffer.add(transition(w)) == len(written) % 5
            written.append(w)
    assert buffer.write_count == len(written) and len(buffer) == 5
    for slot in range(5):
        last = max(i for i in range(len(written)) if i % 5 == slot)
        assert buffer.data["observation"][slot].tolist() == [written[last]] * 3
        assert buffer.data["next", "done"][slot].item() == (written[last] > 5)


def test_a_sample_is_the_slots_drawn_from_the_generator() -> None:
    generator = torch.Generator().manual_seed(7)
    buffer = UniformReplayBuffer(100, batch_size=16, generator=generator)
    for w in range(30):
        buffer.add(transition(w))
    expected = torch.randint(0, 30, (16,), generator=torch.Generator().manual_seed(7))
    batch = buffer.sample()
    assert batch.batch_size == (16,)
    assert torch.equal(batch["index"], expected)
    assert torch.equal(batch["observation"][:, 0], expected.float())
    assert torch.equal(batch["next", "reward"][:, 0], expected.float())


def test_state_dict_and_put_rebuild_the_buffer() -> None:
    buffer = UniformReplayBuffer(4, batch_size=2, generator=torch.Generator().manual_seed(0))
    for w in range(6):
        buffer.add(transition(w))
    copy = UniformReplayBuffer(4, batch_size=2, generator=torch.Generator().manual_seed(0))
    copy.put(torch.arange(4), buffer.data.clone())
    assert copy.write_count == 0  # put does not count writes
    copy.load_state_dict(buffer.state_dict())
    assert copy.write_count == 6 and len(copy) == 4
    assert (copy.sample() == buffer.sample()).all()
    with pytest.raises(ValueError, match="capacity"):
        UniformReplayBuffer(8, batch_size=2).load_state_dict(buffer.state_dict())


def test_bad_input_is_one_clear_error() -> None:
    with pytest.raises(ValueError, match="capacity must be >= 1"):
        UniformReplayBuffer(0, batch_size=2)
    with pytest.raises(ValueError, match="batch_size must be >= 1"):
        UniformReplayBuffer(4, batch_size=0)
    buffer = UniformReplayBuffer(4, batch_size=2)
    with pytest.raises(RuntimeError, match="empty"):
        buffer.sample()
    buffer.add(transition(1))
    with pytest.raises(KeyError):
        buffer.add(transition(2).exclude("action"))
    assert buffer.write_count == 1  # nothing was written
    with pytest.raises(ValueError, match="batch of transitions"):
        buffer.extend(torch.stack([torch.stack([transition(i)]) for i in range(2)]))
    assert buffer.extend(torch.stack([transition(i) for i in range(6)])).tolist() == [3, 0, 1, 2]
    assert buffer.data["observation"][:, 0].tolist() == [3, 4, 5, 2]

"""The loop's collector: a TorchRL Collector whose state_dict resumes the simulator exactly."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector

from tqc_rl.train.env import load_collector_state, make_collector, make_env

RANDOM_STEPS = 10**6  # every action from env.rand_action (the torch generator)


def random_collector(seed: int = 5) -> Collector:
    return make_collector(make_env("Hopper-v5", seed=seed), None, RANDOM_STEPS)


def collect(collector: Collector, steps: int) -> list[TensorDictBase]:
    return [collector.next() for _ in range(steps)]


def test_a_restored_collector_continues_bit_for_bit() -> None:
    torch.manual_seed(0)
    collector = random_collector()
    before = collect(collector, 37)
    state, generator = collector.state_dict(), torch.get_rng_state()
    straight = collect(collector, 150)
    assert not before[-1]["next", "done"].any()  # the checkpoint is mid-episode
    assert sum(int(batch["next", "done"].any()) for batch in straight) >= 3  # and resets follow

    restored = random_collector(seed=99)  # its own reset noise is replaced by the episode's
    load_collector_state(restored, state)
    torch.set_rng_state(generator)
    for index, (a, b) in enumerate(zip(straight, collect(restored, 150))):
        assert (a == b).all(), f"batch {index} differs"
    collector.shutdown()
    restored.shutdown()


def test_a_changed_episode_is_refused() -> None:
    collector = random_collector()
    collect(collector, 20)
    state = collector.state_dict()
    episode = next(v for k, v in state["env_state_dict"].items() if k.endswith("_extra_state"))
    episode["current"]["observation"] = episode["current"]["observation"] + 1e-3
    with pytest.raises(ValueError, match="replayed from the checkpoint does not match"):
        load_collector_state(random_collector(), state)

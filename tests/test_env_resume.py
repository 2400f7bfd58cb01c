"""The training env's exact resume: its ``state_dict`` holds the episode, its reset replays it."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDictBase
from torchrl.envs import TransformedEnv

from tqc_rl.envs import EpisodeReplay, make_env


def training_env(seed: int = 5) -> TransformedEnv:
    """The training loop's env, reset once (as the loop builds it, before any load)."""
    env = make_env("Hopper-v5", seed=seed)
    env.append_transform(EpisodeReplay())
    env.reset()
    return env


def random_steps(env: TransformedEnv, state: TensorDictBase, steps: int) -> tuple:
    """``steps`` uniformly random steps from ``state`` (the torch generator), as the loop
    takes them; the transitions and the state after them."""
    transitions = []
    for _ in range(steps):
        transition, state = env.step_and_maybe_reset(env.rand_action(state))
        transitions.append(transition)
    return transitions, state


def test_a_restored_env_continues_bit_for_bit() -> None:
    torch.manual_seed(0)
    env = training_env()
    before, state = random_steps(env, env.reset(), 37)
    saved, generator = env.state_dict(), torch.get_rng_state()
    straight, _ = random_steps(env, state, 150)
    assert not before[-1]["next", "done"].any()  # the checkpoint is mid-episode
    assert sum(int(t["next", "done"].any()) for t in straight) >= 3  # and resets follow

    restored = training_env(seed=99)  # its own reset noise is replaced by the episode's
    restored.load_state_dict(saved)
    replayed = restored.reset()
    assert (replayed == state.select(*replayed.keys(True, True))).all()
    torch.set_rng_state(generator)
    for index, (a, b) in enumerate(zip(straight, random_steps(restored, replayed, 150)[0])):
        assert (a == b).all(), f"transition {index} differs"
    env.close()
    restored.close()


def test_a_changed_episode_is_refused() -> None:
    env = training_env()
    random_steps(env, env.reset(), 20)
    saved = env.state_dict()
    episode = next(v for k, v in saved.items() if k.endswith("_extra_state"))
    episode["current"]["observation"] = episode["current"]["observation"] + 1e-3
    restored = training_env()
    restored.load_state_dict(saved)
    with pytest.raises(ValueError, match="replayed from the checkpoint does not match"):
        restored.reset()

"""The training step through the Gymnasium env (GymStepper) against TorchRL's own."""

from __future__ import annotations

import importlib.util

import pytest
import torch
from tensordict import TensorDictBase
from torchrl.envs import RewardScaling

from tqc_rl.goals.env import make_any_env
from tqc_rl.train.env import EpisodeReplay
from tqc_rl.train.gym_step import gym_stepper

needs_robotics = pytest.mark.skipif(
    importlib.util.find_spec("gymnasium_robotics") is None, reason="no robotics extra"
)
needs_panda = pytest.mark.skipif(importlib.util.find_spec("panda_gym") is None,
                                 reason="no robotics extra")  # fmt: skip


def training_env(task: str, seed: int = 3):
    env = make_any_env(task, seed=seed)
    env.append_transform(EpisodeReplay())
    return env


def assert_same_entries(a: TensorDictBase, b: TensorDictBase, where: object) -> None:
    keys = set(a.keys(True, True))
    assert keys == set(b.keys(True, True)), where
    for key in keys:
        x, y = a.get(key), b.get(key)
        assert x.dtype == y.dtype and x.shape == y.shape, (where, key)
        assert torch.equal(x, y), (where, key)


def assert_same_record(a: EpisodeReplay, b: EpisodeReplay, where: object) -> None:
    """The checkpointed episode record: RNG, actions and current entries."""
    state_a, state_b = a.get_extra_state(), b.get_extra_state()
    assert state_a["episode_rng"] == state_b["episode_rng"], where
    assert torch.equal(state_a["episode_actions"], state_b["episode_actions"]), where
    current_a, current_b = state_a["current"], state_b["current"]
    assert current_a.keys() == current_b.keys(), where
    for key in current_a:
        assert torch.equal(torch.as_tensor(current_a[key]), torch.as_tensor(current_b[key]))


@pytest.mark.parametrize(
    "task, steps, min_ends",
    [
        ("Hopper-v5", 400, 5),  # terminates early
        ("InvertedPendulum-v5", 300, 20),
        ("Pendulum-v1", 450, 2),  # time limit only
        pytest.param("FetchReach-v4", 160, 3, marks=needs_robotics),
        pytest.param("PandaReach-v3", 160, 3, marks=needs_panda),
    ],
)
def test_steps_equal_torchrl_step_and_maybe_reset(task: str, steps: int, min_ends: int):
    """Entry for entry (key, dtype, shape, value) the transitions and next states of
    TorchRL's ``step_and_maybe_reset``, across episode ends, with the same episode record."""
    reference, fast = training_env(task), training_env(task)
    stepper = gym_stepper(fast)
    assert stepper is not None
    generator = torch.Generator().manual_seed(0)
    state_ref, state_fast = reference.reset(), fast.reset()
    ends = 0
    for step in range(steps):
        action = torch.rand(reference.action_spec.shape, generator=generator) * 2 - 1
        if step % 7 == 0:  # saturated actions: the bounds exactly
            action = action.sign()
        transition_ref, state_ref = reference.step_and_maybe_reset(state_ref.set("action", action))
        transition, state_fast = stepper.step_and_maybe_reset(state_fast.set("action", action))
        assert_same_entries(transition_ref, transition, (step, "transition"))
        assert_same_entries(state_ref, state_fast, (step, "next state"))
        ends += int(transition_ref["next", "done"])
        if step % 25 == 0 or transition_ref["next", "done"]:
            assert_same_record(reference.transform[-1], fast.transform[-1], step)
    assert ends >= min_ends  # the resets were exercised


def test_a_checkpointed_episode_of_the_stepper_replays_in_a_fresh_env():
    """What the stepper records resumes as TorchRL's record does: a fresh env's reset
    replays it to the same state, and both go on alike."""
    env = training_env("Hopper-v5")
    stepper = gym_stepper(env)
    state = env.reset()
    generator = torch.Generator().manual_seed(1)
    for _ in range(30):
        action = torch.rand(env.action_spec.shape, generator=generator) * 2 - 1
        _, state = stepper.step_and_maybe_reset(state.set("action", action))
    fresh = training_env("Hopper-v5", seed=99)
    fresh.load_state_dict(env.state_dict())
    resumed = fresh.reset()
    assert_same_entries(state.exclude("action"), resumed, "replayed state")
    action = torch.rand(env.action_spec.shape, generator=generator) * 2 - 1
    ahead, _ = stepper.step_and_maybe_reset(state.set("action", action))
    ahead_fresh, _ = gym_stepper(fresh).step_and_maybe_reset(resumed.set("action", action))
    assert torch.equal(ahead["next", "observation"], ahead_fresh["next", "observation"])


def test_only_envs_it_knows_get_a_stepper():
    """An env with a transform the stepper does not reproduce steps through TorchRL, and
    so does one without an episode record (an evaluation env)."""
    env = make_any_env("Pendulum-v1", seed=0)
    assert gym_stepper(env) is None  # no EpisodeReplay
    env.append_transform(RewardScaling(0.0, 2.0))
    env.append_transform(EpisodeReplay())
    assert gym_stepper(env) is None  # RewardScaling

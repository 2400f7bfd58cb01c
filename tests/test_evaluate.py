"""evaluate()'s Gymnasium loop against TorchRL's loop: the same returns, success flags and
eval-env RNG state, bit for bit."""

from __future__ import annotations

import importlib.util
import itertools
import types

import pytest
import torch
from torchrl.envs import RewardScaling

from tqc_rl.modules import make_actor, make_deterministic_actor
from tqc_rl.train import evaluate as evaluate_module
from tqc_rl.train.env import EpisodeReplay, gym_rng_state, make_env
from tqc_rl.train.evaluate import Evaluation, evaluate, gym_loop

CPU = torch.device("cpu")
ACTORS = [make_actor, make_deterministic_actor]


def torchrl_evaluate(monkeypatch, *args) -> Evaluation:
    """``evaluate`` through TorchRL's ``env.reset``/``env.step`` (the reference)."""
    with monkeypatch.context() as patch:
        patch.setattr(evaluate_module, "gym_loop", lambda env: None)
        return evaluate(*args)


def assert_same(fast: Evaluation, reference: Evaluation) -> None:
    assert torch.equal(fast.returns, reference.returns)
    if reference.success is None:
        assert fast.success is None
    else:
        assert torch.equal(fast.success, reference.success)


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Pendulum-v1"])
@pytest.mark.parametrize("make", ACTORS)
def test_gym_loop_equals_the_torchrl_loop(monkeypatch, env_id: str, make) -> None:
    """Hopper terminates early, Pendulum runs to its time limit; the RNG of the eval env
    (what a checkpoint stores) ends where TorchRL's loop leaves it."""
    fast_env, reference_env = make_env(env_id, seed=3), make_env(env_id, seed=3)
    assert gym_loop(fast_env) is not None
    torch.manual_seed(0)
    actor = make(fast_env.observation_spec["observation"].shape[-1], fast_env.action_spec)
    fast = evaluate(fast_env, actor, 3, CPU)
    reference = torchrl_evaluate(monkeypatch, reference_env, actor, 3, CPU)
    assert_same(fast, reference)
    assert fast.success is None and len(set(fast.returns.tolist())) == 3
    assert gym_rng_state(fast_env) == gym_rng_state(reference_env)
    assert_same(evaluate(fast_env, actor, 2, CPU), evaluate(reference_env, actor, 2, CPU))


def test_an_unrecognised_transform_takes_the_torchrl_loop(monkeypatch) -> None:
    env = make_env("Pendulum-v1", seed=3)
    env.append_transform(RewardScaling(loc=0.0, scale=2.0))
    assert gym_loop(env) is None
    actor = make_deterministic_actor(3, env.action_spec, num_cells=(8,))
    reference_env = make_env("Pendulum-v1", seed=3)
    plain = torchrl_evaluate(monkeypatch, reference_env, actor, 2, CPU)
    assert torch.equal(evaluate(env, actor, 2, CPU).returns, 2 * plain.returns)


def test_an_env_recording_its_episode_is_evaluated_through_torchrl(monkeypatch) -> None:
    """An env with an ``EpisodeReplay`` (a training env) records what evaluation steps, as
    TorchRL's loop does: the last episode's actions, for its checkpoint."""
    env = make_env("Pendulum-v1", seed=3)
    env.append_transform(EpisodeReplay())
    assert gym_loop(env).replay is env.transform[-1]
    actor = make_deterministic_actor(3, env.action_spec, num_cells=(8,))
    reference = torchrl_evaluate(monkeypatch, make_env("Pendulum-v1", seed=3), actor, 1, CPU)
    assert torch.equal(evaluate(env, actor, 1, CPU).returns, reference.returns)
    assert env.transform[-1].get_extra_state()["episode_actions"].shape == (200, 1)


def test_episodes_must_be_positive() -> None:
    env = make_env("Pendulum-v1", seed=0)
    with pytest.raises(ValueError, match="episodes"):
        evaluate(env, make_deterministic_actor(3, env.action_spec), 0, CPU)


needs_panda = pytest.mark.skipif(
    importlib.util.find_spec("panda_gym") is None, reason="panda-gym is not installed"
)


def reaching_actor(make, env) -> torch.nn.Module:
    """A linear actor (no hidden layer) moving the end effector towards the goal:
    PandaReach's observation is ``[position (3), velocity (3), goal (3)]``."""
    actor = make(9, env.action_spec, num_cells=())
    linear = next(m for m in actor.modules() if isinstance(m, torch.nn.Linear))
    with torch.no_grad():
        linear.weight.zero_()
        linear.bias.zero_()
        linear.weight[:3, :3] = -10 * torch.eye(3)
        linear.weight[:3, 6:] = 10 * torch.eye(3)
    return actor


@needs_panda
@pytest.mark.parametrize("make", ACTORS)
def test_gym_loop_equals_the_torchrl_loop_on_a_goal_env(monkeypatch, make) -> None:
    """Returns, success flags (some episodes reach the goal, some do not) and RNG state.

    panda-gym draws each unseeded reset's goals from a generator seeded by the OS, so
    the test seeds those draws 0, 1, 2, ... for each of the two evaluations.
    """
    import panda_gym.envs.core as panda_core
    from gymnasium.utils import seeding

    from tqc_rl.goals.env import make_goal_env

    draws = itertools.count()
    fake = types.SimpleNamespace(
        np_random=lambda seed=None: seeding.np_random(next(draws) if seed is None else seed)
    )
    monkeypatch.setattr(panda_core, "seeding", fake)
    fast_env, reference_env = make_goal_env("PandaReach-v3", 3), make_goal_env("PandaReach-v3", 3)
    assert gym_loop(fast_env) is not None
    torch.manual_seed(0)
    actors = [reaching_actor(make, fast_env), make(9, fast_env.action_spec, num_cells=(8,))]
    flags = []
    for actor in actors:
        draws = itertools.count()
        fast = evaluate(fast_env, actor, 3, CPU)
        draws = itertools.count()
        reference = torchrl_evaluate(monkeypatch, reference_env, actor, 3, CPU)
        assert_same(fast, reference)
        assert gym_rng_state(fast_env) == gym_rng_state(reference_env)
        flags.append(fast.success)
    assert flags[0].dtype == torch.bool and flags[0].any() and not flags[1].all()

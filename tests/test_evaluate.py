"""evaluate() against TorchRL's own rollout of the deterministic policy: the same returns,
success flags and eval-env RNG state, bit for bit."""

from __future__ import annotations

import importlib.util
import itertools
import types

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tqc_rl.envs import EpisodeReplay, gym_rng_state, make_env
from tqc_rl.evaluation import Evaluation, evaluate
from tqc_rl.modules import make_actor, make_deterministic_actor

CPU = torch.device("cpu")
ACTORS = [make_actor, make_deterministic_actor]


def rollout_evaluate(env, actor, episodes: int) -> Evaluation:
    """The reference: TorchRL's ``env.rollout`` of ``actor`` under
    ``ExplorationType.DETERMINISTIC``, one whole episode at a time."""
    returns, success = [], []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            rollout = env.rollout(1_000_000, actor, break_when_any_done=True)
            returns.append(rollout["next", "reward"].sum())
            if ("next", "is_success") in rollout.keys(True):
                success.append(rollout["next", "is_success"][-1].reshape(()))
    return Evaluation(torch.stack(returns), torch.stack(success) if success else None)


def assert_same(found: Evaluation, reference: Evaluation) -> None:
    assert torch.equal(found.returns, reference.returns)
    if reference.success is None:
        assert found.success is None
    else:
        assert torch.equal(found.success, reference.success)


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Pendulum-v1"])
@pytest.mark.parametrize("make", ACTORS)
def test_evaluate_is_torchrls_deterministic_rollout(env_id: str, make) -> None:
    """Hopper terminates early, Pendulum runs to its time limit; the RNG of the eval env
    (what a checkpoint stores) ends where TorchRL's rollout leaves it."""
    env, reference_env = make_env(env_id, seed=3), make_env(env_id, seed=3)
    torch.manual_seed(0)
    actor = make(env.observation_spec["observation"].shape[-1], env.action_spec)
    found = evaluate(env, actor, 3, CPU)
    assert_same(found, rollout_evaluate(reference_env, actor, 3))
    assert found.success is None and len(set(found.returns.tolist())) == 3
    assert gym_rng_state(env) == gym_rng_state(reference_env)
    assert_same(evaluate(env, actor, 2, CPU), rollout_evaluate(reference_env, actor, 2))


def test_an_env_recording_its_episode_records_what_evaluation_steps() -> None:
    """An env with an ``EpisodeReplay`` (a training env) records the last episode's actions,
    for its checkpoint."""
    env = make_env("Pendulum-v1", seed=3)
    env.append_transform(EpisodeReplay())
    actor = make_deterministic_actor(3, env.action_spec, num_cells=(8,))
    reference = rollout_evaluate(make_env("Pendulum-v1", seed=3), actor, 1)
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
def test_evaluate_is_torchrls_rollout_on_a_goal_env(monkeypatch, make) -> None:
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
    env, reference_env = make_goal_env("PandaReach-v3", 3), make_goal_env("PandaReach-v3", 3)
    torch.manual_seed(0)
    actors = [reaching_actor(make, env), make(9, env.action_spec, num_cells=(8,))]
    flags = []
    for actor in actors:
        draws = itertools.count()
        found = evaluate(env, actor, 3, CPU)
        draws = itertools.count()
        assert_same(found, rollout_evaluate(reference_env, actor, 3))
        assert gym_rng_state(env) == gym_rng_state(reference_env)
        flags.append(found.success)
    assert flags[0].dtype == torch.bool and flags[0].any() and not flags[1].all()

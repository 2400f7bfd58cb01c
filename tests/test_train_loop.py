"""The loop's order in an iteration (sample, act, start the update, step the env, store),
and its evaluation."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tqc_rl.acting import exploratory_action, reparameterized_action
from tqc_rl.envs import make_env
from tqc_rl.evaluation import evaluate
from tqc_rl.modules import make_actor, make_deterministic_actor
from tqc_rl.train.algorithms import EnvSpecs, build_algorithm
from tqc_rl.train.config import TrainConfig, apply_overrides
from tqc_rl.train.loop import Trainer
from tqc_rl.train.recipes import get_recipe

BATCH = 16


def small_trainer(root: Path, *extra: str) -> Trainer:
    overrides = [
        "networks.actor_cells=16,16",
        "networks.critic_cells=16,16",
        f"replay.batch_size={BATCH}",
        "replay.capacity=200",
        "eval.interval=1000",
        "checkpoint.interval=1000",
        "logging.interval=1000",
        "logging.progress_bar=false",
        f"logging.root={root}",
        "total_steps=1000",
        "env.id=Hopper-v5",
        *extra,
    ]
    return Trainer(apply_overrides(get_recipe("quick").build()[0], overrides))


def record_events(trainer: Trainer) -> list[tuple[str, int]]:
    """Log ``("update", stored transitions)`` and ``("env step", stored transitions)`` (the
    Gymnasium env's step, which the loop's stepper and TorchRL's both call)."""
    events: list[tuple[str, int]] = []
    updater, gym_env = trainer.algorithm.updater, trainer.env.base_env._env
    update, env_step = updater.step, gym_env.step

    def logged_update(batch):
        events.append(("update", len(trainer.buffer)))
        assert torch.is_grad_enabled()  # although the policy acts under no_grad
        return update(batch)

    def logged_env_step(action):
        events.append(("env step", len(trainer.buffer)))
        return env_step(action)

    updater.step, gym_env.step = logged_update, logged_env_step
    return events


def test_the_update_starts_between_the_action_and_the_env_step(tmp_path: Path) -> None:
    trainer = small_trainer(tmp_path)
    try:
        events = record_events(trainer)
        trainer.run(until=BATCH + 3)
    finally:
        trainer.close()
    # no update until batch_size transitions are stored; then each iteration updates on
    # the transitions stored so far, before its env step
    assert events[:BATCH] == [("env step", n) for n in range(BATCH)]
    assert events[BATCH:] == [
        (name, n) for n in range(BATCH, BATCH + 3) for name in ("update", "env step")
    ]
    assert trainer.updates == 3


def test_the_update_batch_carries_the_losses_draws(tmp_path: Path) -> None:
    trainer = small_trainer(tmp_path)
    try:
        trainer.run(until=BATCH)
        state = trainer.generator.get_state()
        torch.manual_seed(123)
        global_state = torch.get_rng_state()
        batch = trainer.sample_update_batch()
        assert torch.equal(torch.get_rng_state(), global_state)  # the loop's own generator
        key = trainer.algorithm.updater.loss.tensor_keys.action_noise
        assert batch[key].shape == batch["next", key].shape == (BATCH, 3)
        trainer.generator.set_state(state)
        indices = torch.randint(0, BATCH, (BATCH,), generator=trainer.generator)
        assert (batch["index"] == indices).all()  # the indices first, then the target's, ...
        assert (batch["next", key] == torch.randn(BATCH, 3, generator=trainer.generator)).all()
        assert (batch[key] == torch.randn(BATCH, 3, generator=trainer.generator)).all()
    finally:
        trainer.close()


def test_a_seeds_draws_do_not_depend_on_the_global_generators(tmp_path: Path) -> None:
    """Two runs of one seed, the global generators scrambled between iterations of one."""
    first, second = small_trainer(tmp_path / "a"), small_trainer(tmp_path / "b")
    try:
        for step in range(BATCH + 4):
            torch.manual_seed(1000 + step)  # what another seed in the process would do
            first.iterate()
            second.iterate()
        stored = [t.buffer.data[: len(t.buffer)] for t in (first, second)]
        assert (stored[0] == stored[1]).all()
        for a, b in zip(first.algorithm.policy.parameters(), second.algorithm.policy.parameters()):
            assert torch.equal(a, b)
    finally:
        first.close()
        second.close()


@pytest.mark.parametrize("make", [make_actor, make_deterministic_actor])
def test_evaluation_returns_those_of_a_deterministic_rollout(make) -> None:
    """evaluate's lean loop against TorchRL's ``env.rollout`` of the same policy."""
    torch.manual_seed(0)
    spec = make_env("Hopper-v5", seed=0).action_spec
    actor = make(11, spec, num_cells=(16, 16))
    reference_env = make_env("Hopper-v5", seed=7)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollouts = [
            reference_env.rollout(10**9, policy=actor, break_when_any_done=True) for _ in range(3)
        ]
    returns = evaluate(make_env("Hopper-v5", seed=7), actor, 3, torch.device("cpu")).returns
    assert torch.equal(returns, torch.stack([r["next", "reward"].sum() for r in rollouts]))
    assert len(set(returns.tolist())) == 3  # three episodes from three different resets


@pytest.mark.parametrize("algorithm", ["tqc", "td3"])
def test_the_exploratory_action_is_the_policy_with_the_given_noise(algorithm: str) -> None:
    torch.manual_seed(0)
    spec = make_env("Hopper-v5", seed=0).action_spec
    config = apply_overrides(TrainConfig(), [f"algorithm={algorithm}", "networks.actor_cells=16"])
    built = build_algorithm(config, EnvSpecs(11, spec))
    observation = TensorDict({"observation": torch.randn(4000, 11)}, [4000])
    noise = torch.randn(4000, 3)
    with torch.no_grad():
        action = exploratory_action(built.policy, observation, noise, built.exploration_sigma)
        if algorithm == "tqc":  # tanh(loc + scale * noise), the loss's sample for that noise
            with set_exploration_type(ExplorationType.RANDOM):
                dist = built.policy.get_dist(observation)
            loc, scale = dist.base_dist.mean, dist.base_dist.stddev
            torch.testing.assert_close(action, torch.tanh(loc + scale * noise))
            # bit for bit the distribution's own sample, saturated actions included
            assert torch.equal(action, reparameterized_action(dist, noise)[0])
            saturated = exploratory_action(built.policy, observation, 50 * noise)
            assert torch.equal(saturated, reparameterized_action(dist, 50 * noise)[0])
            assert (saturated.abs() > 1 - 1e-5).any() and (saturated.abs() < 1).all()
        else:  # TD3: the actor's action, 0.1 * noise added, clamped to the unit box
            clean = built.policy(observation)["action"]
            torch.testing.assert_close(action, (clean + 0.1 * noise).clamp(-1, 1))
            inside = (action.abs() < 1).all(-1)
            assert 0.09 < (action - clean)[inside].std().item() < 0.11
    assert action.abs().max() <= 1

"""Actions live in [-1, 1] (the official code's RescaleAction), whatever the env's bounds."""

import copy
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import assert_checkpoint_refused, transition_batch
from torchrl.data import Bounded

from tqc_rl import TQCLoss, make_actor, make_critic
from tqc_rl.cli import main
from tqc_rl.envs import (
    UnitActionWrapper,
    gymnasium_env,
    make_env,
    make_gym_env,
    scale_unit_action,
)
from tqc_rl.objectives import EnsembleSACLoss, auto_target_entropy
from tqc_rl.train.config import apply_overrides
from tqc_rl.train.loop import Trainer
from tqc_rl.train.recipes import get_recipe
from tqc_rl.train.rundir import CHECKPOINT_FILE

OBS = 5
# Humanoid-v5's bounds (+-0.4 over 17 dimensions), Pendulum-v1's (+-2), and a lopsided box.
BOUNDS = [
    (torch.full((17,), -0.4), torch.full((17,), 0.4)),
    (torch.full((1,), -2.0), torch.full((1,), 2.0)),
    (torch.tensor([0.1, -3.0, -0.25]), torch.tensor([0.7, 1.0, 0.5])),
]


@pytest.mark.parametrize("loss_class", [TQCLoss, EnsembleSACLoss])
@pytest.mark.parametrize("low, high", BOUNDS)
def test_auto_target_gives_the_unit_space_temperature(loss_class, low, high) -> None:
    """Same policy, scaled to ``[low, high]`` or in ``[-1, 1]``: same alpha loss and gradient."""
    action_dim = low.numel()
    torch.manual_seed(0)
    scaled_actor = make_actor(OBS, Bounded(low, high, (action_dim,)), num_cells=(32,))
    unit_spec = Bounded(-1.0, 1.0, (action_dim,))
    unit_actor = make_actor(OBS, unit_spec, num_cells=(32,))
    unit_actor.load_state_dict(scaled_actor.state_dict())
    critic = make_critic(OBS, unit_spec, n_critics=2, n_quantiles=5, num_cells=(32,))
    extra = {"top_quantiles_to_drop_per_net": 1} if loss_class is TQCLoss else {"quantile": True}
    scaled = loss_class(scaled_actor, critic, alpha_init=0.3, **extra)
    unit = loss_class(unit_actor, copy.deepcopy(critic), alpha_init=0.3, **extra)
    log_scale = torch.log((high.double() - low.double()) / 2).sum().item()
    assert unit.target_entropy.item() == -action_dim
    assert scaled.target_entropy.item() == pytest.approx(-action_dim + log_scale, abs=1e-5)
    assert auto_target_entropy(Bounded(low, high, (action_dim,))) == pytest.approx(
        -action_dim + log_scale, abs=1e-9
    )
    results = []
    for loss in (scaled, unit):
        loss.make_value_estimator(gamma=0.99)
        torch.manual_seed(1)  # the same pre-tanh draws for both
        out = loss(transition_batch(32, OBS, action_dim))
        (gradient,) = torch.autograd.grad(out["loss_alpha"], loss.log_alpha)
        results.append((out["loss_alpha"], gradient, out["entropy"]))
    (scaled_loss, scaled_grad, scaled_entropy), (unit_loss, unit_grad, unit_entropy) = results
    torch.testing.assert_close(scaled_loss, unit_loss, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(scaled_grad, unit_grad, rtol=1e-5, atol=1e-5)
    # the log-probs themselves differ by the log-scale: the correction is not a no-op
    assert (scaled_entropy - unit_entropy).item() == pytest.approx(log_scale, abs=1e-3)


@pytest.mark.parametrize("low, high", BOUNDS)
def test_saturated_unit_action_maps_to_the_bound_exactly(low, high) -> None:
    ones = torch.ones_like(low)
    assert torch.equal(scale_unit_action(ones, low, high), high)
    assert torch.equal(scale_unit_action(-ones, low, high), low)
    assert torch.equal(scale_unit_action(3 * ones, low, high), high)  # beyond: clipped
    assert torch.equal(scale_unit_action(-3 * ones, low, high), low)
    middle = scale_unit_action(torch.zeros_like(low), low, high)
    torch.testing.assert_close(middle, (low + high) / 2)
    inside = scale_unit_action(torch.rand(1000, low.numel()) * 2 - 1, low, high)
    assert bool(((inside >= low) & (inside <= high)).all())


@pytest.mark.parametrize("env_id, bound", [("Humanoid-v5", 0.4), ("InvertedPendulum-v5", 3.0)])
def test_env_acts_in_unit_space_and_the_simulator_sees_its_own_bounds(env_id, bound) -> None:
    env = make_env(env_id, seed=0)
    simulator = env.base_env._env.unwrapped
    spec = env.action_spec
    assert torch.equal(spec.space.low, -torch.ones(spec.shape))
    assert torch.equal(spec.space.high, torch.ones(spec.shape))
    limit = np.float64(np.float32(bound))
    td = env.reset()
    for _ in range(20):
        unit = spec.rand()
        out = env.step(td.set("action", unit))
        assert torch.equal(out["action"], unit)  # the transition keeps the unit action
        np.testing.assert_allclose(simulator.data.ctrl, unit.double().numpy() * limit, atol=1e-7)
        assert np.all(np.abs(simulator.data.ctrl) <= limit)
        td = out["next"].clone()
        if out["next", "done"].any():
            td = env.reset()
    for sign in (1.0, -1.0):
        env.step(env.reset().set("action", sign * torch.ones(spec.shape)))
        assert np.all(simulator.data.ctrl == sign * limit)
    env.close()


def test_gym_wrapper_maps_actions_as_the_training_env_does() -> None:
    env, gym_env = make_env("Humanoid-v5", seed=0), make_gym_env("Humanoid-v5")
    assert isinstance(gym_env, UnitActionWrapper)
    assert np.all(gym_env.action_space.low == -1) and np.all(gym_env.action_space.high == 1)
    bounds = gymnasium_env(env).action_space
    low, high = torch.as_tensor(bounds.low), torch.as_tensor(bounds.high)
    state = env.reset()
    for action in torch.rand(16, 17) * 2.2 - 1.1:  # beyond [-1, 1] too: clamped to the bounds
        expected = scale_unit_action(action, low, high)
        np.testing.assert_array_equal(gym_env.action(action.numpy()), expected.numpy())
        _, state = env.step_and_maybe_reset(state.set("action", action))
        np.testing.assert_array_equal(gymnasium_env(env).data.ctrl, expected.numpy())
    env.close()
    gym_env.close()


def test_training_loop_stores_and_acts_with_unit_actions(tmp_path: Path) -> None:
    config = apply_overrides(
        get_recipe("quick").build()[0],
        ["env.id=InvertedPendulum-v5", "networks.actor_cells=16", "networks.critic_cells=16",
         "replay.batch_size=16", "random_steps=40", "total_steps=80", "eval.interval=1000",
         "checkpoint.interval=1000", "logging.progress_bar=false", f"logging.root={tmp_path}"],
    )  # fmt: skip
    trainer = Trainer(config, tmp_path / "run")
    trainer.run(until=80)  # 40 random actions, then 40 from the policy
    actions = trainer.buffer.data[:80]["action"]
    assert actions.abs().max() <= 1
    assert actions[:40].abs().max() > 0.5  # uniform in [-1, 1], not squeezed into +-1/3
    trainer.close()


@pytest.mark.parametrize("saved", [{"format": "tqc_rl.checkpoint/2", "step": 300}, [1, 2]])
def test_checkpoint_of_another_format_is_one_line_exit_2(saved, tmp_path: Path, capsys) -> None:
    checkpoint = tmp_path / "run" / CHECKPOINT_FILE
    message = f"{re.escape(str(checkpoint))} is not a tqc_rl.checkpoint/4 .*reads only its own"
    assert_checkpoint_refused(main, tmp_path / "run", saved, message, capsys)

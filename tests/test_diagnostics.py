"""Appendix G and H diagnostics: Monte-Carlo estimator, state restoration, plots, CLI."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.wrappers import TimeLimit
from matplotlib.collections import LineCollection, PolyCollection
from tensordict import TensorDict
from torchrl.data import Bounded

from tqc_rl import make_actor
from tqc_rl.cli import main
from tqc_rl.diagnostics.agent import RolloutPolicy, rollout_policy, value_estimate
from tqc_rl.diagnostics.atoms import (
    format_final_shares,
    group_atom_logs,
    plot_atom_groups,
    read_atom_log,
    smooth,
)
from tqc_rl.diagnostics.montecarlo import (
    as_observation,
    min_steps_left,
    rollout_returns,
    sample_state_actions,
)
from tqc_rl.diagnostics.overestimation import measure_overestimation, plot_overestimation
from tqc_rl.diagnostics.simulator import capture_state, restore_state
from tqc_rl.envs import make_env, make_gym_env
from tqc_rl.train import apply_overrides, get_recipe, train
from tqc_rl.train.algorithms import EnvSpecs, build_algorithm
from tqc_rl.train.config import TrainConfig
from tqc_rl.train.rundir import CONFIG_FILE, load_agent


class DriftEnv(gymnasium.Env):
    """Position ``x`` moves by the action; reward ``x`` after the move; ends when ``x >= goal``."""

    observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (1,), np.float64)
    action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, goal: float = math.inf) -> None:
        self.goal = goal
        self.x = 0.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0.0
        return np.array([self.x]), {}

    def step(self, action):
        self.x += float(action[0])
        return np.array([self.x]), self.x, self.x >= self.goal, False, {}


class ConstantPolicy(torch.nn.Module):
    """Always ``action``, with log-probability ``log_prob``."""

    def __init__(self, action: float, log_prob: float) -> None:
        super().__init__()
        self.action, self.log_prob = action, log_prob

    def forward(self, tensordict):
        batch = tensordict.batch_size
        tensordict.set("action", torch.full((*batch, 1), self.action))
        return tensordict.set("action_log_prob", torch.full(batch, self.log_prob))


def drift_envs(count: int, goal: float, max_steps: int) -> list[gymnasium.Env]:
    envs = [TimeLimit(DriftEnv(goal), max_episode_steps=max_steps) for _ in range(count)]
    for env in envs:
        env.reset()
    return envs


def test_rollout_returns_match_closed_form_with_termination_and_time_limit() -> None:
    gamma, policy = 0.9, RolloutPolicy(ConstantPolicy(0.5, -1.25), True, 0.3)
    # first action 1.0 then 0.5 per step: x_t = 1 + 0.5 t. Env 0 terminates at x >= 3
    # (t = 4); env 1 never terminates and is truncated after 7 steps.
    envs = drift_envs(1, 3.0, 100) + drift_envs(1, math.inf, 7)
    rewards, log_probs = rollout_returns(envs, np.ones((2, 1)), policy, gamma)
    for index, steps in enumerate((5, 7)):
        expected_reward = sum(gamma**t * (1.0 + 0.5 * t) for t in range(steps))
        expected_log_prob = sum(gamma**t * -1.25 for t in range(1, steps))
        assert rewards[index] == pytest.approx(expected_reward, rel=1e-12)
        assert log_probs[index] == pytest.approx(expected_log_prob, rel=1e-12)


def test_monte_carlo_mean_of_stochastic_policy_converges_to_its_value() -> None:
    """Random +-1 steps: E[x_t] = a_0, so Q = a_0 sum_t gamma^t over the time limit."""

    class CoinFlip(torch.nn.Module):
        def forward(self, tensordict):
            batch = tensordict.batch_size
            coin = torch.randint(0, 2, (*batch, 1)).float() * 2 - 1
            tensordict.set("action", coin)
            return tensordict.set("action_log_prob", torch.full(batch, math.log(0.5)))

    torch.manual_seed(0)
    gamma, steps, rollouts = 0.95, 20, 4000
    rewards, _ = rollout_returns(
        drift_envs(rollouts, math.inf, steps),
        np.full((rollouts, 1), 0.5),
        RolloutPolicy(CoinFlip(), True, 0.0),
        gamma,
    )
    truth = 0.5 * sum(gamma**t for t in range(steps))
    stderr = rewards.std() / math.sqrt(rollouts)
    assert abs(rewards.mean() - truth) < 4 * stderr
    assert stderr < 0.2 * truth  # the test can detect a wrong mean


class AliveBonus(gymnasium.Wrapper):
    """Reward 1 at every step, never terminated: the value at ``L`` steps to the limit is
    ``(1 - gamma^L) / (1 - gamma)``, against ``1 / (1 - gamma)`` without the limit."""

    def step(self, action):
        observation, _, _, truncated, info = self.env.step(action)
        return observation, 1.0, False, truncated, info


gymnasium.register(
    "AliveBonusSwimmer-v0",
    entry_point=lambda **kwargs: AliveBonus(gymnasium.make("Swimmer-v5", **kwargs).unwrapped),
    max_episode_steps=600,
)


def test_min_steps_left_bounds_the_cut_tail() -> None:
    assert min_steps_left(0.99, 0.01) == 459
    assert 0.99**459 <= 0.01 < 0.99**458
    assert min_steps_left(0.9, 0.5) == 7
    for bad in ({"gamma": 1.0, "tail_tolerance": 0.01}, {"gamma": 0.99, "tail_tolerance": 0}):
        with pytest.raises(ValueError, match="must be in"):
            min_steps_left(**bad)


def test_pairs_near_the_time_limit_are_left_out_known_answer() -> None:
    """Constant reward: the kept pairs' Monte-Carlo returns are within 1% of the true value."""
    gamma, least = 0.99, min_steps_left(0.99, 0.01)
    env = make_gym_env("AliveBonusSwimmer-v0")
    torch.manual_seed(0)
    actor = make_actor(8, Bounded(-1.0, 1.0, (2,)), num_cells=(16,))
    policy = RolloutPolicy(actor, stochastic=True, entropy_weight=0.0)
    draw = sample_state_actions(env, policy, pairs=30, episodes=2, seed=0, min_steps_left=least)
    assert (draw.visited, draw.eligible) == (1200, 2 * (600 - least + 1))
    assert len(draw.samples) == 30 and all(s.steps_left >= least for s in draw.samples)
    envs = [make_gym_env("AliveBonusSwimmer-v0") for _ in draw.samples]
    for rollout_env, sample in zip(envs, draw.samples):
        rollout_env.reset(seed=0)
        restore_state(rollout_env, sample.state)
    first = np.stack([sample.action for sample in draw.samples])
    returns, _ = rollout_returns(envs, first, policy, gamma)
    expected = [(1 - gamma**s.steps_left) / (1 - gamma) for s in draw.samples]
    np.testing.assert_allclose(returns, expected, rtol=1e-9)
    assert returns.min() >= 0.99 / (1 - gamma)  # the tail cut is at most 1% of the value
    by_default = sample_state_actions(env, policy, pairs=30, episodes=2, seed=0)
    assert by_default.min_steps_left == least and by_default.eligible == draw.eligible
    assert [s.steps_left for s in by_default.samples] == [s.steps_left for s in draw.samples]
    unfiltered = sample_state_actions(env, policy, pairs=1200, episodes=2, seed=0, min_steps_left=1)
    assert min(s.steps_left for s in unfiltered.samples) == 1  # without it, pairs reach the end
    with pytest.raises(ValueError, match="at least 459 steps before the time limit"):
        sample_state_actions(env, policy, pairs=500, episodes=1, seed=0, min_steps_left=least)


def test_restored_hopper_state_reproduces_the_trajectory_bitwise() -> None:
    kwargs = {"max_episode_steps": 60, "terminate_when_unhealthy": False}
    source = gymnasium.make("Hopper-v5", **kwargs)
    source.reset(seed=3)
    actions = np.random.default_rng(0).uniform(-1, 1, (60, 3)).astype(np.float32)
    for action in actions[:25]:
        source.step(action)
    state = capture_state(source)
    expected = [source.step(action) for action in actions[25:]]
    restored = gymnasium.make("Hopper-v5", **kwargs)
    restored.reset(seed=11)  # another initial state, overwritten by the restore
    restore_state(restored, state)
    replayed = [restored.step(action) for action in actions[25:]]
    assert expected[-1][3] and replayed[-1][3]  # truncated by the same time limit
    for (obs, reward, terminated, truncated, _), again in zip(expected, replayed):
        assert np.array_equal(obs, again[0]) and reward == again[1]
        assert (terminated, truncated) == (again[2], again[3])
    with pytest.raises(ValueError, match="MuJoCo"):
        capture_state(gymnasium.make("Pendulum-v1"))


def test_gymnasium_time_limit_keeps_the_private_counters_we_read() -> None:
    """docs/architecture.md's exceptions: ``TimeLimit._elapsed_steps`` and
    ``_max_episode_steps`` (simulator.py, montecarlo.py) count as we assume."""
    env = gymnasium.make("Hopper-v5", max_episode_steps=7)
    limit = env
    while not isinstance(limit, TimeLimit):
        limit = limit.env
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    assert (limit._elapsed_steps, limit._max_episode_steps) == (3, 7)
    limit._elapsed_steps = 6  # what restore_state writes: the next step is the last
    assert env.step(env.action_space.sample())[3]


def test_observations_are_preprocessed_like_the_training_env() -> None:
    torch_env = make_env("Hopper-v5", seed=5)
    expected = torch_env.reset()["observation"]
    gym_observation = torch_env.base_env._env.unwrapped._get_obs()  # the same state, float64
    observation = as_observation(gym_observation)
    assert gym_observation.dtype == np.float64
    assert observation.dtype == expected.dtype and torch.equal(observation, expected)


def test_value_estimate_per_loss_type() -> None:
    spec = Bounded(-1.0, 1.0, (2,))
    observation, action = torch.randn(7, 3), spec.rand((7,))
    for name in ("TQC-small", "SAC", "QTD3"):
        config = apply_overrides(TrainConfig(), [f"variant={name}", "networks.n_critics=3"])
        loss = build_algorithm(config, EnvSpecs(3, spec)).updater.loss
        with loss.qvalue_network_params.to_module(loss.qvalue_network):
            inputs = TensorDict({"observation": observation, "action": action}, [7])
            atoms = loss.qvalue_network(inputs)["state_action_value"]
        expected = {
            "TQC-small": atoms.mean((-2, -1)),  # all N * M atoms
            "SAC": atoms.mean(-1).amin(-1),  # min over critics
            "QTD3": atoms[:, 0].mean(-1),  # TD3's actor uses the first critic
        }[name]
        assert torch.allclose(value_estimate(loss, observation, action), expected)


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two InvertedPendulum runs (N=2, N=3) and one Pendulum run, a few hundred steps each."""
    root = tmp_path_factory.mktemp("runs")
    common = ["total_steps=250", "networks.actor_cells=16,16", "networks.critic_cells=16,16",
              "replay.batch_size=32", "logging.interval=20", "logging.progress_bar=false",
              "eval.interval=125", "eval.episodes=1", "checkpoint.interval=250"]  # fmt: skip
    settings = {
        "n2": ["env.id=InvertedPendulum-v5", "networks.n_critics=2"],
        "n3": ["env.id=InvertedPendulum-v5", "networks.n_critics=3", "seed=1"],
        "pendulum": ["env.id=Pendulum-v1", "total_steps=40", "logging.interval=1000"],
    }
    runs = {}
    for name, overrides in settings.items():
        config = apply_overrides(get_recipe("quick").build()[0], common + overrides)
        runs[name] = train(config, root / name).run_dir
    return runs


def test_overestimation_cli_writes_distribution_and_figure(tiny_runs, tmp_path, capsys) -> None:
    output = tmp_path / "overestimation.png"
    runs = [str(tiny_runs["n2"]), str(tiny_runs["n3"])]
    options = ["--pairs", "5", "--rollouts", "3", "--episodes", "2"]
    assert main(["overestimation", *runs, *options, "--workers", "2", "-o", str(output)]) == 0
    assert output.stat().st_size > 0
    assert "n_critics=2: Delta" in capsys.readouterr().out
    with open(output.with_suffix(".csv")) as file:
        table = list(csv.DictReader(file))
    assert len(table) == 10 and {row["variant"] for row in table} == {"n_critics=2", "n_critics=3"}
    rows = measure_overestimation(runs, pairs=5, rollouts=3, episodes=2, workers=1)
    for row, written in zip(rows, table):  # the same numbers with one or two processes
        assert float(written["delta"]) == row.delta
        assert row.delta == pytest.approx(row.q_hat - row.q_mc)
        assert row.min_steps_left == 459 <= row.steps_left <= 1000 and row.rollouts == 3
        assert row.eligible_states <= row.visited_states
    agent = load_agent(tiny_runs["n2"], device="cpu")
    assert rollout_policy(agent).entropy_weight == pytest.approx(agent.loss.alpha.item())
    assert json.loads((tiny_runs["n2"] / "summary.json").read_text())["final_score"] == (
        rows[0].final_return
    )
    figure = plot_overestimation(rows)
    delta_axes, return_axes = figure.axes
    assert [tick.get_text() for tick in delta_axes.get_xticklabels()] == [
        "n_critics=2", "n_critics=3"]  # fmt: skip
    assert sum(isinstance(c, PolyCollection) for c in delta_axes.collections) == 2  # violins
    means = next(c for c in delta_axes.collections if isinstance(c, LineCollection))
    drawn_means = sorted(segment[0][1] for segment in means.get_segments())
    group_means = sorted(np.mean([r.delta for r in rows if r.variant == v]) for v in
                         ("n_critics=2", "n_critics=3"))  # fmt: skip
    assert drawn_means == pytest.approx(group_means)
    finals = return_axes.collections[0].get_offsets()[:, 1]
    assert finals.tolist() == pytest.approx([rows[0].final_return])


def test_plot_atoms_draws_sorted_and_unsorted_shares(tiny_runs, tmp_path, capsys) -> None:
    output = tmp_path / "atoms.png"
    runs = [str(tiny_runs["n2"]), str(tiny_runs["n3"])]
    assert main(["plot-atoms", *runs, "--window", "3", "-o", str(output)]) == 0
    assert output.stat().st_size > 0
    printed = capsys.readouterr().out
    assert "N=2, M=25, d=2, sorted (Figure 20): ours" in printed and "paper 65% / 35%" in printed
    logs = [read_atom_log(run) for run in runs]
    groups = group_atom_logs(logs, window=3)
    assert [group.n_critics for group in groups] == [2, 3]
    figure = plot_atom_groups(groups)
    axes = np.array(figure.axes).reshape(2, 2)
    for column, log in enumerate(logs):
        for row, name in enumerate(("dropped_atoms_sorted", "dropped_atoms")):
            lines = axes[row, column].get_lines()
            assert len(lines) == log.n_critics
            for critic, line in enumerate(lines):
                assert np.array_equal(line.get_xdata(), log.steps)
                expected = smooth(log.shares[name], 3)[:, critic]
                assert np.allclose(line.get_ydata(), expected)
        sorted_shares = log.shares["dropped_atoms_sorted"]
        assert np.all(np.diff(sorted_shares, axis=1) <= 1e-6)  # ranks in descending order
        assert np.allclose(sorted_shares.sum(1), 1.0, atol=1e-5)
        assert np.allclose(log.shares["dropped_atoms"].sum(1), 1.0, atol=1e-5)
    assert "N=3, M=25, d=2" in format_final_shares(groups)


def test_smooth_is_a_trailing_mean() -> None:
    values = np.array([[1.0], [3.0], [5.0], [7.0]])
    assert smooth(values, 2)[:, 0].tolist() == [1.0, 2.0, 4.0, 6.0]


def test_cli_rejects_bad_input(tiny_runs, tmp_path, capsys) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    no_checkpoint = tmp_path / "no_checkpoint"
    no_checkpoint.mkdir()
    (no_checkpoint / CONFIG_FILE).write_text((tiny_runs["n2"] / CONFIG_FILE).read_text())
    cases = {
        ("overestimation", str(tmp_path / "missing")): "no run directory",
        ("overestimation", str(empty)): "is not a run directory",
        ("overestimation", str(no_checkpoint)): "no checkpoint",
        ("overestimation", str(tiny_runs["pendulum"])): "MuJoCo",
        ("overestimation", str(tiny_runs["n2"]), "--pairs", "0"): "pairs must be >= 1",
        ("plot-atoms", str(tiny_runs["pendulum"])): "no dropped-atom metrics",
        ("plot-atoms", str(tiny_runs["n2"]), "--window", "0"): "window must be >= 1",
    }
    for argv, message in cases.items():
        assert main([*argv, "-o", str(tmp_path / "out.png")]) == 2, argv
        error = capsys.readouterr().err
        assert message in error and error.count("\n") == 1, (argv, error)

"""Appendix G: Monte-Carlo measurement of overestimation in MuJoCo.

For each trained agent, :func:`measure_overestimation` draws state-action pairs from fresh
episodes of its policy, estimates their values by rollouts from the restored simulator
(:mod:`tqc_rl.diagnostics.montecarlo`), and compares the agent's own estimate
``Qhat(s, a)`` with the Monte-Carlo one; :func:`write_estimates` writes the rows as CSV
and :func:`plot_overestimation` draws Figure 19's layout.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from tqc_rl.diagnostics.agent import rollout_policy, value_estimate
from tqc_rl.diagnostics.montecarlo import (
    ENVS_PER_TASK,
    PairDraw,
    RolloutTask,
    min_steps_left,
    run_tasks,
    sample_state_actions,
)
from tqc_rl.diagnostics.simulator import check_mujoco
from tqc_rl.envs import make_gym_env
from tqc_rl.overrides import differing_keys, flatten
from tqc_rl.train.config import TrainConfig
from tqc_rl.train.rundir import load_agent

if TYPE_CHECKING:  # imported where a figure is drawn: the CLI starts without matplotlib
    from matplotlib.figure import Figure

# Config keys that do not change what an agent learns (left out of variant labels).
_IRRELEVANT_KEY_PREFIXES = ("seed", "device", "num_threads", "logging.", "checkpoint.", "eval.")


@dataclass
class PairEstimate:
    """One row of the Appendix G distribution (one state-action pair of one agent).

    ``q_mc`` is the Monte-Carlo estimate of what the critic estimates (entropy terms
    included for maximum-entropy agents), ``q_mc_reward`` its rewards-only part;
    ``delta = q_hat - q_mc`` and ``delta_reward = q_hat - q_mc_reward``. The agent's pairs
    were drawn from ``eligible_states`` of its ``visited_states`` states, those at least
    ``min_steps_left`` steps before the time limit (:class:`PairDraw`).
    """

    variant: str
    run_dir: str
    seed: int
    env_step: int
    final_return: float | None
    pair: int
    steps_left: int
    min_steps_left: int
    eligible_states: int
    visited_states: int
    rollouts: int
    entropy_weight: float
    q_hat: float
    q_mc: float
    q_mc_std: float
    q_mc_reward: float
    delta: float
    delta_reward: float


def variant_labels(configs: Sequence[TrainConfig]) -> list[str]:
    """A label per config: the settings that tell its variant apart from the others.

    Configs that differ only in seed, device, logging, checkpoint or evaluation settings
    share a label (the recipe name when all of them do).
    """
    differing = [key for key in differing_keys(configs)
                 if not key.startswith(_IRRELEVANT_KEY_PREFIXES)]  # fmt: skip
    if not differing:
        return [config.recipe for config in configs]
    settings = [flatten(config) for config in configs]
    return [", ".join(f"{key.rpartition('.')[2]}={s[key]}" for key in differing) for s in settings]


def measure_overestimation(
    run_dirs: Sequence[str | Path],
    *,
    pairs: int = 100,
    rollouts: int = 20,
    episodes: int = 10,
    workers: int = 1,
    seed: int = 0,
    tail_tolerance: float = 0.01,
) -> list[PairEstimate]:
    """``Delta(s, a) = Qhat(s, a) - Q_MC(s, a)`` for ``pairs`` pairs of each run's agent.

    Pairs come from ``episodes`` fresh episodes of each agent's policy
    (:func:`~tqc_rl.diagnostics.montecarlo.sample_state_actions`), from the states far
    enough from the time limit that a rollout cut there misses at most ``tail_tolerance``
    of the value (:func:`~tqc_rl.diagnostics.montecarlo.min_steps_left` with the run's
    gamma); ``Q_MC`` averages ``rollouts`` rollouts
    (:func:`~tqc_rl.diagnostics.montecarlo.rollout_returns`, one when the policy is
    deterministic) discounted with the run's gamma; ``Qhat`` is
    :func:`~tqc_rl.diagnostics.agent.value_estimate`. Rollouts run
    in ``workers`` processes (one torch thread each); the result does not depend on
    ``workers``. Raises ``ValueError`` for a run that is missing, has no checkpoint or
    trains on an environment that is not a Gymnasium MuJoCo one.
    """
    for name, value in (("pairs", pairs), ("rollouts", rollouts), ("episodes", episodes),
                        ("workers", workers)):  # fmt: skip
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    agents = [load_agent(run_dir, device="cpu") for run_dir in run_dirs]
    for agent in agents:
        env = make_gym_env(agent.config.env.id)
        check_mujoco(env)
        env.close()
    labels = variant_labels([agent.config for agent in agents])
    policies = [rollout_policy(agent) for agent in agents]
    tasks: list[RolloutTask] = []
    draws: list[PairDraw] = []
    for agent_index, (agent, policy) in enumerate(zip(agents, policies)):
        torch.manual_seed(seed)
        env = make_gym_env(agent.config.env.id)
        least = min_steps_left(agent.config.loss.gamma, tail_tolerance)
        draw = sample_state_actions(env, policy, pairs, episodes, seed, min_steps_left=least)
        env.close()
        draws.append(draw)
        samples = draw.samples
        agent_rollouts = rollouts if policy.stochastic else 1
        per_task = max(1, ENVS_PER_TASK // agent_rollouts)
        for start in range(0, pairs, per_task):
            task_seed = int(np.random.SeedSequence([seed, agent_index, start]).generate_state(1)[0])
            tasks.append(RolloutTask(agent.config.env.id, policy, samples[start : start + per_task],
                               agent_rollouts, agent.config.loss.gamma, task_seed))  # fmt: skip
    estimates = iter(np.concatenate(run_tasks(tasks, workers)))
    rows = []
    for agent, label, policy, draw in zip(agents, labels, policies, draws):
        observations = torch.as_tensor(np.stack([s.observation for s in draw.samples]))
        actions = torch.as_tensor(np.stack([s.action for s in draw.samples]))
        q_hat = value_estimate(agent.loss, observations, actions).double().numpy()
        for index, (sample, q_hat_value) in enumerate(zip(draw.samples, q_hat.tolist())):
            reward_mean, log_prob_mean, soft_std = next(estimates).tolist()
            q_mc = reward_mean - policy.entropy_weight * log_prob_mean
            rows.append(PairEstimate(
                variant=label, run_dir=str(agent.run_dir), seed=agent.config.seed,
                env_step=agent.step, final_return=agent.final_return, pair=index,
                steps_left=sample.steps_left, min_steps_left=draw.min_steps_left,
                eligible_states=draw.eligible, visited_states=draw.visited,
                rollouts=rollouts if policy.stochastic else 1,
                entropy_weight=policy.entropy_weight, q_hat=q_hat_value, q_mc=q_mc,
                q_mc_std=soft_std, q_mc_reward=reward_mean, delta=q_hat_value - q_mc,
                delta_reward=q_hat_value - reward_mean,
            ))  # fmt: skip
    return rows


def write_estimates(rows: Sequence[PairEstimate], path: str | Path) -> None:
    """Write ``rows`` as CSV with a header (the :class:`PairEstimate` fields)."""
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, [item.name for item in dataclasses.fields(PairEstimate)])
        writer.writeheader()
        writer.writerows(dataclasses.asdict(row) for row in rows)


def group_by_variant(rows: Sequence[PairEstimate]) -> dict[str, list[PairEstimate]]:
    """Rows per variant label, in first-seen order."""
    groups: dict[str, list[PairEstimate]] = {}
    for row in rows:
        groups.setdefault(row.variant, []).append(row)
    return groups


def plot_overestimation(rows: Sequence[PairEstimate], output: str | Path | None = None) -> Figure:
    """Figure 19's layout: per variant, a violin of ``delta`` (blue, its mean a bar) and
    the agents' final returns (red, right axis; the mean a bar). Saved to ``output`` if given.
    """
    from matplotlib.figure import Figure

    groups = group_by_variant(rows)
    positions = np.arange(1, len(groups) + 1)
    figure = Figure(figsize=(max(5.5, 1.8 * len(groups) + 2.5), 4.5))
    delta_axes = figure.add_subplot()
    violins = delta_axes.violinplot(
        [[row.delta for row in group] for group in groups.values()],
        positions=positions,
        showmeans=True,
        showextrema=False,
    )
    for body in violins["bodies"]:
        body.set_facecolor("tab:blue")
        body.set_alpha(0.5)
    violins["cmeans"].set_color("tab:blue")
    violins["cmeans"].set_linewidth(2.5)
    delta_axes.axhline(0.0, color="grey", linewidth=0.8, linestyle="--")
    delta_axes.set_ylabel(r"$\Delta(s,a)=\hat Q(s,a)-Q_{MC}(s,a)$", color="tab:blue")
    delta_axes.set_xticks(positions, list(groups), rotation=20, ha="right")
    return_axes = delta_axes.twinx()
    for position, group in zip(positions, groups.values()):
        finals = sorted({(row.run_dir, row.final_return) for row in group
                         if row.final_return is not None})  # fmt: skip
        if finals:
            values = [value for _, value in finals]
            return_axes.scatter([position + 0.35] * len(values), values, color="tab:red", s=14)
            return_axes.hlines(math.fsum(values) / len(values), position + 0.28, position + 0.42,
                               color="tab:red", linewidth=2.5)  # fmt: skip
    return_axes.set_ylabel("final return (deterministic policy)", color="tab:red")
    agents = {row.run_dir for row in rows}
    pairs = len(rows) // max(1, len(agents))
    delta_axes.set_title(f"{pairs} state-action pairs per agent", fontsize="medium")
    figure.tight_layout()
    if output is not None:
        figure.savefig(output, dpi=120)
    return figure

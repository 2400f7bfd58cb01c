"""Appendix G: Monte-Carlo measurement of overestimation in MuJoCo.

For each trained agent, :func:`sample_state_actions` draws state-action pairs from fresh
episodes of its policy and snapshots the simulator; :func:`rollout_returns` restores each
snapshot into several environments and follows the policy to the end of the episode;
:func:`measure_overestimation` compares the agent's own estimate ``Qhat(s, a)`` with the
Monte-Carlo one and :func:`plot_overestimation` draws Figure 19's layout.

The rollouts step raw Gymnasium environments (the ``gymnasium.make`` wrappers the
training env also has, including the ``TimeLimit``, acting in ``[-1, 1]`` through
:func:`~tqc_rl.train.env.make_gym_env` as the training env does) with float32
observations, as the agent saw them through TorchRL's ``DoubleToFloat``.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import math
import multiprocessing
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium
import mujoco
import numpy as np
import torch
from gymnasium.envs.mujoco import MujocoEnv
from gymnasium.wrappers import TimeLimit
from matplotlib.figure import Figure

from tqc_rl.diagnostics.agent import (
    RolloutPolicy,
    load_agent,
    rollout_policy,
    value_estimate,
)
from tqc_rl.train.config import TrainConfig, config_to_dict
from tqc_rl.train.env import make_gym_env

# Environments stepped in lockstep by one task; fixed, so results do not depend on --workers.
ENVS_PER_TASK = 200
# Config keys that do not change what an agent learns (left out of variant labels).
_IRRELEVANT_KEY_PREFIXES = ("seed", "device", "num_threads", "logging.", "checkpoint.", "eval.")


def _time_limit(env: gymnasium.Env) -> TimeLimit:
    wrapper = env
    while isinstance(wrapper, gymnasium.Wrapper):
        if isinstance(wrapper, TimeLimit):
            return wrapper
        wrapper = wrapper.env
    raise ValueError(f"env must have a TimeLimit wrapper (gymnasium.make adds it), got {env}")


def check_mujoco(env: gymnasium.Env) -> MujocoEnv:
    """``env.unwrapped`` if it is a Gymnasium MuJoCo environment, else ``ValueError``."""
    if not isinstance(env.unwrapped, MujocoEnv):
        raise ValueError(
            f"overestimation needs a Gymnasium MuJoCo environment (simulator state to restore), "
            f"got {env.unwrapped.spec.id if env.unwrapped.spec else type(env.unwrapped).__name__}"
        )
    return env.unwrapped


@dataclass(frozen=True)
class SimulatorState:
    """Everything a Gymnasium MuJoCo environment carries from one step to the next.

    ``qpos`` and ``qvel`` alone (``MujocoEnv.set_state``) are not enough for an exact
    restart: MuJoCo's constraint solver starts from ``qacc_warmstart``, and Ant and
    Humanoid read body positions that ``mj_step`` left from its last substep. So the
    whole ``MjData`` is copied, with the environment's RNG and the ``TimeLimit``'s step
    count (``elapsed_steps``), so that a rollout ends at the same time limit.
    """

    data: mujoco.MjData
    np_random_state: dict[str, Any]
    elapsed_steps: int


def capture_state(env: gymnasium.Env) -> SimulatorState:
    """Snapshot of ``env`` (a ``gymnasium.make`` MuJoCo env) that :func:`restore_state` restores."""
    simulator = check_mujoco(env)
    return SimulatorState(
        data=copy.copy(simulator.data),
        np_random_state=copy.deepcopy(simulator.np_random.bit_generator.state),
        elapsed_steps=_time_limit(env)._elapsed_steps,
    )


def restore_state(env: gymnasium.Env, state: SimulatorState) -> None:
    """Put ``env`` (reset at least once, same environment id) exactly into ``state``."""
    simulator = check_mujoco(env)
    mujoco.mj_copyData(simulator.data, simulator.model, state.data)
    simulator.np_random.bit_generator.state = copy.deepcopy(state.np_random_state)
    _time_limit(env)._elapsed_steps = state.elapsed_steps


def as_observation(observation: np.ndarray) -> torch.Tensor:
    """A Gymnasium observation (batch) as the agent saw it: float32 (``DoubleToFloat``)."""
    return torch.as_tensor(np.asarray(observation), dtype=torch.float32)


@dataclass(frozen=True)
class StateActionSample:
    """One state-action pair: the simulator at ``s`` and the action the policy took there.

    ``observation`` ``[O]`` and ``action`` ``[A]`` are float32; ``steps_left`` counts the
    steps to the time limit, the first one (taking ``action``) included.
    """

    state: SimulatorState
    observation: np.ndarray
    action: np.ndarray
    steps_left: int


def min_steps_left(gamma: float, tail_tolerance: float) -> int:
    """Fewest steps before the time limit whose cut tail ``gamma^L`` is ``<= tail_tolerance``.

    A rollout from a state ``L`` steps before the limit misses at most ``gamma^L`` of an
    infinite-horizon value (rewards bounded by the value's scale): ``L = 459`` for
    ``gamma = 0.99`` and ``tail_tolerance = 0.01``.
    """
    if not 0 < gamma < 1:
        raise ValueError(f"gamma must be in (0, 1) to bound the cut tail, got {gamma}")
    if not 0 < tail_tolerance < 1:
        raise ValueError(f"tail_tolerance must be in (0, 1), got {tail_tolerance}")
    steps = math.ceil(math.log(tail_tolerance) / math.log(gamma))
    return steps + (gamma**steps > tail_tolerance)  # guard the float rounding of the ceil


@dataclass
class PairDraw:
    """The pairs :func:`sample_state_actions` drew, and from how many states.

    ``eligible`` counts the visited states with at least ``min_steps_left`` steps to the
    time limit; the pairs are a uniform sample of those.
    """

    samples: list[StateActionSample]
    visited: int
    eligible: int
    min_steps_left: int


def sample_state_actions(
    env: gymnasium.Env,
    policy: RolloutPolicy,
    pairs: int,
    episodes: int,
    seed: int,
    *,
    min_steps_left: int = 1,
) -> PairDraw:
    """``pairs`` pairs drawn uniformly from the states of ``episodes`` episodes of ``policy``.

    Episodes start from ``env.reset(seed=seed + i)``; the pairs are a uniform reservoir
    sample (without replacement) of the visited ``(s, a)`` with at least
    ``min_steps_left`` steps to the time limit (the first one included), drawn with
    ``seed``. Raises ``ValueError`` when the episodes visit fewer such states than
    ``pairs``.
    """
    if pairs < 1 or episodes < 1 or min_steps_left < 1:
        raise ValueError(
            f"pairs, episodes and min_steps_left must be >= 1, got {pairs}, {episodes} and "
            f"{min_steps_left}"
        )
    limit = _time_limit(env)
    rng = np.random.default_rng(seed)
    reservoir: list[StateActionSample] = []
    visited = eligible = 0
    for episode in range(episodes):
        observation, _ = env.reset(seed=seed + episode)
        done = False
        while not done:
            action = policy(as_observation(observation)[None])[0][0].numpy()
            steps_left = limit._max_episode_steps - limit._elapsed_steps
            visited += 1
            if steps_left >= min_steps_left:
                slot = eligible if eligible < pairs else int(rng.integers(eligible + 1))
                eligible += 1
                if slot < pairs:
                    sample = StateActionSample(
                        state=capture_state(env),
                        observation=as_observation(observation).numpy(),
                        action=action,
                        steps_left=steps_left,
                    )
                    if slot == len(reservoir):
                        reservoir.append(sample)
                    else:
                        reservoir[slot] = sample
            observation, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
    if eligible < pairs:
        raise ValueError(
            f"{episodes} episodes visited {eligible} states at least {min_steps_left} steps "
            f"before the time limit ({visited} in all), fewer than pairs={pairs}"
        )
    return PairDraw(reservoir, visited, eligible, min_steps_left)


def rollout_returns(
    envs: Sequence[gymnasium.Env],
    first_actions: np.ndarray,
    policy: RolloutPolicy,
    gamma: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Discounted sums of one rollout per environment, all stepped in lockstep.

    Environment ``e`` takes ``first_actions[e]`` (``[E, A]``) in its current state, then
    follows ``policy`` until it terminates or its ``TimeLimit`` truncates. Returns the
    discounted rewards ``sum_{t>=0} gamma^t r_t`` ``[E]`` and the discounted log-probs of
    the policy's actions ``sum_{t>=1} gamma^t log pi(a_t|s_t)`` ``[E]`` (float64).
    """
    rewards = np.zeros(len(envs))
    log_probs = np.zeros(len(envs))
    active = np.arange(len(envs))
    actions = np.asarray(first_actions, dtype=np.float32)
    discount = 1.0
    while len(active):
        observations, still_active = [], []
        for index, action in zip(active, actions):
            observation, reward, terminated, truncated, _ = envs[index].step(action)
            rewards[index] += discount * reward
            if not (terminated or truncated):
                observations.append(observation)
                still_active.append(index)
        active = np.asarray(still_active, dtype=np.int64)
        discount *= gamma
        if len(active):
            action_batch, log_prob = policy(as_observation(np.stack(observations)))
            actions = action_batch.numpy()
            log_probs[active] += discount * log_prob.double().numpy()
    return rewards, log_probs


class _EnvPool:
    """Environments kept for reuse across tasks, per environment id (``reset`` once)."""

    def __init__(self) -> None:
        self._envs: dict[str, list[gymnasium.Env]] = {}

    def get(self, env_id: str, count: int) -> list[gymnasium.Env]:
        envs = self._envs.setdefault(env_id, [])
        while len(envs) < count:
            env = make_gym_env(env_id)
            env.reset(seed=0)  # Gymnasium's order enforcing: step only after a reset
            envs.append(env)
        return envs[:count]

    def close(self) -> None:
        for envs in self._envs.values():
            for env in envs:
                env.close()
        self._envs.clear()


@dataclass(frozen=True)
class _Task:
    """One unit of parallel work: all rollouts of a few pairs of one agent."""

    env_id: str
    policy: RolloutPolicy
    samples: list[StateActionSample]
    rollouts: int
    gamma: float
    seed: int


def _run_task(task: _Task, pool: _EnvPool) -> np.ndarray:
    """Per pair ``[P, 3]``: mean discounted reward, mean discounted log-prob, std of soft return."""
    torch.manual_seed(task.seed)
    envs = pool.get(task.env_id, len(task.samples) * task.rollouts)
    starts = [sample.state for sample in task.samples for _ in range(task.rollouts)]
    for env, state in zip(envs, starts):
        restore_state(env, state)
    first_actions = np.repeat(np.stack([s.action for s in task.samples]), task.rollouts, axis=0)
    rewards, log_probs = rollout_returns(envs, first_actions, task.policy, task.gamma)
    rewards = rewards.reshape(len(task.samples), task.rollouts)
    log_probs = log_probs.reshape(len(task.samples), task.rollouts)
    soft = rewards - task.policy.entropy_weight * log_probs
    return np.stack([rewards.mean(1), log_probs.mean(1), soft.std(1)], axis=1)


_WORKER_POOL = _EnvPool()  # a worker process's environments, reused across its tasks


def _init_worker() -> None:
    torch.set_num_threads(1)


def _run_task_in_worker(task: _Task) -> np.ndarray:
    return _run_task(task, _WORKER_POOL)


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

    def flatten(mapping: dict[str, Any], prefix: str = "") -> dict[str, Any]:
        items: dict[str, Any] = {}
        for name, value in mapping.items():
            if isinstance(value, dict):
                items.update(flatten(value, f"{prefix}{name}."))
            elif not f"{prefix}{name}".startswith(_IRRELEVANT_KEY_PREFIXES):
                items[f"{prefix}{name}"] = value
        return items

    settings = [flatten(config_to_dict(config)) for config in configs]
    differing = [key for key in settings[0] if len({repr(s[key]) for s in settings}) > 1]
    if not differing:
        return [config.recipe for config in configs]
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
    (:func:`sample_state_actions`), from the states far enough from the time limit that a
    rollout cut there misses at most ``tail_tolerance`` of the value
    (:func:`min_steps_left` with the run's gamma); ``Q_MC`` averages ``rollouts`` rollouts
    (:func:`rollout_returns`, one when the policy is deterministic) discounted with the
    run's gamma; ``Qhat`` is :func:`~tqc_rl.diagnostics.agent.value_estimate`. Rollouts run
    in ``workers`` processes (one torch thread each); the result does not depend on
    ``workers``. Raises ``ValueError`` for a run that is missing, has no checkpoint or
    trains on an environment that is not a Gymnasium MuJoCo one.
    """
    for name, value in (("pairs", pairs), ("rollouts", rollouts), ("episodes", episodes),
                        ("workers", workers)):  # fmt: skip
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    agents = [load_agent(run_dir) for run_dir in run_dirs]
    for agent in agents:
        env = make_gym_env(agent.config.env.id)
        check_mujoco(env)
        env.close()
    labels = variant_labels([agent.config for agent in agents])
    policies = [rollout_policy(agent) for agent in agents]
    tasks: list[_Task] = []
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
            tasks.append(_Task(agent.config.env.id, policy, samples[start : start + per_task],
                               agent_rollouts, agent.config.loss.gamma, task_seed))  # fmt: skip
    if workers == 1:  # one torch thread, as in the workers, so the sums match bit for bit
        pool, threads = _EnvPool(), torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            results = [_run_task(task, pool) for task in tasks]
        finally:
            torch.set_num_threads(threads)
            pool.close()
    else:
        # fork where there is one (as torch's DataLoader workers): no re-import per worker
        methods = multiprocessing.get_all_start_methods()
        context = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
        with ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker) as executor:
            results = list(executor.map(_run_task_in_worker, tasks))
    estimates = iter(np.concatenate(results))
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

"""Monte-Carlo returns of a policy from state-action pairs of its own episodes.

:func:`sample_state_actions` draws state-action pairs from fresh episodes of a policy and
snapshots the simulator at each; :func:`rollout_returns` follows the policy from restored
snapshots, many environments in lockstep. A :class:`RolloutTask` holds all rollouts of a
few pairs; :func:`run_tasks` runs a list of them in one process or in a process pool, with
the same result either way.

The rollouts step raw Gymnasium environments (the ``gymnasium.make`` wrappers the
training env also has, including the ``TimeLimit``, acting in ``[-1, 1]`` through
:func:`~tqc_rl.envs.make_gym_env` as the training env does) with float32
observations, as the agent saw them through TorchRL's ``DoubleToFloat``.
"""

from __future__ import annotations

import math
import multiprocessing
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import gymnasium
import numpy as np
import torch

from tqc_rl.diagnostics.agent import RolloutPolicy
from tqc_rl.diagnostics.simulator import (
    SimulatorState,
    capture_state,
    restore_state,
    time_limit,
)
from tqc_rl.envs import make_gym_env

# Environments stepped in lockstep by one task; fixed, so results do not depend on workers.
ENVS_PER_TASK = 200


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


# Pairs at least this many steps before the time limit by default: a cut tail of at most 1% of
# the value at the paper's gamma = 0.99 (459 steps).
DEFAULT_MIN_STEPS_LEFT = min_steps_left(0.99, 0.01)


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
    min_steps_left: int = DEFAULT_MIN_STEPS_LEFT,
) -> PairDraw:
    """``pairs`` pairs drawn uniformly from the states of ``episodes`` episodes of ``policy``.

    Episodes start from ``env.reset(seed=seed + i)``; the pairs are a uniform reservoir
    sample (without replacement) of the visited ``(s, a)`` with at least
    ``min_steps_left`` steps to the time limit (the first one included), drawn with
    ``seed``. The default, :data:`DEFAULT_MIN_STEPS_LEFT` (459), keeps pairs whose
    discounted return the time limit cuts by at most 1% at ``gamma = 0.99``; pass
    :func:`min_steps_left` of another gamma, or 1 for every visited state. Raises
    ``ValueError`` when the episodes visit fewer such states than ``pairs``.
    """
    if pairs < 1 or episodes < 1 or min_steps_left < 1:
        raise ValueError(
            f"pairs, episodes and min_steps_left must be >= 1, got {pairs}, {episodes} and "
            f"{min_steps_left}"
        )
    limit = time_limit(env)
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
class RolloutTask:
    """One unit of parallel work: all rollouts of a few pairs of one agent."""

    env_id: str
    policy: RolloutPolicy
    samples: list[StateActionSample]
    rollouts: int
    gamma: float
    seed: int


def _run_task(task: RolloutTask, pool: _EnvPool) -> np.ndarray:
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


def _run_task_in_worker(task: RolloutTask) -> np.ndarray:
    return _run_task(task, _WORKER_POOL)


def run_tasks(tasks: Sequence[RolloutTask], workers: int = 1) -> list[np.ndarray]:
    """Per task, in order, per pair ``[P, 3]``: the mean discounted reward, the mean
    discounted log-prob and the std of the soft return of its rollouts.

    The tasks run in ``workers`` processes, each reusing its environments across tasks,
    and every task with one torch thread (in this process too when ``workers == 1``), so
    the sums match bit for bit whatever ``workers`` is.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if workers == 1:
        pool, threads = _EnvPool(), torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return [_run_task(task, pool) for task in tasks]
        finally:
            torch.set_num_threads(threads)
            pool.close()
    # fork where there is one (as torch's DataLoader workers): no re-import per worker
    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    with ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker) as executor:
        return list(executor.map(_run_task_in_worker, tasks))

"""Goal-conditioned environments (Gymnasium-Robotics' Dict API) as TorchRL envs.

A goal env observes ``{"observation", "achieved_goal", "desired_goal"}`` and rewards
``compute_reward(achieved_goal, desired_goal, info)``. :func:`make_goal_env` builds the
project's env (:func:`tqc_rl.envs.make_env`: actions in ``[-1, 1]``, float32, step
count, episode reward) and appends :func:`goal_observation`, which overwrites
``observation`` with ``[observation, desired_goal]``: the actor and critics read
``observation`` as for any env, its last ``goal_dim`` entries are the goal that hindsight
relabelling replaces (:mod:`tqc_rl.goals.her`), and ``achieved_goal``/``desired_goal``
stay as entries. The success flag of the step's info becomes an ``is_success`` entry
(:class:`SuccessReader`).
"""

from __future__ import annotations

import contextlib
import importlib
import io
import sys
from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import Categorical, Composite
from torchrl.envs import CatTensors, TransformedEnv
from torchrl.envs.gym_like import BaseInfoDictReader

from tqc_rl.envs import SUCCESS_KEY, gymnasium_env, make_env
from tqc_rl.goals.fetch_compat import patch_fetch_joint_types

GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
INFO_SUCCESS_KEYS = ("is_success", "success")  # where goal envs put their success flag
# Packages that register goal envs with Gymnasium on import (optional: the robotics extra).
GOAL_ENV_PACKAGES = ("panda_gym", "gymnasium_robotics")

RewardFn = Callable[[Tensor, Tensor], Tensor]  # (achieved [B, G], desired [B, G]) -> [B, 1]
TerminatedFn = Callable[[Tensor, Tensor], Tensor]  # the same, -> bool [B, 1]


def register_goal_envs() -> list[str]:
    """Import the installed :data:`GOAL_ENV_PACKAGES` (their envs register on import), with
    :func:`~tqc_rl.goals.fetch_compat.patch_fetch_joint_types`; the names of those imported."""
    imported = []
    for name in GOAL_ENV_PACKAGES:
        try:
            # gymnasium-robotics prints a notice about its Adroit envs when imported
            with contextlib.redirect_stderr(io.StringIO()):
                module = importlib.import_module(name)
        except ImportError:
            continue
        if name == "gymnasium_robotics":
            gymnasium.register_envs(module)
            patch_fetch_joint_types()  # the Fetch tasks on MuJoCo >= 3.12
        imported.append(name)
    return imported


class SuccessReader(BaseInfoDictReader):
    """Writes the info dict's success flag as a boolean ``is_success`` entry ``[1]``.

    The flag is the info's first key of :data:`INFO_SUCCESS_KEYS` (panda-gym and the Fetch
    tasks say ``is_success``, the mazes ``success``). TorchRL's
    ``default_info_dict_reader`` expects array values and fails on the plain Python
    ``bool`` panda-gym returns; this reader takes a bool, a number or an array. A step
    whose info has no flag (the reset) writes ``False``.
    """

    def __init__(self, key: str = SUCCESS_KEY) -> None:
        self.key = key
        self._info_spec = Composite({key: Categorical(2, shape=(1,), dtype=torch.bool)}, shape=())

    def __call__(self, info_dict: dict[str, Any], tensordict: TensorDictBase) -> TensorDictBase:
        found = next((info_dict[key] for key in INFO_SUCCESS_KEYS if key in info_dict), False)
        flag = bool(np.asarray(found).reshape(-1)[0])
        return tensordict.set(self.key, torch.tensor([flag]))

    @property
    def info_spec(self) -> Composite:
        return self._info_spec


def goal_observation() -> CatTensors:
    """The transform writing ``observation`` as ``[observation, desired_goal]`` (in that
    order), keeping ``achieved_goal`` and ``desired_goal``."""
    return CatTensors(["observation", "desired_goal"], "observation", del_keys=False, sort=False)


def is_goal_env(env: TransformedEnv) -> bool:
    """Whether ``env``'s Gymnasium observation space is a Dict holding :data:`GOAL_KEYS`."""
    space = gymnasium_env(env).observation_space
    return isinstance(space, gymnasium.spaces.Dict) and set(space.spaces).issuperset(GOAL_KEYS)


class SeededResets(gymnasium.Wrapper):
    """Seeds each unseeded reset from the env's own generator.

    panda-gym 3 draws its task's generator anew from OS entropy at every ``reset()``
    without a seed, so only a seeded env's first episode is reproducible, and a checkpointed
    episode cannot be replayed (:class:`~tqc_rl.envs.EpisodeReplay`). With this wrapper
    an unseeded reset is ``reset(seed=s)`` with ``s`` drawn from ``env.unwrapped.np_random``
    (which that reset then reseeds with ``s``): the episodes follow from the first seed.
    """

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None:
            seed = int(self.env.unwrapped.np_random.integers(2**31 - 1))
        return self.env.reset(seed=seed, options=options)


def seeded_resets(env: gymnasium.Env) -> gymnasium.Env:
    """``env`` in :class:`SeededResets` when it is a panda-gym env (which reseeds every
    reset), else ``env``."""
    if type(env.unwrapped).__module__.startswith("panda_gym."):
        return SeededResets(env)
    return env


def _with_goal_entries(env: TransformedEnv) -> TransformedEnv:
    """``env`` with the ``is_success`` entry and :func:`goal_observation`."""
    env.base_env.set_info_dict_reader(SuccessReader())
    env.append_transform(goal_observation())
    return env


def make_goal_env(env_id: str, seed: int, **gym_kwargs: Any) -> TransformedEnv:
    """:func:`~tqc_rl.envs.make_env` of a goal env, with :func:`goal_observation`
    and the ``is_success`` entry (:class:`SuccessReader`).

    Imports the installed goal-env packages (:func:`register_goal_envs`) when Gymnasium
    does not know ``env_id`` yet. Raises
    ``ValueError`` (naming ``env.id``) for an env without a Dict observation of
    :data:`GOAL_KEYS`, besides ``make_env``'s own errors.
    """
    env = _make_registered_env(env_id, seed, **gym_kwargs)
    if not is_goal_env(env):
        env.close()
        raise ValueError(
            f"env.id: {env_id!r} is not a goal env (its observation is not a Dict with "
            f"{', '.join(GOAL_KEYS)})"
        )
    return _with_goal_entries(env)


def make_any_env(env_id: str, seed: int, **gym_kwargs: Any) -> TransformedEnv:
    """The env a training run of ``env_id`` uses: :func:`make_goal_env` for a goal env
    (:func:`is_goal_env`), else :func:`~tqc_rl.envs.make_env`."""
    env = _make_registered_env(env_id, seed, **gym_kwargs)
    return _with_goal_entries(env) if is_goal_env(env) else env


def _make_registered_env(env_id: str, seed: int, **gym_kwargs: Any) -> TransformedEnv:
    """:func:`~tqc_rl.envs.make_env`, after :func:`register_goal_envs` when Gymnasium
    does not know ``env_id``."""
    if env_id not in gymnasium.registry:
        register_goal_envs()
    elif "gymnasium_robotics" in sys.modules:  # registered elsewhere, maybe not patched
        patch_fetch_joint_types()
    return make_env(env_id, seed, seeded_resets, **gym_kwargs)


def goal_dim(env: TransformedEnv) -> int:
    """Size of the goal part (the last entries) of a goal env's ``observation``."""
    return env.observation_spec["desired_goal"].shape[-1]


def max_episode_steps(env: TransformedEnv) -> int:
    """The Gymnasium time limit of ``env`` (``ValueError`` when it has none)."""
    steps = gymnasium.spec(gymnasium_env(env).spec.id).max_episode_steps  # the registry's
    if steps is None:
        raise ValueError(f"env.id: {gymnasium_env(env).spec.id!r} has no time limit")
    return steps


def env_reward_fn(env: TransformedEnv) -> RewardFn:
    """The env's own vectorised ``compute_reward(achieved, desired, {})`` as a
    :data:`RewardFn` on tensors.

    Exact for any goal env, but a NumPy round trip: on an accelerator it waits for the
    batch (a host sync); prefer :func:`distance_threshold_reward` where it applies.
    """
    compute_reward = gymnasium_env(env).compute_reward

    def reward(achieved: Tensor, desired: Tensor) -> Tensor:
        values = compute_reward(achieved.cpu().numpy(), desired.cpu().numpy(), {})
        out = torch.as_tensor(np.asarray(values, dtype=np.float32)).reshape(-1, 1)
        return out.to(achieved.device)

    return reward


def distance_threshold_reward(threshold: float) -> RewardFn:
    """The sparse goal reward of panda-gym and the Fetch tasks, on the batch's device:
    ``-1`` where ``||achieved - desired|| > threshold``, else ``0``, ``[B, 1]``."""

    def reward(achieved: Tensor, desired: Tensor) -> Tensor:
        distance = torch.linalg.vector_norm(achieved - desired, dim=-1, keepdim=True)
        return -(distance > threshold).to(achieved.dtype)

    return reward


# gymnasium-robotics' Fetch tasks: their compute_reward, where this module defines it
FETCH_REWARD_MODULE = "gymnasium_robotics.envs.fetch.fetch_env"


def _sparse_reward_threshold(env: TransformedEnv) -> float | None:
    """The ``distance_threshold`` of an env whose sparse reward is ``-(||achieved -
    desired|| > threshold)``: a panda-gym task's, or a Fetch task's (its ``compute_reward``
    gymnasium-robotics' own); ``None`` for any other env or a dense reward."""
    unwrapped = gymnasium_env(env)
    task = getattr(unwrapped, "task", None)
    if getattr(task, "reward_type", None) == "sparse":  # panda-gym
        return float(task.distance_threshold)
    fetch = type(unwrapped).compute_reward.__module__ == FETCH_REWARD_MODULE
    if fetch and getattr(unwrapped, "reward_type", None) == "sparse":
        return float(unwrapped.distance_threshold)
    return None


def goal_reward_fn(env: TransformedEnv) -> RewardFn:
    """:func:`distance_threshold_reward` for a sparse panda-gym or Fetch task (its
    ``distance_threshold``), else :func:`env_reward_fn`."""
    threshold = _sparse_reward_threshold(env)
    if threshold is not None:
        return distance_threshold_reward(threshold)
    return env_reward_fn(env)


def distance_threshold_success(threshold: float) -> TerminatedFn:
    """panda-gym's success (and, in panda-gym 3, termination) test on the batch's device:
    ``||achieved - desired|| < threshold``, bool ``[B, 1]``."""

    def success(achieved: Tensor, desired: Tensor) -> Tensor:
        return torch.linalg.vector_norm(achieved - desired, dim=-1, keepdim=True) < threshold

    return success


def goal_terminated_fn(env: TransformedEnv) -> TerminatedFn | None:
    """What ends an episode of ``env`` given a goal: panda-gym 3 terminates once the goal
    is reached (:func:`distance_threshold_success`); ``None`` for other envs (the Fetch
    tasks and most goal envs never terminate: their episodes end by the time limit)."""
    task = getattr(gymnasium_env(env), "task", None)
    if task is None or not hasattr(task, "distance_threshold"):
        return None
    return distance_threshold_success(float(task.distance_threshold))

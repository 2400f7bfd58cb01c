"""Success rate of goal-conditioned policies: success at each episode's last step."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.envs import EnvBase

from tqc_rl.evaluation import evaluate
from tqc_rl.goals.env import SUCCESS_KEY


def episode_success(is_success: Tensor, done: Tensor | None = None) -> Tensor:
    """Success flags ``[E]`` of the episodes in per-step flags ``[T]`` or ``[T, 1]``.

    Without ``done``, ``is_success`` is one episode: its last step's flag (``[1]``).
    With ``done`` (same shape), the steps are consecutive episodes and an episode's
    success is its done step's flag; steps after the last done (an unfinished episode)
    do not count. As Gymnasium-Robotics and SB3 report it: a goal reached and left
    before the end is not a success.
    """
    flags = is_success.reshape(-1).bool()
    if flags.numel() == 0:
        raise ValueError("is_success must hold at least one step")
    if done is None:
        return flags[-1:]
    return flags[done.reshape(-1).bool()]


def success_rate(is_success: Tensor, done: Tensor | None = None) -> float:
    """Mean of :func:`episode_success` (``nan`` when no episode ended)."""
    success = episode_success(is_success, done)
    return success.float().mean().item() if success.numel() else float("nan")


def evaluate_success(
    env: EnvBase, policy: TensorDictModuleBase, episodes: int, device: torch.device
) -> Tensor:
    """Success flags ``[episodes]`` of ``policy``'s deterministic action on a goal env
    (:func:`~tqc_rl.goals.env.make_goal_env`): the ``success`` of
    :func:`~tqc_rl.evaluation.evaluate` (``ValueError`` for an env without ``is_success``)."""
    success = evaluate(env, policy, episodes, device).success
    if success is None:
        raise ValueError(f"env: its steps hold no {SUCCESS_KEY!r} entry (not a goal env)")
    return success

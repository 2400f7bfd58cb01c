"""Evaluation as in the paper: whole episodes of the deterministic policy."""

from __future__ import annotations

from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.envs import EnvBase

from tqc_rl.acting import ACTION_KEY, deterministic_action
from tqc_rl.envs import SUCCESS_KEY

EVAL_SEED_OFFSET = 1_000_003  # the eval env's seed is ``seed + EVAL_SEED_OFFSET``


class Evaluation(NamedTuple):
    """One evaluation's episodes: ``returns`` ``[E]`` (undiscounted) and, for an env
    whose steps hold ``is_success`` (a goal env), ``success`` ``[E]`` (bool, the flag at
    each episode's last step), else ``None``."""

    returns: Tensor
    success: Tensor | None


@torch.no_grad()
def evaluate(
    env: EnvBase, policy: TensorDictModuleBase, episodes: int, device: torch.device
) -> Evaluation:
    """Whole episodes of ``policy``'s deterministic action
    (:func:`~tqc_rl.acting.deterministic_action`) on ``env``, with ``policy`` on ``device``.

    Episodes run one after the other on ``env`` (TorchRL's ``env.reset`` and ``env.step``),
    each until its own ``done`` (termination or the environment's time limit), so no
    episode is cut short by another one ending.

    Example:
        >>> import torch
        >>> from tqc_rl import make_actor
        >>> from tqc_rl.envs import make_env
        >>> from tqc_rl.evaluation import evaluate
        >>> env = make_env("Pendulum-v1", seed=0)
        >>> actor = make_actor(3, env.action_spec, num_cells=(16,))
        >>> evaluate(env, actor, 2, torch.device("cpu")).returns.shape
        torch.Size([2])
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    in_keys = list(policy.in_keys)
    returns, success = [], []
    for _ in range(episodes):
        episode_return, last = _episode(env, policy, in_keys, device)
        returns.append(episode_return)
        if SUCCESS_KEY in last.keys():
            success.append(last[SUCCESS_KEY].reshape(-1)[0])
    return Evaluation(torch.stack(returns), torch.stack(success) if success else None)


def _episode(
    env: EnvBase, policy: TensorDictModuleBase, in_keys: list, device: torch.device
) -> tuple[Tensor, TensorDictBase]:
    """One episode: its return ``[]`` and its last step's next entries."""
    tensordict, rewards = env.reset(), []
    while True:
        observation = tensordict.select(*in_keys).to(device)
        tensordict.set(ACTION_KEY, deterministic_action(policy, observation).cpu())
        tensordict = env.step(tensordict).get("next")
        rewards.append(tensordict["reward"])
        if tensordict["done"].any():
            return torch.cat(rewards).sum(), tensordict


class _CpuPolicy(TensorDictModuleBase):
    """``policy`` (on ``device``) acting on CPU env data: it writes ``action`` on CPU.

    ``policy`` is held outside the module tree, so that the wrapper has no parameters of
    its own.
    """

    def __init__(self, policy: TensorDictModuleBase, device: torch.device) -> None:
        super().__init__()
        self.in_keys, self.out_keys = policy.in_keys, [ACTION_KEY]
        self._wrapped, self.device = (policy,), device

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.select(*self.in_keys).to(self.device)
        return tensordict.set(ACTION_KEY, deterministic_action(self._wrapped[0], observation).cpu())


def cpu_policy(policy: TensorDictModuleBase, device: torch.device) -> TensorDictModuleBase:
    """``policy`` (on ``device``) acting deterministically on CPU env data: it writes
    ``action`` on CPU (:func:`~tqc_rl.acting.deterministic_action`).

    A ``TensorDictModuleBase``: TorchRL rollouts take it as a policy (``tqc-rl eval
    --video`` records with it).
    """
    return _CpuPolicy(policy, device)

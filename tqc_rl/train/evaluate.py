"""Evaluation as in the paper: whole episodes of the deterministic policy."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModuleBase
from torch import Tensor
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

SUCCESS_KEY = "is_success"  # a goal env's success flag (tqc_rl.goals.SuccessReader)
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
    """Whole episodes of ``policy``'s deterministic action on ``env``.

    Episodes run one after the other on ``env``, each until its own ``done`` (termination
    or the environment's time limit), so no episode is cut short by another one ending.
    The loop is ``env.rollout``'s without its bookkeeping (it keeps only the rewards and
    the last step's ``is_success``), and a probabilistic actor's action is its
    distribution's deterministic sample, the one it writes under
    ``ExplorationType.DETERMINISTIC``, without the log-probability.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    act = _deterministic_action(policy)
    returns, success = [], []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            tensordict, rewards = env.reset(), []
            while True:
                observation = tensordict.select(*policy.in_keys).to(device)
                tensordict.set("action", act(observation).cpu())
                tensordict = env.step(tensordict).get("next")
                rewards.append(tensordict["reward"])
                if tensordict["done"].any():
                    break
            returns.append(torch.cat(rewards).sum())
            if SUCCESS_KEY in tensordict.keys():
                success.append(tensordict[SUCCESS_KEY].reshape(-1)[0])
    return Evaluation(torch.stack(returns), torch.stack(success) if success else None)


def evaluate_policy(
    env: EnvBase, policy: TensorDictModuleBase, episodes: int, device: torch.device
) -> torch.Tensor:
    """Undiscounted returns ``[episodes]`` of ``policy``'s deterministic action
    (:func:`evaluate`'s ``returns``)."""
    return evaluate(env, policy, episodes, device).returns


def _deterministic_action(policy: TensorDictModuleBase) -> Callable[[TensorDictBase], Tensor]:
    """``observation -> action`` of ``policy`` under ``ExplorationType.DETERMINISTIC``."""
    if isinstance(policy, ProbabilisticTensorDictSequential):
        return lambda observation: policy.get_dist(observation).deterministic_sample
    return lambda observation: policy(observation)["action"]


class _CpuPolicy(TensorDictModuleBase):
    """``policy`` (on ``device``) acting on CPU env data: it writes ``action`` on CPU.

    ``policy`` is held outside the module tree, so that the wrapper has no parameters of
    its own.
    """

    def __init__(self, policy: TensorDictModuleBase, device: torch.device) -> None:
        super().__init__()
        self.in_keys, self.out_keys = policy.in_keys, ["action"]
        self._wrapped, self.device = (policy,), device

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self._wrapped[0](tensordict.select(*self.in_keys).to(self.device))
        return tensordict.set("action", out["action"].cpu())


def cpu_policy(
    policy: TensorDictModuleBase, device: torch.device
) -> Callable[[TensorDictBase], TensorDictBase]:
    """Wrap ``policy`` (on ``device``) to act on CPU env data: it writes ``action`` on CPU.

    A ``TensorDictModuleBase``: TorchRL rollouts take it as a policy (``tqc-rl eval
    --video`` records with it).
    """
    return _CpuPolicy(policy, device)

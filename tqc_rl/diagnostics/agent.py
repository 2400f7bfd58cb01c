"""What each loss type of a trained agent estimates, and of which policy.

The agent comes from :func:`tqc_rl.train.rundir.load_agent`, as ``tqc-rl eval`` rebuilds
it. :func:`value_estimate` and :func:`rollout_policy` say, per loss type, which value the
agent predicts and which policy that value belongs to.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import LossModule

from tqc_rl.objectives import EnsembleSACLoss, MaxEntropyLoss, QuantileTD3Loss, TQCLoss
from tqc_rl.train.rundir import TrainedAgent


def _check_loss(loss: LossModule) -> None:
    if not isinstance(loss, TQCLoss | EnsembleSACLoss | QuantileTD3Loss):
        raise ValueError(
            f"loss must be a TQCLoss, EnsembleSACLoss or QuantileTD3Loss, got {type(loss).__name__}"
        )


@torch.no_grad()
def value_estimate(loss: LossModule, observation: Tensor, action: Tensor) -> Tensor:
    """The agent's own estimate ``Qhat(s, a)`` ``[B]``; inputs ``[B, O]`` and ``[B, A]``.

    It is the value the actor maximises, from the online critics' atoms ``[B, N, M]``:

    * :class:`~tqc_rl.TQCLoss`: the mean of all ``N * M`` atoms (Appendix G; no truncation);
    * :class:`~tqc_rl.objectives.EnsembleSACLoss` (SAC, k-SAC, QSAC): the min over critics of
      each critic's mean atom (SAC's clipped estimate);
    * :class:`~tqc_rl.objectives.QuantileTD3Loss`: the mean of all atoms, or of the first
      critic's atoms with ``actor_objective="first_critic"``.
    """
    _check_loss(loss)
    batch = TensorDict({"observation": observation, "action": action}, [observation.shape[0]])
    with loss.qvalue_network_params.to_module(loss.qvalue_network):
        atoms = loss.qvalue_network(batch).get(loss.tensor_keys.state_action_value)
    if isinstance(loss, EnsembleSACLoss):
        return atoms.mean(-1).amin(-1)
    if isinstance(loss, QuantileTD3Loss) and loss.actor_objective == "first_critic":
        return atoms[..., 0, :].mean(-1)
    return atoms.mean(dim=(-2, -1))


@dataclass
class RolloutPolicy:
    """The policy whose value the critics estimate, acting on float32 observations.

    Attributes:
        policy: a TorchRL policy reading ``observation`` and writing ``action`` (and, when
            stochastic, ``action_log_prob``).
        stochastic: sample actions (``ExplorationType.RANDOM``) or take the deterministic one.
        entropy_weight: ``alpha`` of a maximum-entropy critic (its target adds
            ``-alpha log pi(a'|s')``), ``0`` for a critic of plain returns.
    """

    policy: TensorDictModuleBase
    stochastic: bool
    entropy_weight: float

    @torch.no_grad()
    def __call__(self, observation: Tensor) -> tuple[Tensor, Tensor]:
        """Actions ``[B, A]`` and their log-probabilities ``[B]`` (zeros if deterministic)."""
        exploration = ExplorationType.RANDOM if self.stochastic else ExplorationType.DETERMINISTIC
        with set_exploration_type(exploration):
            out = self.policy(TensorDict({"observation": observation}, [observation.shape[0]]))
        if not self.stochastic:
            return out["action"], torch.zeros(observation.shape[0])
        return out["action"], out["action_log_prob"].reshape(observation.shape[0])


def rollout_policy(agent: TrainedAgent) -> RolloutPolicy:
    """The policy and entropy weight that ``agent``'s critic estimates the value of.

    SAC-style losses (TQC, SAC, k-SAC) learn the soft Q-function of their stochastic
    policy: ``Q(s, a) = E[sum_t gamma^t r_t - alpha sum_{t>=1} gamma^t log pi(a_t|s_t)]``
    with the temperature ``alpha`` of the checkpoint. TD3-style losses learn the plain
    discounted return of the deterministic actor (the target's smoothing noise aside).
    """
    _check_loss(agent.loss)
    if isinstance(agent.loss, MaxEntropyLoss):
        return RolloutPolicy(agent.policy, stochastic=True, entropy_weight=agent.loss.alpha.item())
    return RolloutPolicy(agent.policy, stochastic=False, entropy_weight=0.0)

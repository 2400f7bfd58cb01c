"""Scalar critics shaped for TorchRL's own losses (``TD3Loss``, ``SACLoss``)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import TensorSpec

from tqc_rl.modules.checks import _action_dim, _check_positive
from tqc_rl.modules.critics import SMALL_CRITIC_CELLS, SingleNetwork


class ScalarCritic(SingleNetwork):
    """One critic of a :class:`QuantileCriticEnsemble` (``N = M = 1``) with TorchRL's shape.

    ``forward(*inputs)``: inputs ``[*batch, d_i]`` (concatenated) -> ``[*batch, 1]``, the
    shape ``torchrl.objectives.TD3Loss`` and ``SACLoss`` expect of their critic.
    """

    def __init__(
        self,
        in_features: int,
        *,
        num_cells: Sequence[int] = SMALL_CRITIC_CELLS,
        activation: type[nn.Module] = nn.ReLU,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__(in_features, 1, num_cells=num_cells, activation=activation,
                         device=device)  # fmt: skip


def make_torchrl_critics(
    observation_dim: int,
    action_spec: TensorSpec,
    *,
    n_critics: int = 2,
    num_cells: Sequence[int] = SMALL_CRITIC_CELLS,
    activation: type[nn.Module] = nn.ReLU,
    in_keys: Sequence[str] = ("observation", "action"),
    out_key: str = "state_action_value",
    device: torch.device | str | None = None,
) -> list[TensorDictModule]:
    """``n_critics`` independently initialised :class:`ScalarCritic` modules for TorchRL.

    Pass the list as ``qvalue_network`` with ``num_qvalue_nets=n_critics`` to
    ``torchrl.objectives.TD3Loss`` or ``SACLoss``: TorchRL stacks their parameters and
    vmaps one module over them. (Passing one module instead makes TorchRL redraw the copies
    uniformly inside each tensor's min/max, not as ``nn.Linear`` initialises them.)
    Takes the arguments of :func:`make_critic`: the observation size and the action spec.
    """
    _check_positive("observation_dim", observation_dim)
    _check_positive("n_critics", n_critics)
    in_features = observation_dim + _action_dim(action_spec)
    return [
        TensorDictModule(
            ScalarCritic(
                in_features,
                num_cells=num_cells,
                activation=activation,
                device=device,
            ),
            in_keys=list(in_keys),
            out_keys=[out_key],
        )
        for _ in range(n_critics)
    ]

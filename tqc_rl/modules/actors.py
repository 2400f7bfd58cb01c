"""The actors: the TanhNormal policy of TQC and SAC, TD3's deterministic actor and its
exploration policy, and the network they share."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import Tensor, nn
from torchrl.data import TensorSpec
from torchrl.envs.utils import ExplorationType
from torchrl.modules import (
    MLP,
    AdditiveGaussianModule,
    ProbabilisticActor,
    SafeSequential,
    TanhModule,
    TanhNormal,
)

from tqc_rl.modules.checks import _check_action_spec, _check_positive
from tqc_rl.modules.critics import SingleNetwork
from tqc_rl.modules.layers import _fast_activation

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
ACTOR_CELLS = (256, 256)


class ClampedNormalParams(nn.Module):
    """Split ``[..., 2 * A]`` into ``loc`` and ``scale = exp(clamp(log_std, -20, 2))``."""

    def forward(self, params: Tensor) -> tuple[Tensor, Tensor]:
        loc, log_std = params.chunk(2, dim=-1)
        return loc, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX).exp()


def policy_network(
    in_features: int,
    out_features: int,
    *,
    num_cells: Sequence[int],
    activation: type[nn.Module] = nn.ReLU,
    layer_norm: bool = False,
    block: str = "mlp",
    device: torch.device | str | None = None,
) -> nn.Module:
    """An actor's network ``[*batch, in] -> [*batch, out]``.

    With the defaults TorchRL's ``MLP`` (the official code's actor, drawn as it draws it);
    with ``layer_norm`` or another ``block``, a :class:`SingleNetwork` with those options of
    :class:`QuantileCriticEnsemble` (actors get no dropout: DroQ drops out in the critics).
    """
    if not layer_norm and block == "mlp":
        return MLP(
            in_features=in_features,
            out_features=out_features,
            num_cells=list(num_cells),
            activation_class=_fast_activation(activation),
            device=device,
        )
    return SingleNetwork(in_features, out_features, num_cells=num_cells, activation=activation,
                         layer_norm=layer_norm, block=block, device=device)  # fmt: skip


def make_actor(
    observation_dim: int,
    action_spec: TensorSpec,
    *,
    num_cells: Sequence[int] = (256, 256),
    activation: type[nn.Module] = nn.ReLU,
    layer_norm: bool = False,
    block: str = "mlp",
    in_keys: Sequence[str] = ("observation",),
    device: torch.device | str | None = None,
) -> ProbabilisticActor:
    """TanhNormal policy of the official TQC code.

    An MLP maps ``observation`` ``[*batch, obs]`` to ``loc`` and ``scale`` ``[*batch, A]``
    (log-std clamped to ``[-20, 2]``); the action is ``tanh(u)`` rescaled to the spec's
    bounds, ``u ~ Normal(loc, scale)``. The log-prob (``action_log_prob``) scores the
    pre-tanh draw itself, so it stays exact when tanh saturates. The deterministic action
    (``ExplorationType.DETERMINISTIC``) is ``tanh(loc)``, rescaled. ``activation=nn.ReLU``
    runs as :class:`ReLUFromOutput`, as in the critics. ``layer_norm`` and ``block`` are
    the critics' options (:func:`policy_network`).
    """
    _check_positive("observation_dim", observation_dim)
    spec = _check_action_spec(action_spec)
    if device is not None:
        spec = spec.to(device)
    action_dim = spec.shape[-1]
    net = nn.Sequential(
        policy_network(
            observation_dim,
            2 * action_dim,
            num_cells=num_cells,
            activation=activation,
            layer_norm=layer_norm,
            block=block,
            device=device,
        ),
        ClampedNormalParams(),
    )
    module = TensorDictModule(net, in_keys=list(in_keys), out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high},
        return_log_prob=True,
        default_interaction_type=ExplorationType.RANDOM,
    )


def make_deterministic_actor(
    observation_dim: int,
    action_spec: TensorSpec,
    *,
    num_cells: Sequence[int] = ACTOR_CELLS,
    activation: type[nn.Module] = nn.ReLU,
    layer_norm: bool = False,
    block: str = "mlp",
    in_keys: Sequence[str] = ("observation",),
    device: torch.device | str | None = None,
) -> SafeSequential:
    """TD3's deterministic actor: MLP ``[*batch, obs] -> [*batch, A]``, tanh, rescaled.

    Writes ``action = low + (high - low) (tanh(x) + 1) / 2`` (inside the spec's bounds);
    its ``spec`` holds ``action_spec`` under ``"action"``. For collection, wrap it with
    :func:`make_exploration_policy`. ``activation=nn.ReLU`` runs as :class:`ReLUFromOutput`;
    ``layer_norm`` and ``block`` are :func:`policy_network`'s.
    """
    _check_positive("observation_dim", observation_dim)
    spec = _check_action_spec(action_spec)
    if device is not None:
        spec = spec.to(device)
    net = policy_network(observation_dim, spec.shape[-1], num_cells=num_cells,
                         activation=activation, layer_norm=layer_norm, block=block,
                         device=device)  # fmt: skip
    return SafeSequential(
        TensorDictModule(net, in_keys=list(in_keys), out_keys=["action_preactivation"]),
        TanhModule(["action_preactivation"], ["action"], spec=spec),
    )


def make_exploration_policy(
    actor: TensorDictModule, action_spec: TensorSpec, *, sigma: float = 0.1
) -> TensorDictSequential:
    """Collection policy of TD3: ``clamp(pi(s) + sigma * half_range * Normal(0, 1))``.

    Fujimoto et al. use ``sigma = 0.1`` of the action bound. The noise is TorchRL's
    ``AdditiveGaussianModule`` (constant ``sigma``) and is only added under
    ``ExplorationType.RANDOM`` (the collector's default); under ``DETERMINISTIC`` (evaluation)
    the policy is the bare actor.
    """
    spec = _check_action_spec(action_spec)
    if sigma < 0:
        raise ValueError(f"sigma must be >= 0, got {sigma}")
    half_range = (spec.space.high - spec.space.low) / 2
    noise = AdditiveGaussianModule(
        spec,
        sigma_init=float(sigma),
        sigma_end=float(sigma),
        annealing_num_steps=1,
        std=half_range.tolist(),
        device=half_range.device,
    )
    return TensorDictSequential(actor, noise)

"""How the training loop builds the policy, loss and updater of a config: one function.

:func:`build_algorithm` builds every algorithm of :data:`~tqc_rl.train.config.ALGORITHMS`
(TQC, the SAC family, the TD3 family) and so every named variant of Appendices E and F,
which are configs (:func:`tqc_rl.train.config.apply_variant`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec

from tqc_rl.goals.normalize import RunningNormalizer, normalized_policy
from tqc_rl.modules import (
    make_actor,
    make_critic,
    make_deterministic_actor,
)
from tqc_rl.objectives import EnsembleSACLoss, QuantileTD3Loss, TQCLoss
from tqc_rl.train.config import ALGORITHMS, CRITIC_HIDDEN_DTYPES, TrainConfig
from tqc_rl.update import TD3Updater, Updater, configure_tf32

OBSERVATION_KEY = "observation"  # what the actors read (make_actor's in_keys)
TD3_POLICY_DELAY = 2  # critic steps per actor and target step (Fujimoto et al.)
TD3_EXPLORATION_SIGMA = 0.1  # of the unit action range (Fujimoto et al.: 0.1 of the bound)


@dataclass(frozen=True)
class EnvSpecs:
    """What builders need to know about the environment."""

    observation_dim: int
    action_spec: TensorSpec


class Algorithm(NamedTuple):
    """The trainable parts of a run.

    ``policy`` is the actor the loss trains, reading observations through ``normalizer``
    when there is one (:func:`~tqc_rl.goals.normalized_policy`; the loss's actor reads
    batches the loop normalised); evaluation runs it under
    :func:`~tqc_rl.acting.deterministic_action`, and the loop collects with
    :func:`~tqc_rl.acting.exploratory_action`. ``exploration_sigma`` is the Gaussian
    exploration noise of a deterministic actor (TD3), ``None`` for a stochastic one.
    ``updater.step(batch)`` applies one gradient update to ``updater.loss`` and returns
    the loss outputs; ``updater.state_dict()`` holds every parameter and optimizer state.
    """

    policy: TensorDictModuleBase
    updater: Updater
    exploration_sigma: float | None = None
    normalizer: RunningNormalizer | None = None


AlgorithmBuilder = Callable[[TrainConfig, EnvSpecs], Algorithm]
"""What the loop calls to build a run's :class:`Algorithm` (:func:`build_algorithm`, or a
user's own: any TorchRL ``LossModule`` with an :class:`~tqc_rl.update.Updater`)."""


def build_algorithm(config: TrainConfig, specs: EnvSpecs) -> Algorithm:
    """The actor, ``N`` critics, loss and updater of ``config.algorithm``.

    * ``tqc``: TanhNormal actor, quantile critics, :class:`~tqc_rl.TQCLoss`.
    * ``sac``: TanhNormal actor, :class:`~tqc_rl.objectives.EnsembleSACLoss` with ``k``
      (``None``: 1, the min); quantile critics and loss when ``networks.n_quantiles > 1``.
    * ``td3``: deterministic actor, :class:`~tqc_rl.objectives.QuantileTD3Loss` (quantile
      when ``M > 1``, truncated when ``d`` is not ``None``, pooled with ``loss.pooled``) and
      the delayed :class:`~tqc_rl.objectives.TD3Updater`; it explores with Gaussian noise.

    With ``networks.normalize_observations``, a
    :class:`~tqc_rl.goals.RunningNormalizer` of the observations comes with them.
    Every size and constant comes from the config (``validate_config`` checks that they fit
    together); the others are Adam and SoftUpdate with ``optim.*`` (``optim.tf32`` sets the
    process's CUDA matmul precision; ``optim.actor_delay`` is tqc's and sac's
    :class:`~tqc_rl.update.Updater` ``actor_delay``). The ``optim.reset_*`` keys are the
    loop's: it calls ``updater.reset_networks``.
    """
    if config.algorithm not in ALGORITHMS:
        raise ValueError(
            f"algorithm must be one of {', '.join(ALGORITHMS)}, got {config.algorithm!r}"
        )
    device = torch.device(config.device)
    nets, loss_config, optim = config.networks, config.loss, config.optim
    configure_tf32(device, optim.tf32)
    make = make_deterministic_actor if config.algorithm == "td3" else make_actor
    actor = make(
        specs.observation_dim,
        specs.action_spec,
        num_cells=nets.actor_cells,
        layer_norm=nets.actor_layer_norm,
        block=nets.actor_block,
        device=device,
    )
    critic = make_critic(
        specs.observation_dim,
        specs.action_spec,
        n_critics=nets.n_critics,
        n_quantiles=nets.n_quantiles,
        num_cells=nets.critic_cells,
        hidden_dtype=CRITIC_HIDDEN_DTYPES[nets.critic_hidden_dtype],
        layer_norm=nets.critic_layer_norm,
        dropout=nets.critic_dropout,
        block=nets.critic_block,
        batch_renorm=nets.critic_batch_renorm,
        device=device,
    )
    drop, quantile = loss_config.top_quantiles_to_drop_per_net, nets.n_quantiles > 1
    target_entropy = "auto" if loss_config.target_entropy is None else loss_config.target_entropy
    temperature = {"alpha_init": loss_config.alpha_init, "target_entropy": target_entropy,
                   "crossq": loss_config.crossq}  # fmt: skip
    if config.algorithm == "td3":
        loss = QuantileTD3Loss(
            actor,
            critic,
            quantile=quantile,
            top_quantiles_to_drop_per_net=drop,
            pooled=loss_config.pooled,
            kappa=loss_config.kappa,
        )
    elif config.algorithm == "sac":
        k = 1.0 if loss_config.k is None else loss_config.k
        loss = EnsembleSACLoss(
            actor, critic, k=k, quantile=quantile, kappa=loss_config.kappa, **temperature
        )
    else:
        loss = TQCLoss(
            actor,
            critic,
            top_quantiles_to_drop_per_net=drop,
            kappa=loss_config.kappa,
            pooled=loss_config.pooled,
            **temperature,
        )
    loss.make_value_estimator(gamma=loss_config.gamma)
    rates = {"actor_lr": optim.actor_lr, "critic_lr": optim.critic_lr, "tau": optim.tau,
             "weight_decay": optim.weight_decay, "adam_beta1": optim.adam_beta1,
             "compile": optim.compile}  # fmt: skip
    if config.algorithm == "td3":
        updater = TD3Updater(loss, policy_delay=TD3_POLICY_DELAY, **rates)
    else:
        updater = Updater(loss, alpha_lr=optim.alpha_lr, actor_delay=optim.actor_delay, **rates)
    sigma = TD3_EXPLORATION_SIGMA if config.algorithm == "td3" else None
    if not nets.normalize_observations:
        return Algorithm(policy=actor, updater=updater, exploration_sigma=sigma)
    normalizer = RunningNormalizer(specs.observation_dim).to(device)
    policy = normalized_policy(actor, normalizer)
    return Algorithm(policy, updater, exploration_sigma=sigma, normalizer=normalizer)

"""Algorithm registry: how the training loop builds the policy, loss and updater.

An algorithm is a function ``builder(config, specs) -> Algorithm``. Register a new one
with :func:`register_algorithm` and select it with the config's ``algorithm`` field; the
loop itself does not change.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec

from tqc_rl.modules import make_actor, make_collection_policy, make_critic
from tqc_rl.objectives import TQCLoss
from tqc_rl.train.config import CRITIC_HIDDEN_DTYPES, TrainConfig
from tqc_rl.update import Updater
from tqc_rl.variants import build_variant, parse_variant


@dataclass(frozen=True)
class EnvSpecs:
    """What builders need to know about the environment."""

    observation_dim: int
    action_spec: TensorSpec


class Algorithm(NamedTuple):
    """The trainable parts of a run.

    ``policy`` acts in the environment: the loop calls it under
    ``ExplorationType.RANDOM`` while collecting and ``ExplorationType.DETERMINISTIC`` in
    evaluation. ``updater.step(batch)`` applies one gradient update to ``updater.loss``
    and returns the loss outputs; ``updater.state_dict()`` holds every parameter and
    optimizer state.
    """

    policy: TensorDictModuleBase
    updater: Updater


AlgorithmBuilder = Callable[[TrainConfig, EnvSpecs], Algorithm]
ALGORITHMS: dict[str, AlgorithmBuilder] = {}


def register_algorithm(name: str) -> Callable[[AlgorithmBuilder], AlgorithmBuilder]:
    """Decorator adding ``builder`` to :data:`ALGORITHMS` under ``name``."""

    def decorator(builder: AlgorithmBuilder) -> AlgorithmBuilder:
        if name in ALGORITHMS:
            raise ValueError(f"algorithm {name!r} is already registered")
        ALGORITHMS[name] = builder
        return builder

    return decorator


def build_algorithm(config: TrainConfig, specs: EnvSpecs) -> Algorithm:
    """Build ``config.algorithm`` from the registry; ``ValueError`` if it is unknown."""
    if config.algorithm not in ALGORITHMS:
        raise ValueError(
            f"algorithm must be one of {', '.join(sorted(ALGORITHMS))}, got {config.algorithm!r}"
        )
    return ALGORITHMS[config.algorithm](config, specs)


@register_algorithm("tqc")
def build_tqc(config: TrainConfig, specs: EnvSpecs) -> Algorithm:
    """TQC: TanhNormal actor, ``N`` quantile critics, :class:`TQCLoss`, Adam + SoftUpdate."""
    device = torch.device(config.device)
    nets = config.networks
    actor = make_actor(
        specs.observation_dim, specs.action_spec, num_cells=nets.actor_cells, device=device
    )
    critic = make_critic(
        specs.observation_dim,
        specs.action_spec.shape[-1],
        n_critics=nets.n_critics,
        n_quantiles=nets.n_quantiles,
        num_cells=nets.critic_cells,
        hidden_dtype=CRITIC_HIDDEN_DTYPES[nets.critic_hidden_dtype],
        device=device,
    )
    loss_config = config.loss
    target_entropy = "auto" if loss_config.target_entropy is None else loss_config.target_entropy
    loss = TQCLoss(
        actor,
        critic,
        top_quantiles_to_drop_per_net=loss_config.top_quantiles_to_drop_per_net,
        kappa=loss_config.kappa,
        pooled=loss_config.pooled,
        alpha_init=loss_config.alpha_init,
        target_entropy=target_entropy,
    )
    loss.make_value_estimator(gamma=loss_config.gamma)
    optim = config.optim
    updater = Updater(
        loss,
        actor_lr=optim.actor_lr,
        critic_lr=optim.critic_lr,
        alpha_lr=optim.alpha_lr,
        tau=optim.tau,
        compile=optim.compile,
    )
    return Algorithm(policy=actor, updater=updater)


@register_algorithm("variant")
def build_named_variant(config: TrainConfig, specs: EnvSpecs) -> Algorithm:
    """A named variant of Appendices E and F (``config.variant``) from :func:`build_variant`.

    ``N``, ``M`` (Q variants), ``d`` (T variants), ``k`` (SAC family), the critic widths,
    ``gamma`` and the optimiser settings come from the config; :func:`validate_config`
    checks that its other keys match what the variant fixes. The policy is
    :func:`make_collection_policy`'s: TD3's actor with Gaussian noise, else the actor.
    """
    variant = parse_variant(config.variant)
    nets, optim = config.networks, config.optim
    loss, updater = build_variant(
        variant.name,
        specs.observation_dim,
        specs.action_spec,
        n_critics=nets.n_critics,
        n_quantiles=nets.n_quantiles if variant.quantile else None,
        top_quantiles_to_drop_per_net=(
            config.loss.top_quantiles_to_drop_per_net if variant.truncate else None
        ),
        k=config.loss.k,
        critic_cells=nets.critic_cells,
        gamma=config.loss.gamma,
        actor_lr=optim.actor_lr,
        critic_lr=optim.critic_lr,
        alpha_lr=optim.alpha_lr,
        tau=optim.tau,
        compile=optim.compile,
        device=torch.device(config.device),
    )
    return Algorithm(policy=make_collection_policy(loss, specs.action_spec), updater=updater)

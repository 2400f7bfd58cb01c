"""Named variants of Appendices E and F (TD3 with Q/B/T/P, SAC with N critics, k-SAC, kQ-SAC,
TQC with small and big critics), the networks they need, and the TorchRL critic adapter.

A variant is a set of config values: ``apply_variant(config, name)`` sets them (for any name
of :data:`VARIANTS`), ``variant_name(config)`` reads the name back, and
:func:`tqc_rl.train.algorithms.build_algorithm` builds every variant from its config.
``make_collection_policy(loss, action_spec)`` is the policy that collects for a loss. See
``docs/variants.md`` for the table.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import Tensor, nn
from torchrl.data import TensorSpec
from torchrl.modules import MLP, AdditiveGaussianModule, SafeSequential, TanhModule
from torchrl.objectives import LossModule

from tqc_rl.modules import QuantileCriticEnsemble, _check_action_spec
from tqc_rl.objectives.td3 import QuantileTD3Loss

if TYPE_CHECKING:  # tqc_rl.train imports this module
    from tqc_rl.train.config import TrainConfig

SMALL_CRITIC_CELLS = (256, 256)
BIG_CRITIC_CELLS = (512, 512, 512)
ACTOR_CELLS = (256, 256)


def make_deterministic_actor(
    observation_dim: int,
    action_spec: TensorSpec,
    *,
    num_cells: Sequence[int] = ACTOR_CELLS,
    activation: type[nn.Module] = nn.ReLU,
    in_keys: Sequence[str] = ("observation",),
    device: torch.device | str | None = None,
) -> SafeSequential:
    """TD3's deterministic actor: MLP ``[*batch, obs] -> [*batch, A]``, tanh, rescaled.

    Writes ``action = low + (high - low) (tanh(x) + 1) / 2`` (inside the spec's bounds);
    its ``spec`` holds ``action_spec`` under ``"action"``. For collection, wrap it with
    :func:`make_exploration_policy`.
    """
    spec = _check_action_spec(action_spec)
    if device is not None:
        spec = spec.to(device)
    net = MLP(
        in_features=observation_dim,
        out_features=spec.shape[-1],
        num_cells=list(num_cells),
        activation_class=activation,
        device=device,
    )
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


def make_collection_policy(
    loss: LossModule, action_spec: TensorSpec, *, sigma: float = 0.1
) -> TensorDictModuleBase:
    """The policy that collects data for ``loss``, sharing the parameters it trains.

    :class:`~tqc_rl.objectives.QuantileTD3Loss`: its deterministic actor with Gaussian
    exploration noise (:func:`make_exploration_policy`); stochastic-actor losses (SAC, TQC):
    the actor itself, which samples under ``ExplorationType.RANDOM``.
    """
    if isinstance(loss, QuantileTD3Loss):
        return make_exploration_policy(loss.actor_network, action_spec, sigma=sigma)
    return loss.actor_network


class ScalarCritic(nn.Module):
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
        super().__init__()
        self.ensemble = QuantileCriticEnsemble(
            in_features,
            n_critics=1,
            n_quantiles=1,
            num_cells=num_cells,
            activation=activation,
            device=device,
        )

    def forward(self, *inputs: Tensor) -> Tensor:
        return self.ensemble(*inputs).squeeze(-2)


def make_torchrl_critics(
    observation_dim: int,
    action_dim: int,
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
    """
    if not isinstance(n_critics, int) or n_critics < 1:
        raise ValueError(f"n_critics must be an integer >= 1, got {n_critics!r}")
    return [
        TensorDictModule(
            ScalarCritic(
                observation_dim + action_dim,
                num_cells=num_cells,
                activation=activation,
                device=device,
            ),
            in_keys=list(in_keys),
            out_keys=[out_key],
        )
        for _ in range(n_critics)
    ]


@dataclass(frozen=True)
class Variant:
    """Switch set of a named variant.

    Attributes:
        name: canonical name, e.g. ``"QBTPTD3"``.
        family: the config's ``algorithm``: ``"td3"``
            (:class:`~tqc_rl.objectives.QuantileTD3Loss`), ``"sac"``
            (:class:`~tqc_rl.objectives.EnsembleSACLoss`) or ``"tqc"`` (:class:`~tqc_rl.TQCLoss`).
        quantile: Q, quantile critics with ``M`` atoms (else ``M = 1``).
        big: B, critics 3x512 (else 2x256).
        truncate: T, drop ``d`` atoms per critic from the target (else min over critics).
        pooled: P, truncate the pooled mixture (else each critic alone).
    """

    name: str
    family: Literal["td3", "sac", "tqc"]
    quantile: bool
    big: bool
    truncate: bool = False
    pooled: bool = False

    @property
    def critic_cells(self) -> tuple[int, ...]:
        """Hidden widths of each critic: 3x512 with B, else 2x256."""
        return BIG_CRITIC_CELLS if self.big else SMALL_CRITIC_CELLS


_TD3_LETTERS = "QBTP"


def _td3_name(quantile: bool, big: bool, truncate: bool, pooled: bool) -> str:
    flags = (quantile, big, truncate, pooled)
    return "".join(letter for letter, on in zip(_TD3_LETTERS, flags, strict=True) if on) + "TD3"


_TD3_VARIANTS = {
    _td3_name(q, b, t, p): Variant(_td3_name(q, b, t, p), "td3", q, b, t, p)
    for q in (False, True)
    for b in (False, True)
    for t in ((False, True) if q else (False,))
    for p in ((False, True) if t else (False,))
}
_OTHER_VARIANTS = {
    "SAC": Variant("SAC", "sac", quantile=False, big=False),
    "BSAC": Variant("BSAC", "sac", quantile=False, big=True),
    "QSAC": Variant("QSAC", "sac", quantile=True, big=False),
    "QBSAC": Variant("QBSAC", "sac", quantile=True, big=True),
    "TQC": Variant("TQC", "tqc", quantile=True, big=True, truncate=True, pooled=True),
    "TQC-small": Variant("TQC-small", "tqc", quantile=True, big=False, truncate=True, pooled=True),
}
VARIANTS: dict[str, Variant] = {**_TD3_VARIANTS, **_OTHER_VARIANTS}
"""The named variants of Appendices E and F; each is a set of config values."""
VARIANT_NAMES: tuple[str, ...] = tuple(VARIANTS)
DEFAULT_ATOMS = 25  # M of a Q variant when the config has scalar critics (Table 5)
DEFAULT_DROP = 2  # d of a T variant when the config has no truncation


def parse_variant(name: str) -> Variant:
    """The switch set of a named variant; ``ValueError`` naming the closest name otherwise."""
    try:
        return VARIANTS[name]
    except KeyError:
        close = difflib.get_close_matches(name, VARIANT_NAMES, n=1, cutoff=0.5)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ValueError(
            f"unknown variant {name!r}{hint} (variants: {', '.join(VARIANT_NAMES)})"
        ) from None


def apply_variant(config: TrainConfig, name: str) -> TrainConfig:
    """``config`` (changed in place and returned) set to the named variant's switches.

    ``algorithm`` is the variant's family; the critics are 3x512 with B, else 2x256;
    ``networks.n_quantiles`` is 1 without Q (with Q the config's ``M``, or 25 where it was 1);
    ``loss.top_quantiles_to_drop_per_net`` is ``None`` (no truncation) without T (with T the
    config's ``d``, or 2 where it was ``None``); ``loss.pooled`` is P; ``loss.k`` is kept for
    the SAC family and ``None`` otherwise. Every other value (``N``, the actor, the optimiser)
    stays the config's.
    """
    variant = parse_variant(name)
    nets, loss = config.networks, config.loss
    config.algorithm = variant.family
    nets.critic_cells = variant.critic_cells
    if not variant.quantile:
        nets.n_quantiles = 1
    elif nets.n_quantiles == 1:
        nets.n_quantiles = DEFAULT_ATOMS
    if not variant.truncate:
        loss.top_quantiles_to_drop_per_net = None
    elif loss.top_quantiles_to_drop_per_net is None:
        loss.top_quantiles_to_drop_per_net = DEFAULT_DROP
    loss.pooled = variant.pooled
    if variant.family != "sac":
        loss.k = None
    return config


def variant_name(config: TrainConfig) -> str:
    """The name of the variant whose switches ``config`` has (inverse of :func:`apply_variant`).

    Q is ``networks.n_quantiles > 1`` (always on for TQC), B is ``critic_cells == 3x512``,
    T is a ``loss.top_quantiles_to_drop_per_net`` that is not ``None``, P is ``loss.pooled``.
    """
    big = tuple(config.networks.critic_cells) == BIG_CRITIC_CELLS
    if config.algorithm == "tqc":
        return "TQC" if big else "TQC-small"
    quantile = config.networks.n_quantiles > 1
    if config.algorithm == "sac":
        return "Q" * quantile + "B" * big + "SAC"
    truncate = config.loss.top_quantiles_to_drop_per_net is not None
    return _td3_name(quantile, big, truncate, truncate and config.loss.pooled)

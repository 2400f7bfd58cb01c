"""Named variants of Appendices E and F (TD3 with Q/B/T/P, SAC with N critics, k-SAC, kQ-SAC,
TQC with small and big critics), the networks they need, and the TorchRL critic adapter.

A variant is a set of config values: :func:`tqc_rl.train.config.apply_variant` sets them (for
any name of :data:`VARIANTS`), :func:`~tqc_rl.train.config.variant_name` reads the name back, and
:func:`tqc_rl.train.algorithms.build_algorithm` builds every variant from its config.
``make_collection_policy(loss, action_spec)`` is the policy that collects for a loss. See
``docs/variants.md`` for the table.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import Tensor, nn
from torchrl.data import TensorSpec
from torchrl.modules import MLP, AdditiveGaussianModule, SafeSequential, TanhModule
from torchrl.objectives import LossModule

from tqc_rl.modules import QuantileCriticEnsemble, _check_action_spec
from tqc_rl.objectives.td3 import QuantileTD3Loss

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


def td3_variant_name(quantile: bool, big: bool, truncate: bool, pooled: bool) -> str:
    """The TD3-family name of a switch set, e.g. ``QBTPTD3``."""
    flags = (quantile, big, truncate, pooled)
    return "".join(letter for letter, on in zip(_TD3_LETTERS, flags, strict=True) if on) + "TD3"


_TD3_VARIANTS = {
    td3_variant_name(q, b, t, p): Variant(td3_variant_name(q, b, t, p), "td3", q, b, t, p)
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

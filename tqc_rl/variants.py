"""Named variants of Appendices E and F (TD3 with Q/B/T/P, SAC with N critics, k-SAC, kQ-SAC,
TQC with small and big critics).

``build_variant(name, observation_dim, action_spec)`` returns ``(loss, updater)`` for any name
of :data:`VARIANT_NAMES` and ``parse_variant(name)`` its switch set; the networks they need,
and the policy that collects for them, are in :mod:`tqc_rl.modules`. See ``docs/variants.md``
for the table.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from torchrl.data import Bounded
from torchrl.objectives import LossModule

from tqc_rl.modules import (
    BIG_CRITIC_CELLS,
    SMALL_CRITIC_CELLS,
    _check_action_spec,
    make_actor,
    make_critic,
    make_deterministic_actor,
)
from tqc_rl.objectives.sac import EnsembleSACLoss
from tqc_rl.objectives.td3 import QuantileTD3Loss
from tqc_rl.objectives.tqc import TQCLoss
from tqc_rl.update import TD3Updater, Updater


@dataclass(frozen=True)
class Variant:
    """Switch set of a named variant.

    Attributes:
        name: canonical name, e.g. ``"QBTPTD3"``.
        family: ``"td3"`` (:class:`~tqc_rl.objectives.QuantileTD3Loss`), ``"sac"``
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
_VARIANTS = {**_TD3_VARIANTS, **_OTHER_VARIANTS}
VARIANT_NAMES: tuple[str, ...] = tuple(_VARIANTS)
"""Every name :func:`build_variant` accepts."""


def parse_variant(name: str) -> Variant:
    """The switch set of a named variant (see :data:`VARIANT_NAMES`)."""
    try:
        return _VARIANTS[name]
    except KeyError:
        raise ValueError(f"name must be one of {list(VARIANT_NAMES)}, got {name!r}") from None


def _default_n_critics(variant: Variant) -> int:
    """TD3 and SAC keep their 2 critics; quantile TD3 (Figure 13) and TQC use 5."""
    if variant.family == "sac" or (variant.family == "td3" and not variant.quantile):
        return 2
    return 5


def _reject(variant: Variant, **unused: object) -> None:
    for argument, value in unused.items():
        if value is not None:
            raise ValueError(f"{argument} does not apply to variant {variant.name!r}")


def build_variant(
    name: str,
    observation_dim: int,
    action_spec: Bounded,
    *,
    n_critics: int | None = None,
    n_quantiles: int | None = None,
    top_quantiles_to_drop_per_net: int | None = None,
    k: float | None = None,
    critic_cells: Sequence[int] | None = None,
    gamma: float = 0.99,
    actor_lr: float = 3e-4,
    critic_lr: float = 3e-4,
    alpha_lr: float = 3e-4,
    tau: float = 0.005,
    policy_delay: int | None = None,
    compile: bool = False,
    device: torch.device | str | None = None,
) -> tuple[LossModule, Updater]:
    """Build the loss (value estimator set) and updater of a named variant.

    Args:
        name: one of :data:`VARIANT_NAMES` (table in ``docs/variants.md``).
        observation_dim: observation features.
        action_spec: bounded one-dimensional action spec.

    Keyword Args:
        n_critics: ``N``; default 2 for TD3, BTD3 and the SAC family, 5 otherwise.
        n_quantiles: ``M`` of quantile variants (default 25); not for scalar critics.
        top_quantiles_to_drop_per_net: ``d`` of T variants and TQC (default 2); Appendix E
            uses ``d`` in ``{0, 2}``.
        k: min/max interpolation of the SAC family (default 1, the min).
        critic_cells: hidden widths of each critic; default the variant's, 3x512 with B,
            else 2x256 (smaller ones make smoke runs fast).
        gamma: discount.
        actor_lr, critic_lr, alpha_lr, tau: updater settings (``alpha_lr`` is unused by
            the TD3 family, which has no temperature).
        policy_delay: critic steps per actor/target step of the TD3 family (default 2).
        compile: the updater's ``torch.compile`` fast path (the first updates compile).
        device: where the networks live.

    Returns:
        ``(loss, updater)``: a :class:`~tqc_rl.update.Updater` (a
        :class:`~tqc_rl.update.TD3Updater` for the TD3 family) whose ``step(batch)``
        performs one update.
    """
    variant = parse_variant(name)
    spec = _check_action_spec(action_spec)
    if variant.quantile:
        n_quantiles = 25 if n_quantiles is None else n_quantiles
    else:
        _reject(variant, n_quantiles=n_quantiles)
        n_quantiles = 1
    if variant.truncate:
        drop = 2 if top_quantiles_to_drop_per_net is None else top_quantiles_to_drop_per_net
    else:
        _reject(variant, top_quantiles_to_drop_per_net=top_quantiles_to_drop_per_net)
        drop = None
    if variant.family != "sac":
        _reject(variant, k=k)
    if variant.family != "td3":
        _reject(variant, policy_delay=policy_delay)
    critic = make_critic(
        observation_dim,
        spec.shape[-1],
        n_critics=_default_n_critics(variant) if n_critics is None else n_critics,
        n_quantiles=n_quantiles,
        num_cells=variant.critic_cells if critic_cells is None else critic_cells,
        device=device,
    )
    if variant.family == "td3":
        loss = QuantileTD3Loss(
            make_deterministic_actor(observation_dim, spec, device=device),
            critic,
            quantile=variant.quantile,
            top_quantiles_to_drop_per_net=drop,
            pooled=variant.pooled,
        )
        loss.make_value_estimator(gamma=gamma)
        updater = TD3Updater(
            loss,
            policy_delay=2 if policy_delay is None else policy_delay,
            actor_lr=actor_lr,
            critic_lr=critic_lr,
            tau=tau,
            compile=compile,
        )
        return loss, updater
    actor = make_actor(observation_dim, spec, device=device)
    if variant.family == "sac":
        loss = EnsembleSACLoss(actor, critic, k=1.0 if k is None else k, quantile=variant.quantile)
    else:
        loss = TQCLoss(actor, critic, top_quantiles_to_drop_per_net=drop)
    loss.make_value_estimator(gamma=gamma)
    updater = Updater(
        loss,
        actor_lr=actor_lr,
        critic_lr=critic_lr,
        alpha_lr=alpha_lr,
        tau=tau,
        compile=compile,
    )
    return loss, updater

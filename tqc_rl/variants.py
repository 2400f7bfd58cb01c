"""Named variants of Appendices E and F (TD3 with Q/B/T/P, SAC with N critics, k-SAC, kQ-SAC,
TQC with small and big critics).

A variant is a set of config values: :func:`tqc_rl.train.config.apply_variant` sets them (for
any name of :data:`VARIANTS`), :func:`~tqc_rl.train.config.variant_name` reads the name back, and
:func:`tqc_rl.train.algorithms.build_algorithm` builds every variant from its config; the
networks, and the policy that collects for each loss, are in :mod:`tqc_rl.modules`. See
``docs/variants.md`` for the table.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Literal

from tqc_rl.modules import BIG_CRITIC_CELLS, SMALL_CRITIC_CELLS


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

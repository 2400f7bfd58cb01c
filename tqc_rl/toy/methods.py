"""The bias-control methods of Appendix C: AVG, MIN and TQC critics, and Figure 4's grid."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from torch import Tensor

from tqc_rl.objectives.functional import quantile_huber_loss
from tqc_rl.toy.sorting import torch_sort

ColumnSort = Callable[[Tensor], Tensor]

METHODS = ("avg", "min", "tqc")


@dataclass(frozen=True)
class MethodConfig:
    """One bias-control configuration (one point of Figure 4).

    Args:
        method: ``"avg"`` (mean of N Q-networks), ``"min"`` (min of N Q-networks) or
            ``"tqc"`` (N Z-networks, pooled atoms with the top ``N * d`` dropped).
        n_nets: ``N >= 1``.
        drop_per_net: ``d``, TQC only: ``0 <= d < n_atoms``.
        n_atoms: ``M``: 1 for AVG and MIN, the atoms per Z-network for TQC.
    """

    method: str
    n_nets: int
    drop_per_net: int = 0
    n_atoms: int = 1

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if not isinstance(self.n_nets, int) or self.n_nets < 1:
            raise ValueError(f"n_nets must be an integer >= 1, got {self.n_nets!r}")
        if self.method == "tqc":
            if not 0 <= self.drop_per_net < self.n_atoms:
                raise ValueError(
                    f"drop_per_net must be in [0, n_atoms) = [0, {self.n_atoms}), "
                    f"got {self.drop_per_net}"
                )
        elif self.drop_per_net != 0 or self.n_atoms != 1:
            raise ValueError(
                f"{self.method} uses plain Q-networks: drop_per_net must be 0 and n_atoms 1, "
                f"got {self.drop_per_net} and {self.n_atoms}"
            )

    @property
    def parameter(self) -> tuple[str, int]:
        """The varied parameter: ``("N", n_nets)`` for AVG/MIN, ``("d", drop_per_net)`` for TQC."""
        if self.method == "tqc":
            return "d", self.drop_per_net
        return "N", self.n_nets

    @property
    def label(self) -> str:
        name, value = self.parameter
        return f"{self.method.upper()} {name}={value}"

    def critic_atoms(self, outputs: Tensor, sort_columns: ColumnSort = torch_sort) -> Tensor:
        """The atoms whose mean is the policy objective ``Qhat`` (Table 1 of the paper).

        Args:
            outputs: network outputs, shape ``[S, N, M, G]`` (``G`` actions per seed).
            sort_columns: sorts ``[n, L]`` along dim 0 (see :mod:`tqc_rl.toy.sorting`).

        Returns:
            ``[1, S, G]`` for AVG (mean over nets) and MIN (min over nets); for TQC the
            ``K = N * (M - d)`` kept pooled atoms in ascending order, ``[K, S, G]``.
        """
        if self.method == "avg":
            return outputs.mean(dim=1).movedim(1, 0)
        if self.method == "min":
            return outputs.amin(dim=1).movedim(1, 0)
        n_seeds, n_nets, n_atoms, n_actions = outputs.shape
        pooled = outputs.permute(1, 2, 0, 3).reshape(n_nets * n_atoms, n_seeds * n_actions)
        n_kept = n_nets * (n_atoms - self.drop_per_net)
        return sort_columns(pooled)[:n_kept].view(n_kept, n_seeds, n_actions)

    def loss(self, predictions: Tensor, targets: Tensor, *, kappa: float) -> Tensor:
        """Per-seed critic loss: MSE for AVG/MIN, quantile Huber for TQC.

        Args:
            predictions: ``[S, B, N, M]`` outputs on the buffer.
            targets: ``[S, B, K]`` TD target atoms (``K = 1`` for AVG/MIN).

        Returns:
            ``[S]``: the mean over buffer, nets (and atoms) of each seed.
        """
        if self.method == "tqc":
            return quantile_huber_loss(predictions, targets, kappa=kappa, reduction="none").mean(-1)
        return (predictions[..., 0] - targets).square().mean(dim=(-2, -1))


def avg(n_nets: int) -> MethodConfig:
    return MethodConfig("avg", n_nets)


def min_(n_nets: int) -> MethodConfig:
    return MethodConfig("min", n_nets)


def tqc(drop_per_net: int, *, n_nets: int = 2, n_atoms: int = 25) -> MethodConfig:
    return MethodConfig("tqc", n_nets, drop_per_net, n_atoms)


PAPER_AVG_N = (3, 5, 10, 20, 50)
PAPER_MIN_N = (2, 3, 4, 6, 8, 10)
PAPER_TQC_D = (0, 1, 2, 3, 4, 5, 6, 7, 10, 13, 16)


def paper_configs(
    *,
    avg_n: Sequence[int] = PAPER_AVG_N,
    min_n: Sequence[int] = PAPER_MIN_N,
    tqc_d: Sequence[int] = PAPER_TQC_D,
    tqc_n: int = 2,
    tqc_atoms: int = 25,
) -> list[MethodConfig]:
    """The configurations of Figure 4 (22 with the defaults); an empty grid skips a method."""
    return (
        [avg(n) for n in avg_n]
        + [min_(n) for n in min_n]
        + [tqc(d, n_nets=tqc_n, n_atoms=tqc_atoms) for d in tqc_d]
    )

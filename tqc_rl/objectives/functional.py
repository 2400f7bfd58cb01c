"""Pure tensor functions: the quantile Huber loss, atom truncation, min/max targets.

Shapes use ``N`` for critics, ``M`` for atoms per critic and ``K`` for target atoms.
Every function works for any leading batch shape ``...``.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

Reduction = Literal["mean", "sum", "none"]
_REDUCTIONS = ("mean", "sum", "none")


def quantile_fractions(n_quantiles: int, *, device=None, dtype=None) -> Tensor:
    """Midpoint quantile fractions ``tau_m = (m + 0.5) / M``, shape ``[M]``."""
    return (torch.arange(n_quantiles, device=device, dtype=dtype) + 0.5) / n_quantiles


def quantile_huber_loss(
    quantiles: Tensor,
    targets: Tensor,
    *,
    kappa: float = 1.0,
    reduction: Reduction = "mean",
) -> Tensor:
    """Quantile Huber loss of every predicted atom against every target atom.

    ``delta = target_k - quantile_m`` pairwise, ``rho = |tau_m - 1{delta < 0}| * L_kappa(delta)``
    with the indicator on the detached delta and ``L_kappa(delta) = 0.5 delta^2`` for
    ``|delta| <= kappa``, else ``kappa (|delta| - kappa / 2)``.

    Args:
        quantiles: predicted atoms, shape ``[..., N, M]``.
        targets: target atoms (no gradient is taken through them), shape ``[..., K]``.

    Keyword Args:
        kappa: Huber threshold, ``> 0``. The paper uses 1.
        reduction: ``"mean"`` averages over batch, critics, atoms and target atoms (the
            official implementation's value, and sb3-contrib's with
            ``sum_over_quantiles=False``); ``"none"`` returns one value per batch element,
            shape ``[...]`` (the mean over ``N, M, K``); ``"sum"`` sums those values.

    Returns:
        A scalar, or a tensor of shape ``[...]`` for ``reduction="none"``.
    """
    if kappa <= 0:
        raise ValueError(f"kappa must be > 0, got {kappa}")
    if reduction not in _REDUCTIONS:
        raise ValueError(f"reduction must be one of {_REDUCTIONS}, got {reduction!r}")
    if quantiles.ndim < 2 or targets.ndim < 1:
        raise ValueError(
            f"quantiles must be [..., N, M] and targets [..., K]; got shapes "
            f"{tuple(quantiles.shape)} and {tuple(targets.shape)}"
        )
    if quantiles.shape[:-2] != targets.shape[:-1]:
        raise ValueError(
            "quantiles [..., N, M] and targets [..., K] must share their batch shape; got "
            f"quantiles {tuple(quantiles.shape)} and targets {tuple(targets.shape)}"
        )
    per_element, _ = _QuantileHuberMean.apply(quantiles, targets.detach(), kappa)  # [...]
    if reduction == "none":
        return per_element
    if reduction == "sum":
        return per_element.sum()
    return per_element.mean()


class _QuantileHuberMean(torch.autograd.Function):
    """Mean over ``N, M, K`` of ``rho``, with the gradient written out.

    ``c = clamp(delta, -kappa, kappa)`` is the Huber derivative, so ``L_kappa(delta) =
    c (delta - c / 2)`` and ``d rho / d quantile = -|tau - 1{delta < 0}| c``: the backward
    needs only that weighted derivative summed over ``K`` (``[..., N, M]``), not the
    several ``[..., N, M, K]`` intermediates autograd would keep.

    It exists only for speed (the memory traffic of the update, eager and compiled:
    docs/performance.md); the maths is the module docstring's formula. tests/test_functional.py
    checks it against that formula written as plain tensor ops and differentiated by
    autograd, values and gradients, eager, under ``torch.vmap`` and under ``torch.compile``
    (``test_hand_written_backward_equals_autograd_of_the_plain_loss`` and the tests after it).
    """

    # torch.func generates the rule under torch.vmap from the forward and backward (a
    # hand-written vmap staticmethod is not traceable by torch.compile in torch 2.16)
    generate_vmap_rule = True

    @staticmethod
    def forward(quantiles: Tensor, targets: Tensor, kappa: float) -> tuple[Tensor, Tensor]:
        delta = targets[..., None, None, :] - quantiles[..., :, :, None]  # [..., N, M, K]
        clipped = delta.clamp(-kappa, kappa)
        tau = quantile_fractions(quantiles.shape[-1], device=delta.device, dtype=delta.dtype)
        # |tau - 1{delta < 0}| as |tau - 1/2 + sign(delta) / 2| (they differ only at
        # delta = 0, where clipped = 0): no boolean tensor, which inductor's CPU code
        # would store with scalar instructions.
        weight = torch.add(tau[:, None] - 0.5, delta.sign(), alpha=0.5).abs_()
        slope = weight.mul_(clipped)
        # out of place: torch.compile of a vmapped loss (VectorizedUpdater) traces this
        # forward with autograd, which an in-place update of delta would break
        # both reductions over K alone, so that inductor computes them in one fused pass
        # over delta (docs/performance.md: 8% -> 6% of the compiled update); then over N, M
        per_atom = (slope * torch.sub(delta, clipped, alpha=0.5)).sum(dim=-1)  # [..., N, M]
        per_element = per_atom.mean(dim=(-2, -1)) / delta.shape[-1]
        count = delta.shape[-3] * delta.shape[-2] * delta.shape[-1]
        return per_element, slope.sum(dim=-1) / count

    @staticmethod
    def setup_context(ctx, inputs: tuple, output: tuple[Tensor, Tensor]) -> None:
        ctx.mark_non_differentiable(output[1])
        ctx.save_for_backward(output[1])

    @staticmethod
    def backward(ctx, grad: Tensor, _: Tensor) -> tuple[Tensor, None, None]:
        (mean_slope,) = ctx.saved_tensors  # [..., N, M]: d per_element / d quantiles, negated
        return mean_slope * grad[..., None, None].neg(), None, None


def _check_drop(n_atoms: int, drop_per_net: int) -> None:
    if drop_per_net < 0:
        raise ValueError(f"drop_per_net must be >= 0, got {drop_per_net}")
    if drop_per_net >= n_atoms:
        raise ValueError(
            f"drop_per_net must be < n_quantiles ({n_atoms}) so that atoms are left after "
            f"truncation, got {drop_per_net}"
        )


def truncate_atoms(
    atoms: Tensor,
    drop_per_net: int,
    *,
    pooled: bool = True,
    return_dropped_counts: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """Drop the largest atoms of a critic ensemble and return the rest, sorted.

    Args:
        atoms: ensemble atoms, shape ``[..., N, M]``.
        drop_per_net: atoms ``d`` dropped per critic, ``0 <= d < M``.

    Keyword Args:
        pooled: ``True`` (the paper): pool all ``N * M`` atoms and drop the top ``N * d``.
            ``False``: drop each critic's own top ``d``, then pool ("truncated but not
            pooled", Appendix E).
        return_dropped_counts: also return how many of the dropped atoms each critic
            contributed, shape ``[..., N]`` (integer, sums to ``N * d``; Appendix H). With
            ``pooled=False`` every critic contributes exactly ``d``.

    Returns:
        Kept atoms in ascending order, shape ``[..., N * (M - d)]``; with
        ``return_dropped_counts``, the tuple ``(kept, counts)``.
    """
    if atoms.ndim < 2:
        raise ValueError(f"atoms must be [..., N, M], got shape {tuple(atoms.shape)}")
    n_critics, n_atoms = atoms.shape[-2:]
    _check_drop(n_atoms, drop_per_net)
    n_kept = n_critics * (n_atoms - drop_per_net)
    if pooled:
        sorted_atoms, order = atoms.flatten(-2).sort(dim=-1)
        kept = sorted_atoms[..., :n_kept]
        if not return_dropped_counts:
            return kept
        owner = torch.div(order[..., n_kept:], n_atoms, rounding_mode="floor")
        counts = torch.zeros(*atoms.shape[:-1], dtype=torch.long, device=atoms.device)
        # out of place, so that it also runs under vmap (seed-vectorised training)
        return kept, counts.scatter_add(-1, owner, torch.ones_like(owner))
    per_critic = atoms.sort(dim=-1).values[..., : n_atoms - drop_per_net]
    kept = per_critic.flatten(-2).sort(dim=-1).values
    if not return_dropped_counts:
        return kept
    counts = torch.full(atoms.shape[:-1], drop_per_net, dtype=torch.long, device=atoms.device)
    return kept, counts


def dropped_atom_proportions(counts: Tensor, drop_per_net: int) -> tuple[Tensor, Tensor]:
    """Per-critic share of the dropped atoms, averaged over the batch (Appendix H).

    Args:
        counts: dropped atoms per critic, shape ``[..., N]``, from :func:`truncate_atoms`.
        drop_per_net: ``d``; each row of ``counts`` sums to ``N * d``.

    Returns:
        ``(sorted, unsorted)``, each shape ``[N]`` and summing to 1: ``sorted`` sorts each
        row in descending order before averaging (Figure 20), ``unsorted`` averages per
        critic index (Figure 21). Both are zero when ``d = 0`` (nothing is dropped).
    """
    n_critics = counts.shape[-1]
    total = n_critics * drop_per_net
    rows = counts.reshape(-1, n_critics).to(torch.get_default_dtype())
    if total == 0:
        zeros = rows.new_zeros(n_critics)
        return zeros, zeros.clone()
    share = rows / total
    return share.sort(dim=-1, descending=True).values.mean(0), share.mean(0)


def check_k(k: float) -> float:
    """Validate the min/max interpolation coefficient ``k`` of :func:`min_max_combination`."""
    if not 0.0 <= k <= 1.0:
        raise ValueError(f"k must be in [0, 1] (1: min over critics, 0: max), got {k}")
    return float(k)


def min_max_combination(atoms: Tensor, k: float = 1.0) -> Tensor:
    """``k * min + (1 - k) * max`` over critics, atom by atom on each critic's sorted atoms.

    With one atom per critic (``M = 1``) this is the Clipped Double Q-learning estimate
    (``k = 1``, Fujimoto et al. 2018) or its interpolation towards the max (k-SAC,
    Appendix F.2). With ``M`` atoms the ``m``-th smallest atoms of the critics are combined,
    which keeps the result sorted (kQ-SAC; ``k = 1`` is the atom-wise min).

    Args:
        atoms: critic atoms, shape ``[*B, N, M]`` with ``N >= 2``.
        k: interpolation coefficient in ``[0, 1]``.

    Returns:
        Combined atoms in ascending order, shape ``[*B, M]``.
    """
    check_k(k)
    if atoms.ndim < 2 or atoms.shape[-2] < 2:
        raise ValueError(
            f"atoms must be [*B, N, M] with N >= 2 critics to take a min/max over, got shape "
            f"{tuple(atoms.shape)}"
        )
    sorted_atoms = atoms.sort(dim=-1).values if atoms.shape[-1] > 1 else atoms
    lowest = sorted_atoms.amin(dim=-2)
    if k == 1.0:
        return lowest
    return k * lowest + (1.0 - k) * sorted_atoms.amax(dim=-2)


def critic_regression_loss(
    atoms: Tensor, target: Tensor, *, quantile: bool, kappa: float = 1.0
) -> Tensor:
    """Per-sample critic loss: quantile Huber (``quantile=True``) or summed squared error.

    Args:
        atoms: predicted atoms, shape ``[*B, N, M]``.
        target: target atoms (detached inside), shape ``[*B, K]``.

    Keyword Args:
        quantile: ``True``: :func:`~tqc_rl.objectives.quantile_huber_loss` (mean over
            ``N, M, K``). ``False``: scalar critics (``M = K = 1``) regressed with the squared
            error summed over critics, as in TD3/SAC (``torchrl``'s ``loss_function="l2"``).
        kappa: Huber threshold of the quantile loss.

    Returns:
        Loss per sample, shape ``[*B]``.
    """
    if quantile:
        return quantile_huber_loss(atoms, target, kappa=kappa, reduction="none")
    if atoms.shape[-1] != 1 or target.shape[-1] != 1:
        raise ValueError(
            "the squared-error loss needs scalar critics and targets ([*B, N, 1] and [*B, 1]), "
            f"got atoms {tuple(atoms.shape)} and target {tuple(target.shape)}"
        )
    return (atoms.squeeze(-1) - target.detach()).square().sum(dim=-1)


def max_td_error(atoms: Tensor, target: Tensor) -> Tensor:
    """Largest over critics of ``|mean target atom - mean predicted atom|``, shape ``[*B]``."""
    return (target.mean(-1, keepdim=True) - atoms.mean(-1)).abs().amax(-1).detach()

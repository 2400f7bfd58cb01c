"""The ensemble layers every network is built from: ``N`` members' linear layers, LayerNorms
and batch renormalisations as single batched kernels, and the ReLU whose backward reads its
output."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class EnsembleLinear(nn.Module):
    """``N`` independent linear layers applied in one batched matmul.

    Holds ``weight`` ``[N, in, out]`` and ``bias`` ``[N, 1, out]``, each member initialised
    independently as ``nn.Linear`` would (every entry ``U(-1/sqrt(in), 1/sqrt(in))``).

    Shape:
        ``[N, B, in] -> [N, B, out]``, or a shared input ``[B, in] -> [N, B, out]``: one
        ``baddbmm`` either way, with a contiguous output.

    ``forward(x, compute_dtype)`` casts the input and the parameters to ``compute_dtype``
    for the matmul (the output has that dtype; gradients reach the parameters in theirs);
    by default it computes in the parameters' dtype.
    """

    def __init__(
        self,
        n_members: int,
        in_features: int,
        out_features: int,
        *,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        self.n_members, self.in_features, self.out_features = n_members, in_features, out_features
        factory = {"device": device, "dtype": dtype}
        self.weight = nn.Parameter(torch.empty(n_members, in_features, out_features, **factory))
        self.bias = nn.Parameter(torch.empty(n_members, 1, out_features, **factory))
        self.reset_parameters()

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """Draw every entry ``U(-1/sqrt(in), 1/sqrt(in))`` from ``generator`` (``None``: the
        global one), the weight first."""
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight, -bound, bound, generator=generator)
        nn.init.uniform_(self.bias, -bound, bound, generator=generator)

    def forward(self, x: Tensor, compute_dtype: torch.dtype | None = None) -> Tensor:
        weight, bias = self.weight, self.bias
        if compute_dtype is not None and compute_dtype != weight.dtype:
            weight, bias = weight.to(compute_dtype), bias.to(compute_dtype)
        x = x.to(weight.dtype)
        if x.ndim == 2:  # shared input, read by every member without a copy
            x = x.expand(self.n_members, *x.shape)
        return torch.baddbmm(bias, x, weight)

    @torch.no_grad()
    def load_member(self, index: int, linear: nn.Linear) -> None:
        """Copy one member's weights from an ``nn.Linear``."""
        self.weight[index].copy_(linear.weight.T)
        self.bias[index, 0].copy_(linear.bias)

    def extra_repr(self) -> str:
        return f"n_members={self.n_members}, in={self.in_features}, out={self.out_features}"


class EnsembleLayerNorm(nn.Module):
    """``N`` independent LayerNorms, one per member, over each member's features.

    Each member has its own affine ``weight`` and ``bias`` ``[N, width]`` (ones and zeros,
    as ``nn.LayerNorm``); ``eps`` is ``nn.LayerNorm``'s. Computes in the parameters' dtype.

    Shape:
        ``[N, B, width] -> [N, B, width]``.
    """

    def __init__(
        self,
        n_members: int,
        width: int,
        *,
        eps: float = 1e-5,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        self.n_members, self.width, self.eps = n_members, width, eps
        factory = {"device": device, "dtype": dtype}
        self.weight = nn.Parameter(torch.empty(n_members, width, **factory))
        self.bias = nn.Parameter(torch.empty(n_members, width, **factory))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.ones_(self.weight)
        nn.init.zeros_(self.bias)

    def forward(self, x: Tensor) -> Tensor:
        x = F.layer_norm(x.to(self.weight.dtype), (self.width,), eps=self.eps)
        return torch.addcmul(self.bias.unsqueeze(-2), x, self.weight.unsqueeze(-2))

    def extra_repr(self) -> str:
        return f"n_members={self.n_members}, width={self.width}, eps={self.eps}"


class EnsembleBatchRenorm(nn.Module):
    """``N`` independent batch renormalisations, one per member, over the batch (Ioffe 2017,
    "Batch Renormalization"; CrossQ's critic layers, Bhatt et al. 2024).

    In training mode ``(x - mean_B) / std_B * r + d`` with the batch's mean and (unbiased)
    variance, ``std = sqrt(var + eps)``; ``r = 1`` and ``d = 0`` (batch norm) for the first
    ``warmup_steps`` training forwards, then ``r = clamp(std_B / std_running, 1/max_r,
    max_r)`` and ``d = clamp((mean_B - mean_running) / std_running, -max_d, max_d)`` (no
    gradient), the paper's formula; every training forward moves the running statistics
    by ``momentum`` as sb3-contrib's ``BatchRenorm`` does (its warm-up and its eval mode
    give the same numbers; after the warm-up it writes the correction as a shifted mean and
    variance, whose gradient is NaN for a feature constant over the batch, a dead ReLU).
    In eval mode the running statistics normalise and nothing changes. No host sync (the
    warm-up is a tensor ``where``). Affine ``weight`` and ``bias`` ``[N, width]``; running
    statistics and the forward count are buffers (in the ``state_dict``).

    Shape:
        ``[N, B, width]`` or a shared input ``[B, width]`` -> ``[N, B, width]``.
    """

    def __init__(
        self,
        n_members: int,
        width: int,
        *,
        momentum: float = 0.01,
        eps: float = 1e-3,
        warmup_steps: int = 100_000,
        max_r: float = 3.0,
        max_d: float = 5.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        self.n_members, self.width = n_members, width
        self.momentum, self.eps, self.warmup_steps = momentum, eps, warmup_steps
        self.max_r, self.max_d = max_r, max_d
        factory = {"device": device, "dtype": dtype}
        self.weight = nn.Parameter(torch.empty(n_members, width, **factory))
        self.bias = nn.Parameter(torch.empty(n_members, width, **factory))
        self.register_buffer("running_mean", torch.empty(n_members, width, **factory))
        self.register_buffer("running_var", torch.empty(n_members, width, **factory))
        self.register_buffer("steps", torch.zeros((), dtype=torch.long, device=device))
        self.reset_parameters()

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """Affine identity, running statistics of a fresh layer (mean 0, variance 1), no
        forward counted."""
        nn.init.ones_(self.weight)
        nn.init.zeros_(self.bias)
        self.running_mean.zero_()
        self.running_var.fill_(1.0)
        self.steps.zero_()

    def forward(self, x: Tensor) -> Tensor:
        x = x.to(self.weight.dtype)
        if x.ndim == 2:
            x = x.expand(self.n_members, *x.shape)
        if self.training:
            mean, var = x.mean(dim=1), x.var(dim=1)  # [N, width]
            std = (var + self.eps).sqrt()
            running_std = (self.running_var + self.eps).sqrt()
            r = (std / running_std).detach().clamp(1 / self.max_r, self.max_r)
            d = ((mean - self.running_mean) / running_std).detach().clamp(-self.max_d, self.max_d)
            renorm = self.steps > self.warmup_steps
            r, d = torch.where(renorm, r, 1.0), torch.where(renorm, d, 0.0)
            x = (x - mean.unsqueeze(1)) / std.unsqueeze(1) * r.unsqueeze(1) + d.unsqueeze(1)
            with torch.no_grad():  # add_, not +=: no attribute assignment under functional_call
                self.running_mean.add_(self.momentum * (mean.detach() - self.running_mean))
                self.running_var.add_(self.momentum * (var.detach() - self.running_var))
                self.steps.add_(1)
        else:
            x = (x - self.running_mean.unsqueeze(1)) / (
                self.running_var.unsqueeze(1) + self.eps
            ).sqrt()
        return torch.addcmul(self.bias.unsqueeze(1), x, self.weight.unsqueeze(1))

    def extra_repr(self) -> str:
        return (f"n_members={self.n_members}, width={self.width}, momentum={self.momentum}, "
                f"eps={self.eps}, warmup_steps={self.warmup_steps}")  # fmt: skip


class _ReLUFromOutput(torch.autograd.Function):
    """``relu`` whose backward reads its output: ``grad * sign(out)``.

    Same values and gradients as ``torch.relu`` (for finite inputs; see below). Under
    ``torch.compile`` on a CPU, ``torch.relu``'s backward makes inductor store a boolean
    mask per activation, and in torch 2.14 that store is scalar code, far slower than the
    ReLU itself (measured in docs/training.md, ``python -m bench.kernels``). ``out`` is
    saved anyway (the next layer's weight gradient needs it), so this backward costs no
    memory.

    Traced by ``torch.compile`` inside ``torch.vmap``
    (:class:`~tqc_rl.train.batched_seeds.VectorizedUpdater`),
    dynamo differentiates the forward instead of calling :meth:`backward`, so while
    compiling the forward is the straight-through form ``out + (x - x.detach()) * sign(out)``:
    the same values and the same ``grad * sign(out)`` gradient, with no mask. An infinite
    input gives NaN there instead of ``relu``'s ``inf`` or ``0``, where training has
    diverged anyway (the loop's non-finite check stops it).

    It exists only for speed. tests/test_modules.py checks it against ``torch.relu``
    (values and gradients, eager, under ``torch.func`` transforms, and compiled with and
    without ``torch.vmap``: ``test_relu_from_output_equals_torch_relu_values_and_gradients``,
    ``test_compiled_relu_from_output_equals_torch_relu``).
    """

    # elementwise forward and backward: torch.func generates the rule under torch.vmap
    # (TorchRL's losses vmap critics over stacked parameters; VectorizedUpdater vmaps over
    # seeds). A hand-written vmap staticmethod is not traceable by torch.compile in 2.16.
    generate_vmap_rule = True

    @staticmethod
    def forward(x: Tensor) -> Tensor:
        if torch.compiler.is_compiling():
            out = x.clamp_min(0).detach()
            return out + (x - x.detach()) * out.sign()
        return x.clamp_min(0)

    @staticmethod
    def setup_context(ctx, inputs: tuple[Tensor], output: Tensor) -> None:
        ctx.save_for_backward(output)

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        (out,) = ctx.saved_tensors
        return grad * out.sign()


class ReLUFromOutput(nn.Module):
    """``nn.ReLU`` with the backward of :class:`_ReLUFromOutput`; the critics and actors run
    it for ``activation=nn.ReLU``."""

    def forward(self, x: Tensor) -> Tensor:
        if not torch.is_grad_enabled():  # acting and evaluation: no autograd.Function call
            return x.clamp_min(0)
        return _ReLUFromOutput.apply(x)


def _fast_activation(activation: type[nn.Module]) -> type[nn.Module]:
    """``activation``, with ``nn.ReLU`` replaced by :class:`ReLUFromOutput`."""
    return ReLUFromOutput if activation is nn.ReLU else activation

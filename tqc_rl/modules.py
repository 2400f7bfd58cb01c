"""Networks: the fused quantile-critic ensemble, the TanhNormal actor, TD3's deterministic actor
and its exploration policy, and scalar critics shaped for TorchRL's own losses."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import Tensor, nn
from torchrl.data import Bounded, TensorSpec
from torchrl.envs.utils import ExplorationType
from torchrl.modules import (
    MLP,
    AdditiveGaussianModule,
    ProbabilisticActor,
    SafeSequential,
    TanhModule,
    TanhNormal,
)

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
HIDDEN_DTYPES = (None, torch.bfloat16)
SMALL_CRITIC_CELLS = (256, 256)
BIG_CRITIC_CELLS = (512, 512, 512)
ACTOR_CELLS = (256, 256)
BLOCKS = ("mlp", "simba")  # the hidden layers of the networks; see QuantileCriticEnsemble
SIMBA_EXPANSION = 4  # SimBa's inverted bottleneck: a block's MLP is 4x its width wide
RESET_LAYERS = ("all", "last")  # what reset_parameters reinitialises


def _check_positive(name: str, value: int) -> None:
    if not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


def check_network_options(
    num_cells: Sequence[int],
    *,
    block: str = "mlp",
    layer_norm: bool = False,
    dropout: float = 0.0,
    hidden_dtype: torch.dtype | None = None,
    batch_renorm: bool = False,
    names: Mapping[str, str] | None = None,
) -> None:
    """Raise ``ValueError`` for options of :class:`QuantileCriticEnsemble` that do not fit.

    ``names`` maps an argument to the name the message gives it (a config key, e.g.
    ``{"dropout": "networks.critic_dropout"}``).
    """

    def key(argument: str) -> str:
        return (names or {}).get(argument, argument)

    if block not in BLOCKS:
        raise ValueError(f"{key('block')} must be one of {', '.join(BLOCKS)}, got {block!r}")
    if not 0.0 <= dropout < 1.0:
        raise ValueError(f"{key('dropout')} must be in [0, 1), got {dropout}")
    if block != "simba":
        return
    if not num_cells or len(set(num_cells)) != 1:
        raise ValueError(
            f"{key('num_cells')} must repeat one width, one entry per residual block, for "
            f"{key('block')}=simba, got {tuple(num_cells)}"
        )
    simba_excludes = {"layer_norm": layer_norm, "dropout": dropout,
                      "hidden_dtype": hidden_dtype, "batch_renorm": batch_renorm}  # fmt: skip
    for argument, value in simba_excludes.items():
        if value:
            raise ValueError(
                f"{key(argument)}={value} applies to {key('block')}=mlp only (SimBa's blocks "
                "normalise their inputs themselves)"
            )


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

    Traced by ``torch.compile`` inside ``torch.vmap`` (:class:`~tqc_rl.update.VectorizedUpdater`),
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

    @staticmethod
    def forward(x: Tensor) -> Tensor:
        if torch.compiler.is_compiling():
            out = x.clamp_min(0).detach()
            return out + (x - x.detach()) * out.sign()
        return x.clamp_min(0)

    @staticmethod
    def vmap(info, in_dims: tuple[int | None], x: Tensor) -> tuple[Tensor, int | None]:
        # elementwise: the batched tensor goes through as it is (TorchRL's losses vmap
        # critics over stacked parameters; VectorizedUpdater vmaps over seeds)
        return _ReLUFromOutput.apply(x), in_dims[0]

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


class QuantileCriticEnsemble(nn.Module):
    """``N`` independent MLP critics evaluated in one batched pass per layer.

    Every layer is an :class:`EnsembleLinear`: the first, whose input all critics share,
    runs as a single matmul; later layers run as one ``baddbmm``. Every member is
    initialised independently as ``nn.Linear`` would initialise it.

    The hidden layers (``block``; docs/sample_efficient.md gives the sources):

    * ``"mlp"``: ``linear -> [dropout] -> [LayerNorm] -> activation`` per entry of
      ``num_cells``. Dropout then LayerNorm is DroQ's order (Hiraoka et al. 2022, "Dropout
      Q-Functions for Doubly Efficient Reinforcement Learning"; sbx's ``ContinuousCritic``:
      ``Dense, Dropout, LayerNorm, activation``); every critic draws its own dropout mask and
      has its own LayerNorm (:class:`EnsembleLayerNorm`). With ``batch_renorm``, CrossQ's
      critic (Bhatt et al. 2024; sb3-contrib's ``CrossQ`` critic): an
      :class:`EnsembleBatchRenorm` before every linear layer, the output layer's included
      (``renorm -> linear -> activation`` per hidden layer, then ``renorm -> linear``).
    * ``"simba"``: SimBa (Lee et al. 2024, "SimBa: Simplicity Bias for Scaling Up Parameters
      in Deep Reinforcement Learning"; sbx's ``SimbaContinuousCritic``): a linear embedding
      to the width ``w`` of ``num_cells`` (one entry per residual block, all equal), blocks
      ``h + W2 act(W1 LayerNorm(h))`` with ``W1`` ``w -> 4w`` and ``W2`` ``4w -> w``, then a
      LayerNorm before the output layer. Initialised as ``nn.Linear`` (SimBa draws
      orthogonal weights, sbx He-normal ones in the blocks).

    ``layers`` holds the linear layers in the order they are drawn (the output layer last),
    ``norms`` the LayerNorms, ``renorms`` the batch renormalisations.

    Args:
        in_features: width of the concatenated inputs (observation + action).

    Keyword Args:
        n_critics: ensemble size ``N >= 1``.
        n_quantiles: atoms per critic ``M >= 1`` (``1`` gives a plain Q ensemble).
        num_cells: hidden widths.
        activation: activation class, instantiated once; ``nn.ReLU`` runs as
            :class:`ReLUFromOutput` (the same function, a faster compiled backward).
        hidden_dtype: opt-in lower precision for the hidden layers' matmuls, ``None``
            (the parameters' dtype) or ``torch.bfloat16``. Parameters, gradients, the last
            layer and the output stay in the parameters' dtype; see docs/training.md for
            its speed and its effect on learning. ``block="mlp"`` only.
        layer_norm: a LayerNorm after each hidden linear layer (``block="mlp"``).
        dropout: the dropout probability in ``[0, 1)`` after each hidden linear layer
            (``block="mlp"``; active in training mode).
        block: ``"mlp"`` or ``"simba"`` (:data:`BLOCKS`).
        batch_renorm: CrossQ's batch renormalisation before each linear layer
            (``block="mlp"``; sb3-contrib's defaults: momentum 0.01, eps 1e-3, 100 000
            warm-up forwards). Its batch statistics make the critic's output depend on
            the whole batch in training mode; :class:`~tqc_rl.TQCLoss` with ``crossq``
            sets the modes.

    Shape:
        ``forward(*inputs)``: inputs ``[*batch, d_i]`` are concatenated on the last
        dimension; output ``[*batch, N, M]``.
    """

    def __init__(
        self,
        in_features: int,
        *,
        n_critics: int = 5,
        n_quantiles: int = 25,
        num_cells: Sequence[int] = (512, 512, 512),
        activation: type[nn.Module] = nn.ReLU,
        hidden_dtype: torch.dtype | None = None,
        layer_norm: bool = False,
        dropout: float = 0.0,
        block: str = "mlp",
        batch_renorm: bool = False,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        if hidden_dtype not in HIDDEN_DTYPES:
            raise ValueError(f"hidden_dtype must be one of {HIDDEN_DTYPES}, got {hidden_dtype!r}")
        _check_positive("in_features", in_features)
        _check_positive("n_critics", n_critics)
        _check_positive("n_quantiles", n_quantiles)
        for width in num_cells:
            _check_positive("num_cells entries", width)
        check_network_options(num_cells, block=block, layer_norm=layer_norm, dropout=dropout,
                              hidden_dtype=hidden_dtype, batch_renorm=batch_renorm)  # fmt: skip
        self.in_features = in_features
        self.n_critics = n_critics
        self.n_quantiles = n_quantiles
        self.num_cells = tuple(num_cells)
        self.block = block
        if block == "simba":
            width, wide = self.num_cells[0], SIMBA_EXPANSION * self.num_cells[0]
            blocks = [(width, wide), (wide, width)] * len(self.num_cells)
            shapes = [(in_features, width), *blocks, (width, n_quantiles)]
            norm_widths = [width] * (len(self.num_cells) + 1)  # one per block, one at the end
        else:
            widths = (in_features, *self.num_cells, n_quantiles)
            shapes = list(zip(widths[:-1], widths[1:]))
            norm_widths = list(self.num_cells) if layer_norm else []
        factory = {"device": device, "dtype": dtype}
        self.layers = nn.ModuleList(
            EnsembleLinear(n_critics, w_in, w_out, **factory) for w_in, w_out in shapes
        )
        self.norms = nn.ModuleList(EnsembleLayerNorm(n_critics, w, **factory) for w in norm_widths)
        renorm_widths = (in_features, *self.num_cells) if batch_renorm else ()
        self.renorms = nn.ModuleList(
            EnsembleBatchRenorm(n_critics, w, **factory) for w in renorm_widths
        )
        self.dropout = nn.Dropout(dropout) if dropout else None
        self.activation = _fast_activation(activation)()
        self.hidden_dtype = hidden_dtype

    def forward(self, *inputs: Tensor) -> Tensor:
        x = torch.cat(inputs, dim=-1) if len(inputs) > 1 else inputs[0]
        if x.shape[-1] != self.in_features:
            raise ValueError(
                f"critic expects inputs with {self.in_features} features in total, got "
                f"shape {tuple(x.shape)}"
            )
        batch_shape = x.shape[:-1]
        h = x.reshape(-1, self.in_features)
        h = self._simba(h) if self.block == "simba" else self._mlp(h)
        h = self.layers[-1](h)  # [N, B, M]
        return h.transpose(0, 1).reshape(*batch_shape, self.n_critics, self.n_quantiles)

    def _mlp(self, h: Tensor) -> Tensor:
        """``block="mlp"``'s hidden layers: ``[B, in]`` (or ``[N, B, in]``) -> ``[N, B, w]``."""
        for index, layer in enumerate(self.layers[:-1]):
            if self.renorms:
                h = self.renorms[index](h)
            h = layer(h, self.hidden_dtype)
            if self.dropout is not None:
                h = self.dropout(h)
            if self.norms:
                h = self.norms[index](h)
            h = self.activation(h)
        return self.renorms[-1](h) if self.renorms else h

    def _simba(self, h: Tensor) -> Tensor:
        """``block="simba"``'s embedding, residual blocks and final LayerNorm:
        ``[B, in]`` -> ``[N, B, w]``."""
        h = self.layers[0](h)
        for index, norm in enumerate(self.norms[:-1]):
            up, down = self.layers[2 * index + 1], self.layers[2 * index + 2]
            h = h + down(self.activation(up(norm(h))))
        return self.norms[-1](h)

    def load_member(self, index: int, linears: Sequence[nn.Linear]) -> None:
        """Copy critic ``index``'s weights from its stack of ``nn.Linear`` layers."""
        if len(linears) != len(self.layers):
            raise ValueError(f"linears must have {len(self.layers)} layers, got {len(linears)}")
        for layer, linear in zip(self.layers, linears):
            layer.load_member(index, linear)

    def extra_repr(self) -> str:
        return (
            f"in_features={self.in_features}, n_critics={self.n_critics}, "
            f"n_quantiles={self.n_quantiles}, num_cells={self.num_cells}"
            + ("" if self.block == "mlp" else f", block={self.block}")
            + ("" if self.hidden_dtype is None else f", hidden_dtype={self.hidden_dtype}")
            + (", batch_renorm=True" if self.renorms else "")
        )


def make_critic(
    observation_dim: int,
    action_spec: TensorSpec,
    *,
    n_critics: int = 5,
    n_quantiles: int = 25,
    num_cells: Sequence[int] = (512, 512, 512),
    activation: type[nn.Module] = nn.ReLU,
    in_keys: Sequence[str] = ("observation", "action"),
    out_key: str = "state_action_value",
    hidden_dtype: torch.dtype | None = None,
    layer_norm: bool = False,
    dropout: float = 0.0,
    block: str = "mlp",
    batch_renorm: bool = False,
    device: torch.device | str | None = None,
) -> TensorDictModule:
    """A :class:`QuantileCriticEnsemble` as a ``TensorDictModule``.

    Takes the same arguments as :func:`make_actor`: the observation size and the action
    spec (e.g. ``env.action_spec``; any one-dimensional continuous spec, its size is used).
    Reads ``in_keys`` (concatenated, ``observation_dim + A`` features in total) and writes
    ``out_key`` with shape ``[*batch, n_critics, n_quantiles]``.
    ``hidden_dtype=torch.bfloat16`` is the opt-in bf16 path of the hidden layers;
    ``layer_norm``, ``dropout``, ``block`` and ``batch_renorm`` are
    :class:`QuantileCriticEnsemble`'s (the defaults: today's critics).
    """
    _check_positive("observation_dim", observation_dim)
    ensemble = QuantileCriticEnsemble(
        observation_dim + _action_dim(action_spec),
        n_critics=n_critics,
        n_quantiles=n_quantiles,
        num_cells=num_cells,
        activation=activation,
        hidden_dtype=hidden_dtype,
        layer_norm=layer_norm,
        dropout=dropout,
        block=block,
        batch_renorm=batch_renorm,
        device=device,
    )
    return TensorDictModule(ensemble, in_keys=list(in_keys), out_keys=[out_key])


class ClampedNormalParams(nn.Module):
    """Split ``[..., 2 * A]`` into ``loc`` and ``scale = exp(clamp(log_std, -20, 2))``."""

    def forward(self, params: Tensor) -> tuple[Tensor, Tensor]:
        loc, log_std = params.chunk(2, dim=-1)
        return loc, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX).exp()


def _describe_spec(action_spec: object) -> str:
    dtype = getattr(action_spec, "dtype", None)
    return type(action_spec).__name__ + ("" if dtype is None else f" with dtype {dtype}")


def _action_dim(action_spec: TensorSpec) -> int:
    """The size ``A`` of a one-dimensional continuous action spec (what critics read)."""
    if not isinstance(action_spec, TensorSpec) or not action_spec.dtype.is_floating_point:
        raise ValueError(
            "action_spec must be a continuous torchrl TensorSpec (e.g. env.action_spec or "
            f"torchrl.data.Bounded(-1.0, 1.0, (A,))), got {_describe_spec(action_spec)}"
        )
    if action_spec.ndim != 1:
        raise ValueError(
            f"action_spec must be one-dimensional, got shape {tuple(action_spec.shape)}"
        )
    return action_spec.shape[-1]


def _check_action_spec(action_spec: TensorSpec) -> Bounded:
    """``action_spec``, checked to be what an actor needs: bounded, continuous, 1-D."""
    if not isinstance(action_spec, Bounded) or not action_spec.dtype.is_floating_point:
        raise ValueError(
            "action_spec must be a bounded continuous spec (torchrl.data.Bounded with a "
            f"floating dtype), got {_describe_spec(action_spec)}"
        )
    _action_dim(action_spec)
    return action_spec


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


class SingleNetwork(nn.Module):
    """One network with the options of :class:`QuantileCriticEnsemble`: a one-member
    ensemble, ``out_features`` wide.

    ``forward(*inputs)``: inputs ``[*batch, d_i]`` (concatenated) -> ``[*batch, out]``.
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        *,
        num_cells: Sequence[int],
        activation: type[nn.Module] = nn.ReLU,
        layer_norm: bool = False,
        dropout: float = 0.0,
        block: str = "mlp",
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self.ensemble = QuantileCriticEnsemble(
            in_features,
            n_critics=1,
            n_quantiles=out_features,
            num_cells=num_cells,
            activation=activation,
            layer_norm=layer_norm,
            dropout=dropout,
            block=block,
            device=device,
        )

    def forward(self, *inputs: Tensor) -> Tensor:
        return self.ensemble(*inputs).squeeze(-2)


class ScalarCritic(SingleNetwork):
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
        super().__init__(in_features, 1, num_cells=num_cells, activation=activation,
                         device=device)  # fmt: skip


def make_torchrl_critics(
    observation_dim: int,
    action_spec: TensorSpec,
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
    Takes the arguments of :func:`make_critic`: the observation size and the action spec.
    """
    _check_positive("observation_dim", observation_dim)
    _check_positive("n_critics", n_critics)
    in_features = observation_dim + _action_dim(action_spec)
    return [
        TensorDictModule(
            ScalarCritic(
                in_features,
                num_cells=num_cells,
                activation=activation,
                device=device,
            ),
            in_keys=list(in_keys),
            out_keys=[out_key],
        )
        for _ in range(n_critics)
    ]


def _reset_layer(layer: nn.Module, generator: torch.Generator | None) -> None:
    """Reinitialise one layer as its constructor does, drawing from ``generator``."""
    if isinstance(layer, EnsembleLinear):
        layer.reset_parameters(generator)
    elif isinstance(layer, (EnsembleLayerNorm, EnsembleBatchRenorm)):
        layer.reset_parameters()
    else:  # nn.Linear.reset_parameters, whose draws take no generator
        nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5), generator=generator)
        if layer.bias is not None:
            bound = 1.0 / math.sqrt(layer.in_features)
            nn.init.uniform_(layer.bias, -bound, bound, generator=generator)


@torch.no_grad()
def reset_parameters(
    network: nn.Module, layers: str = "all", generator: torch.Generator | None = None
) -> list[nn.Parameter]:
    """Reinitialise ``network``'s layers in place; return the parameters it reset.

    ``layers="all"``: every layer, drawn in the order a fresh build draws them, so a
    ``generator`` seeded ``s`` gives the weights of the same network built after
    ``torch.manual_seed(s)``; ``"last"``: only the output layer (the last linear layer).
    ``generator=None`` draws from torch's global generator. Raises ``ValueError`` for a
    network with trainable parameters outside ``nn.Linear``, :class:`EnsembleLinear`,
    :class:`EnsembleLayerNorm` and :class:`EnsembleBatchRenorm` layers (a reset would miss
    them); a batch renormalisation's running statistics restart with it.
    """
    if layers not in RESET_LAYERS:
        raise ValueError(f"layers must be one of {', '.join(RESET_LAYERS)}, got {layers!r}")
    norms = (EnsembleLayerNorm, EnsembleBatchRenorm)
    known = [m for m in network.modules()
             if isinstance(m, (nn.Linear, EnsembleLinear, *norms))]  # fmt: skip
    covered = {id(p) for layer in known for p in layer.parameters()}
    missed = [name for name, p in network.named_parameters()
              if p.requires_grad and id(p) not in covered]  # fmt: skip
    if missed:
        raise ValueError(f"reset_parameters cannot reinitialise {', '.join(missed)}")
    if layers == "last":
        known = [layer for layer in known if not isinstance(layer, norms)][-1:]
    for layer in known:
        _reset_layer(layer, generator)
    return [p for layer in known for p in layer.parameters()]

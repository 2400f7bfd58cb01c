"""The fused quantile-critic ensemble: its options and their check, the module, its
``TensorDictModule`` builder, and :class:`SingleNetwork` (one member of it, what the actors
and the scalar critics run)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torchrl.data import TensorSpec

from tqc_rl.modules.checks import _action_dim, _check_positive
from tqc_rl.modules.layers import (
    EnsembleBatchRenorm,
    EnsembleLayerNorm,
    EnsembleLinear,
    _fast_activation,
)

HIDDEN_DTYPES = (None, torch.bfloat16)
SMALL_CRITIC_CELLS = (256, 256)
BIG_CRITIC_CELLS = (512, 512, 512)
BLOCKS = ("mlp", "simba")  # the hidden layers of the networks; see QuantileCriticEnsemble
SIMBA_EXPANSION = 4  # SimBa's inverted bottleneck: a block's MLP is 4x its width wide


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


class SingleNetwork(nn.Module):
    """One network with the options of :class:`QuantileCriticEnsemble`: a one-member
    ensemble, ``out_features`` wide.

    ``options``: :class:`QuantileCriticEnsemble`'s keyword arguments (``num_cells``,
    ``activation``, ``layer_norm``, ``dropout``, ``block``, ``device``, ...).
    ``forward(*inputs)``: inputs ``[*batch, d_i]`` (concatenated) -> ``[*batch, out]``.
    """

    def __init__(self, in_features: int, out_features: int, **options: Any) -> None:
        super().__init__()
        self.ensemble = QuantileCriticEnsemble(
            in_features, n_critics=1, n_quantiles=out_features, **options
        )

    def forward(self, *inputs: Tensor) -> Tensor:
        return self.ensemble(*inputs).squeeze(-2)

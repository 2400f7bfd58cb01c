"""Reinitialising a network's layers in place, as a fresh build draws them."""

from __future__ import annotations

import math

import torch
from torch import nn

from tqc_rl.modules.layers import EnsembleBatchRenorm, EnsembleLayerNorm, EnsembleLinear

RESET_LAYERS = ("all", "last")  # what reset_parameters reinitialises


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

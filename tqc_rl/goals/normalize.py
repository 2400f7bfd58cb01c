"""Observation normalisation with running statistics (the zoo's ``normalize: True``).

:class:`RunningNormalizer` is stable-baselines3's ``VecNormalize`` observation part as a
module: per-feature running mean and variance (float64 buffers, Chan et al.'s parallel
update, SB3's initial count ``1e-4``), ``(x - mean) / sqrt(var + 1e-8)`` clipped to
``[-10, 10]``. The statistics change only in :meth:`RunningNormalizer.update`, which the
training loop calls on the observations it collects, and in ``load_state_dict``; everything
else (acting, evaluation, the update batch) reads them, through the mean and standard
deviation in the input's dtype, computed once after each change. So they are frozen
wherever no one calls ``update``, and they are the module's ``state_dict``, saved and
restored exactly.

The replay buffer keeps raw observations and a batch is normalised when it is sampled,
after hindsight relabelling (whose rewards need raw goals), with the statistics of the
moment, as SB3 does.

Why not TorchRL's transforms: ``VecNorm`` normalises inside the env, so the buffer would
hold observations normalised by statistics of their collection time and relabelled goals
could not be normalised like the rest; it keeps ``E[x^2]`` in the observation's dtype
(its variance ``E[x^2] - E[x]^2`` cancels in float32) and its statistics are extra state
in shared memory. ``ObservationNorm`` has fixed statistics (no running update);
:meth:`RunningNormalizer.to_observation_norm` exports the current ones to it, e.g. for an
evaluation env.
"""

from __future__ import annotations

import torch
from tensordict.nn import (
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    TensorDictModuleBase,
    TensorDictSequential,
)
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.envs import ObservationNorm


class RunningNormalizer(nn.Module):
    """Running per-feature normalisation of ``[..., D]`` inputs (see the module docstring).

    Args:
        dim: ``D``.
        clip: outputs are clipped to ``[-clip, clip]`` (SB3: 10).
        eps: added to the variance (SB3: 1e-8).
    """

    def __init__(self, dim: int, *, clip: float = 10.0, eps: float = 1e-8) -> None:
        super().__init__()
        if dim < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        self.clip, self.eps = clip, eps
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))
        # (dtype, device) -> (mean, std) of the statistics of the moment, for forward
        self._scaling: dict[tuple[torch.dtype, torch.device], tuple[Tensor, Tensor]] = {}
        self.register_load_state_dict_post_hook(lambda module, keys: module._scaling.clear())

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        """Add the rows of ``x`` ``[..., D]`` to the statistics (in place, on their device)."""
        x = x.reshape(-1, self.mean.shape[0]).to(self.mean)
        n = x.shape[0]
        batch_mean, batch_var = x.mean(0), x.var(0, unbiased=False)
        delta, total = batch_mean - self.mean, self.count + n
        m2 = self.var * self.count + batch_var * n + delta.square() * self.count * n / total
        self.mean.add_(delta * n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)
        self._scaling.clear()

    def scaling(self, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        """The mean and standard deviation ``[D]`` of the statistics of the moment, in
        ``dtype`` (computed once per change of the statistics)."""
        key = (dtype, self.mean.device)
        if key not in self._scaling:
            std = (self.var + self.eps).sqrt()
            self._scaling[key] = (self.mean.to(dtype), std.to(dtype))
        return self._scaling[key]

    def forward(self, x: Tensor) -> Tensor:
        """``x`` normalised and clipped, in ``x``'s dtype."""
        return normalized(x, *self.scaling(x.dtype), self.clip)

    def as_module(self, key: NestedKey = "observation") -> TensorDictModule:
        """This normaliser overwriting ``key`` of a tensordict (to put before a policy)."""
        return TensorDictModule(self, in_keys=[key], out_keys=[key])

    def normalize_batch(self, batch, keys=("observation", ("next", "observation"))):
        """``batch`` with ``keys`` normalised in place (a replay batch, after relabelling)."""
        for key in keys:
            batch.set(key, self(batch.get(key)))
        return batch

    def to_observation_norm(self, key: NestedKey = "observation") -> ObservationNorm:
        """TorchRL's ``ObservationNorm`` with the current statistics (unclipped)."""
        scale = (self.var + self.eps).sqrt()
        return ObservationNorm(
            loc=self.mean.float(), scale=scale.float(), in_keys=[key], standard_normal=True
        )


def normalized(x: Tensor, mean: Tensor, std: Tensor, clip: float) -> Tensor:
    """``(x - mean) / std`` clipped to ``[-clip, clip]``: ``x`` ``[..., D]`` normalised by
    ``mean`` and ``std`` ``[D]`` (:meth:`RunningNormalizer.scaling`)."""
    return ((x - mean) / std).clamp(-clip, clip)


def normalized_policy(
    policy: TensorDictModuleBase, normalizer: RunningNormalizer
) -> TensorDictModuleBase:
    """``policy`` reading ``observation`` normalised by ``normalizer`` (its parameters and
    the normaliser's statistics shared, not copied).

    A probabilistic actor stays one (a ``ProbabilisticTensorDictSequential`` whose
    ``get_dist`` normalises first), so acting and evaluation treat it as the actor.
    """
    normalize = normalizer.as_module()
    if isinstance(policy, ProbabilisticTensorDictSequential):
        return ProbabilisticTensorDictSequential(normalize, *policy.module)
    return TensorDictSequential(normalize, policy)

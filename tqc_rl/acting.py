"""Acting: a policy's deterministic action, and its exploratory action for given noise.

One way to act, for every caller: the training loop collects with
:func:`exploratory_action`, evaluation acts with :func:`deterministic_action`, S seeds in
one process ``torch.vmap`` :func:`exploratory_action` over their stacked parameters, and
the SAC-family losses draw their reparameterised actions with :func:`reparameterized_action`.
The noise is an argument, so the caller's generator draws it (a run's own stream, in the
order the loop fixes) and the same noise gives the same action however the call runs.

A stochastic policy is a TorchRL ``ProbabilisticTensorDictSequential`` (for example
``ProbabilisticActor`` with a ``TanhNormal``, what :func:`~tqc_rl.modules.make_actor`
builds); any other policy is deterministic and writes ``"action"`` (TD3's actor,
:func:`~tqc_rl.modules.make_deterministic_actor`).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModuleBase
from torch import Tensor
from torch.distributions import Distribution

ACTION_KEY = "action"


def reparameterized_action(dist: Distribution, noise: Tensor) -> tuple[Tensor, Tensor]:
    """``TanhNormal.rsample_and_log_prob`` with the standard-normal draw given.

    ``noise`` ``[*B, A]``: the pre-tanh value is ``loc + scale * noise``; returns the action
    ``[*B, A]`` and the log-prob ``[*B]`` of that pre-tanh value (exact when tanh saturates:
    it is scored directly, never recovered with ``atanh``).
    """
    normal = dist.base_dist  # Independent(Normal(loc, scale), 1)
    preimage = normal.mean + normal.stddev * noise
    transform = dist.transforms[0]
    action = transform(preimage)
    log_det = transform.log_abs_det_jacobian(preimage, action)
    return action, normal.log_prob(preimage) - log_det.flatten(-len(dist.event_shape)).sum(-1)


def deterministic_action(policy: TensorDictModuleBase, observation: TensorDictBase) -> Tensor:
    """The action ``[*B, A]`` of ``policy`` at ``observation`` ``[*B]``, without noise.

    A stochastic policy's distribution's ``deterministic_sample`` (for a ``TanhNormal``,
    ``tanh(loc)``: what it writes under ``ExplorationType.DETERMINISTIC``), a
    deterministic policy's ``"action"``.
    """
    if isinstance(policy, ProbabilisticTensorDictSequential):
        return policy.get_dist(observation).deterministic_sample
    return policy(observation.copy()).get(ACTION_KEY)


def exploratory_action(
    policy: TensorDictModuleBase,
    observation: TensorDictBase,
    noise: Tensor,
    sigma: float | None = None,
) -> Tensor:
    """The collecting action ``[*B, A]`` at ``observation`` ``[*B]`` for the standard normal
    draws ``noise`` ``[*B, A]``.

    A stochastic policy's reparameterised sample (:func:`reparameterized_action`: for a
    ``TanhNormal``, ``tanh(loc + scale * noise)``, the sample the loss takes for the same
    noise); a deterministic policy's action plus ``sigma * noise``, clamped to ``[-1, 1]``
    (Fujimoto et al.'s Gaussian exploration, in unit actions; ``sigma`` required).
    """
    if isinstance(policy, ProbabilisticTensorDictSequential):
        return reparameterized_action(policy.get_dist(observation), noise)[0]
    if sigma is None:
        raise ValueError("sigma: a deterministic policy explores with Gaussian noise of scale "
                         "sigma; got None")  # fmt: skip
    action = deterministic_action(policy, observation)
    return (action + sigma * noise).clamp(-1.0, 1.0)


def random_action(
    shape: torch.Size, generator: torch.Generator | None, device: torch.device
) -> Tensor:
    """Uniform actions in ``[-1, 1]`` of ``shape`` (``[*B, A]``), drawn from ``generator``."""
    return torch.rand(shape, device=device, generator=generator) * 2 - 1

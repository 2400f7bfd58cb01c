"""Machinery shared by the ensemble-critic losses (TQC, SAC with N critics, quantile TD3).

:class:`EnsembleCriticLoss` holds what every loss here shares: one critic module writing
``[*B, N, M]`` atoms, target critic parameters, the TD(0) target and TorchRL's conventions
(keys, ``make_value_estimator``, ``reduction``, prioritized weights).
:class:`MaxEntropyLoss` adds SAC's stochastic actor and learned temperature, and runs the
shared forward pass; subclasses choose the target, the critic loss and the actor's value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, TypedDict, Unpack

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor
from torch.func import functional_call
from torchrl.data import Bounded, TensorSpec
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import LossModule
from torchrl.objectives.sac import compute_rsample_log_prob
from torchrl.objectives.utils import ValueEstimators, default_value_kwargs

from tqc_rl.acting import reparameterized_action
from tqc_rl.modules import EnsembleBatchRenorm
from tqc_rl.objectives.functional import max_td_error

Reduction = Literal["mean", "sum", "none"]


class CriticLossOptions(TypedDict, total=False):
    """Keyword options every loss here takes (see :class:`EnsembleCriticLoss`)."""

    kappa: float
    reduction: Reduction
    use_prioritized_weights: Literal["auto"] | bool


class MaxEntropyOptions(CriticLossOptions, total=False):
    """Keyword options of the SAC-style losses (see :class:`MaxEntropyLoss`)."""

    alpha_init: float
    min_alpha: float | None
    max_alpha: float | None
    fixed_alpha: bool
    target_entropy: Literal["auto"] | float
    action_spec: TensorSpec | None
    delay_qvalue: bool | None
    crossq: bool


def check_loss_options(*, kappa: float = 1.0, gamma: float = 0.99, alpha_init: float = 1.0) -> None:
    """Raise ``ValueError`` naming the first loss option out of range: the Huber ``kappa``
    (> 0), the discount ``gamma`` (in [0, 1]), the initial temperature ``alpha_init`` (> 0)."""
    if not kappa > 0:
        raise ValueError(f"kappa must be > 0, got {kappa}")
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    if not alpha_init > 0:
        raise ValueError(f"alpha_init must be > 0, got {alpha_init}")


def reduce_loss(loss: Tensor, reduction: Reduction, weights: Tensor | None = None) -> Tensor:
    """Reduce a per-sample loss ``[*B]`` over the batch, weighted by ``weights`` if given.

    ``"mean"`` with weights is ``sum(w * loss) / sum(w)`` (importance-sampling correction of
    prioritized replay), ``"sum"`` is ``sum(w * loss)``, ``"none"`` returns ``w * loss``.
    ``weights`` has shape ``[*B]`` or ``[*B, 1]``. The same numbers as TorchRL's
    ``LossModule`` reduction.
    """
    if weights is not None:
        weights = _as_column(weights, loss.shape, "priority_weight").squeeze(-1)
        loss = loss * weights
    if reduction == "none":
        return loss
    if reduction == "sum":
        return loss.sum()
    return loss.mean() if weights is None else loss.sum() / weights.sum()


def _as_column(value: Tensor, batch_shape: torch.Size, name: str) -> Tensor:
    """Reshape a per-transition leaf (``[*B]`` or ``[*B, 1]``) to ``[*B, 1]``."""
    if value.shape == batch_shape:
        return value.unsqueeze(-1)
    if value.shape == (*batch_shape, 1):
        return value
    raise ValueError(
        f"{name} must have shape {tuple(batch_shape)} or {(*batch_shape, 1)} to match the "
        f"batch, got {tuple(value.shape)}"
    )


class EnsembleCriticLoss(LossModule):
    """Base of the losses whose critic is one module writing ``[*B, N, M]`` atoms.

    Keyword Args:
        delay_actor, delay_qvalue: keep target parameters of the actor / critics (for
            ``torchrl.objectives.SoftUpdate``).
        kappa: Huber threshold of the quantile loss, ``> 0``.
        reduction: ``"mean"``, ``"sum"`` or ``"none"`` over the batch.
        use_prioritized_weights: weight the losses by ``priority_weight`` when present
            (``"auto"``), always (``True``) or never (``False``).

    The value estimator is TD(0): ``make_value_estimator(gamma=...)`` sets ``gamma``
    (default 0.99); a ``steps_to_next_obs`` entry (TorchRL's ``MultiStep``) raises it to
    that power.
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (``loss.set_keys(name=key)``).

        Attributes:
            action: action written by the actor and read by the critic.
            state_action_value: critic output, ``[*batch, N, M]``.
            priority: where the TD error for prioritized replay is written.
            reward, done, terminated: read under ``"next"``.
            priority_weight: importance weights from a prioritized replay buffer.
            steps_to_next_obs: number of steps of an n-step transition (optional).
        """

        action: NestedKey = "action"
        state_action_value: NestedKey = "state_action_value"
        priority: NestedKey = "td_error"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        priority_weight: NestedKey = "priority_weight"
        steps_to_next_obs: NestedKey = "steps_to_next_obs"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0,)

    actor_network: TensorDictModuleBase
    qvalue_network: TensorDictModule
    actor_network_params: TensorDictParams
    qvalue_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams | None
    target_qvalue_network_params: TensorDictParams | None

    def __init__(
        self,
        actor_network: TensorDictModuleBase,
        qvalue_network: TensorDictModule,
        *,
        delay_actor: bool = False,
        delay_qvalue: bool = True,
        kappa: float = 1.0,
        reduction: Reduction = "mean",
        use_prioritized_weights: Literal["auto"] | bool = "auto",
    ) -> None:
        check_loss_options(kappa=kappa)
        if reduction not in ("mean", "sum", "none"):
            raise ValueError(f"reduction must be 'mean', 'sum' or 'none', got {reduction!r}")
        super().__init__()
        self.kappa = float(kappa)
        self.reduction = reduction
        self.use_prioritized_weights = use_prioritized_weights
        self.gamma = default_value_kwargs(ValueEstimators.TD0)["gamma"]
        self.convert_to_functional(actor_network, "actor_network", create_target_params=delay_actor)
        self.convert_to_functional(
            qvalue_network, "qvalue_network", create_target_params=delay_qvalue
        )
        self.delay_actor = delay_actor
        self.delay_qvalue = delay_qvalue

    @property
    def _device(self) -> torch.device:
        return next(iter(self.actor_network_params.values(True, True))).device

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """Set the TD(0) target's discount: ``make_value_estimator(gamma=0.99)``."""
        value_type = self.default_value_estimator if value_type is None else value_type
        if value_type not in self.SUPPORTED_VALUE_ESTIMATORS:
            raise NotImplementedError(
                f"{type(self).__name__} supports value_type in "
                f"{self.SUPPORTED_VALUE_ESTIMATORS}, got {value_type}"
            )
        unknown = set(hyperparams) - {"gamma"}
        if unknown:
            raise ValueError(f"make_value_estimator accepts only gamma, got {sorted(unknown)}")
        gamma = float(hyperparams.get("gamma", self.gamma))
        check_loss_options(gamma=gamma)
        self.value_type = value_type
        self.gamma = gamma
        return self

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        # The hook LossModule.set_keys calls (torchrl has no public name for it); the TD(0)
        # target reads self.tensor_keys directly, so there is nothing to forward.
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = {
            self.tensor_keys.action,
            ("next", self.tensor_keys.reward),
            ("next", self.tensor_keys.terminated),
            *self.actor_network.in_keys,
            *(("next", key) for key in self.actor_network.in_keys),
            *self.qvalue_network.in_keys,
        }
        return sorted(keys, key=str)

    @property
    def _detached_qvalue_params(self) -> TensorDictBase:
        """The critics' parameters, detached: the actor's pass gives the critics no gradient."""
        return self.qvalue_network_params.detach()

    def _priority_weight(self, tensordict: TensorDictBase) -> Tensor | None:
        """``priority_weight`` of the batch when present and ``use_prioritized_weights`` allows."""
        if self.use_prioritized_weights not in (True, "auto"):
            return None
        return tensordict.get(self.tensor_keys.priority_weight, None)

    def _reduce(self, loss: Tensor, tensordict: TensorDictBase) -> Tensor:
        """:func:`reduce_loss` of a per-sample loss with this loss's reduction and weights."""
        return reduce_loss(loss, self.reduction, self._priority_weight(tensordict))

    @property
    def _target_qvalue_params(self) -> TensorDictParams:
        return (
            self.target_qvalue_network_params if self.delay_qvalue else self.qvalue_network_params
        )

    def _critic_atoms(self, tensordict: TensorDictBase, action: Tensor | None, params) -> Tensor:
        """Critic atoms ``[*B, N, M]`` at ``tensordict``'s inputs, ``action`` if given."""
        critic_input = tensordict.select(*self.qvalue_network.in_keys, strict=False)
        if action is not None:
            critic_input.set(self.tensor_keys.action, action)
        # functional_call, not params.to_module: to_module re-wraps detached tensors as
        # Parameters that require grad, so the actor's pass would compute critic weight
        # gradients only to throw them away.
        flat_params = dict(params.flatten_keys(".").items())
        output = functional_call(self.qvalue_network, flat_params, (critic_input,))
        atoms = output.get(self.tensor_keys.state_action_value)
        expected = (*tensordict.batch_size,)
        if atoms.ndim != len(expected) + 2 or atoms.shape[: len(expected)] != expected:
            raise ValueError(
                f"critic output {self.tensor_keys.state_action_value!r} must have shape "
                f"[*batch, N, M] with batch {expected}, got {tuple(atoms.shape)}"
            )
        return atoms

    def td0_target(self, tensordict: TensorDictBase, next_value: Tensor) -> Tensor:
        """``y = r + gamma^n (1 - terminated) next_value``, atom by atom, shape ``[*B, K]``.

        ``next_value`` ``[*B, K]`` is the value of the next state. Only ``terminated`` stops
        bootstrapping; ``truncated`` (time limits) bootstraps.
        """
        batch_shape = tensordict.batch_size
        next_td = tensordict.get("next")
        reward = _as_column(next_td.get(self.tensor_keys.reward), batch_shape, "reward")
        terminated = _as_column(next_td.get(self.tensor_keys.terminated), batch_shape, "terminated")
        discount: float | Tensor = self.gamma
        steps = tensordict.get(self.tensor_keys.steps_to_next_obs, None)
        if steps is not None:
            discount = self.gamma ** _as_column(steps, batch_shape, "steps_to_next_obs")
        not_terminal = (~terminated.bool()).to(next_value.dtype)
        return reward.to(next_value.dtype) + discount * not_terminal * next_value


def auto_target_entropy(action_spec: TensorSpec) -> float:
    """``-dim(A)`` as the official code means it: an entropy of actions in ``[-1, 1]``.

    A policy squashed to bounds ``[low, high]`` (a ``TanhNormal`` scaled to a bounded
    spec) has ``log pi`` lower by ``sum(log((high - low) / 2))`` than the same policy in
    ``[-1, 1]``; the target is shifted by the same amount, so the temperature sees the
    same ``log pi + target`` (and the same gradient) whatever the spec's bounds: for
    Humanoid-v5's ``+-0.4`` over 17 dimensions, ``-17 + 17 log 0.4 = -32.6``. A spec
    in ``[-1, 1]`` (the training loop's environments act there) gives ``-dim(A)``.
    """
    dim = action_spec.shape[-1] if action_spec.ndim else 1
    if not isinstance(action_spec, Bounded):
        return -float(dim)
    half_range = (action_spec.space.high.double() - action_spec.space.low.double()) / 2
    return -float(dim) + half_range.expand(action_spec.shape).log().sum().item()


class MaxEntropyLoss(EnsembleCriticLoss):
    """SAC-style loss: stochastic actor, learned temperature, shared forward pass.

    As TorchRL's ``SACLoss``, :meth:`qvalue_loss`, :meth:`actor_loss` and :meth:`alpha_loss`
    each return ``(loss, metadata)``; :meth:`forward` composes them in one pass.
    Subclasses define :meth:`_target` (target atoms from the next state's, and extra
    diagnostics), :meth:`_critic_loss` (per sample) and :meth:`_actor_value` (the value the actor
    maximises, from the frozen critics' atoms). The actor loss is
    ``alpha * log pi(a|s) - value``; the temperature loss is
    ``-log_alpha * (log pi(a|s) + target_entropy)``.

    Keyword Args:
        alpha_init: initial temperature, ``> 0``.
        min_alpha, max_alpha: optional clamps of alpha.
        fixed_alpha: keep alpha at ``alpha_init`` (``log_alpha`` is then a buffer).
        target_entropy: ``"auto"`` (:func:`auto_target_entropy`: ``-dim(A)`` in the unit
            action space ``[-1, 1]``, shifted by the log-scale of a bounded spec) or a float.
        action_spec: action spec for ``"auto"``; defaults to the actor's spec.
        crossq: CrossQ (Bhatt et al. 2024, "CrossQ: Batch Normalization in Deep
            Reinforcement Learning for Greater Sample Efficiency and Simplicity"; as
            sb3-contrib's ``CrossQ``): no target critics; the critic loss runs the current
            ``(s, a)`` and next ``(s', a' ~ pi(s'))`` batches through the critics in one
            forward (``[2B]``, so batch-normalised layers see the statistics of both),
            the next half, detached, giving the target. The critics'
            :class:`~tqc_rl.modules.EnsembleBatchRenorm` layers run in training mode in
            that forward only (so :meth:`compute_target` moves their statistics too),
            in eval mode (running statistics) everywhere else, the actor's pass included.
        delay_qvalue: keep target critic parameters; ``None`` (default): unless
            ``crossq`` (which has none: ``True`` with it raises ``ValueError``).
        kappa, reduction, use_prioritized_weights: see :class:`EnsembleCriticLoss`.
    """

    @dataclass
    class _AcceptedKeys(EnsembleCriticLoss._AcceptedKeys):
        """Configurable tensordict keys; adds ``log_prob``, written by the actor, and
        ``action_noise``: optional standard-normal draws ``[*B, A]`` (in the batch, and
        under ``"next"`` for the target's actions) that the reparameterised actions use
        instead of fresh ones (:class:`~tqc_rl.train.batched_seeds.VectorizedUpdater`
        draws them from each seed's own generator)."""

        log_prob: NestedKey = "action_log_prob"
        action_noise: NestedKey = "action_noise"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        actor_network: TensorDictModuleBase,
        qvalue_network: TensorDictModule,
        *,
        alpha_init: float = 1.0,
        min_alpha: float | None = None,
        max_alpha: float | None = None,
        fixed_alpha: bool = False,
        target_entropy: Literal["auto"] | float = "auto",
        action_spec: TensorSpec | None = None,
        delay_qvalue: bool | None = None,
        crossq: bool = False,
        **options: Unpack[CriticLossOptions],
    ) -> None:
        if crossq and delay_qvalue:
            raise ValueError("crossq=True keeps no target critics: delay_qvalue must be "
                             "False or None")  # fmt: skip
        delay_qvalue = not crossq if delay_qvalue is None else delay_qvalue
        check_loss_options(alpha_init=alpha_init)
        for name, value in (("min_alpha", min_alpha), ("max_alpha", max_alpha)):
            if value is not None and value <= 0:
                raise ValueError(f"{name} must be > 0 or None, got {value}")
        super().__init__(actor_network, qvalue_network, delay_qvalue=delay_qvalue, **options)
        self.crossq = bool(crossq)
        self._batch_renorms = [m for m in self.qvalue_network.modules()
                               if isinstance(m, EnsembleBatchRenorm)]  # fmt: skip
        self._set_batch_renorm_training(False)  # running statistics but in CrossQ's forward
        self.fixed_alpha = fixed_alpha
        log_alpha = torch.tensor(math.log(alpha_init), device=self._device)
        if fixed_alpha:
            self.register_buffer("log_alpha", log_alpha)
        else:
            self.log_alpha = torch.nn.Parameter(log_alpha)
        self.min_log_alpha = None if min_alpha is None else math.log(min_alpha)
        self.max_log_alpha = None if max_alpha is None else math.log(max_alpha)
        entropy = self._resolve_target_entropy(target_entropy, action_spec)
        self.register_buffer("target_entropy", torch.tensor(entropy, device=self._device))

    def _resolve_target_entropy(
        self, target_entropy: Literal["auto"] | float, action_spec: TensorSpec | None
    ) -> float:
        if target_entropy != "auto":
            return float(target_entropy)
        if action_spec is None:
            spec = getattr(self.actor_network, "spec", None)
            if spec is not None and self.tensor_keys.action in spec.keys(True):
                action_spec = spec[self.tensor_keys.action]
        if action_spec is None:
            raise ValueError(
                "target_entropy='auto' needs an action spec: pass action_spec or a float "
                "target_entropy"
            )
        return auto_target_entropy(action_spec)

    @property
    def alpha(self) -> Tensor:
        """Current temperature, detached (clamped to ``[min_alpha, max_alpha]``)."""
        if self.min_log_alpha is not None or self.max_log_alpha is not None:
            self.log_alpha.data.clamp_(self.min_log_alpha, self.max_log_alpha)
        return self.log_alpha.detach().exp()

    def _sample_action(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor]:
        """Reparameterised action ``[*B, A]`` and its log-prob ``[*B]`` from the actor.

        The draw is ``tensordict``'s ``action_noise`` when it holds one, else fresh.
        """
        with (
            set_exploration_type(ExplorationType.RANDOM),
            self.actor_network_params.to_module(self.actor_network),
        ):
            dist = self.actor_network.get_dist(tensordict)
            noise = tensordict.get(self.tensor_keys.action_noise, None)
            if noise is None:
                return compute_rsample_log_prob(dist)
            return reparameterized_action(dist, noise)

    def _temperature_loss(self, log_prob: Tensor) -> Tensor:
        """Per-sample temperature loss ``-log_alpha (log pi + target_entropy)``, ``[*B]``."""
        if self.fixed_alpha:
            return torch.zeros_like(log_prob)
        return -self.log_alpha * (log_prob.detach() + self.target_entropy)

    def _next_value_input(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor]:
        """Target critics' atoms ``[*B, N, M]`` at ``(s', a' ~ pi(s'))`` and ``log pi(a'|s')``."""
        next_td = tensordict.get("next")
        next_action, next_log_prob = self._sample_action(next_td)
        return self._critic_atoms(next_td, next_action, self._target_qvalue_params), next_log_prob

    def _target(
        self, tensordict: TensorDictBase, next_atoms: Tensor, next_log_prob: Tensor
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Target atoms ``[*B, K]`` for the next state's atoms ``[*B, N, M]`` and
        ``log pi(a'|s')`` ``[*B]``, and extra detached diagnostics."""
        raise NotImplementedError

    def _atoms_and_next(
        self, tensordict: TensorDictBase, current: bool
    ) -> tuple[Tensor | None, Tensor, Tensor]:
        """The critics' atoms ``[*B, N, M]`` at ``(s, a)`` (``None`` unless ``current``),
        the next state's atoms ``[*B, N, M]`` (no gradient) and ``log pi(a'|s')`` ``[*B]``.

        The next atoms are the target critics' at ``(s', a' ~ pi(s'))``, drawn first; with
        ``crossq`` both come from one training-mode forward over both batches, the only
        pass in which the critics' batch renormalisations move their statistics.
        """
        if not self.crossq:
            with torch.no_grad():
                next_atoms, next_log_prob = self._next_value_input(tensordict)
            params = self.qvalue_network_params
            atoms = self._critic_atoms(tensordict, None, params) if current else None
            return atoms, next_atoms, next_log_prob
        next_td = tensordict.get("next")
        with torch.no_grad():
            next_action, next_log_prob = self._sample_action(next_td)
        keys = self.qvalue_network.in_keys
        following = next_td.select(*keys, strict=False).set(self.tensor_keys.action, next_action)
        joint = torch.cat([tensordict.select(*keys, strict=False), following])
        self._set_batch_renorm_training(True)
        atoms = self._critic_atoms(joint, None, self.qvalue_network_params)
        self._set_batch_renorm_training(False)
        size = tensordict.batch_size[0]
        return atoms[:size], atoms[size:].detach(), next_log_prob

    def _set_batch_renorm_training(self, training: bool) -> None:
        for layer in self._batch_renorms:
            layer.train(training)

    def _critic_loss(self, atoms: Tensor, target: Tensor) -> Tensor:
        """Per-sample critic loss ``[*B]`` of atoms ``[*B, N, M]`` against ``[*B, K]``."""
        raise NotImplementedError

    def _actor_value(self, atoms: Tensor) -> Tensor:
        """Value ``[*B]`` the actor maximises, from the frozen critics' atoms ``[*B, N, M]``."""
        raise NotImplementedError

    @torch.no_grad()
    def compute_target(self, tensordict: TensorDictBase) -> Tensor:
        """Target atoms ``[*B, K]`` of the critic loss."""
        _, next_atoms, next_log_prob = self._atoms_and_next(tensordict, current=False)
        return self._target(tensordict, next_atoms, next_log_prob)[0]

    def qvalue_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict[str, Tensor]]:
        """Critic loss, reduced, and its metadata (no gradient).

        Metadata: ``td_error`` ``[*B]`` (largest over critics of ``|mean target - mean
        atom|``; :meth:`forward` writes it under ``tensor_keys.priority``), ``q_mean`` (mean
        predicted atom), ``target_mean`` (mean target atom) and the subclass's diagnostics.
        """
        atoms, next_atoms, next_log_prob = self._atoms_and_next(tensordict, current=True)
        with torch.no_grad():
            target, diagnostics = self._target(tensordict, next_atoms, next_log_prob)
        loss = self._reduce(self._critic_loss(atoms, target), tensordict)
        metadata = {
            "td_error": max_td_error(atoms, target),
            "q_mean": atoms.detach().mean(),
            "target_mean": target.mean(),
            **diagnostics,
        }
        return loss, metadata

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict[str, Tensor]]:
        """Actor loss ``alpha log pi(a|s) - value``, reduced, critics frozen.

        Metadata: ``log_prob`` ``[*B]``, detached, of the reparameterised actions drawn (as
        TorchRL's ``SACLoss``); :meth:`forward` feeds it to the temperature loss.
        """
        action, log_prob = self._sample_action(tensordict)
        atoms = self._critic_atoms(tensordict, action, self._detached_qvalue_params)
        loss = self.alpha * log_prob - self._actor_value(atoms)
        return self._reduce(loss, tensordict), {"log_prob": log_prob.detach()}

    def alpha_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict[str, Tensor]]:
        """Temperature loss ``-log_alpha (log pi(a|s) + target_entropy)``, reduced.

        Draws fresh actions from the actor (without gradient); :meth:`forward` reuses the
        actor loss's draw instead. Metadata: ``alpha`` and ``entropy`` (``-mean log pi``),
        detached; a fixed alpha gives a zero loss.
        """
        with torch.no_grad():
            _, log_prob = self._sample_action(tensordict)
        return self._alpha_loss_of(log_prob, tensordict)

    def _alpha_loss_of(
        self, log_prob: Tensor, tensordict: TensorDictBase
    ) -> tuple[Tensor, dict[str, Tensor]]:
        loss = self._reduce(self._temperature_loss(log_prob), tensordict)
        return loss, {"alpha": self.alpha, "entropy": -log_prob.detach().mean()}

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Every loss term on a batch with batch shape ``[*B]``; writes ``td_error`` into it.

        Composes :meth:`qvalue_loss`, :meth:`actor_loss` and the temperature loss on the
        actor loss's actions, so each network runs once per pass as in TorchRL's ``SACLoss``.
        """
        loss_qvalue, metadata_qvalue = self.qvalue_loss(tensordict)
        loss_actor, metadata_actor = self.actor_loss(tensordict)
        loss_alpha, metadata_alpha = self._alpha_loss_of(metadata_actor["log_prob"], tensordict)
        tensordict.set(self.tensor_keys.priority, metadata_qvalue.pop("td_error"))
        out = {
            "loss_qvalue": loss_qvalue,
            "loss_actor": loss_actor,
            "loss_alpha": loss_alpha,
            **metadata_alpha,
            **metadata_qvalue,
        }
        return TensorDict(out, batch_size=[])

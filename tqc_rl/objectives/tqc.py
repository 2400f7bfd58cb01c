"""TQCLoss: the truncated-quantile-critics objective as a TorchRL ``LossModule``."""

from __future__ import annotations

from typing import Unpack

from tensordict import TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule
from torch import Tensor

from tqc_rl.objectives.common import MaxEntropyLoss, MaxEntropyOptions
from tqc_rl.objectives.functional import (
    _check_drop,
    dropped_atom_proportions,
    quantile_huber_loss,
    truncate_atoms,
)


class TQCLoss(MaxEntropyLoss):
    r"""Truncated Quantile Critics loss (Kuznetsov et al., ICML 2020).

    Paper: https://arxiv.org/abs/2005.04269. The target pools the ``N * M`` atoms of the
    target critics at ``(s', a' ~ pi(s'))``, keeps the lowest ``N * (M - d)`` and forms
    ``y = r + gamma^n * (1 - terminated) * (kept - alpha * log pi(a'|s'))``. Each critic
    regresses on ``y`` with the quantile Huber loss; the actor minimises
    ``alpha * log pi(a|s) - mean of all N * M atoms of Z(s, a)`` with the critics frozen;
    ``log alpha`` is trained towards ``target_entropy``. Only ``terminated`` stops
    bootstrapping; ``truncated`` (time limits) bootstraps.

    Conventions: ``loss_qvalue`` is the mean over batch, critics, atoms and target atoms,
    as in the official code and sb3-contrib (``torchrl.objectives.TQCLoss`` sums over
    critics, so its value is ``N`` times ours).

    Args:
        actor_network: a ``ProbabilisticTensorDictSequential`` (e.g. :func:`tqc_rl.make_actor`)
            that writes the action and whose distribution supports ``rsample``.
        qvalue_network: a ``TensorDictModule`` writing ``state_action_value`` with shape
            ``[*batch, N, M]`` (e.g. :func:`tqc_rl.make_critic`).

    Keyword Args:
        top_quantiles_to_drop_per_net: ``d``, atoms dropped per critic, ``0 <= d < M``.
        kappa: Huber threshold, ``> 0`` (paper: 1).
        pooled: truncate the pooled mixture (``True``, the paper) or each critic alone.
        alpha_init: initial entropy temperature, ``> 0``.
        min_alpha, max_alpha: optional clamps of alpha.
        fixed_alpha: keep alpha at ``alpha_init``.
        target_entropy: ``"auto"`` or a float. ``"auto"`` is ``-dim(A)`` for actions in
            ``[-1, 1]`` and, for an actor scaled to other bounds, that target shifted by
            the log-scale ``sum(log((high - low) / 2))``
            (:func:`~tqc_rl.objectives.common.auto_target_entropy`), so the temperature
            follows the same dynamics as the unit-space agent's.
        action_spec: action spec for ``"auto"``; defaults to the actor's spec.
        delay_qvalue: keep target critic parameters (for ``SoftUpdate``); ``None``
            (default): unless ``crossq``.
        crossq: CrossQ's target (Bhatt et al. 2024): no target critics, and the current
            and next batch through the critics in one training-mode forward (see
            :class:`~tqc_rl.objectives.common.MaxEntropyLoss`).
        reduction: ``"mean"`` (default), ``"sum"`` or ``"none"`` over the batch.
        use_prioritized_weights: weight the losses by ``priority_weight`` when present
            (``"auto"``), always (``True``) or never (``False``).

    The value estimator is TD(0): ``make_value_estimator(gamma=...)`` sets ``gamma``
    (default 0.99). A ``steps_to_next_obs`` entry (TorchRL's ``MultiStep``) raises gamma
    to that power. The loss writes ``td_error`` (the largest over critics of
    ``|mean target - mean atom|``) into the input for prioritized replay.

    Outputs: ``loss_qvalue``, ``loss_actor``, ``loss_alpha``, ``alpha``, ``entropy`` and,
    detached, ``q_mean`` (mean predicted atom), ``target_mean`` (mean kept target atom),
    ``dropped_atoms_sorted`` and ``dropped_atoms`` (each ``[N]``: every critic's share of
    the ``N * d`` dropped atoms, averaged over the batch, sorted per sample in descending
    order or by critic index; Appendix H; zeros for ``d = 0``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl.objectives import SoftUpdate
        >>> from tqc_rl import TQCLoss, make_actor, make_critic
        >>> spec = Bounded(-1.0, 1.0, (2,))
        >>> loss = TQCLoss(make_actor(3, spec), make_critic(3, spec, n_critics=2, n_quantiles=5),
        ...                top_quantiles_to_drop_per_net=1)
        >>> _ = loss.make_value_estimator(gamma=0.99)
        >>> updater = SoftUpdate(loss, tau=0.005)
        >>> batch = TensorDict({
        ...     "observation": torch.randn(4, 3), "action": spec.rand((4,)),
        ...     "next": {"observation": torch.randn(4, 3), "reward": torch.randn(4, 1),
        ...              "done": torch.zeros(4, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(4, 1, dtype=torch.bool)}}, [4])
        >>> out = loss(batch)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_alpha', 'loss_qvalue']
    """

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        qvalue_network: TensorDictModule,
        *,
        top_quantiles_to_drop_per_net: int = 2,
        pooled: bool = True,
        **options: Unpack[MaxEntropyOptions],
    ) -> None:
        if top_quantiles_to_drop_per_net < 0:
            raise ValueError(
                f"top_quantiles_to_drop_per_net must be >= 0, got {top_quantiles_to_drop_per_net}"
            )
        n_quantiles = getattr(qvalue_network.module, "n_quantiles", None)
        if n_quantiles is not None:
            _check_drop(n_quantiles, top_quantiles_to_drop_per_net)
        super().__init__(actor_network, qvalue_network, **options)
        self.top_quantiles_to_drop_per_net = int(top_quantiles_to_drop_per_net)
        self.pooled = bool(pooled)

    @property
    def out_keys(self) -> list[str]:
        return [
            "loss_qvalue", "loss_actor", "loss_alpha", "alpha", "entropy",
            "q_mean", "target_mean", "dropped_atoms_sorted", "dropped_atoms",
        ]  # fmt: skip

    def _target(
        self, tensordict: TensorDictBase, next_atoms: Tensor, next_log_prob: Tensor
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Truncated target atoms ``[*B, N * (M - d)]`` and the dropped-atom shares ``[N]``."""
        kept, dropped = truncate_atoms(
            next_atoms,
            self.top_quantiles_to_drop_per_net,
            pooled=self.pooled,
            return_dropped_counts=True,
        )
        target = self.td0_target(tensordict, kept - self.alpha * next_log_prob.unsqueeze(-1))
        shares_sorted, shares = dropped_atom_proportions(
            dropped, self.top_quantiles_to_drop_per_net
        )
        return target, {"dropped_atoms_sorted": shares_sorted, "dropped_atoms": shares}

    def _critic_loss(self, atoms: Tensor, target: Tensor) -> Tensor:
        return quantile_huber_loss(atoms, target, kappa=self.kappa, reduction="none")

    def _actor_value(self, atoms: Tensor) -> Tensor:
        return atoms.mean(dim=(-2, -1))  # the whole mixture: no truncation for the actor

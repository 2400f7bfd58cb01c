"""EnsembleSACLoss: SAC with N critics under the min (F.1), k-SAC and kQ-SAC (F.2)."""

from __future__ import annotations

from typing import Unpack

from tensordict import TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule
from torch import Tensor

from tqc_rl.objectives.common import MaxEntropyLoss, MaxEntropyOptions
from tqc_rl.objectives.functional import check_k, critic_regression_loss, min_max_combination


class EnsembleSACLoss(MaxEntropyLoss):
    r"""SAC whose target interpolates between the min and the max over ``N`` critics.

    Papers: https://arxiv.org/abs/1812.05905 (SAC), https://arxiv.org/abs/2005.04269
    (Appendix F). With ``a' ~ pi(s')`` and the target critics' atoms ``Z'(s', a')``
    ``[*B, N, M]``,

    ``y = r + gamma^n (1 - terminated) [k min_n Z'_n + (1 - k) max_n Z'_n - alpha log pi(a'|s')]``

    where min and max act atom by atom on each critic's sorted atoms
    (:func:`~tqc_rl.objectives.min_max_combination`). Scalar critics (``quantile=False``,
    ``M = 1``): ``k = 1`` is SAC's clipped double-Q target, over ``N >= 2`` critics (F.1);
    ``0 <= k <= 1`` with ``N = 2`` is k-SAC (F.2). Quantile critics (``quantile=True``):
    the same combination of the ``m``-th smallest atoms gives ``M`` target atoms and the
    critics regress on them with the quantile Huber loss (kQ-SAC; QSAC for ``k = 1``).

    The actor minimises ``alpha log pi(a|s) - min_n Q_n(s, a)`` with ``Q_n`` the mean of
    critic ``n``'s atoms (SAC's actor objective; critics frozen for this term). Scalar
    critics regress with the squared error summed over critics (``torchrl``'s ``SACLoss``
    with ``loss_function="l2"``). Temperature, target entropy, value estimator (TD(0),
    ``make_value_estimator(gamma=...)``), prioritized weights and ``reduction`` work as in
    :class:`~tqc_rl.TQCLoss` (both build on :class:`~tqc_rl.objectives.common.MaxEntropyLoss`).

    Args:
        actor_network: stochastic actor (e.g. :func:`tqc_rl.make_actor`).
        qvalue_network: ``TensorDictModule`` writing ``state_action_value`` with shape
            ``[*batch, N, M]``, ``N >= 2`` (e.g. :func:`tqc_rl.make_critic`).

    Keyword Args:
        k: min/max interpolation in ``[0, 1]`` (1: min, the default).
        quantile: quantile critics and loss; ``False`` needs ``M = 1``.
        kappa: Huber threshold of the quantile loss, ``> 0``.
        alpha_init, min_alpha, max_alpha, fixed_alpha, target_entropy, action_spec,
        delay_qvalue, reduction, use_prioritized_weights: as in :class:`~tqc_rl.TQCLoss`.

    Outputs: ``loss_qvalue``, ``loss_actor``, ``loss_alpha``, ``alpha``, ``entropy`` and,
    detached, ``q_mean`` (mean predicted atom) and ``target_mean`` (mean target atom).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from tqc_rl import make_actor, make_critic
        >>> from tqc_rl.objectives import EnsembleSACLoss
        >>> spec = Bounded(-1.0, 1.0, (2,))
        >>> critic = make_critic(3, spec, n_critics=2, n_quantiles=1, num_cells=(256, 256))
        >>> loss = EnsembleSACLoss(make_actor(3, spec), critic, k=0.75)  # k-SAC
        >>> _ = loss.make_value_estimator(gamma=0.99)
        >>> done = torch.zeros(4, 1, dtype=torch.bool)
        >>> batch = TensorDict({"observation": torch.randn(4, 3), "action": spec.rand((4,)),
        ...                     "next": {"observation": torch.randn(4, 3), "done": done,
        ...                              "reward": torch.randn(4, 1), "terminated": done}}, [4])
        >>> sorted(k for k in loss(batch).keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_alpha', 'loss_qvalue']
    """

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        qvalue_network: TensorDictModule,
        *,
        k: float = 1.0,
        quantile: bool = False,
        **options: Unpack[MaxEntropyOptions],
    ) -> None:
        check_k(k)
        n_critics = getattr(qvalue_network.module, "n_critics", None)
        n_quantiles = getattr(qvalue_network.module, "n_quantiles", None)
        if n_critics is not None and n_critics < 2:
            raise ValueError(
                f"n_critics must be >= 2 for a min/max target over critics, got {n_critics}"
            )
        if not quantile and n_quantiles not in (None, 1):
            raise ValueError(
                f"quantile=False needs a scalar critic with n_quantiles=1, got {n_quantiles}"
            )
        super().__init__(actor_network, qvalue_network, **options)
        self.k = float(k)
        self.quantile = bool(quantile)

    @property
    def out_keys(self) -> list[str]:
        return [
            "loss_qvalue", "loss_actor", "loss_alpha", "alpha", "entropy", "q_mean",
            "target_mean",
        ]  # fmt: skip

    def _target(
        self, tensordict: TensorDictBase, next_atoms: Tensor, next_log_prob: Tensor
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """TD(0) target atoms ``[*B, M]`` from the min/max combination of the critics."""
        combined = min_max_combination(next_atoms, self.k)
        return self.td0_target(tensordict, combined - self.alpha * next_log_prob[..., None]), {}

    def _critic_loss(self, atoms: Tensor, target: Tensor) -> Tensor:
        return critic_regression_loss(atoms, target, quantile=self.quantile, kappa=self.kappa)

    def _actor_value(self, atoms: Tensor) -> Tensor:
        return atoms.mean(-1).amin(-1)  # SAC: min over critics of each critic's mean atom

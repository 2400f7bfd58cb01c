"""Appendix C's metrics: bias, variance and argmax error of each configuration's ``Qhat``."""

from __future__ import annotations

from dataclasses import dataclass, field

from torch import Tensor

from tqc_rl.toy.mdp import ToyMDP
from tqc_rl.toy.methods import MethodConfig
from tqc_rl.toy.training import ToyRun


def trimmed_mean(values: Tensor, proportion: float = 0.1) -> Tensor:
    """Mean over the last dimension after dropping ``floor(proportion * n)`` values per tail.

    ``proportion=0.1`` is the paper's robust average (``scipy.stats.trim_mean``'s rule).
    """
    if not 0.0 <= proportion < 0.5:
        raise ValueError(f"proportion must be in [0, 0.5), got {proportion}")
    n = values.shape[-1]
    cut = int(proportion * n)
    return values.sort(dim=-1).values[..., cut : n - cut].mean(-1)


@dataclass
class ConfigResult:
    """Metrics of one configuration: per seed (``[S]`` tensors) and aggregated."""

    config: MethodConfig
    bias: Tensor
    variance: Tensor
    argmax_error: Tensor
    robust_bias: float = field(init=False)
    robust_variance: float = field(init=False)
    mean_argmax_error: float = field(init=False)

    def __post_init__(self) -> None:
        self.robust_bias = float(trimmed_mean(self.bias))
        self.robust_variance = float(trimmed_mean(self.variance))
        self.mean_argmax_error = float(self.argmax_error.mean())


def evaluate(
    mdp: ToyMDP, grid: Tensor, objective: Tensor, optimal_action: float
) -> tuple[Tensor, Tensor, Tensor]:
    """Bias, variance and argmax error of ``Delta(a) = Qhat(a) - Q^pi(a)`` per seed.

    Args:
        grid: actions ``[G]``.
        objective: ``Qhat`` on the grid, ``[S, G]``; ``pi`` is its argmax.
        optimal_action: ``a*``.

    Returns:
        ``(mean_a Delta, var_a Delta, |a* - pi|)``, each ``[S]``.
    """
    policy_actions = grid[objective.argmax(-1)]  # [S]
    delta = objective - mdp.true_q(grid, policy_actions)  # [S, G]
    return delta.mean(-1), delta.var(-1, correction=0), (policy_actions - optimal_action).abs()


def summarize(run: ToyRun, mdp: ToyMDP | None = None) -> list[ConfigResult]:
    """Metrics of every configuration of ``run``, robustly averaged over its seeds."""
    mdp = mdp or ToyMDP()
    optimal_action = mdp.optimal_action()
    return [
        ConfigResult(config, *(t.cpu() for t in evaluate(mdp, run.grid, q, optimal_action)))
        for config, q in zip(run.configs, run.objectives, strict=True)
    ]

"""Appendix C toy experiment: bias and variance of AVG, MIN and TQC critics (Figure 4).

``methods`` defines the configurations, ``ensemble`` the batched networks, ``training``
the sweep (one process or a pool), ``metrics`` the bias and variance, ``report`` the table
and figure, ``sorting`` the exact column sorts and ``cli`` the ``tqc-rl toy`` command.
"""

from tqc_rl.toy.ensemble import ToyEnsemble
from tqc_rl.toy.mdp import ToyMDP
from tqc_rl.toy.methods import MethodConfig, paper_configs
from tqc_rl.toy.metrics import ConfigResult, summarize, trimmed_mean
from tqc_rl.toy.training import ToyRun, ToySetup, train, train_parallel

__all__ = [
    "ConfigResult",
    "MethodConfig",
    "ToyEnsemble",
    "ToyMDP",
    "ToyRun",
    "ToySetup",
    "paper_configs",
    "summarize",
    "train",
    "train_parallel",
    "trimmed_mean",
]

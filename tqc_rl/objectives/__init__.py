"""Loss functions: pure tensor functions and TorchRL ``LossModule`` classes."""

from tqc_rl.objectives.common import EnsembleCriticLoss, MaxEntropyLoss, auto_target_entropy
from tqc_rl.objectives.functional import (
    critic_regression_loss,
    dropped_atom_proportions,
    max_td_error,
    min_max_combination,
    quantile_fractions,
    quantile_huber_loss,
    truncate_atoms,
)
from tqc_rl.objectives.sac import EnsembleSACLoss
from tqc_rl.objectives.td3 import QuantileTD3Loss
from tqc_rl.objectives.tqc import TQCLoss

__all__ = [
    "EnsembleCriticLoss",
    "EnsembleSACLoss",
    "MaxEntropyLoss",
    "QuantileTD3Loss",
    "TQCLoss",
    "auto_target_entropy",
    "critic_regression_loss",
    "dropped_atom_proportions",
    "max_td_error",
    "min_max_combination",
    "quantile_fractions",
    "quantile_huber_loss",
    "truncate_atoms",
]

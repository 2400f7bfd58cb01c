"""tqc_rl: Truncated Quantile Critics as recombinable TorchRL components."""

from tqc_rl.modules import EnsembleLinear, QuantileCriticEnsemble, make_actor, make_critic
from tqc_rl.objectives import EnsembleSACLoss, QuantileTD3Loss, TQCLoss
from tqc_rl.update import TD3Updater, Updater, VectorizedUpdater

__all__ = [
    "EnsembleLinear",
    "EnsembleSACLoss",
    "QuantileCriticEnsemble",
    "QuantileTD3Loss",
    "TD3Updater",
    "TQCLoss",
    "Updater",
    "VectorizedUpdater",
    "make_actor",
    "make_critic",
]
__version__ = "0.1.0"

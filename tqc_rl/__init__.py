"""tqc_rl: Truncated Quantile Critics as recombinable TorchRL components.

What a loss user needs, at the top level:

- :class:`TQCLoss`, the TQC loss (a TorchRL ``LossModule``);
- :func:`make_actor` and :func:`make_critic`, its TanhNormal actor and its fused critic
  ensemble (:class:`QuantileCriticEnsemble`), both built from the observation size and the
  action spec;
- :class:`Updater`, which runs the loss with its optimizers and target update, compiled;
- the two pure functions a loss is composed of: :func:`quantile_huber_loss` (every predicted
  atom against every target atom) and :func:`truncate_atoms` (the target: pool the critics'
  atoms and drop the largest).

Everything else lives in its module: the other losses and pure functions in
:mod:`tqc_rl.objectives` (``EnsembleSACLoss``, ``QuantileTD3Loss``, ...), the other networks
in :mod:`tqc_rl.modules` (``EnsembleLinear``, ``make_deterministic_actor``,
``make_torchrl_critics``), the other updater in :mod:`tqc_rl.update` (``TD3Updater``),
and the training loop, which trains any TorchRL loss, in :mod:`tqc_rl.train`.
"""

from tqc_rl.modules import QuantileCriticEnsemble, make_actor, make_critic
from tqc_rl.objectives import TQCLoss, quantile_huber_loss, truncate_atoms
from tqc_rl.update import Updater

__all__ = [
    "QuantileCriticEnsemble",
    "TQCLoss",
    "Updater",
    "make_actor",
    "make_critic",
    "quantile_huber_loss",
    "truncate_atoms",
]
__version__ = "0.2.0"

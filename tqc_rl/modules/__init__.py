"""Networks: the fused quantile-critic ensemble, the TanhNormal actor, TD3's deterministic actor
and its exploration policy, and scalar critics shaped for TorchRL's own losses.

One job a file, each importing only the ones above it in this list:

* :mod:`~tqc_rl.modules.checks`: the argument checks the builders share (positive sizes, the
  action specs critics and actors accept).
* :mod:`~tqc_rl.modules.layers`: the ensemble layers and kernels (``EnsembleLinear``,
  ``EnsembleLayerNorm``, ``EnsembleBatchRenorm``, ``ReLUFromOutput``).
* :mod:`~tqc_rl.modules.critics`: ``QuantileCriticEnsemble``, its options and their check
  (``check_network_options``, ``BLOCKS``, the critic widths), ``make_critic``, and
  ``SingleNetwork`` (one member of it, what the actors and the scalar critics run).
* :mod:`~tqc_rl.modules.actors`: ``ClampedNormalParams``, ``policy_network``, ``make_actor``,
  ``make_deterministic_actor``, ``make_exploration_policy``.
* :mod:`~tqc_rl.modules.torchrl_critics`: ``ScalarCritic`` and ``make_torchrl_critics``, the
  critics of TorchRL's ``TD3Loss`` and ``SACLoss``.
* :mod:`~tqc_rl.modules.resets`: ``reset_parameters``, a network's layers reinitialised in
  place.

Every public name is importable from :mod:`tqc_rl.modules` itself.
"""

from tqc_rl.modules.actors import (
    ACTOR_CELLS,
    LOG_STD_MAX,
    LOG_STD_MIN,
    ClampedNormalParams,
    make_actor,
    make_deterministic_actor,
    make_exploration_policy,
    policy_network,
)
from tqc_rl.modules.critics import (
    BIG_CRITIC_CELLS,
    BLOCKS,
    HIDDEN_DTYPES,
    SIMBA_EXPANSION,
    SMALL_CRITIC_CELLS,
    QuantileCriticEnsemble,
    SingleNetwork,
    check_network_options,
    make_critic,
)
from tqc_rl.modules.layers import (
    EnsembleBatchRenorm,
    EnsembleLayerNorm,
    EnsembleLinear,
    ReLUFromOutput,
)
from tqc_rl.modules.resets import RESET_LAYERS, reset_parameters
from tqc_rl.modules.torchrl_critics import ScalarCritic, make_torchrl_critics

__all__ = [
    "ACTOR_CELLS",
    "BIG_CRITIC_CELLS",
    "BLOCKS",
    "ClampedNormalParams",
    "EnsembleBatchRenorm",
    "EnsembleLayerNorm",
    "EnsembleLinear",
    "HIDDEN_DTYPES",
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "QuantileCriticEnsemble",
    "RESET_LAYERS",
    "ReLUFromOutput",
    "SIMBA_EXPANSION",
    "SMALL_CRITIC_CELLS",
    "ScalarCritic",
    "SingleNetwork",
    "check_network_options",
    "make_actor",
    "make_critic",
    "make_deterministic_actor",
    "make_exploration_policy",
    "make_torchrl_critics",
    "policy_network",
    "reset_parameters",
]

"""What the sample-efficient TQC recipes share: DroQ's critics and a high update-to-data
ratio on TQC's loss (``hopper_fast``, ``walker2d_fast``, ``halfcheetah_fast``:
:func:`fast_config`), or CrossQ's batch-renormalised critics without target critics
(``hopper_crossq``, ``walker2d_crossq``, ``halfcheetah_crossq``: :func:`crossq_config`).

Sources:

* DroQ (Hiraoka et al., 2022, "Dropout Q-Functions for Doubly Efficient Reinforcement
  Learning"): critics with dropout 0.01 then LayerNorm after each hidden layer, two
  critics, 5000 random steps, UTD 20, learning rate 3e-4, batch 256; as in REDQ (Chen et
  al., 2021), the actor and the temperature update once per env step
  (``optim.actor_delay`` = ``optim.utd``).
* TQC (Kuznetsov et al., 2020): 25 atoms per critic and Table 6's ``d`` per task, kept.

Our choice: UTD 10 instead of DroQ's 20, half the compute (on a 2-core CPU a 100 000-step
run is still about 17 hours of updates: docs/sample_efficient.md); 2x256 actor and
critics, as DroQ's. A GPU would allow DroQ's UTD 20.

CrossQ (Bhatt et al., 2024, "CrossQ: Batch Normalization in Deep Reinforcement Learning
for Greater Sample Efficiency and Simplicity"), at sb3-contrib's ``CrossQ`` defaults:
critics of 2x1024 with batch renormalisation before every linear layer (momentum 0.01,
eps 1e-3, 100 000 warm-up forwards), no target critics, the joint forward of the current
and next batch, a 2x256 actor, learning rate 1e-3, Adam's beta1 0.5, the actor and the
temperature every 3rd update, UTD 1, batch 256. Ours: TQC's quantile critics (25 atoms,
Table 6's ``d``) instead of CrossQ's scalar min-of-two; the actor without batch
renormalisation (sb3-contrib renormalises the actor too); 5000 random steps, as the fast
recipes (sb3-contrib: 100).
"""

from __future__ import annotations

from tqc_rl.train.config import (
    CheckpointConfig,
    EnvConfig,
    EvalConfig,
    LossConfig,
    NetworkConfig,
    OptimConfig,
    ReplayConfig,
    TrainConfig,
)

FAST_UTD = 10
FAST_STEPS = 100_000
CROSSQ_ACTOR_DELAY = 3  # sb3-contrib CrossQ's policy_delay


def fast_config(recipe: str, env_id: str, drop_per_net: int) -> TrainConfig:
    """A DroQ-style sample-efficient TQC run of ``env_id`` (see the module docstring)."""
    return TrainConfig(
        recipe=recipe,
        num_threads=1,
        total_steps=FAST_STEPS,
        random_steps=5000,
        env=EnvConfig(id=env_id),
        networks=NetworkConfig(
            actor_cells=(256, 256),
            critic_cells=(256, 256),
            n_critics=2,
            n_quantiles=25,
            critic_layer_norm=True,
            critic_dropout=0.01,
        ),
        loss=LossConfig(top_quantiles_to_drop_per_net=drop_per_net, gamma=0.99),
        replay=ReplayConfig(capacity=FAST_STEPS, batch_size=256),
        optim=OptimConfig(utd=FAST_UTD, actor_delay=FAST_UTD, compile=True),
        eval=EvalConfig(interval=1000, episodes=10, final_window=5),
        checkpoint=CheckpointConfig(interval=10_000),
    )


def crossq_config(recipe: str, env_id: str, drop_per_net: int) -> TrainConfig:
    """A CrossQ-style TQC run of ``env_id`` (see the module docstring)."""
    config = fast_config(recipe, env_id, drop_per_net)
    config.networks = NetworkConfig(
        actor_cells=(256, 256),
        critic_cells=(1024, 1024),
        n_critics=2,
        n_quantiles=25,
        critic_batch_renorm=True,
    )
    config.loss.crossq = True
    config.optim = OptimConfig(actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3, adam_beta1=0.5,
                               actor_delay=CROSSQ_ACTOR_DELAY, compile=True)  # fmt: skip
    return config


def crossq_description(env_id: str, drop_per_net: int) -> str:
    """A CrossQ-style recipe's line in ``tqc-rl list``."""
    return (
        f"CrossQ-style TQC (batch-renormalised 2x1024 critics, no target critics): {env_id}, "
        f"d={drop_per_net}, {FAST_STEPS:.0e} steps"
    )


def fast_description(env_id: str, drop_per_net: int) -> str:
    """A sample-efficient recipe's line in ``tqc-rl list``."""
    return (
        f"sample-efficient TQC (DroQ critics, UTD {FAST_UTD}): {env_id}, d={drop_per_net}, "
        f"{FAST_STEPS:.0e} steps"
    )

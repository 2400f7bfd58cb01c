"""What the sample-efficient TQC recipes share (``hopper_fast``, ``walker2d_fast``,
``halfcheetah_fast``): DroQ's critics and a high update-to-data ratio on TQC's loss.

Sources:

* DroQ (Hiraoka et al., 2022, "Dropout Q-Functions for Doubly Efficient Reinforcement
  Learning"): critics with dropout 0.01 then LayerNorm after each hidden layer, two
  critics, 5000 random steps, UTD 20, learning rate 3e-4, batch 256; as in REDQ (Chen et
  al., 2021), the actor and the temperature update once per env step
  (``optim.actor_delay`` = ``optim.utd``).
* TQC (Kuznetsov et al., 2020): 25 atoms per critic and Table 6's ``d`` per task, kept.

Our choice: UTD 10 instead of DroQ's 20, so that the comparison's 3 seeds x 3 methods x
2 tasks at 100 000 env steps fit a 2-core CPU (docs/sample_efficient.md); 2x256 actor and
critics, as DroQ's. A GPU would allow DroQ's UTD 20 at the same wall time.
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


def fast_description(env_id: str, drop_per_net: int) -> str:
    """A sample-efficient recipe's line in ``tqc-rl list``."""
    return (
        f"sample-efficient TQC (DroQ critics, UTD {FAST_UTD}): {env_id}, d={drop_per_net}, "
        f"{FAST_STEPS:.0e} steps"
    )

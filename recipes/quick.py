"""Quick start: TQC on Pendulum-v1 with small networks, a few minutes on a 2-core CPU.

Not a paper setting: it shows the whole pipeline (training, evaluation, checkpoints,
curves) learning visibly within minutes; see docs/training.md for a measured run.

    python recipes/quick.py [key=value ...]
    tqc-rl train quick [key=value ...]        # the same run
"""

from tqc_rl.recipes._paper import run_recipe

from tqc_rl.train.config import (
    CheckpointConfig,
    EnvConfig,
    EvalConfig,
    LoggingConfig,
    LossConfig,
    NetworkConfig,
    OptimConfig,
    ReplayConfig,
    TrainConfig,
)

REPRODUCES = (
    "quick start, minutes on a 2-core CPU: Pendulum-v1, small networks, N=2, lr 1e-3 "
    "(return about -1500 -> -200 within 5k steps)"
)


def build() -> list[TrainConfig]:
    return [
        TrainConfig(
            recipe="quick",
            num_threads=1,
            total_steps=10_000,
            random_steps=0,
            env=EnvConfig(id="Pendulum-v1"),
            networks=NetworkConfig(
                actor_cells=(64, 64), critic_cells=(64, 64), n_critics=2, n_quantiles=25
            ),
            loss=LossConfig(top_quantiles_to_drop_per_net=2),
            replay=ReplayConfig(capacity=100_000, batch_size=128),
            optim=OptimConfig(actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3),
            eval=EvalConfig(interval=1000, episodes=5, final_window=5),
            logging=LoggingConfig(interval=250),
            checkpoint=CheckpointConfig(interval=2000),
        )
    ]


if __name__ == "__main__":
    run_recipe(__file__)

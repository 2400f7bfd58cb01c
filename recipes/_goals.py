"""Goal-conditioned TQC + HER recipes: rl-baselines3-zoo's tuned TQC settings.

The values are those of rl-baselines3-zoo's ``hyperparams/tqc.yml`` (commit 22e3ff2 of
DLR-RM/rl-baselines3-zoo), with sb3-contrib's TQC defaults where it sets none (25 atoms,
``top_quantiles_to_drop_per_net`` 2, ``tau`` 0.005, ``learning_starts`` 100, the
temperature learned from 1.0 towards ``-dim(A)``):

* Reach (``PandaReach-v1``/``FetchReach-v1`` entries): 20 000 steps, ``[64, 64]`` networks,
  one critic, batch 256, gamma 0.95, learning rate 1e-3, ``learning_starts`` 1000,
  ``normalize: True``, HER ``future`` with ``n_sampled_goal`` 4;
* Push (the ``her-defaults`` entry, ``FetchPush-v1`` and ``PandaPush-v1``): 1e6 steps,
  ``[512, 512, 512]`` networks, two critics, batch 2048, gamma 0.95, learning rate 1e-3,
  ``tau`` 0.05, HER ``future`` with ``n_sampled_goal`` 4, no normalisation;
* the mazes (:func:`maze_config`, no zoo entry): ours, described there.

sb3's ``learning_starts`` is both its random steps and the step its updates start from:
``random_steps`` here (the updates start at ``max(random_steps, batch_size)``). sb3's one
``learning_rate`` is the actor's, the critics' and the temperature's. One difference: the
zoo's ``normalize: True`` (``VecNormalize``) also scales the rewards by a running
discounted-return standard deviation; tqc_rl normalises observations only.
"""

from __future__ import annotations

from typing import Any

from tqc_rl.train.config import (
    CheckpointConfig,
    EnvConfig,
    EvalConfig,
    HerConfig,
    LoggingConfig,
    LossConfig,
    NetworkConfig,
    OptimConfig,
    ReplayConfig,
    TrainConfig,
)

ZOO_LEARNING_RATE = 1e-3
ZOO_GAMMA = 0.95


# The zoo's Reach entries (PandaReach-v1, FetchReach-v1) as goal_config's arguments.
REACH_SETTINGS: dict[str, Any] = {
    "total_steps": 20_000,
    "cells": (64, 64),
    "n_critics": 1,
    "batch_size": 256,
    "random_steps": 1000,
    "tau": 0.005,
    "normalize": True,
    "eval_interval": 1000,
}


def reach_config(name: str, env_id: str) -> TrainConfig:
    """The zoo's Reach settings (20 000 steps) for ``env_id``."""
    return goal_config(name, env_id, **REACH_SETTINGS)


def push_config(name: str, env_id: str) -> TrainConfig:
    """The zoo's ``her-defaults`` (FetchPush, PandaPush: 1e6 steps) for ``env_id``."""
    return goal_config(
        name,
        env_id,
        total_steps=1_000_000,
        cells=(512, 512, 512),
        n_critics=2,
        batch_size=2048,
        random_steps=100,
        tau=0.05,
        normalize=False,
        eval_interval=10_000,
    )


def maze_config(name: str, env_id: str) -> TrainConfig:
    """Our settings for the sparse-reward mazes (no zoo entry): the Reach settings with two
    256x256 critics, gamma 0.99 for the longer episodes (300 steps in the U-maze), no
    observation normalisation, 100 000 steps, an evaluation every 5000."""
    maze = {"total_steps": 100_000, "cells": (256, 256), "n_critics": 2, "normalize": False,
            "eval_interval": 5000, "gamma": 0.99}  # fmt: skip
    return goal_config(name, env_id, **{**REACH_SETTINGS, **maze})


def goal_config(
    name: str,
    env_id: str,
    *,
    total_steps: int,
    cells: tuple[int, ...],
    n_critics: int,
    batch_size: int,
    random_steps: int,
    tau: float,
    normalize: bool,
    eval_interval: int,
    gamma: float = ZOO_GAMMA,
    learning_rate: float = ZOO_LEARNING_RATE,
) -> TrainConfig:
    """A TQC + HER (``future``, 4 sampled goals) run of ``env_id``, one thread, evaluated
    on 10 deterministic episodes every ``eval_interval`` steps (score: the last 5)."""
    return TrainConfig(
        recipe=name,
        num_threads=1,
        total_steps=total_steps,
        random_steps=random_steps,
        env=EnvConfig(id=env_id),
        networks=NetworkConfig(
            actor_cells=cells,
            critic_cells=cells,
            n_critics=n_critics,
            n_quantiles=25,
            normalize_observations=normalize,
        ),
        loss=LossConfig(top_quantiles_to_drop_per_net=2, gamma=gamma),
        replay=ReplayConfig(capacity=1_000_000, batch_size=batch_size),
        her=HerConfig(enabled=True, strategy="future", n_sampled_goal=4),
        optim=OptimConfig(
            actor_lr=learning_rate,
            critic_lr=learning_rate,
            alpha_lr=learning_rate,
            tau=tau,
            compile=True,  # the compiled update: same numbers, faster
        ),
        eval=EvalConfig(interval=eval_interval, episodes=10, final_window=5),
        logging=LoggingConfig(interval=1000),
        checkpoint=CheckpointConfig(interval=min(50_000, total_steps // 4)),
    )

"""Named recipes: the paper's per-environment settings (Tables 5 and 6) and a quick one.

A recipe builds one or more :class:`TrainConfig` (a study is a list of runs); register
new ones with :func:`register_recipe`. The files in the repository's ``recipes/``
folder run these same entries.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from tqc_rl.train.config import (
    EnvConfig,
    EvalConfig,
    LossConfig,
    NetworkConfig,
    OptimConfig,
    ReplayConfig,
    TrainConfig,
)


@dataclass(frozen=True)
class Recipe:
    """A named way to train: ``build()`` returns the config of each run, in order."""

    name: str
    reproduces: str
    build: Callable[[], list[TrainConfig]]


RECIPES: dict[str, Recipe] = {}


def register_recipe(
    name: str, reproduces: str
) -> Callable[[Callable[[], list[TrainConfig]]], Callable[[], list[TrainConfig]]]:
    """Decorator adding a config builder to :data:`RECIPES` under ``name``."""

    def decorator(build: Callable[[], list[TrainConfig]]) -> Callable[[], list[TrainConfig]]:
        if name in RECIPES:
            raise ValueError(f"recipe {name!r} is already registered")
        RECIPES[name] = Recipe(name, reproduces, build)
        return build

    return decorator


def get_recipe(name: str) -> Recipe:
    """The recipe called ``name``; ``ValueError`` listing the known ones otherwise."""
    if name not in RECIPES:
        raise ValueError(f"unknown recipe {name!r}; known recipes: {', '.join(RECIPES)}")
    return RECIPES[name]


def paper_config(recipe: str, env_id: str, drop_per_net: int, total_steps: int) -> TrainConfig:
    """Table 5 hyperparameters with one environment's Table 6 values."""
    return TrainConfig(
        recipe=recipe,
        total_steps=total_steps,
        random_steps=0,  # official PyTorch code; the paper's TF code used 10_000
        env=EnvConfig(id=env_id),
        networks=NetworkConfig(
            actor_cells=(256, 256), critic_cells=(512, 512, 512), n_critics=5, n_quantiles=25
        ),
        loss=LossConfig(top_quantiles_to_drop_per_net=drop_per_net, kappa=1.0, gamma=0.99),
        replay=ReplayConfig(capacity=1_000_000, batch_size=256),
        optim=OptimConfig(compile=True),  # the compiled update: same numbers, ~1.1-1.2x faster
        eval=EvalConfig(interval=1000, episodes=10, final_window=100),
    )


# Table 6: dropped atoms per critic d and environment steps, on Gymnasium v5.
PAPER_ENVIRONMENTS = {
    "hopper": ("Hopper-v5", 5, 3_000_000, "Hopper 3.7k"),
    "halfcheetah": ("HalfCheetah-v5", 0, 5_000_000, "HalfCheetah 18.0k"),
    "walker2d": ("Walker2d-v5", 2, 5_000_000, "Walker2d 7.0k"),
    "ant": ("Ant-v5", 2, 5_000_000, "Ant 8.0k"),
    "humanoid": ("Humanoid-v5", 2, 10_000_000, "Humanoid 9.5k"),
}


def _register_paper_recipe(name: str, env_id: str, drop: int, steps: int, score: str) -> None:
    register_recipe(
        name,
        f"TQC paper, Tables 5-6: {env_id}, d={drop}, {steps:.0e} steps (paper: {score})",
    )(lambda: [paper_config(name, env_id, drop, steps)])


for _name, (_env_id, _drop, _steps, _score) in PAPER_ENVIRONMENTS.items():
    _register_paper_recipe(_name, _env_id, _drop, _steps, _score)


@register_recipe(
    "quick",
    "quick start, minutes on a 2-core CPU: Pendulum-v1, small networks, N=2, lr 1e-3 "
    "(return about -1500 -> -200 within 5k steps)",
)
def quick() -> list[TrainConfig]:
    config = TrainConfig(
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
    )
    config.logging.interval = 250
    config.checkpoint.interval = 2000
    return [config]


# The appendix studies register themselves as recipes too (they build on paper_config).
from tqc_rl.train import studies  # noqa: E402, F401

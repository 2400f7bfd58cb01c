"""Training: config, recipes, the loop, the run directory, evaluation, checkpoints, the CLI."""

from tqc_rl.train.algorithms import Algorithm, EnvSpecs, build_algorithm
from tqc_rl.train.checkpoint import CheckpointError
from tqc_rl.train.config import TrainConfig, apply_overrides, validate_config
from tqc_rl.train.loop import Trainer, TrainingDivergedError, TrainResult, resume, train
from tqc_rl.train.rundir import RunLockedError, TrainedAgent, load_agent, load_run
from tqc_rl.train.vectorized import VectorizedTrainer, resume_vectorized, train_vectorized

_RECIPE_NAMES = ("RECIPES", "Recipe", "get_recipe")


def __getattr__(name: str):
    """The recipe registry, imported on first use: recipes import this package's config."""
    if name in _RECIPE_NAMES:
        from tqc_rl.train import recipes

        return getattr(recipes, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "RECIPES",
    "Algorithm",
    "CheckpointError",
    "EnvSpecs",
    "Recipe",
    "RunLockedError",
    "TrainConfig",
    "TrainResult",
    "TrainedAgent",
    "Trainer",
    "TrainingDivergedError",
    "VectorizedTrainer",
    "apply_overrides",
    "build_algorithm",
    "get_recipe",
    "load_agent",
    "load_run",
    "resume",
    "resume_vectorized",
    "train",
    "train_vectorized",
    "validate_config",
]

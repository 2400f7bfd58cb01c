"""Training: config, recipes, the loop, the run directory, evaluation, checkpoints, the CLI."""

from tqc_rl.train.algorithms import ALGORITHMS, Algorithm, EnvSpecs, register_algorithm
from tqc_rl.train.checkpoint import CheckpointError
from tqc_rl.train.config import TrainConfig, apply_overrides, validate_config
from tqc_rl.train.loop import Trainer, TrainingDivergedError, TrainResult, resume, train
from tqc_rl.train.recipes import RECIPES, Recipe, get_recipe, register_recipe
from tqc_rl.train.rundir import RunLockedError, TrainedAgent, load_agent, load_run

__all__ = [
    "ALGORITHMS",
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
    "apply_overrides",
    "get_recipe",
    "load_agent",
    "load_run",
    "register_algorithm",
    "register_recipe",
    "resume",
    "train",
    "validate_config",
]

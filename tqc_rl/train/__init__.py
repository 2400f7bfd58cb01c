"""Training: config, recipes, the loop, the run directory, evaluation, checkpoints, the CLI.

The names below are imported from their modules on first use, so that importing one
module of this package (``tqc_rl.envs``, say, which :mod:`tqc_rl.goals` builds on)
does not import the loop, which builds on :mod:`tqc_rl.goals`.
"""

import importlib

_MODULE_OF = {
    "Algorithm": "algorithms",
    "EnvSpecs": "algorithms",
    "build_algorithm": "algorithms",
    "CheckpointError": "checkpoint",
    "TrainConfig": "config",
    "apply_overrides": "config",
    "validate_config": "config",
    "Trainer": "loop",
    "TrainingDivergedError": "loop",
    "TrainResult": "loop",
    "resume": "loop",
    "train": "loop",
    "RECIPES": "recipes",
    "Recipe": "recipes",
    "get_recipe": "recipes",
    "RunLockedError": "rundir",
    "TrainedAgent": "rundir",
    "load_agent": "rundir",
    "load_run": "rundir",
    "VectorizedTrainer": "vectorized",
    "resume_vectorized": "vectorized",
    "train_vectorized": "vectorized",
}


def __getattr__(name: str):
    if name in _MODULE_OF:
        return getattr(importlib.import_module(f"{__name__}.{_MODULE_OF[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted(_MODULE_OF)

"""bench.learning's tqc_rl runs: the config of a run of each tqc_rl library (the
comparison's settings on the task's recipe) and its training in this process."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from bench.learning_runs import (
    RECIPE_LIBS,
    TASKS,
    TQC_RL_VARIANTS,
    Settings,
    Timing,
    _crash,
    _fresh_start,
    _read_json,
    write_summary,
)
from tqc_rl.train.config import apply_overrides
from tqc_rl.train.plotting import read_evaluations
from tqc_rl.train.recipes import get_recipe
from tqc_rl.train.rundir import CHECKPOINT_FILE, SUMMARY_FILE


def recipe_of(lib: str, task: str) -> str:
    """The tqc_rl recipe a run of ``lib`` trains on ``task`` (``hopper``, ``hopper_fast``, ...)."""
    return TASKS[task][0] + RECIPE_LIBS.get(lib, "")


def tqc_rl_config(lib: str, task: str, seed: int, settings: Settings) -> Any:
    """The paper recipe of ``task`` (its d) with the comparison's settings; for
    :data:`RECIPE_LIBS`, their own recipe with only the run's length, evaluation,
    checkpoints, threads, device and compilation from ``settings``."""
    run = [
        f"seed={seed}",
        f"device={settings.device}",
        f"num_threads={settings.threads}",
        f"total_steps={settings.steps}",
        f"replay.capacity={settings.steps}",
        f"optim.compile={settings.compile}",
        f"eval.interval={settings.eval_interval}",
        f"eval.episodes={settings.eval_episodes}",
        f"eval.final_window={settings.final_window}",
        f"checkpoint.interval={settings.checkpoint_interval}",
        "logging.progress_bar=false",
    ]
    recipe = get_recipe(recipe_of(lib, task)).build()[0]
    if lib in RECIPE_LIBS:
        return apply_overrides(recipe, run)
    cells = ",".join(map(str, settings.cells))
    overrides = [
        *run,
        f"random_steps={settings.random_steps}",
        f"networks.actor_cells={cells}",
        f"networks.critic_cells={cells}",
        f"networks.n_critics={settings.n_critics}",
        f"networks.n_quantiles={settings.n_quantiles}",
        f"replay.batch_size={settings.batch_size}",
        f"optim.actor_lr={settings.lr}",
        f"optim.critic_lr={settings.lr}",
        f"optim.alpha_lr={settings.lr}",
        f"optim.tau={settings.tau}",
        f"loss.gamma={settings.gamma}",
        "loss.alpha_init=1.0",
        "loss.target_entropy=none",
        *TQC_RL_VARIANTS[lib],
    ]
    return apply_overrides(recipe, overrides)


def run_tqc_rl(run_dir: Path, lib: str, task: str, seed: int, settings: Settings,
               crash_after: int | None) -> int:  # fmt: skip
    import tqc_rl.train.loop as loop

    timing = Timing(run_dir)
    evaluate = loop.evaluate

    def timed_evaluate(*args: Any, **kwargs: Any) -> Any:
        started = time.perf_counter()
        evaluation = evaluate(*args, **kwargs)
        before = len(read_evaluations(run_dir))  # the loop appends this one afterwards
        timing.record(before, time.perf_counter() - started)
        _crash((before + 1) * settings.eval_interval, crash_after)
        return evaluation

    loop.evaluate = timed_evaluate  # the loop looks it up at each evaluation
    if (run_dir / CHECKPOINT_FILE).is_file():
        result = loop.resume(run_dir, [f"total_steps={settings.steps}"])
    else:
        _fresh_start(run_dir)
        result = loop.train(tqc_rl_config(lib, task, seed, settings), run_dir)
    if result.status != "completed":
        print(f"tqc_rl run {result.status} at env step {result.step}", flush=True)
        return 128 + (result.signal_number or 0)
    trainer = _read_json(run_dir / SUMMARY_FILE)
    write_summary(run_dir, lib, task, seed, settings, result.step, trainer["gradient_updates"],
                  trainer["wall_time_s"])  # fmt: skip
    return 0

"""Goal-conditioned TQC + HER: tqc_rl against sb3-contrib's TQC with ``HerReplayBuffer``.

Every run (library x task x seed) is its own process, one torch thread each; at most
``--workers`` run at once (bench/learning.py's launcher). Both sides evaluate the same
way: every ``--eval-interval`` env steps, ``--eval-episodes`` whole deterministic episodes
on an eval env of their own seeded ``seed + EVAL_SEED_OFFSET`` at its first reset (later
episodes continue its generator), each run's ``evaluations.csv`` holding rows
``step,mean,std,success_rate`` (``success_rate``: the share of episodes whose last step's
info says ``is_success``, or ``success`` for the point mazes). One row of the comparison::

    python -m bench.goals --tasks PandaReach-v3 --seeds 0-2 --libs tqc_rl,sb3 --steps 20000

* **tqc_rl** runs ``tqc-rl train <recipe> seed=S total_steps=N eval.interval=K
  eval.episodes=E ...`` as a subprocess with ``logging.root`` inside the run's folder; the
  recipe (``panda_reach``, ``panda_push``, ``fetch_reach``, ``fetch_push``, ``point_maze``)
  holds its settings. An unfinished run with a checkpoint resumes (``--resume``), one
  without starts again.
* **sb3** trains sb3-contrib's ``TQC("MultiInputPolicy")`` with ``HerReplayBuffer``
  (``future``, 4 sampled goals) at rl-baselines3-zoo's ``hyperparams/tqc.yml`` settings
  for the task (:data:`ZOO`, its ``-v1`` entries; everything the entry leaves out is
  sb3-contrib's default). The zoo's ``normalize: True`` is ``VecNormalize(norm_obs=True,
  norm_reward=True, gamma=<the entry's gamma>)`` on the training env. The eval env is the
  plain gymnasium env with its observations normalised by the training env's current
  statistics, frozen during evaluation: what a ``VecNormalize(training=False,
  norm_reward=False)`` sharing them does, without a VecEnv's automatic reset drawing one
  more initial state after each evaluation. The replay capacity is ``min(entry, steps)``
  (nothing is evicted either way). A killed sb3 run restarts from scratch.
  ``PointMaze_UMaze-v3`` has no zoo entry: it gets the ``point_maze`` recipe's settings.

``--learning-starts`` overrides both sides' warm-up (sb3's ``learning_starts``, tqc_rl's
``random_steps``), for short tests; ``--cells`` (hidden widths of the actor and the
critics) and ``--batch-size`` both sides' sizes, for a budget smaller than the zoo's.
Re-running the same command skips finished runs; the parent then merges every run on disk
into ``<out>/evaluations.csv`` and ``<out>/summary.csv``, prints the final scores and draws
``<out>/goals_<task>.png`` (success rate and return against env steps, mean +- std over
seeds).

Per run (``summary.json``, ``summary.csv``): ``final_success`` and ``final_return``, the
means of the last ``--final-window`` evaluations; ``wall_time_s``, the training loop's
wall time, evaluations included (tqc_rl's own figure; process start-up excluded);
``cpu_time_s``, the training process's user + system CPU time, start-up included (sb3: its
process; tqc_rl: the ``tqc-rl train`` child, summed over its attempts); and
``env_steps_per_cpu_s``, env steps / CPU time, the rate to compare when more runs than
cores share the machine.

    python -m bench.goals [--tasks PandaReach-v3,...] [--seeds 0-2] [--libs
        tqc_rl,sb3] [--steps N (default: the zoo's)] [--eval-interval 1000]
        [--eval-episodes 10] [--final-window 5] [--learning-starts N] [--cells 256,256]
        [--batch-size N] [--out DIR]
        [--workers N] [--threads 1] [--checkpoint-interval 10000] [--plot-only]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import resource
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench.learning import _cells, _Parser, _positive, add_plan_arguments, run_command
from bench.learning_report import _mean_std, draw_mean_std, found_runs, write_merged
from bench.learning_runs import (
    SETTINGS_FILE,
    _fresh_start,
    _read_json,
    _write_atomic,
    prepare_run,
)
from bench.learning_sb3 import _next_multiple, sb3_episodes
from tqc_rl.evaluation import EVAL_SEED_OFFSET, SUCCESS_KEY
from tqc_rl.goals import register_goal_envs
from tqc_rl.train.plotting import read_evaluations
from tqc_rl.train.rundir import CHECKPOINT_FILE, CONFIG_FILE, EVALUATIONS_FILE, SUMMARY_FILE

LIBS = ("tqc_rl", "sb3")
# env id -> (tqc_rl recipe, the rl-baselines3-zoo entry sb3 gets)
TASKS = {
    "PandaReach-v3": ("panda_reach", "PandaReach-v1"),
    "PandaPush-v3": ("panda_push", "PandaPush-v1"),
    "FetchReach-v4": ("fetch_reach", "FetchReach-v1"),
    "FetchPush-v4": ("fetch_push", "FetchPush-v1"),
    "PointMaze_UMaze-v3": ("point_maze", "PointMaze"),  # no zoo entry: the recipe's
}
DEFAULT_TASKS = "PandaReach-v3"
TRAIN_DIR = "train"  # tqc_rl's logging.root inside the run folder
CPU_FILE = "cpu_seconds.txt"  # tqc_rl: one line per attempt, the child's CPU seconds

# rl-baselines3-zoo hyperparams/tqc.yml (commit 22e3ff2): the HER entries, as sb3 kwargs
# (policy MultiInputPolicy, replay_buffer_class HerReplayBuffer) plus n_timesteps, normalize.
_HER = {"goal_selection_strategy": "future", "n_sampled_goal": 4}
_REACH = {
    "n_timesteps": 20_000,
    "buffer_size": 1_000_000,
    "ent_coef": "auto",
    "batch_size": 256,
    "gamma": 0.95,
    "learning_rate": 1e-3,
    "learning_starts": 1000,
    "normalize": True,
    "replay_buffer_kwargs": _HER,
    "policy_kwargs": {"net_arch": [64, 64], "n_critics": 1},
}
_HER_DEFAULTS = {  # the entry FetchPush-v1 anchors as &her-defaults
    "n_timesteps": 1_000_000,
    "buffer_size": 1_000_000,
    "batch_size": 2048,
    "gamma": 0.95,
    "learning_rate": 1e-3,
    "tau": 0.05,
    "replay_buffer_kwargs": _HER,
    "policy_kwargs": {"net_arch": [512, 512, 512], "n_critics": 2},
}
_POINT_MAZE = {  # not the zoo's: the point_maze recipe's settings (300-step episodes)
    "n_timesteps": 100_000,
    "buffer_size": 1_000_000,
    "batch_size": 256,
    "gamma": 0.99,
    "learning_rate": 1e-3,
    "learning_starts": 1000,
    "replay_buffer_kwargs": _HER,
    "policy_kwargs": {"net_arch": [256, 256], "n_critics": 2},
}
ZOO = {
    "PointMaze": _POINT_MAZE,
    "FetchReach-v1": _REACH,
    "PandaReach-v1": _REACH,
    "FetchPush-v1": _HER_DEFAULTS,
    "PandaPush-v1": _HER_DEFAULTS,
}


@dataclasses.dataclass(frozen=True)
class GoalSettings:
    """What every run of a plan shares; all but the last group must match on resume."""

    eval_interval: int = 1000
    eval_episodes: int = 10
    final_window: int = 5
    learning_starts: int | None = None  # None: the zoo's (sb3) and the recipe's (tqc_rl)
    cells: tuple[int, ...] | None = None  # the same None: actor and critics' hidden widths
    batch_size: int | None = None
    # free to change between invocations:
    steps: int | None = None  # None: the zoo entry's n_timesteps
    checkpoint_interval: int = 10_000
    threads: int = 1

    RESUMABLE = ("steps", "checkpoint_interval", "threads")

    def steps_for(self, task: str) -> int:
        return self.steps or ZOO[TASKS[task][1]]["n_timesteps"]

    def fixed(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        return {key: value for key, value in data.items() if key not in self.RESUMABLE}

    def cli(self) -> list[str]:
        """The command-line options that rebuild these settings."""
        optional = {"--steps": self.steps, "--learning-starts": self.learning_starts,
                    "--cells": self.cells and ",".join(map(str, self.cells)),
                    "--batch-size": self.batch_size}  # fmt: skip
        return [
            *(f"{name}={value}" for name, value in optional.items() if value is not None),
            f"--eval-interval={self.eval_interval}",
            f"--eval-episodes={self.eval_episodes}",
            f"--final-window={self.final_window}",
            f"--checkpoint-interval={self.checkpoint_interval}",
            f"--threads={self.threads}",
        ]


# --------------------------------------------------------------------------- records
def read_goal_evaluations(directory: Path) -> np.ndarray:
    """``[E, 4]``: step, mean return, std return, success rate (NaN where not written)."""
    evaluations = read_evaluations(directory)
    if evaluations.shape[1] < 4:
        evaluations = np.pad(evaluations, ((0, 0), (0, 4 - evaluations.shape[1])),
                             constant_values=np.nan)  # fmt: skip
    return evaluations[:, :4]


def trainer_dir(run_dir: Path) -> Path | None:
    """The ``tqc-rl train`` run directory inside ``run_dir`` (None: not started)."""
    found = sorted(path.parent for path in (run_dir / TRAIN_DIR).glob(f"*/*/{CONFIG_FILE}"))
    return found[-1] if found else None


def evaluations_dir(run_dir: Path, lib: str) -> Path:
    """Where the run's ``evaluations.csv`` is: tqc_rl's own run directory, or ``run_dir``."""
    return (trainer_dir(run_dir) or run_dir) if lib == "tqc_rl" else run_dir


def final_means(evaluations: np.ndarray, window: int) -> tuple[float | None, float | None]:
    """Mean success rate and mean return of the last ``window`` evaluations."""
    last = evaluations[-window:]
    if not len(last):
        return None, None
    success = float(np.mean(last[:, 3]))
    return (None if math.isnan(success) else success), float(np.mean(last[:, 1]))


def write_goal_summary(run_dir: Path, lib: str, task: str, seed: int, settings: GoalSettings,
                       env_steps: int, wall_time: float, cpu_time: float) -> None:  # fmt: skip
    """``run_dir/summary.json``: the comparison's fields of a finished run."""
    evaluations = read_goal_evaluations(evaluations_dir(run_dir, lib))
    success, score = final_means(evaluations, settings.final_window)
    summary = {
        "lib": lib,
        "task": task,
        "seed": seed,
        "env_steps": env_steps,
        "evaluations": len(evaluations),
        "final_success": success,
        "final_return": score,
        "final_score": score,
        "wall_time_s": wall_time,
        "cpu_time_s": cpu_time,
        "env_steps_per_s": env_steps / wall_time,
        "env_steps_per_cpu_s": env_steps / cpu_time,
        "settings": dataclasses.asdict(settings),
    }
    _write_atomic(run_dir / SUMMARY_FILE, json.dumps(summary, indent=2) + "\n")


def _fresh_goal_start(run_dir: Path) -> None:
    _fresh_start(run_dir)
    shutil.rmtree(run_dir / TRAIN_DIR, ignore_errors=True)
    (run_dir / CPU_FILE).unlink(missing_ok=True)


# --------------------------------------------------------------------------- tqc_rl
def tqc_rl_command(run_dir: Path, task: str, seed: int, settings: GoalSettings) -> list[str]:
    """``tqc-rl train`` resuming the run in ``run_dir``, or starting it."""
    train = [sys.executable, "-m", "tqc_rl.cli", "train"]
    steps = f"total_steps={settings.steps_for(task)}"
    previous = trainer_dir(run_dir)
    if previous is not None and (previous / CHECKPOINT_FILE).is_file():
        return [*train, "--resume", str(previous), steps, "logging.progress_bar=false"]
    overrides = [
        f"seed={seed}",
        steps,
        f"eval.interval={settings.eval_interval}",
        f"eval.episodes={settings.eval_episodes}",
        f"eval.final_window={settings.final_window}",
        f"checkpoint.interval={settings.checkpoint_interval}",
        f"num_threads={settings.threads}",
        "device=cpu",
        f"logging.root={run_dir / TRAIN_DIR}",
        "logging.progress_bar=false",
    ]
    if settings.learning_starts is not None:
        overrides.append(f"random_steps={settings.learning_starts}")
    if settings.cells is not None:
        cells = ",".join(map(str, settings.cells))
        overrides += [f"networks.actor_cells={cells}", f"networks.critic_cells={cells}"]
    if settings.batch_size is not None:
        overrides.append(f"replay.batch_size={settings.batch_size}")
    return [*train, TASKS[task][0], *overrides]


def run_tqc_rl(run_dir: Path, task: str, seed: int, settings: GoalSettings) -> int:
    """``tqc-rl train`` in a child process; its CPU time from ``getrusage`` after it ends."""
    command = tqc_rl_command(run_dir, task, seed, settings)
    if "--resume" not in command:
        _fresh_goal_start(run_dir)
    print(f"$ {' '.join(command)}", flush=True)
    process = subprocess.Popen(command)
    while True:
        try:
            code = process.wait()
            break
        except KeyboardInterrupt:  # the child has it too: let it checkpoint and stop
            continue
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)  # the one child, waited for
    with open(run_dir / CPU_FILE, "a") as file:
        file.write(f"{usage.ru_utime + usage.ru_stime!r}\n")
    if code != 0:
        return code
    trainer = _read_json(trainer_dir(run_dir) / SUMMARY_FILE)
    cpu_time = math.fsum(map(float, (run_dir / CPU_FILE).read_text().split()))
    write_goal_summary(run_dir, "tqc_rl", task, seed, settings, trainer["env_steps"],
                       trainer["wall_time_s"], cpu_time)  # fmt: skip
    return 0


# --------------------------------------------------------------------------- sb3


def zoo_entry(task: str) -> dict[str, Any]:
    return ZOO[TASKS[task][1]]


def make_sb3_env(task: str) -> Any:
    """The training VecEnv, wrapped in ``VecNormalize`` where the zoo entry normalises."""
    import gymnasium
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    entry = zoo_entry(task)
    env = DummyVecEnv([lambda: gymnasium.make(task)])
    if entry.get("normalize", False):
        env = VecNormalize(env, norm_obs=True, norm_reward=True, gamma=entry["gamma"])
    return env


def make_sb3_goal(task: str, seed: int, settings: GoalSettings, env: Any) -> Any:
    """sb3-contrib's TQC + ``HerReplayBuffer`` with the zoo entry's settings."""
    from sb3_contrib import TQC
    from stable_baselines3 import HerReplayBuffer

    kwargs = {k: v for k, v in zoo_entry(task).items() if k not in ("n_timesteps", "normalize")}
    kwargs["buffer_size"] = min(kwargs["buffer_size"], settings.steps_for(task))
    if settings.learning_starts is not None:
        kwargs["learning_starts"] = settings.learning_starts
    if settings.cells is not None:
        kwargs["policy_kwargs"] = {**kwargs["policy_kwargs"], "net_arch": list(settings.cells)}
    if settings.batch_size is not None:
        kwargs["batch_size"] = settings.batch_size
    return TQC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, seed=seed,
               device="cpu", **kwargs)  # fmt: skip


def episode_success(info: dict[str, Any]) -> float:
    """An episode's last step's success flag (``is_success``, or a maze's ``success``)."""
    flag = info.get(SUCCESS_KEY, info.get("success"))
    return math.nan if flag is None else float(np.asarray(flag).reshape(-1)[0])


def run_sb3(run_dir: Path, task: str, seed: int, settings: GoalSettings) -> int:
    import gymnasium
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(settings.threads)
    register_goal_envs()
    _fresh_goal_start(run_dir)
    steps = settings.steps_for(task)
    started = time.perf_counter()
    env = make_sb3_env(task)
    model = make_sb3_goal(task, seed, settings, env)
    eval_env = gymnasium.make(task)
    prepare = env.normalize_obs if isinstance(env, VecNormalize) else None
    evaluations = 0
    while model.num_timesteps < steps:
        step = model.num_timesteps
        model.learn(min(steps, _next_multiple(step, settings.eval_interval)) - step,
                    reset_num_timesteps=False)  # fmt: skip
        step = model.num_timesteps
        if step % settings.eval_interval == 0:
            first = None if evaluations else seed + EVAL_SEED_OFFSET  # then the env's RNG
            episodes = sb3_episodes(model, eval_env, settings.eval_episodes, first, prepare)
            returns = [total for total, _ in episodes]
            success = np.mean([episode_success(info) for _, info in episodes])
            with open(run_dir / EVALUATIONS_FILE, "a") as file:
                file.write(f"{step},{float(np.mean(returns))!r},{float(np.std(returns))!r},"
                           f"{float(success)!r}\n")  # fmt: skip
            evaluations += 1
    wall_time = time.perf_counter() - started
    usage = resource.getrusage(resource.RUSAGE_SELF)
    write_goal_summary(run_dir, "sb3", task, seed, settings, model.num_timesteps, wall_time,
                       usage.ru_utime + usage.ru_stime)  # fmt: skip
    return 0


def run_one(lib: str, task: str, seed: int, settings: GoalSettings, out: Path) -> int:
    """Train (or resume, or finish) one run from this process; return an exit code."""
    run_dir, code = prepare_run(out, lib, task, seed, settings, settings.steps_for(task))
    if code is not None:
        return code
    if lib == "sb3":
        return run_sb3(run_dir, task, seed, settings)
    return run_tqc_rl(run_dir, task, seed, settings)


# --------------------------------------------------------------------------- parent
SUMMARY_NUMBERS = ("env_steps", "wall_time_s", "cpu_time_s", "env_steps_per_s",
                   "env_steps_per_cpu_s")  # fmt: skip
SUMMARY_COLUMNS = ("lib", "task", "seed", "status", "last_step", "evaluations", "final_success",
                   "final_return", *SUMMARY_NUMBERS)  # fmt: skip
EVALUATION_COLUMNS = ("lib", "task", "seed", "step", "return_mean", "return_std", "success_rate")


def collect(out: Path) -> tuple[list[list[Any]], list[dict[str, Any]]]:
    """Every evaluation row and one summary row per run directory found under ``out``."""
    evaluation_rows, summaries = [], []
    for run_dir, lib, task, seed in found_runs(out, LIBS):
        evaluations = read_goal_evaluations(evaluations_dir(run_dir, lib))
        evaluation_rows += [[lib, task, seed, int(row[0]), *row[1:]] for row in evaluations]
        summary = _read_json(run_dir / SUMMARY_FILE) or {}
        finished = "lib" in summary
        window = (_read_json(run_dir / SETTINGS_FILE) or {}).get("final_window", 5)
        success, score = final_means(evaluations, window)
        summaries.append({
            "lib": lib, "task": task, "seed": seed,
            "status": "finished" if finished else "partial",
            "last_step": int(evaluations[-1, 0]) if len(evaluations) else 0,
            "evaluations": len(evaluations),
            "final_success": summary["final_success"] if finished else success,
            "final_return": summary["final_return"] if finished else score,
            **{key: summary.get(key) if finished else None for key in SUMMARY_NUMBERS},
        })  # fmt: skip
    return evaluation_rows, summaries


def report(out: Path) -> int:
    """Merge the runs under ``out`` into the CSVs, print the table, draw the figures."""
    evaluation_rows, summaries = collect(out)
    if not summaries:
        print(f"no runs under {out}")
        return 1
    groups = write_merged(out, EVALUATION_COLUMNS, evaluation_rows, SUMMARY_COLUMNS, summaries)
    print(f"{'task':<19} {'lib':<7} {'seeds':>9} {'last step':>9} {'final success':>14} "
          f"{'final return':>14} {'steps/CPU s':>11}")  # fmt: skip
    for (task, lib), rows in sorted(groups.items()):
        finished = sum(row["status"] == "finished" for row in rows)
        success = [None if row["final_success"] is None else 100 * row["final_success"]
                   for row in rows]  # fmt: skip
        rate = _mean_std([row["env_steps_per_cpu_s"] for row in rows]).split(" +-")[0]
        print(f"{task:<19} {lib:<7} {f'{finished}/{len(rows)} done':>9} "
              f"{min(row['last_step'] for row in rows):>9} {_mean_std(success) + ' %':>14} "
              f"{_mean_std([row['final_return'] for row in rows]):>14} {rate:>11}")  # fmt: skip
    for task in sorted({row["task"] for row in summaries}):
        plot_task(out, task, [row for row in evaluation_rows if row[1] == task])
    return 0


def plot_task(out: Path, task: str, rows: list[list[Any]]) -> None:
    """``goals_<task>.png``: success rate and return, mean +- std over seeds per library."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    figure = Figure(figsize=(11, 4.5))
    panels = figure.subplots(1, 2)
    for axes, column, label in ((panels[0], 6, "success rate"), (panels[1], 4, "return")):
        for lib in LIBS:
            runs: dict[int, list[tuple[int, float]]] = {}
            for row in rows:
                if row[0] == lib:
                    runs.setdefault(row[2], []).append((row[3], row[column]))
            draw_mean_std(axes, lib, runs)
        axes.set_xlabel("environment steps")
        axes.set_ylabel(f"evaluation {label} (deterministic policy)")
        axes.grid(alpha=0.3)
        if axes.lines:
            axes.legend()
    panels[0].set_ylim(-0.05, 1.05)
    figure.suptitle(f"{task}: mean +- std over seeds")
    figure.tight_layout()
    figure.savefig(out / f"goals_{task}.png", dpi=120)


# --------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m bench.goals", description=__doc__.splitlines()[0])
    default = GoalSettings()
    add = add_plan_arguments(parser, list(TASKS), DEFAULT_TASKS, LIBS, default, "goals",
                             steps_help="default: the zoo entry's n_timesteps")  # fmt: skip
    add("--final-window", type=_positive, default=default.final_window)
    add("--learning-starts", type=_positive, default=None, help="default: zoo's / recipe's")
    add("--cells", type=_cells, default=None, help="both sides (default: zoo's / recipe's)")
    add("--batch-size", type=_positive, default=None, help="both sides (default: zoo's / recipe's)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    fields = dataclasses.fields(GoalSettings)
    settings = GoalSettings(**{field.name: getattr(args, field.name) for field in fields})
    return run_command(
        args,
        settings,
        lambda lib, task, seed, out: run_one(lib, task, seed, settings, out),
        report,
        settings.steps_for,
        module="bench.goals",
    )


if __name__ == "__main__":
    sys.exit(main())

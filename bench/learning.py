"""Learning curves of tqc_rl's TQC and sb3-contrib's TQC side by side, same settings.

Every run (library x task x seed) is its own process; at most ``--workers`` run at once.
Each evaluates ``--eval-episodes`` whole deterministic episodes every ``--eval-interval``
env steps on its own eval env seeded ``seed + EVAL_SEED_OFFSET``, checkpoints every
``--checkpoint-interval`` steps and at the end, and writes ``summary.json`` when done.
Re-running the same command skips finished runs and resumes unfinished ones (a larger
``--steps`` extends finished ones); the parent then merges every run on disk into
``<out>/evaluations.csv`` and ``<out>/summary.csv``, prints the final scores and draws
``<out>/learning_<task>.png``. One row of the comparison::

    python -m bench.learning --tasks Hopper-v5 --seeds 1 --libs sb3

Settings, the same for both libraries (sb3 names in brackets):

==================  ==================================================================
networks            actor and N critics ``--cells`` (2x256), ReLU; M = 25 atoms
N                   ``--n-critics`` (2) [``policy_kwargs.n_critics``]
d                   Table 6 per task (each paper recipe in recipes/): Hopper 5,
                    HalfCheetah 0, Walker2d 2 [``top_quantiles_to_drop_per_net``]
batch               256; replay capacity = ``--steps``, uniform, with replacement
Adam                3e-4 for actor, critics and temperature
gamma, tau          0.99, 0.005 (Polyak every update)
temperature         alpha 1.0 at start [``ent_coef="auto_1.0"``], target entropy -dim(A)
random steps        ``--random-steps`` (10000, rl-zoo's ``learning_starts``) uniform actions
updates             one env step then one gradient update per iteration, the first update
                    after env step ``max(random_steps, 256)`` [``train_freq=1``,
                    ``gradient_steps=1``]
time limits         truncation bootstraps, termination does not
==================  ==================================================================

sb3's ``learning_starts`` means both "random actions while ``num_timesteps <
learning_starts``" and "train once ``num_timesteps > learning_starts``"; :class:`AlignedTQC`
splits it so that both libraries take exactly ``random_steps`` random actions and make
their ``k``-th update from the same ``max(random_steps, 256) + k - 1`` stored transitions.
sb3's evaluation and checkpoints happen between ``learn`` calls. ``tqc_rl_bf16`` is tqc_rl
with ``networks.critic_hidden_dtype=bfloat16``, ``tqc_rl_e4`` tqc_rl with four envs per
agent (``env.num_envs=4``: four env steps and four updates per iteration, the same
updates per env step; ``--eval-interval``, ``--checkpoint-interval`` and ``--steps``
multiples of 4).

The sample-efficient comparison (docs/results.md) adds libraries that keep their own
settings; of the table above only ``--steps`` (and the replay capacity), the evaluation,
the checkpoints, ``--threads``, ``--device`` and ``--no-compile`` apply to them:
``tqc_rl_fast`` and ``tqc_rl_crossq`` train the task's ``<task>_fast`` or
``<task>_crossq`` recipe (recipes/_fast.py; Hopper, Walker2d, HalfCheetah), ``sb3_crossq``
is sb3-contrib's ``CrossQ`` at its defaults (2x1024 critics, 2x256 actor, 100 random
steps, policy delay 3) and ``sb3_crossq_256`` the same with 2x256 critics. Every run's
``gradient_updates`` and ``updates_per_cpu_s`` are in its summary.

Remaining differences:

* sb3 updates after storing a step's transition, before the next action; tqc_rl queues the
  update after choosing the next action (so that a GPU update overlaps the env step), so
  its policy acts, and is evaluated, one update behind sb3's. (The runs in docs/results.md
  were made at commit 9dd2863, before this change, when tqc_rl updated as sb3 does.)
* sb3 steps its three Adam optimisers one after the other in one update (temperature,
  critics, then the actor against the just-updated critics); tqc_rl computes all three
  losses from the same parameters and steps one fused Adam.
* tanh log-probability: sb3 subtracts ``log(1 - tanh(u)^2 + 1e-6)``, tqc_rl the exact
  ``2 (log 2 - u - softplus(-2u))``. Both clamp the log-std to [-20, 2].
* sb3 stores actions rescaled to [-1, 1] and rescales them to the env's bounds; the three
  paper tasks have bounds [-1, 1], so both act in the same space here.
* tqc_rl runs its update through ``torch.compile`` (its paper recipes' default; off with
  ``--no-compile``), sb3 eagerly.
* Resuming: tqc_rl continues bit for bit; sb3 reloads model, optimisers and replay buffer
  and continues with a fresh episode and re-seeded generators (not bit-exact). A run
  interrupted by SIGINT/SIGTERM checkpoints first; a killed one loses what came after its
  last checkpoint, and the evaluation rows beyond that step are dropped on resume.

Throughput, in each ``summary.json`` and ``summary.csv``: ``wall_time_s`` is the training
loop's wall time (evaluation and checkpoints included, process start-up excluded),
``env_steps_per_s`` = env steps / wall time, ``env_steps_per_s_excl_eval`` leaves out the
evaluation episodes' wall time, ``env_steps_per_cpu_s`` divides by the process's CPU time
(all threads, start-up and compilation included), which stays fair when more processes
than cores share the machine. CPU time can undercount the part between an interruption
and the evaluation before it.

    python -m bench.learning [--tasks Hopper-v5,Walker2d-v5,HalfCheetah-v5] [--seeds 0-2]
        [--libs tqc_rl,sb3] [--steps 50000] [--eval-interval 2500] [--eval-episodes 5]
        [--random-steps 10000] [--n-critics 2] [--cells 256,256] [--out ~/runs/learning]
        [--workers N] [--threads 1] [--checkpoint-interval 10000] [--device cpu]
        [--no-compile] [--plot-only]

``--workers`` defaults to every run of the plan at once; with more processes than cores
compare ``env_steps_per_cpu_s`` rather than the wall-clock rates.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqc_rl.recipes._studies import STUDY_ENVIRONMENTS

from tqc_rl.train.config import apply_overrides, parse_seeds
from tqc_rl.train.evaluate import EVAL_SEED_OFFSET
from tqc_rl.train.plotting import read_evaluations
from tqc_rl.train.recipes import RECIPES, get_recipe
from tqc_rl.train.rundir import CHECKPOINT_FILE, EVALUATIONS_FILE, METRICS_DIR, SUMMARY_FILE

# the tqc_rl variants: lib -> its overrides on top of the comparison's settings
TQC_RL_VARIANTS = {
    "tqc_rl": [],
    "tqc_rl_bf16": ["networks.critic_hidden_dtype=bfloat16"],
    "tqc_rl_e4": ["env.num_envs=4"],
}
# the sample-efficient tqc_rl runs: lib -> the suffix of their recipe (hopper_fast, ...)
RECIPE_LIBS = {"tqc_rl_fast": "_fast", "tqc_rl_crossq": "_crossq"}
# sb3-contrib's CrossQ: lib -> its policy_kwargs (sb3_crossq: its defaults, 2x1024 critics)
SB3_CROSSQ = {
    "sb3_crossq": {},
    "sb3_crossq_256": {"net_arch": {"pi": [256, 256], "qf": [256, 256]}},
}
SB3_LIBS = ("sb3", *SB3_CROSSQ)
LIBS = ("tqc_rl", "sb3", "tqc_rl_bf16", "tqc_rl_e4", *RECIPE_LIBS, *SB3_CROSSQ)
# Table 6: env id -> (tqc_rl recipe, dropped atoms per critic d)
TASKS = {
    config.env.id: (name, config.loss.top_quantiles_to_drop_per_net)
    for name in STUDY_ENVIRONMENTS
    for config in get_recipe(name).build()
}
DEFAULT_TASKS = "Hopper-v5,Walker2d-v5,HalfCheetah-v5"
SETTINGS_FILE = "bench.json"
TIMING_FILE = "timing.csv"  # one row per evaluation: eval wall seconds, process CPU so far
LOG_FILE = "log.txt"
SB3_CHECKPOINTS = "checkpoints"
CRASH_EXIT_CODE = 3


@dataclasses.dataclass(frozen=True)
class Settings:
    """What every run of a plan shares; all but the last group must match on resume."""

    eval_interval: int = 2500
    eval_episodes: int = 5
    random_steps: int = 10_000
    n_critics: int = 2
    cells: tuple[int, ...] = (256, 256)
    n_quantiles: int = 25
    batch_size: int = 256
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    final_window: int = 5
    # free to change between invocations:
    steps: int = 50_000
    checkpoint_interval: int = 10_000
    threads: int = 1
    device: str = "cpu"
    compile: bool = True

    RESUMABLE = ("steps", "checkpoint_interval", "threads", "device", "compile")

    @property
    def learning_starts(self) -> int:
        """The first update follows this env step (tqc_rl's ``TrainConfig.learning_starts``)."""
        return max(self.random_steps, self.batch_size)

    def fixed(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        return {key: value for key, value in data.items() if key not in self.RESUMABLE}

    def cli(self) -> list[str]:
        """The command-line options that rebuild these settings."""
        return [
            f"--steps={self.steps}",
            f"--eval-interval={self.eval_interval}",
            f"--eval-episodes={self.eval_episodes}",
            f"--random-steps={self.random_steps}",
            f"--n-critics={self.n_critics}",
            f"--cells={','.join(map(str, self.cells))}",
            f"--checkpoint-interval={self.checkpoint_interval}",
            f"--threads={self.threads}",
            f"--device={self.device}",
            *([] if self.compile else ["--no-compile"]),
        ]


def run_dir_of(out: Path, lib: str, task: str, seed: int) -> Path:
    return out / lib / task / f"seed{seed}"


def _write_atomic(path: Path, text: str) -> None:
    temporary = path.with_name(path.name + ".tmp")
    temporary.write_text(text)
    os.replace(temporary, path)


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def is_finished(run_dir: Path, steps: int) -> bool:
    summary = _read_json(run_dir / SUMMARY_FILE)
    return bool(summary) and "lib" in summary and summary["env_steps"] >= steps


def settings_mismatch(run_dir: Path, settings: Settings) -> str | None:
    """Why ``run_dir`` was started with other settings than ``settings`` (None: it was not)."""
    saved = _read_json(run_dir / SETTINGS_FILE)
    if saved is None:
        return None
    wanted = json.loads(json.dumps(settings.fixed()))
    differ = [f"{key}={saved.get(key)!r} (now {value!r})" for key, value in wanted.items()
              if saved.get(key) != value]  # fmt: skip
    return f"{run_dir} was started with {', '.join(differ)}" if differ else None


# --------------------------------------------------------------------------- timing
class Timing:
    """``timing.csv``: per evaluation, its wall seconds and the run's CPU seconds so far.

    Rows stay aligned with ``evaluations.csv``: ``record(n, ...)`` keeps the first ``n``
    rows (the evaluations before this one, i.e. those of the checkpoint after a resume).
    CPU time is this process's since construction plus ``cpu_base``, which defaults to
    the CPU time of the last row kept at the first ``record``.
    """

    def __init__(self, run_dir: Path, cpu_base: float | None = None) -> None:
        self.path = run_dir / TIMING_FILE
        self.cpu_base = cpu_base
        self.started = time.process_time()

    def cpu_time(self) -> float:
        return (self.cpu_base or 0.0) + time.process_time() - self.started

    def record(self, evaluations_before: int, eval_seconds: float) -> None:
        rows = read_timing(self.path.parent)[:evaluations_before]
        if self.cpu_base is None:
            self.cpu_base = rows[-1][1] if rows else 0.0
        rows.append((eval_seconds, self.cpu_time()))
        _write_atomic(self.path, "".join(f"{e!r},{c!r}\n" for e, c in rows))


def read_timing(run_dir: Path) -> list[tuple[float, float]]:
    path = run_dir / TIMING_FILE
    if not path.is_file():
        return []
    return [tuple(map(float, line.split(","))) for line in path.read_text().splitlines()]


def write_summary(run_dir: Path, lib: str, task: str, seed: int, settings: Settings,
                  env_steps: int, updates: int, wall_time: float) -> None:  # fmt: skip
    """Add the comparison's fields to ``summary.json`` (tqc_rl's own keys are kept);
    ``updates``: the gradient updates of the run."""
    evaluations = read_evaluations(run_dir)
    timing = read_timing(run_dir)[: len(evaluations)]
    eval_time = math.fsum(seconds for seconds, _ in timing)
    cpu_time = timing[-1][1] if timing else None
    window = evaluations[-settings.final_window :, 1]
    summary = _read_json(run_dir / SUMMARY_FILE) or {}
    summary.update(
        lib=lib,
        task=task,
        seed=seed,
        env_steps=env_steps,
        gradient_updates=updates,
        evaluations=len(evaluations),
        final_score=float(window.mean()) if len(window) else None,
        wall_time_s=wall_time,
        eval_time_s=eval_time,
        cpu_time_s=cpu_time,
        env_steps_per_s=env_steps / wall_time,
        env_steps_per_s_excl_eval=env_steps / max(wall_time - eval_time, 1e-9),
        env_steps_per_cpu_s=env_steps / cpu_time if cpu_time else None,
        updates_per_cpu_s=updates / cpu_time if cpu_time else None,
        settings=dataclasses.asdict(settings),
    )
    _write_atomic(run_dir / SUMMARY_FILE, json.dumps(summary, indent=2) + "\n")


def _fresh_start(run_dir: Path) -> None:
    """Remove what an earlier attempt without a checkpoint left (log and settings stay)."""
    for name in (EVALUATIONS_FILE, TIMING_FILE, SUMMARY_FILE):
        (run_dir / name).unlink(missing_ok=True)
    for name in (METRICS_DIR, SB3_CHECKPOINTS):
        shutil.rmtree(run_dir / name, ignore_errors=True)


def _crash(step: int, crash_after: int | None) -> None:
    """Test hook: die like a killed process (no checkpoint, no clean-up) after ``step``."""
    if crash_after is not None and step >= crash_after:
        print(f"crash after env step {step} (--crash-after)", flush=True)
        os._exit(CRASH_EXIT_CODE)


# --------------------------------------------------------------------------- tqc_rl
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


# --------------------------------------------------------------------------- sb3
def _aligned_tqc_class() -> type:
    from sb3_contrib import TQC

    class AlignedTQC(TQC):
        """sb3-contrib's TQC with tqc_rl's warm-up: ``random_steps`` random actions, and
        updates once ``max(random_steps, batch)`` transitions are in (pass
        ``learning_starts`` = that minus one: sb3 trains when ``num_timesteps >
        learning_starts``)."""

        random_steps = 0

        def _sample_action(self, learning_starts: int, *args: Any, **kwargs: Any) -> Any:
            return super()._sample_action(self.random_steps, *args, **kwargs)

    return AlignedTQC


def sb3_class(lib: str) -> type:
    """The sb3-contrib algorithm a run of ``lib`` (one of :data:`SB3_LIBS`) trains."""
    if lib == "sb3":
        return _aligned_tqc_class()
    from sb3_contrib import CrossQ

    return CrossQ


def make_sb3_crossq(lib: str, seed: int, settings: Settings, env: Any) -> Any:
    """sb3-contrib's ``CrossQ`` at its defaults but ``SB3_CROSSQ[lib]``'s policy_kwargs (the
    replay holds the whole run)."""
    return sb3_class(lib)("MlpPolicy", env, buffer_size=settings.steps, seed=seed,
                          device=settings.device, policy_kwargs=SB3_CROSSQ[lib])  # fmt: skip


def make_sb3(task: str, seed: int, settings: Settings, env: Any) -> Any:
    model = _aligned_tqc_class()(
        "MlpPolicy",
        env,
        learning_rate=settings.lr,
        buffer_size=settings.steps,
        learning_starts=settings.learning_starts - 1,
        batch_size=settings.batch_size,
        tau=settings.tau,
        gamma=settings.gamma,
        train_freq=1,
        gradient_steps=1,
        ent_coef="auto_1.0",
        target_entropy="auto",
        top_quantiles_to_drop_per_net=TASKS[task][1],
        policy_kwargs={
            "n_critics": settings.n_critics,
            "n_quantiles": settings.n_quantiles,
            "net_arch": {"pi": list(settings.cells), "qf": list(settings.cells)},
        },
        device=settings.device,
        seed=seed,
    )
    model.random_steps = settings.random_steps
    return model


def sb3_episodes(
    model: Any,
    env: Any,
    episodes: int,
    seed: int | None,
    prepare: Callable[[Any], Any] | None = None,
) -> list[tuple[float, dict[str, Any]]]:
    """``episodes`` whole deterministic episodes of ``model`` on the gymnasium ``env``, the
    first reset with ``seed``: each one's return and last step's info. ``prepare`` maps an
    observation to the policy's input (default: as it is)."""
    results = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed if episode == 0 else None)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs if prepare is None else prepare(obs), deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            done = terminated or truncated
        results.append((total, info))
    return results


def evaluate_sb3(model: Any, env: Any, episodes: int, seed: int | None) -> tuple[float, float]:
    """Mean and std (population) of ``episodes`` whole deterministic episodes."""
    returns = [total for total, _ in sb3_episodes(model, env, episodes, seed)]
    return float(np.mean(returns)), float(np.std(returns))


class _Stop(Exception):
    """Raised at the start of an sb3 rollout after SIGINT/SIGTERM: a consistent point."""


def _next_multiple(step: int, interval: int) -> int:
    return (step // interval + 1) * interval


def _latest_sb3_checkpoint(run_dir: Path) -> Path | None:
    folder = run_dir / SB3_CHECKPOINTS
    found = [p for p in folder.glob("step*") if p.is_dir() and p.name[4:].isdigit()]
    return max(found, key=lambda p: int(p.name[4:]), default=None)


def _save_sb3_checkpoint(run_dir: Path, model: Any, state: dict[str, Any]) -> None:
    """Model, optimisers, replay buffer and loop state into ``checkpoints/step<k>``.

    Written under a temporary name and renamed into place, so a checkpoint is complete
    or absent; older ones are removed afterwards.
    """
    folder = run_dir / SB3_CHECKPOINTS
    final, temporary = folder / f"step{state['step']}", folder / f"step{state['step']}.tmp"
    shutil.rmtree(temporary, ignore_errors=True)
    temporary.mkdir(parents=True)
    model.save(temporary / "model.zip")
    model.save_replay_buffer(temporary / "replay_buffer.pkl")
    (temporary / "state.json").write_text(json.dumps(state))
    shutil.rmtree(final, ignore_errors=True)
    os.replace(temporary, final)
    for old in folder.iterdir():
        if old != final:
            shutil.rmtree(old, ignore_errors=True)


def run_sb3(run_dir: Path, lib: str, task: str, seed: int, settings: Settings,
            crash_after: int | None) -> int:  # fmt: skip
    """Train (or resume) sb3-contrib's TQC (``lib`` sb3) or CrossQ (sb3_crossq)."""
    import gymnasium
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(settings.threads)
    env, eval_env = gymnasium.make(task), gymnasium.make(task)
    checkpoint = _latest_sb3_checkpoint(run_dir)
    if checkpoint is None:
        _fresh_start(run_dir)
        model = (make_sb3(task, seed, settings, env) if lib == "sb3"
                 else make_sb3_crossq(lib, seed, settings, env))  # fmt: skip
        state = {"step": 0, "evaluations": [], "wall_time": 0.0, "cpu_time": 0.0}
    else:
        state = json.loads((checkpoint / "state.json").read_text())
        model = sb3_class(lib).load(checkpoint / "model.zip", env=env, device=settings.device)
        model.load_replay_buffer(checkpoint / "replay_buffer.pkl")
        model.set_random_seed(seed + state["step"])
        model._last_obs = None  # learn() starts a fresh episode
        if state["evaluations"]:
            eval_env.unwrapped.np_random.bit_generator.state = state["eval_env_rng"]
        print(f"resumed from {checkpoint} (env step {state['step']})", flush=True)
    evaluations = [tuple(row) for row in state["evaluations"]]
    rows = "".join(f"{s},{m!r},{d!r}\n" for s, m, d in evaluations)
    _write_atomic(run_dir / EVALUATIONS_FILE, rows)  # drops rows past the checkpoint
    timing = Timing(run_dir, cpu_base=state["cpu_time"])
    stop: list[int] = []

    class StopOnSignal(BaseCallback):
        def _on_rollout_start(self) -> None:
            if stop:
                raise _Stop

        def _on_step(self) -> bool:
            return True

    previous = {signum: signal.signal(signum, lambda signum, frame: stop.append(signum))
                for signum in (signal.SIGINT, signal.SIGTERM)}  # fmt: skip
    callback = StopOnSignal()
    started, wall_base = time.perf_counter(), state["wall_time"]

    def checkpoint_now() -> None:
        _save_sb3_checkpoint(run_dir, model, {
            "step": model.num_timesteps,
            "evaluations": evaluations,
            "wall_time": wall_base + time.perf_counter() - started,
            "cpu_time": timing.cpu_time(),
            "eval_env_rng": eval_env.unwrapped.np_random.bit_generator.state,
        })  # fmt: skip

    try:
        while model.num_timesteps < settings.steps:
            step = model.num_timesteps
            until = min(
                settings.steps,
                _next_multiple(step, settings.eval_interval),
                _next_multiple(step, settings.checkpoint_interval),
            )
            try:
                model.learn(until - step, callback=callback, reset_num_timesteps=False)
            except _Stop:
                checkpoint_now()
                print(f"sb3 run interrupted at env step {model.num_timesteps}", flush=True)
                return 128 + stop[0]
            step = model.num_timesteps
            if step % settings.eval_interval == 0:
                began = time.perf_counter()
                first = None if evaluations else seed + EVAL_SEED_OFFSET  # then the env's RNG
                mean, std = evaluate_sb3(model, eval_env, settings.eval_episodes, first)
                evaluations.append((step, mean, std))
                with open(run_dir / EVALUATIONS_FILE, "a") as file:
                    file.write(f"{step},{mean!r},{std!r}\n")
                timing.record(len(evaluations) - 1, time.perf_counter() - began)
                _crash(step, crash_after)
            if step % settings.checkpoint_interval == 0 or step >= settings.steps:
                checkpoint_now()
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    wall_time = wall_base + time.perf_counter() - started
    write_summary(run_dir, lib, task, seed, settings, model.num_timesteps, model._n_updates,
                  wall_time)  # fmt: skip
    return 0


def prepare_run(out: Path, lib: str, task: str, seed: int, settings: Any,
                steps: int) -> tuple[Path, int | None]:  # fmt: skip
    """The run's directory, with ``settings`` recorded in it, and ``None``; or, for a run
    finished (``steps``) or started with other settings, the exit code to return."""
    run_dir = run_dir_of(out, lib, task, seed)
    if is_finished(run_dir, steps):
        print(f"skip {lib} {task} seed{seed}: finished", flush=True)
        return run_dir, 0
    mismatch = settings_mismatch(run_dir, settings)
    if mismatch:
        print(mismatch, flush=True)
        return run_dir, 2
    run_dir.mkdir(parents=True, exist_ok=True)
    _write_atomic(run_dir / SETTINGS_FILE, json.dumps(settings.fixed(), indent=2) + "\n")
    return run_dir, None


def run_one(lib: str, task: str, seed: int, settings: Settings, out: Path,
            crash_after: int | None = None) -> int:  # fmt: skip
    """Train (or resume, or finish) one run in this process; return an exit code."""
    run_dir, code = prepare_run(out, lib, task, seed, settings, settings.steps)
    if code is not None:
        return code
    if lib in SB3_LIBS:
        return run_sb3(run_dir, lib, task, seed, settings, crash_after)
    return run_tqc_rl(run_dir, lib, task, seed, settings, crash_after)


# --------------------------------------------------------------------------- parent
def launch(plan: Sequence[tuple[str, str, int]], settings: Any, out: Path, workers: int,
           crash_after: int | None = None, module: str = "bench.learning",
           ) -> dict[tuple[str, str, int], int]:  # fmt: skip
    """Run each ``(lib, task, seed)`` as a subprocess ``python -m <module> --one lib task
    seed --out=<out> <settings.cli()>``, ``workers`` at once, ``settings.threads`` threads
    each; their exit codes."""
    root = str(Path(__file__).resolve().parents[1])
    threads = str(settings.threads)
    path = os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])
    environment = {**os.environ, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
    environment["PYTHONPATH"] = path
    extra = [] if crash_after is None else [f"--crash-after={crash_after}"]
    pending, running, codes = list(plan), {}, {}
    try:
        while pending or running:
            while pending and len(running) < workers:
                key = pending.pop(0)
                run_dir = run_dir_of(out, *key)
                run_dir.mkdir(parents=True, exist_ok=True)
                log = open(run_dir / LOG_FILE, "a")
                command = [sys.executable, "-m", module, "--one", *map(str, key),
                           f"--out={out}", *settings.cli(), *extra]  # fmt: skip
                log.write(f"$ {' '.join(command)}\n")
                log.flush()
                process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                           env=environment, cwd=root)  # fmt: skip
                running[key] = (process, log, time.perf_counter())
                print(f"start {key[0]} {key[1]} seed{key[2]} (log: {run_dir / LOG_FILE})",
                      flush=True)  # fmt: skip
            for key, (process, log, began) in list(running.items()):
                if process.poll() is not None:
                    log.close()
                    codes[key] = process.returncode
                    del running[key]
                    state = "done" if process.returncode == 0 else f"FAILED ({process.returncode})"
                    print(f"{state} {key[0]} {key[1]} seed{key[2]} after "
                          f"{time.perf_counter() - began:.0f} s", flush=True)  # fmt: skip
            time.sleep(0.2)
    except KeyboardInterrupt:
        print("interrupted: waiting for the runs to checkpoint", flush=True)
        for process, log, _ in running.values():
            process.wait()
            log.close()
        raise
    return codes


def found_runs(out: Path, libs: Sequence[str]) -> Iterator[tuple[Path, str, str, int]]:
    """``(run_dir, lib, task, seed)`` of every run directory of ``libs`` under ``out``."""
    for run_dir in sorted(out.glob("*/*/seed*")):
        lib, task, seed = run_dir.parent.parent.name, run_dir.parent.name, run_dir.name[4:]
        if lib in libs and seed.isdigit() and run_dir.is_dir():
            yield run_dir, lib, task, int(seed)


def collect(out: Path) -> tuple[list[list[Any]], list[dict[str, Any]]]:
    """Every evaluation row and one summary row per run directory found under ``out``."""
    evaluation_rows, summaries = [], []
    for run_dir, lib, task, seed in found_runs(out, LIBS):
        evaluations = read_evaluations(run_dir)
        evaluation_rows += [[lib, task, seed, int(s), m, d] for s, m, d in evaluations]
        summary = _read_json(run_dir / SUMMARY_FILE) or {}
        finished = "lib" in summary
        fixed = _read_json(run_dir / SETTINGS_FILE) or {}
        window = evaluations[-fixed.get("final_window", Settings.final_window) :, 1]
        summaries.append({
            "lib": lib, "task": task, "seed": seed,
            "status": "finished" if finished else "partial",
            "last_step": int(evaluations[-1, 0]) if len(evaluations) else 0,
            "evaluations": len(evaluations),
            "final_score": summary.get("final_score") if finished else
            (float(window.mean()) if len(window) else None),
            **{key: summary.get(key) if finished else None for key in SUMMARY_NUMBERS},
        })  # fmt: skip
    return evaluation_rows, summaries


SUMMARY_NUMBERS = ("env_steps", "gradient_updates", "wall_time_s", "eval_time_s", "cpu_time_s",
                   "env_steps_per_s", "env_steps_per_s_excl_eval", "env_steps_per_cpu_s",
                   "updates_per_cpu_s")  # fmt: skip
SUMMARY_COLUMNS = ("lib", "task", "seed", "status", "last_step", "evaluations", "final_score",
                   *SUMMARY_NUMBERS)  # fmt: skip


def _mean_std(values: Sequence[float | None]) -> str:
    values = [value for value in values if value is not None]
    if not values:
        return "-"
    return f"{np.mean(values):.1f} +- {np.std(values):.1f}"


def write_merged(out: Path, evaluation_columns: Sequence[str], evaluation_rows: list[list[Any]],
                 summary_columns: Sequence[str], summaries: list[dict[str, Any]],
                 ) -> dict[tuple[str, str], list[dict[str, Any]]]:  # fmt: skip
    """Write ``<out>/evaluations.csv`` and ``<out>/summary.csv``; the summaries grouped by
    ``(task, lib)``."""
    with open(out / "evaluations.csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(evaluation_columns)
        writer.writerows(evaluation_rows)
    with open(out / "summary.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, summary_columns)
        writer.writeheader()
        writer.writerows(summaries)
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in summaries:
        groups.setdefault((row["task"], row["lib"]), []).append(row)
    return groups


def report(out: Path) -> int:
    """Merge the runs under ``out`` into the CSVs, print the table, draw the figures."""
    evaluation_rows, summaries = collect(out)
    if not summaries:
        print(f"no runs under {out}")
        return 1
    evaluation_columns = ["lib", "task", "seed", "step", "return_mean", "return_std"]
    groups = write_merged(out, evaluation_columns, evaluation_rows, SUMMARY_COLUMNS, summaries)
    print(f"{'task':<15} {'lib':<14} {'seeds':>9} {'last step':>10} {'final score':>18} "
          f"{'steps/s':>8} {'excl eval':>9} {'per CPU s':>9} {'updates/CPU s':>13}")  # fmt: skip
    for (task, lib), rows in sorted(groups.items()):
        finished = sum(row["status"] == "finished" for row in rows)
        last = min(row["last_step"] for row in rows)
        rates = [_mean_std([row[key] for row in rows]).split(" +-")[0]
                 for key in ("env_steps_per_s", "env_steps_per_s_excl_eval",
                             "env_steps_per_cpu_s", "updates_per_cpu_s")]  # fmt: skip
        print(f"{task:<15} {lib:<14} {f'{finished}/{len(rows)} done':>9} {last:>10} "
              f"{_mean_std([row['final_score'] for row in rows]):>18} "
              f"{rates[0]:>8} {rates[1]:>9} {rates[2]:>9} {rates[3]:>13}")  # fmt: skip
    for task in sorted({row["task"] for row in summaries}):
        plot_task(out, task, [row for row in evaluation_rows if row[1] == task])
    return 0


def draw_mean_std(axes: Any, lib: str, runs: dict[int, list[tuple[int, float]]]) -> None:
    """One line on ``axes``: mean +- std over the seeds of ``runs`` (seed -> (step, value)
    pairs), cut to the evaluations every seed has reached; nothing for no runs."""
    if not runs:
        return
    length = min(len(run) for run in runs.values())
    steps = [step for step, _ in next(iter(runs.values()))[:length]]
    values = np.array([[value for _, value in run[:length]] for run in runs.values()])
    mean, std = values.mean(0), values.std(0)
    label = f"{lib} ({len(runs)} seed{'s' * (len(runs) > 1)}, to step {steps[-1]})"
    (line,) = axes.plot(steps, mean, label=label)
    axes.fill_between(steps, mean - std, mean + std, alpha=0.2, color=line.get_color())


def plot_task(out: Path, task: str, rows: list[list[Any]]) -> None:
    """``learning_<task>.png``: mean +- std over seeds per library, cut to common steps."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    figure = Figure(figsize=(7, 4.5))
    axes = figure.subplots()
    for lib in LIBS:
        runs: dict[int, list[tuple[int, float]]] = {}
        for row_lib, _, seed, step, mean, _ in rows:
            if row_lib == lib:
                runs.setdefault(seed, []).append((step, mean))
        draw_mean_std(axes, lib, runs)
    axes.set_title(f"{task}: mean +- std over seeds")
    axes.set_xlabel("environment steps")
    axes.set_ylabel("evaluation return (deterministic policy)")
    axes.grid(alpha=0.3)
    axes.legend()
    figure.tight_layout()
    figure.savefig(out / f"learning_{task}.png", dpi=120)


# --------------------------------------------------------------------------- CLI
class _Parser(argparse.ArgumentParser):
    """A bench's parser (``prog="python -m bench.<name>"``): bad input is one line naming
    ``bench.<name>``, exit code 2."""

    def error(self, message: str) -> None:
        self.exit(2, f"{self.prog.removeprefix('python -m ')}: error: {message}\n")


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def _cells(text: str) -> tuple[int, ...]:
    try:
        cells = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected widths like 256,256, got {text!r}") from None
    if not cells or min(cells) < 1:
        raise argparse.ArgumentTypeError(f"expected positive widths like 256,256, got {text!r}")
    return cells


def _choices(known: Sequence[str], what: str):  # noqa: ANN202
    def parse(text: str) -> list[str]:
        items = [item.strip() for item in text.split(",") if item.strip()]
        unknown = [item for item in items if item not in known]
        if unknown or not items:
            named = ", ".join(unknown) if unknown else repr(text)
            raise argparse.ArgumentTypeError(f"unknown {what} {named}; known: {', '.join(known)}")
        return list(dict.fromkeys(items))

    return parse


def _seeds(text: str) -> list[int]:
    try:
        return parse_seeds(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_plan_arguments(parser: argparse.ArgumentParser, tasks: Sequence[str],
                       default_tasks: str, libs: Sequence[str], default: Any, out_name: str,
                       seeds: Callable[[str], list[int]] = _seeds,
                       seeds_help: str = "e.g. 0-2 or 0,3 (default 0-2)",
                       steps_help: str | None = None) -> Callable[..., Any]:  # fmt: skip
    """The options every comparison plan has (``default``: its settings' defaults); the
    parser's ``add_argument`` for the rest."""
    add = parser.add_argument
    add("--tasks", type=_choices(list(tasks), "task"), default=default_tasks.split(","))
    add("--seeds", type=seeds, default=[0, 1, 2], help=seeds_help)
    add("--libs", type=_choices(libs, "lib"), default=["tqc_rl", "sb3"])
    add("--steps", type=_positive, default=default.steps, help=steps_help)
    add("--eval-interval", type=_positive, default=default.eval_interval)
    add("--eval-episodes", type=_positive, default=default.eval_episodes)
    add("--checkpoint-interval", type=_positive, default=default.checkpoint_interval)
    add("--out", type=Path, default=Path.home() / "runs" / out_name)
    add("--workers", type=_positive, default=None, help="runs at once (default: all)")
    add("--threads", type=_positive, default=default.threads, help="torch threads per run")
    add("--plot-only", action="store_true", help="merge, tabulate and plot what is on disk")
    add("--one", nargs=3, metavar=("LIB", "TASK", "SEED"), help=argparse.SUPPRESS)
    return add


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m bench.learning", description=__doc__.splitlines()[0])
    default = Settings()
    add = add_plan_arguments(parser, list(TASKS), DEFAULT_TASKS, LIBS, default, "learning")
    add("--random-steps", type=int, default=default.random_steps)
    add("--n-critics", type=_positive, default=default.n_critics)
    add("--cells", type=_cells, default=default.cells)
    add("--device", default=default.device)
    add("--no-compile", action="store_true", help="tqc_rl: eager update, no torch.compile")
    add("--crash-after", type=int, default=None, help=argparse.SUPPRESS)  # tests: die there
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.random_steps < 0:
        parser.error(f"--random-steps must be >= 0, got {args.random_steps}")
    for lib in set(args.libs) & set(RECIPE_LIBS):
        missing = [task for task in args.tasks if recipe_of(lib, task) not in RECIPES]
        if missing:
            have = [task for task in TASKS if recipe_of(lib, task) in RECIPES]
            parser.error(f"--libs {lib} has no recipe for {', '.join(missing)}; "
                         f"it runs {', '.join(have)}")  # fmt: skip
    settings = Settings(
        steps=args.steps,
        eval_interval=args.eval_interval,
        eval_episodes=args.eval_episodes,
        random_steps=args.random_steps,
        n_critics=args.n_critics,
        cells=args.cells,
        checkpoint_interval=args.checkpoint_interval,
        threads=args.threads,
        device=args.device,
        compile=not args.no_compile,
    )
    return run_command(
        args,
        settings,
        lambda lib, task, seed, out: run_one(lib, task, seed, settings, out, args.crash_after),
        report,
        lambda task: settings.steps,
    )


def run_command(args: argparse.Namespace, settings: Any,
                run_one: Callable[[str, str, int, Path], int], report: Callable[[Path], int],
                steps_of: Callable[[str], int], module: str = "bench.learning") -> int:  # fmt: skip
    """What ``main`` does once ``settings`` are parsed: one run (``--one``), the report
    (``--plot-only``) or the plan (:func:`run_plan`)."""
    out = args.out.expanduser().resolve()
    if args.one:
        lib, task, seed = args.one
        return run_one(lib, task, int(seed), out)
    if args.plot_only:
        return report(out)
    return run_plan(args, settings, out, steps_of, report, module)


def run_plan(args: argparse.Namespace, settings: Any, out: Path, steps_of: Callable[[str], int],
             report: Callable[[Path], int], module: str = "bench.learning") -> int:  # fmt: skip
    """Launch every run of ``args.tasks`` x ``args.seeds`` x ``args.libs`` that is not
    finished (``steps_of(task)`` steps) and was not started with other settings, then
    ``report``; 1 where a run failed or was refused, else 0."""
    plan, failed = [], 0
    for task in args.tasks:
        for seed in args.seeds:
            for lib in args.libs:
                run_dir = run_dir_of(out, lib, task, seed)
                mismatch = settings_mismatch(run_dir, settings)
                if is_finished(run_dir, steps_of(task)):
                    print(f"skip {lib} {task} seed{seed}: finished")
                elif mismatch:
                    print(f"error: {mismatch}; use another --out")
                    failed += 1
                else:
                    plan.append((lib, task, seed))
    crash_after = getattr(args, "crash_after", None)
    workers = args.workers or max(len(plan), 1)
    codes = launch(plan, settings, out, workers, crash_after, module)
    failed += sum(code != 0 for code in codes.values())
    out.mkdir(parents=True, exist_ok=True)
    report(out)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

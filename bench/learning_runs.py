"""What bench.learning's runs share: the libraries and tasks of the comparison, the
settings of a plan (:class:`Settings`) and the files of a run directory (the settings
recorded in it, ``timing.csv``, the comparison's ``summary.json`` fields)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time
from pathlib import Path
from typing import Any

from tqc_rl.recipes._studies import STUDY_ENVIRONMENTS

from tqc_rl.train.plotting import read_evaluations
from tqc_rl.train.recipes import get_recipe
from tqc_rl.train.rundir import EVALUATIONS_FILE, METRICS_DIR, SUMMARY_FILE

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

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
import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from bench.learning_report import report
from bench.learning_runs import (
    DEFAULT_TASKS,
    LIBS,
    RECIPE_LIBS,
    SB3_LIBS,
    TASKS,
    Settings,
    is_finished,
    prepare_run,
    run_dir_of,
    settings_mismatch,
)
from bench.learning_sb3 import run_sb3
from bench.learning_tqc_rl import recipe_of, run_tqc_rl
from tqc_rl.train.config import parse_seeds
from tqc_rl.train.recipes import RECIPES

LOG_FILE = "log.txt"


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

"""What the sample-efficient comparison's runs cost: each method's gradient update at its
own sizes, and the update time of one run of ``--steps`` env steps.

The contenders are what ``python -m bench.learning --libs <lib>`` trains on Hopper-v5
(obs 11, act 3), built the same way (bench/learning.py):

==================  ==============================================================
``tqc_rl``          today's TQC: the learning comparison's 2x256 actor and critics, N = 2,
                    UTD 1, 10 000 random steps
``tqc_rl_fast``     the ``hopper_fast`` recipe: DroQ's critics, UTD 10, 5000 random steps
``tqc_rl_crossq``   the ``hopper_crossq`` recipe: 2x1024 batch-renormalised critics, UTD 1
``sb3_crossq``      sb3-contrib's ``CrossQ`` at its defaults (2x1024 critics, 100 random steps)
``sb3_crossq_256``  the same with 2x256 critics
==================  ==============================================================

Each samples its batches from a replay of the same random transitions. Timed:
``--updates`` consecutive updates per round (default 30, so that the delayed actor updates,
every 3rd for the CrossQ ones and every 10th for ``tqc_rl_fast``, come in their share),
the contenders interleaved round by round, medians over rounds, after ``--warmup`` updates
each (tqc_rl's compilation). One torch thread (``--threads``).

Per contender: ms per update; the updates of one run (env steps after the first update
times the UTD); and their hours, the update time alone of such a run (env steps,
evaluation and start-up come on top), and of the comparison's 6 runs per method (3 seeds
x Hopper-v5 and Walker2d-v5, counted at Hopper's cost).

    python -m bench.efficient_cost [--libs tqc_rl,...] [--rounds 3] [--updates 30]
        [--warmup 30] [--steps 100000] [--threads 1] [--no-compile] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torchrl.data import Bounded

from bench.learning import _choices, _Parser, _positive
from bench.learning_runs import SB3_CROSSQ, Settings
from bench.learning_sb3 import make_sb3_crossq
from bench.learning_tqc_rl import tqc_rl_config
from bench.update_speed import (
    ACT_DIM,
    BUFFER,
    OBS_DIM,
    fill_sb3_replay,
    random_transitions,
    torchrl_buffer,
)
from tqc_rl.train.algorithms import EnvSpecs, build_algorithm

LIBS = ("tqc_rl", "tqc_rl_fast", "tqc_rl_crossq", *SB3_CROSSQ)
TASK = "Hopper-v5"
COMPARISON_RUNS = 6  # 3 seeds x 2 tasks per method

# a contender: run(n) applies n updates; and the updates of one run of the given steps
Contender = tuple[Callable[[int], None], int]


def tqc_rl_contender(lib: str, data: dict[str, np.ndarray], steps: int,
                     compile: bool) -> Contender:  # fmt: skip
    """tqc_rl's updater of ``lib``'s config, batches from a replay of ``data``."""
    config = tqc_rl_config(lib, TASK, 0, Settings(steps=steps, compile=compile))
    specs = EnvSpecs(OBS_DIM, Bounded(-1.0, 1.0, (ACT_DIM,)))
    updater = build_algorithm(config, specs).updater
    buffer = torchrl_buffer(data, "cpu", config.replay.batch_size)

    def run(n: int) -> None:
        for _ in range(n):
            updater.step(buffer.sample())

    return run, max(0, steps - config.learning_starts) * config.optim.utd


def sb3_contender(lib: str, data: dict[str, np.ndarray], steps: int) -> Contender:
    """sb3-contrib's CrossQ of ``lib``: ``model.train`` on a replay filled with ``data``."""
    import gymnasium

    model = make_sb3_crossq(lib, 0, Settings(steps=len(data["obs"])), gymnasium.make(TASK))
    fill_sb3_replay(model, data)

    def run(n: int) -> None:
        model.train(gradient_steps=n, batch_size=model.batch_size)

    return run, max(0, steps - model.learning_starts)  # sb3 trains once steps > it


def measure(libs: Sequence[str], *, rounds: int, updates: int, warmup: int, steps: int,
            compile: bool) -> dict[str, dict[str, Any]]:  # fmt: skip
    """Per lib: ``ms_per_update`` (median over rounds), ``per_round_ms`` and the run's
    ``updates_per_run``, ``update_hours_per_run``, ``update_hours_comparison``."""
    data = random_transitions(BUFFER)
    contenders = {lib: sb3_contender(lib, data, steps) if lib in SB3_CROSSQ
                  else tqc_rl_contender(lib, data, steps, compile) for lib in libs}  # fmt: skip
    for run, _ in contenders.values():
        if warmup:
            run(warmup)
    times: dict[str, list[float]] = {lib: [] for lib in libs}
    for _ in range(rounds):
        for lib, (run, _) in contenders.items():
            started = time.perf_counter()
            run(updates)
            times[lib].append((time.perf_counter() - started) / updates * 1e3)
    results = {}
    for lib, (_, per_run) in contenders.items():
        ms = statistics.median(times[lib])
        hours = per_run * ms / 3.6e6
        results[lib] = {
            "ms_per_update": ms,
            "per_round_ms": times[lib],
            "updates_per_run": per_run,
            "update_hours_per_run": hours,
            "update_hours_comparison": COMPARISON_RUNS * hours,
        }
    return results


def _non_negative(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    parser = _Parser(prog="python -m bench.efficient_cost", description=__doc__.splitlines()[0])
    add = parser.add_argument
    add("--libs", type=_choices(LIBS, "lib"), default=list(LIBS))
    add("--rounds", type=_positive, default=3)
    add("--updates", type=_positive, default=30, help="updates per round")
    add("--warmup", type=_non_negative, default=30, help="untimed updates first")
    add("--steps", type=_positive, default=100_000, help="env steps of one run")
    add("--threads", type=_positive, default=1)
    add("--no-compile", action="store_true", help="tqc_rl: eager updates")
    add("--json", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    results = measure(args.libs, rounds=args.rounds, updates=args.updates, warmup=args.warmup,
                      steps=args.steps, compile=not args.no_compile)  # fmt: skip
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(f"{'lib':<15} {'ms/update':>10} {'updates/run':>12} {'h/run':>7} "
          f"{f'h/{COMPARISON_RUNS} runs':>9}   rounds (ms)")  # fmt: skip
    for lib, row in results.items():
        rounds = ", ".join(f"{ms:.1f}" for ms in row["per_round_ms"])
        print(f"{lib:<15} {row['ms_per_update']:>10.1f} {row['updates_per_run']:>12} "
              f"{row['update_hours_per_run']:>7.2f} {row['update_hours_comparison']:>9.1f}   "
              f"{rounds}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())

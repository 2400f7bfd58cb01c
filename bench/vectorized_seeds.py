"""Total env steps/s of S seeds: one vectorized process against S separate processes.

The CPU target: S = 8 seeds with small networks (actor and N = 2 critics of 2x256, or
``--cells``, M = 25, batch 256) on Hopper-v5, one env step and one update per iteration per
seed. Each contender builds its runs, steps them past the start of the updates
(``--warmup`` env steps, updates from step 256), waits at a barrier with the others, then
times ``--steps`` env steps per seed. Contenders:

* ``vectorized``: one process, ``tqc_rl.train.vectorized.VectorizedTrainer`` over the S
  seeds, ``--threads`` torch threads;
* ``vectorized_per_core``: ``--cores`` such processes at once, one thread each, the seeds
  dealt out among them;
* ``processes``: S single-seed processes at once, one torch thread each (the machine's
  cores shared by all);
* ``pairs``: ``--cores`` single-seed processes at once (one per core, one thread each),
  the other way to run S seeds as separate processes; its rate is theirs, the S seeds
  taking S / cores rounds.

Total env steps/s = seeds x steps / (last end - first start). Rounds alternate the
contenders (machine noise hits all alike); each measurement goes to stderr as it ends, the
median over rounds to stdout at the end. Evaluation and checkpoints are off. Not a test.

    python -m bench.vectorized_seeds [--seeds 8] [--steps 200] [--rounds 3] [--compile]
        [--cells 256,256] [--json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import sys
import tempfile
import time
from collections.abc import Sequence

import torch

from tqc_rl.train.config import TrainConfig, apply_overrides
from tqc_rl.train.loop import Trainer
from tqc_rl.train.recipes import get_recipe
from tqc_rl.train.vectorized import VectorizedTrainer

LEARNING_STARTS = 256
SMALL = "256,256"  # the actor's and the N = 2 critics' hidden widths (``--cells``)


def seed_config(seed: int, root: str, total: int, compile: bool,
                cells: str = SMALL) -> TrainConfig:  # fmt: skip
    never = 10**9
    return apply_overrides(
        get_recipe("hopper").build()[0],
        [
            f"networks.actor_cells={cells}",
            f"networks.critic_cells={cells}",
            "networks.n_critics=2",
            f"seed={seed}",
            f"random_steps={LEARNING_STARTS}",
            f"total_steps={total + 1}",  # never reached: no final checkpoint in the timing
            f"eval.interval={never}",
            f"checkpoint.interval={never}",
            "logging.progress_bar=false",
            f"logging.root={root}",
            f"optim.compile={str(compile).lower()}",
        ],
    )


def _worker(seeds: Sequence[int], threads: int, args: argparse.Namespace, barrier, out) -> None:
    """Build the runs of ``seeds`` (vectorized when several), warm up, time ``args.steps``."""
    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as root:
        total = args.warmup + args.steps
        configs = [seed_config(seed, root, total, args.compile, args.cells) for seed in seeds]
        for config in configs:
            config.num_threads = threads
        trainer = VectorizedTrainer(configs) if len(seeds) > 1 else Trainer(configs[0])
        try:
            trainer.run(until=args.warmup)
            barrier.wait()
            start = time.perf_counter()
            trainer.run(until=total)
            out.put((start, time.perf_counter()))
        finally:
            trainer.close()


def measure(groups: Sequence[tuple[Sequence[int], int]], args: argparse.Namespace) -> float:
    """Run every ``(seeds, threads)`` group in its own process at once; total env steps/s."""
    context = mp.get_context("spawn")
    barrier, out = context.Barrier(len(groups)), context.Queue()
    processes = [
        context.Process(target=_worker, args=(seeds, threads, args, barrier, out))
        for seeds, threads in groups
    ]
    for process in processes:
        process.start()
    spans = [out.get() for _ in processes]
    for process in processes:
        process.join()
        if process.exitcode:
            raise RuntimeError(f"a benchmark process failed (exit code {process.exitcode})")
    seeds = sum(len(group) for group, _ in groups)
    return seeds * args.steps / (max(end for _, end in spans) - min(start for start, _ in spans))


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--steps", type=int, default=200, help="timed env steps per seed")
    parser.add_argument("--warmup", type=int, default=300, help="env steps before timing")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2, help="threads of the vectorized run")
    parser.add_argument("--cores", type=int, default=2, help="processes of the pairs contender")
    parser.add_argument("--compile", action="store_true", help="optim.compile=true for all")
    parser.add_argument("--cells", default=SMALL, help="hidden widths, e.g. 64,64 (all)")
    parser.add_argument("--json", action="store_true", help="print one JSON line")
    args = parser.parse_args(argv)
    if args.warmup <= LEARNING_STARTS:
        parser.error(f"--warmup must exceed {LEARNING_STARTS} so that updates are timed")
    seeds = list(range(args.seeds))
    per_core = [seeds[core :: args.cores] for core in range(args.cores)]
    contenders = {
        "vectorized": [(seeds, args.threads)],
        "vectorized_per_core": [(group, 1) for group in per_core],
        "processes": [([seed], 1) for seed in seeds],
        "pairs": [([seed], 1) for seed in seeds[: args.cores]],
    }
    rates: dict[str, list[float]] = {name: [] for name in contenders}
    for round_index in range(args.rounds):
        for name, groups in contenders.items():
            rates[name].append(measure(groups, args))
            # as each finishes, so that a run stopped early still shows what it measured
            print(f"round {round_index + 1} {name}: {rates[name][-1]:.1f} env steps/s",
                  file=sys.stderr, flush=True)  # fmt: skip
    medians = {name: statistics.median(values) for name, values in rates.items()}
    best_separate = max(medians["processes"], medians["pairs"])
    best_vectorized = max(medians["vectorized"], medians["vectorized_per_core"])
    result = {
        "seeds": args.seeds,
        "cells": args.cells,
        "compile": args.compile,
        "env_steps_per_s": medians,
        "rounds": rates,
        "best_vectorized_over_best_separate": best_vectorized / best_separate,
    }
    if args.json:
        print(json.dumps(result))
        return
    for name, value in medians.items():
        per_round = ", ".join(f"{v:.1f}" for v in rates[name])
        print(f"{name:>20}: {value:7.1f} env steps/s (rounds: {per_round})")
    ratio = result["best_vectorized_over_best_separate"]
    print(f"best vectorized / best separate processes: {ratio:.2f}x")


if __name__ == "__main__":
    main()

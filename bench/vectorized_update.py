"""The update alone for S seeds: S single-seed ``Updater.step`` calls against one
``VectorizedUpdater.step``, eager and compiled.

Issue 16's small networks (actor and N = 2 critics of 2x256, M = 25, d = 2, batch 256,
Hopper-v5 dimensions; ``bench.update_speed.make_updater``), random replay batches with the
loss's reparameterisation draws, one torch thread unless ``--threads``. Rounds interleave
the contenders; the median time of one update of all S seeds is printed (ms), and the
ratios to the fastest separate way. Not a test.

    python -m bench.vectorized_update [--seeds 8] [--rounds 7] [--eager-only] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable, Sequence

import torch

from bench.update_speed import ACT_DIM, Sizes, make_updater, random_transitions, torchrl_buffer
from tqc_rl.train.batched_seeds import VectorizedUpdater

SMALL = Sizes(n_critics=2, critic_cells=(256, 256), actor_cells=(256, 256))


def contenders(seeds: int, modes: Sequence[bool]) -> dict[str, Callable[[], object]]:
    """``name -> one update of every seed``, for each compile mode in ``modes``."""
    buffer = torchrl_buffer(random_transitions(5000), "cpu", SMALL.batch)
    batches = []
    for _ in range(seeds):
        batch = buffer.sample()
        batch.set(("next", "action_noise"), torch.randn(SMALL.batch, ACT_DIM))
        batch.set("action_noise", torch.randn(SMALL.batch, ACT_DIM))
        batches.append(batch)
    stacked = torch.stack(batches)
    steps: dict[str, Callable[[], object]] = {}
    for compile in modes:
        mode = "compiled" if compile else "eager"
        singles = [make_updater(compile=compile, sizes=SMALL) for _ in range(seeds)]
        steps[f"separate_{mode}"] = lambda singles=singles: [
            updater.step(batch) for updater, batch in zip(singles, batches)
        ]
        vectorized = VectorizedUpdater(
            [make_updater(compile=False, sizes=SMALL) for _ in range(seeds)], compile=compile
        )
        steps[f"vectorized_{mode}"] = lambda vectorized=vectorized: vectorized.step(stacked)
    return steps


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--eager-only", action="store_true", help="skip the compiled pair")
    parser.add_argument("--json", action="store_true", help="print one JSON line")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.rounds < 1 or args.threads < 1:
        parser.error("--seeds, --rounds and --threads must be >= 1")
    torch.set_num_threads(args.threads)
    steps = contenders(args.seeds, (False,) if args.eager_only else (False, True))
    for step in steps.values():  # warm-up, compilation included
        for _ in range(3):
            step()
    times: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(args.rounds):
        for name, step in steps.items():
            start = time.perf_counter()
            step()
            times[name].append((time.perf_counter() - start) * 1e3)
    medians = {name: statistics.median(values) for name, values in times.items()}
    fastest_separate = min(v for k, v in medians.items() if k.startswith("separate"))
    result = {
        "seeds": args.seeds,
        "ms_per_update_of_all_seeds": medians,
        "time_over_fastest_separate": {k: v / fastest_separate for k, v in medians.items()},
    }
    if args.json:
        print(json.dumps(result))
        return
    for name, value in medians.items():
        print(f"{name:22s} {value:8.1f} ms  ({value / fastest_separate:.2f}x the fastest separate)")


if __name__ == "__main__":
    main()

"""The compiled update's fixed cost in a new process whose compiler cache is warm.

Each measurement is a fresh Python process (one torch thread) that builds the TQC updater
at rl-baselines3-zoo's Reach sizes (:data:`bench.her_cost.ZOO_REACH`, compiled, as the
goal recipes) and times its first update, the one that compiles: dynamo's trace of the
loss, AOT autograd and inductor, each taken from the cache when it is there. Two
contenders, alternating round by round, one compiler cache (``TORCHINDUCTOR_CACHE_DIR``,
a temporary folder filled by one warm-up process of each first), medians over rounds:

* ``cached``: as the project compiles (:func:`~tqc_rl.update.compile_update`): the AOT
  autograd graph, which holds the quantile Huber's custom autograd function, is cached;
* ``uncached``: ``autograd_cache_allow_custom_autograd_functions`` off, torch's default
  (every process traces the joint graph again; inductor's kernels still come from the cache).

Reported per contender: the first update's wall and CPU seconds, and one later update's
wall milliseconds (the two must match: the cache changes the start, not the update).

    python -m bench.compile_cost [--rounds 3] [--json]
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile

from bench.learning import _Parser, _positive

CONTENDERS = ("cached", "uncached")

# One measurement: argv[1] is the contender; prints the first and a later update's times.
CHILD = """
import json, sys, time
import torch
from torch._functorch import config as functorch_config
from bench.her_cost import ACT, BATCH, OBS, GOAL, ZOO_REACH, goal_buffer
from torchrl.data import Bounded
from tqc_rl.train.algorithms import EnvSpecs, build_algorithm
from tqc_rl.train.config import TrainConfig, apply_overrides

torch.set_num_threads(1)
config = apply_overrides(TrainConfig(), [*ZOO_REACH, "optim.compile=true"])
updater = build_algorithm(config, EnvSpecs(OBS + GOAL, Bounded(-1.0, 1.0, (ACT,)))).updater
functorch_config.autograd_cache_allow_custom_autograd_functions = sys.argv[1] == "cached"
buffer = goal_buffer("cpu")
noise_key = updater.loss.tensor_keys.action_noise

def batch():
    sampled = buffer.sample()
    sampled.set(("next", noise_key), torch.randn(BATCH, ACT))
    return sampled.set(noise_key, torch.randn(BATCH, ACT))

times = []
for _ in range(2):
    step_batch = batch()
    wall, cpu = time.perf_counter(), time.process_time()
    updater.step(step_batch)
    times.append((time.perf_counter() - wall, time.process_time() - cpu))
print(json.dumps({"first_wall_s": times[0][0], "first_cpu_s": times[0][1],
                  "later_ms": times[1][0] * 1e3}))
"""


def measure_once(contender: str, cache_dir: str) -> dict[str, float]:
    """One fresh process of ``contender`` with the compiler cache in ``cache_dir``."""
    env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache_dir}
    child = subprocess.run([sys.executable, "-c", CHILD, contender], env=env, check=True,
                           capture_output=True, text=True)  # fmt: skip
    return json.loads(child.stdout.splitlines()[-1])


def measure(rounds: int) -> dict[str, dict[str, float]]:
    """Medians over ``rounds`` alternating rounds, after one warm-up process of each."""
    with tempfile.TemporaryDirectory(prefix="tqc_rl_compile_cost_") as cache_dir:
        for contender in CONTENDERS:  # fills the cache (what it can hold of each)
            measure_once(contender, cache_dir)
        runs: dict[str, list[dict[str, float]]] = {name: [] for name in CONTENDERS}
        for _ in range(rounds):
            for contender in CONTENDERS:
                runs[contender].append(measure_once(contender, cache_dir))
    return {
        name: {key: statistics.median(run[key] for run in results) for key in results[0]}
        for name, results in runs.items()
    }


def main(argv: list[str] | None = None) -> None:
    parser = _Parser(prog="python -m bench.compile_cost", description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=_positive, default=3, help="alternating rounds")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    medians = measure(args.rounds)
    if args.json:
        print(json.dumps(medians))
        return
    print(f"{'contender':<10}{'first update s':>16}{'its CPU s':>11}{'later update ms':>17}")
    for name, row in medians.items():
        print(f"{name:<10}{row['first_wall_s']:>16.2f}{row['first_cpu_s']:>11.2f}"
              f"{row['later_ms']:>17.2f}")  # fmt: skip


if __name__ == "__main__":
    main()

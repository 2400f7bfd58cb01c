"""End-to-end training speed: tqc_rl's loop vs sb3-contrib TQC, paper sizes, Hopper-v5.

Both run the paper's setting (Table 5; Table 6 for Hopper: d = 5): N = 5 critics of
3x512 with M = 25 atoms, actor 2x256, batch 256, one env step and one gradient update
per iteration, Adam 3e-4, tau 0.005, updates from step 256 on. Both are warmed up past
that point, then timed in interleaved chunks of ``--steps`` env steps so that machine
noise hits both alike. Evaluation and checkpoints are off (they are not part of the
per-step cost). Not a test.

    python -m bench.train_speed [--rounds 3] [--steps 100] [--device cpu] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence

import gymnasium
import torch
from sb3_contrib import TQC

from bench.update_speed import PAPER, Sizes, sb3_policy_kwargs
from tqc_rl.train.config import apply_overrides
from tqc_rl.train.loop import Trainer
from tqc_rl.train.recipes import get_recipe
from tqc_rl.train.vectorized import VectorizedTrainer

LEARNING_STARTS = 256


def make_ours(
    device: str, root: str, overrides: Sequence[str] = (), seeds: int = 1
) -> Callable[[int], None]:
    """tqc_rl's loop on the hopper recipe; ``overrides`` come last (e.g. ``optim.compile``).

    ``seeds`` > 1: seeds ``0 .. seeds - 1`` in one process
    (:class:`~tqc_rl.train.vectorized.VectorizedTrainer`); ``advance(steps)`` steps each.
    """
    never = 10**9
    configs = [
        apply_overrides(
            get_recipe("hopper").build()[0],
            [
                f"device={device}",
                f"eval.interval={never}",
                f"checkpoint.interval={never}",
                "logging.progress_bar=false",
                f"logging.root={root}",
                f"seed={seed}",
                *overrides,
            ],
        )
        for seed in range(seeds)
    ]
    if seeds == 1:
        trainer, step = Trainer(configs[0], f"{root}/ours"), lambda: trainer.step
    else:
        trainer = VectorizedTrainer(configs)
        step = lambda: trainer.trainers[0].step  # noqa: E731

    def advance(steps: int) -> None:
        trainer.run(until=step() + steps)

    return advance


def make_sb3(device: str, sizes: Sizes = PAPER) -> Callable[[int], None]:
    """sb3-contrib's TQC with the hopper recipe's settings, networks and batch ``sizes``."""
    model = TQC(
        "MlpPolicy",
        gymnasium.make("Hopper-v5"),
        learning_rate=3e-4,
        buffer_size=1_000_000,
        learning_starts=LEARNING_STARTS,
        batch_size=sizes.batch,
        tau=0.005,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        top_quantiles_to_drop_per_net=5,
        policy_kwargs=sb3_policy_kwargs(sizes),
        device=device,
        seed=0,
    )

    def advance(steps: int) -> None:
        model.learn(total_timesteps=steps, reset_num_timesteps=False)

    return advance


def measure(rounds: int, steps: int, device: str) -> dict[str, list[float]]:
    """Env steps per second of each implementation, one value per round."""
    with tempfile.TemporaryDirectory() as root:
        runners = {"tqc_rl": make_ours(device, root), "sb3-contrib": make_sb3(device)}
        for advance in runners.values():
            advance(LEARNING_STARTS + 20)  # replay warm-up, first updates, lazy allocations
        rates: dict[str, list[float]] = {name: [] for name in runners}
        for _ in range(rounds):
            for name, advance in runners.items():
                started = time.perf_counter()
                advance(steps)
                rates[name].append(steps / (time.perf_counter() - started))
    return rates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=100, help="env steps per timed chunk")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args()
    rates = measure(args.rounds, args.steps, args.device)
    medians = {name: statistics.median(values) for name, values in rates.items()}
    result = {
        "device": args.device,
        "torch_threads": torch.get_num_threads(),
        "rounds": args.rounds,
        "steps_per_round": args.steps,
        "env_steps_per_s": rates,
        "median_env_steps_per_s": medians,
        "speedup_vs_sb3": medians["tqc_rl"] / medians["sb3-contrib"],
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"Hopper-v5, paper sizes, {args.device}, {result['torch_threads']} torch threads, "
          f"{args.rounds} interleaved rounds of {args.steps} env steps")  # fmt: skip
    print(f"{'implementation':<14} {'env steps/s (median)':>21}  per round")
    for name, values in rates.items():
        rounds = ", ".join(f"{value:.2f}" for value in values)
        print(f"{name:<14} {medians[name]:>21.2f}  {rounds}")
    print(f"tqc_rl / sb3-contrib: {result['speedup_vs_sb3']:.2f}x")


if __name__ == "__main__":
    main()

"""CPU time per env step of the training loop, without and with the gradient update.

The quick recipe on Hopper-v5 with 2x64 networks and N = 2 (batch 128), one thread,
evaluation and checkpoints off: ``--chunk`` env steps timed ``--rounds`` times in the
uniformly random phase (act, env step, store: no update) and again once learning
(the whole iteration). Prints the per-step CPU time (``time.process_time``) of each chunk as
JSON. Not a test. ``--num-envs E`` gives the agent E envs (``env.num_envs``: one batched
actor forward per E env steps, and E updates per iteration, the same per env step).

    python -m bench.loop_speed [--chunk 300] [--rounds 3] [--num-envs 1]

To compare two versions of the loop, time each in turn, interleaved, and compare medians:
run this file by its path with ``PYTHONPATH`` set to the checkout to time (for an older
commit, ``git worktree add ../before COMMIT``), from a folder that holds no ``tqc_rl``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import torch

from tqc_rl.train.config import apply_overrides
from tqc_rl.train.loop import Trainer
from tqc_rl.train.recipes import get_recipe

RANDOM_STEPS = 1200  # the random phase the first chunks are timed in
WARMUP = 100


def per_step_seconds(trainer: Trainer, chunk: int) -> float:
    """CPU seconds per env step over the next ``chunk`` steps of ``trainer``."""
    start = time.process_time()
    trainer.run(until=trainer.step + chunk)
    return (time.process_time() - start) / chunk


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chunk", type=int, default=300, help="env steps per timed chunk")
    parser.add_argument("--rounds", type=int, default=3, help="chunks per phase")
    parser.add_argument("--num-envs", type=int, default=1, help="envs per agent (env.num_envs)")
    args = parser.parse_args(argv)
    if WARMUP + args.chunk * args.rounds > RANDOM_STEPS:
        parser.error(f"--chunk x --rounds must be <= {RANDOM_STEPS - WARMUP}")
    if args.num_envs < 1 or WARMUP % args.num_envs or args.chunk % args.num_envs:
        parser.error(f"--num-envs must be >= 1 and divide {WARMUP} and --chunk, "
                     f"got {args.num_envs}")  # fmt: skip
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as root:
        overrides = [
            "env.id=Hopper-v5", "networks.actor_cells=64,64", "networks.critic_cells=64,64",
            f"random_steps={RANDOM_STEPS}", "total_steps=100000", "eval.interval=1000000",
            "checkpoint.interval=1000000", "logging.interval=1000",
            "logging.progress_bar=false", f"logging.root={root}", f"env.num_envs={args.num_envs}",
        ]  # fmt: skip
        trainer = Trainer(apply_overrides(get_recipe("quick").build()[0], overrides))
        try:
            trainer.run(until=WARMUP)
            random = [per_step_seconds(trainer, args.chunk) for _ in range(args.rounds)]
            trainer.run(until=RANDOM_STEPS + 2 * WARMUP)  # into the learning phase
            learning = [per_step_seconds(trainer, args.chunk) for _ in range(args.rounds)]
        finally:
            trainer.close()
    print(json.dumps({"random": random, "learning": learning}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

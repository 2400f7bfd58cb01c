"""End-to-end training speed: tqc_rl's loop vs sb3-contrib TQC, paper sizes, Hopper-v5.

Both run the paper's setting (Table 5; Table 6 for Hopper: d = 5): N = 5 critics of
3x512 with M = 25 atoms, actor 2x256, batch 256, one env step and one gradient update
per iteration, Adam 3e-4, tau 0.005, updates from step 256 on. Both are warmed up past
that point, then timed in interleaved chunks of ``--steps`` env steps so that machine
noise hits both alike. Checkpoints are off. Evaluation is off unless ``--eval-interval``
is given: then both evaluate ``--eval-episodes`` whole deterministic episodes at every
multiple of it (the paper's protocol, scaled down): tqc_rl inside its loop
(``eval.interval``, ``eval.episodes``), sb3 between ``learn`` chunks
(:func:`bench.learning_sb3.evaluate_sb3`, as :mod:`bench.learning` does).

The report also splits each library's timed wall time into update, collection (acting,
env step, storing) and evaluation, the rest being ``other`` (logging, loop overhead), by
wrapping methods from outside: for tqc_rl ``Trainer.sample_update_batch`` and the
updater's ``step`` (update), ``act``, ``step_env`` and ``store`` (collection) and
``tqc_rl.train.loop.evaluate``; for sb3 ``train`` (update), ``collect_rollouts``
(collection; sb3's ``learn`` calls ``train`` after it) and the evaluation. It gives the
evaluation env steps/s of each too. On the CPU the update runs synchronously, so its
wall time is its cost; on CUDA tqc_rl's update is asynchronous and runs while the CPU
steps the env, so its time shows up in whatever synchronises next (acting), not in the
update, unless synchronised. Not a test.

    python -m bench.train_speed [--rounds 3] [--steps 100] [--device cpu] [--json]
        [--eval-interval 100 --eval-episodes 2] [--smoke]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import gymnasium
import torch
from sb3_contrib import TQC

import tqc_rl.train.loop as loop
from bench.learning_sb3 import evaluate_sb3
from bench.update_speed import PAPER, SMOKE, Sizes, sb3_policy_kwargs
from tqc_rl.evaluation import EVAL_SEED_OFFSET
from tqc_rl.train.config import apply_overrides
from tqc_rl.train.loop import Trainer
from tqc_rl.train.recipes import get_recipe
from tqc_rl.train.vectorized import VectorizedTrainer

LEARNING_STARTS = 256
TASK = "Hopper-v5"
NEVER = 10**9
PIECES = ("update", "collection", "evaluation")
SHARES = (*PIECES, "other")


def size_overrides(sizes: Sizes) -> list[str]:
    """tqc_rl overrides for networks and batch ``sizes`` (none for the paper's)."""
    if sizes == PAPER:
        return []
    return [
        f"networks.n_critics={sizes.n_critics}",
        f"networks.n_quantiles={sizes.n_quantiles}",
        f"networks.critic_cells={','.join(map(str, sizes.critic_cells))}",
        f"networks.actor_cells={','.join(map(str, sizes.actor_cells))}",
        f"replay.batch_size={sizes.batch}",
        "replay.capacity=10000",
    ]


def ours_config(device: str, root: str, overrides: Sequence[str] = (), seed: int = 0) -> Any:
    """The hopper recipe without evaluation or checkpoints; ``overrides`` come last."""
    return apply_overrides(
        get_recipe("hopper").build()[0],
        [
            f"device={device}",
            f"eval.interval={NEVER}",
            f"checkpoint.interval={NEVER}",
            "logging.progress_bar=false",
            f"logging.root={root}",
            f"seed={seed}",
            *overrides,
        ],
    )


def make_ours(
    device: str, root: str, overrides: Sequence[str] = (), seeds: int = 1
) -> Callable[[int], None]:
    """tqc_rl's loop on the hopper recipe; ``overrides`` come last (e.g. ``optim.compile``).

    ``seeds`` > 1: seeds ``0 .. seeds - 1`` in one process
    (:class:`~tqc_rl.train.vectorized.VectorizedTrainer`); ``advance(steps)`` steps each.
    """
    if seeds == 1:
        return advance_ours(ours_trainer(device, root, overrides))
    trainer = VectorizedTrainer([ours_config(device, root, overrides, s) for s in range(seeds)])

    def advance(steps: int) -> None:
        trainer.run(until=trainer.trainers[0].step + steps)

    return advance


def ours_trainer(device: str, root: str, overrides: Sequence[str] = ()) -> Trainer:
    """One seed's :class:`~tqc_rl.train.loop.Trainer` of :func:`ours_config`."""
    return Trainer(ours_config(device, root, overrides), f"{root}/ours")


def advance_ours(trainer: Trainer) -> Callable[[int], None]:
    """``advance(steps)``: ``trainer`` runs ``steps`` more env steps."""

    def advance(steps: int) -> None:
        trainer.run(until=trainer.step + steps)

    return advance


def sb3_model(device: str, sizes: Sizes = PAPER) -> TQC:
    """sb3-contrib's TQC with the hopper recipe's settings, networks and batch ``sizes``."""
    return TQC(
        "MlpPolicy",
        gymnasium.make(TASK),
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


def make_sb3(
    device: str,
    sizes: Sizes = PAPER,
    evaluation: tuple[int, int] | None = None,
    timers: Timers | None = None,
) -> Callable[[int], None]:
    """``advance(steps)``: :func:`sb3_model` learns ``steps`` more env steps; with
    ``evaluation`` = (interval, episodes) it evaluates at each multiple of ``interval``
    (the first reset seeded as tqc_rl's evaluation env). ``timers`` time its pieces."""
    model, eval_env = sb3_model(device, sizes), gymnasium.make(TASK)
    evaluate = evaluate_sb3
    if timers is not None:
        timers.wrap(model, "train", "update")
        timers.wrap(model, "collect_rollouts", "collection")
        timers.count_steps(eval_env)
        evaluate = timers.timed(evaluate_sb3, "evaluation")
    seeds = iter([EVAL_SEED_OFFSET])  # the first evaluation's reset; then the env's RNG

    def advance(steps: int) -> None:
        end = model.num_timesteps + steps
        while model.num_timesteps < end:
            until = end
            if evaluation is not None:
                until = min(end, (model.num_timesteps // evaluation[0] + 1) * evaluation[0])
            model.learn(total_timesteps=until - model.num_timesteps, reset_num_timesteps=False)
            if evaluation is not None and model.num_timesteps % evaluation[0] == 0:
                evaluate(model, eval_env, evaluation[1], next(seeds, None))

    return advance


class Timers:
    """Seconds spent in each piece, through wrapped callables, and evaluation env steps."""

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(PIECES, 0.0)
        self.eval_steps = 0
        self._counting = False

    def reset(self) -> None:
        self.seconds, self.eval_steps = dict.fromkeys(PIECES, 0.0), 0

    def timed(self, function: Callable[..., Any], piece: str) -> Callable[..., Any]:
        """``function``, adding its wall time to ``piece``; evaluation counts env steps."""

        def wrapper(*args: Any, **kwargs: Any) -> Any:
            started = time.perf_counter()
            self._counting = piece == "evaluation"
            try:
                return function(*args, **kwargs)
            finally:
                self._counting = False
                self.seconds[piece] += time.perf_counter() - started

        return wrapper

    def wrap(self, owner: Any, name: str, piece: str) -> None:
        """Time ``owner.name`` (an instance's method) as ``piece``."""
        setattr(owner, name, self.timed(getattr(owner, name), piece))

    def count_steps(self, gym_env: gymnasium.Env) -> None:
        """Count ``gym_env``'s steps taken during evaluation."""
        step = gym_env.step

        def counted(*args: Any, **kwargs: Any) -> Any:
            self.eval_steps += self._counting
            return step(*args, **kwargs)

        gym_env.step = counted  # type: ignore[method-assign]


@contextmanager
def timed_ours(trainer: Trainer, timers: Timers) -> Iterator[None]:
    """``trainer``'s pieces timed by ``timers``, and ``tqc_rl.train.loop.evaluate``
    (looked up at each evaluation) while inside."""
    timers.wrap(trainer.algorithm.updater, "step", "update")
    timers.wrap(trainer, "sample_update_batch", "update")
    for name in ("act", "step_env", "store"):
        timers.wrap(trainer, name, "collection")
    timers.count_steps(trainer.eval_env.base_env._env)
    evaluate = loop.evaluate
    loop.evaluate = timers.timed(evaluate, "evaluation")
    try:
        yield
    finally:
        loop.evaluate = evaluate


def measure(
    rounds: int,
    steps: int,
    device: str,
    sizes: Sizes = PAPER,
    evaluation: tuple[int, int] | None = None,
    overrides: Sequence[str] = (),
) -> tuple[dict[str, list[float]], dict[str, dict[str, float]], dict[str, float | None]]:
    """Env steps per second of each implementation, one value per round; the shares of the
    timed wall time of each piece (:data:`SHARES`); evaluation env steps/s (``None``
    without evaluation). ``evaluation``: (interval, episodes); ``overrides``: tqc_rl's."""
    timers = {"tqc_rl": Timers(), "sb3-contrib": Timers()}
    overrides = [*size_overrides(sizes), *overrides]
    if evaluation is not None:
        overrides += [f"eval.interval={evaluation[0]}", f"eval.episodes={evaluation[1]}"]
    with tempfile.TemporaryDirectory() as root:
        trainer = ours_trainer(device, root, overrides)
        runners = {
            "tqc_rl": advance_ours(trainer),
            "sb3-contrib": make_sb3(device, sizes, evaluation, timers["sb3-contrib"]),
        }  # fmt: skip
        with timed_ours(trainer, timers["tqc_rl"]):
            for advance in runners.values():
                advance(LEARNING_STARTS + 20)  # replay warm-up, first updates, lazy allocations
            for timer in timers.values():
                timer.reset()
            rates: dict[str, list[float]] = {name: [] for name in runners}
            walls = dict.fromkeys(runners, 0.0)
            for _ in range(rounds):
                for name, advance in runners.items():
                    started = time.perf_counter()
                    advance(steps)
                    walls[name] += time.perf_counter() - started
                    rates[name].append(steps / (time.perf_counter() - started))
        trainer.close()
    shares = {}
    for name, timer in timers.items():
        share = {piece: seconds / walls[name] for piece, seconds in timer.seconds.items()}
        shares[name] = {**share, "other": 1.0 - sum(share.values())}
    eval_rates = {
        name: timer.eval_steps / timer.seconds["evaluation"] if timer.eval_steps else None
        for name, timer in timers.items()
    }
    return rates, shares, eval_rates


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=_positive, default=3)
    parser.add_argument("--steps", type=_positive, default=100, help="env steps per timed chunk")
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--eval-interval",
        type=_positive,
        default=None,
        help="evaluate every this many env steps (default: no evaluation)",
    )
    parser.add_argument(
        "--eval-episodes",
        type=_positive,
        default=10,
        help="whole deterministic episodes per evaluation",
    )
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="the smallest networks and batch, eager updates: to check that it runs",
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)  # fmt: skip
    evaluation = None if args.eval_interval is None else (args.eval_interval, args.eval_episodes)
    sizes = SMOKE if args.smoke else PAPER
    overrides = ["optim.compile=false"] if args.smoke else []
    rates, shares, eval_rates = measure(
        args.rounds, args.steps, args.device, sizes, evaluation, overrides
    )
    medians = {name: statistics.median(values) for name, values in rates.items()}
    result = {
        "device": args.device,
        "torch_threads": torch.get_num_threads(),
        "sizes": "smoke" if args.smoke else "paper",
        "rounds": args.rounds,
        "steps_per_round": args.steps,
        "eval_interval": args.eval_interval,
        "eval_episodes": args.eval_episodes if evaluation else None,
        "env_steps_per_s": rates,
        "median_env_steps_per_s": medians,
        "speedup_vs_sb3": medians["tqc_rl"] / medians["sb3-contrib"],
        "wall_time_shares": shares,
        "eval_env_steps_per_s": eval_rates,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    protocol = (f"evaluation of {args.eval_episodes} episodes every {args.eval_interval} "
                "env steps" if evaluation else "no evaluation")  # fmt: skip
    print(f"{TASK}, {result['sizes']} sizes, {args.device}, {result['torch_threads']} torch "
          f"threads, {args.rounds} interleaved rounds of {args.steps} env steps, "
          f"{protocol}")  # fmt: skip
    print(f"{'implementation':<14} {'env steps/s (median)':>21}  per round")
    for name, values in rates.items():
        per_round = ", ".join(f"{value:.2f}" for value in values)
        print(f"{name:<14} {medians[name]:>21.2f}  {per_round}")
    print(f"tqc_rl / sb3-contrib: {result['speedup_vs_sb3']:.2f}x")
    print(f"\n{'share of wall time':<14} " + " ".join(f"{s:>10}" for s in SHARES)
          + f" {'eval steps/s':>13}")  # fmt: skip
    for name, share in shares.items():
        eval_rate = "-" if eval_rates[name] is None else f"{eval_rates[name]:.0f}"
        print(f"{name:<18} " + " ".join(f"{share[s]:>10.1%}" for s in SHARES)
              + f" {eval_rate:>13}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

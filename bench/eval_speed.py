"""Evaluation cost per env step: tqc_rl's ``evaluate`` against sb3's ``evaluate_policy``.

Both evaluate whole deterministic episodes of a freshly initialised actor of the same
size (2x256, ReLU) on the same task, one torch thread: tqc_rl's TanhNormal actor
(:func:`tqc_rl.modules.make_actor`) with :func:`tqc_rl.evaluation.evaluate` on
:func:`tqc_rl.envs.make_env`'s env, and an sb3-contrib TQC policy with
``stable_baselines3.common.evaluation.evaluate_policy`` on ``gymnasium.make(task)``.
tqc_rl's ``evaluate`` steps TorchRL's ``env.reset``/``env.step``. Each round times one
episode of each, interleaved, and the figures are medians over rounds of the wall time
per env step. Not a test.

    python -m bench.eval_speed [--task HalfCheetah-v5] [--rounds 7] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable

import gymnasium
import torch
from sb3_contrib import TQC
from stable_baselines3.common.evaluation import evaluate_policy as sb3_evaluate_policy

from tqc_rl.envs import make_env
from tqc_rl.evaluation import evaluate
from tqc_rl.modules import ACTOR_CELLS, make_actor

CPU = torch.device("cpu")
SEED = 0

Episode = Callable[[], int]  # runs one episode, returns its number of env steps


def make_ours(task: str) -> Episode:
    """One deterministic episode of tqc_rl's ``evaluate``; its length (the env's last
    ``step_count``)."""
    env = make_env(task, seed=SEED)
    actor = make_actor(env.observation_spec["observation"].shape[-1], env.action_spec)
    last = []
    step = env.step

    def counted_step(tensordict):
        out = step(tensordict)
        last[:] = [int(out["next", "step_count"].item())]
        return out

    env.step = counted_step

    def episode() -> int:
        evaluate(env, actor, 1, CPU)
        return last[0]

    return episode


def make_sb3(task: str) -> Episode:
    """One deterministic episode of sb3's ``evaluate_policy`` with an sb3-contrib TQC
    policy whose actor is ``ACTOR_CELLS``."""
    env = gymnasium.make(task)
    model = TQC(
        "MlpPolicy",
        env,
        policy_kwargs={"net_arch": {"pi": list(ACTOR_CELLS), "qf": [64]}, "n_critics": 1},
        device="cpu",
        seed=SEED,
    )

    def episode() -> int:
        _, lengths = sb3_evaluate_policy(
            model, env, n_eval_episodes=1, deterministic=True, return_episode_rewards=True
        )
        return int(lengths[0])

    return episode


def measure(task: str, rounds: int) -> dict[str, list[float]]:
    """Microseconds per env step of each contender, one value per round."""
    episodes = {"tqc_rl": make_ours(task), "sb3": make_sb3(task)}
    for episode in episodes.values():
        episode()  # lazy initialisation, caches
    costs: dict[str, list[float]] = {name: [] for name in episodes}
    for _ in range(rounds):
        for name, episode in episodes.items():
            started = time.perf_counter()
            steps = episode()
            costs[name].append((time.perf_counter() - started) / steps * 1e6)
    return costs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="HalfCheetah-v5", help="Gymnasium env id")
    parser.add_argument("--rounds", type=int, default=7, help="interleaved rounds")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error("--rounds must be >= 1")
    torch.set_num_threads(1)
    costs = measure(args.task, args.rounds)
    medians = {name: statistics.median(values) for name, values in costs.items()}
    result = {
        "task": args.task,
        "rounds": args.rounds,
        "us_per_step": costs,
        "median_us_per_step": medians,
        "tqc_rl_over_sb3": medians["tqc_rl"] / medians["sb3"],
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{args.task}, deterministic 2x256 actor, 1 torch thread, "
          f"{args.rounds} interleaved rounds of one episode each")  # fmt: skip
    print(f"{'evaluation':<14} {'us/step (median)':>17}  per round")
    for name, values in costs.items():
        print(f"{name:<14} {medians[name]:>17.1f}  " + ", ".join(f"{v:.1f}" for v in values))
    print(f"tqc_rl / sb3 (cost per step): {result['tqc_rl_over_sb3']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

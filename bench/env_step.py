"""What one training env step costs through the project's TorchRL env, against the same
Gymnasium env stepped directly: the per-step overhead the loop pays for its tensordicts.

For each task, interleaved round by round (medians over rounds), one torch thread:

* ``gymnasium``: ``env.step(action)`` of ``gymnasium.make(task)``, a reset at each
  episode's end;
* ``torchrl``: ``env.step_and_maybe_reset(tensordict)`` of the env the loop builds
  (:func:`~tqc_rl.goals.env.make_any_env`: the observation transforms, step counter,
  episode return and, for a goal task, the goal entries and success flag, with the
  loop's :class:`~tqc_rl.envs.EpisodeReplay`): the loop's path.

All take the same uniform random actions in ``[-1, 1]``, drawn beforehand; the Gymnasium
path gets them scaled to the env's bounds as the TorchRL env scales them
(:func:`~tqc_rl.envs.scale_unit_action`).

    python -m bench.env_step [--tasks Hopper-v5,FetchReach-v4] [--rounds 5] [--steps 500]
        [--json]
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from collections.abc import Callable, Sequence

import torch

from bench.learning import _choices, _Parser, _positive
from tqc_rl.envs import EpisodeReplay, scale_unit_action
from tqc_rl.goals import register_goal_envs
from tqc_rl.goals.env import make_any_env

TRAINING_PATHS = ("torchrl",)
TASKS = ("Hopper-v5", "HalfCheetah-v5", "FetchReach-v4", "PandaReach-v3", "FetchPush-v4")


def gymnasium_steps(task: str, actions: torch.Tensor) -> Callable[[], None]:
    """``len(actions)`` steps of the plain Gymnasium env, ``actions`` ``[T, A]`` in
    ``[-1, 1]`` scaled to its bounds."""
    import gymnasium

    env = gymnasium.make(task)
    env.reset(seed=0)
    low, high = (torch.as_tensor(bound) for bound in (env.action_space.low, env.action_space.high))
    actions = scale_unit_action(actions, low, high).numpy().astype(env.action_space.dtype)

    def run() -> None:
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()

    return run


def training_steps(task: str, actions: torch.Tensor) -> Callable[[], None]:
    """``len(actions)`` steps of the project's training env (``actions`` ``[T, A]`` in
    ``[-1, 1]``, which the env scales to its bounds) through TorchRL's
    ``step_and_maybe_reset``."""
    env = make_any_env(task, seed=0)
    env.append_transform(EpisodeReplay())
    step = env
    state = [env.reset()]

    def run() -> None:
        for action in actions:
            _, state[0] = step.step_and_maybe_reset(state[0].set("action", action))

    return run


def measure(tasks: Sequence[str], rounds: int, steps: int) -> dict[str, dict[str, float]]:
    """Per task: microseconds per step of each path (median over rounds), and each
    training path's overhead over the Gymnasium step and ratio to it."""
    register_goal_envs()
    generator = torch.Generator().manual_seed(0)
    contenders = {}
    for task in tasks:
        probe = make_any_env(task, seed=0)
        dim = probe.action_spec.shape[-1]
        probe.close()
        actions = torch.rand(steps, dim, generator=generator) * 2 - 1
        contenders[task] = {
            "gymnasium": gymnasium_steps(task, actions),
            "torchrl": training_steps(task, actions),
        }
    times: dict[str, dict[str, list[float]]] = {
        task: {path: [] for path in paths} for task, paths in contenders.items()
    }
    for _ in range(rounds):
        for task, paths in contenders.items():
            for path, run in paths.items():
                started = time.perf_counter()
                run()
                times[task][path].append((time.perf_counter() - started) / steps * 1e6)
    results = {}
    for task, paths in times.items():
        row = {f"{path}_us": statistics.median(values) for path, values in paths.items()}
        for path in TRAINING_PATHS:
            row[f"{path}_overhead_us"] = row[f"{path}_us"] - row["gymnasium_us"]
            row[f"{path}_ratio"] = row[f"{path}_us"] / row["gymnasium_us"]
        results[task] = row
    return results


def main(argv: Sequence[str] | None = None) -> int:
    parser = _Parser(prog="python -m bench.env_step", description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", type=_choices(TASKS, "task"), default=["Hopper-v5",
                        "FetchReach-v4"])  # fmt: skip
    parser.add_argument("--rounds", type=_positive, default=5)
    parser.add_argument("--steps", type=_positive, default=500, help="env steps per round")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    results = measure(args.tasks, args.rounds, args.steps)
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    header = "".join(f" {path + ' us':>11} {'overhead':>9} {'ratio':>6}" for path in TRAINING_PATHS)
    print(f"{'task':<15} {'gymnasium us':>13}{header}")
    for task, row in results.items():
        cells = "".join(f" {row[f'{path}_us']:>11.1f} {row[f'{path}_overhead_us']:>9.1f}"
                        f" {row[f'{path}_ratio']:>6.2f}" for path in TRAINING_PATHS)  # fmt: skip
        print(f"{task:<15} {row['gymnasium_us']:>13.1f}{cells}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

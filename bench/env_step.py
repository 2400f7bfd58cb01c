"""What one training env step costs through the project's TorchRL env, against the same
Gymnasium env stepped directly: the per-step overhead the loop pays for TorchRL.

For each task, interleaved round by round (medians over rounds), one torch thread:

* ``gymnasium``: ``env.step(action)`` of ``gymnasium.make(task)``, a reset at each
  episode's end;
* ``torchrl``: the loop's path, ``env.step_and_maybe_reset(tensordict)`` of the env the
  loop builds (:func:`~tqc_rl.goals.env.make_any_env`: the observation transforms, step
  counter, episode return and, for a goal task, the goal entries and success flag).

Both take the same uniform random actions in ``[-1, 1]``, drawn beforehand; the Gymnasium
path gets them scaled to the env's bounds as the TorchRL env scales them
(:func:`~tqc_rl.train.env.scale_unit_action`).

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
from tqc_rl.goals import register_goal_envs
from tqc_rl.goals.env import make_any_env
from tqc_rl.train.env import scale_unit_action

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


def torchrl_steps(task: str, actions: torch.Tensor) -> Callable[[], None]:
    """``len(actions)`` steps of the project's TorchRL env, as the training loop steps it
    (``actions`` ``[T, A]`` in ``[-1, 1]``, which the env scales to its bounds)."""
    env = make_any_env(task, seed=0)
    state = [env.reset()]

    def run() -> None:
        for action in actions:
            _, state[0] = env.step_and_maybe_reset(state[0].set("action", action))

    return run


def measure(tasks: Sequence[str], rounds: int, steps: int) -> dict[str, dict[str, float]]:
    """Per task: microseconds per step of each path (median over rounds) and their ratio."""
    register_goal_envs()
    generator = torch.Generator().manual_seed(0)
    contenders = {}
    for task in tasks:
        probe = make_any_env(task, seed=0)
        dim = probe.action_spec.shape[-1]
        probe.close()
        actions = torch.rand(steps, dim, generator=generator) * 2 - 1
        contenders[task] = {"gymnasium": gymnasium_steps(task, actions),
                            "torchrl": torchrl_steps(task, actions)}  # fmt: skip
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
        row["overhead_us"] = row["torchrl_us"] - row["gymnasium_us"]
        row["ratio"] = row["torchrl_us"] / row["gymnasium_us"]
        results[task] = row
    return results


class _StepParser(_Parser):
    def error(self, message: str) -> None:  # one line, exit code 2
        self.exit(2, f"bench.env_step: error: {message}\n")


def main(argv: Sequence[str] | None = None) -> int:
    parser = _StepParser(prog="python -m bench.env_step", description=__doc__.splitlines()[0])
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
    print(f"{'task':<15} {'gymnasium us':>13} {'torchrl us':>11} {'overhead us':>12} {'ratio':>6}")
    for task, row in results.items():
        print(f"{task:<15} {row['gymnasium_us']:>13.1f} {row['torchrl_us']:>11.1f} "
              f"{row['overhead_us']:>12.1f} {row['ratio']:>6.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())

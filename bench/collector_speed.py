"""Env-stepping cost of the loop's collector vs stepping the env by hand, Hopper-v5.

The training loop steps its env through a TorchRL ``Collector`` with ``frames_per_batch=1``
and the :class:`~tqc_rl.train.env.EpisodeReplay` transform
(:func:`~tqc_rl.train.env.make_collector`); before, it called ``env.step``, ``step_mdp``
and ``env.reset`` itself and kept the episode's actions (what ``by_hand`` does). Both
take uniform random actions, ``--steps`` per round; the two are interleaved round by
round and the medians over rounds of wall and CPU time (``time.process_time``, less
sensitive to a loaded machine) are reported, so machine noise hits both alike. Not a
test.

    python -m bench.collector_speed [--rounds 5] [--steps 2000] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable

import torch
from torchrl.envs.utils import step_mdp

from tqc_rl.train.env import make_collector, make_env

ENV_ID = "Hopper-v5"


def by_hand() -> Callable[[int], None]:
    env = make_env(ENV_ID, seed=0)
    state = {"current": env.reset(), "actions": []}

    def advance(steps: int) -> None:
        for _ in range(steps):
            action = env.action_spec.rand()
            transition = env.step(state["current"].clone(False).set("action", action))
            state["actions"].append(action)
            if transition["next", "done"].any():
                state["current"], state["actions"] = env.reset(), []
            else:
                state["current"] = step_mdp(transition)

    return advance


def collector() -> Callable[[int], None]:
    steps_collector = make_collector(make_env(ENV_ID, seed=0), None, random_steps=10**9)

    def advance(steps: int) -> None:
        for _ in range(steps):
            steps_collector.next()

    return advance


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    contenders = {"by_hand": by_hand(), "collector": collector()}
    for advance in contenders.values():
        advance(100)  # warm-up
    clocks = {"wall": time.perf_counter, "cpu": time.process_time}
    times = {(name, clock): [] for name in contenders for clock in clocks}
    for _ in range(args.rounds):
        for name, advance in contenders.items():
            start = {clock: read() for clock, read in clocks.items()}
            advance(args.steps)
            for clock, read in clocks.items():
                times[name, clock].append((read() - start[clock]) / args.steps * 1e6)
    medians = {key: statistics.median(values) for key, values in times.items()}
    if args.json:
        print(json.dumps({f"{name}/{clock}_us_per_step": {"rounds": times[name, clock],
                          "median": medians[name, clock]} for name, clock in times}))  # fmt: skip
        return
    for clock in clocks:
        hand, collected = medians["by_hand", clock], medians["collector", clock]
        extra = collected - hand
        print(f"{clock}: by hand {hand:.1f} us/step, collector {collected:.1f} us/step, "
              f"overhead {extra:+.1f} us/step ({extra / hand:+.1%})")  # fmt: skip


if __name__ == "__main__":
    main()

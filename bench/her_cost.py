"""Hindsight relabelling's cost per batch against one TQC update, at the zoo's Reach sizes.

rl-baselines3-zoo's TQC on FetchReach/PandaReach: actor and critic ``[64, 64]``,
``n_critics=1``, 25 atoms, d = 2, lr 1e-3, gamma 0.95, batch 256, HER ``future`` with
``n_sampled_goal=4``. The update is the project's (``build_algorithm`` of a
``TrainConfig``); PandaReach's dimensions (observation 6 + goal 3, action 3). The replay
holds 20 000 transitions (the zoo's run length) of 50-step episodes. Timed, interleaved
round by round, medians over rounds, each per batch:

* ``sample``: ``buffer.sample()`` of the loop's replay buffer
  (:class:`~tqc_rl.train.replay_buffer.UniformReplayBuffer`; the loop draws its batch anyway);
* ``clone``: ``batch.clone()``, which the two below include (they change the batch);
* ``relabel``: :meth:`~tqc_rl.goals.HindsightRelabeller.relabel` of that batch with the
  on-device threshold reward;
* ``relabel_env_reward``: the same with panda-gym's own ``compute_reward`` (a NumPy
  round trip), when panda-gym is installed;
* ``normalize``: :class:`~tqc_rl.goals.RunningNormalizer` on both observations;
* ``loop_batch``: what the training loop calls instead of the three above,
  ``relabeller.sample(buffer, generator, normalizer)``: the gather, the relabelling and
  the normalisation of a new batch in one call (the same batch);
* ``update``: one TQC update (``Updater.step``).

``--compile`` runs the update and the relabeller's goal search (and ``loop_batch``)
through ``torch.compile``, as the goal recipes do. One torch thread, as the recipes.

    python -m bench.her_cost [--rounds 7] [--batches 50] [--device cpu] [--compile] [--json]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import time
from collections.abc import Callable

import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from tqc_rl.goals import HindsightRelabeller, RunningNormalizer, distance_threshold_reward
from tqc_rl.replay import UniformReplayBuffer
from tqc_rl.train.algorithms import EnvSpecs, build_algorithm
from tqc_rl.train.config import TrainConfig, apply_overrides

OBS, GOAL, ACT, EPISODE, STORED, BATCH = 6, 3, 3, 50, 20_000, 256
ZOO_REACH = [
    "networks.actor_cells=64,64",
    "networks.critic_cells=64,64",
    "networks.n_critics=1",
    "optim.actor_lr=1e-3",
    "optim.critic_lr=1e-3",
    "optim.alpha_lr=1e-3",
    "loss.gamma=0.95",
    f"replay.batch_size={BATCH}",
]


def goal_buffer(device: str, seed: int = 0) -> UniformReplayBuffer:
    """The loop's replay buffer holding :data:`STORED` random goal transitions in 50-step
    episodes."""
    generator = torch.Generator().manual_seed(seed)
    n = STORED
    step = torch.arange(n).remainder(EPISODE).unsqueeze(-1)
    done = step == EPISODE - 1
    goal = torch.rand(n // EPISODE, 1, GOAL, generator=generator).expand(-1, EPISODE, -1)
    observation = torch.cat([torch.randn(n, OBS, generator=generator), goal.reshape(n, GOAL)], 1)
    data = TensorDict(
        {
            "observation": observation,
            "action": torch.rand(n, ACT, generator=generator) * 2 - 1,
            "step_count": step,
            "next": {
                "observation": observation + 0.01,
                "achieved_goal": torch.rand(n, GOAL, generator=generator),
                "reward": -torch.ones(n, 1),
                "done": done,
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
                "truncated": done,
            },
        },
        batch_size=[n],
    )
    buffer = UniformReplayBuffer(n, BATCH, device, torch.Generator().manual_seed(seed))
    buffer.extend(data)
    return buffer


def contenders(device: str, compile: bool = False) -> dict[str, Callable[[], object]]:
    overrides = [*ZOO_REACH, f"optim.compile={str(compile).lower()}"]
    config = apply_overrides(TrainConfig(device=device), overrides)
    specs = EnvSpecs(OBS + GOAL, Bounded(-1.0, 1.0, (ACT,), device=device))
    updater = build_algorithm(config, specs).updater
    buffer = goal_buffer(device)
    generator = torch.Generator(device=device).manual_seed(1)
    reward = distance_threshold_reward(0.05)
    relabeller = HindsightRelabeller(reward, GOAL, EPISODE, compile=compile)
    normalizer = RunningNormalizer(OBS + GOAL).to(device)
    normalizer.update(buffer.data[:STORED]["observation"])
    batch = buffer.sample()
    noise_key = updater.loss.tensor_keys.action_noise

    def update() -> None:
        step_batch = batch.clone()
        step_batch.set(("next", noise_key), torch.randn(BATCH, ACT, device=device))
        step_batch.set(noise_key, torch.randn(BATCH, ACT, device=device))
        updater.step(step_batch)

    timed = {
        "sample": buffer.sample,
        "clone": batch.clone,  # relabel and normalize are timed on a clone of the batch
        "relabel": lambda: relabeller.relabel(batch.clone(), buffer, generator),
        "normalize": lambda: normalizer.normalize_batch(batch.clone()),
        "loop_batch": lambda: relabeller.sample(buffer, generator, normalizer),
        "update": update,
    }
    if importlib.util.find_spec("panda_gym") is not None:
        from tqc_rl.goals import env_reward_fn, make_goal_env

        env = make_goal_env("PandaReach-v3", seed=0)
        with_env = HindsightRelabeller(env_reward_fn(env), GOAL, EPISODE)
        timed["relabel_env_reward"] = lambda: with_env.relabel(batch.clone(), buffer, generator)
    return timed


def synchronize(device: str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7, help="interleaved timing rounds")
    parser.add_argument("--batches", type=int, default=50, help="calls per round and contender")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--compile", action="store_true", help="the compiled update (recipes')")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # as the goal recipes (num_threads=1)
    timed = contenders(args.device, args.compile)
    for step in timed.values():  # warm-up (Adam's lazy state, allocator)
        for _ in range(3):
            step()
    seconds: dict[str, list[float]] = {name: [] for name in timed}
    for _ in range(args.rounds):
        for name, step in timed.items():
            synchronize(args.device)
            start = time.perf_counter()
            for _ in range(args.batches):
                step()
            synchronize(args.device)
            seconds[name].append((time.perf_counter() - start) / args.batches)
    medians = {name: statistics.median(values) * 1e6 for name, values in seconds.items()}
    if args.json:
        print(json.dumps({name: round(value, 1) for name, value in medians.items()}))
        return
    print(f"{'per batch of 256':<20}{'us (median)':>12}{'/ update':>10}")
    for name, value in medians.items():
        print(f"{name:<20}{value:>12.1f}{value / medians['update']:>10.3f}")


if __name__ == "__main__":
    main()

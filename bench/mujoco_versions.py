"""Seeded rollouts of the Fetch and locomotion tasks, to compare MuJoCo releases.

Each task is reset with seed 0 and stepped 50 times (or to its episode's end) with actions
from ``numpy.random.default_rng(0)``; ``dump`` saves the observations (a goal env's Dict
keys, sorted, concatenated) and rewards, ``compare`` prints the largest absolute
differences between two dumps. Another MuJoCo release runs from a folder of its own put
first on ``PYTHONPATH``::

    pip install --no-deps --target /tmp/mj311 mujoco==3.11.0
    PYTHONPATH=/tmp/mj311 python -m bench.mujoco_versions dump mj311.npz
    python -m bench.mujoco_versions dump mj41.npz --patch     # the installed MuJoCo
    python -m bench.mujoco_versions compare mj311.npz mj41.npz

``--patch`` applies :func:`tqc_rl.goals.fetch_compat.patch_fetch_joint_types` first
(without it the Fetch tasks fail on MuJoCo >= 3.12). Not a test.
"""

from __future__ import annotations

import argparse

import gymnasium
import numpy as np

TASKS = ("FetchReach-v4", "FetchPush-v4", "Hopper-v5", "HalfCheetah-v5")
STEPS = 50


def rollout(env_id: str) -> tuple[np.ndarray, np.ndarray]:
    """Observations ``[T, D]`` and rewards ``[T]`` of the seeded rollout of ``env_id``."""
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    generator = np.random.default_rng(0)
    observations, rewards = [], []
    for _ in range(STEPS):
        space = env.action_space
        action = generator.uniform(space.low, space.high).astype(np.float32)
        observation, reward, terminated, truncated, _ = env.step(action)
        if isinstance(observation, dict):
            observation = np.concatenate([observation[key] for key in sorted(observation)])
        observations.append(observation)
        rewards.append(reward)
        if terminated or truncated:
            break
    env.close()
    return np.array(observations), np.array(rewards)


def dump(path: str, patch: bool) -> None:
    import gymnasium_robotics
    import mujoco

    gymnasium.register_envs(gymnasium_robotics)
    if patch:
        from tqc_rl.goals.fetch_compat import patch_fetch_joint_types

        patch_fetch_joint_types()
    print(f"mujoco {mujoco.__version__}, gymnasium {gymnasium.__version__}")
    arrays = {}
    for env_id in TASKS:
        try:
            arrays[env_id], arrays[f"{env_id}/reward"] = rollout(env_id)
            print(f"{env_id}: {len(arrays[env_id])} steps")
        except Exception as error:  # a release the task does not run on: say so, go on
            print(f"{env_id}: FAILED, {type(error).__name__} {error}")
    np.savez(path, **arrays)


def compare(first: str, second: str) -> None:
    a, b = np.load(first), np.load(second)
    for env_id in TASKS:
        if env_id not in a or env_id not in b:
            print(f"{env_id}: missing from one of the dumps")
            continue
        length = min(len(a[env_id]), len(b[env_id]))
        observation = np.abs(a[env_id][:length] - b[env_id][:length]).max()
        reward = np.abs(a[f"{env_id}/reward"][:length] - b[f"{env_id}/reward"][:length]).max()
        print(f"{env_id}: max |obs diff| {observation:.2g}, max |reward diff| {reward:.2g}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    dumping = commands.add_parser("dump")
    dumping.add_argument("path")
    dumping.add_argument("--patch", action="store_true")
    comparing = commands.add_parser("compare")
    comparing.add_argument("first")
    comparing.add_argument("second")
    args = parser.parse_args()
    if args.command == "dump":
        dump(args.path, args.patch)
    else:
        compare(args.first, args.second)


if __name__ == "__main__":
    main()

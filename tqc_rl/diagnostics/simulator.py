"""Snapshots of a Gymnasium MuJoCo environment that restore it exactly.

:func:`capture_state` copies what the environment carries from one step to the next
(:class:`SimulatorState`) and :func:`restore_state` puts it back, into the same or another
environment of the same id, so that a rollout from the snapshot is bitwise the one the
original environment would have run.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import gymnasium
import mujoco
from gymnasium.envs.mujoco import MujocoEnv
from gymnasium.wrappers import TimeLimit


def time_limit(env: gymnasium.Env) -> TimeLimit:
    """The ``TimeLimit`` wrapper of ``env`` (it counts the steps to the time limit)."""
    wrapper = env
    while isinstance(wrapper, gymnasium.Wrapper):
        if isinstance(wrapper, TimeLimit):
            return wrapper
        wrapper = wrapper.env
    raise ValueError(f"env must have a TimeLimit wrapper (gymnasium.make adds it), got {env}")


def check_mujoco(env: gymnasium.Env) -> MujocoEnv:
    """``env.unwrapped`` if it is a Gymnasium MuJoCo environment, else ``ValueError``."""
    if not isinstance(env.unwrapped, MujocoEnv):
        raise ValueError(
            f"overestimation needs a Gymnasium MuJoCo environment (simulator state to restore), "
            f"got {env.unwrapped.spec.id if env.unwrapped.spec else type(env.unwrapped).__name__}"
        )
    return env.unwrapped


@dataclass(frozen=True)
class SimulatorState:
    """Everything a Gymnasium MuJoCo environment carries from one step to the next.

    ``qpos`` and ``qvel`` alone (``MujocoEnv.set_state``) are not enough for an exact
    restart: MuJoCo's constraint solver starts from ``qacc_warmstart``, and Ant and
    Humanoid read body positions that ``mj_step`` left from its last substep. So the
    whole ``MjData`` is copied, with the environment's RNG and the ``TimeLimit``'s step
    count (``elapsed_steps``), so that a rollout ends at the same time limit.
    """

    data: mujoco.MjData
    np_random_state: dict[str, Any]
    elapsed_steps: int


def capture_state(env: gymnasium.Env) -> SimulatorState:
    """Snapshot of ``env`` (a ``gymnasium.make`` MuJoCo env) that :func:`restore_state` restores."""
    simulator = check_mujoco(env)
    return SimulatorState(
        data=copy.copy(simulator.data),
        np_random_state=copy.deepcopy(simulator.np_random.bit_generator.state),
        elapsed_steps=time_limit(env)._elapsed_steps,
    )


def restore_state(env: gymnasium.Env, state: SimulatorState) -> None:
    """Put ``env`` (reset at least once, same environment id) exactly into ``state``."""
    simulator = check_mujoco(env)
    mujoco.mj_copyData(simulator.data, simulator.model, state.data)
    simulator.np_random.bit_generator.state = copy.deepcopy(state.np_random_state)
    time_limit(env)._elapsed_steps = state.elapsed_steps

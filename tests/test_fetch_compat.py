"""tqc_rl.goals.fetch_compat: Gymnasium-Robotics' Fetch tasks build and step on any MuJoCo."""

from __future__ import annotations

import numpy as np
import pytest

gymnasium_robotics = pytest.importorskip("gymnasium_robotics")

import gymnasium  # noqa: E402
import mujoco  # noqa: E402
from gymnasium_robotics.utils import mujoco_utils  # noqa: E402

from tqc_rl.goals.fetch_compat import joint_types_compare, patch_fetch_joint_types  # noqa: E402


def test_a_fetch_reach_rollout_runs_after_the_patch():
    patch_fetch_joint_types()  # (perhaps done before, by another test)
    assert patch_fetch_joint_types() is False  # once
    assert (mujoco_utils.mujoco is not mujoco) == (not joint_types_compare())  # where needed
    joint_types = mujoco_utils.mujoco.mjtJoint
    for name, member in mujoco.mjtJoint.__members__.items():
        assert getattr(joint_types, name) == int(member)
    assert mujoco_utils.mujoco.mj_name2id is mujoco.mj_name2id  # the rest is mujoco's

    gymnasium.register_envs(gymnasium_robotics)
    env = gymnasium.make("FetchReach-v4")
    obs, _ = env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(50):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert truncated and not terminated  # the 50-step time limit
    assert obs["observation"].shape == (10,) and np.isfinite(obs["observation"]).all()
    assert reward in (-1.0, 0.0) and info["is_success"] in (0.0, 1.0)
    joint = "robot0:slide0"  # a slide joint: the assertion that failed
    qpos = mujoco_utils.get_joint_qpos(env.unwrapped.model, env.unwrapped.data, joint)
    assert qpos.shape == (1,)
    env.close()

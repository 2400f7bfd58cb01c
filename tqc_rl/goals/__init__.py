"""Goal-conditioned TQC: goal envs, hindsight relabelling, success rate, normalisation.

The training loop uses them for a goal env (``her.*``, ``networks.normalize_observations``);
see ``docs/goals.md``.
"""

from tqc_rl.goals.env import (
    GOAL_KEYS,
    SUCCESS_KEY,
    SuccessReader,
    distance_threshold_reward,
    distance_threshold_success,
    env_reward_fn,
    goal_dim,
    goal_observation,
    goal_reward_fn,
    goal_terminated_fn,
    is_goal_env,
    make_any_env,
    make_goal_env,
    max_episode_steps,
    register_goal_envs,
)
from tqc_rl.goals.her import HER_KEYS, STRATEGIES, HindsightRelabeller
from tqc_rl.goals.normalize import RunningNormalizer, normalized_policy
from tqc_rl.goals.success import episode_success, evaluate_success, success_rate

__all__ = [
    "GOAL_KEYS",
    "HER_KEYS",
    "STRATEGIES",
    "SUCCESS_KEY",
    "HindsightRelabeller",
    "RunningNormalizer",
    "SuccessReader",
    "distance_threshold_reward",
    "distance_threshold_success",
    "env_reward_fn",
    "episode_success",
    "evaluate_success",
    "goal_dim",
    "goal_observation",
    "goal_reward_fn",
    "goal_terminated_fn",
    "is_goal_env",
    "make_any_env",
    "make_goal_env",
    "max_episode_steps",
    "normalized_policy",
    "register_goal_envs",
    "success_rate",
]

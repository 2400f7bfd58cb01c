"""Environments and the exactly-resumable transition stream of the training loop."""

from __future__ import annotations

from typing import Any

import gymnasium
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded
from torchrl.envs import Compose, DoubleToFloat, GymEnv, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import step_mdp

# The leaves of a transition the replay buffer keeps (what TD-style losses read).
TRANSITION_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)


def make_env(env_id: str, seed: int, **gym_kwargs: Any) -> TransformedEnv:
    """A seeded TorchRL ``GymEnv`` with float32 observations, episode reward and step count.

    ``terminated`` and ``truncated`` (Gymnasium's time limit) stay separate entries; only
    ``terminated`` stops bootstrapping in the losses. Raises ``ValueError`` for an id that
    Gymnasium does not know or an environment whose actions are not a continuous box.
    """
    try:
        gymnasium.spec(env_id)
    except gymnasium.error.Error as error:
        raise ValueError(f"env.id: unknown Gymnasium environment {env_id!r} ({error})") from None
    env = TransformedEnv(
        GymEnv(env_id, **gym_kwargs),
        Compose(DoubleToFloat(), StepCounter(), RewardSum()),
    )
    action_spec = env.action_spec
    if not isinstance(action_spec, Bounded) or not action_spec.dtype.is_floating_point:
        env.close()
        raise ValueError(
            f"env.id: {env_id!r} has a {type(action_spec).__name__} action space; TQC needs a "
            "continuous (Box) action space"
        )
    env.set_seed(seed)
    return env


def gym_rng_state(env: TransformedEnv) -> dict:
    """State of the Gymnasium environment's ``np_random`` (draws the reset noise)."""
    return env.base_env._env.unwrapped.np_random.bit_generator.state


def set_gym_rng_state(env: TransformedEnv, state: dict) -> None:
    env.base_env._env.unwrapped.np_random.bit_generator.state = state


class TransitionStream:
    """Steps one environment, resetting it at episode ends, and can resume exactly.

    This is what a TorchRL collector with ``frames_per_batch=1`` does
    (``env.step`` + ``step_mdp`` + reset on ``done``), written out because a collector
    cannot checkpoint the simulator. The checkpointed state is the carried tensordict,
    the current episode's actions and the Gymnasium RNG state before that episode's
    reset; :meth:`load_state_dict` restores the RNG, resets and replays the actions
    (MuJoCo is deterministic), which rebuilds the simulator state bit for bit, derived
    quantities and time-limit counter included, then checks it against the saved one.

    Args:
        env: an environment from :func:`make_env`.
    """

    def __init__(self, env: TransformedEnv) -> None:
        self.env = env
        self._start_episode()

    def _start_episode(self) -> None:
        self._episode_rng = gym_rng_state(self.env)
        self._episode_actions: list[torch.Tensor] = []
        self.current = self.env.reset()

    def restart(self) -> None:
        """Abandon the current episode and reset the environment."""
        self._start_episode()

    def step(self, action: torch.Tensor) -> TensorDictBase:
        """Apply ``action`` ``[A]``; return the transition (with its ``"next"`` entry)."""
        transition = self.env.step(self.current.clone(False).set("action", action))
        self._episode_actions.append(action)
        if transition["next", "done"].any():
            self._start_episode()
        else:
            self.current = step_mdp(transition)
        return transition

    def state_dict(self) -> dict:
        actions = self._episode_actions
        action_shape = self.env.action_spec.shape
        return {
            "current": self.current.to_dict(),
            "episode_rng": self._episode_rng,
            "episode_actions": torch.stack(actions) if actions else torch.empty(0, *action_shape),
        }

    def load_state_dict(self, state: dict) -> None:
        set_gym_rng_state(self.env, state["episode_rng"])
        self._start_episode()
        for action in state["episode_actions"]:
            transition = self.env.step(self.current.clone(False).set("action", action))
            self._episode_actions.append(action)
            self.current = step_mdp(transition)
        saved = TensorDict(state["current"], batch_size=[])
        if (saved != self.current.select(*saved.keys(True, True))).any():
            raise ValueError(
                "the environment replayed from the checkpoint does not match the saved state "
                "(was the environment or its version changed?)"
            )

"""Environments and the exactly-resumable transition stream of the training loop.

Every environment acts in ``[-1, 1]`` per action dimension, as in the official TQC code
(which wraps Gymnasium envs in ``RescaleAction(env, -1, 1)``): the policy samples, and the
critics and the replay buffer see, unit-space actions, and :func:`scale_unit_action` maps
them to the environment's own bounds. So the default target entropy ``-dim(A)`` means the
same constraint in every environment.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Bounded
from torchrl.envs import (
    ActionScaling,
    Compose,
    DoubleToFloat,
    GymEnv,
    RewardSum,
    StepCounter,
    TransformedEnv,
)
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


def scale_unit_action(action: Tensor, low: Tensor, high: Tensor) -> Tensor:
    """Map a unit-space action ``[..., A]`` in ``[-1, 1]`` to ``[low, high]`` (``[A]`` each).

    ``low + (action + 1) * (high - low) / 2``, with ``-1`` and ``1`` (and anything beyond)
    mapped to ``low`` and ``high`` exactly, so a saturated policy reaches the bound.
    """
    scaled = low + (action + 1) * (0.5 * (high - low))
    return torch.where(action >= 1, high, torch.where(action <= -1, low, scaled))


class UnitActionScaling(ActionScaling):
    """TorchRL's :class:`~torchrl.envs.ActionScaling` to ``[-1, 1]``, saturation-exact.

    The policy-to-env map is :func:`scale_unit_action` (bounds hit exactly), the rest
    (the ``[-1, 1]`` action spec, the env-to-policy map) is ``ActionScaling``'s.

    Args:
        spec: the environment's own bounded action spec ``[A]``.
    """

    def __init__(self, spec: Bounded) -> None:
        super().__init__()
        self.register_buffer("env_low", spec.space.low.clone())
        self.register_buffer("env_high", spec.space.high.clone())

    def _inv_apply_transform(self, action: Tensor) -> Tensor:
        self._ensure_initialized()
        self._check_dim(action)
        low, high = self.env_low.to(action.device), self.env_high.to(action.device)
        return scale_unit_action(action, low, high)


class UnitActionWrapper(gymnasium.ActionWrapper):
    """A Gymnasium env acting in ``[-1, 1]`` (:func:`scale_unit_action`), for raw rollouts."""

    def __init__(self, env: gymnasium.Env) -> None:
        super().__init__(env)
        space = env.action_space
        self._low, self._high = torch.as_tensor(space.low), torch.as_tensor(space.high)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, space.shape, space.dtype)

    def action(self, action: np.ndarray) -> np.ndarray:
        unit = torch.as_tensor(np.asarray(action, dtype=self._low.numpy().dtype))
        return scale_unit_action(unit, self._low, self._high).numpy()


def _check_env_id(env_id: str) -> None:
    try:
        gymnasium.spec(env_id)
    except gymnasium.error.Error as error:
        raise ValueError(f"env.id: unknown Gymnasium environment {env_id!r} ({error})") from None


def make_gym_env(env_id: str, **make_kwargs: Any) -> gymnasium.Env:
    """``gymnasium.make(env_id)`` acting in ``[-1, 1]`` (:class:`UnitActionWrapper`).

    The environment the diagnostics step directly; the same action map as :func:`make_env`.
    """
    _check_env_id(env_id)
    env = gymnasium.make(env_id, **make_kwargs)
    if not isinstance(env.action_space, gymnasium.spaces.Box):
        env.close()
        raise ValueError(f"env.id: {env_id!r} has no continuous (Box) action space")
    return UnitActionWrapper(env)


def make_env(env_id: str, seed: int, **gym_kwargs: Any) -> TransformedEnv:
    """A seeded TorchRL ``GymEnv`` acting in ``[-1, 1]``, with float32 observations,
    episode reward and step count.

    The action spec is ``[-1, 1]``; :class:`UnitActionScaling` maps actions to the
    environment's bounds. ``terminated`` and ``truncated`` (Gymnasium's time limit) stay
    separate entries; only ``terminated`` stops bootstrapping in the losses. Raises
    ``ValueError`` for an id that Gymnasium does not know or an environment whose actions
    are not a continuous box.
    """
    _check_env_id(env_id)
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
    env.append_transform(UnitActionScaling(action_spec))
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

"""Environments, and the episode record that lets the training env resume exactly.

Every environment acts in ``[-1, 1]`` per action dimension, as in the official TQC code
(which wraps Gymnasium envs in ``RescaleAction(env, -1, 1)``): the policy samples, and the
critics and the replay buffer see, unit-space actions, and :func:`scale_unit_action` maps
them to the environment's own bounds. So the default target entropy ``-dim(A)`` means the
same constraint in every environment.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    GymWrapper,
    RewardSum,
    StepCounter,
    Transform,
    TransformedEnv,
)
from torchrl.envs.utils import step_mdp

SUCCESS_KEY = "is_success"  # a goal env's success flag (tqc_rl.goals.SuccessReader)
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


class UnitActionWrapper(gymnasium.ActionWrapper):
    """A Gymnasium env acting in ``[-1, 1]`` (:func:`scale_unit_action`): the training and
    evaluation envs' (:func:`make_env`) and the diagnostics' raw rollouts'
    (:func:`make_gym_env`)."""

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


def make_env(
    env_id: str,
    seed: int,
    wrapper: Callable[[gymnasium.Env], gymnasium.Env] | None = None,
    **gym_kwargs: Any,
) -> TransformedEnv:
    """A seeded TorchRL ``GymWrapper`` of ``gymnasium.make(env_id, **gym_kwargs)`` (wrapped
    by ``wrapper`` when given) acting in ``[-1, 1]``, with float32 observations, episode
    reward and step count.

    The action spec is ``[-1, 1]``; :class:`UnitActionWrapper`, on the Gymnasium env, maps
    actions to the environment's bounds (a TorchRL ``ActionScaling`` transform costs about
    0.1 ms more per step: docs/performance.md). ``terminated`` and ``truncated``
    (Gymnasium's time limit) stay separate entries; only ``terminated`` stops bootstrapping
    in the losses. Raises ``ValueError`` for an id that Gymnasium does not know or an
    environment whose actions are not a continuous box.
    """
    _check_env_id(env_id)
    gym_env = gymnasium.make(env_id, **gym_kwargs)
    space = gym_env.action_space
    if not isinstance(space, gymnasium.spaces.Box) or not np.issubdtype(space.dtype, np.floating):
        gym_env.close()
        raise ValueError(
            f"env.id: {env_id!r} has a {type(space).__name__} action space; TQC needs a "
            "continuous (Box) action space"
        )
    gym_env = UnitActionWrapper(gym_env if wrapper is None else wrapper(gym_env))
    env = TransformedEnv(GymWrapper(gym_env), Compose(DoubleToFloat(), StepCounter(), RewardSum()))
    env.set_seed(seed)
    return env


def env_seed(seed: int, index: int) -> int:
    """The seed of a run's training env ``index`` (``env.num_envs``): ``seed`` for the first,
    then numbers drawn from NumPy's ``SeedSequence([seed, index])``, so that the envs of
    one run and those of the runs of nearby seeds do not share streams (``seed + index``
    would give seed 0's second env seed 1's first)."""
    if index == 0:
        return seed
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def gymnasium_env(env: TransformedEnv) -> gymnasium.Env:
    """The unwrapped Gymnasium env under a TorchRL env of :func:`make_env` (TorchRL's
    wrappers hand attribute reads they do not define to the env they wrap)."""
    return env.base_env.unwrapped


def gym_rng_state(env: TransformedEnv) -> dict:
    """State of the Gymnasium environment's ``np_random`` (draws the reset noise)."""
    return gymnasium_env(env).np_random.bit_generator.state


def set_gym_rng_state(env: TransformedEnv, state: dict) -> None:
    gymnasium_env(env).np_random.bit_generator.state = state


class EpisodeReplay(Transform):
    """Records the current episode so that a fresh environment can be rebuilt exactly.

    A simulator cannot be saved as tensors; this transform, appended to the env, makes
    its episode part of the env's ``state_dict`` (as the module's extra state): the
    Gymnasium RNG state before the current episode's reset, the episode's actions
    ``[T, A]`` as they reach this transform, and the current observation entries.
    :meth:`set_extra_state` only stores them; the next reset of the env restores the RNG,
    resets and replays the actions through the transforms before this one (MuJoCo is
    deterministic), which rebuilds the simulator bit for bit, derived quantities and
    time-limit counter included, returns the replayed current tensordict as the reset's
    output and checks it against the saved one. To resume: ``env.load_state_dict(state)``,
    then ``env.reset()``.
    """

    def __init__(self) -> None:
        super().__init__(in_keys=[], out_keys=[])
        self._episode_rng: dict | None = None
        self._episode_actions: list[Tensor] = []
        self._current: TensorDictBase | None = None
        self._pending: dict | None = None

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase | None:
        if self._pending is not None:
            set_gym_rng_state(self.parent, self._pending["episode_rng"])
        self._episode_rng = gym_rng_state(self.parent)
        self._episode_actions = []
        return tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        pending, self._pending = self._pending, None
        if pending is not None:
            parent = self.parent
            for action in pending["episode_actions"]:
                transition = parent.step(tensordict_reset.clone(False).set("action", action))
                self._episode_actions.append(action)
                tensordict_reset = step_mdp(transition)
            saved = TensorDict(pending["current"], batch_size=tensordict_reset.batch_size)
            if (saved != tensordict_reset.select(*saved.keys(True, True))).any():
                raise ValueError(
                    "the environment replayed from the checkpoint does not match the saved "
                    "state (was the environment or its version changed?)"
                )
        self._current = tensordict_reset
        return tensordict_reset

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._episode_actions.append(tensordict["action"])
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._current = next_tensordict
        return next_tensordict

    def get_extra_state(self) -> dict:
        actions = self._episode_actions
        action_shape = self.parent.action_spec.shape
        return {
            "episode_rng": self._episode_rng,
            "episode_actions": torch.stack(actions) if actions else torch.empty(0, *action_shape),
            "current": self._current.exclude(*self.parent.reward_keys).to_dict(),
        }

    def set_extra_state(self, state: dict) -> None:
        self._pending = state

"""The training env step through the Gymnasium env itself, without TorchRL's step machinery.

TorchRL's ``env.step_and_maybe_reset`` adds a few hundred microseconds per step on a CPU
to the simulator's own cost (docs/performance.md, "Per-step costs of the loop"): spec
checks, each transform's tensordict calls, ``step_mdp``. :class:`GymStepper` gives its
transition and next state, entry for entry, from one Gymnasium step and a few tensor
operations; an episode's end still resets through TorchRL's ``env.maybe_reset``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import TransformedEnv

from tqc_rl.train.evaluate import GymLoop, gym_loop

NO_BATCH = torch.Size([])  # one env's step: a TensorDict without batch dimensions


class GymStepper:
    """``env.step_and_maybe_reset(state)`` of a training env (:func:`gym_stepper`), stepped
    through its Gymnasium env.

    The same transition (``state`` with its ``"next"`` entries) and next state as TorchRL's,
    key for key, dtype, shape and value (tests/test_gym_step.py), and the same record in
    the env's :class:`~tqc_rl.train.env.EpisodeReplay` (so checkpoints and resume are
    unchanged): the next entries are the observation's (:meth:`GymLoop.entries`), the
    reward, ``done``/``terminated``/``truncated`` as Gymnasium says, the step counts and
    episode returns advanced, and what the info readers write (``is_success``).

    Args:
        env: the TorchRL env, used for the resets at episodes' ends.
        loop: its :class:`~tqc_rl.train.evaluate.GymLoop`, with an ``EpisodeReplay``.
    """

    def __init__(self, env: TransformedEnv, loop: GymLoop) -> None:
        self.env, self.loop = env, loop
        self.reward_key = loop.base.reward_key

    def step_and_maybe_reset(self, state: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """One step from ``state`` ``[]`` (with its unit ``action``): the transition, and
        the next state (after a reset where the episode ended)."""
        loop, base = self.loop, self.loop.base
        unit_action = state.get("action")
        observation, reward, terminated, truncated, done, info = loop.step(unit_action)
        terminated, truncated, done, _ = base.read_done(
            terminated=terminated, truncated=truncated, done=done
        )
        entries = loop.entries(observation, reward)
        for key in loop.step_count_keys:
            entries[key] = state.get(key) + 1
        for reward_key, sum_key in loop.reward_sums:
            entries[sum_key] = state.get(sum_key) + entries[reward_key]
        entries.update(done=done, terminated=terminated, truncated=truncated)
        next_entries = loop.read_info(info, TensorDict._new_unsafe(entries, batch_size=NO_BATCH))
        loop.replay.record_step(unit_action, next_entries)
        transition = state.set("next", next_entries)
        next_state = next_entries.exclude(self.reward_key).set("action", unit_action)
        if bool(done.any()):
            next_state = self.env.maybe_reset(next_state)
        return transition, next_state


def gym_stepper(env: TransformedEnv) -> GymStepper | None:
    """A :class:`GymStepper` of ``env`` where its transforms allow (those of
    :func:`~tqc_rl.goals.env.make_any_env` with an
    :class:`~tqc_rl.train.env.EpisodeReplay` last, :func:`~tqc_rl.train.evaluate.gym_loop`),
    else ``None`` (step it through TorchRL)."""
    loop = gym_loop(env)
    if loop is None or loop.replay is None:
        return None
    return GymStepper(env, loop)

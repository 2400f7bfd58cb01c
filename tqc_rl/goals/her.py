"""Hindsight experience replay (Andrychowicz et al., 2017) on the project's replay buffer.

Relabelling happens at sample time, on a uniform batch of a round-robin
``TensorDictReplayBuffer(LazyTensorStorage)`` (the one the training loop checkpoints in
shard files), as stable-baselines3's ``HerReplayBuffer`` does it: each transition is
relabelled with probability ``her_ratio = 1 - 1 / (1 + n_sampled_goal)``; its new goal is
the ``("next", "achieved_goal")`` of a transition of the same episode, drawn by the
strategy; the goal part (the last ``goal_dim`` entries) of ``observation`` and
``("next", "observation")`` is replaced and the reward recomputed with ``reward_fn``.
From the loop's :class:`~tqc_rl.train.replay_buffer.UniformReplayBuffer`,
:meth:`HindsightRelabeller.sample` gathers, relabels and (with a normaliser) normalises a
batch in one call, :func:`sampled_entries`.

* ``future``: a transition from this one to the episode's end, uniformly (this one
  included);
* ``final``: the episode's last transition;
* ``episode``: any transition of the episode, uniformly.

Episode bounds come from what each transition holds when it is stored (the buffer is
append-only, :class:`~tqc_rl.train.replay_store.ReplayShards`, so nothing is written back
when an episode ends): its ``step_count``, the step's index in its episode (0 after a
reset, :class:`~torchrl.envs.StepCounter`). An episode ends at the transition after which
the next stored one has ``step_count`` 0 (a reset, whether the episode was done or a
dropped step restarted it), or at the last one written; the end is looked for in a fixed
window of ``max_episode_steps`` slots. So relabelling is fixed-size gathers, no
``nonzero``, no host sync, and reads nothing but the storage and the write count: a
resumed run relabels exactly as the original. Only slots not overwritten yet count (the
storage wraps). Every random number comes from the ``generator`` passed.

With ``num_envs`` = E envs collecting side by side (``env.num_envs``), each iteration
writes one transition of every env in env order, so env ``i``'s transitions are the slots
``i, i + E, i + 2E, ...`` (the capacity a multiple of E): the search steps E slots at a time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import TransformedEnv

from tqc_rl.goals.env import (
    GOAL_KEYS,
    RewardFn,
    TerminatedFn,
    goal_dim,
    goal_reward_fn,
    goal_terminated_fn,
    gymnasium_env,
    is_goal_env,
    max_episode_steps,
)
from tqc_rl.goals.normalize import RunningNormalizer, normalized
from tqc_rl.replay import INDEX_KEY, UniformReplayBuffer

STRATEGIES = ("future", "final", "episode")  # where a relabelled transition's goal comes from
# What a transition needs beyond tqc_rl.envs.TRANSITION_KEYS to be relabelled.
HER_KEYS = ("step_count", ("next", "achieved_goal"))
GOAL_KEY, REWARD_KEY = ("next", "achieved_goal"), ("next", "reward")
OBSERVATION_KEYS = ("observation", ("next", "observation"))  # the goal is their last entries
TERMINATED_KEY, TRUNCATED_KEY = ("next", "terminated"), ("next", "truncated")
DONE_KEY = ("next", "done")


@dataclass(frozen=True)
class HindsightRelabeller:
    """Relabels replay batches with hindsight goals (see the module docstring).

    Args:
        reward_fn: ``(achieved [B, G], desired [B, G]) -> reward [B, 1]``, the env's
            ``compute_reward`` (:func:`~tqc_rl.goals.env.goal_reward_fn`).
        goal_dim: ``G``, the goal part's size (the last entries of ``observation``).
        max_episode_steps: the longest episode (the env's time limit): how far the
            episode's bounds are looked for.
        strategy: ``future`` (default), ``final`` or ``episode``.
        n_sampled_goal: relabelled transitions per original one (default 4: 80%).
        terminated_fn: for an env that terminates an episode when its goal is reached
            (panda-gym 3), ``(achieved [B, G], desired [B, G]) -> [B, 1]`` bool: a
            relabelled transition's ``terminated`` (and ``done``) are recomputed with it,
            so that the critics do not bootstrap past a reached hindsight goal (nor stop
            at the original goal). ``None`` (default): they are kept as stored.
        compile: compute the relabelled entries (:func:`relabelled_entries`: the
            episode-bound search, the goals, rewards and terminations) through
            ``torch.compile``: the same numbers, a few fused kernels instead of a few dozen
            small operations.
        num_envs: E, the envs whose transitions the buffer interleaves (see the module
            docstring; the buffer's capacity must be a multiple of it).
    """

    reward_fn: RewardFn
    goal_dim: int
    max_episode_steps: int
    strategy: str = "future"
    n_sampled_goal: int = 4
    terminated_fn: TerminatedFn | None = None
    compile: bool = False
    num_envs: int = 1

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ValueError(
                f"strategy must be one of {', '.join(STRATEGIES)}, got {self.strategy!r}"
            )
        for name in ("n_sampled_goal", "goal_dim", "max_episode_steps", "num_envs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

    @classmethod
    def for_env(
        cls,
        env: TransformedEnv,
        strategy: str = "future",
        n_sampled_goal: int = 4,
        compile: bool = False,
        num_envs: int = 1,
    ) -> HindsightRelabeller:
        """The relabeller of a goal env (:func:`~tqc_rl.goals.env.make_goal_env`): its
        reward, goal size, time limit and termination on success.

        Raises ``ValueError`` naming ``her.enabled`` for an env that is not a goal env.
        """
        if not is_goal_env(env):
            raise ValueError(
                f"her.enabled=true needs a goal env (a Dict observation with "
                f"{', '.join(GOAL_KEYS)}), and {gymnasium_env(env).spec.id!r} is not one"
            )
        return cls(
            goal_reward_fn(env),
            goal_dim(env),
            max_episode_steps(env),
            strategy=strategy,
            n_sampled_goal=n_sampled_goal,
            terminated_fn=goal_terminated_fn(env),
            compile=compile,
            num_envs=num_envs,
        )

    @property
    def her_ratio(self) -> float:
        """The fraction of a batch relabelled: ``1 - 1 / (1 + n_sampled_goal)``."""
        return 1.0 - 1.0 / (1 + self.n_sampled_goal)

    def sample(
        self,
        buffer: UniformReplayBuffer | TensorDictReplayBuffer,
        generator: torch.Generator,
        normalizer: RunningNormalizer | None = None,
    ) -> TensorDictBase:
        """``buffer.sample()`` relabelled (:meth:`relabel`; ``buffer`` draws the indices), then,
        with ``normalizer``, its observations normalised
        (:meth:`~tqc_rl.goals.RunningNormalizer.normalize_batch`).

        From a :class:`~tqc_rl.replay.UniformReplayBuffer` the gather, the relabelling and
        the normalisation are one call (:func:`sampled_entries`, compiled with ``compile``):
        the same batch from the same draws, fewer small operations (docs/performance.md).
        """
        if not isinstance(buffer, UniformReplayBuffer):
            batch = self.relabel(buffer.sample(), buffer, generator)
            return batch if normalizer is None else normalizer.normalize_batch(batch)
        index = buffer.sample_index()
        data = buffer.data
        device = data.device
        draws = self._draws(index.shape[0], generator, device)
        scaling = None
        if normalizer is not None:
            scaling = (*normalizer.scaling(data.get("observation").dtype), normalizer.clip)
        stored = dict(data.items(include_nested=True, leaves_only=True))
        entries = _compiled_sampled_entries if self.compile else sampled_entries
        rows = entries(
            stored,
            index,
            torch.tensor(buffer.write_count, device=device),
            draws,
            scaling,
            goal_dim=self.goal_dim,
            **self._options(buffer.capacity),
        )
        rows[INDEX_KEY] = index  # fmt: skip
        return TensorDict(_nested(rows), batch_size=index.shape, device=device)

    def relabel(
        self,
        batch: TensorDictBase,
        buffer: UniformReplayBuffer | TensorDictReplayBuffer,
        generator: torch.Generator,
    ) -> TensorDictBase:
        """``batch`` ``[B]`` (sampled from ``buffer``, with its ``index``) relabelled in place
        (the goal entries of its observation tensors are overwritten).

        ``buffer`` is a :class:`~tqc_rl.replay.UniformReplayBuffer` or a TorchRL
        ``TensorDictReplayBuffer`` over a ``LazyTensorStorage`` written round-robin (read
        through its public ``storage[:]``, ``storage.max_size`` and ``write_count``; until
        it is full, its step counts and goals are copied to full size at each call).
        Draws ``2 B`` uniform numbers from ``generator`` whatever the batch: which
        transitions to relabel and where their goals come from.
        """
        step_count, goals, capacity, writes = _episode_columns(buffer)
        device = goals.device
        index = batch["index"].to(device).long()
        options = self._options(capacity)
        draws = self._draws(index.shape[0], generator, device)
        inputs = (*OBSERVATION_KEYS, GOAL_KEY, REWARD_KEY)
        if self.terminated_fn is not None:
            inputs += (TERMINATED_KEY, TRUNCATED_KEY)
        entries = _compiled_relabelled_entries if self.compile else relabelled_entries
        new = entries({key: batch.get(key) for key in inputs}, step_count, goals, index,
                      torch.tensor(writes, device=device), draws, goal_dim=self.goal_dim,
                      **options)  # fmt: skip
        for key, value in new.items():
            if key in OBSERVATION_KEYS:
                batch.get(key).copy_(value)  # in place: only the goal entries differ
            else:
                batch.set(key, value)
        return batch

    @staticmethod
    def _draws(size: int, generator: torch.Generator, device: torch.device) -> Tensor:
        """``[2, size]`` uniform draws from ``generator``, on ``device``: which transitions
        to relabel, and where their goals come from."""
        return torch.rand(2, size, generator=generator, device=generator.device).to(device)

    def _options(self, capacity: int) -> dict[str, Any]:
        """The keyword arguments of :func:`relabelled` for a buffer of ``capacity`` (a
        multiple of ``num_envs``, else ``ValueError``)."""
        if capacity % self.num_envs:
            raise ValueError(
                f"the buffer's capacity must be a multiple of num_envs ({self.num_envs}), "
                f"got {capacity}"
            )
        return {
            "capacity": capacity,
            "horizon": min(self.max_episode_steps, capacity // self.num_envs - 1),
            "strategy": self.strategy,
            "stride": self.num_envs,
            "her_ratio": self.her_ratio,
            "reward_fn": self.reward_fn,
            "terminated_fn": self.terminated_fn,
        }


def sampled_entries(
    stored: dict[NestedKey, Tensor],
    index: Tensor,
    writes: Tensor,
    draws: Tensor,
    scaling: tuple[Tensor, Tensor, float] | None,
    *,
    goal_dim: int,
    **options: Any,
) -> dict[NestedKey, Tensor]:
    """The entries of the batch ``[B]`` at the slots ``index`` of the storage's leaves
    ``stored`` (each ``[capacity, ...]``, with ``step_count``, ``("next",
    "achieved_goal")`` and ``index``), relabelled (:func:`relabelled_entries`, whose
    arguments ``writes``, ``draws``, ``goal_dim`` and ``options`` are) and, with
    ``scaling`` (mean ``[D]``, std ``[D]``, clip), their observations normalised as
    :class:`~tqc_rl.goals.RunningNormalizer` normalises them."""
    rows = {key: value[index] for key, value in stored.items()}
    step_count = stored["step_count"].reshape(options["capacity"])
    rows.update(relabelled_entries(rows, step_count, stored[GOAL_KEY], index, writes, draws,
                                   goal_dim=goal_dim, **options))  # fmt: skip
    if scaling is not None:
        for key in OBSERVATION_KEYS:
            rows[key] = normalized(rows[key], *scaling)
    return rows


def relabelled_entries(
    rows: dict[NestedKey, Tensor],
    step_count: Tensor,
    stored_goals: Tensor,
    index: Tensor,
    writes: Tensor,
    draws: Tensor,
    *,
    goal_dim: int,
    **options: Any,
) -> dict[NestedKey, Tensor]:
    """What relabelling replaces in a batch ``[B]`` whose entries are ``rows`` (both
    observations, ``("next", "achieved_goal")``, the reward and, with
    ``options["terminated_fn"]``, ``terminated`` and ``truncated``): both observations with
    their goal (last ``goal_dim`` entries) relabelled, the reward and, with
    ``terminated_fn``, ``terminated`` and ``done``. The rest as in :func:`relabelled`."""
    observations = [rows[key] for key in OBSERVATION_KEYS]
    terminated = rows[TERMINATED_KEY] if options["terminated_fn"] is not None else None
    goals, next_goals, reward, terminated = relabelled(
        step_count, stored_goals, index, writes, draws,
        *(observation[..., -goal_dim:] for observation in observations), rows[GOAL_KEY],
        rows[REWARD_KEY], terminated, **options,
    )  # fmt: skip
    new = {
        key: torch.cat([observation[..., :-goal_dim], goal], dim=-1)
        for key, observation, goal in zip(OBSERVATION_KEYS, observations, (goals, next_goals))
    }
    new[REWARD_KEY] = reward
    if terminated is not None:
        new[TERMINATED_KEY] = terminated
        new[DONE_KEY] = terminated | rows[TRUNCATED_KEY]
    return new


def relabelled(
    step_count: Tensor,
    stored_goals: Tensor,
    index: Tensor,
    writes: Tensor,
    draws: Tensor,
    goals: Tensor,
    next_goals: Tensor,
    achieved: Tensor,
    reward: Tensor,
    terminated: Tensor | None,
    *,
    capacity: int,
    horizon: int,
    strategy: str,
    stride: int,
    her_ratio: float,
    reward_fn: RewardFn,
    terminated_fn: TerminatedFn | None,
) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
    """The relabelled entries of a batch ``[B]``: its goals ``[B, G]`` (of
    ``observation`` and ``("next", "observation")``), ``reward`` ``[B, 1]`` and, with
    ``terminated_fn``, ``terminated`` ``[B, 1]``; each transition's own where
    ``draws[0] >= her_ratio``, else those of the goal :func:`goal_sources` finds with
    ``draws[1]`` in ``stored_goals`` ``[capacity, G]`` (the storage's achieved goals).

    ``achieved`` ``[B, G]`` are the batch's achieved goals, ``terminated`` its flags
    (``None`` without ``terminated_fn``); the rest as in
    :func:`goal_sources`. Nothing is written: :meth:`HindsightRelabeller.relabel` writes.
    """
    mask = (draws[0] < her_ratio).to(goals.device).unsqueeze(-1)
    source = goal_sources(step_count, index, writes, draws[1], capacity, horizon, strategy,
                          stride)  # fmt: skip
    goal = stored_goals[source].to(goals.device)
    goals = torch.where(mask, goal.to(goals.dtype), goals)
    next_goals = torch.where(mask, goal.to(next_goals.dtype), next_goals)
    new_reward = reward_fn(achieved, goal).to(reward.dtype).reshape(reward.shape)
    reward = torch.where(mask, new_reward, reward)
    if terminated_fn is not None:
        reached = terminated_fn(achieved, goal).reshape(terminated.shape)
        terminated = torch.where(mask, reached, terminated)
    return goals, next_goals, reward, terminated


def goal_sources(
    step_count: Tensor,
    index: Tensor,
    writes: Tensor,
    uniform: Tensor,
    capacity: int,
    horizon: int,
    strategy: str,
    stride: int = 1,
) -> Tensor:
    """The slots ``[B]`` whose ``("next", "achieved_goal")`` are the goals of the
    transitions at ``index`` ``[B]``, drawn by ``strategy`` with ``uniform`` ``[B]`` in
    ``[0, 1)``, among the transitions of each one's episode (the module docstring).

    ``step_count`` ``[capacity]`` is the storage's, ``writes`` the buffer's write count (a
    0-d tensor, so that a compiled version does not specialise on it), ``horizon`` the
    longest episode that is looked for (``< capacity / stride``), ``stride`` the slots
    between two transitions of one env (``num_envs``).
    """
    steps = torch.arange(1, horizon + 1, device=index.device) * stride
    # writes from each sampled slot's last write on (itself included), in [1, capacity]
    remaining = writes % capacity - index
    remaining = torch.where(remaining > 0, remaining, remaining + capacity)
    # the episode goes on to slot k while slot k holds a later write of the episode
    later = step_count.take(_wrap(index.unsqueeze(-1) + steps, capacity))  # [B, H]
    stop = (later == 0) | (steps >= remaining.unsqueeze(-1))
    stop[:, -1] = True
    n_future = stop.int().argmax(dim=-1) + 1  # this transition to the episode's end
    if strategy == "final":
        offset = n_future - 1
    elif strategy == "future":
        offset = (uniform * n_future).long().clamp_max(n_future - 1)
    else:  # episode: the earlier transitions of the episode that are not overwritten
        earlier = (writes.clamp_max(capacity) - remaining) // stride
        n_past = torch.minimum(step_count.take(index), earlier)
        total = n_past + n_future
        offset = (uniform * total).long().clamp_max(total - 1) - n_past
    return _wrap(index + offset * stride, capacity)


_compiled_relabelled_entries = torch.compile(relabelled_entries, dynamic=False)
_compiled_sampled_entries = torch.compile(sampled_entries, dynamic=False)


def _episode_columns(
    buffer: UniformReplayBuffer | TensorDictReplayBuffer,
) -> tuple[Tensor, Tensor, int, int]:
    """The buffer's ``step_count`` ``[capacity]`` and ``("next", "achieved_goal")``
    ``[capacity, G]`` by slot, its capacity and its write count."""
    if isinstance(buffer, UniformReplayBuffer):
        data, capacity = buffer.data, buffer.capacity
        return (
            data.get("step_count").reshape(capacity),
            data.get(GOAL_KEY),
            capacity,
            buffer.write_count,
        )
    capacity, stored = buffer.storage.max_size, buffer.storage[:]  # the [len] slots written
    step_count, goals = stored.get("step_count").reshape(-1), stored.get(GOAL_KEY)
    missing = capacity - step_count.shape[0]
    if missing:  # not full yet: slots past the written ones are never read
        step_count = torch.cat([step_count, step_count.new_zeros(missing)])
        goals = torch.cat([goals, goals.new_zeros(missing, *goals.shape[1:])])
    return step_count, goals, capacity, buffer.write_count


def _nested(entries: dict[NestedKey, Tensor]) -> dict[str, Any]:
    """``entries`` as nested dicts, in their order (a tensordict's key order)."""
    nested: dict[str, Any] = {}
    for key, value in entries.items():
        *parents, name = (key,) if isinstance(key, str) else key
        node = nested
        for parent in parents:
            node = node.setdefault(parent, {})
        node[name] = value
    return nested


def _wrap(slot: Tensor, capacity: int) -> Tensor:
    """``slot % capacity`` for ``slot`` in ``[-capacity, 2 capacity)`` (int64 ``%`` is slow)."""
    slot = torch.where(slot >= capacity, slot - capacity, slot)
    return torch.where(slot < 0, slot + capacity, slot)

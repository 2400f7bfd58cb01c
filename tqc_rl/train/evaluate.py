"""Evaluation as in the paper: whole episodes of the deterministic policy."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import (
    ProbabilisticTensorDictModule,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    TensorDictModuleBase,
    TensorDictSequential,
)
from torch import Tensor
from torchrl.envs import (
    CatTensors,
    Compose,
    DoubleToFloat,
    EnvBase,
    GymWrapper,
    RewardSum,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import TanhNormal

from tqc_rl.train.env import EpisodeReplay, UnitActionScaling, scale_unit_action

SUCCESS_KEY = "is_success"  # a goal env's success flag (tqc_rl.goals.SuccessReader)
EVAL_SEED_OFFSET = 1_000_003  # the eval env's seed is ``seed + EVAL_SEED_OFFSET``

Entries = dict[Any, Tensor]  # one step's entries, as the env's tensordict would hold them
Action = Callable[[TensorDictBase], Tensor]  # policy input -> deterministic action


class Evaluation(NamedTuple):
    """One evaluation's episodes: ``returns`` ``[E]`` (undiscounted) and, for an env
    whose steps hold ``is_success`` (a goal env), ``success`` ``[E]`` (bool, the flag at
    each episode's last step), else ``None``."""

    returns: Tensor
    success: Tensor | None


@torch.no_grad()
def evaluate(
    env: EnvBase, policy: TensorDictModuleBase, episodes: int, device: torch.device
) -> Evaluation:
    """Whole episodes of ``policy``'s deterministic action on ``env``.

    Episodes run one after the other on ``env``, each until its own ``done`` (termination
    or the environment's time limit), so no episode is cut short by another one ending.
    A probabilistic actor's action is its distribution's deterministic sample, the one it
    writes under ``ExplorationType.DETERMINISTIC``, without the log-probability.

    On an env whose every transform :func:`gym_loop` recognises (those of
    :func:`~tqc_rl.train.env.make_env` and :func:`~tqc_rl.goals.env.make_goal_env`) the
    episodes step the Gymnasium env itself, the transforms applied to plain tensors
    (:class:`GymLoop`); on any other env they run TorchRL's ``env.reset``/``env.step``,
    which is ``env.rollout``'s loop without its bookkeeping. Both give the same returns,
    success flags and Gymnasium RNG state afterwards, bit for bit (tests/test_evaluate.py).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    loop, in_keys = gym_loop(env), list(policy.in_keys)
    # (an env recording its episodes for a checkpoint steps through TorchRL, which records)
    if loop is None or loop.replay is not None or not set(in_keys) <= loop.observation_keys:
        act = _deterministic_action(policy)
        episode = lambda: _torchrl_episode(env, act, in_keys, device)  # noqa: E731
    else:
        act_on_entries = _entries_action(policy)
        episode = lambda: loop.episode(act_on_entries, in_keys, device)  # noqa: E731
    returns, success = [], []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            episode_return, episode_success = episode()
            returns.append(episode_return)
            if episode_success is not None:
                success.append(episode_success)
    return Evaluation(torch.stack(returns), torch.stack(success) if success else None)


def _deterministic_action(policy: TensorDictModuleBase) -> Action:
    """``observation -> action`` of ``policy`` under ``ExplorationType.DETERMINISTIC``."""
    if isinstance(policy, ProbabilisticTensorDictSequential):
        return lambda observation: policy.get_dist(observation).deterministic_sample
    return lambda observation: policy(observation)["action"]


def _entries_action(policy: TensorDictModuleBase) -> Callable[[Entries], Tensor]:
    """``entries -> action``: :func:`_deterministic_action`'s action from ``policy``'s
    input entries, with as few tensordicts as the policy allows.

    For a sequence of modules (``TensorDictSequential``, or a ``ProbabilisticActor``
    without a composite distribution), a plain ``TensorDictModule`` runs its
    ``nn.Module`` on the tensors, any other module a tensordict of its ``in_keys``, and a
    final ``TanhNormal`` head is built once and then given each call's parameters
    (``TanhNormal.update``, what its constructor runs): the same computations as the
    policy's. Any other policy acts on a tensordict of the entries.
    """
    head = None
    if isinstance(policy, ProbabilisticTensorDictSequential):
        *body, head = policy.module
        if policy.return_composite or not (
            isinstance(head, ProbabilisticTensorDictModule)
            and head.distribution_class is TanhNormal
        ):
            body = None
    elif isinstance(policy, TensorDictSequential):
        body = list(policy.module)
    else:
        body = None
    if body is None or any(isinstance(m, _PROBABILISTIC) for m in body):
        act = _deterministic_action(policy)
        return lambda entries: act(TensorDict(entries, batch_size=()))
    steps = [_entries_step(module) for module in body]
    if head is None:

        def act(entries: Entries) -> Tensor:
            for step in steps:
                step(entries)
            return entries["action"]

        return act
    distribution: list[TanhNormal] = []  # built at the first call
    dist_keys = [key[-1] if isinstance(key, tuple) else key for key in head.dist_keys]

    def act_from_distribution(entries: Entries) -> Tensor:
        for step in steps:
            step(entries)
        if distribution:
            distribution[0].update(**{k: entries[key] for k, key in zip(dist_keys, head.in_keys)})
        else:
            distribution.append(head.get_dist(TensorDict(entries, batch_size=())))
        return distribution[0].deterministic_sample

    return act_from_distribution


_PROBABILISTIC = (ProbabilisticTensorDictModule, ProbabilisticTensorDictSequential)


def _entries_step(module: TensorDictModuleBase) -> Callable[[Entries], None]:
    """``module`` applied to a dict of entries (its outputs written into it)."""
    if type(module) is TensorDictModule:
        call, in_keys, out_keys = module.module, module.in_keys, module.out_keys

        def step(entries: Entries) -> None:
            out = call(*(entries[key] for key in in_keys))
            entries.update(zip(out_keys, out if isinstance(out, tuple) else (out,)))

        return step

    def step_on_tensordict(entries: Entries) -> None:
        out = module(TensorDict({key: entries[key] for key in module.in_keys}, batch_size=()))
        entries.update((key, out.get(key)) for key in module.out_keys)

    return step_on_tensordict


def _torchrl_episode(
    env: EnvBase, act: Action, in_keys: list, device: torch.device
) -> tuple[Tensor, Tensor | None]:
    """One episode through TorchRL's ``env.reset``/``env.step``: its return ``[]`` and
    its last step's ``is_success`` ``[]`` (``None`` where the env writes none)."""
    tensordict, rewards = env.reset(), []
    while True:
        observation = tensordict.select(*in_keys).to(device)
        tensordict.set("action", act(observation).cpu())
        tensordict = env.step(tensordict).get("next")
        rewards.append(tensordict["reward"])
        if tensordict["done"].any():
            break
    success = tensordict[SUCCESS_KEY].reshape(-1)[0] if SUCCESS_KEY in tensordict.keys() else None
    return torch.cat(rewards).sum(), success


class GymLoop:
    """Episodes of a TorchRL Gym env stepped through its Gymnasium env, without tensordicts.

    Each step reads the Gymnasium outputs with the TorchRL env's own ``read_obs``,
    ``read_reward`` and ``read_action`` (so its dtypes and shapes), applies the env's
    transforms to plain tensors and builds the policy's input as a tensordict of its
    ``in_keys`` alone; the env's info readers (of the success flag only) read the last
    step's info. Built by :func:`gym_loop`, which checks the env is one it can step so.
    The episode counters (``StepCounter``, ``RewardSum``) and an
    :class:`~tqc_rl.train.env.EpisodeReplay` are the training step's
    (:class:`~tqc_rl.train.gym_step.GymStepper`): an episode here neither counts nor records.

    Args:
        base: the TorchRL env holding the Gymnasium env (``base._env``).
        forward: maps of a step's entries (observation and reward), in the transforms'
            order.
        inverse: maps of the policy's action ``[A]`` to the env's, in the order applied.
        readers: the base env's info readers.
        observation_keys: the entries a step holds after ``forward``.
        step_count_keys: the entries ``StepCounter`` advances by one each step.
        reward_sums: ``(reward, sum)`` entry pairs of ``RewardSum``: ``sum`` adds ``reward``.
        replay: the env's last transform where it is an ``EpisodeReplay``, else ``None``.
    """

    def __init__(
        self,
        base: GymWrapper,
        forward: list[Callable[[Entries], Entries]],
        inverse: list[Callable[[Tensor], Tensor]],
        readers: list,
        observation_keys: set,
        step_count_keys: list,
        reward_sums: list[tuple[Any, Any]],
        replay: EpisodeReplay | None,
    ) -> None:
        self.base, self.forward, self.inverse = base, forward, inverse
        self.readers, self.observation_keys = readers, observation_keys
        self.step_count_keys, self.reward_sums, self.replay = step_count_keys, reward_sums, replay

    def entries(self, observation: Any, reward: Any = None) -> Entries:
        """A Gymnasium observation's (and reward's) entries, as the TorchRL env's
        transforms write them (before the counters)."""
        entries = self.base.read_obs(observation)
        if reward is not None:
            entries[self.base.reward_key] = self.base.read_reward(reward)
        for transform in self.forward:
            entries = transform(entries)
        return entries

    def episode(
        self, act: Callable[[Entries], Tensor], in_keys: list, device: torch.device
    ) -> tuple[Tensor, Tensor | None]:
        """One episode: its return ``[]`` and, with info readers, its last step's
        ``is_success`` ``[]`` (else ``None``)."""
        base, gym_env = self.base, self.base._env
        observation, info = base._reset_output_transform(gym_env.reset())
        entries, rewards = self.entries(observation), []
        while True:
            action = act({key: entries[key].to(device) for key in in_keys}).cpu()
            observation, reward, _, _, done, info = self.step(action)
            entries = self.entries(observation, reward)
            rewards.append(entries[base.reward_key])
            if done:
                break
        return torch.cat(rewards).sum(), self._success(info)

    def step(self, action: Tensor) -> tuple:
        """One Gymnasium step of the policy's ``action`` ``[A]`` (mapped to the env's):
        ``(observation, reward, terminated, truncated, done, info)`` as the TorchRL env's
        ``_output_transform`` gives them."""
        for transform in self.inverse:
            action = transform(action)
        return self.base._output_transform(self.base._env.step(self.base.read_action(action)))

    def read_info(self, info: dict, tensordict: TensorDictBase) -> TensorDictBase:
        """``tensordict`` with the entries the env's info readers write from ``info``."""
        for reader in self.readers:
            out = reader(info, tensordict)
            tensordict = tensordict if out is None else out
        return tensordict

    def _success(self, info: dict) -> Tensor | None:
        if not self.readers:
            return None
        return self.read_info(info, TensorDict(batch_size=()))[SUCCESS_KEY].reshape(-1)[0]


def gym_loop(env: EnvBase) -> GymLoop | None:
    """A :class:`GymLoop` of ``env``, or ``None`` when ``env`` is not a single CPU
    ``GymWrapper`` (``GymEnv``), possibly transformed by ``DoubleToFloat``,
    ``StepCounter`` (no step limit), ``RewardSum``, ``UnitActionScaling`` and
    ``CatTensors``, and last, maybe, an :class:`EpisodeReplay`, whose info readers write
    ``is_success`` alone."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    if not (
        isinstance(base, GymWrapper)
        and not base._is_batched
        and base.batch_size == torch.Size([])
        and getattr(base, "wrapper_frame_skip", 1) == 1
        and base._convert_actions_to_numpy
        and base.device in (None, torch.device("cpu"))
        and list(base.action_keys) == ["action"]
    ):
        return None
    readers = list(base.info_dict_reader)
    info_keys = set()
    for reader in readers:
        spec = getattr(reader, "info_spec", None)
        if spec is None or set(spec.keys(True, True)) != {SUCCESS_KEY}:
            return None
        info_keys.add(SUCCESS_KEY)
    keys = set(base.observation_spec.keys(True, True)) - info_keys
    forward, inverse, step_count_keys, reward_sums = [], [], [], []
    transform = env.transform if isinstance(env, TransformedEnv) else Compose()
    transforms = list(transform) if isinstance(transform, Compose) else [transform]
    replay = transforms.pop() if transforms and type(transforms[-1]) is EpisodeReplay else None
    for t in transforms:
        kind = type(t)
        if kind is DoubleToFloat and t.in_keys is not None and t.in_keys_inv is not None:
            forward.append(_cast(list(zip(t.in_keys, t.out_keys)), t.dtype_out))
            if t.in_keys_inv:
                if list(t.in_keys_inv) != ["action"] or list(t.out_keys_inv) != ["action"]:
                    return None
                inverse.append(lambda action, dtype=t.dtype_in: action.to(dtype))
            keys |= set(t.out_keys)
        elif kind is CatTensors and t._initialized and not t.unsqueeze_if_oor:
            deleted = list(t.keys_to_exclude) if t._del_keys else []
            forward.append(_cat(list(t.in_keys), t.out_keys[0], t.dim, deleted))
            keys -= set(deleted)
            keys.add(t.out_keys[0])
        elif kind is UnitActionScaling and [*t.in_keys_inv, *t.out_keys_inv] == ["action"] * 2:
            inverse.append(lambda action, t=t: scale_unit_action(action, t.env_low, t.env_high))
        elif kind is StepCounter and t.max_steps is None:
            step_count_keys.extend(t.step_count_keys)
        elif kind is RewardSum:
            reward_sums.extend(zip(t.in_keys, t.out_keys))
        else:
            return None
    return GymLoop(base, forward, inverse[::-1], readers, keys, step_count_keys, reward_sums,
                   replay)  # fmt: skip


def _cast(keys: list, dtype: torch.dtype) -> Callable[[Entries], Entries]:
    """``DoubleToFloat``'s map: each ``(in, out)`` entry present, cast to ``dtype``."""

    def cast(entries: Entries) -> Entries:
        for key_in, key_out in keys:
            if key_in in entries:
                entries[key_out] = entries[key_in].to(dtype)
        return entries

    return cast


def _cat(keys: list, out_key: Any, dim: int, deleted: list) -> Callable[[Entries], Entries]:
    """``CatTensors``' map: ``out_key`` = the ``keys`` entries concatenated on ``dim``,
    the ``deleted`` ones removed."""

    def cat(entries: Entries) -> Entries:
        entries[out_key] = torch.cat([entries[key] for key in keys], dim=dim)
        for key in deleted:
            entries.pop(key)
        return entries

    return cat


class _CpuPolicy(TensorDictModuleBase):
    """``policy`` (on ``device``) acting on CPU env data: it writes ``action`` on CPU.

    ``policy`` is held outside the module tree, so that the wrapper has no parameters of
    its own.
    """

    def __init__(self, policy: TensorDictModuleBase, device: torch.device) -> None:
        super().__init__()
        self.in_keys, self.out_keys = policy.in_keys, ["action"]
        self._wrapped, self.device = (policy,), device

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self._wrapped[0](tensordict.select(*self.in_keys).to(self.device))
        return tensordict.set("action", out["action"].cpu())


def cpu_policy(
    policy: TensorDictModuleBase, device: torch.device
) -> Callable[[TensorDictBase], TensorDictBase]:
    """Wrap ``policy`` (on ``device``) to act on CPU env data: it writes ``action`` on CPU.

    A ``TensorDictModuleBase``: TorchRL rollouts take it as a policy (``tqc-rl eval
    --video`` records with it).
    """
    return _CpuPolicy(policy, device)

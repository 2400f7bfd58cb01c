"""S seeds' networks stacked along a leading seed dimension: their updates as one batched
update (:class:`VectorizedUpdater`) and their exploratory actions as one batched forward
(:class:`BatchedPolicy`), what :class:`~tqc_rl.train.vectorized.VectorizedTrainer` runs."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor, nn

from tqc_rl.acting import exploratory_action
from tqc_rl.train.algorithms import Algorithm
from tqc_rl.update import (
    Updater,
    compile_update,
    graph_replay,
    lerp,
    soft_update_pairs,
    total_loss,
)


class VectorizedUpdater:
    """``S`` independent :class:`Updater` s (one per seed) applied in one batched update.

    Each seed keeps its own networks, targets, temperature and Adam state; they are
    stacked along a leading seed dimension and the loss runs once, ``torch.vmap``-ed over
    the seeds, so every matmul is batched over seeds (the critics' ``EnsembleLinear``
    over seeds x critics). The seeds share nothing: seed ``s``'s gradient is that of its
    own loss, Adam and the soft target update act element by element, so each seed
    evolves as its :class:`Updater` would alone (to floating-point reassociation).

    The seeds' modules keep working on their own (a collection policy, a checkpoint):
    after construction their parameters are views of the stacked ones, and each seed's
    :class:`Updater` checkpoints that seed: its ``state_dict()`` holds copies of its
    networks and its slice of the batched Adam state, in the format of a single-seed run's
    (``torch.optim.Optimizer.register_state_dict_pre_hook`` and
    ``torch.nn.Module.register_state_dict_post_hook`` keep them current). Its own
    :meth:`Updater.step` is not to be called any more; :meth:`step` counts each seed's
    ``critic_steps``.

    The batch holds the seeds' samples, ``[S, B]``, with their reparameterisation draws
    under the loss's ``action_noise`` key (see :meth:`step`): the loss draws nothing
    itself, so no seed's numbers depend on the others.

    Args:
        updaters: one per seed, built alike (same loss class and sizes); their Adam
            states (all empty, or loaded from checkpoints at one step) are carried over.

    Keyword Args:
        compile: run the batched update through ``torch.compile``; on CUDA it is also
            captured as a CUDA graph and replayed, as :class:`Updater` does (its Adam is
            then ``capturable``).
    """

    def __init__(self, updaters: Sequence[Updater], *, compile: bool = False) -> None:
        if not updaters:
            raise ValueError("updaters must hold at least one Updater")
        if any(type(updater) is not Updater for updater in updaters):
            raise ValueError("VectorizedUpdater batches plain Updater s (not TD3Updater)")
        if any(updater.actor_delay != 1 for updater in updaters):
            raise ValueError("VectorizedUpdater steps every actor at every update "
                             "(actor_delay=1)")  # fmt: skip
        self.updaters = list(updaters)
        self.losses = [updater.loss for updater in updaters]
        first = updaters[0]
        self.template = self.losses[0]  # runs each seed's loss with that seed's tensors
        self.lerp_weight = first.lerp_weight
        leaves = [TensorDict.from_module(loss) for loss in self.losses]
        self.params = torch.stack(leaves).detach().clone()
        trainable = {id(p) for group in first.optimizer.param_groups for p in group["params"]}
        key_of = {id(leaf): key for key, leaf in leaves[0].items(True, True)}
        for key, leaf in leaves[0].items(True, True):
            if id(leaf) in trainable:
                self.params.set(key, nn.Parameter(self.params.get(key)))
        for index, seed_leaves in enumerate(leaves):  # each seed's tensors become views
            for key, leaf in seed_leaves.items(True, True):
                leaf.data = self.params.get(key).data[index]
        self.cudagraphs = compile and first.device.type == "cuda"
        groups = [
            {**{k: v for k, v in group.items() if k != "params"},
             "capturable": self.cudagraphs,  # step counts on the device, for the capture
             "params": [self.params.get(key_of[id(p)]) for p in group["params"]]}
            for group in first.optimizer.param_groups
        ]  # fmt: skip
        self.optimizer = torch.optim.Adam(groups)
        self._load_seed_optimizers([updater.optimizer for updater in updaters])
        for index, updater in enumerate(updaters):
            updater.optimizer.register_state_dict_pre_hook(self._seed_optimizer_hook(index))
            updater.loss.register_state_dict_post_hook(_copy_views)
        self.target_pairs = soft_update_pairs(self.params)
        self._compiled = compile_update(self._update) if compile else self._update
        self._run = graph_replay(self._compiled, self.cudagraphs)

    def _load_seed_optimizers(self, optimizers: Sequence[torch.optim.Optimizer]) -> None:
        """Stack the seeds' Adam states (all empty, or all at the same step) into ours."""
        states = [optimizer.state_dict() for optimizer in optimizers]
        if not states[0]["state"]:
            return
        stacked = {}
        for index, first in states[0]["state"].items():
            per_seed = [state["state"][index] for state in states]
            steps = {float(entry["step"]) for entry in per_seed}
            if len(steps) != 1:
                raise ValueError(f"the seeds' optimizers are at different steps: {sorted(steps)}")
            stacked[index] = {
                "step": first["step"],
                **{k: torch.stack([entry[k] for entry in per_seed]) for k in first if k != "step"},
            }
        groups = self.optimizer.state_dict()["param_groups"]
        self.optimizer.load_state_dict({"state": stacked, "param_groups": groups})

    def _seed_optimizer_hook(self, index: int):
        """A ``state_dict`` pre-hook for seed ``index``'s own optimizer: load its slice."""

        def load_slice(optimizer: torch.optim.Optimizer) -> None:
            optimizer.load_state_dict(self.seed_optimizer_state(index))

        return load_slice

    def seed_optimizer_state(self, index: int) -> dict:
        """Seed ``index``'s Adam state, in the format of its own :class:`Updater`'s."""
        state = self.optimizer.state_dict()
        per_seed = {
            key: {k: v if k == "step" else v[index].clone() for k, v in entry.items()}
            for key, entry in state["state"].items()
        }
        return {"state": per_seed, "param_groups": state["param_groups"]}

    def _seed_loss(
        self, params: TensorDictBase, batch: TensorDictBase
    ) -> tuple[Tensor, TensorDict]:
        with params.to_module(self.template):
            out = self.template(batch)
        return total_loss(out), out

    def _update(self, batch: TensorDictBase) -> TensorDict:
        totals, out = torch.vmap(self._seed_loss, (0, 0), randomness="error")(self.params, batch)
        self.optimizer.zero_grad(set_to_none=True)
        totals.sum().backward()
        self.optimizer.step()
        _eager_lerp(*self.target_pairs, self.lerp_weight)
        return out.detach()

    def step(self, batch: TensorDictBase) -> TensorDict:
        """One update of every seed on ``batch`` ``[S, B]``; the outputs, ``[S]``, detached.

        ``batch`` must hold ``action_noise`` ``[S, B, A]`` and ``("next", "action_noise")``
        (with CUDA graphs: the same keys and shapes every call).
        """
        for updater in self.updaters:
            updater.critic_steps += 1
        return self._run(batch)


def _copy_views(module: nn.Module, state: dict, prefix: str, local_metadata: dict) -> None:
    """A ``state_dict`` post-hook: copies of a seed's tensors, not views of the stacked
    ones (which ``torch.save`` would write whole, for every seed)."""
    for key, value in state.items():
        if key.startswith(prefix) and isinstance(value, Tensor):
            state[key] = value.clone()


class BatchedPolicy:
    """The ``S`` seeds' exploratory actions in one forward: ``torch.vmap`` of
    :func:`~tqc_rl.acting.exploratory_action` over their stacked actor
    parameters.

    Args:
        algorithm: one seed's (its ``policy`` runs each seed's parameters in turn).
        params: the seeds' actor parameters ``[S]``, keyed as ``TensorDict.from_module``
            of ``algorithm.policy`` (the :class:`VectorizedUpdater`'s
            stacked ``actor_network_params``, so updates show at once).

    Keyword Args:
        compile: run the batched forward through ``torch.compile``.
    """

    def __init__(self, algorithm: Algorithm, params: TensorDictBase, *, compile: bool) -> None:
        self.algorithm, self.params = algorithm, params
        actions = torch.vmap(self._seed_action, (0, 0, 0), randomness="error")
        self._run = torch.compile(actions) if compile else actions

    def _seed_action(self, params: TensorDictBase, observation: TensorDictBase,
                     noise: Tensor) -> Tensor:  # fmt: skip
        algorithm = self.algorithm
        with params.to_module(algorithm.policy):
            return exploratory_action(algorithm.policy, observation, noise,
                                      algorithm.exploration_sigma)  # fmt: skip

    def __call__(self, observation: TensorDictBase, noise: Tensor) -> Tensor:
        """Seed ``s``'s action ``[S, A]`` at its ``observation`` ``[S]`` for its standard
        normal draws ``noise`` ``[S, A]`` (what its own policy gives, to floating-point
        reassociation)."""
        with torch.no_grad():
            return self._run(self.params, observation, noise)


@torch.compiler.disable
def _eager_lerp(targets: list[Tensor], sources: list[Tensor], weight: float) -> None:
    """:func:`lerp` outside ``torch.compile`` (the vectorized update compiles around it)."""
    lerp(targets, sources, weight)

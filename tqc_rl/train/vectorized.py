"""Many seeds in one process: ``S`` training runs whose updates are one batched update.

:class:`VectorizedTrainer` holds one :class:`~tqc_rl.train.loop.Trainer` per seed (its
env, replay buffer, evaluation env, run directory, logs and checkpoints, the
same as a single-seed run's) and replaces their ``S`` updates by one
:class:`~tqc_rl.train.batched_seeds.VectorizedUpdater` step over the stacked networks,
and their ``S`` collecting forwards by one
:class:`~tqc_rl.train.batched_seeds.BatchedPolicy` forward over the stacked actors.

Each seed draws every random number of its loop (exploration, replay sampling, the
update's reparameterisation noise) from its own ``Trainer.generator``, in the order its
single-seed run draws them: seed ``s`` of a vectorized run draws what ``tqc-rl train
seed=s`` draws, whatever other seeds run with it, and its updates differ from that run's
only by the floating-point reassociation of the batched matmuls (which compounds over a
run: the curves are not the same, docs/training.md). A seed's checkpoint is a
single-seed checkpoint: ``tqc-rl eval`` reads it, and ``resume_vectorized`` continues the
seeds together, exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase

from tqc_rl.train.batched_seeds import BatchedPolicy, VectorizedUpdater
from tqc_rl.train.config import TrainConfig, config_to_dict
from tqc_rl.train.loop import (
    OnEvaluation,
    Trainer,
    TrainResult,
    act_each,
    iterate,
    show_progress,
    training_session,
)
from tqc_rl.train.rundir import CHECKPOINT_FILE, load_run, write_config
from tqc_rl.update import Updater

VECTORIZABLE_ALGORITHMS = ("tqc", "sac")


def check_vectorizable(configs: Sequence[TrainConfig]) -> None:
    """Raise ``ValueError`` unless ``configs`` differ only by distinct seeds of one algorithm
    that :class:`~tqc_rl.train.batched_seeds.VectorizedUpdater` batches."""
    if not configs:
        raise ValueError("vectorized training needs at least one config")
    first = configs[0]
    if first.algorithm not in VECTORIZABLE_ALGORITHMS:
        raise ValueError(
            f"algorithm={first.algorithm!r} cannot train seeds vectorized; "
            f"allowed: {', '.join(VECTORIZABLE_ALGORITHMS)}"
        )
    unsupported = {
        "networks.critic_dropout": first.networks.critic_dropout > 0,  # random ops in vmap
        "optim.reset_interval": first.optim.reset_interval > 0,
        "optim.utd": first.optim.utd > 1,
        "optim.actor_delay": first.optim.actor_delay > 1,
        "her.enabled": first.her.enabled,
        "networks.normalize_observations": first.networks.normalize_observations,
        "networks.critic_batch_renorm": first.networks.critic_batch_renorm,  # buffers in vmap
        "env.num_envs": first.env.num_envs > 1,
    }
    for key, used in unsupported.items():
        if used:
            raise ValueError(f"{key} is not supported with vectorized seeds (--vectorize)")
    reference = {**config_to_dict(first), "seed": None}
    for config in configs:
        if {**config_to_dict(config), "seed": None} != reference:
            raise ValueError(
                "vectorized seeds must share every config value except seed; "
                f"seed {config.seed}'s config differs from seed {first.seed}'s"
            )
    seeds = [config.seed for config in configs]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"vectorized seeds must be distinct, got {seeds}")


class VectorizedTrainer:
    """``S`` single-seed :class:`~tqc_rl.train.loop.Trainer` s with one batched update.

    Args:
        configs: one per seed, equal except ``seed`` (:func:`check_vectorizable`).
        run_dirs: the seeds' run directories; ``None``: a new one each.
        states: the seeds' checkpoints to continue from (all at one env step), or ``None``.
        on_evaluation: called after each evaluation of the first seed, as in
            :func:`~tqc_rl.train.loop.train` (a sweep trial reports it).

    Each iteration is the loop's :func:`~tqc_rl.train.loop.iterate`, in a single-seed
    run's order: every seed samples its update's batch, the seeds act in one
    :class:`~tqc_rl.train.batched_seeds.BatchedPolicy` forward (each with its own noise),
    the ``S`` updates start as one
    :class:`~tqc_rl.train.batched_seeds.VectorizedUpdater` step, every seed takes its env
    step and stores it, then logs, evaluates and checkpoints as its single-seed run would
    (each seed's own :class:`~tqc_rl.update.Updater` checkpoints its slice). SIGINT and
    SIGTERM checkpoint every seed. A non-finite loss in any seed stops them all before any
    checkpoint is written, so the seeds' checkpoints stay at one step.
    """

    def __init__(
        self,
        configs: Sequence[TrainConfig],
        run_dirs: Sequence[Path | None] | None = None,
        states: Sequence[dict[str, Any]] | None = None,
        *,
        on_evaluation: OnEvaluation | None = None,
    ) -> None:
        check_vectorizable(configs)
        run_dirs = [None] * len(configs) if run_dirs is None else list(run_dirs)
        if states is not None and len(states) != len(configs):
            raise ValueError(f"states must hold one checkpoint per config ({len(configs)}), "
                             f"got {len(states)}")  # fmt: skip
        if states is not None and len({state["step"] for state in states}) != 1:
            steps = sorted(state["step"] for state in states)
            raise ValueError(f"the seeds' checkpoints are at different env steps: {steps}")
        self.trainers: list[Trainer] = []
        try:
            for index, (config, run_dir) in enumerate(zip(configs, run_dirs, strict=True)):
                hook = on_evaluation if index == 0 else None
                trainer = Trainer(config, run_dir, on_evaluation=hook)  # seeds, builds
                self.trainers.append(trainer)
                if states is not None:
                    trainer.load_state_dict(states[index])
            updaters: list[Updater] = [t.algorithm.updater for t in self.trainers]
            compile = configs[0].optim.compile
            self.updater = VectorizedUpdater(updaters, compile=compile)
            actors = self.updater.params.get("actor_network_params")
            self.policy = BatchedPolicy(self.trainers[0].algorithm, actors, compile=compile)
        except BaseException:
            self.close()
            raise

    def request_stop(self, signum: int) -> None:
        for trainer in self.trainers:
            trainer.request_stop(signum)

    def run(self, until: int | None = None) -> list[TrainResult]:
        """Train every seed until env step ``until`` (default ``total_steps``), a signal or a
        stop request in any seed's run directory."""
        config = self.trainers[0].config
        end = config.total_steps if until is None else min(until, config.total_steps)
        with training_session(self.trainers, self.request_stop) as bar:
            while self.trainers[0].step < end and not self.trainers[0].stop_requested:
                self.iterate()
                show_progress(bar, self.trainers)
                signals = {trainer.check_stop_request() for trainer in self.trainers} - {None}
                if signals:  # every seed stops, with a checkpoint
                    self.request_stop(min(signals))
        if self.trainers[0].stop_requested or self.trainers[0].step >= config.total_steps:
            self._raise_if_any_diverged()
        return [trainer.finish() for trainer in self.trainers]

    def iterate(self) -> None:
        """One iteration of every seed: the loop's :func:`~tqc_rl.train.loop.iterate` with
        the seeds' actions in one forward (:meth:`act`) and their updates as one
        (:meth:`update`)."""
        iterate(self.trainers, self.act, self.update)

    def act(self, trainers: Sequence[Trainer]) -> list[TensorDictBase]:
        """Every seed's current state with its ``action``: in the random phase each seed's
        :meth:`~tqc_rl.train.loop.Trainer.act`; after it, each seed's noise from its own
        generator (after its update batch's draws, its single-seed order), then one
        :class:`~tqc_rl.train.batched_seeds.BatchedPolicy` forward."""
        first = trainers[0]
        if first.acts_at_random:
            return act_each(trainers)
        keys = first.algorithm.policy.in_keys
        observation = torch.stack([t.state.select(*keys) for t in trainers]).to(first.device)
        noise = torch.stack([t.standard_normal(t.state.batch_size) for t in trainers])
        actions = self.policy(observation, noise).cpu()  # the one host sync of an iteration
        return [t.state.set("action", a) for t, a in zip(trainers, actions.unbind(0))]

    def update(
        self, trainers: Sequence[Trainer], batches: Sequence[list[TensorDictBase]]
    ) -> list[list[TensorDictBase]]:
        """The seeds' updates (one batch each once they learn, none before) as one
        :class:`~tqc_rl.train.batched_seeds.VectorizedUpdater` step; each seed's loss outputs."""
        if not batches[0]:
            return [[] for _ in trainers]
        outputs = self.updater.step(torch.stack([batch for (batch,) in batches]))
        return [[output] for output in outputs.unbind(0)]

    def save_checkpoints(self) -> None:
        """Checkpoint every seed now."""
        self._raise_if_any_diverged()
        for trainer in self.trainers:
            trainer.save_checkpoint()

    def _raise_if_any_diverged(self) -> None:
        for trainer in self.trainers:
            trainer.raise_if_diverged()

    def close(self) -> None:
        for trainer in self.trainers:
            trainer.close()


def _run_to_the_end(trainer: VectorizedTrainer) -> list[TrainResult]:
    """Record each seed's config in its run directory, train, close."""
    try:
        for seed_trainer in trainer.trainers:
            write_config(seed_trainer.run_dir, seed_trainer.config)
        return trainer.run()
    finally:
        trainer.close()


def train_vectorized(
    configs: Sequence[TrainConfig],
    run_dirs: Sequence[Path] | None = None,
    *,
    on_evaluation: OnEvaluation | None = None,
) -> list[TrainResult]:
    """Train the seeds of ``configs`` (equal but for ``seed``) in one process, each in
    its ``run_dirs`` entry (default: a new run directory each)."""
    return _run_to_the_end(VectorizedTrainer(configs, run_dirs, on_evaluation=on_evaluation))


def resume_vectorized(
    run_dirs: Sequence[str | Path],
    overrides: Sequence[str] = (),
    *,
    configs: Sequence[TrainConfig] | None = None,
    on_evaluation: OnEvaluation | None = None,
) -> list[TrainResult]:
    """Continue the seeds' runs in ``run_dirs`` together from their checkpoints.

    ``overrides`` as in :func:`~tqc_rl.train.loop.resume`. The seeds' checkpoints are
    written one after the other, so a crash between two leaves some seeds one checkpoint
    behind: those first train alone (vectorized among themselves, the same numbers to
    floating-point reassociation) up to the others' step and checkpoint there. Seeds at one
    step continue bit for bit as the uninterrupted run.

    ``configs`` (one per run directory) lets directories without a checkpoint in (a sweep
    retrying a pack killed before every seed's first checkpoint): such a seed starts afresh
    from its entry, not overridden, in its directory (which should hold no leftovers: its
    logs would be appended to) and catches up like a seed behind; when no seed has a
    checkpoint, they all start together (:func:`train_vectorized`). Without ``configs`` a
    missing checkpoint raises ``ValueError`` (:func:`~tqc_rl.train.rundir.load_run`).
    """
    run_dirs = [Path(run_dir) for run_dir in run_dirs]
    if configs is not None and len(configs) != len(run_dirs):
        raise ValueError(f"configs must hold one config per run directory ({len(run_dirs)}), "
                         f"got {len(configs)}")  # fmt: skip
    given = [None] * len(run_dirs) if configs is None else list(configs)
    loaded = [_load_or_start(d, overrides, c) for d, c in zip(run_dirs, given, strict=True)]
    if all(state is None for _, state in loaded):
        configs = [config for config, _ in loaded]
        return train_vectorized(configs, run_dirs, on_evaluation=on_evaluation)
    newest = max(state["step"] for _, state in loaded if state is not None)
    behind = [i for i, (_, state) in enumerate(loaded) if state is None or state["step"] < newest]
    if behind:
        _catch_up([run_dirs[i] for i in behind], [loaded[i] for i in behind], newest)
        loaded = [load_run(run_dir, overrides) for run_dir in run_dirs]
    configs = [config for config, _ in loaded]
    states = [state for _, state in loaded]
    return _run_to_the_end(
        VectorizedTrainer(configs, run_dirs, states, on_evaluation=on_evaluation)
    )


def _load_or_start(
    run_dir: Path, overrides: Sequence[str], config: TrainConfig | None
) -> tuple[TrainConfig, dict | None]:
    """``run_dir``'s config and checkpoint (:func:`load_run`), or ``config`` and ``None``
    (a fresh start) when a ``config`` is given and ``run_dir`` has no checkpoint."""
    if config is not None and not (run_dir / CHECKPOINT_FILE).is_file():
        return config, None
    return load_run(run_dir, overrides)


def _catch_up(
    run_dirs: Sequence[Path], loaded: Sequence[tuple[TrainConfig, dict | None]], step: int
) -> None:
    """Train the runs in ``run_dirs`` to env step ``step`` and checkpoint them there.

    ``loaded`` holds each run's config and checkpoint, ``None`` for a run that starts
    afresh. The runs whose checkpoints are at one step (and the fresh ones) train together,
    vectorized, each group after recording its seeds' configs (as ``train`` and ``resume``
    do).
    """
    groups: dict[int | None, list[int]] = {}
    for index, (_, state) in enumerate(loaded):
        groups.setdefault(None if state is None else state["step"], []).append(index)
    for start, indices in groups.items():
        configs = [loaded[i][0] for i in indices]
        states = None if start is None else [loaded[i][1] for i in indices]
        trainer = VectorizedTrainer(configs, [run_dirs[i] for i in indices], states)
        try:
            for seed_trainer in trainer.trainers:
                write_config(seed_trainer.run_dir, seed_trainer.config)
            trainer.run(until=step)
            trainer.save_checkpoints()
        finally:
            trainer.close()

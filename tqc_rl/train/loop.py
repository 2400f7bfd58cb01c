"""The training loop: one step of each env and ``optim.utd`` gradient updates per env step.

:meth:`Trainer.iterate` is one iteration, top to bottom: sample the updates' batches (from
the transitions stored so far), act, start the updates, step the envs (``env.num_envs``,
one by default), store the transitions, reset the networks when due, then log, evaluate
and checkpoint at their intervals. The update is started
before the env step, so on CUDA, where it runs asynchronously, the CPU env step overlaps
it: an iteration costs about ``max(env step, update)``.

``train(config)`` starts a run in a new run directory, ``resume(run_dir)`` continues one
from its checkpoint; both return a :class:`TrainResult`. :class:`Trainer` holds the
pieces and the run directory's lock (:func:`~tqc_rl.train.rundir.hold_run`);
:meth:`Trainer.run` repeats the iteration under the progress bar and the stop handlers.
What a run logs is :class:`~tqc_rl.train.records.RunRecord`, what its checkpoint holds
:func:`~tqc_rl.train.checkpoint.run_state`.
"""

from __future__ import annotations

import json
import signal
import threading
from collections.abc import Callable, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from tqdm import tqdm

from tqc_rl.acting import exploratory_action, random_action
from tqc_rl.envs import TRANSITION_KEYS, EpisodeReplay, env_seed
from tqc_rl.evaluation import EVAL_SEED_OFFSET, evaluate
from tqc_rl.goals.env import make_any_env
from tqc_rl.goals.her import HER_KEYS, HindsightRelabeller
from tqc_rl.objectives.common import MaxEntropyLoss
from tqc_rl.replay import UniformReplayBuffer
from tqc_rl.train.algorithms import AlgorithmBuilder, EnvSpecs, build_algorithm
from tqc_rl.train.checkpoint import (
    RunParts,
    load_run_state,
    run_state,
    save_checkpoint,
    seed_everything,
)
from tqc_rl.train.config import (
    TrainConfig,
    validate_config,
)
from tqc_rl.train.records import RunRecord
from tqc_rl.train.replay_store import ReplayShards
from tqc_rl.train.rundir import (
    CHECKPOINT_FILE,
    EVALUATIONS_FILE,
    METRICS_DIR,
    REPLAY_DIR,
    STOP_FILE,
    SUMMARY_FILE,
    hold_run,
    load_run,
    new_run_dir,
    read_stop_request,
    write_config,
)

OnEvaluation = Callable[[int, float, float], None]  # (env step, mean return, std)
# How the trainers of one iteration act and update (pluggable: one seed, or S seeds batched):
Act = Callable[[Sequence["Trainer"]], list[TensorDictBase]]  # -> each one's state with action
# (trainers, each one's batches) -> each one's loss outputs, one per batch
Update = Callable[[Sequence["Trainer"], Sequence[list[TensorDictBase]]], list[list[TensorDictBase]]]
STOP_CHECK_STEPS = 10  # how often the loop looks for a stop request file (one failed open)


class TrainingDivergedError(RuntimeError):
    """A loss output became NaN or infinite; the last checkpoint is kept."""


class NonFiniteTransitionError(TrainingDivergedError):
    """The environment returned a NaN or infinite observation or reward; nothing was stored."""


@dataclass
class TrainResult:
    """How a call to :func:`train` or :func:`resume` ended.

    ``status`` is ``"completed"``, ``"interrupted"`` (by ``signal_number``, after
    saving a checkpoint) or ``"paused"`` (``Trainer.run(until=...)`` reached ``until``);
    ``final_score`` is the mean of the last ``eval.final_window``
    evaluations (``None`` before the first one).
    """

    run_dir: Path
    status: str
    step: int
    final_score: float | None
    signal_number: int | None = None


def install_stop_handlers(request_stop: Callable[[int], None]) -> dict[int, Any]:
    """Route SIGINT and SIGTERM to ``request_stop(signum)``; return the previous handlers.

    Nothing is installed off the main thread (a sweep worker): ``{}``.
    """
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {
        signum: signal.signal(signum, lambda signum, frame: request_stop(signum))
        for signum in (signal.SIGINT, signal.SIGTERM)
    }


@contextmanager
def training_session(trainers: Sequence[Trainer], request_stop: Callable[[int], None]):
    """While ``trainers`` train: stop handlers, one progress bar, their wall clocks.

    Yields the ``tqdm`` bar, counting the env steps of all trainers together.
    """
    config = trainers[0].config
    previous_handlers = install_stop_handlers(request_stop)
    bar = tqdm(
        total=config.total_steps * len(trainers),
        initial=sum(trainer.step for trainer in trainers),
        unit="step",
        dynamic_ncols=True,
        disable=not config.logging.progress_bar,
    )
    for trainer in trainers:
        trainer.record.start_clock(trainer.step, trainer.updates)
    try:
        yield bar
    finally:
        for trainer in trainers:
            trainer.record.advance_wall_time()
        bar.close()
        for signum, handler in previous_handlers.items():
            signal.signal(signum, handler)


def show_progress(bar: tqdm, trainers: Sequence[Trainer]) -> None:
    """Advance ``bar`` to the trainers' env steps; at a log, show the throughput and the
    first trainer's last evaluation."""
    bar.update(sum(trainer.step for trainer in trainers) - bar.n)
    first = trainers[0]
    if (
        first.step % first.config.logging.interval == 0
        or first.step % first.config.eval.interval == 0
    ):
        evaluations, (steps_s, updates_s) = first.record.evaluations, first.record.rates
        last_eval = f"{evaluations[-1][1]:.1f}" if evaluations else "-"
        bar.set_postfix(steps_s=f"{steps_s:.1f}", updates_s=f"{updates_s:.1f}",
                        eval=last_eval, refresh=False)  # fmt: skip


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")


class Trainer:
    """The components of one run and the loop that trains them.

    Construction sets torch's CPU thread count when ``config.num_threads`` is not 0,
    seeds the torch, numpy and Python generators with ``config.seed``, builds the
    ``env.num_envs`` training envs ``envs`` (``env`` is the first; each seeded
    :func:`~tqc_rl.envs.env_seed`, with :class:`~tqc_rl.envs.EpisodeReplay`, so
    its episode is part of the checkpoint; stepped by TorchRL's ``step_and_maybe_reset``)
    and the evaluation env
    (seeded with ``seed + EVAL_SEED_OFFSET``), the algorithm (``algorithm(config, specs)``;
    ``None``: :func:`~tqc_rl.train.algorithms.build_algorithm`), the replay
    buffer on ``config.device`` (:class:`~tqc_rl.replay.UniformReplayBuffer`)
    and the run's :class:`RunRecord` (logger; ``on_evaluation(step, mean, std)`` is called
    after each evaluation is recorded). Bad config values raise ``ValueError`` before anything is
    written to ``run_dir``; ``None`` creates a new one (:func:`new_run_dir`) once the
    pieces are built. The run directory's lock is held until :meth:`close`
    (:class:`RunLockedError` when another process holds it); a stop request left in it
    (:func:`~tqc_rl.train.rundir.write_stop_request`) is removed once it is held.
    """

    def __init__(
        self,
        config: TrainConfig,
        run_dir: Path | None = None,
        *,
        on_evaluation: OnEvaluation | None = None,
        algorithm: AlgorithmBuilder | None = None,
    ) -> None:
        validate_config(config)
        self.config = config
        self.device = torch.device(config.device)
        if config.num_threads:
            torch.set_num_threads(config.num_threads)
        seed_everything(config.seed)
        self.envs = [make_any_env(config.env.id, seed=env_seed(config.seed, i))
                     for i in range(config.env.num_envs)]  # fmt: skip
        self.env = self.envs[0]  # the first (the specs, the relabeller's reward)
        self.eval_env = make_any_env(config.env.id, seed=config.seed + EVAL_SEED_OFFSET)
        specs = EnvSpecs(
            observation_dim=self.env.observation_spec["observation"].shape[-1],
            action_spec=self.env.action_spec,
        )
        self.algorithm = (algorithm or build_algorithm)(config, specs)
        her = config.her
        self.relabeller = (
            HindsightRelabeller.for_env(
                self.env,
                her.strategy,
                her.n_sampled_goal,
                compile=config.optim.compile,
                num_envs=config.env.num_envs,
            )
            if her.enabled
            else None
        )
        self.transition_keys = TRANSITION_KEYS + (HER_KEYS if her.enabled else ())
        # The loop's draws (replay indices, the loss's noise, exploration) come from this
        # run's own generator; the global ones, seeded above, only initialise the networks
        # (and draw TD3's target noise inside its loss).
        self.generator = torch.Generator(self.device).manual_seed(config.seed)
        self.buffer = UniformReplayBuffer(
            config.replay.capacity, config.replay.batch_size, self.device, self.generator
        )
        for env in self.envs:
            env.append_transform(EpisodeReplay())
        self.state = self.reset_envs()
        self.step = 0
        self.checkpoint_step: int | None = None
        self._stop_signal: int | None = None
        self.run_dir = new_run_dir(config) if run_dir is None else Path(run_dir)
        self.replay_shards = ReplayShards(self.run_dir / REPLAY_DIR, config.checkpoint.interval)
        self._lock = ExitStack()
        self._lock.enter_context(hold_run(self.run_dir))
        (self.run_dir / STOP_FILE).unlink(missing_ok=True)  # a stale one stops no rerun
        try:
            self.record = RunRecord(
                config, self.run_dir, METRICS_DIR, EVALUATIONS_FILE, on_evaluation
            )
        except BaseException:
            self._lock.close()
            raise

    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / CHECKPOINT_FILE

    @property
    def updates(self) -> int:
        """Gradient updates applied so far: ``optim.utd`` per env step from the first
        iteration that starts at or after ``learning_starts``."""
        envs = len(self.envs)
        first = -(-self.config.learning_starts // envs) * envs
        return max(0, self.step - first) * self.config.optim.utd

    def reset_envs(self) -> TensorDictBase:
        """Reset every training env; their current tensordict (CPU), ``[]`` for one env,
        ``[E]`` for ``env.num_envs`` = E > 1."""
        if len(self.envs) == 1:
            return self.env.reset()
        return torch.stack([env.reset() for env in self.envs])

    # ------------------------------------------------------------------ the loop
    def iterate(self) -> None:
        """One iteration (:func:`iterate` of this trainer alone): one step of each of the E
        envs, ``E * optim.utd`` gradient updates (once ``learning_starts`` transitions are
        stored), each on its own batch, a reset of the networks every
        ``optim.reset_interval`` env steps, then the logs, evaluations and checkpoints
        that are due."""
        iterate([self], act_each, update_each)

    def sample_update_batches(self) -> list[TensorDictBase]:
        """The next iteration's update batches (:meth:`sample_update_batch`):
        ``E * optim.utd`` of them once it updates, else none."""
        count = self.config.optim.utd * len(self.envs) if self.updating else 0
        return [self.sample_update_batch() for _ in range(count)]

    def reset_networks_if_due(self) -> None:
        """Every ``optim.reset_interval`` env steps, reinitialise the networks
        (:meth:`~tqc_rl.update.Updater.reset_networks`, drawing from the run's generator)."""
        optim = self.config.optim
        if optim.reset_interval and self.step % optim.reset_interval == 0:
            self.algorithm.updater.reset_networks(
                self.generator, layers=optim.reset_layers, temperature=optim.reset_temperature
            )

    def run(self, until: int | None = None) -> TrainResult:
        """Train until env step ``until`` (default: ``total_steps``) or a signal.

        SIGINT and SIGTERM, or a stop request in the run directory (:meth:`check_stop_request`),
        finish the current iteration, save a checkpoint and return with
        ``status="interrupted"``. Raises :class:`TrainingDivergedError` on a non-finite loss
        output, and :class:`NonFiniteTransitionError` on a non-finite
        observation or reward with ``env.non_finite="stop"``, without saving.
        """
        config = self.config
        end = config.total_steps if until is None else min(until, config.total_steps)
        with training_session([self], self.request_stop) as bar:
            while self.step < end and not self.stop_requested:
                self.iterate()
                show_progress(bar, [self])
                self.check_stop_request()
        return self.finish()

    def finish(self) -> TrainResult:
        """After the loop: checkpoint and report it interrupted, completed or paused."""
        if self.stop_requested:
            self.save_checkpoint()
            return self._result("interrupted")
        if self.step >= self.config.total_steps:
            self.save_checkpoint()
            _write_json(self.run_dir / SUMMARY_FILE, self.record.summary(self.step, self.updates))
            return self._result("completed")
        self.raise_if_diverged()
        return self._result("paused")

    @property
    def updating(self) -> bool:
        """Whether the next iteration (the one taking env step ``step + 1``) updates."""
        return self.step >= self.config.learning_starts

    @property
    def acts_at_random(self) -> bool:
        """Whether the next iteration's actions are uniform (the first ``random_steps``)."""
        return self.step < self.config.random_steps

    def sample_update_batch(self) -> TensorDictBase:
        """A replay batch ``[B]`` for the next update, with the loss's draws.

        With ``her.enabled`` the batch is relabelled (:class:`~tqc_rl.goals.HindsightRelabeller`,
        drawing from the run's generator), then, with ``networks.normalize_observations``,
        its observations are normalised with the statistics of the moment.

        For a loss with ``tensor_keys.action_noise`` (TQC, SAC) the batch holds the
        standard normal draws of its reparameterised actions, ``[B, A]``, the target's
        (under ``"next"``) drawn first, so that the update itself draws nothing and the
        same numbers come out however it runs (eager, compiled, batched over seeds).
        """
        normalizer = self.algorithm.normalizer
        if self.relabeller is not None:
            batch = self.relabeller.sample(self.buffer, self.generator, normalizer)
        else:
            batch = self.buffer.sample()
            if normalizer is not None:
                normalizer.normalize_batch(batch)
        loss = self.algorithm.updater.loss
        if isinstance(loss, MaxEntropyLoss):
            key = loss.tensor_keys.action_noise
            batch.set(("next", key), self.standard_normal(batch.batch_size))
            batch.set(key, self.standard_normal(batch.batch_size))
        return batch

    def standard_normal(self, batch_size: Sequence[int]) -> torch.Tensor:
        """Standard normal draws ``[*batch_size, A]`` on the device, from the run's generator."""
        shape = (*batch_size, self.env.action_spec.shape[-1])
        return torch.randn(shape, device=self.device, generator=self.generator)

    def act(self, state: TensorDictBase) -> TensorDictBase:
        """``state`` ``[]`` or ``[E]`` (CPU) with its ``action``, drawn from the run's
        generator: uniform in ``[-1, 1]`` for the first ``random_steps`` env steps, then
        the policy's exploratory action (:func:`~tqc_rl.acting.exploratory_action`)."""
        if self.acts_at_random:
            shape = (*state.batch_size, *self.env.action_spec.shape)
            action = random_action(shape, self.generator, self.device)
        else:
            observation = state.select(*self.algorithm.policy.in_keys).to(self.device)
            noise = self.standard_normal(state.batch_size)
            with torch.no_grad():
                action = exploratory_action(self.algorithm.policy, observation, noise,
                                            self.algorithm.exploration_sigma)  # fmt: skip
        return state.set("action", action.cpu())  # the one host sync of an iteration

    def step_env(self, state: TensorDictBase) -> TensorDictBase:
        """Step each env with its row of ``state``'s action (TorchRL's
        ``step_and_maybe_reset``); the transitions, ``[]`` or ``[E]`` as ``state`` (CPU),
        in env order.

        An env is reset at its episode's end. A non-finite step is not returned
        (:meth:`_is_finite`): with ``env.non_finite="reset"`` that env's episode restarts
        and the policy acts again from its first state.
        """
        if state.batch_dims == 0:
            transition, self.state = self._step_one(self.env, state)
            return transition
        steps = [self._step_one(env, row) for env, row in zip(self.envs, state.unbind(0))]
        self.state = torch.stack([next_state for _, next_state in steps])
        return torch.stack([transition for transition, _ in steps])

    def _step_one(
        self, env: EnvBase, state: TensorDictBase
    ) -> tuple[TensorDictBase, TensorDictBase]:
        """One env's finite transition ``[]`` from ``state`` and its next state."""
        transition, next_state = env.step_and_maybe_reset(state)
        while not self._is_finite(transition):
            transition, next_state = env.step_and_maybe_reset(self.act(env.reset()))
        return transition, next_state

    def store(self, transition: TensorDictBase) -> None:
        """Add ``transition`` (``[]``, or ``[E]`` in env order) to the replay buffer (raw
        observations; the normaliser's statistics take the next observations), count the
        env steps, log ended episodes."""
        stored = transition.select(*self.transition_keys)
        if stored.batch_dims == 0:
            self.buffer.add(stored)
        else:
            self.buffer.extend(stored)
        if self.algorithm.normalizer is not None:
            self.algorithm.normalizer.update(transition["next", "observation"])
        self.step += transition.numel()
        self.record.log_episodes(transition, self.step)

    def boundary_due(self) -> bool:
        """Whether :meth:`after_step` logs, evaluates or checkpoints at this step."""
        config = self.config
        intervals = (config.logging.interval, config.eval.interval, config.checkpoint.interval)
        return any(self.step % interval == 0 for interval in intervals)

    def after_step(self) -> None:
        """Log, evaluate and checkpoint when this step is on their intervals."""
        config = self.config
        if self.step % config.logging.interval == 0:
            self.raise_if_diverged()
            self.record.log_metrics(self.step, self.updates)
        if self.step % config.eval.interval == 0:
            self._evaluate()
        if self.step % config.checkpoint.interval == 0:
            self.save_checkpoint()

    def _is_finite(self, batch: TensorDictBase) -> bool:
        """Whether the step's observation and reward are finite (CPU tensors: no device sync).

        When not, raise :class:`NonFiniteTransitionError` (``env.non_finite="stop"``) or
        count it (``"reset"``: the caller resets the episode); the transition is not stored.
        """
        observation, reward = batch["next", "observation"], batch["next", "reward"]
        if torch.cat([observation.flatten(), reward.flatten()]).isfinite().all():
            return True
        key = "reward" if observation.isfinite().all() else "observation"
        if self.config.env.non_finite == "stop":
            raise NonFiniteTransitionError(
                f"non-finite {key} from {self.config.env.id} at env step {self.step + 1}; "
                f"stopped before storing it, {self._last_checkpoint()}"
            )
        self.record.count_non_finite_reset(self.step)
        return False

    def _last_checkpoint(self) -> str:
        """Where the last good checkpoint is, for error messages."""
        step = self.checkpoint_step
        if step is None:
            return "no checkpoint had been saved yet"
        return f"the last good checkpoint is {self.checkpoint_path} (env step {step})"

    def raise_if_diverged(self) -> None:
        """Stop on a non-finite loss output since the last log, before anything is written.

        Called before every log, evaluation and checkpoint, so a diverged run never
        overwrites the last good checkpoint.
        """
        non_finite = self.record.non_finite()
        if non_finite is not None:
            step, name = non_finite
            raise TrainingDivergedError(
                f"non-finite {name} at env step {step}; stopped, {self._last_checkpoint()}"
            )

    def _evaluate(self) -> None:
        self.raise_if_diverged()
        returns, success = evaluate(
            self.eval_env, self.algorithm.policy, self.config.eval.episodes, self.device
        )
        mean, std = returns.mean().item(), returns.std(unbiased=False).item()
        success_rate = None if success is None else success.double().mean().item()
        self.record.add_evaluation(self.step, mean, std, success_rate)

    def request_stop(self, signum: int) -> None:
        """Stop after the current iteration, with a checkpoint (SIGINT and SIGTERM do this)."""
        self._stop_signal = signum

    def check_stop_request(self) -> int | None:
        """Every ``STOP_CHECK_STEPS`` env steps, act on a stop request file in the run
        directory as on its signal (a sweep trial has no signal handler); return its signal."""
        if self.step % (STOP_CHECK_STEPS * len(self.envs)):
            return None
        signum = read_stop_request(self.run_dir)
        if signum is not None:
            self.request_stop(signum)
        return signum

    @property
    def stop_requested(self) -> bool:
        return self._stop_signal is not None

    # ------------------------------------------------------------- state & files
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit for bit (:func:`run_state`)."""
        return run_state(self.step, self._parts())

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; log files are cut back to their checkpointed size.

        The env's reset replays the checkpointed episode (:class:`EpisodeReplay`).
        """
        self.step = self.checkpoint_step = load_run_state(state, self._parts())
        self.state = self.reset_envs()

    def _parts(self) -> RunParts:
        updater = self.algorithm.updater
        return RunParts(updater, self.generator, self.replay_shards, self.buffer, self.envs,
                        self.eval_env, self.record, self.algorithm.normalizer)  # fmt: skip

    def save_checkpoint(self) -> None:
        self.raise_if_diverged()
        self.record.advance_wall_time()
        save_checkpoint(self.checkpoint_path, self.state_dict())
        self.replay_shards.commit()
        self.checkpoint_step = self.step

    def final_score(self) -> float | None:
        """Mean return of the last ``eval.final_window`` evaluations (paper protocol)."""
        return self.record.final_score()

    def _result(self, status: str) -> TrainResult:
        return TrainResult(self.run_dir, status, self.step, self.final_score(), self._stop_signal)

    def close(self) -> None:
        """Close the environments and release the run directory."""
        for env in self.envs:
            env.close()
        self.eval_env.close()
        self._lock.close()


def iterate(trainers: Sequence[Trainer], act: Act, update: Update) -> None:
    """One iteration of every trainer in ``trainers`` (one run, or S seeds of one run
    configuration in one process), top to bottom: each one's update batches (drawn from
    its own generator, in its own order), the actions (``act``), the updates (``update``;
    started before the env steps, so on CUDA they run while the CPU steps the envs), each
    one's env step and store, its loss outputs logged, its network reset when due, and,
    when the step is on an interval, every trainer's logs, evaluations and checkpoints
    (none of them if any trainer's loss became non-finite)."""
    batches = [trainer.sample_update_batches() for trainer in trainers]
    states = act(trainers)
    outputs = update(trainers, batches)
    for trainer, state in zip(trainers, states, strict=True):
        trainer.store(trainer.step_env(state))
    for trainer, trainer_outputs in zip(trainers, outputs, strict=True):
        for output in trainer_outputs:
            trainer.record.add_metrics(trainer.step, output)
        trainer.reset_networks_if_due()
    if trainers[0].boundary_due():
        for trainer in trainers:
            trainer.raise_if_diverged()
        for trainer in trainers:
            trainer.after_step()


def act_each(trainers: Sequence[Trainer]) -> list[TensorDictBase]:
    """Each trainer's own :meth:`Trainer.act` at its current state."""
    return [trainer.act(trainer.state) for trainer in trainers]


def update_each(
    trainers: Sequence[Trainer], batches: Sequence[list[TensorDictBase]]
) -> list[list[TensorDictBase]]:
    """Each trainer's updates, one ``updater.step`` per batch, in order."""
    return [[trainer.algorithm.updater.step(batch) for batch in trainer_batches]
            for trainer, trainer_batches in zip(trainers, batches, strict=True)]  # fmt: skip


def train(
    config: TrainConfig,
    run_dir: str | Path | None = None,
    *,
    on_evaluation: OnEvaluation | None = None,
    algorithm: AlgorithmBuilder | None = None,
) -> TrainResult:
    """Start a run of ``config`` in ``run_dir`` (default: :func:`new_run_dir`).

    ``on_evaluation(step, mean, std)`` is called after each evaluation is recorded (e.g.
    to report it to a sweep). ``algorithm(config, specs)`` builds the policy, loss and
    updater (``None``: :func:`~tqc_rl.train.algorithms.build_algorithm`, from the config's
    ``algorithm``, ``networks``, ``loss`` and ``optim`` keys); a builder of one's own trains
    any TorchRL ``LossModule`` with the same run directory, checkpoints, resume,
    evaluation and logs (docs/training.md). Raises :class:`RunLockedError` when another
    process holds ``run_dir``.
    """
    trainer = Trainer(config, run_dir, on_evaluation=on_evaluation, algorithm=algorithm)
    try:
        write_config(trainer.run_dir, config)
        return trainer.run()
    finally:
        trainer.close()


def resume(
    run_dir: str | Path,
    overrides: Sequence[str] = (),
    *,
    on_evaluation: OnEvaluation | None = None,
    algorithm: AlgorithmBuilder | None = None,
) -> TrainResult:
    """Continue the run in ``run_dir`` from its checkpoint (see :func:`load_run`).

    ``on_evaluation`` as in :func:`train` (for the evaluations after the checkpoint);
    ``algorithm``: the builder the run was started with (a checkpoint holds the state, not
    the code, of a builder of one's own). Raises :class:`RunLockedError`, before changing
    anything, when another process holds ``run_dir``.
    """
    config, state = load_run(run_dir, overrides)
    trainer = Trainer(config, Path(run_dir), on_evaluation=on_evaluation, algorithm=algorithm)
    try:
        trainer.load_state_dict(state)
        write_config(trainer.run_dir, config)
        return trainer.run()
    finally:
        trainer.close()

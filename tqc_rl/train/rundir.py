"""The run directory: its layout, its creation and lock, and reading a run back.

A run directory holds (docs/training.md, "Run directory", has the whole list)::

    config.yaml               the resolved config (rewritten at each resume)
    checkpoints/checkpoint.pt the latest checkpoint (with its .sha256)
    replay/shard-*.pt         the replay storage the checkpoint lists (train/replay_store.py)
    evaluations.csv           one line per evaluation: step,return_mean,return_std
                              (then success_rate, on a goal env)
    summary.json              the final score and timings, once the run completed
    metrics/                  the CSV or TensorBoard logger's files
    run.lock                  the lock of the process that writes it
    stop_request              a signal number: stop at the next check, with a checkpoint
                              (a sweep's driver writes it; removed when the run starts)

:func:`new_run_dir` creates one, :func:`hold_run` locks it, :func:`write_config` and
:func:`read_config` write and read its config, :func:`load_run` reads its config and
checkpoint back, :func:`load_agent` rebuilds its trained agent, and
:func:`write_stop_request` / :func:`read_stop_request` ask a run in another process to stop.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import signal
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import torch
import yaml
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.objectives import LossModule

from tqc_rl.envs import TRANSITION_KEYS
from tqc_rl.goals.env import make_any_env
from tqc_rl.overrides import split_override, to_yaml
from tqc_rl.train.algorithms import EnvSpecs, build_algorithm
from tqc_rl.train.checkpoint import CheckpointError, load_checkpoint
from tqc_rl.train.config import TrainConfig, apply_overrides, config_from_dict

CONFIG_FILE = "config.yaml"
CHECKPOINT_FILE = Path("checkpoints") / "checkpoint.pt"
EVALUATIONS_FILE = "evaluations.csv"
SUMMARY_FILE = "summary.json"
METRICS_DIR = "metrics"
REPLAY_DIR = "replay"
LOCK_FILE = "run.lock"
STOP_FILE = "stop_request"
RESUME_OVERRIDABLE = ("total_steps", "logging.progress_bar")


class RunLockedError(RuntimeError):
    """Another process holds the run directory (see :func:`hold_run`)."""


def new_run_dir(config: TrainConfig) -> Path:
    """Create ``<logging.root>/<recipe>/<timestamp>-seed<k>`` and return it.

    The directory is made with one exclusive ``mkdir``; when it exists (another run
    started in the same second) a ``-1``, ``-2``, ... suffix is tried, so no two calls,
    in any processes, return the same directory.
    """
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(config.logging.root) / config.recipe / f"{stamp}-seed{config.seed}"
    base.parent.mkdir(parents=True, exist_ok=True)
    run_dir, suffix = base, 0
    while True:
        try:
            run_dir.mkdir()
            return run_dir
        except FileExistsError:
            suffix += 1
            run_dir = base.with_name(f"{base.name}-{suffix}")


def config_file(run_dir: str | Path) -> Path | None:
    """The config file of ``run_dir``; ``None`` when it has none."""
    path = Path(run_dir) / CONFIG_FILE
    return path if path.is_file() else None


def write_config(run_dir: str | Path, config: TrainConfig) -> Path:
    """Write ``config`` resolved, as YAML, to ``run_dir/config.yaml`` (atomically)."""
    path = Path(run_dir) / CONFIG_FILE
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(to_yaml(config))
    os.replace(partial, path)
    return path


def read_config(run_dir: str | Path) -> TrainConfig:
    """The config a run directory records (:func:`config_file`); ``ValueError`` if none."""
    path = config_file(run_dir)
    if path is None:
        raise ValueError(f"{run_dir} is not a run directory (no {CONFIG_FILE})")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        reason = " ".join(str(error).split())  # one line
        raise ValueError(f"{path} is not valid YAML: {reason}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} holds no config mapping")
    return config_from_dict(data)


_HELD_RUNS: set[str] = set()  # real paths of the run directories this process holds


@contextmanager
def hold_run(run_dir: str | Path) -> Iterator[None]:
    """Hold the exclusive lock of ``run_dir`` (created if missing) while the block runs.

    The lock is an ``flock`` on ``run_dir/run.lock``, which holds the owner's pid; the
    kernel releases it when the process ends, by a crash or ``kill -9`` too. Holding it
    again in the same process is a no-op. Raises :class:`RunLockedError` when another
    process holds it.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    key = os.path.realpath(run_dir)
    if key in _HELD_RUNS:
        yield
        return
    descriptor = os.open(run_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(descriptor, 32, 0).decode(errors="replace").strip() or "?"
            raise RunLockedError(
                f"{run_dir} is in use by another process (pid {owner}); it is left as it is"
            ) from None
        os.ftruncate(descriptor, 0)
        os.pwrite(descriptor, f"{os.getpid()}\n".encode(), 0)
        _HELD_RUNS.add(key)
        try:
            yield
        finally:
            _HELD_RUNS.discard(key)
    finally:
        os.close(descriptor)


def write_stop_request(run_dir: str | Path, signum: int) -> None:
    """Ask the run training in ``run_dir`` to stop as on signal ``signum`` (atomically)."""
    path = Path(run_dir) / STOP_FILE
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(f"{signum}\n")
    os.replace(partial, path)


def read_stop_request(run_dir: Path) -> int | None:
    """The signal number of ``run_dir``'s stop request; ``None`` when there is none."""
    try:
        text = (run_dir / STOP_FILE).read_text()
    except FileNotFoundError:
        return None
    return int(text) if text.strip().isdigit() else signal.SIGINT


def load_run(run_dir: str | Path, overrides: Sequence[str] = ()) -> tuple[TrainConfig, dict]:
    """Config and checkpoint of a run directory (the config is validated by the
    :class:`~tqc_rl.train.loop.Trainer` that continues it); nothing is written.

    ``overrides`` may change only :data:`RESUME_OVERRIDABLE` keys. Raises
    ``ValueError`` (:class:`CheckpointError`) for a missing directory or checkpoint, a
    corrupt or unsafe checkpoint, or a disallowed override.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CheckpointError(f"no run directory {run_dir}")
    state = load_checkpoint(run_dir / CHECKPOINT_FILE)
    try:
        config = config_from_dict(state["config"])
    except (KeyError, TypeError) as error:
        raise CheckpointError(
            f"{run_dir / CHECKPOINT_FILE} has no valid config ({error})"
        ) from None
    for item in overrides:
        key = split_override(item)[0]
        if key not in RESUME_OVERRIDABLE:
            raise ValueError(
                f"when resuming only {', '.join(RESUME_OVERRIDABLE)} can be overridden, got {key!r}"
            )
    return apply_overrides(config, overrides), state


def transition_bytes(env: EnvBase) -> int:
    """Bytes of one stored transition of ``env``: its ``TRANSITION_KEYS`` and the ``index``.

    (``TensorDictReplayBuffer`` stores each transition's int64 slot index with it.)
    """
    fake = env.fake_tensordict()
    keys = sum(fake[key].numel() * fake[key].element_size() for key in TRANSITION_KEYS)
    return keys + torch.empty((), dtype=torch.int64).element_size()


def format_bytes(count: float) -> str:
    """``count`` bytes in the largest SI unit that keeps the number at least 1: ``"1.50 GB"``,
    ``"999 B"``."""
    units = ("B", "kB", "MB", "GB", "TB", "PB")
    power = 0
    while count >= 1000 and power < len(units) - 1:
        count, power = count / 1000, power + 1
    return f"{count:.0f} B" if power == 0 else f"{count:.2f} {units[power]}"


def network_bytes(config: TrainConfig, observation_dim: int, action_dim: int) -> int:
    """An upper bound of the bytes of a checkpoint's networks and optimizer states.

    The actor ``observation_dim -> actor_cells -> 2 * action_dim`` and the ``N`` critics
    ``observation_dim + action_dim -> critic_cells -> M``, float32, each parameter held at
    most four times (itself, a target copy, Adam's two moments); counted from the config,
    without building the networks.
    """

    def mlp(sizes: Sequence[int]) -> int:  # weights and biases
        return sum((inputs + 1) * outputs for inputs, outputs in zip(sizes, sizes[1:]))

    nets = config.networks
    actor = mlp([observation_dim, *nets.actor_cells, 2 * action_dim])
    critic = mlp([observation_dim + action_dim, *nets.critic_cells, nets.n_quantiles])
    return 4 * 4 * (actor + nets.n_critics * critic)


def disk_space_warning(config: TrainConfig) -> str | None:
    """A one-line warning when the disk of ``config.logging.root`` cannot hold the run.

    A run's replay shards cover at most ``capacity + 2 * checkpoint.interval`` transitions
    (the listed ones and a new block before the oldest is deleted; train/replay_store.py),
    or ``total_steps``, and the checkpoint is at most two copies (during its replacement)
    of the networks and optimizer states (:func:`network_bytes`). ``None`` when the free
    space is enough.
    """
    env = make_any_env(config.env.id, seed=config.seed)
    try:
        per_transition = transition_bytes(env)
        dims = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    finally:
        env.close()
    networks = network_bytes(config, *dims)
    stored = min(config.total_steps, config.replay.capacity + 2 * config.checkpoint.interval)
    needed = stored * per_transition + 2 * networks
    root = Path(config.logging.root).absolute()
    while not root.exists():
        root = root.parent
    free = shutil.disk_usage(root).free
    if free >= needed:
        return None
    return (
        f"{root} has {format_bytes(free)} free, but this run's replay shards and checkpoint "
        f"need up to {format_bytes(needed)} ({stored} transitions of {per_transition} bytes "
        f"and {format_bytes(networks)} of networks, twice); it will stop when the disk is full"
    )


@dataclass
class TrainedAgent:
    """The agent of one run directory at its latest checkpoint.

    Attributes:
        run_dir: the run directory.
        config: its resolved training config.
        step: env steps at the checkpoint.
        policy: the policy the training loop acts with (parameters loaded).
        loss: the trained loss module (actor, critics, temperature).
        final_return: ``final_score`` of ``summary.json`` (mean of the last evaluations),
            ``None`` when the run has no summary or no evaluation.
    """

    run_dir: Path
    config: TrainConfig
    step: int
    policy: TensorDictModuleBase
    loss: LossModule
    final_return: float | None


def load_agent(run_dir: str | Path, *, device: str | None = None) -> TrainedAgent:
    """Rebuild the agent of ``run_dir``'s latest checkpoint.

    The algorithm is built as the training loop builds it (:func:`build_algorithm` with the
    specs of the run's env) on ``device`` (default: the run's ``config.device``, which
    ``config`` then records), and the checkpoint's parameters are loaded into it. Raises
    ``ValueError`` for a missing run directory or checkpoint (from :func:`load_run`).
    """
    run_dir = Path(run_dir)
    config, state = load_run(run_dir)
    if device is not None:
        config.device = device
    env = make_any_env(config.env.id, seed=config.seed)
    specs = EnvSpecs(env.observation_spec["observation"].shape[-1], env.action_spec)
    env.close()
    algorithm = build_algorithm(config, specs)
    algorithm.updater.load_state_dict(state["algorithm"])
    if algorithm.normalizer is not None:
        algorithm.normalizer.load_state_dict(state["normalizer"])
    summary_path = run_dir / SUMMARY_FILE
    final_return = None
    if summary_path.is_file():
        final_return = json.loads(summary_path.read_text()).get("final_score")
    return TrainedAgent(
        run_dir=run_dir,
        config=config,
        step=int(state["step"]),
        policy=algorithm.policy,
        loss=algorithm.updater.loss,
        final_return=final_return,
    )

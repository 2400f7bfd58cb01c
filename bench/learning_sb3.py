"""bench.learning's sb3-contrib runs: sb3-contrib's TQC aligned with tqc_rl's warm-up,
its CrossQ, their evaluation, checkpoints and training in this process."""

from __future__ import annotations

import json
import os
import shutil
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bench.learning_runs import (
    SB3_CHECKPOINTS,
    SB3_CROSSQ,
    TASKS,
    Settings,
    Timing,
    _crash,
    _fresh_start,
    _write_atomic,
    write_summary,
)
from tqc_rl.evaluation import EVAL_SEED_OFFSET
from tqc_rl.train.rundir import EVALUATIONS_FILE


def _aligned_tqc_class() -> type:
    from sb3_contrib import TQC

    class AlignedTQC(TQC):
        """sb3-contrib's TQC with tqc_rl's warm-up: ``random_steps`` random actions, and
        updates once ``max(random_steps, batch)`` transitions are in (pass
        ``learning_starts`` = that minus one: sb3 trains when ``num_timesteps >
        learning_starts``)."""

        random_steps = 0

        def _sample_action(self, learning_starts: int, *args: Any, **kwargs: Any) -> Any:
            return super()._sample_action(self.random_steps, *args, **kwargs)

    return AlignedTQC


def sb3_class(lib: str) -> type:
    """The sb3-contrib algorithm a run of ``lib`` (one of :data:`SB3_LIBS`) trains."""
    if lib == "sb3":
        return _aligned_tqc_class()
    from sb3_contrib import CrossQ

    return CrossQ


def make_sb3_crossq(lib: str, seed: int, settings: Settings, env: Any) -> Any:
    """sb3-contrib's ``CrossQ`` at its defaults but ``SB3_CROSSQ[lib]``'s policy_kwargs (the
    replay holds the whole run)."""
    return sb3_class(lib)("MlpPolicy", env, buffer_size=settings.steps, seed=seed,
                          device=settings.device, policy_kwargs=SB3_CROSSQ[lib])  # fmt: skip


def make_sb3(task: str, seed: int, settings: Settings, env: Any) -> Any:
    model = _aligned_tqc_class()(
        "MlpPolicy",
        env,
        learning_rate=settings.lr,
        buffer_size=settings.steps,
        learning_starts=settings.learning_starts - 1,
        batch_size=settings.batch_size,
        tau=settings.tau,
        gamma=settings.gamma,
        train_freq=1,
        gradient_steps=1,
        ent_coef="auto_1.0",
        target_entropy="auto",
        top_quantiles_to_drop_per_net=TASKS[task][1],
        policy_kwargs={
            "n_critics": settings.n_critics,
            "n_quantiles": settings.n_quantiles,
            "net_arch": {"pi": list(settings.cells), "qf": list(settings.cells)},
        },
        device=settings.device,
        seed=seed,
    )
    model.random_steps = settings.random_steps
    return model


def sb3_episodes(
    model: Any,
    env: Any,
    episodes: int,
    seed: int | None,
    prepare: Callable[[Any], Any] | None = None,
) -> list[tuple[float, dict[str, Any]]]:
    """``episodes`` whole deterministic episodes of ``model`` on the gymnasium ``env``, the
    first reset with ``seed``: each one's return and last step's info. ``prepare`` maps an
    observation to the policy's input (default: as it is)."""
    results = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed if episode == 0 else None)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs if prepare is None else prepare(obs), deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            done = terminated or truncated
        results.append((total, info))
    return results


def evaluate_sb3(model: Any, env: Any, episodes: int, seed: int | None) -> tuple[float, float]:
    """Mean and std (population) of ``episodes`` whole deterministic episodes."""
    returns = [total for total, _ in sb3_episodes(model, env, episodes, seed)]
    return float(np.mean(returns)), float(np.std(returns))


class _Stop(Exception):
    """Raised at the start of an sb3 rollout after SIGINT/SIGTERM: a consistent point."""


def _next_multiple(step: int, interval: int) -> int:
    return (step // interval + 1) * interval


def _latest_sb3_checkpoint(run_dir: Path) -> Path | None:
    folder = run_dir / SB3_CHECKPOINTS
    found = [p for p in folder.glob("step*") if p.is_dir() and p.name[4:].isdigit()]
    return max(found, key=lambda p: int(p.name[4:]), default=None)


def _save_sb3_checkpoint(run_dir: Path, model: Any, state: dict[str, Any]) -> None:
    """Model, optimisers, replay buffer and loop state into ``checkpoints/step<k>``.

    Written under a temporary name and renamed into place, so a checkpoint is complete
    or absent; older ones are removed afterwards.
    """
    folder = run_dir / SB3_CHECKPOINTS
    final, temporary = folder / f"step{state['step']}", folder / f"step{state['step']}.tmp"
    shutil.rmtree(temporary, ignore_errors=True)
    temporary.mkdir(parents=True)
    model.save(temporary / "model.zip")
    model.save_replay_buffer(temporary / "replay_buffer.pkl")
    (temporary / "state.json").write_text(json.dumps(state))
    shutil.rmtree(final, ignore_errors=True)
    os.replace(temporary, final)
    for old in folder.iterdir():
        if old != final:
            shutil.rmtree(old, ignore_errors=True)


def run_sb3(run_dir: Path, lib: str, task: str, seed: int, settings: Settings,
            crash_after: int | None) -> int:  # fmt: skip
    """Train (or resume) sb3-contrib's TQC (``lib`` sb3) or CrossQ (sb3_crossq)."""
    import gymnasium
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(settings.threads)
    env, eval_env = gymnasium.make(task), gymnasium.make(task)
    checkpoint = _latest_sb3_checkpoint(run_dir)
    if checkpoint is None:
        _fresh_start(run_dir)
        model = (make_sb3(task, seed, settings, env) if lib == "sb3"
                 else make_sb3_crossq(lib, seed, settings, env))  # fmt: skip
        state = {"step": 0, "evaluations": [], "wall_time": 0.0, "cpu_time": 0.0}
    else:
        state = json.loads((checkpoint / "state.json").read_text())
        model = sb3_class(lib).load(checkpoint / "model.zip", env=env, device=settings.device)
        model.load_replay_buffer(checkpoint / "replay_buffer.pkl")
        model.set_random_seed(seed + state["step"])
        model._last_obs = None  # learn() starts a fresh episode
        if state["evaluations"]:
            eval_env.unwrapped.np_random.bit_generator.state = state["eval_env_rng"]
        print(f"resumed from {checkpoint} (env step {state['step']})", flush=True)
    evaluations = [tuple(row) for row in state["evaluations"]]
    rows = "".join(f"{s},{m!r},{d!r}\n" for s, m, d in evaluations)
    _write_atomic(run_dir / EVALUATIONS_FILE, rows)  # drops rows past the checkpoint
    timing = Timing(run_dir, cpu_base=state["cpu_time"])
    stop: list[int] = []

    class StopOnSignal(BaseCallback):
        def _on_rollout_start(self) -> None:
            if stop:
                raise _Stop

        def _on_step(self) -> bool:
            return True

    previous = {signum: signal.signal(signum, lambda signum, frame: stop.append(signum))
                for signum in (signal.SIGINT, signal.SIGTERM)}  # fmt: skip
    callback = StopOnSignal()
    started, wall_base = time.perf_counter(), state["wall_time"]

    def checkpoint_now() -> None:
        _save_sb3_checkpoint(run_dir, model, {
            "step": model.num_timesteps,
            "evaluations": evaluations,
            "wall_time": wall_base + time.perf_counter() - started,
            "cpu_time": timing.cpu_time(),
            "eval_env_rng": eval_env.unwrapped.np_random.bit_generator.state,
        })  # fmt: skip

    try:
        while model.num_timesteps < settings.steps:
            step = model.num_timesteps
            until = min(
                settings.steps,
                _next_multiple(step, settings.eval_interval),
                _next_multiple(step, settings.checkpoint_interval),
            )
            try:
                model.learn(until - step, callback=callback, reset_num_timesteps=False)
            except _Stop:
                checkpoint_now()
                print(f"sb3 run interrupted at env step {model.num_timesteps}", flush=True)
                return 128 + stop[0]
            step = model.num_timesteps
            if step % settings.eval_interval == 0:
                began = time.perf_counter()
                first = None if evaluations else seed + EVAL_SEED_OFFSET  # then the env's RNG
                mean, std = evaluate_sb3(model, eval_env, settings.eval_episodes, first)
                evaluations.append((step, mean, std))
                with open(run_dir / EVALUATIONS_FILE, "a") as file:
                    file.write(f"{step},{mean!r},{std!r}\n")
                timing.record(len(evaluations) - 1, time.perf_counter() - began)
                _crash(step, crash_after)
            if step % settings.checkpoint_interval == 0 or step >= settings.steps:
                checkpoint_now()
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    wall_time = wall_base + time.perf_counter() - started
    write_summary(run_dir, lib, task, seed, settings, model.num_timesteps, model._n_updates,
                  wall_time)  # fmt: skip
    return 0

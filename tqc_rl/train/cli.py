"""``tqc-rl train | list | plot | plot-study | eval``: the training commands of the CLI."""

from __future__ import annotations

import argparse
import ctypes.util
import os
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import imageio
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from tqc_rl.cli import EXIT_RUN_IN_USE, EXIT_WRITE_FAILED, Command, UsageError, add_run_dirs
from tqc_rl.envs import gymnasium_env
from tqc_rl.evaluation import EVAL_SEED_OFFSET, cpu_policy, evaluate
from tqc_rl.goals.env import make_any_env
from tqc_rl.overrides import split_override, to_yaml
from tqc_rl.train.config import TrainConfig, apply_overrides, parse_seeds, validate_config
from tqc_rl.train.loop import TrainingDivergedError, TrainResult, resume, train
from tqc_rl.train.plotting import plot_runs, plot_study
from tqc_rl.train.recipes import RECIPES, get_recipe
from tqc_rl.train.rundir import RunLockedError, disk_space_warning, load_agent, load_run
from tqc_rl.train.vectorized import check_vectorizable, resume_vectorized, train_vectorized


def _train_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("items", nargs="*", metavar="RECIPE [key=value ...]")
    parser.add_argument(
        "--resume",
        action="append",
        metavar="RUN_DIR",
        help="continue the run in RUN_DIR; repeated (--resume A --resume B: the seeds of a "
        "--vectorize run), the runs continue together in one process",
    )
    parser.add_argument(
        "--seeds",
        help="run every config of RECIPE with each seed, e.g. 0-9 or 0,3,7, one seed after "
        "the other (default: the recipe's seed, or the seed= override)",
    )
    parser.add_argument(
        "--vectorize",
        action="store_true",
        help="with --seeds: train the seeds of each config together in one process, their "
        "updates batched (algorithms tqc and sac); each seed still gets its own run directory",
    )
    parser.add_argument(
        "--print-config",
        action="store_true",
        help="print the resolved config(s) as YAML (a list, one item per run) and exit",
    )


def _plot_study_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("study", metavar="STUDY")
    add_run_dirs(parser, "study.png")
    parser.add_argument(
        "--window", type=int, default=100, help="smoothing window in evaluations (default 100)"
    )
    parser.add_argument(
        "--labels",
        default="*",
        help="comma-separated label patterns to draw, e.g. 'SAC *,BSAC *' (default: all)",
    )


def _eval_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN_DIR")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument(
        "--video",
        action="store_true",
        help="also record the first evaluation episode to RUN_DIR/videos/eval.mp4 (MuJoCo "
        "environments need an OpenGL backend: docs/training.md)",
    )


def recipe_configs(name: str, overrides: Sequence[str]) -> list[TrainConfig]:
    """The configs of recipe ``name`` with ``overrides`` applied, validated (env included)."""
    configs = [apply_overrides(config, overrides) for config in get_recipe(name).build()]
    for config in configs:
        validate_config(config)
        make_any_env(config.env.id, seed=config.seed).close()
    return configs


def _report(*results: TrainResult) -> int:
    """Print how the runs (one, or the seeds of a vectorized run) ended; the exit code."""
    for result in results:
        score = "-" if result.final_score is None else f"{result.final_score:.1f}"
        print(f"{result.status} at env step {result.step}: final score {score}, "
              f"run {result.run_dir}")  # fmt: skip
    interrupted = [result for result in results if result.status == "interrupted"]
    if interrupted:
        dirs = " ".join(f"--resume {result.run_dir}" for result in results)
        print(f"resume with: tqc-rl train {dirs}")
        return 128 + interrupted[0].signal_number
    return 0


def train_command(args: argparse.Namespace) -> int:
    try:
        if args.resume is not None:
            if args.seeds is not None or args.vectorize:
                raise UsageError(
                    "--seeds and --vectorize start new runs; they cannot be used with --resume"
                )
            if args.print_config:
                configs = [load_run(run_dir, args.items)[0] for run_dir in args.resume]
                print(to_yaml(configs[0] if len(configs) == 1 else configs), end="")
                return 0
            if len(args.resume) > 1:
                return _report(*resume_vectorized(args.resume, args.items))
            return _report(resume(args.resume[0], args.items))
        if not args.items:
            raise UsageError("give a RECIPE (see `tqc-rl list`) or --resume RUN_DIR")
        name, *overrides = args.items
        configs = recipe_configs(name, overrides)
        if args.vectorize and args.seeds is None:
            raise UsageError("--vectorize needs --seeds, e.g. --seeds 0-7 --vectorize")
        groups = [[config] for config in configs]  # the runs of one process each
        if args.seeds is not None:
            if any(split_override(item)[0] == "seed" for item in overrides):
                raise UsageError("give the seeds either with --seeds or as a seed= override")
            by_seed = [  # one row per seed, in the recipe's order of configs
                [apply_overrides(config, [f"seed={seed}"]) for config in configs]
                for seed in parse_seeds(args.seeds)
            ]
            if args.vectorize:  # one process per config, all its seeds
                groups = [list(seeds_of_config) for seeds_of_config in zip(*by_seed)]
                for group in groups:
                    check_vectorizable(group)
            else:
                groups = [[config] for row in by_seed for config in row]
        if args.print_config:
            print(to_yaml([config for group in groups for config in group]), end="")
            return 0
        for group in groups:
            for config in group:
                if warning := disk_space_warning(config):
                    print(f"tqc-rl train: warning: {warning}", file=sys.stderr)
            results = train_vectorized(group) if args.vectorize else [train(group[0])]
            code = _report(*results)
            if code:
                return code
        return 0
    except (TrainingDivergedError, RunLockedError, OSError) as error:
        print(f"tqc-rl train: {error}", file=sys.stderr)
        if isinstance(error, TrainingDivergedError):
            return 1
        return EXIT_RUN_IN_USE if isinstance(error, RunLockedError) else EXIT_WRITE_FAILED


def list_command(args: argparse.Namespace) -> int:
    width = max(map(len, RECIPES))
    for recipe in RECIPES.values():
        print(f"{recipe.name:<{width}}  {recipe.reproduces}")
    return 0


def plot_command(args: argparse.Namespace) -> int:
    counts = plot_runs(args.runs, args.output)
    for label, runs in counts.items():
        print(f"{label}: {runs} run{'s' * (runs > 1)}")
    print(f"wrote {args.output}")
    return 0


def plot_study_command(args: argparse.Namespace) -> int:
    labels = [pattern.strip() for pattern in args.labels.split(",") if pattern.strip()]
    _, counts = plot_study(args.study, args.runs, args.output, window=args.window, labels=labels)
    for (panel, label), runs in counts.items():
        print(f"{panel}, {label}: {runs} run{'s' * (runs > 1)}")
    print(f"wrote {args.output}")
    return 0


def eval_command(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    agent = load_agent(args.run_dir)
    config, device = agent.config, torch.device(agent.config.device)
    env = make_any_env(config.env.id, seed=config.seed + EVAL_SEED_OFFSET)
    returns, success = evaluate(env, agent.policy, args.episodes, device)
    env.close()
    success_text = "" if success is None else f", success rate {success.double().mean():.2f}"
    print(
        f"{config.env.id}, checkpoint at env step {agent.step}: return "
        f"{returns.mean().item():.1f} +- {returns.std(unbiased=False).item():.1f}"
        f"{success_text} over {args.episodes} episodes"
    )
    if args.video:
        return _record_video(config, agent.policy, device, agent.run_dir)
    return 0


def _record_video(
    config: TrainConfig, policy: TensorDictModuleBase, device: torch.device, run_dir: Path
) -> int:
    """Record one deterministic episode to ``RUN_DIR/videos/eval.mp4`` if rendering works.

    The episode is the first evaluation episode (same seed). The MP4 (H.264, through
    imageio-ffmpeg's own ffmpeg) holds the reset state and the state after each step, at
    the environment's ``render_fps`` (real time). Without a display and with ``MUJOCO_GL``
    unset, MuJoCo renders headless (:func:`_headless_gl_backend`). Where rendering fails,
    one line says why and the command returns 1.
    """
    chosen = _headless_gl_backend()
    if chosen is not None:
        os.environ["MUJOCO_GL"] = chosen  # read when the first frame creates the GL context
    path = run_dir / "videos" / "eval.mp4"
    env = None
    # GLFW reports a missing display as warnings before the error: kept for the message.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            env = make_any_env(
                config.env.id, seed=config.seed + EVAL_SEED_OFFSET, render_mode="rgb_array"
            )
            last, frames, fps, shape = _write_episode_video(env, cpu_policy(policy, device), path)
        except Exception as error:  # renderers raise many types when no GL context exists
            reasons = [str(w.message) for w in caught if "GLFW" in type(w.message).__name__]
            message = reasons[0] if reasons else str(error).strip() or type(error).__name__
            backend = os.environ.get("MUJOCO_GL")
            print(
                f"tqc-rl eval: no video: {config.env.id} cannot render here"
                f"{f' with MUJOCO_GL={backend}' if backend else ''} "
                f"({message.splitlines()[0]}); MuJoCo renders headless with MUJOCO_GL=egl "
                "(Debian: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0) or "
                "MUJOCO_GL=osmesa (apt-get install libosmesa6)",
                file=sys.stderr,
            )
            return 1
        finally:
            if env is not None:
                env.close()
    print(
        f"wrote {path}: one episode, {last['step_count'].item()} steps, return "
        f"{last['episode_reward'].item():.1f}; {frames} frames {shape[1]}x{shape[0]} at "
        f"{fps} fps (MUJOCO_GL={os.environ.get('MUJOCO_GL', 'default')})"
    )
    return 0


@torch.no_grad()
def _write_episode_video(
    env: EnvBase, act: Callable[[TensorDictBase], TensorDictBase], path: Path
) -> tuple[TensorDictBase, int, int, tuple[int, ...]]:
    """Run one deterministic episode of ``act`` on ``env`` (``render_mode="rgb_array"``),
    writing each frame to the MP4 ``path`` as it comes (memory does not grow with the
    episode). Returns the episode's last ``next`` entry, the frame count, the frame rate
    and the frame shape; removes the file if anything fails after it was opened."""
    gym_env = gymnasium_env(env)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        tensordict = env.reset()
        frame = gym_env.render()  # the first render creates the GL context
        if frame is None:
            raise RuntimeError(f"{gym_env.spec.id} rendered no frame")
        fps = gym_env.metadata.get("render_fps") or 30
        path.parent.mkdir(exist_ok=True)
        writer = imageio.get_writer(path, format="FFMPEG", fps=fps, codec="libx264")
        try:
            writer.append_data(frame)
            frames = 1
            while True:
                tensordict = env.step(act(tensordict))
                writer.append_data(gym_env.render())
                frames += 1
                if tensordict["next", "done"].any():
                    break
                tensordict = step_mdp(tensordict)
            writer.close()
        except BaseException:
            writer.close()
            path.unlink(missing_ok=True)
            raise
    return tensordict["next"], frames, fps, frame.shape


def _headless_gl_backend() -> str | None:
    """The ``MUJOCO_GL`` to set for rendering, or ``None`` to leave the choice as it is.

    ``None`` where the user set ``MUJOCO_GL``, off Linux, or where a display exists
    (``DISPLAY``/``WAYLAND_DISPLAY``: MuJoCo's default, GLFW, works there). Otherwise
    ``egl`` where the EGL library is installed (with Mesa it renders on the CPU, with a GPU
    driver on the GPU), else ``osmesa`` where OSMesa is, else ``egl``, whose failure message
    names the packages to install.
    """
    if "MUJOCO_GL" in os.environ or not sys.platform.startswith("linux"):
        return None
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    if ctypes.util.find_library("EGL") is None and ctypes.util.find_library("OSMesa"):
        return "osmesa"
    return "egl"


COMMANDS = (
    Command(
        "train",
        "train a recipe, or resume a run",
        train_command,
        _train_arguments,
        description="Train RECIPE with dotted key=value config overrides "
        "(e.g. loss.top_quantiles_to_drop_per_net=3 total_steps=20000 seed=1 device=cuda), "
        "or continue a run with --resume RUN_DIR [total_steps=N].",
    ),
    Command("list", "list the recipes and what each reproduces", list_command),
    Command(
        "plot",
        "learning curves, mean and std over seeds",
        plot_command,
        lambda parser: add_run_dirs(parser, "curves.png"),
    ),
    Command(
        "plot-study",
        "a study's figure: one panel per environment, one curve per run label",
        plot_study_command,
        _plot_study_arguments,
        description="Draw STUDY's figure (see `tqc-rl list`) from its runs found under "
        "RUN_DIR: one panel per environment, one curve per run label, returns smoothed over "
        "--window evaluations, mean and std over seeds.",
    ),
    Command("eval", "evaluate the latest checkpoint of a run", eval_command, _eval_arguments),
)

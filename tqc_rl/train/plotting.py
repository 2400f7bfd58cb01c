"""Learning curves from run directories, mean and std over seeds, and study figures."""

from __future__ import annotations

import fnmatch
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tqc_rl.train.config import TrainConfig
from tqc_rl.train.recipes import get_recipe
from tqc_rl.train.rundir import CONFIG_FILE, EVALUATIONS_FILE, config_file, read_config

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def find_runs(paths: Sequence[str | Path]) -> list[Path]:
    """Run directories named in ``paths``: each a run, or a folder holding runs."""
    runs = []
    for path in map(Path, paths):
        if config_file(path) is not None:
            found = [path]
        elif path.is_dir():
            found = sorted({p.parent for p in path.rglob(CONFIG_FILE)})
        else:
            found = []
        if not found:
            raise ValueError(f"{path} is not a run directory and holds none")
        runs.extend(found)
    return runs


def read_evaluations(run_dir: Path) -> np.ndarray:
    """The ``[E, 3]`` array of (env step, mean return, std return) of one run; ``[E, 4]``
    with the success rate of a goal env's run."""
    path = run_dir / EVALUATIONS_FILE
    if not path.is_file() or path.stat().st_size == 0:
        return np.empty((0, 3))
    return np.loadtxt(path, delimiter=",", ndmin=2)


SUCCESS_COLUMN = 3  # of read_evaluations' array, on a goal env


def plot_runs(paths: Sequence[str | Path], output: str | Path) -> dict[str, int]:
    """Plot mean +- std over the runs (seeds) of each recipe; return runs per recipe.

    The evaluation return, and beside it the success rate where the runs are on a goal
    env. Curves are cut to the evaluations that every run of the recipe has reached.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, list[np.ndarray]] = {}
    for run_dir in find_runs(paths):
        config = read_config(run_dir)
        label = f"{config.recipe} ({config.env.id})"
        evaluations = read_evaluations(run_dir)
        if len(evaluations):
            groups.setdefault(label, []).append(evaluations)
    if not groups:
        raise ValueError("none of the runs has an evaluation yet")
    success = any(run.shape[1] > SUCCESS_COLUMN for runs in groups.values() for run in runs)
    panels = {1: "evaluation return (deterministic policy)"}
    if success:
        panels[SUCCESS_COLUMN] = "evaluation success rate"
    figure, axes = plt.subplots(1, len(panels), figsize=(7 * len(panels), 4.5), squeeze=False)
    for (column, ylabel), ax in zip(panels.items(), axes[0]):
        for label, runs in groups.items():
            runs = [run for run in runs if run.shape[1] > column]
            if not runs:
                continue
            length = min(len(run) for run in runs)
            steps = runs[0][:length, 0]
            values = np.stack([run[:length, column] for run in runs])
            mean, std = values.mean(0), values.std(0)
            ax.plot(steps, mean, label=f"{label}, {len(runs)} seed{'s' * (len(runs) > 1)}")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.25)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend()
    figure.tight_layout()
    figure.savefig(output, dpi=120)
    plt.close(figure)
    return {label: len(runs) for label, runs in groups.items()}


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average ``[E] -> [E]`` (the paper's "smoothed with a window of 100").

    Point ``i`` is the mean of the last ``min(window, i + 1)`` values.
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    sums = np.cumsum(values)
    counts = np.minimum(np.arange(1, len(values) + 1), window)
    sums[window:] -= sums[:-window].copy()
    return sums / counts


def panel_name(config: TrainConfig) -> str:
    """A study figure's panel: the environment id, starred with extra random initial steps."""
    steps = config.random_steps
    return config.env.id + (f"* ({steps} random steps)" if steps else "")


def plot_study(
    study: str,
    paths: Sequence[str | Path],
    output: str | Path,
    *,
    window: int = 100,
    labels: Sequence[str] = ("*",),
) -> tuple[Figure, dict[tuple[str, str], int]]:
    """Draw the figure of recipe ``study`` from its runs found under ``paths``.

    One panel per environment and one curve per run label, in the order of the study's
    runs; labels matching none of the ``labels`` patterns (fnmatch, e.g. ``"BSAC *"``) and
    runs of other recipes are left out. Each curve is the mean +- std over seeds of the
    runs' evaluation returns, each smoothed with :func:`smooth` first and cut to the
    evaluations every seed has reached. Returns the figure (also written to ``output``)
    and the number of runs behind each ``(panel, label)`` curve.
    """
    from matplotlib.figure import Figure

    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    groups: dict[tuple[str, str], list[np.ndarray]] = {
        (panel_name(config), config.label): []
        for config in get_recipe(study).build()
        if any(fnmatch.fnmatchcase(config.label, pattern) for pattern in labels)
    }
    for run_dir in find_runs(paths):
        config = read_config(run_dir)
        key = (panel_name(config), config.label)
        evaluations = read_evaluations(run_dir)
        if config.recipe == study and key in groups and len(evaluations):
            returns = smooth(evaluations[:, 1], window)
            groups[key].append(np.column_stack([evaluations[:, 0], returns]))
    groups = {key: runs for key, runs in groups.items() if runs}
    if not groups:
        raise ValueError(f"no run of {study} with evaluations under {', '.join(map(str, paths))}")
    panels = list(dict.fromkeys(panel for panel, _ in groups))
    figure = Figure(figsize=(4.5 * len(panels), 3.6))
    axes = figure.subplots(1, len(panels), squeeze=False)[0]
    for ax, panel in zip(axes, panels, strict=True):
        for (curve_panel, label), runs in groups.items():
            if curve_panel != panel:
                continue
            length = min(len(run) for run in runs)
            returns = np.stack([run[:length, 1] for run in runs])
            mean, std = returns.mean(0), returns.std(0)
            steps = runs[0][:length, 0]
            (line,) = ax.plot(steps, mean, label=label)
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2, color=line.get_color())
        ax.set_title(panel)
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    axes[0].set_ylabel(f"evaluation return (smoothed over {window})")
    figure.suptitle(f"{study}: mean +- std over seeds")
    figure.tight_layout()
    figure.savefig(output, dpi=120)
    return figure, {key: len(runs) for key, runs in groups.items()}

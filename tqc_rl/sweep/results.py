"""The state of a sweep's runs and its table of final scores, read from the directory only.

A run is ``completed`` once its ``summary.json`` exists; ``running`` while a worker holds
its ``sweep_running.json`` marker; ``failed`` when the sweep gave up on it
(``sweep_error.json`` holds the error); ``interrupted`` when it has a checkpoint to resume
from; ``pending`` otherwise.
"""

from __future__ import annotations

import csv
import enum
import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqc_rl.sweep.plan import MANIFEST_FILE, variant_dirname
from tqc_rl.train.plotting import plot_runs, plot_study, read_evaluations
from tqc_rl.train.rundir import CHECKPOINT_FILE, SUMMARY_FILE

RUNNING_FILE = "sweep_running.json"
ERROR_FILE = "sweep_error.json"
TABLE_FILE = "results.csv"
PLOTS_DIR = "curves"
TABLE_COLUMNS = ("variant", "env_id", "seeds", "completed", "failed", "mean", "std")


class RunState(enum.StrEnum):
    """What a run directory's files say about the run (see the module docstring)."""

    COMPLETED = "completed"
    RUNNING = "running"
    FAILED = "failed"
    INTERRUPTED = "interrupted"
    PENDING = "pending"


def run_state(run_dir: Path) -> RunState:
    """What the files in ``run_dir`` say about the run (see the module docstring)."""
    for state, marker in (
        (RunState.COMPLETED, SUMMARY_FILE),
        (RunState.RUNNING, RUNNING_FILE),
        (RunState.FAILED, ERROR_FILE),
        (RunState.INTERRUPTED, CHECKPOINT_FILE),
    ):
        if (run_dir / marker).is_file():
            return state
    return RunState.PENDING


def write_json(path: Path, data: dict[str, Any]) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")


@dataclass(frozen=True)
class ManifestRun:
    """A run as listed in a sweep's manifest."""

    run_dir: Path
    variant: str
    env_id: str
    seed: int
    total_steps: int


def read_manifest(directory: Path) -> list[ManifestRun]:
    """The runs of the sweep whose manifest is ``directory/sweep.json``."""
    path = directory / MANIFEST_FILE
    if not path.is_file():
        raise ValueError(f"{directory} holds no sweep ({MANIFEST_FILE} is missing)")
    entries = json.loads(path.read_text())["runs"]
    return [
        ManifestRun(directory / entry["run_dir"], entry["variant"], entry["env_id"],
                    entry["seed"], entry["total_steps"])
        for entry in entries
    ]  # fmt: skip


def find_sweeps(results: str | Path) -> list[Path]:
    """Sweep directories in ``results``: itself, or its sub-folders holding a manifest."""
    results = Path(results)
    if (results / MANIFEST_FILE).is_file():
        return [results]
    found = sorted(path.parent for path in results.glob(f"*/{MANIFEST_FILE}"))
    if not found:
        raise ValueError(f"{results} holds no sweep ({MANIFEST_FILE} not found in it)")
    return found


def run_detail(run: ManifestRun, state: RunState) -> str:
    """One line: the error of a failed run, otherwise the last evaluated step."""
    if state is RunState.FAILED:
        return json.loads((run.run_dir / ERROR_FILE).read_text())["error"]
    if state is RunState.COMPLETED:
        score = json.loads((run.run_dir / SUMMARY_FILE).read_text())["final_score"]
        return f"final score {score:.1f}" if score is not None else "no evaluation"
    evaluations = read_evaluations(run.run_dir)
    if not len(evaluations):
        return "not started" if state is RunState.PENDING else "no evaluation yet"
    return f"evaluated up to step {int(evaluations[-1, 0])} of {run.total_steps}"


@dataclass(frozen=True)
class ScoreRow:
    """Final scores of one variant on one environment, mean and std over its seeds."""

    variant: str
    env_id: str
    seeds: int
    completed: int
    failed: int
    mean: float | None
    std: float | None


def score_table(runs: Sequence[ManifestRun]) -> list[ScoreRow]:
    """One row per (variant, environment), in manifest order; std is over seeds (ddof 0)."""
    groups: dict[tuple[str, str], list[ManifestRun]] = {}
    for run in runs:
        groups.setdefault((run.variant, run.env_id), []).append(run)
    rows = []
    for (variant, env_id), members in groups.items():
        states = [run_state(run.run_dir) for run in members]
        scores = [
            json.loads((run.run_dir / SUMMARY_FILE).read_text())["final_score"]
            for run, state in zip(members, states)
            if state is RunState.COMPLETED
        ]
        scores = [score for score in scores if score is not None]
        mean = math.fsum(scores) / len(scores) if scores else None
        std = (
            math.sqrt(math.fsum((score - mean) ** 2 for score in scores) / len(scores))
            if scores
            else None
        )
        rows.append(ScoreRow(variant, env_id, len(members), states.count(RunState.COMPLETED),
                             states.count(RunState.FAILED), mean, std))  # fmt: skip
    return rows


def table_csv(rows: Sequence[ScoreRow]) -> str:
    """The table as CSV text with a header line (empty cells where no run completed)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(TABLE_COLUMNS)
    for row in rows:
        writer.writerow([row.variant, row.env_id, row.seeds, row.completed, row.failed,
                         "" if row.mean is None else repr(row.mean),
                         "" if row.std is None else repr(row.std)])  # fmt: skip
    return buffer.getvalue()


def format_table(rows: Sequence[ScoreRow]) -> str:
    """The table as aligned text, scores as ``mean +- std``."""
    cells = [("variant", "environment", "completed", "failed", "final score")]
    for row in rows:
        score = "-" if row.mean is None else f"{row.mean:.1f} +- {row.std:.1f}"
        cells.append((row.variant, row.env_id, f"{row.completed}/{row.seeds}", str(row.failed),
                      score))  # fmt: skip
    widths = [max(len(line[column]) for line in cells) for column in range(len(cells[0]))]
    return "\n".join(
        "  ".join(cell.ljust(width) for cell, width in zip(line, widths)).rstrip() for line in cells
    )


def write_report(
    directory: Path, recipe: str, runs: Sequence[ManifestRun], study_figure: bool
) -> tuple[str, list[Path]]:
    """Write ``results.csv`` and the learning curves; return the printed table and plots.

    With ``study_figure`` (a study swept without grid values) the study's own figure is
    drawn, ``curves/<recipe>.png`` by :func:`tqc_rl.train.plotting.plot_study`; otherwise each
    variant gets ``curves/<variant>.png`` by :func:`tqc_rl.train.plotting.plot_runs`
    (mean and std over seeds, one curve per environment). Variants without an evaluation
    yet get no plot.
    """
    rows = score_table(runs)
    (directory / TABLE_FILE).write_text(table_csv(rows))
    variants: dict[str, list[Path]] = {}
    for run in runs:
        if run.run_dir.is_dir() and len(read_evaluations(run.run_dir)):
            variants.setdefault(run.variant, []).append(run.run_dir)
    plots = []
    if variants:
        (directory / PLOTS_DIR).mkdir(exist_ok=True)
    if variants and study_figure:
        path = directory / PLOTS_DIR / f"{recipe}.png"
        plot_study(recipe, [p for run_dirs in variants.values() for p in run_dirs], path)
        plots.append(path)
    else:
        for variant, run_dirs in variants.items():
            path = directory / PLOTS_DIR / f"{variant_dirname(variant)}.png"
            plot_runs(run_dirs, path)
            plots.append(path)
    return format_table(rows), plots

"""bench.learning's report: every run found under ``--out`` merged into
``evaluations.csv`` and ``summary.csv``, the table of final scores and rates, and the
``learning_<task>.png`` figures."""

from __future__ import annotations

import csv
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench.learning_runs import LIBS, SETTINGS_FILE, Settings, _read_json
from tqc_rl.train.plotting import read_evaluations
from tqc_rl.train.rundir import SUMMARY_FILE


def found_runs(out: Path, libs: Sequence[str]) -> Iterator[tuple[Path, str, str, int]]:
    """``(run_dir, lib, task, seed)`` of every run directory of ``libs`` under ``out``."""
    for run_dir in sorted(out.glob("*/*/seed*")):
        lib, task, seed = run_dir.parent.parent.name, run_dir.parent.name, run_dir.name[4:]
        if lib in libs and seed.isdigit() and run_dir.is_dir():
            yield run_dir, lib, task, int(seed)


def collect(out: Path) -> tuple[list[list[Any]], list[dict[str, Any]]]:
    """Every evaluation row and one summary row per run directory found under ``out``."""
    evaluation_rows, summaries = [], []
    for run_dir, lib, task, seed in found_runs(out, LIBS):
        evaluations = read_evaluations(run_dir)
        evaluation_rows += [[lib, task, seed, int(s), m, d] for s, m, d in evaluations]
        summary = _read_json(run_dir / SUMMARY_FILE) or {}
        finished = "lib" in summary
        fixed = _read_json(run_dir / SETTINGS_FILE) or {}
        window = evaluations[-fixed.get("final_window", Settings.final_window) :, 1]
        summaries.append({
            "lib": lib, "task": task, "seed": seed,
            "status": "finished" if finished else "partial",
            "last_step": int(evaluations[-1, 0]) if len(evaluations) else 0,
            "evaluations": len(evaluations),
            "final_score": summary.get("final_score") if finished else
            (float(window.mean()) if len(window) else None),
            **{key: summary.get(key) if finished else None for key in SUMMARY_NUMBERS},
        })  # fmt: skip
    return evaluation_rows, summaries


SUMMARY_NUMBERS = ("env_steps", "gradient_updates", "wall_time_s", "eval_time_s", "cpu_time_s",
                   "env_steps_per_s", "env_steps_per_s_excl_eval", "env_steps_per_cpu_s",
                   "updates_per_cpu_s")  # fmt: skip
SUMMARY_COLUMNS = ("lib", "task", "seed", "status", "last_step", "evaluations", "final_score",
                   *SUMMARY_NUMBERS)  # fmt: skip


def _mean_std(values: Sequence[float | None]) -> str:
    values = [value for value in values if value is not None]
    if not values:
        return "-"
    return f"{np.mean(values):.1f} +- {np.std(values):.1f}"


def write_merged(out: Path, evaluation_columns: Sequence[str], evaluation_rows: list[list[Any]],
                 summary_columns: Sequence[str], summaries: list[dict[str, Any]],
                 ) -> dict[tuple[str, str], list[dict[str, Any]]]:  # fmt: skip
    """Write ``<out>/evaluations.csv`` and ``<out>/summary.csv``; the summaries grouped by
    ``(task, lib)``."""
    with open(out / "evaluations.csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(evaluation_columns)
        writer.writerows(evaluation_rows)
    with open(out / "summary.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, summary_columns)
        writer.writeheader()
        writer.writerows(summaries)
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in summaries:
        groups.setdefault((row["task"], row["lib"]), []).append(row)
    return groups


def report(out: Path) -> int:
    """Merge the runs under ``out`` into the CSVs, print the table, draw the figures."""
    evaluation_rows, summaries = collect(out)
    if not summaries:
        print(f"no runs under {out}")
        return 1
    evaluation_columns = ["lib", "task", "seed", "step", "return_mean", "return_std"]
    groups = write_merged(out, evaluation_columns, evaluation_rows, SUMMARY_COLUMNS, summaries)
    print(f"{'task':<15} {'lib':<14} {'seeds':>9} {'last step':>10} {'final score':>18} "
          f"{'steps/s':>8} {'excl eval':>9} {'per CPU s':>9} {'updates/CPU s':>13}")  # fmt: skip
    for (task, lib), rows in sorted(groups.items()):
        finished = sum(row["status"] == "finished" for row in rows)
        last = min(row["last_step"] for row in rows)
        rates = [_mean_std([row[key] for row in rows]).split(" +-")[0]
                 for key in ("env_steps_per_s", "env_steps_per_s_excl_eval",
                             "env_steps_per_cpu_s", "updates_per_cpu_s")]  # fmt: skip
        print(f"{task:<15} {lib:<14} {f'{finished}/{len(rows)} done':>9} {last:>10} "
              f"{_mean_std([row['final_score'] for row in rows]):>18} "
              f"{rates[0]:>8} {rates[1]:>9} {rates[2]:>9} {rates[3]:>13}")  # fmt: skip
    for task in sorted({row["task"] for row in summaries}):
        plot_task(out, task, [row for row in evaluation_rows if row[1] == task])
    return 0


def draw_mean_std(axes: Any, lib: str, runs: dict[int, list[tuple[int, float]]]) -> None:
    """One line on ``axes``: mean +- std over the seeds of ``runs`` (seed -> (step, value)
    pairs), cut to the evaluations every seed has reached; nothing for no runs."""
    if not runs:
        return
    length = min(len(run) for run in runs.values())
    steps = [step for step, _ in next(iter(runs.values()))[:length]]
    values = np.array([[value for _, value in run[:length]] for run in runs.values()])
    mean, std = values.mean(0), values.std(0)
    label = f"{lib} ({len(runs)} seed{'s' * (len(runs) > 1)}, to step {steps[-1]})"
    (line,) = axes.plot(steps, mean, label=label)
    axes.fill_between(steps, mean - std, mean + std, alpha=0.2, color=line.get_color())


def plot_task(out: Path, task: str, rows: list[list[Any]]) -> None:
    """``learning_<task>.png``: mean +- std over seeds per library, cut to common steps."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    figure = Figure(figsize=(7, 4.5))
    axes = figure.subplots()
    for lib in LIBS:
        runs: dict[int, list[tuple[int, float]]] = {}
        for row_lib, _, seed, step, mean, _ in rows:
            if row_lib == lib:
                runs.setdefault(seed, []).append((step, mean))
        draw_mean_std(axes, lib, runs)
    axes.set_title(f"{task}: mean +- std over seeds")
    axes.set_xlabel("environment steps")
    axes.set_ylabel("evaluation return (deterministic policy)")
    axes.grid(alpha=0.3)
    axes.legend()
    figure.tight_layout()
    figure.savefig(out / f"learning_{task}.png", dpi=120)

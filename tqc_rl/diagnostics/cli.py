"""``tqc-rl overestimation | plot-atoms``: the Appendix G and H diagnostics."""

from __future__ import annotations

import argparse
import os
import statistics
from pathlib import Path

from tqc_rl.cli import Command, UsageError, add_run_dirs
from tqc_rl.diagnostics.atoms import (
    format_final_shares,
    group_atom_logs,
    plot_atom_groups,
    read_atom_log,
)
from tqc_rl.diagnostics.overestimation import (
    group_by_variant,
    measure_overestimation,
    plot_overestimation,
    write_estimates,
)
from tqc_rl.train.plotting import find_runs


def _overestimation_arguments(parser: argparse.ArgumentParser) -> None:
    add_run_dirs(parser, "overestimation.png")
    parser.add_argument("--pairs", type=int, default=100, help="state-action pairs per agent")
    parser.add_argument("--rollouts", type=int, default=20, help="rollouts per pair")
    parser.add_argument("--episodes", type=int, default=10, help="episodes to draw pairs from")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--tail-tolerance",
        type=float,
        default=0.01,
        help="draw pairs only from states so far from the time limit that the cut rollout "
        "misses at most this share of the value, gamma^steps_left (default 0.01)",
    )


def _plot_atoms_arguments(parser: argparse.ArgumentParser) -> None:
    add_run_dirs(parser, "dropped_atoms.png")
    parser.add_argument(
        "--window", type=int, default=100, help="smoothing window in logged points (paper: 100)"
    )


def _run_dirs(paths: list[str]) -> list[Path]:
    for path in paths:
        if not Path(path).is_dir():
            raise UsageError(f"no run directory {path}")
    return find_runs(paths)


def overestimation_command(args: argparse.Namespace) -> int:
    output = Path(args.output)
    rows = measure_overestimation(
        _run_dirs(args.runs),
        pairs=args.pairs,
        rollouts=args.rollouts,
        episodes=args.episodes,
        workers=args.workers,
        seed=args.seed,
        tail_tolerance=args.tail_tolerance,
    )
    table = output.with_suffix(".csv")
    write_estimates(rows, table)
    plot_overestimation(rows, output)
    for label, group in group_by_variant(rows).items():
        deltas = [row.delta for row in group]
        finals = {row.run_dir: row.final_return for row in group}
        scores = [score for score in finals.values() if score is not None]
        final = f"{statistics.fmean(scores):.1f}" if scores else "-"
        spread = f"{statistics.fmean(deltas):+.2f} +- {statistics.pstdev(deltas):.2f}"
        draws = {row.run_dir: (row.eligible_states, row.visited_states) for row in group}
        eligible, visited = (sum(counts) for counts in zip(*draws.values()))
        least = group[0].min_steps_left
        print(
            f"{label}: Delta {spread} over {len(deltas)} pairs of {len(finals)} agent(s), drawn "
            f"from {eligible} of {visited} visited states at least {least} steps before the "
            f"time limit; final return {final}"
        )
    print(f"wrote {table} and {output}")
    return 0


def plot_atoms_command(args: argparse.Namespace) -> int:
    groups = group_atom_logs([read_atom_log(run) for run in _run_dirs(args.runs)], args.window)
    plot_atom_groups(groups, args.output)
    print(format_final_shares(groups))
    print(f"wrote {args.output}")
    return 0


COMMANDS = (
    Command(
        "overestimation",
        "Monte-Carlo overestimation of trained agents (Appendix G, Figure 19)",
        overestimation_command,
        _overestimation_arguments,
        description="For each run's latest checkpoint: sample state-action pairs from fresh "
        "episodes of its policy, estimate Q_MC(s, a) by rollouts from the restored MuJoCo "
        "state and write Delta = Qhat - Q_MC (OUT.csv) and Figure 19's violins (OUT.png).",
    ),
    Command(
        "plot-atoms",
        "dropped-atom shares per critic over training (Appendix H, Figures 20 and 21)",
        plot_atoms_command,
        _plot_atoms_arguments,
    ),
)

"""``tqc-rl sweep | sweep-status``: run a recipe's runs x seeds x grid on Ray, and inspect."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from tqc_rl.cli import EXIT_RUN_IN_USE, Command, UsageError
from tqc_rl.sweep.driver import check_resources, import_ray, init_ray, pack_runs, run_sweep
from tqc_rl.sweep.plan import (
    check_existing,
    expand_sweep,
    parse_grid,
    write_manifest,
)
from tqc_rl.sweep.results import (
    TABLE_FILE,
    RunState,
    find_sweeps,
    format_table,
    read_manifest,
    run_detail,
    run_state,
    score_table,
    write_report,
)
from tqc_rl.train.config import parse_seeds

# A second signal (or one before Tune took over) ends the sweep at once: a run may or may
# not have saved its checkpoint at the first signal's stop request by then.
ABORTED_MESSAGE = (
    "aborted: when the same command is re-launched, runs that had checkpointed at the stop "
    "request resume from that step, the others from their last periodic checkpoint"
)


def _sweep_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recipe", metavar="RECIPE", help="a recipe or study (tqc-rl list)")
    parser.add_argument("items", nargs="*", metavar="OVERRIDE", help="key=value or key=[a|b|c]")
    options = (
        ("--seeds", str, None, "seeds, e.g. 0-9 or 0,3,7 (default: each run's own)"),
        ("--address", str, None, "join this Ray cluster, e.g. auto (default: start a local Ray)"),
        ("--num-cpus", int, None, "CPUs of the local Ray (default: all)"),
        ("--max-concurrent", int, None, "runs submitted at once (default: all)"),
        ("--cpus-per-run", int, 1, "CPUs, and torch threads, per run (default: 1)"),
        ("--gpus-per-run", float, 0.0, "GPUs per run, for device=cuda (default: 0)"),
        ("--retries", int, 1, "retries of a failed run (default: 1)"),
        (
            "--pack-seeds",
            int,
            1,
            "seeds of a run per trial, trained vectorized in one process "
            "(algorithms tqc and sac; --cpus-per-run is then per trial; default: 1)",
        ),
        ("--results", str, "sweeps", "results directory shared by all nodes (default: sweeps)"),
    )
    for flag, kind, default, text in options:
        parser.add_argument(flag, type=kind, default=default, help=text)


def sweep_command(args: argparse.Namespace) -> int:
    try:
        ray = import_ray()
    except ModuleNotFoundError as error:
        print(error, file=sys.stderr)
        return 2
    seeds = None if args.seeds is None else parse_seeds(args.seeds)
    check_resources(args.cpus_per_run, args.gpus_per_run, args.retries, args.max_concurrent)
    if args.num_cpus is not None and args.num_cpus < 1:
        raise UsageError(f"--num-cpus must be >= 1, got {args.num_cpus}")
    runs = expand_sweep(args.recipe, args.items, args.results, seeds, args.cpus_per_run)
    if any(run.config.device.startswith("cuda") for run in runs) and not args.gpus_per_run:
        raise UsageError("device=cuda needs --gpus-per-run > 0 (e.g. 1, or 0.5 to share a GPU)")
    pack_runs(runs, args.pack_seeds)  # a bad pack fails here, before Ray starts
    for run in runs:
        check_existing(run)
    directory = write_manifest(args.results, args.recipe, runs).parent
    init_ray(args.address, args.num_cpus)
    try:
        outcome = run_sweep(runs, directory, args.cpus_per_run, args.gpus_per_run, args.retries,
                            args.max_concurrent, description=f"sweep {args.recipe}",
                            pack_seeds=args.pack_seeds)  # fmt: skip
    except KeyboardInterrupt:
        print(ABORTED_MESSAGE, file=sys.stderr)
        return 128 + signal.SIGINT
    finally:
        ray.shutdown()
    study_figure = not parse_grid(args.items)[1] and all(run.config.label for run in runs)
    table, plots = write_report(directory, args.recipe, read_manifest(directory), study_figure)
    print(table)
    print(f"wrote {directory / TABLE_FILE}" + "".join(f", {path}" for path in plots))
    stopped = f", {len(outcome.stopped)} ended early for Tune" if outcome.stopped else ""
    print(f"{len(outcome.completed)} completed, {len(outcome.skipped)} already finished, "
          f"{len(outcome.failed)} failed, {len(outcome.interrupted)} left to resume, "
          f"{len(outcome.in_use)} in use by another process{stopped}")  # fmt: skip
    for run_dir, error in outcome.failed.items():
        print(f"failed: {run_dir}: {error}", file=sys.stderr)
    if outcome.signal_number is not None:
        print("interrupted; re-launch the same command to resume", file=sys.stderr)
        return 128 + outcome.signal_number
    if outcome.failed:
        return 1
    return EXIT_RUN_IN_USE if outcome.in_use else 0


def sweep_status_command(args: argparse.Namespace) -> int:
    for directory in find_sweeps(Path(args.results)):
        runs = read_manifest(directory)
        states = [run_state(run.run_dir) for run in runs]
        counts = ", ".join(f"{states.count(state)} {state}" for state in RunState)
        print(f"{directory}: {len(runs)} runs: {counts}")
        for run, state in zip(runs, states):
            if state is not RunState.COMPLETED:
                print(f"  {state:<11}  {run.run_dir}  {run_detail(run, state)}")
        print(format_table(score_table(runs)))
    return 0


COMMANDS = (
    Command(
        "sweep",
        "run a recipe's runs x seeds x grid values as Ray Tune trials (resumable)",
        sweep_command,
        _sweep_arguments,
        description="Run every run of RECIPE x --seeds x each combination of grid values on "
        "Ray. key=value applies to all runs; key=[a|b|c] sweeps the values a, b and c (tuple "
        "values keep their commas: networks.critic_cells=[64,64|256,256]). Re-launching "
        "skips finished runs and resumes interrupted ones from their checkpoints.",
    ),
    Command(
        "sweep-status",
        "state of a sweep's runs and its score table (no Ray needed)",
        sweep_status_command,
        lambda parser: parser.add_argument("results", metavar="RESULTS_DIR"),
    ),
)

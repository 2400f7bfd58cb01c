"""Sweeps: a recipe's runs x seeds x grid values, run as Ray Tune trials, resumable.

:mod:`tqc_rl.sweep.plan` expands a sweep into runs with stable run directories,
:mod:`tqc_rl.sweep.results` reads their state and tabulates final scores (no Ray needed),
:mod:`tqc_rl.sweep.runner` executes them as one Ray Tune experiment (an optional extra,
imported lazily).
"""

from tqc_rl.sweep.plan import SweepRun, expand_sweep, parse_grid
from tqc_rl.sweep.results import RunState, ScoreRow, run_state, score_table
from tqc_rl.sweep.runner import SweepOutcome, init_ray, run_sweep

__all__ = [
    "RunState",
    "ScoreRow",
    "SweepOutcome",
    "SweepRun",
    "expand_sweep",
    "init_ray",
    "parse_grid",
    "run_state",
    "run_sweep",
    "score_table",
]

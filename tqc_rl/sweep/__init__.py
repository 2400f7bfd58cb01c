"""Sweeps: a recipe's runs x seeds x grid values, run as Ray Tune trials, resumable.

:mod:`tqc_rl.sweep.plan` expands a sweep into runs with stable run directories,
:mod:`tqc_rl.sweep.results` reads their state and tabulates final scores (no Ray needed),
:mod:`tqc_rl.sweep.driver` executes them as one Ray Tune experiment (an optional extra,
imported lazily), each run a trial of :mod:`tqc_rl.sweep.trial`.
"""

from tqc_rl.sweep.driver import SweepOutcome, init_ray, run_sweep
from tqc_rl.sweep.plan import SweepRun, expand_sweep, parse_grid
from tqc_rl.sweep.results import RunState, ScoreRow, run_state, score_table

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

"""``tqc-rl toy [key=value ...]``: run the Appendix C sweep, write its table and figure.

Keys (defaults from ``preset``; ``full`` is the paper's 100 seeds, ``quick`` the same
setup on 3 seeds):

    preset=full|quick      seeds=<count>            first_seed=<int>
    methods=avg,min,tqc    avg_n=3,5,10,20,50       min_n=2,3,4,6,8,10
    tqc_d=0,1,2,3,4,5,6,7,10,13,16                  tqc_n=2        tqc_atoms=25
    iterations=3000        lr=<float>               reward=sin|cos
    device=cpu|cuda|...    member_chunk=<int>       out=<directory>
    workers=<int>          threads=<int>            atom_sort=auto|torch|network

On a CPU the default is one process per core (``workers``), each with one torch thread
(``threads``), which is much faster than one process with several threads when the CPU is
shared; on another device the default is one process with torch's default threads.
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import torch

from tqc_rl.cli import Command
from tqc_rl.overrides import apply_overrides, to_dict
from tqc_rl.toy.mdp import REWARD_SHAPES, ToyMDP
from tqc_rl.toy.methods import METHODS, PAPER_AVG_N, PAPER_MIN_N, PAPER_TQC_D, paper_configs
from tqc_rl.toy.metrics import summarize
from tqc_rl.toy.report import format_table, plot_bubbles, write_table
from tqc_rl.toy.sorting import SORT_MODES
from tqc_rl.toy.training import ToySetup, train, train_parallel

PRESET_SEEDS = {"full": 100, "quick": 3}


def _check_choice(key: str, value: str, allowed: Sequence[str]) -> None:
    if value not in allowed:
        raise ValueError(f"{key} must be one of {', '.join(allowed)}, got {value!r}")


@dataclass
class ToyOptions:
    """The ``tqc-rl toy`` keys (module docstring); ``None`` is chosen when the sweep runs.

    ``seeds`` defaults to the preset's count, ``workers`` and ``threads`` to one process
    per core with one thread each on a CPU (one process with torch's threads elsewhere).
    """

    preset: str = "full"
    seeds: int | None = None
    first_seed: int = 0
    methods: tuple[str, ...] = METHODS
    avg_n: tuple[int, ...] = PAPER_AVG_N
    min_n: tuple[int, ...] = PAPER_MIN_N
    tqc_d: tuple[int, ...] = PAPER_TQC_D
    tqc_n: int = 2
    tqc_atoms: int = 25
    iterations: int = ToySetup.iterations
    lr: float = ToySetup.lr
    reward: str = "sin"
    device: str = "cpu"
    member_chunk: int | None = None
    atom_sort: str = "auto"
    out: str = "toy_results"
    workers: int | None = None
    threads: int | None = None

    def __post_init__(self) -> None:
        _check_choice("preset", self.preset, tuple(PRESET_SEEDS))
        _check_choice("reward", self.reward, REWARD_SHAPES)
        _check_choice("atom_sort", self.atom_sort, SORT_MODES)
        for method in self.methods or ("",):
            _check_choice("methods", method, METHODS)
        self.methods = tuple(dict.fromkeys(self.methods))
        for key in ("seeds", "workers", "threads"):
            if getattr(self, key) is not None and getattr(self, key) < 1:
                raise ValueError(f"{key} must be >= 1, got {getattr(self, key)}")


def parse_overrides(pairs: Sequence[str]) -> ToyOptions:
    """``["key=value", ...]`` as :class:`ToyOptions`; ``ValueError`` (one line) on bad input."""
    return apply_overrides(ToyOptions(), pairs, hint=" (tqc-rl toy --help lists the keys)")


def run_toy(args: argparse.Namespace) -> int:
    options = parse_overrides(args.overrides)
    n_seeds = options.seeds or PRESET_SEEDS[options.preset]
    methods = options.methods
    setup = ToySetup(iterations=options.iterations, lr=options.lr)
    mdp = ToyMDP(shape=options.reward)
    configs = paper_configs(
        avg_n=options.avg_n if "avg" in methods else (),
        min_n=options.min_n if "min" in methods else (),
        tqc_d=options.tqc_d if "tqc" in methods else (),
        tqc_n=options.tqc_n,
        tqc_atoms=options.tqc_atoms,
    )
    out = Path(options.out)
    device = torch.device(options.device)
    seeds = range(options.first_seed, options.first_seed + n_seeds)
    on_cpu = device.type == "cpu"
    workers = options.workers or (min(os.cpu_count() or 1, n_seeds) if on_cpu else 1)
    threads = options.threads or (1 if workers > 1 else torch.get_num_threads())
    log = partial(print, file=sys.stderr, flush=True)
    train_options = {
        "mdp": mdp,
        "setup": setup,
        "device": device,
        "member_chunk": options.member_chunk,
        "atom_sort": options.atom_sort,
    }
    if workers == 1:
        torch.set_num_threads(threads)
        run = train(configs, seeds, log=log, **train_options)
    else:
        run = train_parallel(
            configs, seeds, workers=workers, threads_per_worker=threads, log=log, **train_options
        )
    results = summarize(run, mdp)
    throughput = run.matmul_flops / run.wall_s / 1e9
    metadata = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "preset": options.preset,
        "seeds": list(seeds),
        "reward": mdp.shape,
        "setup": to_dict(setup),
        "device": str(device),
        "workers": workers,
        "threads_per_worker": threads,
        "wall_s": run.wall_s,
        "matmul_gflop": run.matmul_flops / 1e9,
        "gflop_per_s": throughput,
    }
    written = write_table(results, out, metadata)
    title = f"Appendix C toy, g={mdp.shape}, {n_seeds} seeds, {setup.iterations} iterations"
    written.append(plot_bubbles(results, out / "toy_bubbles.png", title))
    print(format_table(results))
    print(
        f"{len(configs)} configs x {n_seeds} seeds in {run.wall_s:.1f} s on {device} "
        f"with {workers} worker(s) x {threads} thread(s) ({throughput:.1f} GFLOP/s of "
        f"matmuls); wrote {', '.join(map(str, written))}"
    )
    return 0


COMMANDS = (
    Command(
        "toy",
        "Appendix C toy experiment: bias/variance of AVG, MIN and TQC (Figure 4)",
        run_toy,
        lambda parser: parser.add_argument("overrides", nargs="*", metavar="key=value"),
        description=__doc__,
        raw_description=True,
    ),
)

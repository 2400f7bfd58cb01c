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
from collections.abc import Callable
from functools import partial
from pathlib import Path

import torch

from tqc_rl.toy.mdp import REWARD_SHAPES, ToyMDP
from tqc_rl.toy.methods import METHODS, PAPER_AVG_N, PAPER_MIN_N, PAPER_TQC_D, paper_configs
from tqc_rl.toy.metrics import summarize
from tqc_rl.toy.report import format_table, plot_bubbles, write_table
from tqc_rl.toy.sorting import SORT_MODES
from tqc_rl.toy.training import ToySetup, train, train_parallel

PRESET_SEEDS = {"full": 100, "quick": 3}


def _int_list(text: str) -> tuple[int, ...]:
    return tuple(int(item) for item in text.split(",") if item)


def _choice(allowed: tuple[str, ...]) -> Callable[[str], str]:
    def parse(text: str) -> str:
        if text not in allowed:
            raise ValueError(f"expected one of {allowed}")
        return text

    return parse


def _methods(text: str) -> tuple[str, ...]:
    methods = tuple(dict.fromkeys(text.split(",")))
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"expected a comma-separated subset of {METHODS}")
    return methods


_PARSERS: dict[str, Callable[[str], object]] = {
    "preset": _choice(tuple(PRESET_SEEDS)),
    "seeds": int,
    "first_seed": int,
    "methods": _methods,
    "avg_n": _int_list,
    "min_n": _int_list,
    "tqc_d": _int_list,
    "tqc_n": int,
    "tqc_atoms": int,
    "iterations": int,
    "lr": float,
    "reward": _choice(REWARD_SHAPES),
    "device": str,
    "member_chunk": int,
    "atom_sort": _choice(SORT_MODES),
    "out": Path,
    "workers": int,
    "threads": int,
}


def parse_overrides(pairs: list[str]) -> dict[str, object]:
    """``["key=value", ...]`` to typed values; raises ``ValueError`` (one line) on bad input."""
    values: dict[str, object] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep:
            raise ValueError(f"expected key=value, got {pair!r}")
        if key not in _PARSERS:
            raise ValueError(f"unknown key {key!r}; known keys: {', '.join(_PARSERS)}")
        try:
            values[key] = _PARSERS[key](text)
        except ValueError as error:
            raise ValueError(f"bad value {text!r} for {key}: {error}") from None
    return values


def run_toy(args: argparse.Namespace) -> int:
    options = parse_overrides(args.overrides)
    preset = options.get("preset", "full")
    n_seeds = options.get("seeds", PRESET_SEEDS[preset])
    if n_seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {n_seeds}")
    first_seed = options.get("first_seed", 0)
    methods = options.get("methods", METHODS)
    setup = ToySetup(**{key: options[key] for key in ("iterations", "lr") if key in options})
    mdp = ToyMDP(shape=options.get("reward", "sin"))
    configs = paper_configs(
        avg_n=options.get("avg_n", PAPER_AVG_N) if "avg" in methods else (),
        min_n=options.get("min_n", PAPER_MIN_N) if "min" in methods else (),
        tqc_d=options.get("tqc_d", PAPER_TQC_D) if "tqc" in methods else (),
        tqc_n=options.get("tqc_n", 2),
        tqc_atoms=options.get("tqc_atoms", 25),
    )
    out = options.get("out", Path("toy_results"))
    device = torch.device(options.get("device", "cpu"))
    seeds = range(first_seed, first_seed + n_seeds)
    on_cpu = device.type == "cpu"
    workers = options.get("workers", min(os.cpu_count() or 1, n_seeds) if on_cpu else 1)
    threads = options.get("threads", 1 if workers > 1 else torch.get_num_threads())
    if workers < 1 or threads < 1:
        raise ValueError(f"workers and threads must be >= 1, got {workers} and {threads}")
    log = partial(print, file=sys.stderr, flush=True)
    train_options = {
        "mdp": mdp,
        "setup": setup,
        "device": device,
        "member_chunk": options.get("member_chunk"),
        "atom_sort": options.get("atom_sort", "auto"),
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
        "preset": preset,
        "seeds": list(seeds),
        "reward": mdp.shape,
        "setup": {**vars(setup), "num_cells": list(setup.num_cells)},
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


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "toy",
        help="Appendix C toy experiment: bias/variance of AVG, MIN and TQC (Figure 4)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("overrides", nargs="*", metavar="key=value")
    parser.set_defaults(handler=run_toy)

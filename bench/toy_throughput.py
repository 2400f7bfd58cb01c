"""Throughput of the Appendix C sweep against torch's batched matmul alone.

``python -m bench.toy_throughput [--seeds 2] [--iterations 20] [--threads 1] [--workers 1]
[--methods avg,min,tqc]``

Runs every configuration of Figure 4 on ``--seeds`` seeds for ``--iterations`` iterations
and reports its matmul GFLOP/s (grid pass + buffer forward/backward, counted by
``ToySetup.matmul_flops``; sorting, Adam and the rest add time, not FLOPs). The reference is
``torch.bmm`` alone on the grid pass's dominant shape, ``[2000, 50] x [50, 50]`` per
network, batched over as many networks as the sweep slice holds, with the same number of
threads (``--threads`` x ``--workers``). Both run ``--repeats`` times, interleaved; the
median is reported. With one worker, a one-iteration run first compiles TQC's sorting
network (:mod:`tqc_rl.toy.sorting`), so the figures are steady-state; each worker process
of ``--workers > 1`` compiles it once, inside the timed runs.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from tqc_rl.toy.methods import paper_configs
from tqc_rl.toy.training import ToySetup, train, train_parallel


def bmm_gflops(n_networks: int, setup: ToySetup, repeats: int = 5) -> float:
    """GFLOP/s of one ``torch.bmm`` of ``[n, G, H] x [n, H, H]`` (the paper's layout)."""
    width = setup.num_cells[0]
    hidden = torch.randn(n_networks, setup.grid_size, width)
    weight = torch.randn(n_networks, width, width)
    out = torch.empty(n_networks, setup.grid_size, width)
    torch.bmm(hidden, weight, out=out)
    start = time.perf_counter()
    for _ in range(repeats):
        torch.bmm(hidden, weight, out=out)
    seconds = (time.perf_counter() - start) / repeats
    return 2 * n_networks * setup.grid_size * width * width / seconds / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1, help="torch threads per process")
    parser.add_argument("--workers", type=int, default=1, help="processes for the sweep")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--methods", default="avg,min,tqc", help="a subset of avg,min,tqc")
    args = parser.parse_args()
    setup = ToySetup(iterations=args.iterations)
    methods = args.methods.split(",")
    configs = [config for config in paper_configs() if config.method in methods]
    seeds = list(range(args.seeds))
    n_networks = args.seeds * sum(config.n_nets for config in configs)
    sweep, reference = [], []
    torch.set_num_threads(args.threads)
    train(configs, seeds, setup=ToySetup(iterations=1))  # compiles the sorting network
    for _ in range(args.repeats):
        torch.set_num_threads(args.threads * args.workers)
        reference.append(bmm_gflops(n_networks, setup))
        if args.workers == 1:
            torch.set_num_threads(args.threads)
            run = train(configs, seeds, setup=setup)
        else:
            run = train_parallel(
                configs, seeds, workers=args.workers, threads_per_worker=args.threads, setup=setup
            )
        sweep.append(run.matmul_flops / run.wall_s / 1e9)
    print(
        f"{args.methods}: {len(configs)} configs x {args.seeds} seeds x "
        f"{args.iterations} iterations, "
        f"{args.workers} process(es) x {args.threads} thread(s), {n_networks} networks"
    )
    print(f"sweep (all matmuls / wall time): {statistics.median(sweep):6.1f} GFLOP/s  {sweep}")
    print(
        f"torch.bmm alone, same shapes:    {statistics.median(reference):6.1f} GFLOP/s  {reference}"
    )


if __name__ == "__main__":
    main()

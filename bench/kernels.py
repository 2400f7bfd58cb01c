"""Micro-benchmarks behind the speed notes in docs/toy.md and docs/training.md.

``python -m bench.kernels [--repeats 30]``, one CPU thread unless stated:

- ``sort``: TQC's column sort of the toy sweep, the compiled sorting network
  (:mod:`tqc_rl.toy.sorting`) against ``torch.sort``, on ``[50, 4000]`` and
  ``[50, 100000]`` (2 and 50 seeds of the 2000-action grid).
- ``toy grid``: the grid pass of one Q-network, layer by layer, as
  :meth:`tqc_rl.toy.ToyEnsemble.grid_outputs` runs it (chunks of 10 networks), with the
  broadcast ``addcmul`` first layer it replaced.
- ``compiled relu``: with 2 threads, ``torch.compile`` of ``relu`` alone and of ``relu``
  plus the boolean mask its backward saves, on a ``[5, 256, 512]`` activation.
- ``bmm dtype``: with 2 threads, ``[5, 256, 512] x [5, 512, 512]`` in fp32 and in bf16.
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Callable

import torch

from tqc_rl.toy.sorting import compiled_network_sort, torch_sort


def milliseconds(fn: Callable[[], object], repeats: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1e3


def sort_rows(repeats: int) -> None:
    for columns in (4000, 100_000):
        values = torch.randn(50, columns)
        network = milliseconds(lambda v=values: compiled_network_sort(v), repeats)
        reference = milliseconds(lambda v=values: torch_sort(v), repeats)
        print(f"sort [50, {columns}]: network {network:.2f} ms, torch.sort {reference:.2f} ms")


def toy_grid_rows(repeats: int) -> None:
    chunk, width, grid = 10, 50, 2000
    actions = torch.linspace(-1, 1, grid)
    ones_row = torch.stack([actions, torch.ones(grid)]).repeat(chunk, 1, 1)  # [c, 2, G]
    first = torch.randn(chunk, width, 2)
    hidden_in = torch.randn(chunk, width + 1, grid)
    hidden_out = torch.empty(chunk, width + 1, grid)
    hidden_weight, last_weight = (
        torch.randn(chunk, width, width + 1),
        torch.randn(chunk, 1, width + 1),
    )
    out = torch.empty(chunk, 1, grid)
    weight, bias = first[..., :1], first[..., 1:]
    layers = {
        "first layer, addcmul (before)": lambda: torch.addcmul(
            bias, weight, actions.view(1, 1, -1)
        ),
        "first layer, folded bmm": lambda: torch.bmm(first, ones_row, out=hidden_out[:, :-1]),
        "hidden 50x50 layer, folded bmm": lambda: torch.bmm(
            hidden_weight, hidden_in, out=hidden_out[:, :-1]
        ),
        "ReLU": lambda: hidden_out.relu_(),
        "output layer (M = 1)": lambda: torch.bmm(last_weight, hidden_in, out=out),
    }
    for name, fn in layers.items():
        print(f"toy grid, {name}: {milliseconds(fn, repeats) * 1e3 / chunk:.1f} us per network")


def compiled_relu_rows(repeats: int) -> None:
    torch.set_num_threads(2)
    activation = torch.randn(5, 256, 512)
    relu = torch.compile(lambda x: x.relu())
    relu_and_mask = torch.compile(lambda x: (x.relu(), x <= 0))
    print(f"compiled relu: {milliseconds(lambda: relu(activation), repeats):.3f} ms")
    mask_ms = milliseconds(lambda: relu_and_mask(activation), repeats)
    print(f"compiled relu + boolean mask: {mask_ms:.3f} ms")


def bmm_dtype_rows(repeats: int) -> None:
    torch.set_num_threads(2)
    flops = 2 * 5 * 256 * 512 * 512
    for dtype in (torch.float32, torch.bfloat16):
        x, w = torch.randn(5, 256, 512, dtype=dtype), torch.randn(5, 512, 512, dtype=dtype)
        seconds = milliseconds(lambda x=x, w=w: torch.bmm(x, w), repeats) / 1e3
        print(f"bmm [5, 256, 512] x [5, 512, 512], {dtype}: {flops / seconds / 1e9:.0f} GFLOP/s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    sort_rows(args.repeats)
    toy_grid_rows(args.repeats)
    compiled_relu_rows(args.repeats)
    bmm_dtype_rows(args.repeats)


if __name__ == "__main__":
    main()

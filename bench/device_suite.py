"""Every speed figure of issue 16 on one device, one JSON line per figure.

    python -m bench.device_suite [--device cuda|cpu] [--smoke] [--toy-seeds 100]

Each line is ``{"figure", "value", "unit", "device", "settings"}``.

- ``updates_per_s/<impl>``: gradient updates per second at the paper's sizes
  (:mod:`bench.update_speed`'s builders: Table 5, Hopper-v5 dimensions, batch 256) for
  tqc_rl (compiled; on CUDA captured as one CUDA graph), torchrl's ``TQCLoss`` as its sota
  script runs it (compiled) and sb3-contrib; each batch sampled from the contender's own
  replay buffer (tqc_rl's and torchrl's on the device). Interleaved rounds, medians.
- ``env_steps_per_s/<impl>``: end-to-end training on Hopper-v5 (:mod:`bench.train_speed`'s
  builders: tqc_rl's loop on the hopper recipe, sb3-contrib's ``learn``), one env step and
  one update per iteration, the env on the CPU; interleaved rounds, medians.
- ``..._vs_faster_peer``: tqc_rl's figure over the faster peer's, from the same run.
- ``total_env_steps_per_s/S=<S>``: tqc_rl with S = 1, 4, 16 seeds in one process, all
  seeds' env steps counted; S = 1 is the end-to-end figure, S > 1 runs
  :class:`~tqc_rl.train.vectorized.VectorizedTrainer` (when the budget compiles, its
  update is compiled and, on CUDA, captured as one CUDA graph).
- ``tf32_atom_error``: how far TF32 matmuls move the critic's atoms (largest atom error
  over the largest atom) and its critic-loss gradient (cosine); on a CPU, TF32 is
  emulated (matmul inputs rounded to TF32's 10-bit mantissa, fp32 accumulation).
- ``toy_sweep_s``: wall time of the Appendix C sweep (:func:`tqc_rl.toy.training.train`,
  every Figure 4 configuration) over ``--toy-seeds`` seeds.

On CUDA the defaults fit in about 8 minutes (compilation included); on a CPU the counts
are smaller; ``--smoke`` runs every part with the smallest counts and without
compilation, on one torch thread (what ``tests/test_device_suite.py`` runs: tiny ops on
several threads of a loaded CPU wait on each other). TF32 is on for CUDA fp32 matmuls
(:func:`tqc_rl.update.configure_tf32`), for every contender alike.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import asdict, dataclass

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from bench import update_speed
from bench.train_speed import LEARNING_STARTS, make_ours, make_sb3, size_overrides
from tqc_rl.modules import QuantileCriticEnsemble
from tqc_rl.objectives.functional import quantile_huber_loss, truncate_atoms
from tqc_rl.update import configure_tf32

SEEDS_FIGURE = (1, 4, 16)
SMOKE_SIZES = update_speed.SMOKE
MATMULS = {torch.ops.aten.mm.default, torch.ops.aten.bmm.default,
           torch.ops.aten.addmm.default, torch.ops.aten.baddbmm.default}  # fmt: skip


@dataclass(frozen=True)
class Budget:
    """How long each part runs (timed seconds per figure group, the toy's size), and the
    network sizes of the update and end-to-end figures."""

    compile: bool
    sizes: update_speed.Sizes
    update_s: float  # timed seconds of all updates/s contenders together
    env_s: float  # timed seconds of both end-to-end contenders together
    rounds: int
    toy_seeds: int
    toy_iterations: int
    tf32_seeds: int


BUDGETS = {
    "cuda": Budget(True, update_speed.PAPER, update_s=30.0, env_s=60.0, rounds=5, toy_seeds=100,
                   toy_iterations=3000, tf32_seeds=3),
    "cpu": Budget(True, update_speed.PAPER, update_s=60.0, env_s=60.0, rounds=3, toy_seeds=2,
                  toy_iterations=20, tf32_seeds=3),
    "smoke": Budget(False, SMOKE_SIZES, update_s=3.0, env_s=4.0, rounds=2, toy_seeds=1,
                    toy_iterations=2, tf32_seeds=1),
}  # fmt: skip


def device_name(device: torch.device) -> str:
    """The accelerator's name, or the CPU's model and core count."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    with open("/proc/cpuinfo") as cpuinfo:
        model = next((line.split(":", 1)[1].strip() for line in cpuinfo
                      if line.startswith("model name")), "cpu")  # fmt: skip
    return f"{model} ({os.cpu_count()} cores)"


def emit(figure: str, value: float | None, unit: str, device: str, **settings) -> dict:
    """Print one figure as a JSON line and return it."""
    line = {"figure": figure, "value": value, "unit": unit, "device": device,
            "settings": settings}  # fmt: skip
    print(json.dumps(line), flush=True)
    return line


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def interleaved_rates(
    contenders: dict[str, tuple[Callable[[], None], int]],
    device: torch.device,
    seconds: float,
    rounds: int,
) -> dict[str, float]:
    """Median rate of each ``(call, units per call)``, interleaved round by round.

    A first timed call per contender sets how many calls a round holds, so that all the
    rounds of all the contenders take about ``seconds``.
    """
    calls = {}
    for name, (call, _) in contenders.items():
        synchronize(device)
        start = time.perf_counter()
        call()
        synchronize(device)
        once = time.perf_counter() - start
        calls[name] = max(1, round(seconds / rounds / len(contenders) / once))
    rates: dict[str, list[float]] = {name: [] for name in contenders}
    for _ in range(rounds):
        for name, (call, units) in contenders.items():
            synchronize(device)
            start = time.perf_counter()
            for _ in range(calls[name]):
                call()
            synchronize(device)
            rates[name].append(calls[name] * units / (time.perf_counter() - start))
    return {name: statistics.median(values) for name, values in rates.items()}


def emit_rates(
    kind: str, rates: dict[str, float], unit: str, device: str, **settings
) -> list[dict]:
    """One line per implementation, then tqc_rl over the faster peer."""
    lines = [emit(f"{kind}/{name}", round(rate, 3), unit, device, **settings)
             for name, rate in rates.items()]  # fmt: skip
    peer = max(rate for name, rate in rates.items() if name != "tqc_rl")
    ratio = round(rates["tqc_rl"] / peer, 3)
    lines.append(emit(f"{kind}/tqc_rl_vs_faster_peer", ratio, "x", device, **settings))
    return lines


def update_figures(device: torch.device, budget: Budget, name: str) -> list[dict]:
    """Updates/s (paper sizes but in smoke mode): tqc_rl, torchrl's TQCLoss, sb3-contrib."""
    data = update_speed.random_transitions(update_speed.BUFFER)
    sb3_updates = 10
    options = {"compile": budget.compile, "device": str(device), "sizes": budget.sizes}
    contenders = {
        "tqc_rl": (update_speed.make_tqc_rl(data, **options), 1),
        "torchrl": (update_speed.make_torchrl(data, **options), 1),
        "sb3_contrib": (update_speed.make_sb3_contrib(data, sb3_updates, str(device),
                                                      budget.sizes), sb3_updates),
    }  # fmt: skip
    for call, units in contenders.values():  # compilation, CUDA graph capture, allocations
        for _ in range(5 if units == 1 else 1):
            call()
    rates = interleaved_rates(contenders, device, budget.update_s, budget.rounds)
    settings = {
        "sizes": asdict(budget.sizes),
        "obs_act": [update_speed.OBS_DIM, update_speed.ACT_DIM],
        "compile": budget.compile,
        "tqc_rl_cuda_graph": budget.compile and device.type == "cuda",
        "tf32": device.type == "cuda",
        "rounds": budget.rounds,
    }
    return emit_rates("updates_per_s", rates, "updates/s", name, **settings)


def env_figures(device: torch.device, budget: Budget, name: str) -> list[dict]:
    """End-to-end env steps/s on Hopper-v5, then the S-seeds figure."""
    sizes = budget.sizes
    overrides = [f"optim.compile={str(budget.compile).lower()}", *size_overrides(sizes)]
    with tempfile.TemporaryDirectory() as root:
        runners = {"tqc_rl": make_ours(str(device), root, overrides),
                   "sb3_contrib": make_sb3(str(device), sizes)}  # fmt: skip
        for advance in runners.values():
            advance(LEARNING_STARTS + 20)  # replay warm-up, compilation, CUDA graph capture
        chunk = 25
        contenders = {key: (lambda advance=advance: advance(chunk), chunk)
                      for key, advance in runners.items()}  # fmt: skip
        rates = interleaved_rates(contenders, device, budget.env_s, budget.rounds)
    settings = {
        "env": "Hopper-v5 on the CPU",
        "recipe": "hopper (Table 5, d=5), one update per env step",
        "sizes": asdict(sizes),
        "compile": budget.compile,
        "tf32": device.type == "cuda",
        "rounds": budget.rounds,
    }
    lines = emit_rates("env_steps_per_s", rates, "env steps/s", name, **settings)
    lines.append(emit("total_env_steps_per_s/S=1", round(rates["tqc_rl"], 3), "env steps/s",
                      name, same_run_as="env_steps_per_s/tqc_rl", **settings))  # fmt: skip
    for seeds in SEEDS_FIGURE[1:]:
        with tempfile.TemporaryDirectory() as root:
            advance = make_ours(str(device), root, overrides, seeds=seeds)
            advance(LEARNING_STARTS + 20)
            contender = {"tqc_rl": (lambda advance=advance: advance(chunk), chunk * seeds)}
            rate = interleaved_rates(contender, device, budget.env_s / 2, budget.rounds)
        lines.append(emit(f"total_env_steps_per_s/S={seeds}", round(rate["tqc_rl"], 3),
                          "env steps/s", name, vectorized=True, **settings))  # fmt: skip
    return lines


def round_to_tf32(x: torch.Tensor) -> torch.Tensor:
    """``x`` (fp32) rounded to TF32's 10-bit mantissa, to nearest even."""
    bits = x.contiguous().view(torch.int32)
    bits = (bits + 0xFFF + ((bits >> 13) & 1)) & ~0x1FFF
    return bits.view(torch.float32)


class EmulatedTF32(TorchDispatchMode):
    """Rounds the inputs of every fp32 matmul (forward and backward) to TF32."""

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func in MATMULS:
            args = tuple(round_to_tf32(a) if isinstance(a, torch.Tensor)
                         and a.dtype == torch.float32 else a for a in args)  # fmt: skip
        return func(*args, **(kwargs or {}))


@contextmanager
def matmul_precision(precision: str) -> Iterator[None]:
    """``torch.set_float32_matmul_precision(precision)`` inside the block only."""
    previous = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision(precision)
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(previous)


def tf32_error(
    seed: int, device: torch.device, contexts: tuple[Callable[[], AbstractContextManager], ...]
) -> tuple[float, float]:
    """(largest atom error / largest atom, critic-gradient cosine), TF32 against fp32.

    ``contexts``: the fp32 reference's and TF32's, in that order.
    """
    torch.manual_seed(seed)
    critic = QuantileCriticEnsemble(14, n_critics=5, n_quantiles=25, num_cells=(512, 512, 512),
                                    device=device)  # fmt: skip
    inputs = torch.randn(256, 14, device=device)  # [B, obs + act]
    targets = truncate_atoms(torch.randn(256, 5, 25, device=device) + 1.0, 2)  # [B, kN - d]
    atoms, gradients = [], []
    for context in contexts:
        critic.zero_grad(set_to_none=True)
        with context():
            out = critic(inputs)  # [B, N, M]
            quantile_huber_loss(out, targets).backward()
        atoms.append(out.detach())
        gradients.append(torch.cat([p.grad.flatten().double() for p in critic.parameters()]))
    error = (atoms[1] - atoms[0]).abs().max() / atoms[0].abs().max()
    cosine = torch.nn.functional.cosine_similarity(gradients[0], gradients[1], dim=0)
    return float(error), float(cosine)


def tf32_figure(device: torch.device, budget: Budget, name: str) -> dict:
    """Median over seeds of the TF32 atom error, with the worst gradient cosine."""
    if device.type == "cuda":
        contexts = (lambda: matmul_precision("highest"), lambda: matmul_precision("high"))
    else:
        contexts = (nullcontext, EmulatedTF32)
    results = [tf32_error(seed, device, contexts) for seed in range(budget.tf32_seeds)]
    return emit(
        "tf32_atom_error",
        statistics.median(error for error, _ in results),
        "max |atom error| / max |atom|",
        name,
        tf32="measured (cuBLAS TF32)" if device.type == "cuda" else "emulated on the CPU",
        gradient_cosine=min(cosine for _, cosine in results),
        sizes="N=5 critics 3x512, M=25, batch 256, input 14",
        seeds=budget.tf32_seeds,
    )


def toy_figure(device: torch.device, budget: Budget, name: str, seeds: int) -> dict:
    """Wall time of the Appendix C sweep over ``seeds`` seeds (all Figure 4 configs)."""
    from tqc_rl.toy.methods import paper_configs
    from tqc_rl.toy.training import ToySetup, train

    configs = paper_configs()
    atom_sort = "auto" if budget.compile else "torch"
    train(configs, [0], setup=ToySetup(iterations=1), device=device, atom_sort=atom_sort)
    synchronize(device)
    run = train(configs, range(seeds), setup=ToySetup(iterations=budget.toy_iterations),
                device=device, atom_sort=atom_sort)  # fmt: skip
    synchronize(device)
    return emit(
        "toy_sweep_s",
        round(run.wall_s, 3),
        "s",
        name,
        configs=len(configs),
        seeds=seeds,
        iterations=budget.toy_iterations,
        atom_sort=atom_sort,
        matmul_tflop=round(run.matmul_flops / 1e12, 3),
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu",
                        help="cuda or cpu (default: cuda when available)")  # fmt: skip
    parser.add_argument("--smoke", action="store_true",
                        help="the smallest counts, no compilation (the tests' mode)")  # fmt: skip
    parser.add_argument(
        "--toy-seeds",
        type=int,
        default=None,
        help="seeds of the toy sweep (default: 100 on CUDA, fewer elsewhere)",
    )
    threads_help = "torch CPU threads (default: 1 with --smoke, else torch's)"
    parser.add_argument("--threads", type=int, default=None, help=threads_help)
    parser.add_argument(
        "--only", default=None, help="comma-separated parts: updates,env,tf32,toy (default: all)"
    )
    args = parser.parse_args(argv)
    try:
        device = torch.device(args.device)
    except RuntimeError:
        parser.error(f"--device must be a torch device such as cpu or cuda, got {args.device!r}")
    if device.type not in ("cpu", "cuda"):
        parser.error(f"--device must be cpu or cuda, got {args.device!r}")
    if device.type == "cuda" and not torch.cuda.is_available():
        parser.error(f"--device is {args.device!r} but CUDA is not available")
    parts = ("updates", "env", "tf32", "toy")
    only = parts if args.only is None else tuple(args.only.split(","))
    if unknown := [part for part in only if part not in parts]:
        parser.error(f"--only must name parts among {','.join(parts)}, got {','.join(unknown)}")
    budget = BUDGETS["smoke" if args.smoke else device.type]
    toy_seeds = budget.toy_seeds if args.toy_seeds is None else args.toy_seeds
    if toy_seeds < 1:
        parser.error(f"--toy-seeds must be >= 1, got {toy_seeds}")
    threads = 1 if args.threads is None and args.smoke else args.threads
    if threads is not None:
        if threads < 1:
            parser.error(f"--threads must be >= 1, got {threads}")
        torch.set_num_threads(threads)
    warnings.filterwarnings("ignore")
    torch.manual_seed(0)
    configure_tf32(device, True)
    name, started = f"{device.type}: {device_name(device)}", time.perf_counter()
    if "updates" in only:
        update_figures(device, budget, name)
    if "env" in only:
        env_figures(device, budget, name)
    if "tf32" in only:
        tf32_figure(device, budget, name)
    if "toy" in only:
        toy_figure(device, budget, name, toy_seeds)
    wall = round(time.perf_counter() - started, 1)
    emit("suite_wall_s", wall, "s", name, parts=list(only), budget=asdict(budget),
         torch_threads=torch.get_num_threads())  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

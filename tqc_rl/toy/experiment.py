"""Appendix C: bias and variance of AVG, MIN and TQC critics on the toy MDP.

Every network of a sweep (all seeds x all configurations x all members) with the same
number of outputs lives in one :class:`ToyEnsemble`, so each
iteration is one batched pass over the 2000-action grid, one batched pass over the buffer,
one backward and one Adam step, whatever the number of seeds. Member ``j`` of seed ``s``
is ensemble member ``s * T + j`` (``T`` members per seed); a configuration owns a
contiguous block of ``j``.
"""

from __future__ import annotations

import math
import multiprocessing
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor, nn

from tqc_rl.objectives.functional import quantile_huber_loss
from tqc_rl.toy.mdp import ToyMDP
from tqc_rl.toy.sorting import SortMode, column_sort, torch_sort

ColumnSort = Callable[[Tensor], Tensor]

METHODS = ("avg", "min", "tqc")


@dataclass(frozen=True)
class MethodConfig:
    """One bias-control configuration (one point of Figure 4).

    Args:
        method: ``"avg"`` (mean of N Q-networks), ``"min"`` (min of N Q-networks) or
            ``"tqc"`` (N Z-networks, pooled atoms with the top ``N * d`` dropped).
        n_nets: ``N >= 1``.
        drop_per_net: ``d``, TQC only: ``0 <= d < n_atoms``.
        n_atoms: ``M``: 1 for AVG and MIN, the atoms per Z-network for TQC.
    """

    method: str
    n_nets: int
    drop_per_net: int = 0
    n_atoms: int = 1

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if not isinstance(self.n_nets, int) or self.n_nets < 1:
            raise ValueError(f"n_nets must be an integer >= 1, got {self.n_nets!r}")
        if self.method == "tqc":
            if not 0 <= self.drop_per_net < self.n_atoms:
                raise ValueError(
                    f"drop_per_net must be in [0, n_atoms) = [0, {self.n_atoms}), "
                    f"got {self.drop_per_net}"
                )
        elif self.drop_per_net != 0 or self.n_atoms != 1:
            raise ValueError(
                f"{self.method} uses plain Q-networks: drop_per_net must be 0 and n_atoms 1, "
                f"got {self.drop_per_net} and {self.n_atoms}"
            )

    @property
    def parameter(self) -> tuple[str, int]:
        """The varied parameter: ``("N", n_nets)`` for AVG/MIN, ``("d", drop_per_net)`` for TQC."""
        if self.method == "tqc":
            return "d", self.drop_per_net
        return "N", self.n_nets

    @property
    def label(self) -> str:
        name, value = self.parameter
        return f"{self.method.upper()} {name}={value}"

    def critic_atoms(self, outputs: Tensor, sort_columns: ColumnSort = torch_sort) -> Tensor:
        """The atoms whose mean is the policy objective ``Qhat`` (Table 1 of the paper).

        Args:
            outputs: network outputs, shape ``[S, N, M, G]`` (``G`` actions per seed).
            sort_columns: sorts ``[n, L]`` along dim 0 (see :mod:`tqc_rl.toy.sorting`).

        Returns:
            ``[1, S, G]`` for AVG (mean over nets) and MIN (min over nets); for TQC the
            ``K = N * (M - d)`` kept pooled atoms in ascending order, ``[K, S, G]``.
        """
        if self.method == "avg":
            return outputs.mean(dim=1).movedim(1, 0)
        if self.method == "min":
            return outputs.amin(dim=1).movedim(1, 0)
        n_seeds, n_nets, n_atoms, n_actions = outputs.shape
        pooled = outputs.permute(1, 2, 0, 3).reshape(n_nets * n_atoms, n_seeds * n_actions)
        n_kept = n_nets * (n_atoms - self.drop_per_net)
        return sort_columns(pooled)[:n_kept].view(n_kept, n_seeds, n_actions)

    def loss(self, predictions: Tensor, targets: Tensor, *, kappa: float) -> Tensor:
        """Per-seed critic loss: MSE for AVG/MIN, quantile Huber for TQC.

        Args:
            predictions: ``[S, B, N, M]`` outputs on the buffer.
            targets: ``[S, B, K]`` TD target atoms (``K = 1`` for AVG/MIN).

        Returns:
            ``[S]``: the mean over buffer, nets (and atoms) of each seed.
        """
        if self.method == "tqc":
            return quantile_huber_loss(predictions, targets, kappa=kappa, reduction="none").mean(-1)
        return (predictions[..., 0] - targets).square().mean(dim=(-2, -1))


def avg(n_nets: int) -> MethodConfig:
    return MethodConfig("avg", n_nets)


def min_(n_nets: int) -> MethodConfig:
    return MethodConfig("min", n_nets)


def tqc(drop_per_net: int, *, n_nets: int = 2, n_atoms: int = 25) -> MethodConfig:
    return MethodConfig("tqc", n_nets, drop_per_net, n_atoms)


PAPER_AVG_N = (3, 5, 10, 20, 50)
PAPER_MIN_N = (2, 3, 4, 6, 8, 10)
PAPER_TQC_D = (0, 1, 2, 3, 4, 5, 6, 7, 10, 13, 16)


def paper_configs(
    *,
    avg_n: Sequence[int] = PAPER_AVG_N,
    min_n: Sequence[int] = PAPER_MIN_N,
    tqc_d: Sequence[int] = PAPER_TQC_D,
    tqc_n: int = 2,
    tqc_atoms: int = 25,
) -> list[MethodConfig]:
    """The configurations of Figure 4 (22 with the defaults); an empty grid skips a method."""
    return (
        [avg(n) for n in avg_n]
        + [min_(n) for n in min_n]
        + [tqc(d, n_nets=tqc_n, n_atoms=tqc_atoms) for d in tqc_d]
    )


@dataclass(frozen=True)
class ToySetup:
    """Training setup of Appendix C (what the paper leaves open is documented here).

    Args:
        buffer_size: ``(a, r)`` pairs, actions on a uniform grid over ``[-1, 1]``.
        grid_size: actions of the uniform grid the greedy policy maximises over.
        num_cells: hidden widths of every Q-/Z-network.
        iterations: TD-target computations + gradient steps.
        lr: Adam learning rate; the appendix gives none, so Table 5's 3e-4 (the paper's
            learning rate for every network).
        kappa: Huber threshold of the TQC loss.
    """

    buffer_size: int = 50
    grid_size: int = 2000
    num_cells: tuple[int, ...] = (50, 50)
    iterations: int = 3000
    lr: float = 3e-4
    kappa: float = 1.0

    def __post_init__(self) -> None:
        for name in ("buffer_size", "grid_size", "iterations"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")

    def matmul_flops(self, config: MethodConfig) -> int:
        """Matmul FLOPs one seed of ``config`` costs over a whole run.

        Per iteration: the grid pass (``2 G`` FLOPs per weight) plus the buffer forward and
        its backward (``3 x 2 B`` per weight); one more grid pass evaluates the result.
        """
        widths = (1, *self.num_cells, config.n_atoms)
        weights = sum(w_in * w_out for w_in, w_out in zip(widths[:-1], widths[1:], strict=True))
        per_iteration = 2 * weights * (self.grid_size + 3 * self.buffer_size)
        return config.n_nets * (per_iteration * self.iterations + 2 * weights * self.grid_size)


def member_seed(seed: int, config: MethodConfig) -> int:
    """Seed of the initial weights of ``config``'s nets for ``seed``; sweep-independent."""
    key = [seed, METHODS.index(config.method), config.n_nets, config.drop_per_net, config.n_atoms]
    return int(np.random.SeedSequence(key).generate_state(1)[0])


def init_member_parameters(
    seed: int, config: MethodConfig, num_cells: Sequence[int]
) -> list[tuple[Tensor, Tensor]]:
    """Initial ``(weight [N, out, in], bias [N, out, 1])`` per layer of ``config``'s nets.

    Every entry is ``U(-1/sqrt(in), 1/sqrt(in))`` (``nn.Linear``'s default), drawn on the
    CPU from a generator seeded with :func:`member_seed`, so a seed's networks do not
    depend on the rest of the sweep nor on the device.
    """
    generator = torch.Generator().manual_seed(member_seed(seed, config))
    widths = (1, *num_cells, config.n_atoms)
    layers = []
    for w_in, w_out in zip(widths[:-1], widths[1:], strict=True):
        bound = 1.0 / math.sqrt(w_in)
        weight = torch.rand(config.n_nets, w_out, w_in, generator=generator) * 2 - 1
        bias = torch.rand(config.n_nets, w_out, 1, generator=generator) * 2 - 1
        layers.append((weight * bound, bias * bound))
    return layers


def buffer_rewards(mdp: ToyMDP, actions: Tensor, seeds: Sequence[int]) -> Tensor:
    """Rewards sampled once per seed for the buffer ``actions`` ``[B]``; shape ``[S, B]``."""
    return torch.stack(
        [mdp.sample_rewards(actions, torch.Generator().manual_seed(seed)) for seed in seeds]
    )


class ToyEnsemble(nn.Module):
    """Independent MLPs of the scalar action, all evaluated in one batched pass per layer.

    Layer ``l`` holds ``weight`` ``[n, out_l, in_l]`` (``nn.Linear``'s layout, per member)
    and ``bias`` ``[n, out_l, 1]``; activations are feature-major, ``[n, width, B]``, so
    every layer is one batched matmul with the long ``B`` axis as the matmul's wide side
    (about 10x faster than ``[B, width]`` for the 1-output layer of a Q-network on a
    CPU). :meth:`forward` (with autograd, for the buffer) runs all members at once;
    :meth:`grid_outputs` (no autograd, for the grid) runs them in chunks. Parameters start
    at zero: fill them with :func:`init_member_parameters`.

    Args:
        n_members: networks ``n``.
        num_cells: hidden widths.
        n_outputs: outputs ``M`` per network (atoms; 1 for a Q-network).
    """

    def __init__(
        self,
        n_members: int,
        num_cells: Sequence[int],
        n_outputs: int,
        *,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self.n_members, self.n_outputs = n_members, n_outputs
        widths = (1, *num_cells, n_outputs)
        pairs = list(zip(widths[:-1], widths[1:], strict=True))
        self.weights = nn.ParameterList(
            nn.Parameter(torch.zeros(n_members, w_out, w_in, device=device))
            for w_in, w_out in pairs
        )
        self.biases = nn.ParameterList(
            nn.Parameter(torch.zeros(n_members, w_out, 1, device=device)) for _, w_out in pairs
        )
        self._grid_cache: tuple[Tensor, Tensor, list[Tensor]] | None = None

    def forward(self, actions: Tensor) -> Tensor:
        """Outputs of every member on the actions ``[B]``, shape ``[n, M, B]``."""
        (first_weight, *weights), (first_bias, *biases) = self.weights, self.biases
        hidden = torch.addcmul(first_bias, first_weight, actions.view(1, 1, -1))
        for weight, bias in zip(weights, biases, strict=True):
            hidden = torch.baddbmm(bias, weight, hidden.relu_())
        return hidden

    @torch.no_grad()
    def grid_outputs(self, actions: Tensor, member_chunk: int) -> Tensor:
        """:meth:`forward` of all members, ``member_chunk`` at a time, without gradient.

        Chunking keeps each ``[chunk, hidden, G]`` activation in cache on a CPU; on a GPU
        pass ``member_chunk >= n_members`` to run it in one go. Every layer is one ``bmm``
        of ``[weight | bias]`` ``[chunk, out, in + 1]`` with the activation and a row of
        ones, ``[chunk, in + 1, G]``, written into buffers that persist between calls (a
        fresh buffer of this size costs a page fault per 4 KiB on a CPU). Returns
        ``[n, M, G]``, overwritten by the next call.
        """
        out, inputs, hidden = self._grid_buffers(actions, min(member_chunk, self.n_members))
        chunk = inputs.shape[0]
        for start in range(0, self.n_members, chunk):
            rows = slice(start, min(start + chunk, self.n_members))
            size = rows.stop - rows.start
            activation = inputs[:size]
            for weight, bias, result in zip(self.weights, self.biases, [*hidden, out], strict=True):
                folded = torch.cat([weight[rows], bias[rows]], dim=-1)  # [size, out, in + 1]
                if result is out:
                    torch.bmm(folded, activation, out=out[rows])
                else:
                    torch.bmm(folded, activation, out=result[:size, :-1])
                    activation = result[:size].relu_()  # the row of ones stays 1
        return out

    def _grid_buffers(self, actions: Tensor, chunk: int) -> tuple[Tensor, Tensor, list[Tensor]]:
        """``(out [n, M, G], [actions; 1] [chunk, 2, G], hidden [chunk, H_l + 1, G])``."""
        cached = self._grid_cache
        if (
            cached is None
            or cached[1].shape[0] != chunk
            or cached[1].shape[2] != actions.shape[0]
            or not torch.equal(cached[1][0, 0], actions)
        ):
            n_actions = actions.shape[0]
            inputs = torch.stack([actions, torch.ones_like(actions)]).repeat(chunk, 1, 1)
            hidden = [
                actions.new_ones(chunk, weight.shape[1] + 1, n_actions)
                for weight in self.weights[:-1]
            ]
            out = actions.new_empty(self.n_members, self.n_outputs, n_actions)
            self._grid_cache = (out, inputs, hidden)
        return self._grid_cache


def default_member_chunk(device: torch.device, grid_size: int, width: int) -> int:
    """Members per grid chunk: about 4 MB of activations on a CPU, all of them on a GPU."""
    if device.type != "cpu":
        return 1 << 30
    return max(1, (4 << 20) // (4 * grid_size * width))


class _Group:
    """All seeds of the configurations that share ``n_atoms``, as one ensemble."""

    def __init__(
        self,
        configs: Sequence[MethodConfig],
        seeds: Sequence[int],
        setup: ToySetup,
        device: torch.device,
    ) -> None:
        self.configs = list(configs)
        self.n_seeds = len(seeds)
        offsets = np.cumsum([0] + [config.n_nets for config in self.configs])
        self.members = [
            slice(int(a), int(b)) for a, b in zip(offsets[:-1], offsets[1:], strict=True)
        ]
        self.per_seed = int(offsets[-1])
        self.ensemble = ToyEnsemble(
            self.n_seeds * self.per_seed, setup.num_cells, self.configs[0].n_atoms, device=device
        )
        with torch.no_grad():
            for seed_index, seed in enumerate(seeds):
                base = seed_index * self.per_seed
                for config, members in zip(self.configs, self.members, strict=True):
                    layers = init_member_parameters(seed, config, setup.num_cells)
                    rows = slice(base + members.start, base + members.stop)
                    for weight, bias, (init_weight, init_bias) in zip(
                        self.ensemble.weights, self.ensemble.biases, layers, strict=True
                    ):
                        weight[rows].copy_(init_weight)
                        bias[rows].copy_(init_bias)

    def grid_atoms(self, grid: Tensor, member_chunk: int, sort_columns: ColumnSort) -> list[Tensor]:
        """Per configuration, the critic atoms on the grid, ``[K, S, G]``."""
        outputs = self.ensemble.grid_outputs(grid, member_chunk)
        outputs = outputs.view(self.n_seeds, self.per_seed, *outputs.shape[1:])  # [S, T, M, G]
        return [
            config.critic_atoms(outputs[:, members], sort_columns)
            for config, members in zip(self.configs, self.members, strict=True)
        ]


@dataclass
class ToyRun:
    """Final policy objective of every configuration, before the metrics.

    ``objectives[i]`` is ``Qhat`` of ``configs[i]`` on ``grid``, shape ``[S, G]``.
    """

    configs: list[MethodConfig]
    seeds: list[int]
    grid: Tensor
    objectives: list[Tensor]
    wall_s: float
    matmul_flops: int


def train(
    configs: Sequence[MethodConfig],
    seeds: Sequence[int],
    *,
    mdp: ToyMDP | None = None,
    setup: ToySetup | None = None,
    device: torch.device | str = "cpu",
    member_chunk: int | None = None,
    atom_sort: SortMode = "auto",
    log: Callable[[str], None] | None = None,
) -> ToyRun:
    """Train every configuration on every seed, vectorized, and return the final ``Qhat``.

    Each iteration computes the greedy action ``pi = argmax Qhat`` on the grid, the TD
    targets ``r + gamma * atoms(pi)`` of all buffer elements with the networks themselves
    under stopped gradient (no target network), and takes one Adam step.

    Args:
        configs: the configurations; configurations sharing ``n_atoms`` train together.
        seeds: seeds; a seed fixes the buffer's rewards and each configuration's initial
            weights (independently of the other seeds and configurations).

    Keyword Args:
        mdp: the task (default :class:`ToyMDP`).
        setup: the training setup (default :class:`ToySetup`).
        device: where to train.
        member_chunk: members per chunk of the grid pass (default
            :func:`default_member_chunk`).
        atom_sort: how TQC sorts the pooled atoms of every grid action:
            :func:`tqc_rl.toy.sorting.column_sort`'s ``"auto"`` (a compiled sorting network
            on a CPU), ``"network"`` or ``"torch"``; all three give the same numbers.
        log: called with a progress line per group.
    """
    mdp = mdp or ToyMDP()
    setup = setup or ToySetup()
    device = torch.device(device)
    configs, seeds = list(configs), [int(seed) for seed in seeds]
    if not configs or not seeds:
        raise ValueError("configs and seeds must both be non-empty")
    if len(set(configs)) != len(configs) or len(set(seeds)) != len(seeds):
        raise ValueError("configs and seeds must not contain duplicates")
    if member_chunk is None:
        member_chunk = default_member_chunk(device, setup.grid_size, max(setup.num_cells))
    elif member_chunk < 1:
        raise ValueError(f"member_chunk must be >= 1, got {member_chunk}")
    sort_columns = column_sort(atom_sort, device)
    grid = torch.linspace(-1.0, 1.0, setup.grid_size, device=device)
    buffer_actions = torch.linspace(-1.0, 1.0, setup.buffer_size, device=device)
    rewards = buffer_rewards(mdp, buffer_actions, seeds)  # [S, B]
    seed_index = torch.arange(len(seeds), device=device)
    objectives: dict[MethodConfig, Tensor] = {}
    start = time.perf_counter()
    for n_atoms in dict.fromkeys(config.n_atoms for config in configs):
        group = _Group([c for c in configs if c.n_atoms == n_atoms], seeds, setup, device)
        optimizer = torch.optim.Adam(group.ensemble.parameters(), lr=setup.lr, fused=True)
        group_start = time.perf_counter()
        for _ in range(setup.iterations):
            target_atoms = [
                atoms[:, seed_index, atoms.mean(0).argmax(-1)].T  # [S, K] at pi
                for atoms in group.grid_atoms(grid, member_chunk, sort_columns)
            ]
            predictions = group.ensemble(buffer_actions)  # [S * T, M, B]
            predictions = predictions.view(len(seeds), group.per_seed, *predictions.shape[1:])
            predictions = predictions.permute(0, 3, 1, 2)  # [S, B, T, M]
            loss = sum(
                config.loss(
                    predictions[:, :, members],
                    rewards[..., None] + mdp.gamma * atoms[:, None, :],
                    kappa=setup.kappa,
                ).sum()
                for config, members, atoms in zip(
                    group.configs, group.members, target_atoms, strict=True
                )
            )
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        final_atoms = group.grid_atoms(grid, member_chunk, sort_columns)
        for config, atoms in zip(group.configs, final_atoms, strict=True):
            objectives[config] = atoms.mean(0)
        if log is not None:
            log(
                f"{len(group.configs)} configs x {len(seeds)} seeds "
                f"({group.ensemble.n_members} networks, M={n_atoms}): "
                f"{time.perf_counter() - group_start:.1f} s"
            )
    return ToyRun(
        configs=configs,
        seeds=seeds,
        grid=grid,
        objectives=[objectives[config] for config in configs],
        wall_s=time.perf_counter() - start,
        matmul_flops=len(seeds) * sum(setup.matmul_flops(config) for config in configs),
    )


def _train_job(
    configs: list[MethodConfig], seeds: list[int], threads: int, options: dict
) -> ToyRun:
    torch.set_num_threads(threads)
    return train(configs, seeds, **options)


def train_parallel(
    configs: Sequence[MethodConfig],
    seeds: Sequence[int],
    *,
    workers: int,
    threads_per_worker: int = 1,
    log: Callable[[str], None] | None = None,
    **options: object,
) -> ToyRun:
    """:func:`train` spread over ``workers`` CPU processes; the same numbers, sooner.

    The jobs are (configurations sharing ``n_atoms``) x (slices of the seeds), about two
    per worker and group. One thread per process is much faster than one process with
    several threads on a shared CPU: the many small ops of an iteration then never wait
    on each other's threads.

    Args:
        configs, seeds: as for :func:`train`.

    Keyword Args:
        workers: processes, ``>= 1``.
        threads_per_worker: torch threads in each process.
        log: called with a line per finished job.
        options: the keyword arguments of :func:`train` (``mdp``, ``setup``, ``device``,
            ``member_chunk``, ``atom_sort``).
    """
    if workers < 1 or threads_per_worker < 1:
        raise ValueError(
            f"workers and threads_per_worker must be >= 1, got {workers} and {threads_per_worker}"
        )
    configs, seeds = list(configs), [int(seed) for seed in seeds]
    groups = [
        [config for config in configs if config.n_atoms == n_atoms]
        for n_atoms in dict.fromkeys(config.n_atoms for config in configs)
    ]
    seed_slices = [chunk.tolist() for chunk in np.array_split(seeds, min(len(seeds), 2 * workers))]
    jobs = [(group, seed_slice) for group in groups for seed_slice in seed_slices]
    start = time.perf_counter()
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = [
            pool.submit(_train_job, group, seed_slice, threads_per_worker, options)
            for group, seed_slice in jobs
        ]
        runs = []
        for (group, seed_slice), future in zip(jobs, futures, strict=True):
            runs.append(future.result())
            if log is not None:
                log(
                    f"{len(group)} configs (M={group[0].n_atoms}) x seeds {seed_slice}: "
                    f"{runs[-1].wall_s:.1f} s"
                )
    objectives = {}
    for run in runs:
        for config, objective in zip(run.configs, run.objectives, strict=True):
            objectives.setdefault(config, []).append(objective)
    return ToyRun(
        configs=configs,
        seeds=seeds,
        grid=runs[0].grid,
        objectives=[torch.cat(objectives[config]) for config in configs],
        wall_s=time.perf_counter() - start,
        matmul_flops=sum(run.matmul_flops for run in runs),
    )


def trimmed_mean(values: Tensor, proportion: float = 0.1) -> Tensor:
    """Mean over the last dimension after dropping ``floor(proportion * n)`` values per tail.

    ``proportion=0.1`` is the paper's robust average (``scipy.stats.trim_mean``'s rule).
    """
    if not 0.0 <= proportion < 0.5:
        raise ValueError(f"proportion must be in [0, 0.5), got {proportion}")
    n = values.shape[-1]
    cut = int(proportion * n)
    return values.sort(dim=-1).values[..., cut : n - cut].mean(-1)


@dataclass
class ConfigResult:
    """Metrics of one configuration: per seed (``[S]`` tensors) and aggregated."""

    config: MethodConfig
    bias: Tensor
    variance: Tensor
    argmax_error: Tensor
    robust_bias: float = field(init=False)
    robust_variance: float = field(init=False)
    mean_argmax_error: float = field(init=False)

    def __post_init__(self) -> None:
        self.robust_bias = float(trimmed_mean(self.bias))
        self.robust_variance = float(trimmed_mean(self.variance))
        self.mean_argmax_error = float(self.argmax_error.mean())


def evaluate(
    mdp: ToyMDP, grid: Tensor, objective: Tensor, optimal_action: float
) -> tuple[Tensor, Tensor, Tensor]:
    """Bias, variance and argmax error of ``Delta(a) = Qhat(a) - Q^pi(a)`` per seed.

    Args:
        grid: actions ``[G]``.
        objective: ``Qhat`` on the grid, ``[S, G]``; ``pi`` is its argmax.
        optimal_action: ``a*``.

    Returns:
        ``(mean_a Delta, var_a Delta, |a* - pi|)``, each ``[S]``.
    """
    policy_actions = grid[objective.argmax(-1)]  # [S]
    delta = objective - mdp.true_q(grid, policy_actions)  # [S, G]
    return delta.mean(-1), delta.var(-1, correction=0), (policy_actions - optimal_action).abs()


def summarize(run: ToyRun, mdp: ToyMDP | None = None) -> list[ConfigResult]:
    """Metrics of every configuration of ``run``, robustly averaged over its seeds."""
    mdp = mdp or ToyMDP()
    optimal_action = mdp.optimal_action()
    return [
        ConfigResult(config, *(t.cpu() for t in evaluate(mdp, run.grid, q, optimal_action)))
        for config, q in zip(run.configs, run.objectives, strict=True)
    ]

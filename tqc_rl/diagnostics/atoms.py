"""Appendix H: proportions of dropped atoms per critic over training (Figures 20 and 21).

The training loop logs the loss outputs ``dropped_atoms_sorted`` and ``dropped_atoms``
(each ``[N]``, averaged over the updates since the previous log) through TorchRL's
``CSVLogger`` as ``metrics/scalars/train/<name>/<critic>.csv`` (lines ``step,value``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tqc_rl.train.rundir import METRICS_DIR, read_config

if TYPE_CHECKING:  # imported where a figure is drawn: the CLI starts without matplotlib
    from matplotlib.figure import Figure

SERIES = ("dropped_atoms_sorted", "dropped_atoms")
SERIES_TITLES = {
    "dropped_atoms_sorted": "sorted (Figure 20)",
    "dropped_atoms": "unsorted (Figure 21)",
}
# Appendix H, M = 25 and d = 2: sorted shares per N; unsorted shares are about 1 / N each.
PAPER_SORTED_SHARES = {2: (0.65, 0.35), 5: (0.35, 0.25, 0.18, 0.13, 0.09)}
PAPER_N_QUANTILES, PAPER_DROP_PER_NET = 25, 2


@dataclass(frozen=True)
class AtomLog:
    """The dropped-atom shares one run logged.

    ``steps`` ``[T]`` are the env steps of the logs; ``shares[name]`` ``[T, N]`` holds critic
    ``n``'s share of the ``N * d`` dropped atoms for ``name`` in :data:`SERIES`.
    """

    run_dir: Path
    n_critics: int
    n_quantiles: int
    drop_per_net: int
    steps: np.ndarray
    shares: dict[str, np.ndarray]


def _read_scalar(path: Path) -> np.ndarray:
    return np.loadtxt(path, delimiter=",", ndmin=2)


def read_atom_log(run_dir: str | Path) -> AtomLog:
    """Read a run's logged dropped-atom shares; ``ValueError`` if there are none.

    Only the ``csv`` logging backend writes files this reads. A run with ``d = 0`` drops
    nothing and is rejected too.
    """
    run_dir = Path(run_dir)
    config = read_config(run_dir)
    n_critics = config.networks.n_critics
    drop = config.loss.top_quantiles_to_drop_per_net
    if drop == 0:
        raise ValueError(f"{run_dir} drops no atoms (loss.top_quantiles_to_drop_per_net=0)")
    scalars = run_dir / METRICS_DIR / "scalars" / "train"
    shares: dict[str, np.ndarray] = {}
    steps = np.empty(0, dtype=np.int64)
    for name in SERIES:
        paths = [scalars / name / f"{critic}.csv" for critic in range(n_critics)]
        if not all(path.is_file() and path.stat().st_size for path in paths):
            raise ValueError(
                f"{run_dir} has no dropped-atom metrics ({scalars / name}/<critic>.csv); "
                "they are written by the csv logging backend once updates have started"
            )
        columns = [_read_scalar(path) for path in paths]
        length = min(len(column) for column in columns)  # a log cut mid-write
        steps = columns[0][:length, 0].astype(np.int64)
        shares[name] = np.stack([column[:length, 1] for column in columns], axis=1)
    length = min(len(values) for values in shares.values())
    return AtomLog(
        run_dir=run_dir,
        n_critics=n_critics,
        n_quantiles=config.networks.n_quantiles,
        drop_per_net=drop,
        steps=steps[:length],
        shares={name: values[:length] for name, values in shares.items()},
    )


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over ``window`` rows of ``values`` ``[T, ...]`` (fewer rows at the start)."""
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    totals = np.cumsum(values, axis=0)
    shifted = np.concatenate([np.zeros_like(totals[:window]), totals[:-window]])[: len(values)]
    counts = np.minimum(np.arange(1, len(values) + 1), window).reshape(-1, *[1] * (values.ndim - 1))
    return (totals - shifted) / counts


@dataclass(frozen=True)
class AtomGroup:
    """Runs (seeds) of one setting, on the env steps all of them logged.

    ``smoothed[name]`` ``[S, T, N]`` are the smoothed shares per seed; ``final[name]``
    ``[S, N]`` the mean of each seed's last ``window`` logs (unsmoothed).
    """

    n_critics: int
    n_quantiles: int
    drop_per_net: int
    run_dirs: list[Path]
    steps: np.ndarray
    smoothed: dict[str, np.ndarray]
    final: dict[str, np.ndarray]

    @property
    def label(self) -> str:
        return f"N={self.n_critics}, M={self.n_quantiles}, d={self.drop_per_net}"

    def paper_shares(self, name: str) -> tuple[float, ...] | None:
        """The paper's shares for this setting (Appendix H), ``None`` if it reports none."""
        paper_setting = (self.n_quantiles, self.drop_per_net) == (
            PAPER_N_QUANTILES,
            PAPER_DROP_PER_NET,
        )
        if not paper_setting or self.n_critics not in PAPER_SORTED_SHARES:
            return None
        if name == "dropped_atoms_sorted":
            return PAPER_SORTED_SHARES[self.n_critics]
        return (1.0 / self.n_critics,) * self.n_critics


def group_atom_logs(logs: Sequence[AtomLog], window: int) -> list[AtomGroup]:
    """Group runs by ``(N, M, d)`` (sorted by ``N``) and smooth each over ``window`` logs."""
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    by_setting: dict[tuple[int, int, int], list[AtomLog]] = {}
    for log in logs:
        by_setting.setdefault((log.n_critics, log.n_quantiles, log.drop_per_net), []).append(log)
    groups = []
    for (n_critics, n_quantiles, drop), members in sorted(by_setting.items()):
        steps = members[0].steps
        for log in members[1:]:
            steps = np.intersect1d(steps, log.steps)
        if not len(steps):
            raise ValueError(
                f"the runs with N={n_critics}, M={n_quantiles}, d={drop} share no logged step"
            )
        smoothed, final = {}, {}
        for name in SERIES:
            smoothed[name] = np.stack([
                smooth(log.shares[name], window)[np.isin(log.steps, steps)] for log in members
            ])  # fmt: skip
            final[name] = np.stack([log.shares[name][-window:].mean(0) for log in members])
        groups.append(AtomGroup(n_critics, n_quantiles, drop, [log.run_dir for log in members],
                                steps, smoothed, final))  # fmt: skip
    return groups


def plot_atom_groups(groups: Sequence[AtomGroup], output: str | Path | None = None) -> Figure:
    """Figures 20 (top row, sorted) and 21 (bottom row, unsorted): one column per setting.

    Each panel shows, per critic (or per rank once sorted), the mean over seeds of the
    smoothed share with a +-std band. Saved to ``output`` if given.
    """
    from matplotlib.figure import Figure

    figure = Figure(figsize=(4.5 * len(groups), 7.0))
    axes = figure.subplots(len(SERIES), len(groups), squeeze=False, sharex="col")
    for column, group in enumerate(groups):
        for row, name in enumerate(SERIES):
            panel = axes[row, column]
            mean, std = group.smoothed[name].mean(0), group.smoothed[name].std(0)
            for critic in range(group.n_critics):
                kind = "rank" if name == "dropped_atoms_sorted" else "critic"
                line = panel.plot(group.steps, mean[:, critic], label=f"{kind} {critic + 1}")[0]
                panel.fill_between(group.steps, mean[:, critic] - std[:, critic],
                                   mean[:, critic] + std[:, critic], color=line.get_color(),
                                   alpha=0.2)  # fmt: skip
            seeds = len(group.run_dirs)
            panel.set_title(
                f"{group.label}: {SERIES_TITLES[name]}, {seeds} seed{'s' * (seeds > 1)}"
            )
            panel.set_ylim(0.0, 1.0)
            panel.grid(alpha=0.3)
            panel.legend(fontsize="small", loc="upper right")
            if column == 0:
                panel.set_ylabel("share of dropped atoms")
            if row == len(SERIES) - 1:
                panel.set_xlabel("environment steps")
    figure.tight_layout()
    if output is not None:
        figure.savefig(output, dpi=120)
    return figure


def format_final_shares(groups: Sequence[AtomGroup]) -> str:
    """A table of each setting's final shares (mean +- std over seeds) beside the paper's."""
    lines = []
    for group in groups:
        for name in SERIES:
            final = group.final[name]
            ours = " / ".join(f"{m:.0%}+-{s:.0%}" for m, s in zip(final.mean(0), final.std(0)))
            paper = group.paper_shares(name)
            reference = " / ".join(f"{share:.0%}" for share in paper) if paper else "-"
            lines.append(f"{group.label}, {SERIES_TITLES[name]}: ours {ours}; paper {reference}")
    return "\n".join(lines)

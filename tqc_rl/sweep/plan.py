"""Expanding a sweep into runs: recipe runs x seeds x every combination of grid values.

A grid override is written ``key=[a|b|c]`` (``|`` separates values, because tuple fields
such as ``networks.critic_cells=256,256`` already use commas); a plain ``key=value``
applies to every run. Each run gets a stable directory::

    <results>/<recipe>/<variant>/<env id>/seed<k>

where ``<variant>`` is the run's study ``label`` (its ``recipe`` name when it has none)
followed by the values of the keys that distinguish it (the grid keys, and the other keys
whose values differ between runs of the same label and environment, the seed aside), so
re-launching the same sweep finds the same directories.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqc_rl.overrides import differing_keys, flatten, split_override
from tqc_rl.train.config import TrainConfig, apply_overrides, copy_config, validate_config
from tqc_rl.train.recipes import get_recipe
from tqc_rl.train.rundir import config_file, read_config

MANIFEST_FILE = "sweep.json"
# Keys the sweep itself sets per launch; they may differ from a run directory's config.
LAUNCH_KEYS = ("num_threads", "logging.progress_bar", "logging.root")
# Keys that are part of the run directory path on their own, not of the variant name.
PATH_KEYS = ("recipe", "label", "env.id", "seed")


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: its config and where and under which labels it is stored."""

    run_dir: Path
    variant: str
    env_id: str
    seed: int
    config: TrainConfig


def parse_grid(items: Sequence[str]) -> tuple[list[str], dict[str, list[str]]]:
    """Split ``key=value`` items into plain overrides and ``key=[a|b]`` grid values."""
    overrides: list[str] = []
    grid: dict[str, list[str]] = {}
    for item in items:
        key, text = split_override(item, "key=value or key=[a|b|c]")
        if not (text.startswith("[") or text.endswith("]")):
            overrides.append(item)
            continue
        values = [value.strip() for value in text[1:-1].split("|")]
        if not (text.startswith("[") and text.endswith("]")) or not all(values):
            raise ValueError(f"grid values must look like {key}=[a|b|c], got {item!r}")
        if key in grid:
            raise ValueError(f"grid key {key!r} is given twice")
        grid[key] = values
    return overrides, grid


def variant_dirname(variant: str) -> str:
    """The folder name of a variant label (spaces and slashes replaced)."""
    return variant.replace(" ", "__").replace("/", "_")


def _format_value(value: Any) -> str:
    return ",".join(map(str, value)) if isinstance(value, (tuple, list)) else str(value)


def run_label(config: TrainConfig) -> str:
    """A run's study label, or its recipe name when it has none."""
    return config.label or config.recipe


def _differing_keys(configs: Sequence[TrainConfig]) -> set[str]:
    """Keys whose values differ between configs of the same label and environment."""
    groups: dict[tuple[str, str], list[TrainConfig]] = {}
    for config in configs:
        groups.setdefault((run_label(config), config.env.id), []).append(config)
    return {key for group in groups.values() for key in differing_keys(group)}


def expand_sweep(
    recipe: str,
    items: Sequence[str],
    results: str | Path,
    seeds: Sequence[int] | None = None,
    cpus_per_run: int = 1,
) -> list[SweepRun]:
    """The runs of a sweep of ``recipe`` with ``items`` (overrides and grids), validated.

    ``seeds`` replaces each config's seed (``None`` keeps the recipe's). The device is
    not checked here (the driver may have no GPU); each worker checks it. Raises
    ``ValueError`` for an unknown recipe or key, bad values or grid syntax, a ``seed``
    override given together with ``seeds``, or two runs landing in the same directory.
    """
    overrides, grid = parse_grid(items)
    if seeds is not None and any(split_override(item)[0] == "seed" for item in items):
        raise ValueError("give the seeds either with --seeds or as a seed= override, not both")
    launch = [f"num_threads={cpus_per_run}", "logging.progress_bar=false",
              f"logging.root={results}"]  # fmt: skip
    configs = []
    for base in get_recipe(recipe).build():
        for combination in itertools.product(*grid.values()):
            chosen = [f"{key}={value}" for key, value in zip(grid, combination)]
            config = apply_overrides(base, [*overrides, *chosen, *launch])
            for seed in [config.seed] if seeds is None else seeds:
                configs.append(apply_overrides(config, [f"seed={seed}"]))
    distinguishing = _differing_keys(configs) | set(grid)
    runs = [_sweep_run(recipe, results, config, distinguishing) for config in configs]
    seen: set[Path] = set()
    for run in runs:
        if run.run_dir in seen:
            raise ValueError(
                f"two runs of {recipe!r} would share {run.run_dir}: the recipe lists its own "
                "seeds, so it takes no --seeds"
            )
        seen.add(run.run_dir)
    return runs


def _sweep_run(
    recipe: str, results: str | Path, config: TrainConfig, distinguishing: set[str]
) -> SweepRun:
    checked = copy_config(config)
    checked.device = "cpu"
    validate_config(checked)
    settings = flatten(config)
    named = [key for key in settings if key in distinguishing and key not in PATH_KEYS]
    variant = " ".join([run_label(config), *(f"{key}={_format_value(settings[key])}"
                                          for key in named)])  # fmt: skip
    run_dir = (
        Path(results)
        / recipe
        / variant_dirname(variant)
        / config.env.id.replace("/", "_")
        / f"seed{config.seed}"
    )
    return SweepRun(run_dir, variant, config.env.id, config.seed, config)


def check_existing(run: SweepRun) -> None:
    """``ValueError`` if ``run.run_dir`` already holds a run of a different config."""
    if config_file(run.run_dir) is None:
        return
    stored, asked = flatten(read_config(run.run_dir)), flatten(run.config)
    for key, value in stored.items():
        if key not in LAUNCH_KEYS and value != asked[key]:
            raise ValueError(
                f"{run.run_dir} holds a run with {key}={_format_value(value)}, "
                f"this sweep asks for {_format_value(asked[key])}; "
                "use another --results directory"
            )


def write_manifest(results: str | Path, recipe: str, runs: Sequence[SweepRun]) -> Path:
    """Record the sweep's runs in ``<results>/<recipe>/sweep.json`` (read by sweep-status)."""
    directory = Path(results) / recipe
    directory.mkdir(parents=True, exist_ok=True)
    entries = [
        {
            "run_dir": str(run.run_dir.relative_to(directory)),
            "variant": run.variant,
            "env_id": run.env_id,
            "seed": run.seed,
            "total_steps": run.config.total_steps,
        }
        for run in runs
    ]
    path = directory / MANIFEST_FILE
    path.write_text(json.dumps({"recipe": recipe, "runs": entries}, indent=2) + "\n")
    return path

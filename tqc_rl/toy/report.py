"""Table (CSV, JSON, text) and Figure 4-style bubble plot of a toy sweep."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path

from tqc_rl.toy.metrics import ConfigResult

COLUMNS = (
    "method",
    "parameter",
    "value",
    "n_nets",
    "n_atoms",
    "drop_per_net",
    "seeds",
    "robust_bias",
    "robust_variance",
    "mean_argmax_error",
)
METHOD_COLOURS = {"avg": "tab:blue", "min": "tab:orange", "tqc": "tab:green"}


def table_rows(results: Sequence[ConfigResult]) -> list[dict[str, object]]:
    """One row per configuration, keyed by :data:`COLUMNS`."""
    rows = []
    for result in results:
        config = result.config
        name, value = config.parameter
        rows.append(
            {
                "method": config.method,
                "parameter": name,
                "value": value,
                "n_nets": config.n_nets,
                "n_atoms": config.n_atoms,
                "drop_per_net": config.drop_per_net,
                "seeds": result.bias.shape[0],
                "robust_bias": result.robust_bias,
                "robust_variance": result.robust_variance,
                "mean_argmax_error": result.mean_argmax_error,
            }
        )
    return rows


def format_table(results: Sequence[ConfigResult]) -> str:
    """The table as aligned text (one header line, one line per configuration)."""
    lines = [
        f"{'method':<6} {'param':>6} {'seeds':>5} {'robust bias':>12} "
        f"{'robust var':>11} {'|a*-argmax|':>11}"
    ]
    for row in table_rows(results):
        lines.append(
            f"{row['method']:<6} {row['parameter'] + '=' + str(row['value']):>6} "
            f"{row['seeds']:>5} {row['robust_bias']:>12.3f} {row['robust_variance']:>11.3f} "
            f"{row['mean_argmax_error']:>11.4f}"
        )
    return "\n".join(lines)


def write_table(results: Sequence[ConfigResult], directory: Path, metadata: dict) -> list[Path]:
    """Write ``toy_table.csv`` and ``toy_results.json`` (rows, per-seed values, metadata)."""
    directory.mkdir(parents=True, exist_ok=True)
    rows = table_rows(results)
    csv_path = directory / "toy_table.csv"
    with csv_path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    per_seed = [
        {
            "bias": result.bias.tolist(),
            "variance": result.variance.tolist(),
            "argmax_error": result.argmax_error.tolist(),
        }
        for result in results
    ]
    json_path = directory / "toy_results.json"
    payload = {"metadata": metadata, "rows": rows, "per_seed": per_seed}
    json_path.write_text(json.dumps(payload, indent=2) + "\n")
    return [csv_path, json_path]


def plot_bubbles(results: Sequence[ConfigResult], path: Path, title: str = "") -> Path:
    """Figure 4: x = robust bias, y = robust variance, one bubble per configuration.

    Bubble diameter is inversely proportional to the mean ``|a* - argmax|`` (scaled so the
    most accurate configuration gets the largest bubble), one colour per method, each
    bubble labelled with its ``N`` or ``d``.
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    errors = [max(result.mean_argmax_error, 1e-6) for result in results]
    largest_diameter, smallest_error = 50.0, min(errors)
    figure, axes = plt.subplots(figsize=(8, 5.5))
    for method, colour in METHOD_COLOURS.items():
        chosen = [(r, e) for r, e in zip(results, errors, strict=True) if r.config.method == method]
        if not chosen:
            continue
        axes.scatter(
            [r.robust_bias for r, _ in chosen],
            [r.robust_variance for r, _ in chosen],
            s=[(largest_diameter * smallest_error / e) ** 2 for _, e in chosen],
            color=colour,
            alpha=0.45,
            edgecolors=colour,
            label=method.upper(),
        )
        for result, _ in chosen:
            name, value = result.config.parameter
            axes.annotate(
                f"{name}={value}",
                (result.robust_bias, result.robust_variance),
                fontsize=7,
                ha="center",
                va="center",
            )
    axes.axvline(0.0, color="grey", linewidth=0.8, linestyle="--")
    axes.set_xscale("symlog", linthresh=10.0)  # biases span from about -10 to thousands
    axes.set_yscale("log")
    axes.set_xlabel("robust mean over seeds of E_a[Delta(a)]  (bias; symlog, linear in +-10)")
    axes.set_ylabel("robust mean over seeds of Var_a[Delta(a)]  (variance)")
    axes.set_title(title)
    legend = axes.legend(loc="best", markerscale=0.3)
    for handle in legend.legend_handles:
        handle.set_sizes([60])
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=130)
    plt.close(figure)
    return path

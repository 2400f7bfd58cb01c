"""Appendix D.2, Figure 11: TQC with M atoms per critic, N = 5, and
d = round(d_Table6 * M / 25), which keeps each environment's proportion of dropped atoms.

20 runs (run label x environment), 112M environment steps per seed, run one after the other.
M in {10, 25, 50, 100} and the five environments are our choice. See docs/studies.md.

Run it like every recipe (docs/studies.md), e.g. ``tqc-rl sweep appendix_d2 --seeds 0-9``.
"""

from tqc_rl.recipes._paper import run_recipe
from tqc_rl.recipes._studies import STUDY_ENVIRONMENTS, paper_run, runs_text, value_set

from tqc_rl.train.config import TrainConfig

TABLE_5_ATOMS = 25  # M of Table 5
ATOMS = (10, 25, 50, 100)  # ours; d = round(d_Table6 * M / 25) (Figure 11)
REPRODUCES = "TQC paper, Appendix D.2, Figure 11: " + runs_text(
    f"TQC with M in {value_set(ATOMS)}, N=5, d=round(d_Table6 * M / 25)", len(ATOMS)
)


def scaled_drop(table_6_drop: int, n_quantiles: int) -> int:
    """``d`` for ``M`` atoms keeping Table 6's proportion ``d / 25``: ``round(d * M / 25)``."""
    return round(table_6_drop * n_quantiles / TABLE_5_ATOMS)


def build() -> list[TrainConfig]:
    runs = []
    for environment in STUDY_ENVIRONMENTS:
        for n_quantiles in ATOMS:
            config = paper_run("appendix_d2", environment, f"M={n_quantiles}")
            config.networks.n_quantiles = n_quantiles
            loss = config.loss
            loss.top_quantiles_to_drop_per_net = scaled_drop(
                loss.top_quantiles_to_drop_per_net, n_quantiles
            )
            runs.append(config)
    return runs


if __name__ == "__main__":
    run_recipe(__file__)

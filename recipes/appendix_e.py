"""Appendix E, Figure 13: TD3 with the Quantile, Big, Truncated and Pooled switches,
d in {0, 2}, N = 5 and M = 25 for the quantile variants (TD3, BTD3: N = 2).

50 runs (run label x environment), 280M environment steps per seed, run one after the other.
BTD3 and the five environments are our choice; with d = 0 the P switch changes nothing, so
QTPTD3 and QBTPTD3 run only with d = 2. See docs/studies.md.

Run it like every recipe (docs/studies.md), e.g. ``tqc-rl sweep appendix_e --seeds 0-9``.
"""

from tqc_rl.recipes._paper import run_recipe
from tqc_rl.recipes._studies import STUDY_ENVIRONMENTS, runs_text, variant_run

from tqc_rl.train.config import TrainConfig
from tqc_rl.variants import parse_variant

# Figure 13: TD3 with Q, B, T and P, d in {0, 2}. BTD3 is ours (the B switch alone). With
# d = 0 the P switch changes nothing (nothing is dropped, see docs/variants.md), so only
# the T variants without P run at d = 0. (name, d): d None for the variants without T.
RUNS: tuple[tuple[str, int | None], ...] = (
    ("TD3", None),
    ("BTD3", None),
    ("QTD3", None),
    ("QBTD3", None),
    ("QTTD3", 0),
    ("QTTD3", 2),
    ("QBTTD3", 0),
    ("QBTTD3", 2),
    ("QTPTD3", 2),
    ("QBTPTD3", 2),
)
QUANTILE_CRITICS, SCALAR_CRITICS = 5, 2  # N of the Q variants and of TD3, BTD3
REPRODUCES = "TQC paper, Appendix E, Figure 13: " + runs_text(
    "TD3 with Q/B/T/P, d in {0, 2}, N=5 (TD3, BTD3: 2), M=25", len(RUNS)
)


def build() -> list[TrainConfig]:
    return [
        variant_run(
            "appendix_e",
            environment,
            name if drop is None else f"{name} d={drop}",
            name,
            n_critics=QUANTILE_CRITICS if parse_variant(name).quantile else SCALAR_CRITICS,
            drop=drop,
        )
        for environment in STUDY_ENVIRONMENTS
        for name, drop in RUNS
    ]


if __name__ == "__main__":
    run_recipe(__file__)

"""Appendix F.2, Figures 16 (k-SAC: SAC, BSAC) and 17 (kQ-SAC: QSAC, QBSAC): the target
k min(Q1, Q2) + (1 - k) max(Q1, Q2), N = 2 critics.

100 runs (run label x environment), 560M environment steps per seed, run one after the
other. k in {0, 0.25, 0.5, 0.75, 1} and the five environments are our choice. See
docs/studies.md.

Run it like every recipe (docs/studies.md), e.g. ``tqc-rl sweep appendix_f2 --seeds 0-9``.
"""

from tqc_rl.recipes._paper import run_recipe
from tqc_rl.recipes._studies import STUDY_ENVIRONMENTS, runs_text, value_set, variant_run

from tqc_rl.train.config import TrainConfig

VARIANTS = ("SAC", "BSAC", "QSAC", "QBSAC")
KS = (0.0, 0.25, 0.5, 0.75, 1.0)  # ours: k in [0, 1] (Figures 16, 17)
CRITICS = 2
REPRODUCES = "TQC paper, Appendix F.2, Figures 16-17: " + runs_text(
    f"k-SAC, kQ-SAC (SAC, BSAC, QSAC, QBSAC) with k in {value_set(KS)}", len(VARIANTS) * len(KS)
)


def build() -> list[TrainConfig]:
    return [
        variant_run("appendix_f2", environment, f"{name} k={k:g}", name, n_critics=CRITICS, k=k)
        for environment in STUDY_ENVIRONMENTS
        for name in VARIANTS
        for k in KS
    ]


if __name__ == "__main__":
    run_recipe(__file__)

"""Appendix F.1, Figures 14 (SAC, 2x256) and 15 (BSAC, 3x512): N critics under the min.

40 runs (run label x environment), 224M environment steps per seed, run one after the other.
N in {2, 3, 4, 6} and the five environments are our choice. See docs/studies.md.

Run it like every recipe (docs/studies.md), e.g. ``tqc-rl sweep appendix_f1 --seeds 0-9``.
"""

from tqc_rl.recipes._paper import run_recipe
from tqc_rl.recipes._studies import runs_by_critics, runs_text, value_set

from tqc_rl.train.config import TrainConfig

VARIANTS = ("SAC", "BSAC")
CRITICS = (2, 3, 4, 6)  # ours: N under the min (Figures 14, 15)
REPRODUCES = "TQC paper, Appendix F.1, Figures 14-15: " + runs_text(
    f"SAC, BSAC with N in {value_set(CRITICS)} under the min", len(VARIANTS) * len(CRITICS)
)


def build() -> list[TrainConfig]:
    return runs_by_critics("appendix_f1", VARIANTS, CRITICS)


if __name__ == "__main__":
    run_recipe(__file__)

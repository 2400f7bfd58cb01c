"""Appendix F.3, Figure 18: TQC-small (2x256 critics) and TQC (3x512), N in {2, 5},
d from Table 6.

20 runs (run label x environment), 112M environment steps per seed, run one after the other.
The five environments are our choice. See docs/studies.md.

Run it like every recipe (docs/studies.md), e.g. ``tqc-rl sweep appendix_f3 --seeds 0-9``.
"""

from tqc_rl.recipes._paper import run_recipe
from tqc_rl.recipes._studies import runs_by_critics, runs_text

from tqc_rl.train.config import TrainConfig

VARIANTS = ("TQC-small", "TQC")
CRITICS = (2, 5)  # Figure 18
REPRODUCES = "TQC paper, Appendix F.3, Figure 18: " + runs_text(
    "TQC-small (2x256) and TQC (3x512) with N in {2, 5}", len(VARIANTS) * len(CRITICS)
)


def build() -> list[TrainConfig]:
    return runs_by_critics("appendix_f3", VARIANTS, CRITICS)


if __name__ == "__main__":
    run_recipe(__file__)

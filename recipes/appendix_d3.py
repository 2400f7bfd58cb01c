"""Appendix D.3, Figure 12: TQC with d dropped atoms per critic, N = 5, M = 25, on
Hopper, HalfCheetah and HalfCheetah* (10 000 uniformly random initial steps).

18 runs (run label x environment), 78M environment steps per seed, run one after the other.
d in {0, 1, 2, 3, 5, 7} is our choice. See docs/studies.md.

Run it like every recipe (docs/studies.md), e.g. ``tqc-rl sweep appendix_d3 --seeds 0-9``.
"""

from tqc_rl.recipes._paper import run_recipe
from tqc_rl.recipes._studies import paper_run, value_set

from tqc_rl.train.config import TrainConfig

DROPS = (0, 1, 2, 3, 5, 7)  # ours; N = 5, M = 25 (Figure 12)
ENVIRONMENTS = ("hopper", "halfcheetah")
STARRED_RANDOM_STEPS = 10_000  # HalfCheetah*: softlearning issue 75's initial exploration
REPRODUCES = (
    f"TQC paper, Appendix D.3, Figure 12: TQC with d in {value_set(DROPS)}, N=5, M=25 on "
    f"Hopper, HalfCheetah and HalfCheetah* ({STARRED_RANDOM_STEPS} random steps); "
    f"{len(DROPS)} runs x 3 panels"
)


def build() -> list[TrainConfig]:
    panels = [(environment, 0) for environment in ENVIRONMENTS]
    panels.append(("halfcheetah", STARRED_RANDOM_STEPS))
    runs = []
    for environment, random_steps in panels:
        for drop in DROPS:
            config = paper_run("appendix_d3", environment, f"d={drop}")
            config.loss.top_quantiles_to_drop_per_net = drop
            config.random_steps = random_steps
            runs.append(config)
    return runs


if __name__ == "__main__":
    run_recipe(__file__)

"""Appendix D.1, Figure 10: TQC with N critics, M = 25 atoms, d = 2 per critic.

25 runs (run label x environment), 140M environment steps per seed, run one after the other.
N in {1, 2, 3, 5, 10} and the five environments are our choice. See docs/studies.md.

Run it like every recipe (docs/studies.md), e.g. ``tqc-rl sweep appendix_d1 --seeds 0-9``.
"""

from tqc_rl.recipes._paper import run_recipe
from tqc_rl.recipes._studies import STUDY_ENVIRONMENTS, paper_run, runs_text, value_set

from tqc_rl.train.config import TrainConfig

CRITICS = (1, 2, 3, 5, 10)  # ours; M = 25, d = 2 (Figure 10)
DROP_PER_NET = 2
REPRODUCES = "TQC paper, Appendix D.1, Figure 10: " + runs_text(
    f"TQC with N in {value_set(CRITICS)}, M=25, d={DROP_PER_NET}", len(CRITICS)
)


def build() -> list[TrainConfig]:
    return [run(environment, n) for environment in STUDY_ENVIRONMENTS for n in CRITICS]


def run(environment: str, n_critics: int) -> TrainConfig:
    """TQC on ``environment`` with ``n_critics`` critics and ``d = 2``."""
    config = paper_run("appendix_d1", environment, f"N={n_critics}")
    config.networks.n_critics = n_critics
    config.loss.top_quantiles_to_drop_per_net = DROP_PER_NET
    return config


if __name__ == "__main__":
    run_recipe(__file__)

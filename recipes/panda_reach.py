"""TQC + HER on PandaReach-v3: rl-baselines3-zoo's tuned settings (recipes/_goals.py)."""

from tqc_rl.recipes._goals import reach_config
from tqc_rl.recipes._paper import run_recipe

from tqc_rl.train.config import TrainConfig

REPRODUCES = (
    "rl-baselines3-zoo TQC + HER: PandaReach-v3 (panda-gym), 20k steps (zoo: -1.77 +- 0.86)"
)


def build() -> list[TrainConfig]:
    return [reach_config("panda_reach", "PandaReach-v3")]


# python recipes/panda_reach.py [key=value ...] is tqc-rl train panda_reach [...]
if __name__ == "__main__":
    run_recipe(__file__)

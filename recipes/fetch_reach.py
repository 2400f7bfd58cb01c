"""TQC + HER on FetchReach-v4: rl-baselines3-zoo's tuned settings (recipes/_goals.py)."""

from tqc_rl.recipes._goals import reach_config
from tqc_rl.recipes._paper import run_recipe

from tqc_rl.train.config import TrainConfig

REPRODUCES = "rl-zoo TQC + HER: FetchReach-v4 (Gymnasium-Robotics), 20k steps (zoo: -1.66 +- 0.87)"


def build() -> list[TrainConfig]:
    return [reach_config("fetch_reach", "FetchReach-v4")]


# python recipes/fetch_reach.py [key=value ...] is tqc-rl train fetch_reach [...]
if __name__ == "__main__":
    run_recipe(__file__)

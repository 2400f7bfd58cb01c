"""TQC + HER on FetchPush-v4: rl-baselines3-zoo's tuned settings (recipes/_goals.py)."""

from tqc_rl.recipes._goals import push_config
from tqc_rl.recipes._paper import run_recipe

from tqc_rl.train.config import TrainConfig

REPRODUCES = (
    "rl-baselines3-zoo TQC + HER: FetchPush-v4 (Gymnasium-Robotics), 1e6 steps, batch 2048, 3x512"
)


def build() -> list[TrainConfig]:
    return [push_config("fetch_push", "FetchPush-v4")]


# python recipes/fetch_push.py [key=value ...] is tqc-rl train fetch_push [...]
if __name__ == "__main__":
    run_recipe(__file__)

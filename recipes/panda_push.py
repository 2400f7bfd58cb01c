"""TQC + HER on PandaPush-v3: rl-baselines3-zoo's tuned settings (recipes/_goals.py)."""

from tqc_rl.recipes._goals import push_config
from tqc_rl.recipes._paper import run_recipe

from tqc_rl.train.config import TrainConfig

REPRODUCES = "rl-zoo TQC + HER: PandaPush-v3 (panda-gym), 1e6 steps, batch 2048, 3x512"


def build() -> list[TrainConfig]:
    return [push_config("panda_push", "PandaPush-v3")]


# python recipes/panda_push.py [key=value ...] is tqc-rl train panda_push [...]
if __name__ == "__main__":
    run_recipe(__file__)

"""Sample-efficient TQC on Walker2d-v5: DroQ's critics, UTD 10, 100k steps (recipes/_fast.py)."""

from tqc_rl.recipes._fast import fast_config, fast_description
from tqc_rl.recipes._paper import run_recipe

from tqc_rl.train.config import TrainConfig

REPRODUCES = fast_description("Walker2d-v5", 2)


def build() -> list[TrainConfig]:
    return [fast_config("walker2d_fast", "Walker2d-v5", 2)]


# python recipes/walker2d_fast.py [key=value ...] is tqc-rl train walker2d_fast [...]
if __name__ == "__main__":
    run_recipe(__file__)

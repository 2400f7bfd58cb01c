"""Sample-efficient TQC on HalfCheetah-v5: DroQ's critics, UTD 10, 100k steps (recipes/_fast.py)."""

from tqc_rl.recipes._fast import fast_config, fast_description
from tqc_rl.recipes._paper import run_recipe

from tqc_rl.train.config import TrainConfig

REPRODUCES = fast_description("HalfCheetah-v5", 0)


def build() -> list[TrainConfig]:
    return [fast_config("halfcheetah_fast", "HalfCheetah-v5", 0)]


# python recipes/halfcheetah_fast.py [key=value ...] is tqc-rl train halfcheetah_fast [...]
if __name__ == "__main__":
    run_recipe(__file__)

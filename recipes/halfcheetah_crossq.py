"""CrossQ-style TQC on HalfCheetah-v5: batch-renormalised critics, no target critics, UTD 1, 100k
steps (recipes/_fast.py)."""

from tqc_rl.recipes._fast import crossq_config, crossq_description
from tqc_rl.recipes._paper import run_recipe

from tqc_rl.train.config import TrainConfig

REPRODUCES = crossq_description("HalfCheetah-v5", 0)


def build() -> list[TrainConfig]:
    return [crossq_config("halfcheetah_crossq", "HalfCheetah-v5", 0)]


# python recipes/halfcheetah_crossq.py [key=value ...] is tqc-rl train halfcheetah_crossq [...]
if __name__ == "__main__":
    run_recipe(__file__)

"""CrossQ-style TQC on Hopper-v5: batch-renormalised critics, no target critics, UTD 1, 100k
steps (recipes/_fast.py)."""

from tqc_rl.recipes._fast import crossq_config, crossq_description
from tqc_rl.recipes._paper import run_recipe

from tqc_rl.train.config import TrainConfig

REPRODUCES = crossq_description("Hopper-v5", 5)


def build() -> list[TrainConfig]:
    return [crossq_config("hopper_crossq", "Hopper-v5", 5)]


# python recipes/hopper_crossq.py [key=value ...] is tqc-rl train hopper_crossq [...]
if __name__ == "__main__":
    run_recipe(__file__)

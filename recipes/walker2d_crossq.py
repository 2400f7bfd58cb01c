"""CrossQ-style TQC on Walker2d-v5: batch-renormalised critics, no target critics, UTD 1, 100k
steps (recipes/_fast.py)."""

from tqc_rl.recipes._fast import crossq_config, crossq_description
from tqc_rl.recipes._paper import run_recipe

from tqc_rl.train.config import TrainConfig

REPRODUCES = crossq_description("Walker2d-v5", 2)


def build() -> list[TrainConfig]:
    return [crossq_config("walker2d_crossq", "Walker2d-v5", 2)]


# python recipes/walker2d_crossq.py [key=value ...] is tqc-rl train walker2d_crossq [...]
if __name__ == "__main__":
    run_recipe(__file__)

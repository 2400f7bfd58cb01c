"""TQC on HalfCheetah-v5: Table 5, Table 6's d and steps (v5 stands for v3: docs/training.md)."""

from tqc_rl.recipes._paper import paper_recipe, run_recipe

REPRODUCES, build = paper_recipe(
    "halfcheetah",
    "HalfCheetah-v5",
    drop_per_net=0,
    total_steps=5_000_000,
    score="HalfCheetah 18.0k",
)

# python recipes/halfcheetah.py [key=value ...] is tqc-rl train halfcheetah [...]
if __name__ == "__main__":
    run_recipe(__file__)

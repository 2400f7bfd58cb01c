"""TQC on Hopper-v5: Table 5, Table 6's d and steps (v5 stands for v3: docs/training.md)."""

from tqc_rl.recipes._paper import paper_recipe, run_recipe

REPRODUCES, build = paper_recipe(
    "hopper", "Hopper-v5", drop_per_net=5, total_steps=3_000_000, score="Hopper 3.7k"
)

# python recipes/hopper.py [key=value ...] is tqc-rl train hopper [...]
if __name__ == "__main__":
    run_recipe(__file__)

"""TQC on Humanoid-v5: Table 5, Table 6's d and steps (v5 stands for v3: docs/training.md)."""

from tqc_rl.recipes._paper import paper_recipe, run_recipe

REPRODUCES, build = paper_recipe(
    "humanoid", "Humanoid-v5", drop_per_net=2, total_steps=10_000_000, score="Humanoid 9.5k"
)

# python recipes/humanoid.py [key=value ...] is tqc-rl train humanoid [...]
if __name__ == "__main__":
    run_recipe(__file__)

"""TQC on Walker2d-v5: Table 5, Table 6's d and steps (v5 stands for v3: docs/training.md)."""

from tqc_rl.recipes._paper import paper_recipe, run_recipe

REPRODUCES, build = paper_recipe(
    "walker2d", "Walker2d-v5", drop_per_net=2, total_steps=5_000_000, score="Walker2d 7.0k"
)

# python recipes/walker2d.py [key=value ...] is tqc-rl train walker2d [...]
if __name__ == "__main__":
    run_recipe(__file__)

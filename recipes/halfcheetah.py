"""TQC on HalfCheetah-v5 as in the paper, with Table 5 and its Table 6 row.

Gymnasium v5 stands in for the paper's v3 (which needs mujoco-py); see docs/training.md.

    python recipes/halfcheetah.py [key=value ...]
    tqc-rl train halfcheetah [key=value ...]        # the same run
"""

from tqc_rl.recipes._paper import paper_config, paper_description, run_recipe

ENV_ID, DROP_PER_NET, TOTAL_STEPS = "HalfCheetah-v5", 0, 5_000_000  # Table 6, on Gymnasium v5
REPRODUCES = paper_description(ENV_ID, DROP_PER_NET, TOTAL_STEPS, score="HalfCheetah 18.0k")


def build():
    return [paper_config("halfcheetah", ENV_ID, DROP_PER_NET, TOTAL_STEPS)]


if __name__ == "__main__":
    run_recipe(__file__)

"""TQC + HER on PointMaze_UMaze-v3 (gymnasium-robotics, sparse reward): settings of ours.

rl-baselines3-zoo has no TQC entry for the point mazes; these are the Reach settings of
recipes/_goals.py with the mazes' longer horizon in mind: gamma 0.99 (300-step episodes),
two critics of 256x256, batch 256, no observation normalisation, 100 000 steps.
"""

from tqc_rl.recipes._goals import goal_config
from tqc_rl.recipes._paper import run_recipe

from tqc_rl.train.config import TrainConfig

REPRODUCES = "TQC + HER: PointMaze_UMaze-v3 (gymnasium-robotics, sparse), 100k steps, our settings"


def build() -> list[TrainConfig]:
    return [
        goal_config(
            "point_maze",
            "PointMaze_UMaze-v3",
            total_steps=100_000,
            cells=(256, 256),
            n_critics=2,
            batch_size=256,
            random_steps=1000,
            tau=0.005,
            normalize=False,
            eval_interval=5000,
            gamma=0.99,
        )
    ]


# python recipes/point_maze.py [key=value ...] is tqc-rl train point_maze [...]
if __name__ == "__main__":
    run_recipe(__file__)

"""TQC + HER on PointMaze_UMaze-v3 (gymnasium-robotics, sparse reward): settings of ours.

rl-baselines3-zoo has no TQC entry for the point mazes: ``maze_config`` in
recipes/_goals.py holds ours (two 256x256 critics, gamma 0.99, 100 000 steps).
"""

from tqc_rl.recipes._goals import maze_config
from tqc_rl.recipes._paper import run_recipe

from tqc_rl.train.config import TrainConfig

REPRODUCES = "TQC + HER: PointMaze_UMaze-v3 (gymnasium-robotics, sparse), 100k steps, our settings"


def build() -> list[TrainConfig]:
    return [maze_config("point_maze", "PointMaze_UMaze-v3")]


# python recipes/point_maze.py [key=value ...] is tqc-rl train point_maze [...]
if __name__ == "__main__":
    run_recipe(__file__)

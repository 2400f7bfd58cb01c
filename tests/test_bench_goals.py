"""bench/goals.py: the sb3 side of the goal comparison through the real code path, and the
tqc_rl command it builds."""

import csv
import json

import numpy as np
import pytest

from bench.goals import (
    GoalSettings,
    main,
    make_sb3_env,
    make_sb3_goal,
    read_goal_evaluations,
    tqc_rl_command,
)

pytest.importorskip("panda_gym")
ARGS = [
    "--tasks=PandaReach-v3",
    "--seeds=0",
    "--libs=sb3",
    "--steps=200",
    "--learning-starts=100",
    "--eval-interval=100",
    "--eval-episodes=2",
    "--workers=1",
]


def read_csv(path):
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


def test_sb3_runs_write_the_evaluation_format_then_finished_runs_are_skipped(tmp_path, capsys):
    out = tmp_path / "goals"
    args = [*ARGS, f"--out={out}"]
    assert main(args) == 0
    run_dir = out / "sb3" / "PandaReach-v3" / "seed0"
    rows = np.loadtxt(run_dir / "evaluations.csv", delimiter=",", ndmin=2)
    assert rows.shape == (2, 4) and list(rows[:, 0]) == [100, 200]  # step,mean,std,success
    assert set(rows[:, 3]) <= {0.0, 0.5, 1.0}  # the share of 2 episodes that succeeded
    assert ((-50 <= rows[:, 1]) & (rows[:, 1] <= 0)).all()  # sparse rewards, 50-step limit

    merged = read_csv(out / "evaluations.csv")
    assert list(merged[0]) == [
        "lib", "task", "seed", "step", "return_mean", "return_std", "success_rate",
    ]  # fmt: skip
    assert [float(row["success_rate"]) for row in merged] == list(rows[:, 3])
    (summary,) = read_csv(out / "summary.csv")
    assert summary["status"] == "finished" and summary["env_steps"] == "200"
    assert float(summary["final_success"]) == pytest.approx(rows[:, 3].mean())
    assert float(summary["final_return"]) == pytest.approx(rows[:, 1].mean())
    assert float(summary["env_steps_per_cpu_s"]) > 0 and float(summary["cpu_time_s"]) > 0
    assert json.loads((run_dir / "summary.json").read_text())["lib"] == "sb3"
    assert (out / "goals_PandaReach-v3.png").stat().st_size > 0
    capsys.readouterr()

    assert main(args) == 0  # finished: nothing is launched
    printed = capsys.readouterr().out
    assert "skip sb3 PandaReach-v3 seed0: finished" in printed and "start " not in printed
    assert main([*args, "--steps=300", "--eval-episodes=3"]) == 1  # refused, not mixed
    assert "was started with eval_episodes=2" in capsys.readouterr().out


def test_sb3_gets_the_zoo_settings_of_the_task():
    from stable_baselines3 import HerReplayBuffer
    from stable_baselines3.common.vec_env import VecNormalize

    from tqc_rl.goals import register_goal_envs

    register_goal_envs()
    env = make_sb3_env("PandaReach-v3")
    assert isinstance(env, VecNormalize) and env.norm_obs and env.norm_reward
    assert env.gamma == 0.95  # the zoo passes the entry's gamma to VecNormalize
    model = make_sb3_goal("PandaReach-v3", 0, GoalSettings(steps=20_000), env)
    assert isinstance(model.replay_buffer, HerReplayBuffer)
    assert model.replay_buffer.n_sampled_goal == 4
    assert (model.batch_size, model.gamma, model.learning_rate) == (256, 0.95, 1e-3)
    assert (model.learning_starts, model.buffer_size, model.tau) == (1000, 20_000, 0.005)
    assert model.critic.n_critics == 1 and model.actor.net_arch == [64, 64]
    assert model.ent_coef == "auto" and model.top_quantiles_to_drop_per_net == 2
    smaller = GoalSettings(steps=20_000, cells=(32, 32), batch_size=64)
    model = make_sb3_goal("PandaReach-v3", 0, smaller, env)
    assert model.actor.net_arch == [32, 32] and model.batch_size == 64
    assert model.critic.n_critics == 1  # the rest of the zoo entry stays


def test_the_tqc_rl_command_starts_or_resumes_the_recipe(tmp_path):
    settings = GoalSettings(eval_interval=500, eval_episodes=4, learning_starts=50, steps=900)
    command = tqc_rl_command(tmp_path, "FetchReach-v4", 3, settings)
    assert command[-15:-11] == ["-m", "tqc_rl.cli", "train", "fetch_reach"]
    assert {"seed=3", "total_steps=900", "eval.interval=500", "eval.episodes=4",
            "random_steps=50", f"logging.root={tmp_path / 'train'}"} <= set(command)  # fmt: skip
    assert not any("cells" in item or "batch_size" in item for item in command)  # the recipe's
    smaller = GoalSettings(cells=(32, 32), batch_size=64)
    assert {
        "networks.actor_cells=32,32",
        "networks.critic_cells=32,32",
        "replay.batch_size=64",
    } <= set(tqc_rl_command(tmp_path, "FetchReach-v4", 3, smaller))
    previous = tmp_path / "train" / "fetch_reach" / "20260101-000000-seed3"
    (previous / "checkpoints").mkdir(parents=True)
    (previous / "config.yaml").write_text("{}")
    assert "--resume" not in tqc_rl_command(tmp_path, "FetchReach-v4", 3, settings)
    (previous / "checkpoints" / "checkpoint.pt").write_bytes(b"")
    resumed = tqc_rl_command(tmp_path, "FetchReach-v4", 3, settings)
    assert resumed[-4:] == ["--resume", str(previous), "total_steps=900",
                            "logging.progress_bar=false"]  # fmt: skip


def test_evaluations_without_a_success_column_read_as_nan(tmp_path):
    (tmp_path / "evaluations.csv").write_text("100,-3.0,1.0\n200,-2.0,0.5\n")
    evaluations = read_goal_evaluations(tmp_path)
    assert evaluations.shape == (2, 4) and np.isnan(evaluations[:, 3]).all()

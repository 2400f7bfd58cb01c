"""bench/learning.py: a tiny plan through the real code path (subprocesses, 2 workers).

Both libraries run Hopper-v5 for 600 steps with small networks; a first invocation dies
after step 450 (past the checkpoint at 300), the second resumes both and finishes, the
third skips them.
"""

import csv
import json

import pytest
from helpers import assert_refused

from bench.learning import main
from bench.learning_runs import Settings
from bench.learning_sb3 import make_sb3, make_sb3_crossq
from bench.learning_tqc_rl import tqc_rl_config

ARGS = [
    "--tasks=Hopper-v5",
    "--seeds=0",
    "--libs=tqc_rl,sb3",
    "--steps=600",
    "--random-steps=200",
    "--eval-interval=150",
    "--eval-episodes=1",
    "--cells=32,32",
    "--n-critics=2",
    "--checkpoint-interval=300",
    "--no-compile",
    "--workers=2",
]
LIBS = ("tqc_rl", "sb3")


def read_csv(path):
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


def steps_of(rows, lib):
    return [int(row["step"]) for row in rows if row["lib"] == lib]


def test_interrupted_runs_resume_then_finished_runs_are_skipped(tmp_path, capsys):
    out = tmp_path / "runs"
    args = [*ARGS, f"--out={out}"]
    runs = {lib: out / lib / "Hopper-v5" / "seed0" for lib in LIBS}

    assert main([*args, "--crash-after=450"]) == 1  # both runs die after env step 450
    for run_dir in runs.values():
        assert "crash after env step 450" in (run_dir / "log.txt").read_text()
        assert not (run_dir / "summary.json").exists()
    assert (runs["sb3"] / "checkpoints" / "step300" / "state.json").is_file()
    assert (runs["tqc_rl"] / "checkpoints" / "checkpoint.pt").is_file()

    assert main([*args, "--plot-only"]) == 0  # partial runs are reported as such
    partial = read_csv(out / "summary.csv")
    assert {row["lib"]: row["status"] for row in partial} == {"tqc_rl": "partial", "sb3": "partial"}
    assert {row["lib"]: row["last_step"] for row in partial}["sb3"] == "450"
    assert "0/1 done" in capsys.readouterr().out

    assert main(args) == 0  # resumes both from their checkpoint at step 300
    assert "resumed from" in (runs["sb3"] / "log.txt").read_text()
    evaluations = read_csv(out / "evaluations.csv")
    assert list(evaluations[0]) == ["lib", "task", "seed", "step", "return_mean", "return_std"]
    for lib in LIBS:
        assert steps_of(evaluations, lib) == [150, 300, 450, 600]  # nothing duplicated
    summaries = {row["lib"]: row for row in read_csv(out / "summary.csv")}
    assert list(summaries["sb3"]) == [
        "lib", "task", "seed", "status", "last_step", "evaluations", "final_score",
        "env_steps", "gradient_updates", "wall_time_s", "eval_time_s", "cpu_time_s",
        "env_steps_per_s", "env_steps_per_s_excl_eval", "env_steps_per_cpu_s",
        "updates_per_cpu_s",
    ]  # fmt: skip
    for lib, row in summaries.items():
        assert row["status"] == "finished" and row["env_steps"] == "600"
        # from env step 256 (the batch) on; sb3 also updates after storing step 600
        assert row["gradient_updates"] == {"tqc_rl": "344", "sb3": "345"}[lib]
        assert float(row["env_steps_per_s"]) > 0 and float(row["env_steps_per_cpu_s"]) > 0
        means = [float(r["return_mean"]) for r in evaluations if r["lib"] == lib]
        assert float(row["final_score"]) == pytest.approx(sum(means) / len(means))
        summary = json.loads((runs[lib] / "summary.json").read_text())
        assert summary["lib"] == lib and summary["evaluations"] == 4
        assert 0 < summary["eval_time_s"] < summary["wall_time_s"]
    assert (out / "learning_Hopper-v5.png").stat().st_size > 0
    capsys.readouterr()

    stamps = {lib: (run_dir / "summary.json").stat().st_mtime_ns for lib, run_dir in runs.items()}
    assert main(args) == 0  # finished: nothing is launched or rewritten
    printed = capsys.readouterr().out
    assert "skip tqc_rl Hopper-v5 seed0: finished" in printed
    assert "skip sb3 Hopper-v5 seed0: finished" in printed
    assert "start " not in printed
    assert stamps == {lib: (d / "summary.json").stat().st_mtime_ns for lib, d in runs.items()}

    # the same runs with other settings are refused, not mixed
    assert main([*args, "--steps=900", "--cells=64,64"]) == 1
    assert "was started with cells=[32, 32]" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--tasks=Pendulum-v1"], "unknown task Pendulum-v1"),
        (["--libs=tqc_rl,sb2"], "unknown lib sb2"),
        (["--seeds=2-1"], "empty or negative"),
        (["--cells=256,x"], "expected widths"),
        (["--steps=0"], "must be >= 1"),
        (["--random-steps=-1"], "--random-steps must be >= 0"),
        (["--libs=tqc_rl_fast", "--tasks=Ant-v5"], "tqc_rl_fast has no recipe for Ant-v5"),
    ],
)
def test_bad_arguments_give_one_line_and_exit_code_2(argv, message, capsys):
    assert_refused(main, argv, message, capsys)


def test_both_libraries_get_the_same_settings():
    settings = Settings(steps=20_000, n_critics=3, cells=(64, 64))
    config = tqc_rl_config("tqc_rl_bf16", "Walker2d-v5", 4, settings)
    assert config.env.id == "Walker2d-v5" and config.seed == 4
    assert config.loss.top_quantiles_to_drop_per_net == 2  # Table 6
    assert config.networks.critic_hidden_dtype == "bfloat16"
    assert config.networks.actor_cells == config.networks.critic_cells == (64, 64)
    assert (config.networks.n_critics, config.networks.n_quantiles) == (3, 25)
    assert config.learning_starts == settings.learning_starts == 10_000
    assert config.replay.capacity == 20_000 and config.eval.final_window == 5
    four_envs = tqc_rl_config("tqc_rl_e4", "Walker2d-v5", 4, settings)
    assert four_envs.env.num_envs == 4 and four_envs.networks.critic_hidden_dtype == "float32"

    import gymnasium

    model = make_sb3("Hopper-v5", 4, settings, gymnasium.make("Hopper-v5"))
    assert model.top_quantiles_to_drop_per_net == 5  # Table 6
    assert model.learning_starts + 1 == config.learning_starts  # sb3 trains when > it
    assert model.random_steps == config.random_steps == 10_000
    assert model.batch_size == config.replay.batch_size == 256
    assert model.buffer_size == 20_000 and model.train_freq.frequency == model.gradient_steps == 1
    assert model.log_ent_coef.exp().item() == pytest.approx(config.loss.alpha_init)
    assert model.target_entropy == -3
    assert (model.critic.n_critics, model.critic.n_quantiles) == (3, 25)
    assert model.actor.net_arch == [64, 64]
    assert (model.tau, model.gamma) == (config.optim.tau, config.loss.gamma)
    assert model.learning_rate == config.optim.actor_lr == config.optim.alpha_lr


def test_crossq_runs_resume_with_their_own_algorithm(tmp_path):
    """sb3-contrib's CrossQ at its defaults, killed after its checkpoint, resumes as CrossQ;
    the CrossQ-style recipe runs beside it (its 5000 random steps: no update in 400)."""
    out = tmp_path / "runs"
    args = ["--tasks=Hopper-v5", "--seeds=0", "--libs=sb3_crossq_256,tqc_rl_crossq", "--steps=400",
            "--eval-interval=100", "--eval-episodes=1", "--checkpoint-interval=200",
            "--workers=2", f"--out={out}"]  # fmt: skip
    assert main([*args, "--crash-after=300"]) == 1
    assert main(args) == 0
    sb3_dir = out / "sb3_crossq_256" / "Hopper-v5" / "seed0"
    assert "resumed from" in (sb3_dir / "log.txt").read_text()
    summaries = {row["lib"]: row for row in read_csv(out / "summary.csv")}
    assert summaries["sb3_crossq_256"]["gradient_updates"] == "300"  # from env step 101 on
    assert summaries["tqc_rl_crossq"]["gradient_updates"] == "0"
    evaluations = read_csv(out / "evaluations.csv")
    for lib in summaries:
        assert steps_of(evaluations, lib) == [100, 200, 300, 400]


def test_the_sample_efficient_runs_keep_their_recipe():
    settings = Settings(steps=30_000, eval_interval=500, eval_episodes=3, cells=(64, 64))
    config = tqc_rl_config("tqc_rl_crossq", "Walker2d-v5", 2, settings)
    assert (config.recipe, config.seed, config.total_steps) == ("walker2d_crossq", 2, 30_000)
    assert config.networks.critic_cells == (1024, 1024) and config.loss.crossq
    assert config.random_steps == 5000 and config.replay.capacity == 30_000
    assert (config.eval.interval, config.eval.episodes) == (500, 3)
    fast = tqc_rl_config("tqc_rl_fast", "Hopper-v5", 2, settings)
    assert fast.recipe == "hopper_fast" and fast.optim.utd == 10

    import gymnasium

    env = gymnasium.make("Hopper-v5")
    model = make_sb3_crossq("sb3_crossq", 2, settings, env)
    assert type(model).__name__ == "CrossQ" and model.buffer_size == 30_000
    assert (model.learning_starts, model.policy_delay, model.batch_size) == (100, 3, 256)
    assert model.policy.net_arch == {"pi": [256, 256], "qf": [1024, 1024]}
    narrow = make_sb3_crossq("sb3_crossq_256", 2, settings, env)
    assert narrow.policy.net_arch == {"pi": [256, 256], "qf": [256, 256]}
    assert narrow.learning_starts == model.learning_starts and narrow.seed == 2

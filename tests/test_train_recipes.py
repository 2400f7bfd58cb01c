"""Every single-run recipe smoke-runs through the CLI (the studies: tests/test_studies.py);
recipe files run like the CLI; plot and eval."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from helpers import tiny_run

from tqc_rl.cli import main
from tqc_rl.train.checkpoint import load_checkpoint
from tqc_rl.train.recipes import RECIPES
from tqc_rl.train.rundir import CHECKPOINT_FILE, CONFIG_FILE, EVALUATIONS_FILE, SUMMARY_FILE

RECIPES_DIR = Path(__file__).resolve().parents[1] / "recipes"
SINGLE_RUN_RECIPES = [name for name, recipe in RECIPES.items() if len(recipe.build()) == 1]
SMOKE = tiny_run({"random_steps": 0})  # the goal and fast recipes start with random steps


@pytest.fixture(scope="module")
def smoke_runs(tmp_path_factory) -> dict[str, Path]:
    """One tiny run of every single-run recipe through ``tqc-rl train``."""
    root = tmp_path_factory.mktemp("runs")
    runs = {}
    for name in SINGLE_RUN_RECIPES:
        assert main(["train", name, *SMOKE, f"logging.root={root}"]) == 0
        (runs[name],) = (root / name).iterdir()
    return runs


@pytest.mark.parametrize("name", SINGLE_RUN_RECIPES)
def test_recipe_smoke_run(name: str, smoke_runs: dict[str, Path]) -> None:
    run_dir = smoke_runs[name]
    assert re.fullmatch(r"\d{8}-\d{6}-seed0", run_dir.name)
    recipe_config = RECIPES[name].build()[0]
    summary = json.loads((run_dir / SUMMARY_FILE).read_text())
    assert summary["env_id"] == recipe_config.env.id and summary["env_steps"] == 100
    evaluations = (run_dir / EVALUATIONS_FILE).read_text().splitlines()
    assert [line.split(",")[0] for line in evaluations] == ["50", "100"]
    means = [float(line.split(",")[1]) for line in evaluations]
    assert summary["final_score"] == pytest.approx(sum(means) / 2)
    assert summary["config"]["networks"]["n_critics"] == recipe_config.networks.n_critics
    saved = summary["config"]  # the recipe with SMOKE's overrides
    first_update = max(saved["random_steps"], saved["replay"]["batch_size"])
    assert summary["gradient_updates"] == max(0, 100 - first_update) * saved["optim"]["utd"]
    assert load_checkpoint(run_dir / CHECKPOINT_FILE)["step"] == 100
    scalars = run_dir / "metrics" / "scalars"
    for metric in ("train/loss_qvalue", "train/alpha", "train/dropped_atoms_sorted",
                   "eval/return_mean", "time/updates_per_s"):  # fmt: skip
        path = scalars / f"{metric}.csv"  # one critic: one value; N critics: one file each
        lines = (path if path.exists() else scalars / metric / "0.csv").read_text().splitlines()
        assert lines and all(len(line.split(",")) == 2 for line in lines)


def test_recipes_are_the_modules_of_the_recipes_folder() -> None:
    files = {path.stem for path in RECIPES_DIR.glob("*.py") if not path.stem.startswith("_")}
    assert set(RECIPES) == files
    first = ["hopper", "halfcheetah", "walker2d", "ant", "humanoid", "quick",
             "panda_reach", "panda_push", "fetch_reach", "fetch_push", "point_maze"]  # fmt: skip
    assert list(RECIPES)[: len(first)] == first
    assert list(RECIPES)[len(first) :] == sorted(files - set(first))


def test_paper_recipes_use_table_5_and_6() -> None:
    table_6 = {"hopper": (5, 3e6), "halfcheetah": (0, 5e6), "walker2d": (2, 5e6),
               "ant": (2, 5e6), "humanoid": (2, 1e7)}  # fmt: skip
    for name, (drop, steps) in table_6.items():
        (config,) = RECIPES[name].build()
        assert config.env.id.endswith("-v5")
        assert (config.loss.top_quantiles_to_drop_per_net, config.total_steps) == (drop, steps)
        assert (config.networks.n_critics, config.networks.n_quantiles) == (5, 25)
        assert config.networks.critic_cells == (512, 512, 512)
        assert config.networks.actor_cells == (256, 256)
        assert (config.replay.batch_size, config.replay.capacity) == (256, 1_000_000)
        assert (config.loss.gamma, config.loss.kappa, config.optim.tau) == (0.99, 1.0, 0.005)
        assert config.optim.actor_lr == config.optim.critic_lr == config.optim.alpha_lr == 3e-4


def test_recipe_file_runs_like_the_cli(tmp_path: Path, capsys) -> None:
    overrides = ["seed=7", "loss.top_quantiles_to_drop_per_net=3"]
    assert main(["train", "hopper", *overrides, "--print-config"]) == 0
    from_cli = yaml.safe_load(capsys.readouterr().out)
    script = subprocess.run(
        [sys.executable, str(RECIPES_DIR / "hopper.py"), *overrides, "--print-config"],
        capture_output=True, text=True, cwd=tmp_path, check=True,
    )  # fmt: skip
    assert yaml.safe_load(script.stdout) == from_cli
    assert from_cli[0]["seed"] == 7 and from_cli[0]["loss"]["top_quantiles_to_drop_per_net"] == 3


def test_plot_and_eval_commands(smoke_runs: dict[str, Path], tmp_path: Path, capsys) -> None:
    output = tmp_path / "curves.png"
    quick_root = smoke_runs["quick"].parent
    assert main(["plot", str(quick_root), str(smoke_runs["hopper"]), "-o", str(output)]) == 0
    assert output.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "1 run" in capsys.readouterr().out
    assert main(["eval", str(smoke_runs["quick"]), "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert "checkpoint at env step 100" in out and "over 2 episodes" in out
    mean = float(re.search(r"return (-?[\d.]+)", out).group(1))
    assert -2000 < mean < 0  # Pendulum returns are negative


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="GLFW needs X11 or Wayland")
def test_eval_video_says_in_one_line_when_the_backend_is_unavailable(
    smoke_runs: dict[str, Path], capsys, monkeypatch
) -> None:
    """The rendering path: tests/test_logging_video.py."""
    run_dir = smoke_runs["hopper"]
    monkeypatch.setenv("MUJOCO_GL", "glfw")  # GLFW needs a display
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["eval", str(run_dir), "--episodes", "1", "--video"]) == 1
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("tqc-rl eval: no video: Hopper-v5 cannot render here with MUJOCO_GL=")
    assert "MUJOCO_GL=glfw (" in line and "MUJOCO_GL=egl" in line and "libegl-mesa0" in line
    assert not (run_dir / "videos" / "eval.mp4").exists()


def test_tensorboard_backend_writes_events(tmp_path: Path) -> None:
    assert main(["train", "quick", *SMOKE, "logging.backend=tensorboard",
                 f"logging.root={tmp_path}"]) == 0  # fmt: skip
    (run_dir,) = (tmp_path / "quick").iterdir()
    assert list((run_dir / "metrics").glob("events.out.tfevents.*"))
    assert (run_dir / SUMMARY_FILE).is_file()


def test_plot_rejects_a_folder_without_runs(tmp_path: Path, capsys) -> None:
    assert main(["plot", str(tmp_path), "-o", str(tmp_path / "x.png")]) == 2
    assert "holds none" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_config_file_is_the_resolved_config(smoke_runs: dict[str, Path]) -> None:
    saved = yaml.safe_load((smoke_runs["ant"] / CONFIG_FILE).read_text())
    assert saved["total_steps"] == 100 and saved["env"]["id"] == "Ant-v5"
    assert saved["networks"]["critic_cells"] == [8]


def test_bf16_hidden_layers_train_and_are_saved_in_the_config(tmp_path) -> None:
    argv = ["train", "quick", *SMOKE, "networks.critic_hidden_dtype=bfloat16"]
    assert main([*argv, f"logging.root={tmp_path}"]) == 0
    (run_dir,) = (tmp_path / "quick").iterdir()
    config = yaml.safe_load((run_dir / CONFIG_FILE).read_text())
    assert config["networks"]["critic_hidden_dtype"] == "bfloat16"
    summary = json.loads((run_dir / SUMMARY_FILE).read_text())
    assert summary["env_steps"] == 100 and math.isfinite(summary["final_score"])

"""Sweeps on a local 2-CPU Ray: expansion, interrupt and resume, a failing run, the table."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tqc_rl.cli import main
from tqc_rl.sweep import cli as sweep_cli
from tqc_rl.sweep import driver
from tqc_rl.sweep.driver import TUNE_DIR, _StopRequest, experiment_name, pack_runs
from tqc_rl.sweep.plan import expand_sweep, parse_grid, write_manifest
from tqc_rl.sweep.results import (
    ERROR_FILE,
    RUNNING_FILE,
    RunState,
    read_manifest,
    run_state,
    write_report,
)
from tqc_rl.sweep.trial import METRIC
from tqc_rl.train.checkpoint import load_checkpoint
from tqc_rl.train.config import apply_overrides, parse_seeds
from tqc_rl.train.recipes import RECIPES, Recipe, get_recipe
from tqc_rl.train.rundir import (
    CHECKPOINT_FILE,
    EVALUATIONS_FILE,
    STOP_FILE,
    SUMMARY_FILE,
    read_stop_request,
    write_config,
)

TOTAL = 600
TQC_RL = str(Path(sys.executable).with_name("tqc-rl"))  # the console script
TINY = [
    f"total_steps={TOTAL}",
    "networks.actor_cells=16,16",
    "networks.critic_cells=16,16",
    "replay.batch_size=32",
    "replay.capacity=1000",
    "eval.interval=100",
    "eval.episodes=1",
    "eval.final_window=2",
    "logging.interval=50",
    "checkpoint.interval=100",
]
# The second env id fails inside the worker (the env is built there), not at expansion.
GRID = ["env.id=[Pendulum-v1|NoSuchEnv-v0]"]


def sweep_command(results: Path, *extra: str) -> list[str]:
    return [TQC_RL, "sweep", "quick", *TINY, *GRID, "--seeds", "0-1", "--num-cpus", "2",
            "--results", str(results), *extra]  # fmt: skip


def run_dir(results: Path, env_id: str, seed: int) -> Path:
    return results / "quick" / "quick" / env_id / f"seed{seed}"


def test_parse_seeds_and_grid() -> None:
    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("5,1,7") == [5, 1, 7]
    overrides, grid = parse_grid(["seed=3", "networks.critic_cells=[64,64|256,256]"])
    assert overrides == ["seed=3"]
    assert grid == {"networks.critic_cells": ["64,64", "256,256"]}
    for bad in ("3-1", "a", "1,1", "-2"):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad)
    for bad in ("key=[a|b", "key=a|b]", "key=[a||b]", "novalue"):
        with pytest.raises(ValueError):
            parse_grid([bad])


def test_expansion_names_runs_stably(tmp_path: Path) -> None:
    items = ["networks.critic_cells=[16,16|32,32]", "loss.kappa=2"]
    runs = expand_sweep("quick", items, tmp_path, seeds=[0, 4])
    assert [(run.variant, run.seed) for run in runs] == [
        ("quick networks.critic_cells=16,16", 0),
        ("quick networks.critic_cells=16,16", 4),
        ("quick networks.critic_cells=32,32", 0),
        ("quick networks.critic_cells=32,32", 4),
    ]
    assert runs[3].run_dir == (
        tmp_path / "quick" / "quick__networks.critic_cells=32,32" / "Pendulum-v1" / "seed4"
    )
    assert runs[3].config.networks.critic_cells == (32, 32) and runs[3].config.loss.kappa == 2
    again = expand_sweep("quick", items, tmp_path, seeds=[0, 4])
    assert [run.run_dir for run in again] == [run.run_dir for run in runs]


def test_study_runs_are_named_by_their_label(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    base = get_recipe("quick").build()[0]
    study = [
        apply_overrides(
            base,
            [f"recipe=d{drop}", f"loss.top_quantiles_to_drop_per_net={drop}", f"env.id={env_id}"],
        )  # fmt: skip
        for drop in (0, 2)
        for env_id in ("Pendulum-v1", "MountainCarContinuous-v0")
    ]
    monkeypatch.setitem(RECIPES, "study", Recipe("study", "a test study", lambda: study))
    runs = expand_sweep("study", ["optim.tau=[0.005|0.01]"], tmp_path, seeds=[1])
    assert [(run.variant, run.env_id) for run in runs[:3]] == [
        ("d0 optim.tau=0.005", "Pendulum-v1"),
        ("d0 optim.tau=0.01", "Pendulum-v1"),
        ("d0 optim.tau=0.005", "MountainCarContinuous-v0"),
    ]
    assert len({run.run_dir for run in runs}) == 8
    assert runs[-1].run_dir == tmp_path / "study" / "d2__optim.tau=0.01" / (
        "MountainCarContinuous-v0/seed1"
    )
    assert runs[-1].config.loss.top_quantiles_to_drop_per_net == 2
    relabelled = expand_sweep("study", ["recipe=same"], tmp_path)
    assert {run.variant for run in relabelled} == {
        "same loss.top_quantiles_to_drop_per_net=0",
        "same loss.top_quantiles_to_drop_per_net=2",
    }
    seeded = [apply_overrides(base, [f"seed={seed}"]) for seed in (0, 1)]
    monkeypatch.setitem(RECIPES, "seeded", Recipe("seeded", "own seeds", lambda: seeded))
    assert [run.seed for run in expand_sweep("seeded", [], tmp_path)] == [0, 1]
    with pytest.raises(ValueError, match="takes no --seeds"):
        expand_sweep("seeded", [], tmp_path, seeds=[0])


@pytest.mark.parametrize("study_figure", [True, False])
def test_report_tabulates_scores_and_plots(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, study_figure: bool
) -> None:
    base = get_recipe("quick").build()[0]
    study = [apply_overrides(base, ["recipe=study", f"label=N={n}"]) for n in (2, 3)]
    monkeypatch.setitem(RECIPES, "study", Recipe("study", "a test study", lambda: study))
    runs = expand_sweep("study", [], tmp_path, seeds=[0, 1, 2])
    directory = write_manifest(tmp_path, "study", runs).parent
    scores = {}
    for index, run in enumerate(runs[:-1]):  # the last run (N=3, seed 2) never started
        run.run_dir.mkdir(parents=True)
        write_config(run.run_dir, run.config)
        (run.run_dir / EVALUATIONS_FILE).write_text(f"1000,{-index},0.0\n2000,{index},0.0\n")
        scores.setdefault(run.variant, []).append(float(index))
        (run.run_dir / SUMMARY_FILE).write_text(json.dumps({"final_score": float(index)}))
    table, plots = write_report(directory, "study", read_manifest(directory), study_figure)
    with open(directory / "results.csv") as file:
        rows = list(csv.DictReader(file))
    assert [(row["variant"], row["seeds"], row["completed"]) for row in rows] == [
        ("N=2", "3", "3"),
        ("N=3", "3", "2"),
    ]
    for row in rows:
        assert float(row["mean"]) == pytest.approx(np.mean(scores[row["variant"]]))
        assert float(row["std"]) == pytest.approx(np.std(scores[row["variant"]]))
    assert table.splitlines()[2].split() == ["N=3", "Pendulum-v1", "2/3", "0", "3.5", "+-", "0.5"]
    names = ["study.png"] if study_figure else ["N=2.png", "N=3.png"]
    assert plots == [directory / "curves" / name for name in names]
    assert all(path.stat().st_size > 0 for path in plots)


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["nosuchrecipe"], "unknown recipe"),
        (["quick", "--seeds", "9-2"], "--seeds"),
        (["quick", "loss.kappa=[1|2"], "grid values"),
        (["quick", "loss.kapa=[1|2]"], "unknown config key"),
        (["quick", "seed=1", "--seeds", "0-1"], "not both"),
        (["quick", "algorithm=td3", "--seeds", "0-1", "--pack-seeds", "2"], "algorithm='td3'"),
        (["quick", "--seeds", "0-1", "--pack-seeds", "0"], "pack_seeds must be"),
    ],
)
def test_bad_input_is_one_line_exit_2(
    arguments: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert main(["sweep", *arguments, "--results", str(tmp_path)]) == 2
    error = capsys.readouterr().err
    assert message in error and error.count("\n") == 1
    assert not any(tmp_path.iterdir())


def test_seeds_are_packed_per_variant_in_order(tmp_path: Path) -> None:
    runs = expand_sweep("quick", ["loss.kappa=[1|2]"], tmp_path, seeds=[0, 1, 2])
    packs = pack_runs(runs, 2)
    assert [[(run.variant, run.seed) for run in pack] for pack in packs] == [
        [("quick loss.kappa=1.0", 0), ("quick loss.kappa=1.0", 1)],
        [("quick loss.kappa=1.0", 2)],
        [("quick loss.kappa=2.0", 0), ("quick loss.kappa=2.0", 1)],
        [("quick loss.kappa=2.0", 2)],
    ]
    assert pack_runs(runs, 1) == [[run] for run in runs]


@pytest.mark.xdist_group("ray_sweep")
def test_packed_seeds_train_vectorized_in_one_trial(tmp_path: Path) -> None:
    command = [TQC_RL, "sweep", "quick", *TINY, "total_steps=200", "--seeds", "0-1",
               "--pack-seeds", "2", "--num-cpus", "2", "--results", str(tmp_path)]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "2 completed" in done.stdout
    for seed in (0, 1):
        summary = json.loads((run_dir(tmp_path, "Pendulum-v1", seed) / SUMMARY_FILE).read_text())
        assert summary["env_steps"] == 200
    (experiment,) = (tmp_path / "quick" / TUNE_DIR).iterdir()
    trials = [path for path in experiment.iterdir() if (path / "result.json").is_file()]
    assert len(trials) == 1  # both seeds in one trial
    first = load_checkpoint(run_dir(tmp_path, "Pendulum-v1", 0) / CHECKPOINT_FILE)
    second = load_checkpoint(run_dir(tmp_path, "Pendulum-v1", 1) / CHECKPOINT_FILE)
    assert (first["config"]["seed"], second["config"]["seed"]) == (0, 1)
    assert first["evaluations"] != second["evaluations"]


def test_refuses_a_results_dir_holding_other_configs(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    (run,) = expand_sweep("quick", ["loss.kappa=2"], tmp_path, seeds=[0])
    run.run_dir.mkdir(parents=True)
    write_config(run.run_dir, run.config)
    assert main(["sweep", "quick", "loss.kappa=3", "--seeds", "0", "--results", str(tmp_path)]) == 2
    assert "holds a run with loss.kappa=2.0, this sweep asks for 3.0" in capsys.readouterr().err


def test_without_ray_says_how_to_install(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture, tmp_path: Path
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ModuleNotFoundError
    assert main(["sweep", "quick", "--results", str(tmp_path)]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and 'pip install "tqc-rl[ray]"' in error


def install_tune_like_handler(caught: list[int]) -> None:
    """What Tune's fit() does with TUNE_DISABLE_SIGINT_HANDLER=1: a SIGUSR1 handler."""
    signal.signal(signal.SIGUSR1, lambda signum, frame: caught.append(signum))


@pytest.mark.parametrize("first", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_asks_runs_to_stop_then_tune_and_a_second_one_aborts(
    first: int, tmp_path: Path
) -> None:
    running, finished, missing = tmp_path / "running", tmp_path / "finished", tmp_path / "none"
    running.mkdir()
    finished.mkdir()
    (finished / SUMMARY_FILE).write_text("{}")
    caught: list[int] = []
    with _StopRequest([running, finished, missing]) as stop:
        assert os.environ["TUNE_DISABLE_SIGINT_HANDLER"] == "1"
        with pytest.raises(KeyboardInterrupt):  # before Tune's handler: nothing to stop yet
            os.kill(os.getpid(), first)
    with _StopRequest([running, finished, missing]) as stop:
        install_tune_like_handler(caught)
        os.kill(os.getpid(), first)
        assert caught == [signal.SIGUSR1]
        assert read_stop_request(running) == first
        assert not (finished / STOP_FILE).exists() and not missing.exists()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), first)
    assert stop.signal_number == first and "TUNE_DISABLE_SIGINT_HANDLER" not in os.environ
    with _StopRequest() as stop:
        install_tune_like_handler(caught)  # a run that no signal stopped
    assert stop.signal_number is None and caught == [signal.SIGUSR1]


def test_a_signal_waits_for_the_runs_training_in_this_launch_to_checkpoint(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """Tune is stopped only once the trial that is training has seen its stop request and
    ended (its running marker removed); a marker an earlier launch left is not waited for."""
    monkeypatch.setattr(driver, "STOP_CHECKPOINT_WAIT_S", 30.0)
    training, stale = tmp_path / "training", tmp_path / "stale"
    for run_dir in (training, stale):
        run_dir.mkdir()
    (stale / RUNNING_FILE).write_text("{}")
    os.utime(stale / RUNNING_FILE, (0, 0))  # left by a killed launch
    events: list[str] = []

    def trial() -> None:  # the run's loop: sees the request, checkpoints, ends
        while read_stop_request(training) is None:
            time.sleep(0.01)
        time.sleep(0.5)
        events.append("checkpointed")
        (training / RUNNING_FILE).unlink()

    with _StopRequest([training, stale]):
        signal.signal(signal.SIGUSR1, lambda signum, frame: events.append("tune stopped"))
        (training / RUNNING_FILE).write_text("{}")  # its trial started in this launch
        worker = threading.Thread(target=trial)
        worker.start()
        start = time.monotonic()
        os.kill(os.getpid(), signal.SIGINT)
        worker.join()
    assert events == ["checkpointed", "tune stopped"] and time.monotonic() - start < 10


def test_an_aborted_sweep_says_where_its_runs_resume(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture, tmp_path: Path
) -> None:
    """A second signal (``KeyboardInterrupt`` out of ``run_sweep``): exit code 130 and one
    line saying which checkpoint each run resumes from; no Ray is started."""

    def aborted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep_cli, "init_ray", lambda address, num_cpus: None)
    monkeypatch.setattr(sweep_cli, "run_sweep", aborted)
    assert main(["sweep", "quick", *TINY, "--results", str(tmp_path)]) == 128 + signal.SIGINT
    error = capsys.readouterr().err
    assert error == sweep_cli.ABORTED_MESSAGE + "\n"
    assert "checkpointed at the stop request" in error and "last periodic checkpoint" in error


def test_experiment_name_follows_the_runs_and_settings(tmp_path: Path) -> None:
    runs = expand_sweep("quick", ["loss.kappa=[1|2]"], tmp_path, seeds=[0])
    settings = {"cpus": 1, "retries": 1}
    name = experiment_name(runs, settings)
    assert name == experiment_name(expand_sweep("quick", ["loss.kappa=[1|2]"], tmp_path, seeds=[0]),
                                   dict(settings))  # fmt: skip
    assert name != experiment_name(runs[:1], settings)
    assert name != experiment_name(runs, {**settings, "retries": 2})


@pytest.fixture(scope="module")
def interrupted_sweep(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Launch one run at a time, SIGTERM once seed 0 finished and seed 1 checkpointed,
    then re-launch the same command (Tune restores the experiment) until the end."""
    results = tmp_path_factory.mktemp("sweep")
    first, second = run_dir(results, "Pendulum-v1", 0), run_dir(results, "Pendulum-v1", 1)
    process = subprocess.Popen(
        sweep_command(results, "--max-concurrent", "1"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 600  # a guard against hanging, not a speed target
    while not ((first / SUMMARY_FILE).is_file() and (second / CHECKPOINT_FILE).is_file()):
        assert process.poll() is None and time.monotonic() < deadline, process.communicate()
        time.sleep(0.2)
    process.send_signal(signal.SIGTERM)
    stdout, stderr = process.communicate(timeout=600)
    interrupted_at = load_checkpoint(second / CHECKPOINT_FILE)["step"]
    states = {path: run_state(path) for path in (first, second)}
    finished_mtime = os.stat(first / SUMMARY_FILE).st_mtime_ns
    experiments = sorted((results / "quick" / TUNE_DIR).iterdir())
    relaunch = subprocess.run(sweep_command(results, "--max-concurrent", "1"),
                              capture_output=True, text=True, timeout=600)  # fmt: skip
    return {
        "results": results,
        "first_returncode": process.returncode,
        "first_stderr": stderr,
        "states_after_interrupt": states,
        "interrupted_at": interrupted_at,
        "finished_mtime": finished_mtime,
        "relaunch": relaunch,
        "experiments": experiments,
    }


# The three tests below share one interrupted sweep; with pytest-xdist, `--dist loadgroup`
# keeps them on one worker so the sweep runs once.
@pytest.mark.xdist_group("ray_sweep")
def test_interrupt_leaves_runs_resumable(interrupted_sweep: dict) -> None:
    results = interrupted_sweep["results"]
    assert interrupted_sweep["first_returncode"] == 128 + signal.SIGTERM
    assert "re-launch" in interrupted_sweep["first_stderr"]
    assert interrupted_sweep["states_after_interrupt"] == {
        run_dir(results, "Pendulum-v1", 0): RunState.COMPLETED,
        run_dir(results, "Pendulum-v1", 1): RunState.INTERRUPTED,
    }
    assert 0 < interrupted_sweep["interrupted_at"] < TOTAL


@pytest.mark.xdist_group("ray_sweep")
def test_relaunch_resumes_skips_finished_and_reports_failures(interrupted_sweep: dict) -> None:
    results, relaunch = interrupted_sweep["results"], interrupted_sweep["relaunch"]
    assert relaunch.returncode == 1, relaunch.stderr
    first, second = run_dir(results, "Pendulum-v1", 0), run_dir(results, "Pendulum-v1", 1)
    assert os.stat(first / SUMMARY_FILE).st_mtime_ns == interrupted_sweep["finished_mtime"]
    for path in (first, second):
        assert json.loads((path / SUMMARY_FILE).read_text())["env_steps"] == TOTAL
        steps = [int(line.split(",")[0]) for line in (path / EVALUATIONS_FILE).open()]
        assert steps == list(range(100, TOTAL + 1, 100))
    assert "1 completed, 1 already finished, 2 failed" in relaunch.stdout
    (experiment,) = interrupted_sweep["experiments"]  # the relaunch restored it, no new one
    assert sorted((results / "quick" / TUNE_DIR).iterdir()) == [experiment]
    (trial,) = experiment.glob("*Pendulum-v1_seed0*/result.json")  # Tune's record of seed 0
    reports = [json.loads(line) for line in trial.open()]
    evaluations = [line.split(",") for line in (first / EVALUATIONS_FILE).open()]
    assert [(report["step"], report[METRIC]) for report in reports] == [
        (int(step), float(mean)) for step, mean, _ in evaluations
    ]
    summary = json.loads((first / SUMMARY_FILE).read_text())
    assert reports[-1]["final_score"] == summary["final_score"]
    for seed in (0, 1):
        failed = run_dir(results, "NoSuchEnv-v0", seed)
        assert run_state(failed) is RunState.FAILED
        error = json.loads((failed / ERROR_FILE).read_text())
        assert error["attempts"] == 2 and "NoSuchEnv-v0" in error["error"]
        assert f"failed: {failed}: ValueError" in relaunch.stderr


@pytest.mark.xdist_group("ray_sweep")
def test_table_plot_and_status(interrupted_sweep: dict, monkeypatch: pytest.MonkeyPatch,
                               capsys: pytest.CaptureFixture) -> None:  # fmt: skip
    results = interrupted_sweep["results"]
    scores = [
        json.loads((run_dir(results, "Pendulum-v1", seed) / SUMMARY_FILE).read_text())
        for seed in (0, 1)
    ]
    mean = sum(score["final_score"] for score in scores) / 2
    with open(results / "quick" / "results.csv") as file:
        rows = list(csv.DictReader(file))
    assert [(row["variant"], row["env_id"], row["completed"], row["failed"]) for row in rows] == [
        ("quick", "Pendulum-v1", "2", "0"),
        ("quick", "NoSuchEnv-v0", "0", "2"),
    ]
    assert float(rows[0]["mean"]) == pytest.approx(mean)
    assert rows[1]["mean"] == ""
    assert f"{mean:.1f} +- " in interrupted_sweep["relaunch"].stdout
    assert (results / "quick" / "curves" / "quick.png").stat().st_size > 0
    monkeypatch.setitem(sys.modules, "ray", None)  # sweep-status reads files only
    assert main(["sweep-status", str(results)]) == 0
    out = capsys.readouterr().out
    assert "4 runs: 2 completed, 0 running, 2 failed, 0 interrupted, 0 pending" in out
    assert "unknown Gymnasium environment 'NoSuchEnv-v0'" in out
    assert f"{mean:.1f} +- " in out

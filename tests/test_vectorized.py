"""Seeds vectorized in one process: each seed is the run it would be alone, and resumes exactly."""

from __future__ import annotations

import json
import shutil
import signal
from contextlib import ExitStack
from pathlib import Path

import pytest
import torch
from helpers import tiny_run
from test_train_resume import (
    CHECKPOINT_PARTS,
    assert_same_state,
    logged_metrics,
    stored_replay,
    tiny_config,
)

from tqc_rl.acting import exploratory_action
from tqc_rl.cli import main
from tqc_rl.sweep.trial import _train_runs
from tqc_rl.train import train
from tqc_rl.train.checkpoint import CheckpointError, load_checkpoint
from tqc_rl.train.config import config_to_dict
from tqc_rl.train.loop import Trainer
from tqc_rl.train.rundir import (
    CHECKPOINT_FILE,
    EVALUATIONS_FILE,
    LOCK_FILE,
    SUMMARY_FILE,
    hold_run,
    load_agent,
    read_config,
)
from tqc_rl.train.vectorized import (
    BatchedPolicy,
    VectorizedTrainer,
    check_vectorizable,
    resume_vectorized,
    train_vectorized,
)

STEPS = 80  # updates start once the batch size, 32, is stored: 48 updates


def seed_configs(root: Path, seeds, *extra: str):
    common = (f"total_steps={STEPS}", "eval.interval=40", "checkpoint.interval=40")
    return [tiny_config(root, f"seed={seed}", *common, *extra) for seed in seeds]


@pytest.fixture(scope="module")
def four_seeds(tmp_path_factory) -> list[Path]:
    """Seeds 0-3 trained together for ``STEPS`` env steps."""
    root = tmp_path_factory.mktemp("vectorized")
    results = train_vectorized(seed_configs(root, range(4)))
    assert [r.status for r in results] == ["completed"] * 4
    return [result.run_dir for result in results]


def test_seed_3_of_four_is_seed_3_alone(four_seeds: list[Path], tmp_path: Path) -> None:
    """Same RNG streams whatever runs beside it: the same transitions, updates, evaluations."""
    alone = train(seed_configs(tmp_path, [3])[0]).run_dir
    vectorized = four_seeds[3]
    assert read_config(vectorized).seed == read_config(alone).seed == 3
    ours, theirs = stored_replay(vectorized), stored_replay(alone)
    assert len(ours) == len(theirs) == STEPS
    # the first 32 are collected by the initial actor, before any update: the same draws,
    # through one batched forward instead of the seed's own (floating-point reassociation)
    for key, value in theirs.data[:32].items(True, True):
        torch.testing.assert_close(ours.data[:32][key], value, atol=1e-6, rtol=1e-6)
    for key, value in theirs.data[:STEPS].items(True, True):
        torch.testing.assert_close(ours.data[:STEPS][key], value, atol=1e-4, rtol=1e-4)
    a, b = load_checkpoint(vectorized / CHECKPOINT_FILE), load_checkpoint(alone / CHECKPOINT_FILE)
    for key, value in b["algorithm"]["loss"].items():
        torch.testing.assert_close(a["algorithm"]["loss"][key], value, atol=1e-5, rtol=1e-4)
    for param, moments in b["algorithm"]["optimizer"]["state"].items():
        for key, value in moments.items():
            torch.testing.assert_close(
                a["algorithm"]["optimizer"]["state"][param][key], value, atol=1e-5, rtol=1e-4
            )
    assert len(b["evaluations"]) == 2
    torch.testing.assert_close(torch.tensor(a["evaluations"]), torch.tensor(b["evaluations"]))
    # the seeds differ from each other (independent draws), and a seed's checkpoint holds
    # only its own tensors, not views of the stack
    other = load_checkpoint(four_seeds[2] / CHECKPOINT_FILE)["algorithm"]["loss"]
    for key, value in a["algorithm"]["loss"].items():
        assert value.untyped_storage().nbytes() == value.numel() * value.element_size(), key
        if value.numel() > 1:
            assert not torch.equal(value, other[key]), key


def test_a_vectorized_seed_is_a_single_seed_run_dir(four_seeds: list[Path]) -> None:
    for seed, run_dir in enumerate(four_seeds):
        assert read_config(run_dir).seed == seed
        agent = load_agent(run_dir)  # what tqc-rl eval reads
        assert agent.step == STEPS


def test_vectorized_resume_is_bitwise_identical(four_seeds: list[Path], tmp_path: Path) -> None:
    """Seeds 1 and 3: half the steps, then resumed together; against the straight run."""
    straight = train_vectorized(seed_configs(tmp_path / "straight", (1, 3)))
    half = train_vectorized(seed_configs(tmp_path / "half", (1, 3), f"total_steps={STEPS // 2}"))
    assert {r.step for r in half} == {STEPS // 2}
    resumed = resume_vectorized([r.run_dir for r in half], [f"total_steps={STEPS}"])
    assert [r.status for r in resumed] == ["completed"] * 2
    for ours, theirs in zip(resumed, straight):
        a = load_checkpoint(ours.run_dir / CHECKPOINT_FILE)
        b = load_checkpoint(theirs.run_dir / CHECKPOINT_FILE)
        for part in CHECKPOINT_PARTS:
            assert_same_state(a[part], b[part], part)
        assert logged_metrics(ours.run_dir) == logged_metrics(theirs.run_dir)
    # S-independence of the batched update itself: seed 3 of (1, 3) is seed 3 of (0-3)
    torch.testing.assert_close(
        load_checkpoint(straight[1].run_dir / CHECKPOINT_FILE)["algorithm"]["loss"],
        load_checkpoint(four_seeds[3] / CHECKPOINT_FILE)["algorithm"]["loss"],
        atol=1e-5,
        rtol=1e-4,
    )


def test_resume_with_a_seed_one_checkpoint_behind(four_seeds: list[Path], tmp_path: Path) -> None:
    """A crash between two seeds' checkpoints: the seed behind catches up, then both go on."""
    half = train_vectorized(seed_configs(tmp_path, (2, 3), f"total_steps={STEPS // 2}"))
    backup = tmp_path / "seed3_at_half"
    shutil.copytree(half[1].run_dir, backup)
    resume_vectorized([r.run_dir for r in half], [f"total_steps={STEPS}"])
    shutil.rmtree(half[1].run_dir)
    shutil.copytree(backup, half[1].run_dir)  # seed 3 back at STEPS // 2, seed 2 at STEPS
    ahead = load_checkpoint(half[0].run_dir / CHECKPOINT_FILE)
    results = resume_vectorized([r.run_dir for r in half], [f"total_steps={STEPS}"])
    assert [(r.status, r.step) for r in results] == [("completed", STEPS)] * 2
    assert_same_state(load_checkpoint(half[0].run_dir / CHECKPOINT_FILE)["algorithm"],
                      ahead["algorithm"], "seed 2 untouched")  # fmt: skip
    for ours, theirs in zip(half, four_seeds[2:]):  # seeds 2 and 3 of the straight 0-3 run
        torch.testing.assert_close(
            load_checkpoint(ours.run_dir / CHECKPOINT_FILE)["algorithm"]["loss"],
            load_checkpoint(theirs / CHECKPOINT_FILE)["algorithm"]["loss"],
            atol=1e-5,
            rtol=1e-4,
        )


class Killed(Exception):
    """The process dying at a checkpoint write (raised in its place)."""


def evaluation_steps(run_dir: Path) -> list[int]:
    lines = (run_dir / EVALUATIONS_FILE).read_text().splitlines()
    return [int(line.split(",")[0]) for line in lines if line[:1].isdigit()]


def test_a_sweep_retry_keeps_the_seeds_that_checkpointed(
    four_seeds: list[Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A pack killed between its seeds' first checkpoints: the retry resumes seed 0 from
    its checkpoint, starts seed 1 afresh in its emptied directory, catches it up to seed 0's
    step, then trains both to the end."""
    directories = [tmp_path / "seed0", tmp_path / "seed1"]
    configs = [config_to_dict(c) for c in seed_configs(tmp_path, (0, 1), "eval.interval=20")]
    reports: list[list[int]] = []

    def attempt() -> None:
        """One trial of the pack, holding its locks as ``run_trial`` does."""
        reports.append([])
        with ExitStack() as locks:
            for directory in directories:
                locks.enter_context(hold_run(directory))
            _train_runs(directories, configs, lambda result: reports[-1].append(result["step"]))

    save_checkpoint = Trainer.save_checkpoint

    def killed_at_seed_1s_checkpoint(trainer: Trainer) -> None:
        if trainer.config.seed == 1:
            raise Killed
        save_checkpoint(trainer)

    monkeypatch.setattr(Trainer, "save_checkpoint", killed_at_seed_1s_checkpoint)
    with pytest.raises(Killed):
        attempt()
    monkeypatch.undo()
    assert load_checkpoint(directories[0] / CHECKPOINT_FILE)["step"] == 40
    assert not (directories[1] / CHECKPOINT_FILE).exists()
    assert evaluation_steps(directories[1]) == [20, 40]  # leftovers of a start that saved nothing
    seed_0_evaluations = (directories[0] / EVALUATIONS_FILE).read_text()
    assert evaluation_steps(directories[0]) == [20, 40] and reports == [[20, 40]]
    with pytest.raises(CheckpointError, match="no checkpoint"):  # without configs, as before
        resume_vectorized(directories)

    attempt()
    assert reports[-1] == [60]  # seed 0 went on from its checkpoint at 40, not from 0
    assert (directories[0] / EVALUATIONS_FILE).read_text().startswith(seed_0_evaluations)
    for directory, straight in zip(directories, four_seeds[:2], strict=True):
        assert evaluation_steps(directory) == [20, 40, 60, 80]  # seed 1's leftovers emptied
        assert json.loads((directory / SUMMARY_FILE).read_text())["env_steps"] == STEPS
        assert (directory / LOCK_FILE).is_file() and read_config(directory).total_steps == STEPS
        torch.testing.assert_close(
            load_checkpoint(directory / CHECKPOINT_FILE)["algorithm"]["loss"],
            load_checkpoint(straight / CHECKPOINT_FILE)["algorithm"]["loss"],
            atol=1e-5,
            rtol=1e-4,
        )


@pytest.mark.parametrize("compile", [False, True])
def test_the_batched_policy_acts_as_each_seeds_own(compile: bool, tmp_path: Path) -> None:
    """One forward for three seeds: seed s's action is its own policy's for its noise, also
    after an update (the batched actor reads the updated parameters)."""
    trainer = VectorizedTrainer(seed_configs(tmp_path, (0, 1, 2), f"optim.compile={compile}"))
    try:
        policy = trainer.policy
        assert isinstance(policy, BatchedPolicy)
        trainer.run(until=40)  # 8 updates (from 32)
        seeds = trainer.trainers
        observation = torch.stack([t.state.select("observation") for t in seeds])
        noise = torch.randn(3, *seeds[0].env.action_spec.shape)
        actions = policy(observation, noise)
        for index, seed in enumerate(seeds):
            with torch.no_grad():
                own = exploratory_action(seed.algorithm.policy, observation[index], noise[index])
            torch.testing.assert_close(actions[index], own, atol=1e-6, rtol=1e-6)
        assert not torch.allclose(actions[0], actions[1])  # each seed its own actor
    finally:
        trainer.close()


def test_a_stop_request_checkpoints_every_seed_at_one_step(tmp_path: Path) -> None:
    """What SIGINT/SIGTERM do: finish the iteration, checkpoint every seed, report it."""
    trainers: list[VectorizedTrainer] = []

    def stop_at_the_first_evaluation(step: int, mean: float, std: float) -> None:
        trainers[0].request_stop(signal.SIGTERM)

    configs = seed_configs(tmp_path, (0, 1), "eval.interval=20")
    trainers.append(VectorizedTrainer(configs, on_evaluation=stop_at_the_first_evaluation))
    try:
        results = trainers[0].run()
    finally:
        trainers[0].close()
    assert [(r.status, r.step, r.signal_number) for r in results] == [
        ("interrupted", 20, signal.SIGTERM)
    ] * 2
    for result in results:
        assert load_checkpoint(result.run_dir / CHECKPOINT_FILE)["step"] == 20


def test_check_vectorizable_names_what_is_wrong(tmp_path: Path) -> None:
    configs = seed_configs(tmp_path, (0, 1))
    check_vectorizable(configs)
    with pytest.raises(ValueError, match="algorithm='td3'.*allowed: tqc, sac"):
        check_vectorizable(seed_configs(tmp_path, (0, 1), "algorithm=td3"))
    with pytest.raises(ValueError, match="except seed"):
        check_vectorizable([configs[0], tiny_config(tmp_path, "seed=1", "loss.kappa=2.0")])
    with pytest.raises(ValueError, match="distinct"):
        check_vectorizable([configs[0], configs[0]])
    with pytest.raises(ValueError, match=r"^env.num_envs is not supported with vectorized seeds"):
        check_vectorizable(seed_configs(tmp_path, (0, 1), "env.num_envs=2"))


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--vectorize"], "--vectorize needs --seeds"),
        (["algorithm=td3", "--seeds", "0,1", "--vectorize"], "algorithm='td3'"),
    ],
)
def test_cli_vectorize_bad_input_is_one_line_exit_2(
    arguments: list[str], message: str, tmp_path: Path, capsys
) -> None:
    code = main(["train", "quick", f"logging.root={tmp_path}", *arguments])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not any(tmp_path.iterdir())


def test_cli_trains_seeds_vectorized_and_resumes_them(tmp_path: Path, capsys) -> None:
    changes = {"total_steps": 40, "eval.interval": 20, "checkpoint.interval": 20}
    overrides = [f"logging.root={tmp_path}", *tiny_run(changes)]
    assert main(["train", "quick", *overrides, "--seeds", "4,5", "--vectorize"]) == 0
    out = capsys.readouterr().out
    run_dirs = sorted(p for p in (tmp_path / "quick").iterdir())
    assert [read_config(d).seed for d in run_dirs] == [4, 5]
    assert out.count("completed at env step 40") == 2
    resume = [arg for d in run_dirs for arg in ("--resume", str(d))]
    assert main(["train", *resume, "total_steps=60"]) == 0
    assert capsys.readouterr().out.count("completed at env step 60") == 2


def test_the_update_benchmark_runs_and_reports_every_contender(capsys) -> None:
    from bench.vectorized_update import main as bench_main

    bench_main(["--seeds", "2", "--rounds", "1", "--eager-only", "--json"])
    result = json.loads(capsys.readouterr().out)
    assert set(result["ms_per_update_of_all_seeds"]) == {"separate_eager", "vectorized_eager"}
    assert all(value > 0 for value in result["ms_per_update_of_all_seeds"].values())
    assert result["time_over_fastest_separate"]["separate_eager"] == 1.0

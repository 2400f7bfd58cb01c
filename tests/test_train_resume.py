"""Checkpoints: exact resume, unsafe files, NaN stops (kill -9 and SIGTERM: test_faults.py)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
import yaml
from helpers import assert_checkpoint_refused

from tqc_rl.cli import main
from tqc_rl.replay import UniformReplayBuffer
from tqc_rl.train import Algorithm, TrainingDivergedError, resume, train
from tqc_rl.train import loop as train_loop
from tqc_rl.train.algorithms import build_algorithm
from tqc_rl.train.checkpoint import (
    CHECKPOINT_FORMAT,
    file_digest,
    load_checkpoint,
    write_checksums,
)
from tqc_rl.train.config import apply_overrides, config_from_dict
from tqc_rl.train.recipes import get_recipe
from tqc_rl.train.replay_store import ReplayShards
from tqc_rl.train.rundir import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    EVALUATIONS_FILE,
    REPLAY_DIR,
    read_config,
)

TOTAL = 300
TINY = [
    "networks.actor_cells=16,16",
    "networks.critic_cells=16,16",
    "replay.batch_size=32",
    "replay.capacity=1000",
    "eval.interval=100",
    "eval.episodes=2",
    "logging.interval=50",
    "checkpoint.interval=100",
    "logging.progress_bar=false",
    "seed=3",
    "env.id=Hopper-v5",  # early terminations: resets inside the resumed episode stream
]


def tiny_config(root: Path, *extra: str):
    overrides = [*TINY, f"logging.root={root}", f"total_steps={TOTAL}", *extra]
    return apply_overrides(get_recipe("quick").build()[0], overrides)


def logged_metrics(run_dir: Path) -> dict[str, str]:
    """Every logged CSV except wall-clock throughput, plus the evaluations file."""
    scalars = run_dir / "metrics" / "scalars"
    files = {
        str(path.relative_to(scalars)): path.read_text()
        for path in scalars.rglob("*.csv")
        if not str(path.relative_to(scalars)).startswith("time")
    }
    files[EVALUATIONS_FILE] = (run_dir / EVALUATIONS_FILE).read_text()
    return files


def assert_same_state(a: object, b: object, where: str = "") -> None:
    """Bitwise equality of two nested checkpoint structures."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype, where
        assert torch.equal(a, b), where
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            assert_same_state(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for index, (x, y) in enumerate(zip(a, b)):
            assert_same_state(x, y, f"{where}[{index}]")
    else:
        assert a == b, where


@pytest.fixture(scope="module")
def straight_run(tmp_path_factory) -> Path:
    """``TOTAL`` steps in one go."""
    root = tmp_path_factory.mktemp("straight")
    return train(tiny_config(root), run_dir=root / "run").run_dir


def stored_replay(run_dir: Path) -> UniformReplayBuffer:
    """The replay buffer of ``run_dir``'s checkpoint, rebuilt from its shard files."""
    state = load_checkpoint(run_dir / CHECKPOINT_FILE)
    capacity = state["config"]["replay"]["capacity"]
    buffer = UniformReplayBuffer(capacity, batch_size=1)
    ReplayShards(run_dir / REPLAY_DIR, 1).load_state_dict(buffer, state["replay_buffer"])
    return buffer


# What a checkpoint holds besides its config and step, each compared by the resume tests.
CHECKPOINT_PARTS = ("algorithm", "generator", "replay_buffer", "env", "other_envs",
                    "eval_env_rng", "normalizer", "rng", "evaluations")  # fmt: skip


def compare_with_straight(straight: Path, other: Path, total: int = TOTAL) -> None:
    a = load_checkpoint(straight / CHECKPOINT_FILE)
    b = load_checkpoint(other / CHECKPOINT_FILE)
    assert a["step"] == b["step"] == total
    for part in CHECKPOINT_PARTS:
        assert_same_state(a[part], b[part], part)
    assert logged_metrics(straight) == logged_metrics(other)


def test_half_then_resume_is_bitwise_identical(straight_run: Path, tmp_path: Path) -> None:
    # 130 is mid-episode and mid logging interval: partial state must be carried over.
    first = train(tiny_config(tmp_path, "total_steps=130"), run_dir=tmp_path / "run")
    assert first.status == "completed" and first.step == 130
    record = yaml.safe_load((first.run_dir / CONFIG_FILE).read_text())
    assert config_from_dict(record) == tiny_config(tmp_path, "total_steps=130")
    result = resume(tmp_path / "run", [f"total_steps={TOTAL}"])
    assert result.status == "completed" and result.step == TOTAL
    compare_with_straight(straight_run, tmp_path / "run")
    assert read_config(first.run_dir) == tiny_config(tmp_path)  # config.yaml, rewritten


class _Payload:
    """Unpickling this runs ``os.system`` (what a crafted checkpoint would do)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_checkpoint_holds_only_the_filled_part_of_the_replay(tmp_path: Path) -> None:
    """100 of 100 000 slots filled: the files are far smaller than the storage's capacity."""
    config = tiny_config(tmp_path, "replay.capacity=100000", "total_steps=100")
    run_dir = train(config, run_dir=tmp_path / "run").run_dir
    buffer = stored_replay(run_dir)
    assert len(buffer) == 100 and buffer.data[:100]["observation"].shape == (100, 11)
    capacity_bytes = 100_000 * 11 * 4  # one capacity-sized observation tensor alone
    written = sum(path.stat().st_size for path in run_dir.rglob("*.pt"))  # checkpoint, shards
    assert written < capacity_bytes / 10


def test_crafted_checkpoint_is_rejected_without_running_it(tmp_path: Path, capsys) -> None:
    marker = tmp_path / "pwned"
    saved = {"format": "tqc_rl.checkpoint/3", "step": _Payload(marker)}  # to the unpickler
    assert_checkpoint_refused(main, tmp_path / "run", saved, "refusing to load", capsys)
    assert not marker.exists()


@pytest.mark.parametrize("damage", ["truncate", "missing", "foreign"])
def test_bad_checkpoint_on_resume_is_one_line_exit_2(
    damage: str, straight_run: Path, tmp_path: Path, capsys
) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    checkpoint = run_dir / CHECKPOINT_FILE
    if damage != "missing":
        checkpoint.parent.mkdir()
        if damage == "truncate":
            checkpoint.write_bytes((straight_run / CHECKPOINT_FILE).read_bytes()[:5000])
        else:
            torch.save({"weights": torch.ones(2)}, checkpoint)
        write_checksums(checkpoint, [file_digest(checkpoint)])  # the checksum itself matches
    before = sorted(p.name for p in run_dir.rglob("*"))
    assert main(["train", "--resume", str(run_dir)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    expected = {"truncate": "corrupt checkpoint", "missing": "no checkpoint at",
                "foreign": f"is not a {CHECKPOINT_FORMAT} checkpoint"}[damage]  # fmt: skip
    assert len(err) == 1 and expected in err[0]
    assert sorted(p.name for p in run_dir.rglob("*")) == before


def test_resume_refuses_structural_overrides(straight_run: Path, capsys) -> None:
    before = (straight_run / CHECKPOINT_FILE).read_bytes()
    assert main(["train", "--resume", str(straight_run), "networks.n_critics=3"]) == 2
    assert "only total_steps, logging.progress_bar can be overridden" in capsys.readouterr().err
    assert (straight_run / CHECKPOINT_FILE).read_bytes() == before


class _PoisonedUpdater:
    """Wraps a real updater; from update ``at`` on, ``loss_qvalue`` reads NaN."""

    def __init__(self, updater, at: int) -> None:
        self.updater, self.at, self.calls = updater, at, 0
        self.loss = updater.loss

    def step(self, batch):
        self.calls += 1
        out = self.updater.step(batch)
        if self.calls >= self.at:
            out["loss_qvalue"] = torch.tensor(float("nan"))
        return out

    def state_dict(self) -> dict:
        return self.updater.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.updater.load_state_dict(state)


@pytest.fixture
def nan_algorithm(monkeypatch) -> None:
    """The loop's algorithms get an updater whose loss turns NaN at update 100."""

    def build(config, specs) -> Algorithm:
        built = build_algorithm(config, specs)
        return built._replace(updater=_PoisonedUpdater(built.updater, at=100))

    monkeypatch.setattr(train_loop, "build_algorithm", build)


def test_nan_loss_stops_naming_step_and_metric(nan_algorithm, tmp_path: Path, capsys) -> None:
    # updates start once 32 steps (the batch size) are stored, so update 100 is env step 132
    config = tiny_config(tmp_path)
    with pytest.raises(TrainingDivergedError, match=r"non-finite loss_qvalue .* env step 132"):
        train(config, run_dir=tmp_path / "run")
    assert load_checkpoint(tmp_path / "run" / CHECKPOINT_FILE)["step"] == 100
    argv = ["train", "quick", *TINY, f"logging.root={tmp_path}"]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "last good checkpoint" in err[0] and "(env step 100)" in err[0]


def test_on_evaluation_is_called_after_each_evaluation_is_recorded(tmp_path: Path) -> None:
    run_dir, seen = tmp_path / "run", []

    def report(step: int, mean: float, std: float) -> None:
        last_row = (run_dir / EVALUATIONS_FILE).read_text().splitlines()[-1]
        assert last_row == f"{step},{mean!r},{std!r}"
        seen.append((step, mean, std))

    train(tiny_config(tmp_path, "total_steps=130"), run_dir=run_dir, on_evaluation=report)
    assert [step for step, _, _ in seen] == [100]
    resume(run_dir, [f"total_steps={TOTAL}"], on_evaluation=report)
    recorded = load_checkpoint(run_dir / CHECKPOINT_FILE)["evaluations"]
    assert [list(item) for item in seen] == recorded and len(recorded) == 3

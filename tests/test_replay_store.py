"""Replay shards: each checkpoint writes only the new blocks, and kill -9 inside a write."""

from __future__ import annotations

import collections
import errno
import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from test_train_resume import (
    TINY,
    assert_same_state,
    compare_with_straight,
    tiny_config,
)
from torch.utils._pytree import tree_leaves

from bench import checkpoint_cost
from tqc_rl.cli import main
from tqc_rl.replay import UniformReplayBuffer
from tqc_rl.train import checkpoint, rundir
from tqc_rl.train.checkpoint import (
    CheckpointError,
    CheckpointWriteError,
    load_checkpoint,
)
from tqc_rl.train.loop import train
from tqc_rl.train.replay_store import ReplayShards
from tqc_rl.train.rundir import (
    CHECKPOINT_FILE,
    REPLAY_DIR,
    disk_space_warning,
    format_bytes,
    network_bytes,
)

CAPACITY, BLOCK = 7, 3


def _buffer() -> UniformReplayBuffer:
    return UniformReplayBuffer(CAPACITY, batch_size=2)


def _write(buffer: UniformReplayBuffer, start: int, stop: int) -> None:
    for n in range(start, stop):
        done = torch.tensor([n % 3 == 0])
        buffer.add(TensorDict({"observation": torch.full((2,), float(n)), "next": {"done": done}}))


def filled_state(buffer: UniformReplayBuffer) -> dict:
    """What a resume must restore: the filled slots in slot order and the buffer's counters."""
    return {"slots": buffer.data[: len(buffer)].to_dict(), "state": buffer.state_dict()}


def _names(directory: Path) -> list[str]:
    return sorted(path.name for path in directory.iterdir())


def test_each_checkpoint_rebuilds_the_buffer_and_writes_only_new_blocks(tmp_path: Path) -> None:
    """Before the first block, aligned, mid-block, wrapped, and more than capacity apart."""
    buffer, shards, writes, tail = _buffer(), ReplayShards(tmp_path, BLOCK), 0, 0
    for stop in (2, 3, 5, 9, 10, 20, 21, 40, 41):
        _write(buffer, writes, stop)
        before = {path.name: path.stat().st_mtime_ns for path in tmp_path.iterdir()}
        state = shards.state_dict(buffer)
        shards.commit()
        rebuilt = _buffer()
        ReplayShards(tmp_path, BLOCK).load_state_dict(rebuilt, state)
        assert_same_state(filled_state(buffer), filled_state(rebuilt), f"after {stop} writes")
        listed = [shard["name"] for shard in state["shards"]]
        assert _names(tmp_path) == sorted(listed)  # nothing else is kept
        new = sum(shard["count"] for shard in state["shards"] if shard["name"] not in before)
        new_tail = stop - state["tail_start"]
        assert new + new_tail <= stop - writes + tail  # what was added, and the last tail
        kept = [name for name in listed if name in before]  # never rewritten
        assert all(tmp_path.joinpath(name).stat().st_mtime_ns == before[name] for name in kept)
        assert all(s["start"] + s["count"] > stop - CAPACITY for s in state["shards"])
        writes, tail = stop, new_tail
    assert state["tail"]["observation"].shape == (2, 2)  # writes 39 and 40, inline


def test_a_resumed_store_goes_on_as_the_straight_one(tmp_path: Path) -> None:
    """Checkpoints every block; the split one also mid-block (8), where a new process resumes."""
    straight, split = tmp_path / "straight", tmp_path / "split"
    a, a_shards = _buffer(), ReplayShards(straight, BLOCK)
    b, b_shards = _buffer(), ReplayShards(split, BLOCK)
    writes = 0
    for stop in (3, 6, 8, 9, 15, 18):
        _write(a, writes, stop), _write(b, writes, stop)
        writes = stop
        if stop == 8:
            state = b_shards.state_dict(b)
            b_shards.commit()
            b, b_shards = _buffer(), ReplayShards(split, BLOCK)
            b_shards.load_state_dict(b, state)
            continue
        states = a_shards.state_dict(a), b_shards.state_dict(b)
        a_shards.commit(), b_shards.commit()
        assert_same_state(*states, f"at {stop} writes")  # names, SHA-256s, tails
    assert _names(straight) == _names(split)


def test_a_changed_or_missing_shard_is_refused(tmp_path: Path) -> None:
    buffer, shards = _buffer(), ReplayShards(tmp_path, BLOCK)
    _write(buffer, 0, 6)
    state = shards.state_dict(buffer)
    path = tmp_path / state["shards"][1]["name"]
    content = bytearray(path.read_bytes())
    content[-100] ^= 1
    path.write_bytes(bytes(content))
    with pytest.raises(CheckpointError, match=rf"checksum mismatch: replay shard {path} is not"):
        ReplayShards(tmp_path, BLOCK).load_state_dict(_buffer(), state)
    path.unlink()
    with pytest.raises(CheckpointError, match=rf"replay shard {path}, which .* is missing"):
        ReplayShards(tmp_path, BLOCK).load_state_dict(_buffer(), state)


def test_a_full_disk_while_writing_a_shard_keeps_the_previous_state(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    buffer, shards = _buffer(), ReplayShards(tmp_path, BLOCK)
    _write(buffer, 0, 3)
    first = shards.state_dict(buffer)
    shards.commit()
    _write(buffer, 3, 6)

    def full_disk(path, mode="r", *args, **kwargs):
        if Path(path).name.startswith(".shard-"):
            raise OSError(errno.ENOSPC, "No space left on device")
        return open(path, mode, *args, **kwargs)

    monkeypatch.setattr(checkpoint, "open", full_disk, raising=False)
    shard = tmp_path / "shard-000000000003-000000000006.pt"
    with pytest.raises(
        CheckpointWriteError, match=rf"cannot write checkpoint {shard}: the disk is"
    ):
        shards.state_dict(buffer)
    monkeypatch.undo()
    assert _names(tmp_path) == [first["shards"][0]["name"]]  # no temporary file
    rebuilt = _buffer()
    ReplayShards(tmp_path, BLOCK).load_state_dict(rebuilt, first)
    assert len(rebuilt) == 3
    assert [s["name"] for s in shards.state_dict(buffer)["shards"]] == sorted(_names(tmp_path))


# ------------------------------------------------ kill -9 inside a checkpoint write
WRAPPING = ["replay.capacity=150", "total_steps=400"]  # checkpoints at 100, 200, 300, 400


@pytest.fixture(scope="module")
def straight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("straight")
    return train(tiny_config(root, *WRAPPING), run_dir=root / "run").run_dir


@pytest.mark.parametrize(
    ("point", "step", "left"),
    [
        ("shard", 200, ".shard-000000000200-000000000300.pt.tmp"),
        ("shards-written", 200, "shard-000000000200-000000000300.pt"),
        ("checkpoint", 200, "shard-000000000200-000000000300.pt"),
        ("committed", 300, "shard-000000000000-000000000100.pt"),  # overwritten, not deleted
    ],
)
def test_kill_9_inside_a_checkpoint_write_resumes_exactly(
    point: str, step: int, left: str, straight: Path, tmp_path: Path
) -> None:
    """Killed at the third checkpoint (env step 300, the buffer has wrapped)."""
    injected = [sys.executable, str(Path(__file__).with_name("fault_injection.py")), point, "3"]
    command = [*injected, "train", "quick", *TINY, *WRAPPING, f"logging.root={tmp_path}"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=1200)
    assert done.returncode == -signal.SIGKILL, done.stderr[-2000:]
    (run_dir,) = tmp_path.glob("quick/*")
    state = load_checkpoint(run_dir / CHECKPOINT_FILE)
    assert state["step"] == step
    listed = {shard["name"] for shard in state["replay_buffer"]["shards"]}
    assert left in _names(run_dir / REPLAY_DIR) and left not in listed
    assert main(["train", "--resume", str(run_dir), "total_steps=400"]) == 0
    compare_with_straight(straight, run_dir, total=400)
    final = load_checkpoint(run_dir / CHECKPOINT_FILE)["replay_buffer"]["shards"]
    assert _names(run_dir / REPLAY_DIR) == sorted(shard["name"] for shard in final)


def test_resume_with_a_changed_shard_is_one_line_exit_2(
    straight: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run_dir = Path(shutil.copytree(straight, tmp_path / "run"))
    before = {path: path.read_bytes() for path in run_dir.rglob("*") if path.is_file()}
    shard = sorted((run_dir / REPLAY_DIR).iterdir())[0]
    content = bytearray(shard.read_bytes())
    content[-100] ^= 1
    shard.write_bytes(bytes(content))
    assert main(["train", "--resume", str(run_dir), "total_steps=500"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"checksum mismatch: replay shard {shard} is not the file" in err[0]
    after = {path: path.read_bytes() for path in run_dir.rglob("*") if path.is_file()}
    for files in (before, after):  # the lock holds the last pid; the shard is the damage
        del files[run_dir / "run.lock"], files[shard]
    assert after == before  # nothing else was touched


# ------------------------------------------------------------ disk space, bench
Usage = collections.namedtuple("Usage", "total used free")


def test_sizes_are_given_in_a_unit_that_shows_the_number() -> None:
    cases = {0: "0 B", 999: "999 B", 1000: "1.00 kB", 1_500_000: "1.50 MB", 3.2e9: "3.20 GB",
             999_999_999: "1000.00 MB", 7e15: "7.00 PB", 8e18: "8000.00 PB"}  # fmt: skip
    assert {count: format_bytes(count) for count in cases} == cases


@pytest.mark.parametrize("variant", ["TQC", "SAC", "QTTD3"])
def test_network_bytes_bound_the_checkpointed_networks(variant: str, tmp_path: Path) -> None:
    """The count from the config against a real checkpoint's state, after updates."""
    config = tiny_config(tmp_path, f"variant={variant}", "total_steps=40", "replay.batch_size=16")
    run_dir = train(config, run_dir=tmp_path / "run").run_dir
    state = load_checkpoint(run_dir / CHECKPOINT_FILE)["algorithm"]
    real = sum(leaf.numel() * leaf.element_size() for leaf in tree_leaves(state)
               if isinstance(leaf, torch.Tensor))  # fmt: skip
    assert real <= network_bytes(config, 11, 3) <= 1.5 * real


def test_train_warns_in_one_line_when_the_disk_cannot_hold_the_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    config = tiny_config(tmp_path, "replay.capacity=1000000", "total_steps=2000000")
    assert disk_space_warning(config) is None  # this disk holds 1M Hopper transitions
    monkeypatch.setattr(rundir.shutil, "disk_usage", lambda path: Usage(0, 0, 1000))
    warning = disk_space_warning(config)
    assert warning.startswith(f"{tmp_path} has 1.00 kB free, but this run's replay shards")
    assert "need up to 115." in warning and " MB (1000200 transitions of 115 bytes" in warning
    assert "1000200 transitions of 115 bytes" in warning  # C + 2 blocks; 25 float32, 3 bool, index
    assert main(["train", "quick", *TINY, f"logging.root={tmp_path}", "total_steps=100"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"tqc-rl train: warning: {tmp_path} has 1.00 kB")


def test_bench_runs_small_and_the_shards_write_less(tmp_path: Path, capsys) -> None:
    argv = ["--transitions", "3000", "--new", "1000", "--env", "Hopper-v5", f"--dir={tmp_path}"]
    assert checkpoint_cost.main([*argv, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    inline, shards = summary["results"]
    assert inline["way"] == "inline" and shards["way"] == "shards"
    assert inline["resumed_exactly"] and shards["resumed_exactly"]
    shard_bytes = 1000 * summary["bytes_per_transition"]
    assert shards["bytes_written"] < inline["bytes_written"] - shard_bytes  # 2000 fewer at least
    assert not any(tmp_path.iterdir())  # its files are deleted

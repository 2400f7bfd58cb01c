"""Fault injection: what each fault may cost a run, the line it prints and its exit code.

| fault                               | promise                                         | exit |
|-------------------------------------|-------------------------------------------------|------|
| runs started in the same second     | one directory each, only its own rows           | 0    |
| a run directory held by a process   | refused, its files untouched; free once it dies | 3    |
| a full disk during a checkpoint     | one line, no temp file, previous one resumable  | 4    |
| a NaN/Inf observation or reward     | stop before storing it (or reset and count)     | 1    |
| a checkpoint changed after writing  | refused with one line                           | 2    |
| a crash between file and checksum   | the file in place verifies                      | -    |
| kill -9, a crash during a write     | the steps since the last checkpoint, exactly    | -    |
| SIGTERM                             | nothing: a checkpoint is saved                  | 143  |
| a NaN loss, a bad checkpoint file   | in test_train_resume.py                         | 1, 2 |
"""

from __future__ import annotations

import errno
import io
import json
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path

import pytest
import torch
from tensordict import TensorDictBase
from test_train_resume import TINY, TOTAL, compare_with_straight, stored_replay, tiny_config
from torchrl.envs import Transform, TransformedEnv

from tqc_rl.cli import EXIT_RUN_IN_USE, EXIT_WRITE_FAILED, main
from tqc_rl.envs import gymnasium_env, make_env
from tqc_rl.sweep.trial import run_trial
from tqc_rl.train import checkpoint, loop, rundir
from tqc_rl.train.checkpoint import (
    CheckpointError,
    checksum_path,
    load_checkpoint,
    recorded_digests,
    save_checkpoint,
)
from tqc_rl.train.config import config_to_dict
from tqc_rl.train.loop import NonFiniteTransitionError, Trainer, resume, train
from tqc_rl.train.rundir import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    EVALUATIONS_FILE,
    SUMMARY_FILE,
    RunLockedError,
    new_run_dir,
)

TQC_RL = str(Path(sys.executable).with_name("tqc-rl"))  # the console script
CHECKPOINT_FILES = ["checkpoint.pt", "checkpoint.pt.sha256"]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished 100-step run; tests copy it before damaging it."""
    root = tmp_path_factory.mktemp("small")
    return train(tiny_config(root, "total_steps=100"), run_dir=root / "run").run_dir


def copy_run(run_dir: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(run_dir, tmp_path / "run"))


def snapshot(run_dir: Path) -> dict[str, bytes]:
    """Every file under ``run_dir`` and its bytes."""
    return {str(p.relative_to(run_dir)): p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}


# ------------------------------------------------------ 1. concurrent run directories
class _SameSecond(datetime):
    @classmethod
    def now(cls, tz=None) -> datetime:
        return datetime(2026, 1, 2, 3, 4, 5)


def _claim_run_dir(config, barrier, queue) -> None:
    barrier.wait()
    run_dir = new_run_dir(config)
    (run_dir / f"{os.getpid()}.owner").touch()
    queue.put((str(run_dir), os.getpid()))


def test_runs_started_in_the_same_second_get_their_own_directories(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(rundir, "datetime", _SameSecond)
    config = tiny_config(tmp_path)
    context = multiprocessing.get_context("fork")  # the children inherit the frozen clock
    barrier, queue = context.Barrier(8), context.Queue()
    workers = [context.Process(target=_claim_run_dir, args=(config, barrier, queue))
               for _ in range(8)]  # fmt: skip
    for worker in workers:
        worker.start()
    claims = [queue.get(timeout=60) for _ in workers]
    for worker in workers:
        worker.join(timeout=60)
    assert len({run_dir for run_dir, _ in claims}) == 8
    for run_dir, pid in claims:
        assert [p.name for p in Path(run_dir).iterdir()] == [f"{pid}.owner"]
    names = sorted(Path(run_dir).name for run_dir, _ in claims)
    assert names == ["20260102-030405-seed3", *(f"20260102-030405-seed3-{k}" for k in range(1, 8))]


def test_concurrent_train_commands_write_only_their_own_rows(tmp_path: Path) -> None:
    command = [TQC_RL, "train", "quick", *TINY, f"logging.root={tmp_path}", "total_steps=100",
               "seed=0"]  # fmt: skip
    processes = [subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
                 for _ in range(3)]  # fmt: skip
    outputs = [process.communicate(timeout=300) for process in processes]
    assert [process.returncode for process in processes] == [0, 0, 0], outputs
    run_dirs = sorted(tmp_path.glob("quick/*"))
    printed = sorted(out.decode().split(", run ")[-1].strip() for out, _ in outputs)
    assert printed == [str(path) for path in run_dirs] and len(run_dirs) == 3
    for run_dir in run_dirs:
        rows = (run_dir / "metrics" / "scalars" / "train" / "loss_qvalue.csv").read_text()
        assert [line.split(",")[0] for line in rows.splitlines()] == ["50", "100"]
        assert (run_dir / EVALUATIONS_FILE).read_text().count("\n") == 1


@contextmanager
def held_elsewhere(run_dir: Path) -> Iterator[subprocess.Popen]:
    """Another process holding ``run_dir``'s lock until the block ends (then kill -9)."""
    code = ("import sys\nfrom tqc_rl.train.rundir import hold_run\n"
            "with hold_run(sys.argv[1]):\n"
            "    print('held', flush=True)\n    sys.stdin.read()")  # fmt: skip
    process = subprocess.Popen([sys.executable, "-c", code, str(run_dir)], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert process.stdout.readline() == "held\n"
        yield process
    finally:
        process.kill()
        process.wait()


def test_a_held_run_is_refused_untouched_and_free_after_kill_9(
    small_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run_dir = copy_run(small_run, tmp_path)
    with held_elsewhere(run_dir) as holder:
        before = snapshot(run_dir)
        assert main(["train", "--resume", str(run_dir), "total_steps=200"]) == EXIT_RUN_IN_USE
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"tqc-rl train: {run_dir} is in use by another process (pid {holder.pid}); "
                       "it is left as it is"]  # fmt: skip
        with pytest.raises(RunLockedError):
            train(tiny_config(tmp_path), run_dir=run_dir)
        assert snapshot(run_dir) == before
    assert main(["train", "--resume", str(run_dir), "total_steps=200"]) == 0
    assert load_checkpoint(run_dir / CHECKPOINT_FILE)["step"] == 200


def test_a_sweep_trial_leaves_a_run_held_elsewhere(tmp_path: Path) -> None:
    run_dir = tmp_path / "seed0"  # a run still writing its first steps: no checkpoint yet
    run_dir.mkdir()
    (run_dir / CONFIG_FILE).write_text("{}")
    (run_dir / EVALUATIONS_FILE).write_text("100,-1.0,0.0\n")
    config = config_to_dict(tiny_config(tmp_path))
    with held_elsewhere(run_dir):
        before = snapshot(run_dir)
        with pytest.raises(RunLockedError, match="in use by another process"):
            run_trial({"run": {"run_dir": str(run_dir), "config": config}})
        assert snapshot(run_dir) == before  # not emptied as a start that saved no checkpoint


@pytest.mark.xdist_group("ray_sweep")
def test_a_second_sweep_reports_a_run_in_use(tmp_path: Path) -> None:
    from test_sweep import TINY as SWEEP_TINY

    run_dir = tmp_path / "quick" / "quick" / "Pendulum-v1" / "seed0"
    with held_elsewhere(run_dir):
        command = [TQC_RL, "sweep", "quick", *SWEEP_TINY, "--seeds", "0", "--num-cpus", "1",
                   "--results", str(tmp_path)]  # fmt: skip
        sweep = subprocess.run(command, capture_output=True, text=True, timeout=600)
        assert sweep.returncode == EXIT_RUN_IN_USE, sweep.stderr[-2000:]
        assert "0 failed, 0 left to resume, 1 in use by another process" in sweep.stdout
        assert [path.name for path in run_dir.iterdir()] == [rundir.LOCK_FILE]


# ----------------------------------------------------------------- 2. a full disk
class _FullDisk(io.FileIO):
    """A file whose writes fail with ENOSPC once ``limit`` bytes are written."""

    limit = 0

    def write(self, data) -> int:
        if self.tell() + len(data) > self.limit:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return super().write(data)


def test_enospc_part_way_keeps_the_previous_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    saves = []

    def fake_open(path, mode="r", *args, **kwargs):
        if Path(path).name == ".checkpoint.pt.tmp" and mode == "wb":
            saves.append(path)
            if len(saves) == 2:  # the second checkpoint, at env step 200, hits a full disk
                _FullDisk.limit = (tmp_path / "run" / CHECKPOINT_FILE).stat().st_size // 2
                return _FullDisk(path, "wb")
        return open(path, mode, *args, **kwargs)

    monkeypatch.setattr(checkpoint, "open", fake_open, raising=False)
    argv = ["train", "quick", *TINY, f"logging.root={tmp_path}", "total_steps=300"]
    monkeypatch.setattr(loop, "new_run_dir", lambda config: Path(tmp_path / "run"))
    assert main(argv) == EXIT_WRITE_FAILED
    err = capsys.readouterr().err.strip().splitlines()
    path = tmp_path / "run" / CHECKPOINT_FILE
    assert err == [f"tqc-rl train: cannot write checkpoint {path}: the disk is full (no space "
                   "left on device); the previous checkpoint is kept"]  # fmt: skip
    assert sorted(p.name for p in path.parent.iterdir()) == CHECKPOINT_FILES  # no temp file
    assert load_checkpoint(path)["step"] == 100 and len(recorded_digests(path)) == 1
    monkeypatch.undo()
    assert resume(tmp_path / "run").status == "completed"
    steps = [int(line.split(",")[0]) for line in (tmp_path / "run" / EVALUATIONS_FILE).open()]
    assert steps == [100, 200, 300]


@pytest.fixture
def tmpfs(tmp_path: Path) -> Iterator[Path]:
    """A 64 MB tmpfs (root only; the test is skipped where mounting is not allowed)."""
    mount = tmp_path / "tmpfs"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(mount)],
                          capture_output=True, text=True)  # fmt: skip
    if done.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip() or done.returncode}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=True)


def test_a_really_full_disk_gives_one_line_and_the_run_resumes(
    tmpfs: Path, capsys: pytest.CaptureFixture
) -> None:
    run_dir = tmpfs / "run"
    quick = ["logging.progress_bar=false", "eval.episodes=1", "checkpoint.interval=100"]
    config = tiny_config(tmpfs, "networks.actor_cells=64,64", "networks.critic_cells=64,64",
                         "total_steps=100", *quick)  # fmt: skip
    train(config, run_dir=run_dir)
    path = run_dir / CHECKPOINT_FILE
    size = path.stat().st_size
    stat = os.statvfs(tmpfs)
    filler = tmpfs / "filler"  # leave room for the logs up to step 200, not for a checkpoint
    with open(filler, "wb") as file:
        os.posix_fallocate(file.fileno(), 0, stat.f_bavail * stat.f_frsize - size // 2)
    before = path.read_bytes()
    assert main(["train", "--resume", str(run_dir), "total_steps=200"]) == EXIT_WRITE_FAILED
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"cannot write checkpoint {path}: the disk is full" in err[0]
    assert sorted(p.name for p in path.parent.iterdir()) == CHECKPOINT_FILES  # no temp file
    assert path.read_bytes() == before and load_checkpoint(path)["step"] == 100
    filler.unlink()
    assert main(["train", "--resume", str(run_dir), "total_steps=200"]) == 0
    assert load_checkpoint(path)["step"] == 200


# --------------------------------------------------- 3. a poisoned simulator state
class PoisonStep(Transform):
    """Writes NaN into ``("next", key)`` of the ``at``-th env step; counts the steps."""

    def __init__(self, key: str, at: int) -> None:
        super().__init__(in_keys=[], out_keys=[])
        self.key, self.at, self.calls = key, at, 0

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self.calls += 1
        if self.calls == self.at:
            next_tensordict[self.key][..., 0] = float("nan")
        return next_tensordict


class PoisonedEnv:
    """``make_env`` whose first env (the loop's training env) is poisoned by ``PoisonStep``."""

    def __init__(self, key: str, at: int) -> None:
        self.poison, self.built = PoisonStep(key, at), 0

    def __call__(self, *args, **kwargs) -> TransformedEnv:
        env = make_env(*args, **kwargs)
        self.built += 1
        if self.built == 1:
            env.append_transform(self.poison)
        return env


@pytest.mark.parametrize("key", ["observation", "reward"])
def test_non_finite_env_output_stops_before_the_buffer(
    key: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.setattr(loop, "make_any_env", PoisonedEnv(key, at=150))
    with pytest.raises(NonFiniteTransitionError, match=rf"non-finite {key} from Hopper-v5 at "
                       r"env step 150; stopped before storing it, .*\(env step 100\)"):  # fmt: skip
        train(tiny_config(tmp_path), run_dir=tmp_path / "run")
    state = load_checkpoint(tmp_path / "run" / CHECKPOINT_FILE)
    assert state["step"] == 100
    monkeypatch.setattr(loop, "make_any_env", PoisonedEnv(key, at=150))
    monkeypatch.setattr(loop, "new_run_dir", lambda config: Path(tmp_path / "cli"))
    assert main(["train", "quick", *TINY, f"logging.root={tmp_path}"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"non-finite {key}" in err[0] and "(env step 100)" in err[0]


def test_non_finite_env_output_can_reset_the_episode(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    poisoned = PoisonedEnv("reward", at=150)
    monkeypatch.setattr(loop, "make_any_env", poisoned)
    result = train(tiny_config(tmp_path, "env.non_finite=reset"), run_dir=tmp_path / "run")
    assert result.status == "completed" and result.step == 300
    assert poisoned.poison.calls == 301  # the poisoned step is not counted
    assert json.loads((tmp_path / "run" / SUMMARY_FILE).read_text())["non_finite_resets"] == 1
    state = load_checkpoint(tmp_path / "run" / CHECKPOINT_FILE)
    buffer = stored_replay(tmp_path / "run")
    stored = buffer.data[: len(buffer)].to_dict()
    assert state["non_finite_resets"] == 1
    assert all(torch.isfinite(value).all() for value in _leaves(stored))
    counted = tmp_path / "run" / "metrics" / "scalars" / "train" / "non_finite_resets.csv"
    assert counted.read_text().splitlines() == ["149,1.0"]


def test_a_non_finite_step_resets_only_its_env(tmp_path: Path, monkeypatch) -> None:
    """env.num_envs=2: the first env's 150th step is dropped and that env restarts; the
    other env goes on, and every iteration still stores one transition per env."""
    poisoned = PoisonedEnv("reward", at=150)
    monkeypatch.setattr(loop, "make_any_env", poisoned)
    config = tiny_config(tmp_path, "env.non_finite=reset", "env.num_envs=2")
    assert train(config, run_dir=tmp_path / "run").step == 300
    assert poisoned.poison.calls == 151  # 150 stored steps of the first env, one dropped
    buffer = stored_replay(tmp_path / "run")
    stored = buffer.data[: len(buffer)]
    assert len(buffer) == 300 and all(torch.isfinite(v).all() for v in _leaves(stored.to_dict()))
    first_env = stored[0::2]
    # the step after the dropped one is the first of a fresh episode: it does not continue
    # the stored step before it (149 of the first env's steps come before)
    assert not first_env["next", "done"][148]
    assert not torch.equal(first_env["observation"][149], first_env["next", "observation"][148])
    second_env = stored[1::2]  # goes on: each of its steps continues the one before
    continues = ~second_env["next", "done"][:-1].reshape(-1)
    assert torch.equal(second_env["observation"][1:][continues],
                       second_env["next", "observation"][:-1][continues])  # fmt: skip
    counted = tmp_path / "run" / "metrics" / "scalars" / "train" / "non_finite_resets.csv"
    assert counted.read_text().splitlines() == ["298,1.0"]


def test_a_non_finite_gymnasium_step_resets_its_episode(tmp_path: Path) -> None:
    """No TorchRL transform poisoned: a NaN observation from the Gymnasium env itself is
    dropped and its episode restarts."""
    trainer = Trainer(tiny_config(tmp_path, "env.non_finite=reset"), tmp_path / "run")
    try:
        gym_env = gymnasium_env(trainer.env)
        step, calls = gym_env.step, []

        def poisoned_step(action):
            observation, *rest = step(action)
            calls.append(1)
            if len(calls) == 150:
                observation = observation * float("nan")
            return observation, *rest

        gym_env.step = poisoned_step
        trainer.run()
        assert trainer.step == TOTAL and len(calls) == TOTAL + 1
        assert trainer.record.non_finite_resets == 1
        stored = trainer.buffer.data[: len(trainer.buffer)].to_dict()
        assert all(torch.isfinite(value).all() for value in _leaves(stored))
    finally:
        trainer.close()


def _leaves(tree: dict) -> Iterator[torch.Tensor]:
    for value in tree.values():
        if isinstance(value, dict):
            yield from _leaves(value)
        elif value.is_floating_point():
            yield value


def test_bad_non_finite_policy_is_one_line(capsys: pytest.CaptureFixture, tmp_path) -> None:
    assert main(["train", "quick", "env.non_finite=ignore", f"logging.root={tmp_path}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["tqc-rl train: error: env.non_finite must be one of stop, reset, got 'ignore'"]
    assert not any(tmp_path.iterdir())


# ------------------------------------------------------ 4. verified checkpoints
def test_a_flipped_byte_is_refused(
    small_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run_dir = copy_run(small_run, tmp_path)
    path = run_dir / CHECKPOINT_FILE
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(data)
    torch.load(path, weights_only=True)  # torch itself does not notice
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_checkpoint(path)
    before = snapshot(run_dir)
    assert main(["train", "--resume", str(run_dir), "total_steps=200"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"tqc-rl train: error: checksum mismatch: {path} is not the file that was "
                   "written (its SHA-256 is not the one in checkpoint.pt.sha256); it was changed "
                   "or copied partially"]  # fmt: skip
    assert snapshot(run_dir) == before


def test_a_missing_checksum_is_refused_and_sha256sum_restores_trust(
    small_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run_dir = copy_run(small_run, tmp_path)
    path = run_dir / CHECKPOINT_FILE
    folder = path.parent
    assert subprocess.run(["sha256sum", "-c", "checkpoint.pt.sha256"], cwd=folder).returncode == 0
    checksum_path(path).unlink()
    assert main(["eval", str(run_dir), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "checksum file checkpoint.pt.sha256 is missing" in err[0]
    subprocess.run("sha256sum checkpoint.pt > checkpoint.pt.sha256", shell=True, cwd=folder,
                   check=True)  # fmt: skip
    assert load_checkpoint(path)["step"] == 100


class _Crash(BaseException):
    """The process dying at this point."""


@pytest.mark.parametrize("crash_at", ["before replacing the file", "before the last record"])
def test_a_crash_between_file_and_checksum_leaves_a_verified_checkpoint(
    crash_at: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"step": 1, "weights": torch.ones(3)})
    if crash_at == "before replacing the file":
        real_replace = os.replace

        def replace(source, target):
            if Path(target) == path:
                raise _Crash
            real_replace(source, target)

        monkeypatch.setattr(os, "replace", replace)
    else:
        real_write = checkpoint.write_checksums
        calls = []

        def write_checksums(target, digests):
            calls.append(digests)
            if len(calls) == 2:
                raise _Crash
            real_write(target, digests)

        monkeypatch.setattr(checkpoint, "write_checksums", write_checksums)
    with pytest.raises(_Crash):
        save_checkpoint(path, {"step": 2, "weights": torch.zeros(3)})
    monkeypatch.undo()
    assert len(recorded_digests(path)) == 2  # the old and the new digest
    expected = 1 if crash_at == "before replacing the file" else 2
    assert load_checkpoint(path)["step"] == expected


# ------------------------------------------------------------- kill -9, SIGTERM
@pytest.fixture(scope="module")
def straight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``TOTAL`` steps in one go, the reference of the kill -9 test."""
    root = tmp_path_factory.mktemp("straight")
    return train(tiny_config(root), run_dir=root / "run").run_dir


def test_kill_9_then_resume_matches_straight_run(straight: Path, tmp_path: Path) -> None:
    command = [TQC_RL, "train", "quick", *TINY]
    command += [f"logging.root={tmp_path}", "total_steps=100000"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 600  # a guard against hanging, not a speed target
    try:
        while not list(tmp_path.glob(f"quick/*/{CHECKPOINT_FILE}")):
            assert process.poll() is None, process.stderr.read().decode()[-2000:]
            assert time.monotonic() < deadline, "no checkpoint within 600 s"
            time.sleep(0.05)
        time.sleep(0.1)  # let it run on past the checkpoint
        assert process.poll() is None
        process.send_signal(signal.SIGKILL)
        process.wait()
    finally:
        if process.poll() is None:
            process.kill()
    (run_dir,) = tmp_path.glob("quick/*")
    step = load_checkpoint(run_dir / CHECKPOINT_FILE)["step"]
    assert 100 <= step < TOTAL
    assert main(["train", "--resume", str(run_dir), f"total_steps={TOTAL}"]) == 0
    compare_with_straight(straight, run_dir)


def test_sigterm_saves_a_checkpoint_and_exits_cleanly(tmp_path: Path) -> None:
    command = [TQC_RL, "train", "quick", *TINY]
    command += [f"logging.root={tmp_path}", "total_steps=100000", "checkpoint.interval=100000"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 600  # a guard against hanging, not a speed target
    while not list(tmp_path.glob("quick/*/metrics/scalars/train/loss_qvalue.csv")):
        assert process.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    process.send_signal(signal.SIGTERM)
    out, err = process.communicate(timeout=60)
    assert process.returncode == 128 + signal.SIGTERM, err.decode()[-2000:]
    assert b"Traceback" not in err
    assert b"resume with: tqc-rl train --resume" in out
    (run_dir,) = tmp_path.glob("quick/*")
    assert load_checkpoint(run_dir / CHECKPOINT_FILE)["step"] >= 50


def test_interrupted_write_keeps_the_previous_checkpoint(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"step": 1, "weights": torch.ones(3)})

    def crash(fd: int) -> None:
        raise OSError("simulated crash during the write")

    monkeypatch.setattr(os, "fsync", crash)
    with pytest.raises(OSError, match="simulated crash"):
        save_checkpoint(path, {"step": 2, "weights": torch.zeros(3)})
    monkeypatch.undo()
    state = load_checkpoint(path)
    assert state["step"] == 1 and torch.equal(state["weights"], torch.ones(3))

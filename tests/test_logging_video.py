"""W&B logging and eval videos, really run: an offline W&B run read back from its ``.wandb``
file, and ``tqc-rl eval --video`` rendering headless to an MP4 read back frame by frame.

One tiny Hopper run (``logging.backend=wandb``) serves both; the commands run as
subprocesses, as a user runs them, so W&B finishes the run at exit and MuJoCo chooses its
OpenGL backend in a fresh process.
"""

from __future__ import annotations

import ctypes.util
import json
import os
import re
import struct
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import imageio
import pytest
import torch
import yaml
from test_train_recipes import SMOKE
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tqc_rl.envs import make_env
from tqc_rl.evaluation import EVAL_SEED_OFFSET, cpu_policy
from tqc_rl.train.rundir import CONFIG_FILE, EVALUATIONS_FILE, load_agent

pytestmark = pytest.mark.xdist_group("logging_video")  # one worker builds the run once

TQC_RL = str(Path(sys.executable).with_name("tqc-rl"))  # the console script
TINY = [*SMOKE, "seed=4", "env.id=Hopper-v5"]  # Hopper: MuJoCo renders, episodes end
DISPLAY_VARIABLES = ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL", "PYOPENGL_PLATFORM")


@pytest.fixture(scope="module")
def wandb_run(tmp_path_factory) -> Path:
    """A tiny Hopper run logged to W&B offline; no W&B file outside the temporary folder."""
    root = tmp_path_factory.mktemp("wandb")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("WANDB_MODE", "offline")
        patch.setenv("WANDB_SILENT", "true")
        for name in ("WANDB_DIR", "WANDB_CONFIG_DIR", "WANDB_CACHE_DIR", "WANDB_DATA_DIR"):
            patch.setenv(name, str(root / name.lower()))
        patch.delenv("WANDB_API_KEY", raising=False)
        for name in ("HTTP_PROXY", "HTTPS_PROXY", "http_proxy", "https_proxy"):
            patch.setenv(name, "http://127.0.0.1:9")  # any connection attempt fails fast
        argv = [TQC_RL, "train", "quick", *TINY, "logging.backend=wandb", f"logging.root={root}"]
        done = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    (run_dir,) = (root / "quick").iterdir()
    return run_dir


def wandb_records(path: Path) -> Iterator:
    """The records of a ``.wandb`` file, as W&B's own protobuf messages.

    The file is a LevelDB-style log (W&B's "transaction log"): a 7-byte header (``:W&B``,
    magic 0xBEE1, version 0), then 32 KiB blocks of chunks, each with a 7-byte header
    (CRC-32C, little-endian length, type: 1 full, 2 first, 3 middle, 4 last). wandb 0.31
    has no Python reader of its own any more (``wandb sync`` reads it in wandb-core).
    """
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    assert data[:7] == b":W&B\xe1\xbe\x00", data[:7]
    block, position, parts = 32 * 1024, 7, []
    while position + 7 <= len(data):
        left = block - position % block
        if left < 7:  # a block's tail too short for a chunk header is padding
            position += left
            continue
        _, length, kind = struct.unpack("<IHB", data[position : position + 7])
        chunk = data[position + 7 : position + 7 + length]
        position += 7 + length
        if kind == 0:
            continue
        assert kind in (1, 2, 3, 4) and len(chunk) == length, (kind, position)
        parts.append(chunk)
        if kind in (1, 4):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(b"".join(parts))
            parts = []
            yield record
    assert not parts, "the file ends inside a record"


def test_wandb_offline_run_holds_the_config_and_the_metrics(wandb_run: Path) -> None:
    (offline,) = (wandb_run / "wandb").glob("offline-run-*")
    (log_file,) = offline.glob("run-*.wandb")
    assert (offline / "files" / "requirements.txt").is_file()
    records = list(wandb_records(log_file))
    kinds = [record.WhichOneof("record_type") for record in records]
    assert kinds[-1] == "exit" and records[-1].exit.exit_code == 0  # finished at exit

    (run,) = [record.run for record in records if record.WhichOneof("record_type") == "run"]
    assert run.display_name == f"quick-{wandb_run.name}" and run.project == "tqc-rl"
    logged_config = {item.key: json.loads(item.value_json) for item in run.config.update}
    saved = yaml.safe_load((wandb_run / CONFIG_FILE).read_text())
    assert {key: logged_config[key] for key in saved} == saved  # the resolved config
    assert logged_config["recipe"] == "quick" and logged_config["seed"] == 4
    assert logged_config["env"]["id"] == "Hopper-v5"

    history = [
        {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in items}
        for items in (r.history.item for r in records if r.WhichOneof("record_type") == "history")
    ]
    evaluations = [
        (row["eval/step"], row["eval/return_mean"]) for row in history if "eval/return_mean" in row
    ]
    expected = [
        (int(step), float(mean))
        for step, mean, _ in (
            line.split(",") for line in (wandb_run / EVALUATIONS_FILE).read_text().splitlines()
        )
    ]
    assert [step for step, _ in evaluations] == [50, 100] == [step for step, _ in expected]
    assert [mean for _, mean in evaluations] == pytest.approx([mean for _, mean in expected])
    assert any("train/loss_qvalue" in row for row in history)
    assert any("time/env_steps_per_s" in row for row in history)


def first_eval_episode(run_dir: Path) -> tuple[int, float, tuple[int, int]]:
    """Steps and return of the run's first evaluation episode, computed here without
    rendering, and the environment's render size (height, width)."""
    agent = load_agent(run_dir)
    env = make_env(agent.config.env.id, seed=agent.config.seed + EVAL_SEED_OFFSET)
    policy = cpu_policy(agent.policy, torch.device("cpu"))
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(10_000, policy=policy, break_when_any_done=True)
    size = env.base_env._env.unwrapped.height, env.base_env._env.unwrapped.width
    env.close()
    return rollout.shape[0], rollout["next", "reward"].sum().item(), size


def headless_environment() -> dict[str, str]:
    """This process's environment without a display or a chosen OpenGL backend."""
    return {key: value for key, value in os.environ.items() if key not in DISPLAY_VARIABLES}


@pytest.mark.skipif(
    not sys.platform.startswith("linux")
    or not (ctypes.util.find_library("EGL") or ctypes.util.find_library("OSMesa")),
    reason="no headless OpenGL library (Debian: apt-get install libegl1 libegl-mesa0 "
    "libgl1-mesa-dri libopengl0, or libosmesa6); .ci/run installs them",
)
def test_eval_video_renders_the_episode_headless_to_mp4(wandb_run: Path) -> None:
    steps, episode_return, (height, width) = first_eval_episode(wandb_run)
    argv = [TQC_RL, "eval", str(wandb_run), "--episodes", "1", "--video"]
    done = subprocess.run(
        argv, capture_output=True, text=True, timeout=600, env=headless_environment()
    )
    assert done.returncode == 0, done.stderr
    evaluation, wrote = done.stdout.strip().splitlines()[-2:]
    assert f"return {episode_return:.1f} +- 0.0 over 1 episodes" in evaluation
    path = wandb_run / "videos" / "eval.mp4"
    match = re.fullmatch(
        rf"wrote {re.escape(str(path))}: one episode, (\d+) steps, return (\S+); (\d+) frames "
        rf"{width}x{height} at 125 fps \(MUJOCO_GL=(egl|osmesa)\)",
        wrote,
    )
    assert match, wrote
    assert int(match[1]) == steps and match[2] == f"{episode_return:.1f}"
    assert int(match[3]) == steps + 1  # the reset state, then one frame per step
    assert not (wandb_run / "videos" / "eval.gif").exists()

    with path.open("rb") as file:
        assert file.read(12)[4:8] == b"ftyp"  # an ISO base media (MP4) file
    reader = imageio.get_reader(path, format="FFMPEG")
    meta = reader.get_meta_data()
    assert meta["codec"] == "h264" and meta["fps"] == 125 and meta["size"] == (width, height)
    frames = [frame for frame in reader]
    reader.close()
    assert len(frames) == steps + 1 == reader.count_frames()
    assert all(frame.shape == (height, width, 3) for frame in frames)
    assert frames[0].std() > 10  # a rendered scene, not a blank frame
    assert abs(frames[0].astype(float) - frames[-1].astype(float)).mean() > 1  # it moved

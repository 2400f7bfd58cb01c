"""What one checkpoint costs with a full replay buffer: the storage inline vs replay shards.

Fills a replay buffer of capacity ``--transitions`` with that many synthetic transitions of
``--env``'s shapes (``TRANSITION_KEYS``; Humanoid-v5: observation 348 float32, action 17
float32, reward, done, terminated, truncated), builds the paper's TQC networks and Adam
states for that env, then writes ``--new`` more transitions and measures the checkpoint
after them, two ways:

- ``inline``: the filled storage in checkpoint.pt (:func:`inline_replay_state` +
  ``save_checkpoint``), as checkpoints held it before the shards;
- ``shards``: today's path, :class:`~tqc_rl.train.replay_store.ReplayShards` (the new block's
  shard, then checkpoint.pt without the storage, then the deletion of the block that is now
  overwritten); the earlier blocks were written by a first checkpoint, not measured.

For each: seconds, bytes written (``wchar`` of ``/proc/self/io``: every ``write()``), the peak
extra RSS (``VmHWM``, reset just before, minus ``VmRSS`` before), and the resume: reading
the files back into a new buffer (their page cache dropped first with ``posix_fadvise``, so
they come from the disk), checked against the original. Each way runs in its own process,
under a temporary folder in ``--dir``, deleted afterwards. Not a test.

    python -m bench.checkpoint_cost [--transitions 1000000] [--new 50000] [--dir DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from tqc_rl.envs import TRANSITION_KEYS, make_env
from tqc_rl.replay import UniformReplayBuffer
from tqc_rl.train.algorithms import EnvSpecs, build_algorithm
from tqc_rl.train.checkpoint import load_checkpoint, rng_state, save_checkpoint
from tqc_rl.train.config import apply_overrides
from tqc_rl.train.recipes import get_recipe
from tqc_rl.train.replay_store import ReplayShards
from tqc_rl.train.rundir import transition_bytes

WAYS = ("inline", "shards")
CHUNK = 10_000  # transitions generated at a time


def inline_replay_state(buffer: UniformReplayBuffer) -> dict[str, Any]:
    """``buffer.state_dict()`` with its filled slots, copied, inline.

    The filled part is copied: ``torch.save`` of a slice (a view) would write the whole
    underlying storage, capacity included.
    """
    filled = None if buffer.data is None else buffer.data[: len(buffer)].clone().to_dict()
    return {"buffer": buffer.state_dict(), "filled": filled}


def load_inline_replay_state(buffer: UniformReplayBuffer, state: dict[str, Any]) -> None:
    """Inverse of :func:`inline_replay_state`."""
    if state["filled"] is not None:
        data = TensorDict(state["filled"], batch_size=[min(state["buffer"]["write_count"],
                                                           buffer.capacity)])  # fmt: skip
        buffer.put(torch.arange(data.shape[0]), data)
    buffer.load_state_dict(state["buffer"])


def _status(field: str) -> int:
    """A ``/proc/self/status`` memory field in bytes."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1]) * 1024
    raise KeyError(field)


def _written() -> int:
    for line in Path("/proc/self/io").read_text().splitlines():
        if line.startswith("wchar:"):
            return int(line.split()[1])
    raise KeyError("wchar")


def _drop_page_cache(root: Path) -> None:
    for path in root.rglob("*"):
        if path.is_file():
            descriptor = os.open(path, os.O_RDONLY)
            try:
                os.posix_fadvise(descriptor, 0, 0, os.POSIX_FADV_DONTNEED)
            finally:
                os.close(descriptor)


def _fill(buffer: UniformReplayBuffer, fake: TensorDict, count: int, seed: int) -> None:
    """``buffer.extend`` ``count`` random transitions shaped like ``fake``'s keys."""
    generator = torch.Generator().manual_seed(seed)
    for done in range(0, count, CHUNK):
        size = min(CHUNK, count - done)
        chunk = TensorDict({}, batch_size=[size])
        for key in TRANSITION_KEYS:
            shape, dtype = (size, *fake[key].shape), fake[key].dtype
            if dtype == torch.bool:
                chunk[key] = torch.rand(shape, generator=generator) < 0.01
            else:
                chunk[key] = torch.randn(shape, generator=generator).to(dtype)
        buffer.extend(chunk)


def _fingerprint(buffer: UniformReplayBuffer) -> list[float]:
    """Sums of every stored leaf, in slot order, and the cursor: what a resume must match."""
    filled = buffer.data[: len(buffer)]
    sums = [filled.get(key).sum(dtype=torch.float64).item() for key in TRANSITION_KEYS]
    weights = torch.arange(len(buffer), dtype=torch.float64)
    order = (filled.get("observation")[:, 0].double() * weights).sum().item()
    return [*sums, order, float(buffer.write_count % buffer.capacity)]


def measure(way: str, env_id: str, transitions: int, new: int, root: Path) -> dict[str, Any]:
    """One checkpoint and its resume, ``way`` in :data:`WAYS`, in files under ``root``."""
    config = apply_overrides(get_recipe("humanoid").build()[0], [f"env.id={env_id}"])
    env = make_env(env_id, seed=0)
    fake = env.fake_tensordict()
    specs = EnvSpecs(env.observation_spec["observation"].shape[-1], env.action_spec)
    env.close()
    networks = build_algorithm(config, specs).updater.state_dict()
    buffer = UniformReplayBuffer(transitions, batch_size=256)
    shards = ReplayShards(root / "replay", new)
    checkpoint = root / "checkpoints" / "checkpoint.pt"
    _fill(buffer, fake, transitions, seed=0)
    if way == "shards":  # the earlier checkpoints: every block so far is in a shard
        save_checkpoint(checkpoint, {"algorithm": networks, "replay": shards.state_dict(buffer)})
        shards.commit()
    _fill(buffer, fake, new, seed=1)
    expected = _fingerprint(buffer)

    Path("/proc/self/clear_refs").write_text("5")  # VmHWM := VmRSS
    rss, written, start = _status("VmRSS"), _written(), time.perf_counter()
    if way == "inline":
        replay = inline_replay_state(buffer)
    else:
        replay = shards.state_dict(buffer)
    save_checkpoint(checkpoint, {"algorithm": networks, "replay": replay, "rng": rng_state()})
    if way == "shards":
        shards.commit()
    seconds = time.perf_counter() - start
    written, peak = _written() - written, _status("VmHWM") - rss
    del replay
    disk = sum(path.stat().st_size for path in root.rglob("*") if path.is_file())

    del buffer  # the resume builds its own
    _drop_page_cache(root)
    start = time.perf_counter()
    state = load_checkpoint(checkpoint)
    resumed = UniformReplayBuffer(transitions, batch_size=256)
    if way == "inline":
        load_inline_replay_state(resumed, state["replay"])
    else:
        ReplayShards(root / "replay", new).load_state_dict(resumed, state["replay"])
    resume_seconds = time.perf_counter() - start
    return {
        "way": way,
        "seconds": seconds,
        "bytes_written": written,
        "peak_extra_rss_bytes": peak,
        "disk_bytes": disk,
        "resume_seconds": resume_seconds,
        "resumed_exactly": _fingerprint(resumed) == expected,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transitions", type=int, default=1_000_000)
    parser.add_argument("--new", type=int, default=50_000, help="transitions since the last")
    parser.add_argument("--env", default="Humanoid-v5")
    parser.add_argument("--dir", default=tempfile.gettempdir(), help="where to write")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--way", choices=WAYS, help=argparse.SUPPRESS)  # one child process
    args = parser.parse_args(argv)
    if not 0 < args.new <= args.transitions:
        parser.error(f"--new must be in 1..--transitions ({args.transitions}), got {args.new}")
    if args.way is not None:
        with tempfile.TemporaryDirectory(dir=args.dir) as root:
            result = measure(args.way, args.env, args.transitions, args.new, Path(root))
        print(json.dumps(result))
        return 0
    env = make_env(args.env, seed=0)
    per_transition = transition_bytes(env)
    env.close()
    results = []
    for way in WAYS:
        command = [sys.executable, "-m", "bench.checkpoint_cost", "--way", way]
        command += ["--transitions", str(args.transitions), "--new", str(args.new)]
        command += ["--env", args.env, "--dir", args.dir]
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        if done.returncode:
            sys.stderr.write(done.stderr)
            return done.returncode
        results.append(json.loads(done.stdout.strip().splitlines()[-1]))
    summary = {
        "env": args.env,
        "transitions": args.transitions,
        "new": args.new,
        "bytes_per_transition": per_transition,
        "results": results,
        "cost_ratio_seconds": results[1]["seconds"] / results[0]["seconds"],
        "cost_ratio_bytes": results[1]["bytes_written"] / results[0]["bytes_written"],
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"{args.env}, {args.transitions} stored + {args.new} new transitions "
          f"of {per_transition} bytes")  # fmt: skip
    print(f"{'way':8} {'seconds':>8} {'written MB':>11} {'peak RSS MB':>12} "
          f"{'disk MB':>9} {'resume s':>9} exact")  # fmt: skip
    for r in results:
        print(f"{r['way']:8} {r['seconds']:8.2f} {r['bytes_written'] / 1e6:11.1f} "
              f"{r['peak_extra_rss_bytes'] / 1e6:12.1f} {r['disk_bytes'] / 1e6:9.1f} "
              f"{r['resume_seconds']:9.2f} {r['resumed_exactly']}")  # fmt: skip
    print(f"shards / inline: {summary['cost_ratio_seconds']:.3f} of the seconds, "
          f"{summary['cost_ratio_bytes']:.3f} of the bytes")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

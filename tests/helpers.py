"""What several test modules share: random transition batches, the overrides of tiny runs,
and the check that a command-line parser refuses bad input in one line."""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

# A run of seconds: small buffer and batch, an evaluation, a log and a checkpoint every few
# dozen steps, one thread, eager updates (compilation costs tens of seconds; the compiled
# path has its own tests).
TINY_RUN: dict[str, object] = {
    "total_steps": 100,
    "networks.actor_cells": 8,
    "networks.critic_cells": 8,
    "replay.batch_size": 16,
    "replay.capacity": 200,
    "eval.interval": 50,
    "eval.episodes": 1,
    "logging.interval": 25,
    "checkpoint.interval": 50,
    "logging.progress_bar": "false",
    "num_threads": 1,
    "optim.compile": "false",
}


def tiny_run(changes: Mapping[str, object] = {}, drop: tuple[str, ...] = ()) -> list[str]:
    """``key=value`` overrides: :data:`TINY_RUN` with ``changes`` applied, ``drop`` left out."""
    settings = {**TINY_RUN, **changes}
    return [f"{key}={value}" for key, value in settings.items() if key not in drop]


def transition_batch(
    batch: int,
    obs_dim: int,
    action_dim: int,
    *,
    seed: int = 0,
    terminated: torch.Tensor | None = None,
    truncated: torch.Tensor | None = None,
) -> TensorDict:
    """A random batch ``[batch]`` in TorchRL's layout, actions in ``[-1, 1]``, drawn from
    ``seed``; ``terminated`` and ``truncated`` ``[batch, 1]`` default to all ``False``."""
    generator = torch.Generator().manual_seed(seed)
    terminated = torch.zeros(batch, 1, dtype=torch.bool) if terminated is None else terminated
    truncated = torch.zeros(batch, 1, dtype=torch.bool) if truncated is None else truncated
    return TensorDict(
        {
            "observation": torch.randn(batch, obs_dim, generator=generator),
            "action": torch.rand(batch, action_dim, generator=generator) * 2 - 1,
            "next": {
                "observation": torch.randn(batch, obs_dim, generator=generator),
                "reward": torch.randn(batch, 1, generator=generator),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
        },
        batch_size=[batch],
    )


def outputs_from_one_seed(losses: Sequence[torch.nn.Module], batch: TensorDict, seed: int) -> list:
    """Each loss's output on its own copy of ``batch``, each drawn after ``manual_seed(seed)``
    (so the actor samples the same noise in every loss)."""
    outputs = []
    for loss in losses:
        torch.manual_seed(seed)
        outputs.append(loss(batch.clone()))
    return outputs


def assert_checkpoint_refused(main: Callable[[list[str]], int], run_dir: Path, saved: object,
                              message: str, capsys: pytest.CaptureFixture) -> None:  # fmt: skip
    """Write ``saved`` as ``run_dir``'s checkpoint with a valid checksum: loading it raises
    ``CheckpointError`` matching ``message``, ``tqc-rl train --resume`` and ``tqc-rl eval``
    of ``run_dir`` exit with code 2 and that one line, and the file is kept."""
    from tqc_rl.train.checkpoint import (
        CheckpointError,
        file_digest,
        load_checkpoint,
        write_checksums,
    )
    from tqc_rl.train.rundir import CHECKPOINT_FILE

    checkpoint = run_dir / CHECKPOINT_FILE
    checkpoint.parent.mkdir(parents=True)
    torch.save(saved, checkpoint)
    write_checksums(checkpoint, [file_digest(checkpoint)])  # intact: past the checksum
    content = checkpoint.read_bytes()
    with pytest.raises(CheckpointError, match=message):
        load_checkpoint(checkpoint)
    assert main(["train", "--resume", str(run_dir)]) == 2
    assert main(["eval", str(run_dir)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(re.search(message, line) for line in err), err
    assert checkpoint.read_bytes() == content


def assert_refused(main: Callable[[list[str]], object], argv: list[str], message: str,
                   capsys: pytest.CaptureFixture) -> None:  # fmt: skip
    """``main(argv)`` (an argparse command) exits with code 2 and one line on stderr that
    holds ``message``."""
    with pytest.raises(SystemExit) as raised:
        main(argv)
    assert raised.value.code == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and message in error

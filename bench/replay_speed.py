"""The training loop's replay writes and samples: UniformReplayBuffer against TorchRL's.

Both buffers hold the same :data:`STORED` FetchReach-shaped goal transitions (observation
13 with the goal, action 4, the HER keys) in a capacity of 1M (the zoo's), and get the same
calls, interleaved round by round, medians over rounds, one torch thread, per call:

* ``add``: one transition ``[]`` (what the loop writes per env step): TorchRL's buffer
  takes it unsqueezed, ``extend`` of ``[1]``, as the loop did before, ours ``add``s it;
* ``extend4``: four transitions ``[4]`` (``env.num_envs=4``);
* ``sample``: a uniform batch of 256.

:class:`~tqc_rl.replay.UniformReplayBuffer` (the loop's, a plain ring buffer) writes the
same slots and draws the same batches (``tests/test_replay_speed_bench.py``); this measures
what owning the buffer saves against TorchRL's public API.

    python -m bench.replay_speed [--rounds 7] [--calls 500] [--json]
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from bench.learning import _Parser, _positive
from tqc_rl.replay import UniformReplayBuffer

OBS, GOAL, ACT, CAPACITY, STORED, BATCH = 13, 3, 4, 1_000_000, 20_000, 256


def transitions(count: int, seed: int = 0) -> TensorDict:
    """``count`` random goal transitions ``[count]``, the keys the goal loop stores."""
    generator = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(count, OBS, generator=generator),
            "action": torch.rand(count, ACT, generator=generator) * 2 - 1,
            "step_count": torch.arange(count).remainder(50).unsqueeze(-1),
            "next": {
                "observation": torch.randn(count, OBS, generator=generator),
                "achieved_goal": torch.rand(count, GOAL, generator=generator),
                "reward": -torch.ones(count, 1),
                "done": torch.zeros(count, 1, dtype=torch.bool),
                "terminated": torch.zeros(count, 1, dtype=torch.bool),
                "truncated": torch.zeros(count, 1, dtype=torch.bool),
            },
        },
        batch_size=[count],
    )


def buffers(capacity: int = CAPACITY) -> tuple[TensorDictReplayBuffer, UniformReplayBuffer]:
    """TorchRL's buffer and ours, each holding the same :data:`STORED` transitions."""
    torchrl = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), batch_size=BATCH,
                                     generator=torch.Generator().manual_seed(0))  # fmt: skip
    uniform = UniformReplayBuffer(capacity, BATCH, generator=torch.Generator().manual_seed(0))
    for buffer in (torchrl, uniform):
        buffer.extend(transitions(STORED))
    return torchrl, uniform


def contenders(
    torchrl: TensorDictReplayBuffer, uniform: UniformReplayBuffer
) -> dict[str, Callable[[], object]]:
    """``<call>_<buffer>`` for the calls of the module docstring, on the two buffers."""
    one, four = transitions(1, seed=1)[0], transitions(4, seed=2)
    return {
        "add_torchrl": lambda: torchrl.extend(one.unsqueeze(0)),
        "add_uniform": lambda: uniform.add(one),
        "extend4_torchrl": lambda: torchrl.extend(four),
        "extend4_uniform": lambda: uniform.extend(four),
        "sample_torchrl": torchrl.sample,
        "sample_uniform": uniform.sample,
    }


def measure(rounds: int, calls: int) -> dict[str, float]:
    """Median microseconds per call of each contender over ``rounds`` interleaved rounds."""
    timed = contenders(*buffers())
    for step in timed.values():  # warm-up
        for _ in range(10):
            step()
    seconds: dict[str, list[float]] = {name: [] for name in timed}
    for _ in range(rounds):
        for name, step in timed.items():
            start = time.perf_counter()
            for _ in range(calls):
                step()
            seconds[name].append((time.perf_counter() - start) / calls)
    return {name: statistics.median(values) * 1e6 for name, values in seconds.items()}


def main(argv: list[str] | None = None) -> None:
    parser = _Parser(prog="python -m bench.replay_speed", description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=_positive, default=7, help="interleaved timing rounds")
    parser.add_argument("--calls", type=_positive, default=500,
                        help="calls per round and contender")  # fmt: skip
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # as the goal recipes (num_threads=1)
    medians = measure(args.rounds, args.calls)
    if args.json:
        print(json.dumps({name: round(value, 1) for name, value in medians.items()}))
        return
    print(f"{'per call':<10}{'TorchRL us':>12}{'Uniform us':>12}{'TorchRL / Uniform':>19}")
    for call in ("add", "extend4", "sample"):
        torchrl, uniform = medians[f"{call}_torchrl"], medians[f"{call}_uniform"]
        print(f"{call:<10}{torchrl:>12.1f}{uniform:>12.1f}{torchrl / uniform:>19.2f}")


if __name__ == "__main__":
    main()

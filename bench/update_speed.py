"""Gradient updates per second at the paper's sizes: tqc_rl vs torchrl's TQCLoss vs sb3-contrib.

Table 5 sizes: N=5 critics of 3x512, M=25 atoms, d=2, actor 2x256, batch 256, Adam 3e-4,
tau 0.005; Hopper-v5 dimensions (obs 11, act 3); fp32 on CPU. Each contender samples its
batch from its own replay buffer filled with the same random transitions, then runs the
full update (loss, backward, optimizer, target update). Contenders are interleaved round by
round and the median over rounds is reported, so machine noise hits all of them alike.

    python -m bench.update_speed [--rounds 7] [--updates 10] [--json] [--bf16] [--floor]

``--bf16`` adds tqc_rl with the opt-in bf16 hidden layers (``hidden_dtype``). ``--floor``
adds the matmuls an exact update cannot avoid, timed alone: the two 512x512 layers of the
5 critics run forward on the batch, on the next batch (target) and on the actor's actions,
backward to their weights once (critic loss) and backward to their inputs twice (critic
loss, actor loss): 12 ``[5, 256, 512] x [5, 512, 512]`` products, about 8.05 GFLOP. Its
updates/s bound any fp32 implementation of this update from above. It also adds
``all_matmuls``: every matmul of the exact update (those 12, the critics' first and last
layers and the actor's, 34 products), timed alone, a tighter bound.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict

OBS_DIM, ACT_DIM, BUFFER = 11, 3, 20_000


@dataclass(frozen=True)
class Sizes:
    """Network and batch sizes of every contender (default: Table 5's)."""

    n_critics: int = 5
    n_quantiles: int = 25
    drop: int = 2
    critic_cells: tuple[int, ...] = (512, 512, 512)
    actor_cells: tuple[int, ...] = (256, 256)
    batch: int = 256


PAPER = Sizes()
SMOKE = Sizes(n_critics=2, n_quantiles=10, critic_cells=(32, 32), actor_cells=(32, 32), batch=32)
"""The smallest sizes, for smoke runs and tests."""


def random_transitions(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "obs": rng.standard_normal((n, OBS_DIM), dtype=np.float32),
        "next_obs": rng.standard_normal((n, OBS_DIM), dtype=np.float32),
        "action": rng.uniform(-1, 1, (n, ACT_DIM)).astype(np.float32),
        "reward": rng.standard_normal((n, 1), dtype=np.float32),
        "terminated": rng.random((n, 1)) < 0.01,
    }


def torchrl_buffer(data: dict[str, np.ndarray], device: str = "cpu", batch: int = PAPER.batch):
    """A TorchRL replay buffer holding ``data``, its storage on ``device``."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    n = len(data["obs"])
    storage = LazyTensorStorage(n, device=torch.device(device))
    buffer = TensorDictReplayBuffer(storage=storage, batch_size=batch)
    terminated = torch.as_tensor(data["terminated"])
    buffer.extend(
        TensorDict(
            {
                "observation": torch.as_tensor(data["obs"]),
                "action": torch.as_tensor(data["action"]),
                "next": {
                    "observation": torch.as_tensor(data["next_obs"]),
                    "reward": torch.as_tensor(data["reward"]),
                    "done": terminated,
                    "terminated": terminated,
                },
            },
            batch_size=[n],
        )
    )
    return buffer


def make_updater(
    *,
    compile: bool,
    hidden_dtype: torch.dtype | None = None,
    device: str = "cpu",
    sizes: Sizes = PAPER,
):
    """tqc_rl's :class:`~tqc_rl.update.Updater` of a TQC loss with ``sizes`` (Hopper dims)."""
    from torchrl.data import Bounded

    from tqc_rl import TQCLoss, make_actor, make_critic
    from tqc_rl.update import Updater

    spec = Bounded(-1.0, 1.0, (ACT_DIM,), device=device)
    actor = make_actor(OBS_DIM, spec, num_cells=sizes.actor_cells, device=device)
    critic = make_critic(
        OBS_DIM,
        spec,
        n_critics=sizes.n_critics,
        n_quantiles=sizes.n_quantiles,
        num_cells=sizes.critic_cells,
        hidden_dtype=hidden_dtype,
        device=device,
    )
    loss = TQCLoss(actor, critic, top_quantiles_to_drop_per_net=sizes.drop)
    loss.make_value_estimator(gamma=0.99)
    return Updater(loss, compile=compile)


def make_tqc_rl(
    data,
    *,
    compile: bool,
    hidden_dtype: torch.dtype | None = None,
    device: str = "cpu",
    sizes: Sizes = PAPER,
) -> Callable[[], None]:
    """tqc_rl's :class:`~tqc_rl.update.Updater` (on CUDA with ``compile``: CUDA graphs)."""
    updater = make_updater(compile=compile, hidden_dtype=hidden_dtype, device=device, sizes=sizes)
    buffer = torchrl_buffer(data, device, sizes.batch)
    return lambda: updater.step(buffer.sample())


def make_matmul_floor() -> Callable[[], None]:
    """The 12 big products of one exact update (see the module docstring), nothing else."""
    width, n = PAPER.critic_cells[1], PAPER.n_critics
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(n, PAPER.batch, width, generator=generator)
    weight = torch.randn(n, width, width, generator=generator)
    bias = torch.randn(n, 1, width, generator=generator)

    def step() -> None:
        for _ in range(6):  # forward: 2 layers x (batch, next batch, actor's actions)
            torch.baddbmm(bias, x, weight)
        for _ in range(2):  # weight gradients of the critic loss
            torch.bmm(x.transpose(1, 2), x)
        for _ in range(4):  # input gradients: critic loss and actor loss, 2 layers each
            torch.bmm(x, weight.transpose(1, 2))

    return step


def make_all_matmuls() -> Callable[[], None]:
    """Every matmul of one exact update at Table 5's sizes, nothing else (34 products).

    Critics (widths 14-512-512-512-25, N = 5): forward on the batch, the next batch and the
    actor's actions (12); weight gradients of the critic loss (4); input gradients of the
    critic loss (3, the first layer's input needs none) and of the actor loss (4). Actor
    (widths 11-256-256-6): forward on the next and the current observations (6); weight
    gradients (3); input gradients (2). The ``--floor`` products are 12 of these.
    """
    generator = torch.Generator().manual_seed(0)
    batch, n = PAPER.batch, PAPER.n_critics

    def randn(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=generator)

    critic = (OBS_DIM + ACT_DIM, *PAPER.critic_cells, PAPER.n_quantiles)
    actor = (OBS_DIM, *PAPER.actor_cells, 2 * ACT_DIM)
    critic_layers = [
        (randn(n, batch, w_in), randn(n, w_in, w_out), randn(n, 1, w_out), randn(n, batch, w_out))
        for w_in, w_out in zip(critic[:-1], critic[1:])
    ]  # (input, weight, bias, output gradient) per layer
    actor_layers = [
        (randn(batch, w_in), randn(w_out, w_in), randn(w_out), randn(batch, w_out))
        for w_in, w_out in zip(actor[:-1], actor[1:])
    ]

    def step() -> None:
        for x, weight, bias, _ in critic_layers * 3:
            torch.baddbmm(bias, x, weight)
        for x, _, _, grad in critic_layers:
            torch.bmm(x.transpose(1, 2), grad)
        for _, weight, _, grad in critic_layers[1:] + critic_layers:
            torch.bmm(grad, weight.transpose(1, 2))
        for x, weight, bias, _ in actor_layers * 2:
            torch.addmm(bias, x, weight.T)
        for x, _, _, grad in actor_layers:
            torch.mm(grad.T, x)
        for _, weight, _, grad in actor_layers[1:]:
            torch.mm(grad, weight)

    return step


def make_torchrl(
    data, *, compile: bool = False, device: str = "cpu", sizes: Sizes = PAPER
) -> Callable[[], None]:
    """torchrl.objectives.TQCLoss used as its docstring shows (vmapped critics).

    ``compile``: the update (loss, backward, Adam, target update) through
    ``compile_with_warmup`` as torchrl's sota ``tqc.py`` runs it without ``CudaGraphModule``
    (mode ``"reduce-overhead"`` on CUDA, ``"default"`` elsewhere).
    """
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torch import nn
    from torchrl._utils import compile_with_warmup
    from torchrl.data import Bounded
    from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import SoftUpdate, TQCLoss

    spec = Bounded(-1.0, 1.0, (ACT_DIM,), device=device)
    actor_net = nn.Sequential(
        MLP(
            in_features=OBS_DIM,
            out_features=2 * ACT_DIM,
            num_cells=list(sizes.actor_cells),
            activation_class=nn.ReLU,
            device=device,
        ),
        NormalParamExtractor(),
    )
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=spec,
        distribution_class=TanhNormal,
    )
    critic = ValueOperator(
        MLP(
            in_features=OBS_DIM + ACT_DIM,
            out_features=sizes.n_quantiles,
            num_cells=list(sizes.critic_cells),
            activation_class=nn.ReLU,
            device=device,
        ),
        in_keys=["observation", "action"],
    )
    loss = TQCLoss(
        actor,
        critic,
        num_qvalue_nets=sizes.n_critics,
        top_quantiles_to_drop_per_net=sizes.drop,
    )
    loss.make_value_estimator(gamma=0.99)
    target_updater = SoftUpdate(loss, tau=0.005)
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-4)
    buffer = torchrl_buffer(data, device, sizes.batch)

    def update(batch: TensorDict) -> TensorDict:
        out = loss(batch)
        total = out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]
        total.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        target_updater.step()
        return out.detach()

    if not compile:
        return lambda: update(buffer.sample())
    cuda = torch.device(device).type == "cuda"
    compiled = compile_with_warmup(update, mode="reduce-overhead" if cuda else "default")

    def step() -> None:
        if cuda:
            torch.compiler.cudagraph_mark_step_begin()
        compiled(buffer.sample()).clone()

    return step


def sb3_policy_kwargs(sizes: Sizes) -> dict:
    """sb3-contrib TQC's ``policy_kwargs`` for ``sizes`` (critics, atoms, both networks)."""
    return {
        "n_critics": sizes.n_critics,
        "n_quantiles": sizes.n_quantiles,
        "net_arch": {"pi": list(sizes.actor_cells), "qf": list(sizes.critic_cells)},
    }


def make_sb3_contrib(
    data, updates: int, device: str = "cpu", sizes: Sizes = PAPER
) -> Callable[[], None]:
    """sb3-contrib TQC: ``model.train`` on a replay buffer filled with the same data."""
    import gymnasium as gym
    from sb3_contrib import TQC

    env = gym.make("Hopper-v5")
    model = TQC(
        "MlpPolicy",
        env,
        learning_rate=3e-4,
        buffer_size=len(data["obs"]),
        batch_size=sizes.batch,
        tau=0.005,
        gamma=0.99,
        top_quantiles_to_drop_per_net=sizes.drop,
        policy_kwargs=sb3_policy_kwargs(sizes),
        device=device,
        seed=0,
    )
    fill_sb3_replay(model, data)
    return lambda: model.train(gradient_steps=updates, batch_size=sizes.batch)


def fill_sb3_replay(model, data: dict[str, np.ndarray]) -> None:
    """Fill an sb3 off-policy ``model``'s replay buffer (``buffer_size`` = len(data)) with
    ``data``, and silence its logger, so that ``model.train`` can run."""
    from stable_baselines3.common.logger import configure

    model.set_logger(configure(folder=None, format_strings=[]))
    buffer, n = model.replay_buffer, len(data["obs"])
    buffer.observations[:, 0] = data["obs"]
    buffer.next_observations[:, 0] = data["next_obs"]
    buffer.actions[:, 0] = data["action"]
    buffer.rewards[:, 0] = data["reward"][:, 0]
    buffer.dones[:, 0] = data["terminated"][:, 0]
    buffer.full, buffer.pos = True, 0
    assert buffer.size() == n


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7, help="interleaved timing rounds")
    parser.add_argument("--updates", type=int, default=10, help="updates per round")
    parser.add_argument("--json", action="store_true", help="print updates/s as JSON")
    parser.add_argument("--no-eager", action="store_true", help="skip the tqc_rl eager row")
    parser.add_argument("--bf16", action="store_true", help="add tqc_rl with bf16 hidden layers")
    parser.add_argument(
        "--floor",
        action="store_true",
        help="add the exact update's matmuls: the 12 big ones, and all",
    )
    args = parser.parse_args(argv)
    if args.rounds < 1 or args.updates < 1:
        parser.error("--rounds and --updates must be >= 1")
    warnings.filterwarnings("ignore")
    torch.manual_seed(0)
    data = random_transitions(BUFFER)
    per_call = {"sb3_contrib": args.updates}  # sb3 runs all updates in one call
    contenders: dict[str, Callable[[], None]] = {
        "tqc_rl": make_tqc_rl(data, compile=True),
        "torchrl": make_torchrl(data),
        "sb3_contrib": make_sb3_contrib(data, args.updates),
    }
    if not args.no_eager:
        contenders["tqc_rl_eager"] = make_tqc_rl(data, compile=False)
    if args.bf16:
        contenders["tqc_rl_bf16"] = make_tqc_rl(data, compile=True, hidden_dtype=torch.bfloat16)
    if args.floor:
        contenders["matmul_floor"] = make_matmul_floor()
        contenders["all_matmuls"] = make_all_matmuls()
    for name, step in contenders.items():  # warm-up (compilation for tqc_rl)
        for _ in range(3 if name != "sb3_contrib" else 1):
            step()
    rates: dict[str, list[float]] = {name: [] for name in contenders}
    for _ in range(args.rounds):
        for name, step in contenders.items():
            calls = 1 if name in per_call else args.updates
            start = time.perf_counter()
            for _ in range(calls):
                step()
            rates[name].append(args.updates / (time.perf_counter() - start))
    medians = {name: statistics.median(values) for name, values in rates.items()}
    if args.json:
        print(json.dumps({k: round(v, 3) for k, v in medians.items()}))
        return
    best_peer = max(medians["torchrl"], medians["sb3_contrib"])
    print(f"{'implementation':<16}{'updates/s (median)':>20}{'vs faster peer':>16}")
    for name, value in medians.items():
        print(f"{name:<16}{value:>20.2f}{value / best_peer:>15.2f}x")


if __name__ == "__main__":
    main()

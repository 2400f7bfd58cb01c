"""Several envs per agent (``env.num_envs``): interleaved storage, update count, exact resume."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from test_train_resume import compare_with_straight, tiny_config

from tqc_rl.cli import main
from tqc_rl.envs import env_seed, make_env
from tqc_rl.train import resume, train
from tqc_rl.train.loop import Trainer

ENVS = 2


@pytest.fixture(scope="module")
def straight_two_env_run(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("two_envs")
    return train(tiny_config(root, f"env.num_envs={ENVS}"), run_dir=root / "run").run_dir


def test_each_env_fills_its_own_slots_and_updates_follow_env_steps(tmp_path: Path) -> None:
    """Env i's transitions are the slots i, i + E, ...: whole episodes of an env seeded
    ``env_seed(seed, i)``; E * utd updates per iteration."""
    config = tiny_config(tmp_path, f"env.num_envs={ENVS}", "total_steps=120", "optim.utd=2")
    trainer = Trainer(config, run_dir=tmp_path / "run")
    try:
        trainer.run()
        stored = trainer.buffer.data[: len(trainer.buffer)]
        assert trainer.step == len(trainer.buffer) == 120
        learning_starts = config.learning_starts  # 32: the first update at step 32
        assert trainer.updates == (120 - learning_starts) * 2
        assert trainer.algorithm.updater.critic_steps == trainer.updates
    finally:
        trainer.close()
    first_observations = []
    for lane in range(ENVS):
        slots = stored[lane::ENVS]
        continues = ~slots["next", "done"][:-1].reshape(-1)
        # within an episode, a slot's observation is the previous slot's next observation
        assert torch.equal(
            slots["observation"][1:][continues], slots["next", "observation"][:-1][continues]
        )
        reference = make_env(config.env.id, seed=env_seed(config.seed, lane)).reset()
        assert torch.equal(slots["observation"][0], reference["observation"])
        first_observations.append(slots["observation"][0])
    assert not torch.equal(*first_observations)


def test_two_envs_half_then_resume_is_bitwise_identical(
    straight_two_env_run: Path, tmp_path: Path
) -> None:
    config = tiny_config(tmp_path, f"env.num_envs={ENVS}", "total_steps=130")
    assert train(config, run_dir=tmp_path / "run").step == 130
    assert resume(tmp_path / "run", ["total_steps=300"]).status == "completed"
    compare_with_straight(straight_two_env_run, tmp_path / "run")


def test_env_seeds_are_distinct_across_envs_and_nearby_seeds() -> None:
    seeds = {env_seed(seed, index) for seed in range(20) for index in range(8)}
    assert len(seeds) == 160 and env_seed(7, 0) == 7


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["env.num_envs=0"], "env.num_envs must be >= 1, got 0"),
        (["env.num_envs=3"], "eval.interval must be a multiple of env.num_envs (3), got 100"),
        (
            ["env.num_envs=4", "total_steps=302"],
            "total_steps must be a multiple of env.num_envs (4), got 302",
        ),  # fmt: skip
    ],
)
def test_bad_env_count_is_one_line_exit_2(
    overrides: list[str], message: str, tmp_path: Path, capsys
) -> None:
    code = main(["train", "quick", f"logging.root={tmp_path}", "total_steps=300",
                 "logging.interval=100", "eval.interval=100", "checkpoint.interval=100",
                 *overrides])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert not any(tmp_path.iterdir())

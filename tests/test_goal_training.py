"""Goal-conditioned training: HER and observation normalisation in the loop, success rate."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
from helpers import tiny_run
from tensordict import TensorDict
from test_train_resume import compare_with_straight

from tqc_rl.cli import main
from tqc_rl.train import resume, train
from tqc_rl.train.checkpoint import load_checkpoint
from tqc_rl.train.config import apply_overrides
from tqc_rl.train.loop import Trainer
from tqc_rl.train.plotting import read_evaluations
from tqc_rl.train.recipes import get_recipe
from tqc_rl.train.rundir import CHECKPOINT_FILE, load_agent

pytest.importorskip("panda_gym")

TOTAL = 300
# The recipe's 64x64 networks, a batch of 32, three evaluations and checkpoints.
TINY = tiny_run(
    {
        "total_steps": TOTAL,
        "random_steps": 50,
        "replay.batch_size": 32,
        "replay.capacity": 1000,
        "eval.interval": 100,
        "eval.episodes": 2,
        "checkpoint.interval": 100,
        "logging.interval": 50,
        "seed": 5,
    },
    drop=("networks.actor_cells", "networks.critic_cells"),
)


def reach_config(root: Path, *extra: str):
    overrides = [*TINY, f"logging.root={root}", *extra]
    return apply_overrides(get_recipe("panda_reach").build()[0], overrides)


@pytest.fixture(scope="module")
def straight_her_run(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("her_straight")
    return train(reach_config(root), run_dir=root / "run").run_dir


def test_her_run_records_success_and_normalises(straight_her_run: Path) -> None:
    evaluations = read_evaluations(straight_her_run)
    assert evaluations.shape == (3, 4)  # step, mean, std, success rate
    assert set(evaluations[:, 3]) <= {0.0, 0.5, 1.0}
    summary = json.loads((straight_her_run / "summary.json").read_text())
    assert summary["final_success_rate"] == pytest.approx(evaluations[-5:, 3].mean())
    state = load_checkpoint(straight_her_run / CHECKPOINT_FILE)
    normalizer = state["normalizer"]
    assert normalizer["count"].item() == pytest.approx(TOTAL + 1e-4)  # one per stored step
    assert normalizer["mean"].shape == (9,)  # observation (6) then desired goal (3)
    replay = state["replay_buffer"]
    assert replay is not None
    # the agent a run directory gives back acts through the saved statistics
    agent = load_agent(straight_her_run)
    observation = torch.zeros(1, 9)
    mean, std = normalizer["mean"].float(), (normalizer["var"] + 1e-8).sqrt().float()
    raw = TensorDict({"observation": observation}, [1])
    by_hand = TensorDict({"observation": ((observation - mean) / std).clamp(-10, 10)}, [1])
    assert torch.equal(
        agent.policy.get_dist(raw).deterministic_sample,
        agent.loss.actor_network.get_dist(by_hand).deterministic_sample,
    )


def test_her_resume_is_bitwise_identical(straight_her_run: Path, tmp_path: Path) -> None:
    first = train(reach_config(tmp_path, "total_steps=130"), run_dir=tmp_path / "run")
    assert first.status == "completed" and first.step == 130
    result = resume(tmp_path / "run", [f"total_steps={TOTAL}"])
    assert result.status == "completed" and result.step == TOTAL
    compare_with_straight(straight_her_run, tmp_path / "run", TOTAL)


@pytest.mark.parametrize("her, envs", [(True, 1), (False, 1), (True, 2)])
def test_the_update_batches_are_relabelled(her: bool, envs: int, tmp_path: Path) -> None:
    """With HER on, about 80% of an update batch gets a goal achieved later in its episode
    (of its env, with ``env.num_envs`` = 2) and the reward the env's ``compute_reward``
    gives for it; with HER off, none."""
    overrides = ["total_steps=200", "networks.normalize_observations=false"]
    config = reach_config(tmp_path, *overrides, f"her.enabled={str(her).lower()}",
                          f"env.num_envs={envs}")  # fmt: skip
    trainer = Trainer(config, run_dir=tmp_path / "run")
    try:
        trainer.run()
        batch = torch.cat([trainer.sample_update_batch() for _ in range(64)])
        stored = trainer.buffer.data
    finally:
        trainer.close()
    index = batch["index"]
    goal_dim = 3
    goal = batch["observation"][:, -goal_dim:]
    assert torch.equal(goal, batch["next", "observation"][:, -goal_dim:])
    relabelled = (goal != stored["observation"][index, -goal_dim:]).any(-1)
    if not her:
        assert not relabelled.any()
        assert torch.equal(batch["next", "reward"], stored["next", "reward"][index])
        return
    assert 0.7 < relabelled.float().mean() < 0.9  # her_ratio 0.8, 2048 draws
    achieved = stored["next", "achieved_goal"]
    slots = torch.arange(len(achieved))
    episode = torch.zeros(len(achieved), dtype=torch.long)  # one id per env's episode
    for lane in range(envs):
        episode[lane::envs] = torch.cumsum(stored["step_count"][lane::envs].reshape(-1) == 0, 0)
    for i in relabelled.nonzero().reshape(-1).tolist():
        same = (achieved == goal[i]).all(-1) & (slots % envs == index[i] % envs)
        sources = same.nonzero().reshape(-1)
        assert any(episode[s] == episode[index[i]] and s >= index[i] for s in sources)
    env = gymnasium.make("PandaReach-v3").unwrapped  # compute_reward is stateless
    expected = env.compute_reward(batch["next", "achieved_goal"].numpy(), goal.numpy(), {})
    assert torch.allclose(batch["next", "reward"].reshape(-1), torch.as_tensor(expected).float())


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["env.id=Pendulum-v1"], "her.enabled=true needs a goal env"),
        (["her.strategy=futur"], "her.strategy must be one of future, final, episode"),
        (["her.n_sampled_goal=0"], "her.n_sampled_goal must be >= 1, got 0"),
    ],
)
def test_bad_goal_input_is_one_line_exit_2(
    overrides: list[str], message: str, tmp_path: Path, capsys
) -> None:
    code = main(["train", "panda_reach", f"logging.root={tmp_path}", *overrides])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert not any(tmp_path.iterdir())  # no run directory


def test_reach_learns_to_succeed(tmp_path: Path) -> None:
    """The Reach recipe (rl-baselines3-zoo's settings), eager: 4000 steps reach the goal."""
    config = reach_config(
        tmp_path,
        "total_steps=4000",
        "random_steps=1000",
        "replay.batch_size=256",
        "eval.interval=2000",
        "eval.episodes=10",
        "checkpoint.interval=4000",
        "seed=0",
    )
    result = train(config, run_dir=tmp_path / "run")
    evaluations = read_evaluations(result.run_dir)
    assert evaluations[0, 3] <= 0.3, evaluations  # 2000 steps: barely trained
    assert evaluations[-1, 3] >= 0.5, evaluations  # the success rate after 4000 steps
    assert np.isfinite(evaluations).all()

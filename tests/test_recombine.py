"""The training recipe trains a user's own TorchRL loss: TorchRL's ``SACLoss`` with its own
critics, through ``train``'s ``algorithm`` builder, resumed exactly."""

from __future__ import annotations

import re
from pathlib import Path

import torch
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import SACLoss

from tqc_rl import Updater, make_actor
from tqc_rl.train import Algorithm, EnvSpecs, TrainConfig, resume, train
from tqc_rl.train.checkpoint import load_checkpoint
from tqc_rl.train.config import apply_overrides
from tqc_rl.train.recipes import get_recipe
from tqc_rl.train.rundir import CHECKPOINT_FILE, EVALUATIONS_FILE

TOTAL = 300
SMALL = [
    "replay.batch_size=32",
    "replay.capacity=1000",
    "random_steps=100",
    "eval.interval=100",
    "eval.episodes=1",
    "logging.interval=50",
    "checkpoint.interval=100",
    "logging.progress_bar=false",
    "seed=5",
]


def torchrl_sac(config: TrainConfig, specs: EnvSpecs) -> Algorithm:
    """TorchRL's ``SACLoss`` with two of TorchRL's MLP critics and tqc_rl's actor."""
    actor = make_actor(specs.observation_dim, specs.action_spec, num_cells=(16, 16))
    inputs = specs.observation_dim + specs.action_spec.shape[-1]
    critic = ValueOperator(
        MLP(in_features=inputs, out_features=1, num_cells=[16, 16]),
        in_keys=["observation", "action"],
    )
    loss = SACLoss(actor, critic, num_qvalue_nets=2)
    loss.make_value_estimator(gamma=config.loss.gamma)
    return Algorithm(policy=actor, updater=Updater(loss, tau=config.optim.tau))


def small_config(root: Path, total: int) -> TrainConfig:
    overrides = [*SMALL, f"logging.root={root}", f"total_steps={total}"]
    return apply_overrides(get_recipe("quick").build()[0], overrides)


def test_torchrl_sac_loss_trains_and_resumes_exactly(tmp_path: Path) -> None:
    straight = train(small_config(tmp_path, TOTAL), tmp_path / "straight", algorithm=torchrl_sac)
    assert straight.status == "completed" and straight.step == TOTAL
    half = train(small_config(tmp_path, 150), tmp_path / "half", algorithm=torchrl_sac)
    assert half.step == 150
    at_150 = load_checkpoint(half.run_dir / CHECKPOINT_FILE)["algorithm"]["loss"]
    resumed = resume(tmp_path / "half", [f"total_steps={TOTAL}"], algorithm=torchrl_sac)
    assert resumed.status == "completed" and resumed.step == TOTAL

    a = load_checkpoint(straight.run_dir / CHECKPOINT_FILE)["algorithm"]
    b = load_checkpoint(resumed.run_dir / CHECKPOINT_FILE)["algorithm"]
    loss_a, loss_b = a["loss"], b["loss"]
    assert any(key.startswith("qvalue_network_params") for key in loss_a)  # TorchRL's names
    assert "log_alpha" in loss_a
    for key, value in loss_a.items():
        assert torch.equal(value, loss_b[key]), key
    learned = [key for key, value in at_150.items() if not torch.equal(value, loss_b[key])]
    assert any(key.startswith("actor_network_params") for key in learned)
    assert any(key.startswith("qvalue_network_params") for key in learned)
    assert a["optimizer"]["state"].keys() == b["optimizer"]["state"].keys()
    for index, entry in a["optimizer"]["state"].items():
        for name, value in entry.items():
            assert torch.equal(value, b["optimizer"]["state"][index][name]), (index, name)
    evaluations = (straight.run_dir / EVALUATIONS_FILE).read_text()
    assert evaluations == (resumed.run_dir / EVALUATIONS_FILE).read_text()
    assert len(evaluations.strip().splitlines()) >= 3  # header and an evaluation per 100 steps
    # the loss's own outputs are logged under their TorchRL names
    scalars = straight.run_dir / "metrics" / "scalars"
    logged = {path.stem for path in scalars.rglob("*.csv")}
    assert {"loss_actor", "loss_qvalue", "loss_alpha"} <= logged


def test_docs_example_trains_torchrl_sac_loss(tmp_path: Path, monkeypatch, capsys) -> None:
    page = Path(__file__).resolve().parents[1] / "docs" / "training.md"
    match = re.search(r"<!-- own-loss-example -->\n```python\n(.*?)```", page.read_text(), re.S)
    assert match, "docs/training.md lost its own-loss-example"
    monkeypatch.chdir(tmp_path)  # the example's runs/ go here
    exec(compile(match.group(1), str(page), "exec"), {"__name__": "own_loss_example"})
    assert capsys.readouterr().out.startswith("completed ")
    (run_dir,) = (tmp_path / "runs" / "quick").iterdir()
    state = load_checkpoint(run_dir / CHECKPOINT_FILE)
    assert state["step"] == 900 and "log_alpha" in state["algorithm"]["loss"]

"""CrossQ: batch-renormalised critics, no target critics, one forward over both batches."""

import pytest
import torch
from helpers import transition_batch
from sb3_contrib.common.torch_layers import BatchRenorm1d
from tensordict import TensorDict
from test_sample_efficient import loop_config, run_steps, tensors
from test_train_resume import compare_with_straight
from torchrl.data import Bounded

from tqc_rl import TQCLoss, make_actor, make_critic
from tqc_rl.cli import main
from tqc_rl.modules import EnsembleBatchRenorm, reset_parameters
from tqc_rl.train import resume, train
from tqc_rl.train.checkpoint import load_checkpoint
from tqc_rl.train.config import TrainConfig, apply_overrides, validate_config
from tqc_rl.train.rundir import CHECKPOINT_FILE
from tqc_rl.train.vectorized import check_vectorizable
from tqc_rl.update import Updater

OBS, ACT, N, M, B = 4, 2, 2, 5, 16
SPEC = Bounded(-1.0, 1.0, (ACT,))
CROSSQ = ["loss.crossq=true", "networks.critic_batch_renorm=true", "optim.adam_beta1=0.5",
          "optim.actor_delay=3"]  # fmt: skip


def test_batch_renorm_is_sb3_contribs_warm_up_then_the_papers_formula() -> None:
    """Two members against two sb3-contrib ``BatchRenorm1d``: batch norm for the warm-up
    forwards, then Ioffe's renormalisation towards the running statistics (written out);
    the same running statistics; eval mode reads them."""
    ours = EnsembleBatchRenorm(2, 3, warmup_steps=2)
    theirs = [BatchRenorm1d(3, warmup_steps=2) for _ in range(2)]
    with torch.no_grad():
        ours.weight.uniform_(0.5, 1.5)
        ours.bias.normal_()
        for index, layer in enumerate(theirs):
            layer.scale.copy_(ours.weight[index])
            layer.bias.copy_(ours.bias[index])
    generator = torch.Generator().manual_seed(0)
    for step in range(6):  # shifting statistics, so that r and d matter after the warm-up
        x = torch.randn(2, 32, 3, generator=generator) * (step + 1) + step
        mean, std = x.mean(1, keepdim=True), (x.var(1, keepdim=True) + 1e-3).sqrt()
        running_std = (ours.running_var[:, None] + 1e-3).sqrt()
        r = (std / running_std).clamp(1 / 3, 3)
        d = ((mean - ours.running_mean[:, None]) / running_std).clamp(-5, 5)
        out = ours(x)
        expected = [layer(x[index]) for index, layer in enumerate(theirs)]
        if step >= 3:  # steps > warmup_steps before this forward
            batch_norm = torch.stack(expected)
            expected = ((x - mean) / std * r + d) * ours.weight[:, None] + ours.bias[:, None]
            assert not torch.allclose(out, batch_norm)
        for index in range(2):
            torch.testing.assert_close(out[index], expected[index])
    for index, layer in enumerate(theirs):
        torch.testing.assert_close(ours.running_mean[index], layer.ra_mean)
        torch.testing.assert_close(ours.running_var[index], layer.ra_var)
    ours.eval()
    x = torch.randn(8, 3, generator=generator)  # a shared input
    out = ours(x)
    for index, layer in enumerate(theirs):
        torch.testing.assert_close(out[index], layer.eval()(x))
    assert ours.steps.item() == 6  # eval mode counts nothing
    reset_parameters(ours)
    assert ours.steps.item() == 0 and not ours.running_mean.any()
    assert torch.equal(ours.running_var, torch.ones(2, 3)) and torch.equal(
        ours.weight, torch.ones(2, 3)
    )


def build_loss(crossq: bool, batch_renorm: bool = False) -> TQCLoss:
    torch.manual_seed(0)
    actor = make_actor(OBS, SPEC, num_cells=(16, 16))
    critic = make_critic(OBS, SPEC, n_critics=N, n_quantiles=M, num_cells=(16, 16),
                         batch_renorm=batch_renorm)  # fmt: skip
    delay = None if crossq else False
    return TQCLoss(actor, critic, top_quantiles_to_drop_per_net=1, crossq=crossq,
                   delay_qvalue=delay)  # fmt: skip


def noisy_batch(seed: int) -> TensorDict:
    """A batch with its reparameterisation draws, so two losses see the same actions."""
    batch = transition_batch(B, OBS, ACT, seed=seed)
    generator = torch.Generator().manual_seed(seed + 100)
    batch.set("action_noise", torch.randn(B, ACT, generator=generator))
    batch.set(("next", "action_noise"), torch.randn(B, ACT, generator=generator))
    return batch


def renorms(loss: TQCLoss) -> list[EnsembleBatchRenorm]:
    return list(loss.qvalue_network.module.renorms)


def test_without_batch_renorm_the_joint_forward_is_two_passes_of_the_critics() -> None:
    """CrossQ's target is the critics' own at ``(s', a')``: with plain critics one forward
    over both batches gives what two passes without target critics give, gradients too."""
    crossq, plain = build_loss(True), build_loss(False)
    assert not crossq.delay_qvalue
    assert not any(key.startswith("target_qvalue") for key in crossq.state_dict())
    batch = noisy_batch(0)
    outputs = []
    for loss in (crossq, plain):
        out = loss(batch.clone())
        (out["loss_qvalue"] + out["loss_actor"]).backward()
        outputs.append((out, [p.grad.clone() for p in loss.parameters() if p.grad is not None]))
    (ours, our_grads), (theirs, their_grads) = outputs
    for key, value in theirs.items():
        torch.testing.assert_close(ours[key], value, msg=key)
    assert len(our_grads) == len(their_grads) > 0
    for ours_grad, theirs_grad in zip(our_grads, their_grads, strict=True):
        torch.testing.assert_close(ours_grad, theirs_grad)


def test_the_joint_forward_normalises_both_batches_and_the_actor_reads_running_statistics():
    loss = build_loss(True, batch_renorm=True)
    assert not any(layer.training for layer in renorms(loss))  # eval mode at rest
    batch = noisy_batch(1)
    loss(batch.clone())
    first = renorms(loss)[0]  # before the first linear layer: (observation, action)
    assert [layer.steps.item() for layer in renorms(loss)] == [1, 1, 1]
    observations = torch.cat([batch["observation"], batch["next", "observation"]])
    for member in range(N):  # from mean 0, by momentum 0.01, over both batches
        torch.testing.assert_close(first.running_mean[member, :OBS], 0.01 * observations.mean(0))
    assert not any(layer.training for layer in renorms(loss))
    statistics = [layer.running_mean.clone() for layer in renorms(loss)]
    loss.actor_loss(batch.clone())
    assert [layer.steps.item() for layer in renorms(loss)] == [1, 1, 1]
    for layer, before in zip(renorms(loss), statistics, strict=True):
        assert torch.equal(layer.running_mean, before)


@pytest.mark.xdist_group("compile")
@torch._inductor.config.patch(fallback_random=True)  # compiled code draws eager's numbers
def test_compiled_crossq_update_matches_eager() -> None:
    """Renorm statistics, parameters and Adam (beta1 0.5, actor every 3rd update), past the
    warm-up so that the renormalised branch runs."""

    def build() -> TQCLoss:
        loss = build_loss(True, batch_renorm=True)
        for layer in renorms(loss):
            layer.warmup_steps = 2
        return loss

    eager = Updater(build(), adam_beta1=0.5, actor_delay=3)
    compiled = Updater(build(), adam_beta1=0.5, actor_delay=3, compile=True)
    assert eager.optimizer.param_groups[0]["betas"] == (0.5, 0.999)
    assert eager.target_updater is None
    for updater in (eager, compiled):
        run_steps(updater, range(6))
    expected = tensors(eager)
    assert expected["loss.qvalue_network_params.module.renorms.0.steps"].item() == 6
    for key, value in tensors(compiled).items():  # the batch statistics of 32 rows amplify
        # the compiled reductions' reassociation (Adam's moments: ~1e-5 against up to 0.7)
        torch.testing.assert_close(value, expected[key], rtol=1e-3, atol=1e-4, msg=key)


def test_a_crossq_run_resumes_exactly(tmp_path) -> None:
    extra = [*CROSSQ, "total_steps=300", "checkpoint.interval=100", "eval.interval=100",
             "eval.episodes=1"]  # fmt: skip
    straight = train(loop_config(tmp_path, *extra), run_dir=tmp_path / "s")
    train(loop_config(tmp_path, *extra, "total_steps=170"), run_dir=tmp_path / "h")
    resume(tmp_path / "h", ["total_steps=300"])
    compare_with_straight(straight.run_dir, tmp_path / "h", 300)
    state = load_checkpoint(straight.run_dir / CHECKPOINT_FILE)["algorithm"]["loss"]
    assert not any(key.startswith("target_qvalue") for key in state)
    config = loop_config(tmp_path, *extra)
    updates = 300 - config.learning_starts
    assert state["qvalue_network_params.module.renorms.2.steps"].item() == updates


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["networks.critic_batch_renorm=true"],
         "networks.critic_batch_renorm needs loss.crossq=true"),
        (["variant=TD3", "loss.crossq=true"], "loss.crossq applies to algorithm=tqc and sac"),
        (["optim.adam_beta1=1.0"], r"optim.adam_beta1 must be in \[0, 1\), got 1.0"),
        (["loss.crossq=true", "networks.critic_batch_renorm=true", "networks.critic_block=simba",
          "networks.critic_cells=64,64"],
         "networks.critic_batch_renorm=True applies to networks.critic_block=mlp only"),
    ],
)  # fmt: skip
def test_bad_crossq_values_are_named_by_their_key(overrides: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        validate_config(apply_overrides(TrainConfig(), overrides))


def test_bad_crossq_input_elsewhere(tmp_path, capsys) -> None:
    with pytest.raises(ValueError, match="crossq=True keeps no target critics"):
        TQCLoss(make_actor(OBS, SPEC), make_critic(OBS, SPEC), crossq=True, delay_qvalue=True)
    code = main(["train", "quick", f"logging.root={tmp_path}", "networks.critic_batch_renorm=true"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "loss.crossq=true" in err
    assert not any(tmp_path.iterdir())
    configs = [loop_config(tmp_path, *CROSSQ, f"seed={seed}", "optim.actor_delay=1")
               for seed in (0, 1)]  # fmt: skip
    with pytest.raises(ValueError, match="networks.critic_batch_renorm is not supported"):
        check_vectorizable(configs)

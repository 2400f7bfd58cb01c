"""The sample-efficiency options: LayerNorm and dropout (DroQ) and SimBa blocks in the fused
critics and the actor, AdamW weight decay, and resets of the networks."""

import math

import pytest
import torch
from helpers import transition_batch
from tensordict import TensorDict
from torch import Tensor, nn
from torchrl.data import Bounded
from torchrl.modules import MLP
from torchrl.objectives import SoftUpdate

from tqc_rl import QuantileCriticEnsemble, TQCLoss, make_actor, make_critic
from tqc_rl.modules import SingleNetwork, make_deterministic_actor, reset_parameters
from tqc_rl.train.algorithms import EnvSpecs, build_algorithm
from tqc_rl.train.config import TrainConfig, apply_overrides, validate_config
from tqc_rl.update import Updater, total_loss

OBS, ACT, N, M = 4, 2, 3, 5
SPEC = Bounded(-1.0, 1.0, (ACT,))
ACTOR_OPTIONS = {"num_cells": (8, 8), "block": "simba"}
CRITIC_OPTIONS = {"num_cells": (16, 16), "layer_norm": True, "dropout": 0.1}


def layer_norm_by_hand(h: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
    mean = h.mean(-1, keepdim=True)
    var = h.var(-1, unbiased=False, keepdim=True)
    return (h - mean) / torch.sqrt(var + 1e-5) * weight + bias


def randomise_norms(ensemble: QuantileCriticEnsemble) -> None:
    """Distinct affine parameters per critic (they start as ones and zeros)."""
    with torch.no_grad():
        for norm in ensemble.norms:
            norm.weight.uniform_(0.5, 1.5)
            norm.bias.normal_()


def test_simba_blocks_equal_their_formula_written_out() -> None:
    torch.manual_seed(0)
    ensemble = QuantileCriticEnsemble(5, n_critics=2, n_quantiles=3, num_cells=(8, 8),
                                      block="simba")  # fmt: skip
    randomise_norms(ensemble)
    assert [tuple(layer.weight.shape) for layer in ensemble.layers] == [
        (2, 5, 8), (2, 8, 32), (2, 32, 8), (2, 8, 32), (2, 32, 8), (2, 8, 3)
    ]  # fmt: skip
    assert [tuple(norm.weight.shape) for norm in ensemble.norms] == [(2, 8)] * 3
    x = torch.randn(7, 5)
    out = ensemble(x)  # [7, N, M]
    for i in range(2):
        weights = [(layer.weight[i], layer.bias[i, 0]) for layer in ensemble.layers]
        norms = [(norm.weight[i], norm.bias[i]) for norm in ensemble.norms]
        (w0, b0), *blocks, (w_out, b_out) = weights
        h = x @ w0 + b0
        for k in range(2):
            (w_up, b_up), (w_down, b_down) = blocks[2 * k], blocks[2 * k + 1]
            h = h + torch.relu(layer_norm_by_hand(h, *norms[k]) @ w_up + b_up) @ w_down + b_down
        expected = layer_norm_by_hand(h, *norms[2]) @ w_out + b_out
        torch.testing.assert_close(out[:, i], expected)


def test_simba_actor_is_a_single_network_with_the_actor_shapes() -> None:
    actor = make_actor(OBS, SPEC, **ACTOR_OPTIONS)
    net = actor.module[0].module[0]
    assert isinstance(net, SingleNetwork) and net.ensemble.block == "simba"
    td = actor(TensorDict({"observation": torch.randn(2, 3, OBS)}, [2, 3]))
    assert td["loc"].shape == td["action"].shape == (2, 3, ACT)


class FixedMask(nn.Module):
    """Dropout with a given mask: ``x * mask / (1 - p)``."""

    def __init__(self, mask: Tensor, p: float) -> None:
        super().__init__()
        self.mask, self.p = mask, p

    def forward(self, x: Tensor) -> Tensor:
        return x * self.mask / (1 - self.p)


def droq_critics(ensemble: QuantileCriticEnsemble, p: float) -> list[nn.Sequential]:
    """One ``nn.Sequential`` per critic, DroQ's order (linear, dropout, LayerNorm, ReLU),
    with the ensemble's weights copied."""
    widths = [ensemble.in_features, *ensemble.num_cells, ensemble.n_quantiles]
    critics = []
    for i in range(ensemble.n_critics):
        modules: list[nn.Module] = []
        for index, (w_in, w_out) in enumerate(zip(widths[:-1], widths[1:])):
            linear = nn.Linear(w_in, w_out)
            with torch.no_grad():
                linear.weight.copy_(ensemble.layers[index].weight[i].T)
                linear.bias.copy_(ensemble.layers[index].bias[i, 0])
            modules.append(linear)
            if index < len(ensemble.norms):
                norm = nn.LayerNorm(w_out)
                with torch.no_grad():
                    norm.weight.copy_(ensemble.norms[index].weight[i])
                    norm.bias.copy_(ensemble.norms[index].bias[i])
                modules += [nn.Dropout(p), norm, nn.ReLU()]
        critics.append(nn.Sequential(*modules))
    return critics


def test_layer_norm_dropout_critics_equal_separate_critics() -> None:
    p = 0.3
    torch.manual_seed(1)
    ensemble = QuantileCriticEnsemble(7, n_critics=N, n_quantiles=M, num_cells=(16, 16),
                                      layer_norm=True, dropout=p)  # fmt: skip
    randomise_norms(ensemble)
    critics = droq_critics(ensemble, p)
    x = torch.randn(9, 7)
    # evaluation mode: no dropout; outputs and the per-critic LayerNorm gradients agree
    ensemble.eval()
    for critic in critics:
        critic.eval()
    ours = ensemble(x)
    theirs = torch.stack([critic(x) for critic in critics], dim=-2)
    torch.testing.assert_close(ours, theirs)
    ours.square().sum().backward()
    theirs.square().sum().backward()
    for i, critic in enumerate(critics):
        norms = [m for m in critic if isinstance(m, nn.LayerNorm)]
        for norm, ours_norm in zip(norms, ensemble.norms):
            torch.testing.assert_close(ours_norm.weight.grad[i], norm.weight.grad)
            torch.testing.assert_close(ours_norm.bias.grad[i], norm.bias.grad)
    # training mode: the masks the ensemble drew, applied by hand in each critic
    ensemble.train()
    masks: list[Tensor] = []
    ensemble.dropout.register_forward_hook(lambda _m, _i, out: masks.append(out != 0))
    ours = ensemble(x)
    assert len(masks) == 2 and masks[0].shape == (N, 9, 16)
    assert not torch.equal(masks[0][0], masks[0][1])  # each critic draws its own mask
    dropouts = [i for i, m in enumerate(critics[0]) if isinstance(m, nn.Dropout)]
    for i, critic in enumerate(critics):
        for layer, index in enumerate(dropouts):
            critic[index] = FixedMask(masks[layer][i], p)
    theirs = torch.stack([critic(x) for critic in critics], dim=-2)
    torch.testing.assert_close(ours, theirs)


@pytest.mark.parametrize(
    "build",
    [
        lambda: make_critic(OBS, SPEC, n_critics=N, n_quantiles=M, num_cells=(16, 16)),
        lambda: make_critic(OBS, SPEC, n_critics=N, n_quantiles=M, **CRITIC_OPTIONS),
        lambda: make_critic(
            OBS, SPEC, n_critics=N, n_quantiles=M, num_cells=(8,), block="simba"
        ),  # fmt: skip
        lambda: make_actor(OBS, SPEC, num_cells=(16, 16)),
        lambda: make_actor(OBS, SPEC, **ACTOR_OPTIONS),
        lambda: make_deterministic_actor(OBS, SPEC, num_cells=(16,), layer_norm=True),
    ],
    ids=["critic", "droq-critic", "simba-critic", "actor", "simba-actor", "ln-td3-actor"],
)
def test_reset_all_equals_a_fresh_build_with_that_generator(build) -> None:
    torch.manual_seed(7)
    fresh = build()
    torch.manual_seed(0)
    network = build()
    with torch.no_grad():
        for param in network.parameters():
            param.add_(1.0)
    reset = reset_parameters(network, "all", torch.Generator().manual_seed(7))
    assert len(reset) == len(list(network.parameters()))
    expected = fresh.state_dict()
    for key, value in network.state_dict().items():
        assert torch.equal(value, expected[key]), key


def test_reset_last_draws_only_the_output_layer_reproducibly() -> None:
    critic = make_critic(OBS, SPEC, n_critics=N, n_quantiles=M, **CRITIC_OPTIONS)
    before = {k: v.clone() for k, v in critic.state_dict().items()}
    reset = reset_parameters(critic, "last", torch.Generator().manual_seed(3))
    head = critic.module.layers[-1]
    assert reset == [head.weight, head.bias]
    changed = {k for k, v in critic.state_dict().items() if not torch.equal(v, before[k])}
    assert changed == {"module.layers.2.weight", "module.layers.2.bias"}
    drawn = head.weight.clone()
    reset_parameters(critic, "last", torch.Generator().manual_seed(3))
    assert torch.equal(head.weight, drawn)
    with pytest.raises(ValueError, match="layers must be one of all, last, got 'first'"):
        reset_parameters(critic, "first")
    with pytest.raises(ValueError, match="cannot reinitialise 0.weight"):
        reset_parameters(nn.Sequential(nn.Conv1d(1, 1, 1)))


def build_loss(seed: int = 0) -> TQCLoss:
    torch.manual_seed(seed)
    actor = make_actor(OBS, SPEC, **ACTOR_OPTIONS)
    critic = make_critic(OBS, SPEC, n_critics=N, n_quantiles=M, **CRITIC_OPTIONS)
    loss = TQCLoss(actor, critic, top_quantiles_to_drop_per_net=1, alpha_init=0.5)
    loss.make_value_estimator(gamma=0.9)
    return loss


def run_steps(updater: Updater, steps: range) -> None:
    for step in steps:
        torch.manual_seed(step)  # the actor's samples and the critics' dropout masks
        updater.step(transition_batch(16, OBS, ACT, seed=step))


def tensors(updater: Updater) -> dict[str, Tensor]:
    """Every parameter, target parameter and Adam state tensor of an updater, by name."""
    out = {f"loss.{key}": value.clone() for key, value in updater.loss.state_dict().items()}
    for index, entry in updater.optimizer.state_dict()["state"].items():
        out.update({f"adam.{index}.{key}": value.clone() for key, value in entry.items()})
    return out


def test_reset_last_leaves_the_other_layers_and_their_adam_state() -> None:
    updater = Updater(build_loss())
    run_steps(updater, range(2))
    before = tensors(updater)
    updater.reset_networks(torch.Generator().manual_seed(3), layers="last")
    after = tensors(updater)
    changed = {key for key in before if not torch.equal(before[key], after[key])}
    heads = {
        "actor_network_params.module.0.module.0.ensemble.layers.5",
        "qvalue_network_params.module.layers.2",
        "target_qvalue_network_params.module.layers.2",
    }
    assert {key for key in changed if key.startswith("loss.")} == {
        f"loss.{head}.{name}" for head in heads for name in ("weight", "bias")
    }
    loss = updater.loss
    for name in ("weight", "bias"):
        assert torch.equal(
            loss.target_qvalue_network_params["module", "layers", "2", name],
            loss.qvalue_network_params["module", "layers", "2", name],
        )
    actor_head = loss.actor_network.module[0].module[0].ensemble.layers[-1]
    critic_head = loss.qvalue_network.module.layers[-1]
    reset = {id(p) for head in (actor_head, critic_head) for p in head.parameters()}
    for group in updater.optimizer.param_groups:
        for param in group["params"]:
            state = updater.optimizer.state[param]
            assert all(not value.any() for value in state.values()) == (id(param) in reset)


def test_reset_all_with_the_temperature_gives_a_fresh_updater() -> None:
    updater = Updater(build_loss(), weight_decay=0.01)
    run_steps(updater, range(3))
    updater.reset_networks(torch.Generator().manual_seed(5), layers="all", temperature=True)
    fresh = Updater(build_loss(seed=5), weight_decay=0.01)
    assert updater.loss.log_alpha.item() == pytest.approx(math.log(0.5))
    expected = tensors(fresh)
    for key, value in tensors(updater).items():
        if key.startswith("loss."):
            assert torch.equal(value, expected[key]), key
        else:
            assert not value.any(), key  # Adam's state cleared
    run_steps(updater, range(3, 5))
    run_steps(fresh, range(3, 5))
    expected = tensors(fresh)
    assert tensors(updater).keys() == expected.keys()
    for key, value in tensors(updater).items():
        assert torch.equal(value, expected[key]), key


def test_reset_temperature_needs_a_learned_temperature() -> None:
    actor, critic = make_actor(OBS, SPEC, num_cells=(8,)), make_critic(OBS, SPEC, num_cells=(8,))
    updater = Updater(TQCLoss(actor, critic, fixed_alpha=True))
    with pytest.raises(ValueError, match="temperature=True needs a loss with a learned"):
        updater.reset_networks(temperature=True)


def reference_steps(loss: TQCLoss, optimizer: torch.optim.Optimizer, steps: range) -> None:
    """The update written out: loss, backward, optimizer step, soft target update."""
    target = SoftUpdate(loss, tau=0.005)
    for step in steps:
        torch.manual_seed(step)
        out = loss(transition_batch(16, OBS, ACT, seed=step))
        optimizer.zero_grad(set_to_none=True)
        total_loss(out).backward()
        optimizer.step()
        target.step()


@pytest.mark.parametrize("weight_decay", [0.0, 0.1])
def test_weight_decay_is_adam_at_zero_and_adamw_on_the_networks_otherwise(weight_decay) -> None:
    updater = Updater(build_loss(), weight_decay=weight_decay)
    run_steps(updater, range(3))
    loss = build_loss()
    decayed = {"lr": 3e-4, "weight_decay": weight_decay}
    groups = [
        {"params": list(loss.actor_network_params.values(True, True)), **decayed},
        {"params": list(loss.qvalue_network_params.values(True, True)), **decayed},
        {"params": [loss.log_alpha], "lr": 3e-4, "weight_decay": 0.0},
    ]
    optimizer = (torch.optim.AdamW(groups, fused=True) if weight_decay
                 else torch.optim.Adam(groups, fused=True))  # fmt: skip
    reference_steps(loss, optimizer, range(3))
    expected = {key: value for key, value in loss.state_dict().items()}
    for key, value in updater.loss.state_dict().items():
        assert torch.equal(value, expected[key]), key
    if not weight_decay:  # today's optimizer, hyperparameters and all
        assert (
            updater.optimizer.state_dict()["param_groups"] == optimizer.state_dict()["param_groups"]
        )


@pytest.mark.xdist_group("compile")
@torch._inductor.config.patch(fallback_random=True)  # compiled code draws eager's numbers
def test_compiled_update_with_the_options_matches_eager() -> None:
    """The SimBa actor (a one-member ensemble: the critics' residual code) and the DroQ
    critics, with weight decay and a reset between updates."""

    def build() -> TQCLoss:
        torch.manual_seed(0)
        actor = make_actor(OBS, SPEC, **ACTOR_OPTIONS)
        critic = make_critic(OBS, SPEC, n_critics=N, n_quantiles=M, **CRITIC_OPTIONS)
        return TQCLoss(actor, critic, top_quantiles_to_drop_per_net=1)

    eager = Updater(build(), weight_decay=0.01)
    compiled = Updater(build(), weight_decay=0.01, compile=True)
    for updater in (eager, compiled):
        run_steps(updater, range(3))
        updater.reset_networks(torch.Generator().manual_seed(9), layers="last")
        run_steps(updater, range(3, 5))
    expected = tensors(eager)
    for key, value in tensors(compiled).items():
        torch.testing.assert_close(value, expected[key], rtol=1e-5, atol=1e-6, msg=key)


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["networks.critic_dropout=1.0"], r"networks.critic_dropout must be in \[0, 1\), got 1.0"),
        (["networks.critic_dropout=-0.1"], "networks.critic_dropout must be in"),
        (["networks.critic_block=resnet"], "networks.critic_block must be one of mlp, simba"),
        (["networks.actor_block=bro"], "networks.actor_block must be one of mlp, simba"),
        (["optim.weight_decay=-1e-4"], "optim.weight_decay must be >= 0"),
        (["optim.reset_layers=first"], "optim.reset_layers must be one of all, last"),
        (["optim.reset_interval=-1"], "optim.reset_interval must be >= 0"),
        (["networks.critic_block=simba", "networks.critic_cells=64,32"],
         "networks.critic_cells must repeat one width"),
        (["networks.actor_block=simba", "networks.actor_layer_norm=true"],
         "networks.actor_layer_norm=True applies to networks.actor_block=mlp only"),
        (["networks.critic_block=simba", "networks.critic_dropout=0.01"],
         "networks.critic_dropout=0.01 applies to networks.critic_block=mlp only"),
        (["networks.critic_block=simba", "networks.critic_hidden_dtype=bfloat16"],
         "networks.critic_hidden_dtype=torch.bfloat16 applies to"),
        (["algorithm=td3", "loss.top_quantiles_to_drop_per_net=none", "loss.pooled=false",
          "networks.n_quantiles=1", "optim.reset_temperature=true"],
         "optim.reset_temperature applies to a learned temperature"),
        (["optim.actor_delay=0"], "optim.actor_delay must be an integer >= 1, got 0"),
        (["variant=TD3", "optim.actor_delay=2"],
         "optim.actor_delay=2 applies to algorithm=tqc and sac; td3 delays its actor by its own"),
    ],
)  # fmt: skip
def test_bad_values_are_named_by_their_key(overrides: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        validate_config(apply_overrides(TrainConfig(), overrides))


def test_build_algorithm_passes_the_options_and_keeps_todays_networks_by_default() -> None:
    specs = EnvSpecs(observation_dim=OBS, action_spec=SPEC)
    default = build_algorithm(TrainConfig(), specs)
    assert isinstance(default.policy.module[0].module[0], MLP)
    ensemble = default.updater.loss.qvalue_network.module
    assert not ensemble.norms and ensemble.dropout is None and ensemble.block == "mlp"
    assert all(group["weight_decay"] == 0 for group in default.updater.optimizer.param_groups)
    overrides = ["networks.actor_block=simba", "networks.actor_cells=64",
                 "networks.critic_cells=64,64", "networks.critic_layer_norm=true",
                 "networks.critic_dropout=0.01", "optim.weight_decay=1e-4"]  # fmt: skip
    config = apply_overrides(TrainConfig(), overrides)
    validate_config(config)
    options = build_algorithm(config, specs)
    assert options.policy.module[0].module[0].ensemble.block == "simba"
    ensemble = options.updater.loss.qvalue_network.module
    assert len(ensemble.norms) == 2 and ensemble.dropout.p == 0.01
    decays = [group["weight_decay"] for group in options.updater.optimizer.param_groups]
    assert decays == [1e-4, 1e-4, 0.0]
    td3 = apply_overrides(TrainConfig(), ["variant=TD3", "networks.actor_layer_norm=true"])
    validate_config(td3)
    actor = build_algorithm(td3, specs).policy
    assert len(actor[0].module.ensemble.norms) == 2


# ---------------------------------------------------------------- the loop: UTD, resets
def loop_config(tmp_path, *extra: str) -> TrainConfig:
    """The quick recipe, tiny."""
    from tqc_rl.train.recipes import get_recipe

    overrides = ["networks.actor_cells=16,16", "networks.critic_cells=16,16",
                 "replay.batch_size=16", "logging.progress_bar=false", "eval.interval=1000",
                 "checkpoint.interval=1000", f"logging.root={tmp_path}", *extra]  # fmt: skip
    return apply_overrides(get_recipe("quick").build()[0], overrides)


def loop_trainer(tmp_path, *extra: str):
    from tqc_rl.train import Trainer

    return Trainer(loop_config(tmp_path, *extra))


def test_utd_2_is_two_single_updates_each_on_its_own_batch(tmp_path) -> None:
    two = loop_trainer(tmp_path / "a", "optim.utd=2")
    single = loop_trainer(tmp_path / "b")
    try:
        while not two.updating:  # the same random phase
            two.iterate()
            single.iterate()
        two.iterate()
        # the same iteration by hand: two batches, the action, two updates, the env step
        batches = [single.sample_update_batch(), single.sample_update_batch()]
        state = single.act(single.state)
        for batch in batches:
            single.algorithm.updater.step(batch)
        single.store(single.step_env(state))
        assert two.updates == 2 and single.step == two.step
        a, b = two.algorithm.updater.state_dict(), single.algorithm.updater.state_dict()
        for key, value in a["loss"].items():
            assert torch.equal(value, b["loss"][key]), key
        assert torch.equal(two.generator.get_state(), single.generator.get_state())
    finally:
        two.close()
        single.close()


def test_loop_resets_the_networks_at_the_interval_and_resumes_exactly(tmp_path) -> None:
    from test_train_resume import compare_with_straight

    from tqc_rl.train import resume, train

    extra = ["optim.utd=2", "optim.reset_interval=150", "total_steps=300",
             "checkpoint.interval=100", "eval.interval=100", "eval.episodes=1"]  # fmt: skip
    trainer = loop_trainer(tmp_path / "c", *extra)
    try:
        while trainer.step < 149:
            trainer.iterate()
        before = tensors(trainer.algorithm.updater)
        trainer.iterate()  # step 150: updates, then the reset
        after = tensors(trainer.algorithm.updater)
        changed = [key for key in after if not torch.equal(after[key], before[key])]
        assert any("actor" in key for key in changed) and any("qvalue" in key for key in changed)
    finally:
        trainer.close()
    straight = train(loop_config(tmp_path, *extra), run_dir=tmp_path / "s")
    train(loop_config(tmp_path, *extra, "total_steps=170"), run_dir=tmp_path / "h")
    resume(tmp_path / "h", ["total_steps=300"])
    compare_with_straight(straight.run_dir, tmp_path / "h", 300)


# ---------------------------------------------------------------- the delayed actor
ACTOR_AND_ALPHA = (0, 2)  # the Updater's param groups: actor, critics, log_alpha


def delayed_by_hand(updater: Updater, steps: range, delay: int) -> None:
    """An ``actor_delay=1`` updater's parts driven by hand: the full backward, then the
    actor's and the temperature's gradients dropped unless the call is a ``delay``-th."""
    for step in steps:
        torch.manual_seed(step)
        out = updater.loss(transition_batch(16, OBS, ACT, seed=step))
        updater.optimizer.zero_grad(set_to_none=True)
        total_loss(out).backward()
        if (step + 1) % delay:
            for index in ACTOR_AND_ALPHA:
                for param in updater.optimizer.param_groups[index]["params"]:
                    param.grad = None
        updater.optimizer.step()
        updater.target_updater.step()


def actor_and_alpha(updater: Updater) -> list[Tensor]:
    groups = updater.optimizer.param_groups
    return [p.detach().clone() for index in ACTOR_AND_ALPHA for p in groups[index]["params"]]


def test_actor_delay_steps_the_actor_and_alpha_every_delay_th_update_only() -> None:
    """actor_delay=3 over 6 updates: the actor and log_alpha move at the 3rd and 6th
    (0-based 2 and 5), their Adam steps count 2; the critics step at every update."""
    delayed, every = Updater(build_loss(), actor_delay=3), Updater(build_loss())
    moved = []
    for step in range(6):
        before = actor_and_alpha(delayed)
        outputs = []
        for updater in (delayed, every):
            torch.manual_seed(step)
            outputs.append(updater.step(transition_batch(16, OBS, ACT, seed=step)))
        assert outputs[0].keys() == outputs[1].keys()  # every loss output, every call
        after = actor_and_alpha(delayed)
        changed = [not torch.equal(a, b) for a, b in zip(before, after, strict=True)]
        assert all(changed) or not any(changed), step
        moved.append(all(changed))
        if step == 0:  # the same critics' update from the same parameters
            a, b = delayed.loss.state_dict(), every.loss.state_dict()
            assert all(torch.equal(a[k], b[k]) for k in a if "qvalue_network" in k)
    assert moved == [False, False, True, False, False, True]
    assert delayed.critic_steps == 6
    steps = [delayed.optimizer.state[p]["step"].item()
             for group in delayed.optimizer.param_groups for p in group["params"]]  # fmt: skip
    critics = len(delayed.critic_params)
    assert steps.count(6.0) == critics and steps.count(2.0) == len(steps) - critics
    reference = Updater(build_loss())
    delayed_by_hand(reference, range(6), delay=3)
    expected = tensors(reference)
    assert tensors(delayed).keys() == expected.keys()
    for key, value in tensors(delayed).items():
        assert torch.equal(value, expected[key]), key


def test_actor_delay_resumes_its_phase_from_the_state_dict() -> None:
    straight = Updater(build_loss(), actor_delay=3)
    run_steps(straight, range(6))
    first = Updater(build_loss(), actor_delay=3)
    run_steps(first, range(4))
    state = first.state_dict()
    assert state["critic_steps"] == 4
    resumed = Updater(build_loss(seed=1), actor_delay=3)
    resumed.load_state_dict(state)
    run_steps(resumed, range(4, 6))
    assert resumed.critic_steps == 6
    expected = tensors(straight)
    for key, value in tensors(resumed).items():
        assert torch.equal(value, expected[key]), key


def test_actor_delay_is_checked_passed_and_not_vectorized() -> None:
    with pytest.raises(ValueError, match="actor_delay must be an integer >= 1, got 0"):
        Updater(build_loss(), actor_delay=0)
    specs = EnvSpecs(observation_dim=OBS, action_spec=SPEC)
    sac = ["algorithm=sac", "loss.top_quantiles_to_drop_per_net=none", "loss.pooled=false",
           "optim.actor_delay=4"]  # fmt: skip
    config = apply_overrides(TrainConfig(), sac)
    validate_config(config)
    assert build_algorithm(config, specs).updater.actor_delay == 4
    assert build_algorithm(TrainConfig(), specs).updater.actor_delay == 1
    from tqc_rl.train.batched_seeds import VectorizedUpdater

    with pytest.raises(ValueError, match=r"every update \(actor_delay=1\)"):
        VectorizedUpdater([Updater(build_loss(), actor_delay=2)])


@pytest.mark.xdist_group("compile")
@torch._inductor.config.patch(fallback_random=True)  # compiled code draws eager's numbers
def test_compiled_update_with_an_actor_delay_matches_eager() -> None:
    """Both compiled variants (with and without the actor step), each run twice."""
    eager = Updater(build_loss(), actor_delay=2)
    compiled = Updater(build_loss(), actor_delay=2, compile=True)
    for updater in (eager, compiled):
        run_steps(updater, range(4))
    expected = tensors(eager)
    assert tensors(compiled).keys() == expected.keys()
    for key, value in tensors(compiled).items():
        torch.testing.assert_close(value, expected[key], rtol=1e-5, atol=1e-6, msg=key)

"""Appendix E/F variant losses: reductions to TD3/SAC, hand-computed targets, gradient
isolation, the delayed TD3 schedule, TorchRL critic swap, bad input, named-variant smoke."""

from __future__ import annotations

import copy
import re
from pathlib import Path

import pytest
import torch
from helpers import outputs_from_one_seed
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SACLoss, SoftUpdate, TD3Loss

from tqc_rl import make_actor, make_critic
from tqc_rl.modules import (
    BIG_CRITIC_CELLS,
    SMALL_CRITIC_CELLS,
    make_deterministic_actor,
    make_exploration_policy,
    make_torchrl_critics,
)
from tqc_rl.objectives import EnsembleSACLoss, QuantileTD3Loss, TQCLoss, min_max_combination
from tqc_rl.objectives.common import reduce_loss
from tqc_rl.train.algorithms import EnvSpecs, build_algorithm
from tqc_rl.train.config import TrainConfig, apply_overrides, validate_config
from tqc_rl.update import TD3Updater, Updater
from tqc_rl.variants import VARIANT_NAMES, parse_variant

OBS, ACT, BATCH = 3, 2, 6
SPEC = Bounded(-1.0, 1.0, (ACT,))
TINY = (16, 16)


def make_batch(batch: int = BATCH, obs: int = OBS, spec: Bounded = SPEC) -> TensorDict:
    terminated = torch.zeros(batch, 1, dtype=torch.bool)
    terminated[0] = True
    return TensorDict(
        {
            "observation": torch.randn(batch, obs),
            "action": spec.rand((batch,)),
            "next": {
                "observation": torch.randn(batch, obs),
                "reward": torch.randn(batch, 1),
                "done": terminated.clone(),
                "terminated": terminated,
            },
        },
        [batch],
    )


def torchrl_critics_like(critic: TensorDictModule) -> list[TensorDictModule]:
    """TorchRL critics holding the same weights as the members of ``critic``'s ensemble."""
    ensemble = critic.module
    members = make_torchrl_critics(
        OBS, SPEC, n_critics=ensemble.n_critics, num_cells=ensemble.num_cells
    )
    for index, member in enumerate(members):
        state = {key: value[index : index + 1] for key, value in ensemble.state_dict().items()}
        member.module.ensemble.load_state_dict(state)
    return members


class FixedAtoms(nn.Module):
    """Critic stub: the same atoms ``[N, M]`` for every input (plus ``0 * weight``)."""

    def __init__(self, atoms: list[list[float]]) -> None:
        super().__init__()
        self.register_buffer("atoms", torch.tensor(atoms))
        self.weight = nn.Parameter(torch.zeros(()))

    def forward(self, observation: Tensor, action: Tensor) -> Tensor:
        shape = (*observation.shape[:-1], *self.atoms.shape)
        return self.atoms.expand(shape) + self.weight


class FirstActionCoordinate(nn.Module):
    """Critic stub: ``N`` critics that all return ``action[..., 0]`` (one atom)."""

    def __init__(self, n_critics: int) -> None:
        super().__init__()
        self.n_critics = n_critics
        self.weight = nn.Parameter(torch.zeros(()))

    def forward(self, observation: Tensor, action: Tensor) -> Tensor:
        value = action[..., :1, None] + self.weight
        return value.expand(*action.shape[:-1], self.n_critics, 1)


class ConstantAction(nn.Module):
    """Deterministic actor stub writing ``value`` in every action dimension."""

    def __init__(self, value: float, action_dim: int) -> None:
        super().__init__()
        self.value, self.action_dim = value, action_dim
        self.weight = nn.Parameter(torch.zeros(()))

    def forward(self, observation: Tensor) -> Tensor:
        return torch.full((*observation.shape[:-1], self.action_dim), self.value) + self.weight


def critic_module(module: nn.Module) -> TensorDictModule:
    return TensorDictModule(module, ["observation", "action"], ["state_action_value"])


def td3(critic: TensorDictModule, actor=None, **kwargs) -> QuantileTD3Loss:
    actor = make_deterministic_actor(OBS, SPEC, num_cells=TINY) if actor is None else actor
    loss = QuantileTD3Loss(actor, critic, action_spec=SPEC, **kwargs)
    loss.make_value_estimator(gamma=0.9)
    return loss


def sac(critic: TensorDictModule, **kwargs) -> EnsembleSACLoss:
    loss = EnsembleSACLoss(make_actor(OBS, SPEC, num_cells=TINY), critic, **kwargs)
    loss.make_value_estimator(gamma=0.9)
    return loss


# --- exact reductions to TorchRL's TD3 and SAC -------------------------------------------


def test_scalar_td3_reduces_to_torchrl_td3() -> None:
    torch.manual_seed(0)
    actor = make_deterministic_actor(OBS, SPEC, num_cells=TINY)
    critic = make_critic(OBS, SPEC, n_critics=2, n_quantiles=1, num_cells=TINY)
    reference = TD3Loss(actor, torchrl_critics_like(critic), action_spec=SPEC, loss_function="l2")
    reference.make_value_estimator(gamma=0.9)
    ours = td3(critic, actor, quantile=False)
    batch = make_batch()

    torch.manual_seed(1)
    expected = reference(batch.clone())
    torch.manual_seed(1)
    target = ours.compute_target(batch.clone())
    torch.manual_seed(1)
    out = ours(batch.clone())

    torch.testing.assert_close(target.squeeze(-1), expected["target_value"])
    torch.testing.assert_close(out["loss_qvalue"], expected["loss_qvalue"])
    torch.testing.assert_close(out["loss_actor"], expected["loss_actor"])


@pytest.mark.parametrize("n_critics", [2, 3])
def test_scalar_ensemble_sac_reduces_to_torchrl_sac(n_critics: int) -> None:
    torch.manual_seed(0)
    actor = make_actor(OBS, SPEC, num_cells=TINY)
    critic = make_critic(OBS, SPEC, n_critics=n_critics, n_quantiles=1, num_cells=TINY)
    reference = SACLoss(
        actor, torchrl_critics_like(critic), num_qvalue_nets=n_critics, loss_function="l2"
    )
    reference.make_value_estimator(gamma=0.9)
    ours = EnsembleSACLoss(actor, critic)
    ours.make_value_estimator(gamma=0.9)
    batch = make_batch()

    expected, out = outputs_from_one_seed((reference, ours), batch, seed=1)

    for key in ("loss_qvalue", "loss_actor", "loss_alpha", "entropy"):
        torch.testing.assert_close(out[key], expected[key])


# --- hand-computed targets ----------------------------------------------------------------


def test_min_max_combination_by_hand() -> None:
    scalar = torch.tensor([[[1.0], [5.0]], [[-2.0], [-3.0]]])  # [B=2, N=2, M=1]
    torch.testing.assert_close(min_max_combination(scalar, 0.3), torch.tensor([[3.8], [-2.3]]))
    torch.testing.assert_close(min_max_combination(scalar, 1.0), torch.tensor([[1.0], [-3.0]]))
    # Atoms are sorted per critic first: critic 0 [3, 1] -> [1, 3], critic 1 [2, 4].
    atoms = torch.tensor([[[3.0, 1.0], [2.0, 4.0]]])
    torch.testing.assert_close(min_max_combination(atoms, 0.25), torch.tensor([[1.75, 3.75]]))
    torch.testing.assert_close(min_max_combination(atoms, 0.0), torch.tensor([[2.0, 4.0]]))


@pytest.mark.parametrize(
    ("atoms", "k", "quantile", "combined"),
    [
        ([[1.0], [5.0]], 0.3, False, [3.8]),  # k-SAC: 0.3 * 1 + 0.7 * 5
        ([[2.0], [-1.0]], 1.0, False, [-1.0]),  # SAC: min
        ([[3.0, 1.0], [2.0, 4.0]], 0.25, True, [1.75, 3.75]),  # kQ-SAC on sorted atoms
    ],
)
def test_k_sac_and_kq_sac_targets_by_hand(atoms, k, quantile, combined) -> None:
    torch.manual_seed(0)
    loss = sac(critic_module(FixedAtoms(atoms)), k=k, quantile=quantile, alpha_init=0.5)
    batch = make_batch()
    torch.manual_seed(1)
    target = loss.compute_target(batch)
    torch.manual_seed(1)
    _, next_log_prob = loss._sample_action(batch["next"])

    reward, terminated = batch["next", "reward"], batch["next", "terminated"].float()
    next_value = torch.tensor(combined) - 0.5 * next_log_prob[:, None]
    torch.testing.assert_close(target, reward + 0.9 * (1.0 - terminated) * next_value)
    assert target.shape == (BATCH, len(combined))


@pytest.mark.parametrize(
    ("drop", "pooled", "expected"),
    [
        (None, False, [0.0, 2.0, 3.0]),  # atom-wise min of the sorted critics
        (1, False, [0.0, 1.0, 2.0, 4.0]),  # each critic drops its own top atom
        (1, True, [0.0, 1.0, 2.0, 3.0]),  # the pooled mixture drops its top 2
        (0, True, [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]),  # T with d = 0: the whole mixture
    ],
)
def test_quantile_td3_target_switches_by_hand(drop, pooled, expected) -> None:
    critic = critic_module(FixedAtoms([[0.0, 4.0, 5.0], [3.0, 1.0, 2.0]]))
    loss = td3(critic, top_quantiles_to_drop_per_net=drop, pooled=pooled)
    batch = make_batch()
    target = loss.compute_target(batch)
    reward, terminated = batch["next", "reward"], batch["next", "terminated"].float()
    torch.testing.assert_close(target, reward + 0.9 * (1.0 - terminated) * torch.tensor(expected))


def test_target_policy_smoothing_is_scaled_clipped_and_clamped() -> None:
    spec = Bounded(-1.0, 3.0, (ACT,))  # half-range 2
    actor = TensorDictModule(ConstantAction(2.5, ACT), ["observation"], ["action"])
    critic = critic_module(FirstActionCoordinate(n_critics=2))
    loss = QuantileTD3Loss(
        actor, critic, action_spec=spec, quantile=False, policy_noise=1e3, noise_clip=0.45
    )
    loss.make_value_estimator(gamma=1.0)
    batch = make_batch(batch=64, spec=spec)
    batch["next", "terminated"].zero_()
    next_action = loss.compute_target(batch) - batch["next", "reward"]
    # Noise saturates at +-0.45 * 2 = +-0.9: 2.5 + 0.9 clamps to 3.0; 2.5 - 0.9 = 1.6.
    assert sorted({round(value, 5) for value in next_action.flatten().tolist()}) == [1.6, 3.0]


@pytest.mark.parametrize("objective", ["first_critic", "all_critics"])
def test_quantile_td3_actor_objective(objective: str) -> None:
    torch.manual_seed(0)
    critic = make_critic(OBS, SPEC, n_critics=3, n_quantiles=4, num_cells=TINY)
    loss = td3(critic, top_quantiles_to_drop_per_net=1, actor_objective=objective)
    batch = make_batch()
    actor_loss, _ = loss.actor_loss(batch)
    observation = batch["observation"]
    atoms = critic.module(observation, loss.actor_network(batch.clone())["action"])
    value = atoms[:, 0].mean(-1) if objective == "first_critic" else atoms.mean((-2, -1))
    torch.testing.assert_close(actor_loss, -value.mean())


def test_quantile_sac_actor_uses_min_over_critic_means() -> None:
    torch.manual_seed(0)
    critic = critic_module(FixedAtoms([[0.0, 4.0], [1.0, 2.0]]))  # means 2.0 and 1.5
    loss = sac(critic, quantile=True, alpha_init=0.5)
    batch = make_batch()
    torch.manual_seed(1)
    out = loss(batch)
    torch.manual_seed(1)
    loss.compute_target(batch)
    _, log_prob = loss._sample_action(batch)
    torch.testing.assert_close(out["loss_actor"], (0.5 * log_prob - 1.5).mean())


# --- gradient isolation -------------------------------------------------------------------

LOSS_FACTORIES = {
    "TD3": lambda: td3(
        make_critic(OBS, SPEC, n_critics=2, n_quantiles=1, num_cells=TINY), quantile=False
    ),  # fmt: skip
    "QTD3": lambda: td3(make_critic(OBS, SPEC, n_critics=2, n_quantiles=5, num_cells=TINY)),
    "QTPTD3": lambda: td3(
        make_critic(OBS, SPEC, n_critics=3, n_quantiles=5, num_cells=TINY),
        top_quantiles_to_drop_per_net=2,
        pooled=True,
        actor_objective="all_critics",
    ),
    "SAC": lambda: sac(make_critic(OBS, SPEC, n_critics=3, n_quantiles=1, num_cells=TINY)),
    "kQ-SAC": lambda: sac(
        make_critic(OBS, SPEC, n_critics=2, n_quantiles=5, num_cells=TINY), k=0.5, quantile=True
    ),
}


def _gradients(loss, term: str) -> dict[str, bool]:
    """Which parameter groups get a non-zero gradient from ``term`` alone."""
    loss.zero_grad(set_to_none=True)
    loss(make_batch())[term].backward()

    def touched(params) -> bool:
        return any(p.grad is not None and p.grad.abs().sum() > 0 for p in params)

    groups = {
        "actor": touched(loss.actor_network_params.values(True, True)),
        "critic": touched(loss.qvalue_network_params.values(True, True)),
    }
    log_alpha = getattr(loss, "log_alpha", None)
    if isinstance(log_alpha, nn.Parameter):
        groups["alpha"] = touched([log_alpha])
    return groups


@pytest.mark.parametrize("name", LOSS_FACTORIES)
def test_gradient_isolation(name: str) -> None:
    torch.manual_seed(0)
    loss = LOSS_FACTORIES[name]()
    has_alpha = isinstance(getattr(loss, "log_alpha", None), nn.Parameter)
    alpha = {"alpha": False} if has_alpha else {}
    assert _gradients(loss, "loss_actor") == {"actor": True, "critic": False, **alpha}
    assert _gradients(loss, "loss_qvalue") == {"actor": False, "critic": True, **alpha}
    if has_alpha:
        assert _gradients(loss, "loss_alpha") == {"actor": False, "critic": False, "alpha": True}


@pytest.mark.parametrize("name", ["QTPTD3", "kQ-SAC"])
def test_reduction_and_prioritized_weights(name: str) -> None:
    torch.manual_seed(0)
    loss = LOSS_FACTORIES[name]()
    batch = make_batch()
    loss.reduction = "none"
    torch.manual_seed(1)
    per_sample = loss(batch)
    assert batch["td_error"].shape == (BATCH,)
    loss.reduction = "mean"
    batch["priority_weight"] = torch.zeros(BATCH).index_fill_(0, torch.tensor([2]), 3.0)
    torch.manual_seed(1)
    weighted = loss(batch)
    for key in (key for key in weighted.keys() if key.startswith("loss_")):
        assert per_sample[key].shape == (BATCH,)
        torch.testing.assert_close(weighted[key], per_sample[key][2])


# --- sub-losses: qvalue_loss, actor_loss, alpha_loss -------------------------------------

SUB_LOSS_FACTORIES = {
    "QTPTD3": LOSS_FACTORIES["QTPTD3"],
    "kQ-SAC": LOSS_FACTORIES["kQ-SAC"],
    "TQC": lambda: TQCLoss(
        make_actor(OBS, SPEC, num_cells=TINY),
        make_critic(OBS, SPEC, n_critics=3, n_quantiles=5, num_cells=TINY),
        top_quantiles_to_drop_per_net=2,
    ),
}
SUB_LOSS_METADATA = {
    "QTPTD3": ({"td_error", "q_mean", "target_mean"}, set(), None),
    "kQ-SAC": ({"td_error", "q_mean", "target_mean"}, {"log_prob"}, {"alpha", "entropy"}),
    "TQC": (
        {"td_error", "q_mean", "target_mean", "dropped_atoms_sorted", "dropped_atoms"},
        {"log_prob"},
        {"alpha", "entropy"},
    ),
}


def _sub_losses(loss, batch: TensorDict, seed: int) -> dict[str, tuple[Tensor, dict]]:
    """Each sub-loss called alone, drawing the random numbers ``forward`` draws with ``seed``."""
    torch.manual_seed(seed)
    terms = {"loss_qvalue": loss.qvalue_loss(batch)}
    state = torch.get_rng_state()
    terms["loss_actor"] = loss.actor_loss(batch)
    if hasattr(loss, "log_alpha"):
        torch.set_rng_state(state)  # alpha_loss draws the actor loss's actions again
        terms["loss_alpha"] = loss.alpha_loss(batch)
    return terms


def _grads(loss) -> list[Tensor]:
    return [p.grad.clone() for p in loss.parameters() if p.grad is not None]


@pytest.mark.parametrize("name", SUB_LOSS_FACTORIES)
def test_sub_losses_equal_forward_and_give_its_gradients(name: str) -> None:
    torch.manual_seed(0)
    loss = SUB_LOSS_FACTORIES[name]()
    batch = make_batch()
    torch.manual_seed(1)
    out = loss(batch.clone())
    sum(value for key, value in out.items() if key.startswith("loss_")).backward()
    expected_grads = _grads(loss)
    loss.zero_grad(set_to_none=True)
    terms = _sub_losses(loss, batch.clone(), seed=1)
    assert set(terms) == {key for key in out.keys() if key.startswith("loss_")}
    for key, (value, _) in terms.items():
        torch.testing.assert_close(value, out[key], rtol=0, atol=0)
    sum(value for value, _ in terms.values()).backward()
    actual_grads = _grads(loss)
    assert len(actual_grads) == len(expected_grads) > 0
    for actual, expected in zip(actual_grads, expected_grads, strict=True):
        torch.testing.assert_close(actual, expected)


@pytest.mark.parametrize("name", SUB_LOSS_FACTORIES)
def test_sub_loss_metadata(name: str) -> None:
    torch.manual_seed(0)
    loss = SUB_LOSS_FACTORIES[name]()
    batch = make_batch()
    alone = batch.clone()
    terms = _sub_losses(loss, alone, seed=1)
    assert "td_error" not in alone.keys()  # only forward (and TD3Updater) writes it
    torch.manual_seed(1)
    out = loss(batch)
    qvalue_keys, actor_keys, alpha_keys = SUB_LOSS_METADATA[name]
    assert set(terms["loss_qvalue"][1]) == qvalue_keys
    assert set(terms["loss_actor"][1]) == actor_keys
    if alpha_keys is None:
        assert not hasattr(loss, "alpha_loss")
    else:
        assert set(terms["loss_alpha"][1]) == alpha_keys
        assert terms["loss_actor"][1]["log_prob"].shape == (BATCH,)
    metadata = {key: value for _, meta in terms.values() for key, value in meta.items()}
    assert not any(value.requires_grad for value in metadata.values())
    assert metadata["td_error"].shape == (BATCH,)
    # forward writes td_error into the batch and returns the scalar metadata
    assert set(out.keys()) == set(loss.out_keys)
    assert set(out.keys()) - set(terms) == (qvalue_keys | (alpha_keys or set())) - {"td_error"}
    torch.testing.assert_close(batch["td_error"], metadata["td_error"])


@pytest.mark.parametrize("name", SUB_LOSS_FACTORIES)
def test_forward_runs_each_network_as_often_as_its_terms_need(name: str) -> None:
    torch.manual_seed(0)
    loss = SUB_LOSS_FACTORIES[name]()
    calls = {"actor": 0, "critic": 0}

    def count(key):
        def hook(*_):
            calls[key] += 1

        return hook

    actor_layer = next(m for m in loss.actor_network.modules() if isinstance(m, nn.Linear))
    actor_layer.register_forward_hook(count("actor"))
    loss.qvalue_network.module.register_forward_hook(count("critic"))
    loss(make_batch())
    # actor at s' (target) and s (actor loss); critics at (s', a'), (s, a) and (s, pi(s))
    assert calls == {"actor": 2, "critic": 3}


def test_td3_updater_writes_td_error_and_returns_scalars() -> None:
    torch.manual_seed(0)
    batch = make_batch()
    out = TD3Updater(LOSS_FACTORIES["QTD3"]()).step(batch)
    assert sorted(out.keys()) == ["loss_actor", "loss_qvalue", "q_mean", "target_mean"]
    assert batch["td_error"].shape == (BATCH,)


def test_reduce_loss_weights_and_reductions() -> None:
    values = torch.tensor([1.0, 2.0, 4.0])
    weights = torch.tensor([0.0, 1.0, 3.0])
    assert reduce_loss(values, "mean").item() == pytest.approx(7 / 3)
    assert reduce_loss(values, "mean", weights).item() == pytest.approx(14 / 4)
    assert reduce_loss(values, "mean", weights[:, None]).item() == pytest.approx(14 / 4)
    assert reduce_loss(values, "sum", weights).item() == pytest.approx(14.0)
    assert torch.equal(reduce_loss(values, "none", weights), values * weights)
    with pytest.raises(ValueError, match="priority_weight must have shape"):
        reduce_loss(values, "mean", torch.ones(2))


# --- delayed policy and target updates ----------------------------------------------------


def _flat(params) -> Tensor:
    return torch.cat([p.detach().flatten() for p in params.values(True, True)]).clone()


@pytest.mark.parametrize("policy_delay", [2, 3])
def test_td3_updater_delays_actor_and_targets(policy_delay: int) -> None:
    torch.manual_seed(0)
    loss = LOSS_FACTORIES["QTD3"]()
    updater = TD3Updater(loss, policy_delay=policy_delay, tau=0.5)
    batch = make_batch()
    actor_updates = 0
    for step in range(1, 2 * policy_delay + 2):
        before = {
            name: _flat(getattr(loss, name))
            for name in ("actor_network_params", "qvalue_network_params",
                         "target_actor_network_params", "target_qvalue_network_params")
        }  # fmt: skip
        out = updater.step(batch)
        due = step % policy_delay == 0
        actor_updates += due
        changed = {
            name: not torch.equal(_flat(getattr(loss, name)), v) for name, v in before.items()
        }
        assert changed == {
            "actor_network_params": due,
            "qvalue_network_params": True,
            "target_actor_network_params": due,
            "target_qvalue_network_params": due,
        }, f"step {step}"
        assert sorted(out.keys()) == ["loss_actor", "loss_qvalue", "q_mean", "target_mean"]
    actor_param = next(iter(loss.actor_network_params.values(True, True)))
    assert int(updater.optimizer.state[actor_param]["step"]) == actor_updates

    restored = TD3Updater(LOSS_FACTORIES["QTD3"](), policy_delay=policy_delay)
    restored.load_state_dict(updater.state_dict())
    assert restored.critic_steps == updater.critic_steps == 2 * policy_delay + 1


def test_td3_updaters_target_step_is_torchrls_soft_update() -> None:
    """The delayed target update equals ``SoftUpdate.step`` of the targets before it toward
    the sources after the optimizer step, bit for bit."""
    torch.manual_seed(0)
    loss = LOSS_FACTORIES["QTD3"]()
    updater = TD3Updater(loss, policy_delay=1, tau=0.3)
    reference = copy.deepcopy(loss)  # its targets: the ones before the step
    soft_update = SoftUpdate(reference, tau=0.3)  # (built before: it copies sources to targets)
    updater.step(make_batch())
    for name in ("actor_network_params", "qvalue_network_params"):
        getattr(reference, name).update_(getattr(loss, name).detach())  # the new sources
    soft_update.step()
    for name in ("target_actor_network_params", "target_qvalue_network_params"):
        assert torch.equal(_flat(getattr(loss, name)), _flat(getattr(reference, name))), name


def test_plain_updater_updates_td3_loss_every_step() -> None:
    torch.manual_seed(0)
    loss = LOSS_FACTORIES["TD3"]()
    updater = Updater(loss, tau=0.5)
    actor_before = _flat(loss.actor_network_params)
    target_before = _flat(loss.target_actor_network_params)
    updater.step(make_batch())
    assert not torch.equal(_flat(loss.actor_network_params), actor_before)
    assert not torch.equal(_flat(loss.target_actor_network_params), target_before)


# --- TorchRL's own TD3Loss and SACLoss with our critics -----------------------------------


@pytest.mark.parametrize("loss_class", [TD3Loss, SACLoss])
def test_torchrl_losses_train_with_scalar_critics(loss_class) -> None:
    torch.manual_seed(0)
    critics = make_torchrl_critics(OBS, SPEC, n_critics=2, num_cells=TINY)
    if loss_class is TD3Loss:
        actor = make_deterministic_actor(OBS, SPEC, num_cells=TINY)
        loss = TD3Loss(actor, critics, num_qvalue_nets=2, action_spec=SPEC)
    else:
        loss = SACLoss(make_actor(OBS, SPEC, num_cells=TINY), critics, num_qvalue_nets=2)
    loss.make_value_estimator(gamma=0.99)
    stacked = next(iter(loss.qvalue_network_params.values(True, True)))  # [2, ...]
    assert not torch.equal(stacked[0], stacked[1])  # members initialised independently
    target_updater = SoftUpdate(loss, tau=0.5)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-3)
    critic_before = _flat(loss.qvalue_network_params)
    target_before = _flat(loss.target_qvalue_network_params)
    for _ in range(2):
        out = loss(make_batch())
        total = sum(value for key, value in out.items() if key.startswith("loss_"))
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        target_updater.step()
    assert torch.isfinite(total)
    assert not torch.equal(_flat(loss.qvalue_network_params), critic_before)
    assert not torch.equal(_flat(loss.target_qvalue_network_params), target_before)


def test_docs_torchrl_swap_example_runs() -> None:
    text = (Path(__file__).parents[1] / "docs" / "variants.md").read_text()
    match = re.search(r"<!-- torchrl-swap-example -->\n```python\n(.*?)```", text, re.DOTALL)
    assert match is not None, "the TorchRL swap example is missing from docs/variants.md"
    namespace: dict = {}
    exec(compile(match.group(1), "docs/variants.md", "exec"), namespace)
    assert torch.isfinite(namespace["total"])


# --- networks -----------------------------------------------------------------------------


def test_deterministic_actor_and_exploration_policy_respect_bounds() -> None:
    torch.manual_seed(0)
    spec = Bounded(-10.0, 10.0, (ACT,))
    actor = make_deterministic_actor(OBS, spec, num_cells=TINY)
    policy = make_exploration_policy(actor, spec, sigma=0.1)
    observations = TensorDict({"observation": torch.randn(4000, OBS)}, [4000])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        clean = policy(observations.clone())["action"]
    torch.testing.assert_close(clean, actor(observations.clone())["action"])
    with set_exploration_type(ExplorationType.RANDOM):
        noisy = policy(observations.clone())["action"]
    inside = (noisy.abs() < 10.0).all(-1)
    noise = (noisy - clean)[inside]
    assert 0.9 < noise.std().item() < 1.1  # sigma 0.1 of the half-range 10
    assert noisy.abs().max() <= 10.0
    far = TensorDict({"observation": 1e4 * torch.randn(64, OBS)}, [64])
    assert actor(far)["action"].abs().max() <= 10.0


# --- bad input ----------------------------------------------------------------------------


def test_bad_input_raises_value_error_naming_the_argument() -> None:
    scalar2 = make_critic(OBS, SPEC, n_critics=2, n_quantiles=1, num_cells=TINY)
    scalar1 = make_critic(OBS, SPEC, n_critics=1, n_quantiles=1, num_cells=TINY)
    quantile5 = make_critic(OBS, SPEC, n_critics=2, n_quantiles=5, num_cells=TINY)
    quantile5_single = make_critic(OBS, SPEC, n_critics=1, n_quantiles=5, num_cells=TINY)
    actor = make_actor(OBS, SPEC, num_cells=TINY)
    det_actor = make_deterministic_actor(OBS, SPEC, num_cells=TINY)
    cases = [
        ("k must be in", lambda: EnsembleSACLoss(actor, scalar2, k=1.5)),
        ("k must be in", lambda: EnsembleSACLoss(actor, scalar2, k=-0.1)),
        ("k must be in", lambda: min_max_combination(torch.zeros(2, 1), -0.5)),
        ("n_critics", lambda: EnsembleSACLoss(actor, scalar1)),
        ("N >= 2", lambda: min_max_combination(torch.zeros(3, 1, 4))),
        ("quantile=False", lambda: EnsembleSACLoss(actor, quantile5)),
        ("pooled", lambda: QuantileTD3Loss(det_actor, quantile5, pooled=True)),
        ("n_critics", lambda: QuantileTD3Loss(det_actor, scalar1, quantile=False)),
        ("n_critics", lambda: QuantileTD3Loss(det_actor, quantile5_single)),
        ("quantile=False", lambda: QuantileTD3Loss(det_actor, quantile5, quantile=False)),
        ("top_quantiles_to_drop_per_net", lambda: QuantileTD3Loss(
            det_actor, scalar2, quantile=False, top_quantiles_to_drop_per_net=0)),
        ("drop_per_net", lambda: QuantileTD3Loss(
            det_actor, quantile5, top_quantiles_to_drop_per_net=5)),
        ("actor_objective", lambda: QuantileTD3Loss(det_actor, quantile5, actor_objective="x")),
        ("policy_noise", lambda: QuantileTD3Loss(det_actor, quantile5, policy_noise=-1.0)),
        ("action_spec", lambda: QuantileTD3Loss(
            TensorDictModule(ConstantAction(0.0, ACT), ["observation"], ["action"]), quantile5)),
        ("policy_delay", lambda: TD3Updater(QuantileTD3Loss(det_actor, quantile5), policy_delay=0)),
        ("unknown variant 'QPTD3'; did you mean 'QTPTD3'", lambda: build_named("QPTD3")),
        ("loss.k applies only to algorithm=sac", lambda: build_named("TD3", "loss.k=0.5")),
        ("loss.k must be in", lambda: build_named("QSAC", "loss.k=2.0")),
        ("must be < networks.n_quantiles", lambda: build_named(
            "TQC", "networks.n_quantiles=3", "loss.top_quantiles_to_drop_per_net=3")),
        ("sigma", lambda: make_exploration_policy(det_actor, SPEC, sigma=-0.1)),
    ]  # fmt: skip
    for match, build in cases:
        with pytest.raises(ValueError, match=match):
            build()


# --- named variants -----------------------------------------------------------------------


def build_named(name: str, *overrides: str):
    """``(loss, updater, policy)`` of the config ``variant=name`` with ``overrides``."""
    config = apply_overrides(TrainConfig(), [f"variant={name}", *overrides])
    validate_config(config)
    algorithm = build_algorithm(config, EnvSpecs(OBS, SPEC))
    return algorithm.updater.loss, algorithm.updater, algorithm.policy


def test_variant_switches_and_sizes() -> None:
    assert parse_variant("QBTPTD3").__dict__ == {
        "name": "QBTPTD3", "family": "td3", "quantile": True, "big": True, "truncate": True,
        "pooled": True,
    }  # fmt: skip
    assert parse_variant("TD3").critic_cells == SMALL_CRITIC_CELLS
    loss, updater, _ = build_named("TQC-small", "networks.n_critics=2")
    ensemble = loss.qvalue_network.module
    assert (ensemble.n_critics, ensemble.n_quantiles, ensemble.num_cells) == (
        2, 25, SMALL_CRITIC_CELLS
    )  # fmt: skip
    loss, updater, _ = build_named("QBTD3")
    ensemble = loss.qvalue_network.module
    assert (ensemble.n_critics, ensemble.num_cells, loss.top_quantiles_to_drop_per_net) == (
        5, BIG_CRITIC_CELLS, None
    )  # fmt: skip
    assert isinstance(updater, TD3Updater) and updater.policy_delay == 2
    loss, _, _ = build_named("BSAC", "networks.n_critics=4")
    assert (loss.qvalue_network.module.n_critics, loss.k) == (4, 1.0)


@pytest.mark.parametrize("name", VARIANT_NAMES)
def test_every_named_variant_trains(name: str) -> None:
    torch.manual_seed(0)
    atoms = ["networks.n_quantiles=5"] if parse_variant(name).quantile else []
    loss, updater, policy = build_named(name, *atoms)
    trained = {id(p) for p in loss.actor_network_params.values(True, True) if p.requires_grad}
    assert trained <= {id(p) for p in policy.parameters()}
    critic_before = _flat(loss.qvalue_network_params)
    actor_before = _flat(loss.actor_network_params)
    for _ in range(2):
        out = updater.step(make_batch(batch=16))
    assert all(torch.isfinite(value).all() for value in out.values())
    assert not torch.equal(_flat(loss.qvalue_network_params), critic_before)
    assert not torch.equal(_flat(loss.actor_network_params), actor_before)

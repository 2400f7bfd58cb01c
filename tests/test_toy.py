"""Appendix C toy experiment: MDP, metrics, vectorized training, trends and the CLI."""

from __future__ import annotations

import csv
import json

import pytest
import torch
from torch import Tensor, nn

from tqc_rl.cli import main
from tqc_rl.objectives.functional import quantile_huber_loss, truncate_atoms
from tqc_rl.toy import MethodConfig, ToyMDP, ToySetup, summarize, train, train_parallel
from tqc_rl.toy.cli import ToyOptions, parse_overrides
from tqc_rl.toy.ensemble import ToyEnsemble, init_member_parameters
from tqc_rl.toy.methods import avg, min_, tqc
from tqc_rl.toy.metrics import trimmed_mean


def _local_maxima(mdp: ToyMDP, resolution: int = 200_001) -> list[float]:
    grid = torch.linspace(-1.0, 1.0, resolution, dtype=torch.float64)
    f = mdp.mean_reward(grid)
    left = torch.cat([f.new_tensor([-torch.inf]), f[:-1]])
    right = torch.cat([f[1:], f.new_tensor([-torch.inf])])
    return grid[(f > left) & (f >= right)].tolist()


def test_sin_reward_has_the_optima_the_appendix_states() -> None:
    mdp = ToyMDP()
    assert _local_maxima(mdp) == pytest.approx([-0.906, 0.331, 1.0], abs=1e-3)
    assert mdp.optimal_action() == pytest.approx(0.331, abs=1e-3)


def test_cos_reward_as_printed_has_other_optima() -> None:
    mdp = ToyMDP(shape="cos")
    assert _local_maxima(mdp) == pytest.approx([-1.0, 0.02, 1.0], abs=5e-3)
    assert mdp.optimal_action() == pytest.approx(0.02, abs=5e-3)
    with pytest.raises(ValueError, match="shape must be one of"):
        ToyMDP(shape="tan")


def test_true_q_matches_a_monte_carlo_estimate() -> None:
    mdp = ToyMDP()
    generator = torch.Generator().manual_seed(0)
    episodes, horizon = 4000, 1500  # gamma ** horizon < 3e-7
    actions = torch.tensor([-0.9, 0.0, 0.5])
    policy_action = torch.tensor(0.3)
    discounts = mdp.gamma ** torch.arange(1, horizon, dtype=torch.float64)
    estimates, errors = [], []
    for action in actions:
        first = mdp.sample_rewards(action.expand(episodes), generator).double()
        later = mdp.sample_rewards(policy_action.expand(episodes, horizon - 1), generator)
        returns = first + later.double() @ discounts  # [episodes]
        estimates.append(returns.mean())
        errors.append(returns.std() / episodes**0.5)
    expected = mdp.true_q(actions, policy_action).double()
    assert (torch.stack(estimates) - expected).abs().max() < 4 * max(errors)


def test_trimmed_mean_drops_ten_percent_of_each_tail() -> None:
    values = torch.tensor([1000.0, 1, 2, 3, 4, 5, 6, 7, 8, -1000.0])
    assert trimmed_mean(values).item() == pytest.approx(4.5)
    assert trimmed_mean(values[:9]).item() == pytest.approx(values[:9].mean().item())  # 0.9 -> 0
    rows = torch.stack([values, 2 * values])
    torch.testing.assert_close(trimmed_mean(rows), torch.tensor([4.5, 9.0]))
    with pytest.raises(ValueError, match="proportion"):
        trimmed_mean(values, 0.5)


def test_method_config_validates_its_parameters() -> None:
    assert tqc(3).label == "TQC d=3" and avg(5).parameter == ("N", 5)
    with pytest.raises(ValueError, match="drop_per_net"):
        tqc(25)
    with pytest.raises(ValueError, match="n_atoms"):
        MethodConfig("avg", 3, n_atoms=25)
    with pytest.raises(ValueError, match="method"):
        MethodConfig("max", 3)


def test_matmul_flops_counts_grid_and_buffer_passes() -> None:
    setup = ToySetup(buffer_size=5, grid_size=10, num_cells=(2,), iterations=1)
    # widths 1 -> 2 -> 1: 4 weights; 2 FLOPs each per input; backward costs 2x forward.
    assert setup.matmul_flops(avg(3)) == 3 * (2 * 4 * (10 + 3 * 5) + 2 * 4 * 10)


def _member_linears(layers: list[tuple[Tensor, Tensor]], member: int) -> nn.Sequential:
    """Member ``member`` of :func:`init_member_parameters`'s layers as plain ``nn.Linear``."""
    modules: list[nn.Module] = []
    for weight, bias in layers:
        linear = nn.Linear(weight.shape[2], weight.shape[1])
        with torch.no_grad():
            linear.weight.copy_(weight[member])
            linear.bias.copy_(bias[member, :, 0])
        modules += [linear, nn.ReLU()]
    return nn.Sequential(*modules[:-1])


@pytest.mark.parametrize("member_chunk", [1, 3, 100])
def test_ensemble_layouts_equal_per_member_linears(member_chunk: int) -> None:
    """The feature-major batched pass and the chunked grid pass (bias folded into the matmul,
    reused buffers) both equal ``nn.Linear`` networks evaluated one by one."""
    config, num_cells = tqc(1, n_nets=5, n_atoms=4), (8, 6)
    layers = init_member_parameters(7, config, num_cells)
    ensemble = ToyEnsemble(config.n_nets, num_cells, config.n_atoms)
    with torch.no_grad():
        for weight, bias, (init_weight, init_bias) in zip(
            ensemble.weights, ensemble.biases, layers, strict=True
        ):
            weight.copy_(init_weight)
            bias.copy_(init_bias)
    actions = torch.linspace(-1.0, 1.0, 33)
    expected = torch.stack(
        [_member_linears(layers, m)(actions[:, None]).T for m in range(config.n_nets)]
    )  # [n, M, B]
    torch.testing.assert_close(ensemble(actions), expected)
    for _ in range(2):  # the second call reuses the cached buffers
        torch.testing.assert_close(ensemble.grid_outputs(actions, member_chunk), expected)
    other = torch.linspace(-0.5, 0.5, 33)  # same size, other actions: the buffers are rebuilt
    torch.testing.assert_close(ensemble.grid_outputs(other, member_chunk), ensemble(other))


def _reference_objective(config: MethodConfig, seed: int, mdp: ToyMDP, setup: ToySetup) -> Tensor:
    """A plain per-seed loop: N ``nn.Sequential`` networks, one seed, the same steps."""
    layers = init_member_parameters(seed, config, setup.num_cells)
    nets = [_member_linears(layers, member) for member in range(config.n_nets)]
    optimizer = torch.optim.Adam([p for net in nets for p in net.parameters()], lr=setup.lr)
    grid = torch.linspace(-1.0, 1.0, setup.grid_size)
    buffer = torch.linspace(-1.0, 1.0, setup.buffer_size)
    rewards = mdp.sample_rewards(buffer, torch.Generator().manual_seed(seed))

    def atoms(actions: Tensor) -> Tensor:  # [X] -> [X, N, M]
        return torch.stack([net(actions[:, None]) for net in nets], dim=1)

    def kept(outputs: Tensor) -> Tensor:  # [X, N, M] -> [X, K]
        if config.method == "avg":
            return outputs.mean(dim=1)
        if config.method == "min":
            return outputs.min(dim=1).values
        return truncate_atoms(outputs, config.drop_per_net)

    for _ in range(setup.iterations):
        with torch.no_grad():
            grid_atoms = kept(atoms(grid))
            target = grid_atoms[grid_atoms.mean(-1).argmax()]  # [K]
        predictions = atoms(buffer)  # [B, N, M]
        targets = rewards[:, None] + mdp.gamma * target  # [B, K]
        if config.method == "tqc":
            loss = quantile_huber_loss(predictions, targets, kappa=setup.kappa)
        else:
            loss = (predictions[..., 0] - targets).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        return kept(atoms(grid)).mean(-1)


def test_vectorized_training_matches_a_per_seed_loop() -> None:
    mdp, setup = ToyMDP(), ToySetup(grid_size=300, iterations=40)
    configs, seeds = [avg(3), min_(2), tqc(2, n_nets=2)], [0, 1, 2]
    run = train(configs, seeds, mdp=mdp, setup=setup, member_chunk=4)
    for config, objective in zip(configs, run.objectives, strict=True):
        expected = torch.stack([_reference_objective(config, s, mdp, setup) for s in seeds])
        torch.testing.assert_close(objective, expected, rtol=1e-4, atol=1e-4)


def test_parallel_training_matches_single_process() -> None:
    setup = ToySetup(grid_size=200, iterations=10)
    configs, seeds = [avg(3), tqc(1, n_nets=2)], [3, 4, 5]
    single = train(configs, seeds, setup=setup)
    parallel = train_parallel(configs, seeds, workers=2, setup=setup)
    for ours, theirs in zip(single.objectives, parallel.objectives, strict=True):
        torch.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-5)


def test_bias_falls_with_more_dropped_atoms_and_more_min_networks() -> None:
    # Dropping more atoms (TQC) or taking the min over more networks (MIN) lowers every TD
    # target, so the learned values, and with them the bias, fall. A 10x learning rate
    # makes the gap show within 200 iterations (it is hundreds of reward units there).
    setup = ToySetup(grid_size=200, iterations=200, lr=3e-3)
    configs = [tqc(0), tqc(16), min_(2), min_(10)]
    results = summarize(train(configs, range(3), setup=setup))
    bias = {result.config: result.robust_bias for result in results}
    assert bias[tqc(0)] > bias[tqc(16)] + 10
    assert bias[min_(2)] > bias[min_(10)] + 10


def test_cli_writes_table_and_figure(tmp_path, capsys) -> None:
    argv = ["toy", "seeds=2", "iterations=5", "avg_n=3", "min_n=2", "tqc_d=1", "workers=1"]
    argv.append("atom_sort=torch")  # the compiled network is tested with train() above
    assert main([*argv, f"out={tmp_path}"]) == 0
    with (tmp_path / "toy_table.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [(row["method"], row["parameter"], row["value"]) for row in rows] == [
        ("avg", "N", "3"),
        ("min", "N", "2"),
        ("tqc", "d", "1"),
    ]
    payload = json.loads((tmp_path / "toy_results.json").read_text())
    assert payload["metadata"]["seeds"] == [0, 1] and len(payload["per_seed"][0]["bias"]) == 2
    assert (tmp_path / "toy_bubbles.png").stat().st_size > 0
    printed = capsys.readouterr().out
    assert "robust bias" in printed and "tqc" in printed


def test_cli_keys_parse_to_their_types() -> None:
    options = parse_overrides(["methods=tqc,avg,tqc", "tqc_d=0,2", "seeds=3e0", "lr=3e-4",
                               "member_chunk=none", "out=results/toy"])  # fmt: skip
    assert options.methods == ("tqc", "avg") and options.tqc_d == (0, 2)
    assert (options.seeds, options.lr, options.member_chunk) == (3, 3e-4, None)
    assert options.out == "results/toy" and options.preset == "full"
    assert parse_overrides([]) == ToyOptions()


@pytest.mark.parametrize(
    "bad",
    ["foo=1", "reward=tan", "seeds=x", "methods=avg,max", "seeds=0", "atom_sort=fast", "lr"],
)
def test_cli_rejects_bad_input_with_one_line(bad: str, capsys) -> None:
    assert main(["toy", bad]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1

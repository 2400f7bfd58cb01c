"""The updaters' fast path: the compiled whole update equals the eager one; device checks."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from test_tqc_loss import OBS, SPEC, make_batch, make_loss

from tqc_rl.cli import main
from tqc_rl.modules import make_critic, make_deterministic_actor
from tqc_rl.objectives import QuantileTD3Loss
from tqc_rl.train.batched_seeds import VectorizedUpdater
from tqc_rl.update import CUDAGRAPH_WARMUP, TD3Updater, Updater, configure_tf32

ROOT = Path(__file__).resolve().parents[1]


def state(updater: Updater) -> dict[str, torch.Tensor]:
    """Every parameter, target parameter and Adam moment of an updater, by name."""
    tensors = {f"loss.{key}": value for key, value in updater.loss.state_dict().items()}
    for index, moments in updater.optimizer.state_dict()["state"].items():
        for key, value in moments.items():
            tensors[f"adam.{index}.{key}"] = torch.as_tensor(value)
    return tensors


@pytest.mark.xdist_group("compile")
@torch._inductor.config.patch(fallback_random=True)  # compiled code draws eager's numbers
def test_compiled_update_matches_eager_for_several_updates() -> None:
    eager, compiled = Updater(make_loss()), Updater(make_loss(), compile=True)
    assert not compiled.cudagraphs  # CPU: compiled, not captured
    for step in range(5):
        batch = make_batch(seed=step)
        torch.manual_seed(step)
        expected = eager.step(batch.clone())
        torch.manual_seed(step)
        actual = compiled.step(batch.clone())
        assert set(actual.keys()) == set(expected.keys())
        for key in ("loss_qvalue", "loss_actor", "loss_alpha"):
            torch.testing.assert_close(actual[key], expected[key], rtol=1e-5, atol=1e-6)
    expected, actual = state(eager), state(compiled)
    assert actual.keys() == expected.keys()
    for key, value in expected.items():
        torch.testing.assert_close(actual[key], value, rtol=1e-5, atol=1e-6, msg=key)
    initial = state(Updater(make_loss()))
    assert not all(torch.equal(initial[key], expected[key]) for key in initial)  # they moved


# One compiled update in a fresh process; prints its AOT autograd cache counters.
CACHE_PROBE = """
import json
from torch._dynamo.utils import counters
from test_tqc_loss import make_batch, make_loss
from tqc_rl.update import Updater
Updater(make_loss(), compile=True).step(make_batch())
print(json.dumps(dict(counters["aot_autograd"])))
"""


@pytest.mark.xdist_group("compile")
def test_a_new_process_takes_the_compiled_loss_from_the_compiler_cache(tmp_path) -> None:
    """The loss's graph (with the quantile Huber's custom autograd function) is cached."""
    env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(tmp_path),
           "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), *sys.path])}  # fmt: skip

    def counters() -> dict[str, int]:
        probe = subprocess.run([sys.executable, "-c", CACHE_PROBE], env=env, check=True,
                               capture_output=True, text=True)  # fmt: skip
        return json.loads(probe.stdout.splitlines()[-1])

    first, second = counters(), counters()
    assert first.get("autograd_cache_saved", 0) >= 1 and "autograd_cache_bypass" not in first
    assert second.get("autograd_cache_hit") == first["autograd_cache_saved"], second
    assert "autograd_cache_miss" not in second and "autograd_cache_bypass" not in second


def test_cudagraphs_need_a_cuda_loss() -> None:
    with pytest.raises(
        ValueError, match="cudagraphs needs the loss on a CUDA device, it is on cpu"
    ):
        Updater(make_loss(), compile=True, cudagraphs=True)
    updater = Updater(make_loss(), compile=True)
    assert updater.cudagraphs is False
    assert not any(group["capturable"] for group in updater.optimizer.param_groups)


def test_tf32_is_left_alone_off_cuda() -> None:
    before = torch.get_float32_matmul_precision()
    configure_tf32("cpu", True)
    assert torch.get_float32_matmul_precision() == before


def test_library_code_names_no_device() -> None:
    """Device-agnostic: no ``.cuda()`` and no literal CUDA device in the library."""
    pattern = re.compile(r"\.cuda\(|[\"']cuda:\d")
    offenders = [str(path.relative_to(ROOT)) for path in (ROOT / "tqc_rl").rglob("*.py")
                 if pattern.search(path.read_text())]  # fmt: skip
    assert not offenders


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cli_refuses_cuda_without_cuda_in_one_line(tmp_path, capsys) -> None:
    code = main(["train", "quick", "device=cuda", f"logging.root={tmp_path / 'runs'}"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and "CUDA is not available" in err, err
    assert not (tmp_path / "runs").exists()


def test_tf32_override_is_a_boolean() -> None:
    from tqc_rl.train.config import TrainConfig, apply_overrides

    assert apply_overrides(TrainConfig(), ["optim.tf32=false"]).optim.tf32 is False
    assert TrainConfig().optim.tf32 is True
    with pytest.raises(ValueError, match="optim.tf32: expected a boolean"):
        apply_overrides(TrainConfig(), ["optim.tf32=maybe"])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@torch._inductor.config.patch(fallback_random=True)
def test_cuda_graph_update_matches_eager_on_cuda() -> None:
    """On CUDA: the captured update replays the eager one (TF32 off, same random draws:
    a replay reads the generator's seed and offset, so seeding before each call aligns
    them)."""
    previous = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision("highest")
    try:
        eager = Updater(make_loss("cuda"))
        graphed = Updater(make_loss("cuda"), compile=True)
        assert graphed.cudagraphs
        assert all(group["capturable"] for group in graphed.optimizer.param_groups)
        for step in range(CUDAGRAPH_WARMUP + 3):  # past the capture: the last 3 are replays
            batch = make_batch(seed=step).to("cuda")
            torch.manual_seed(step)
            expected = eager.step(batch.clone())
            torch.manual_seed(step)
            actual = graphed.step(batch.clone())
            for key in ("loss_qvalue", "loss_alpha"):
                torch.testing.assert_close(actual[key], expected[key], rtol=1e-3, atol=1e-4)
        for key, value in state(eager).items():
            if key.startswith("loss."):
                torch.testing.assert_close(state(graphed)[key], value, rtol=1e-3, atol=1e-4)
    finally:
        torch.set_float32_matmul_precision(previous)


def _seed_loss(seed: int, device: str = "cpu"):
    """``make_loss(device)`` with its networks drawn from ``seed``."""
    loss = make_loss(device)
    torch.manual_seed(seed)
    for module in (loss.actor_network, loss.qvalue_network):
        for layer in module.modules():
            if hasattr(layer, "reset_parameters") and layer is not module:
                layer.reset_parameters()
    return loss


def _noisy_batch(seed: int, step: int):
    """A batch with its two reparameterisation draws, as VectorizedTrainer samples it."""
    batch = make_batch(seed=100 * step + seed)
    generator = torch.Generator().manual_seed(1000 + 100 * step + seed)
    action_shape = batch["action"].shape
    batch["next", "action_noise"] = torch.randn(action_shape, generator=generator)
    batch["action_noise"] = torch.randn(action_shape, generator=generator)
    return batch


@pytest.mark.parametrize(
    "compile", [False, pytest.param(True, marks=pytest.mark.xdist_group("compile"))]
)
def test_vectorized_updater_equals_one_updater_per_seed(compile: bool) -> None:
    seeds = (0, 1, 2)
    alone = [Updater(_seed_loss(seed)) for seed in seeds]
    batched = [Updater(_seed_loss(seed)) for seed in seeds]
    vectorized = VectorizedUpdater(batched, compile=compile)
    assert not vectorized.cudagraphs  # CPU: compiled, not captured
    for step in range(4):
        expected = [updater.step(_noisy_batch(seed, step)) for seed, updater in zip(seeds, alone)]
        outputs = vectorized.step(torch.stack([_noisy_batch(seed, step) for seed in seeds]))
        assert outputs.batch_size == (len(seeds),)
        for index, output in enumerate(expected):
            for key in ("loss_qvalue", "loss_actor", "loss_alpha", "q_mean", "dropped_atoms"):
                torch.testing.assert_close(outputs[index][key], output[key], atol=1e-5, rtol=1e-5)
    for updater, seed_updater in zip(alone, batched):
        seed_state = seed_updater.state_dict()  # what the seed's checkpoint holds
        own = updater.state_dict()
        assert seed_state["critic_steps"] == own["critic_steps"] == 4
        for key, value in own["loss"].items():
            torch.testing.assert_close(seed_state["loss"][key], value, atol=1e-6, rtol=1e-5)
            saved = seed_state["loss"][key]  # a copy, not a view of the S seeds' stack
            assert saved.untyped_storage().nbytes() == saved.numel() * saved.element_size()
        for param, moments in own["optimizer"]["state"].items():
            for key, value in moments.items():
                torch.testing.assert_close(
                    seed_state["optimizer"]["state"][param][key], value, atol=1e-6, rtol=1e-5
                )
    # each seed's own actor (its collection policy) computes with its slice of the stack
    observation = make_batch().select("observation")
    torch.testing.assert_close(
        vectorized.losses[1].actor_network(observation.clone())["loc"],
        alone[1].loss.actor_network(observation.clone())["loc"],
        atol=1e-5,
        rtol=1e-5,
    )


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@torch._inductor.config.patch(fallback_random=True)
def test_vectorized_cuda_graph_update_matches_one_updater_per_seed_on_cuda() -> None:
    previous = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision("highest")
    try:
        seeds = (0, 1)
        alone = [Updater(_seed_loss(seed, "cuda")) for seed in seeds]
        updaters = [Updater(_seed_loss(seed, "cuda")) for seed in seeds]
        vectorized = VectorizedUpdater(updaters, compile=True)
        assert vectorized.cudagraphs
        assert all(group["capturable"] for group in vectorized.optimizer.param_groups)
        for step in range(CUDAGRAPH_WARMUP + 3):  # past the capture: the last 3 are replays
            batches = [_noisy_batch(seed, step).to("cuda") for seed in seeds]
            expected = [updater.step(batch) for updater, batch in zip(alone, batches)]
            outputs = vectorized.step(torch.stack(batches))
            for index, output in enumerate(expected):
                for key in ("loss_qvalue", "loss_actor", "loss_alpha"):
                    torch.testing.assert_close(
                        outputs[index][key], output[key], rtol=1e-3, atol=1e-4
                    )
        for index, updater in enumerate(alone):
            for key, value in updater.loss.state_dict().items():
                torch.testing.assert_close(
                    vectorized.losses[index].state_dict()[key], value, rtol=1e-3, atol=1e-4
                )
    finally:
        torch.set_float32_matmul_precision(previous)


def test_vectorized_updater_refuses_td3_and_loads_equal_steps_only() -> None:
    td3 = QuantileTD3Loss(
        make_deterministic_actor(OBS, SPEC, num_cells=(8,)),
        make_critic(OBS, SPEC, n_critics=2, n_quantiles=3, num_cells=(8,)),
    )
    with pytest.raises(ValueError, match="not TD3Updater"):
        VectorizedUpdater([TD3Updater(td3)])
    with pytest.raises(ValueError, match="at least one"):
        VectorizedUpdater([])
    ahead, behind = Updater(_seed_loss(0)), Updater(_seed_loss(1))
    ahead.step(make_batch())
    behind_state = Updater(_seed_loss(1))
    behind_state.step(make_batch())
    behind_state.step(make_batch())
    behind.load_state_dict(behind_state.state_dict())
    with pytest.raises(ValueError, match="different steps"):
        VectorizedUpdater([ahead, behind])

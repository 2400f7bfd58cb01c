"""bench/device_suite.py: every figure as one JSON line, on a CPU in its smoke mode."""

import json

import pytest
import torch

from bench import device_suite

FIGURES = {
    "updates_per_s/tqc_rl": "updates/s",
    "updates_per_s/torchrl": "updates/s",
    "updates_per_s/sb3_contrib": "updates/s",
    "updates_per_s/tqc_rl_vs_faster_peer": "x",
    "env_steps_per_s/tqc_rl": "env steps/s",
    "env_steps_per_s/sb3_contrib": "env steps/s",
    "env_steps_per_s/tqc_rl_vs_faster_peer": "x",
    "total_env_steps_per_s/S=1": "env steps/s",
    "total_env_steps_per_s/S=4": "env steps/s",
    "total_env_steps_per_s/S=16": "env steps/s",
    "tf32_atom_error": "max |atom error| / max |atom|",
    "toy_sweep_s": "s",
    "suite_wall_s": "s",
}


@pytest.mark.xdist_group("device_suite")
def test_smoke_suite_prints_every_figure_once(capsys) -> None:
    threads = torch.get_num_threads()
    try:
        assert device_suite.main(["--smoke", "--device", "cpu"]) == 0
    finally:
        torch.set_num_threads(threads)
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()
             if line.startswith("{")]  # fmt: skip
    figures = {line["figure"]: line for line in lines}
    assert list(figures) == list(FIGURES)  # each once, in this order
    for name, line in figures.items():
        assert line["unit"] == FIGURES[name]
        assert line["device"].startswith("cpu: ")
        assert line["value"] > 0, line
    rates = {name: figures[f"updates_per_s/{name}"]["value"] for name in ("torchrl", "sb3_contrib")}
    ratio = figures["updates_per_s/tqc_rl"]["value"] / max(rates.values())
    assert figures["updates_per_s/tqc_rl_vs_faster_peer"]["value"] == pytest.approx(ratio, 1e-2)
    assert (
        figures["total_env_steps_per_s/S=1"]["value"] == figures["env_steps_per_s/tqc_rl"]["value"]
    )
    assert figures["total_env_steps_per_s/S=16"]["settings"]["vectorized"]
    assert figures["tf32_atom_error"]["settings"]["tf32"] == "emulated on the CPU"
    assert figures["toy_sweep_s"]["settings"]["seeds"] == 1
    assert figures["suite_wall_s"]["settings"]["torch_threads"] == 1


def test_emulated_tf32_rounds_to_ten_mantissa_bits() -> None:
    x = torch.tensor([1.0, 1.0 + 2**-11, 1.0 + 3 * 2**-11, 1.0 + 2**-10, -3.0e-5])
    rounded = device_suite.round_to_tf32(x)
    # halfway cases go to the even mantissa; 2**-10 is representable
    expected = torch.tensor([1.0, 1.0, 1.0 + 2**-9, 1.0 + 2**-10, 0.0])
    torch.testing.assert_close(rounded[:4], expected[:4], rtol=0, atol=0)
    assert (rounded[4] - x[4]).abs() <= x[4].abs() * 2**-11
    bits = rounded.view(torch.int32) & 0x1FFF
    assert not bits.any()  # the 13 low mantissa bits are cleared
    a, b = torch.randn(8, 64), torch.randn(64, 8)
    with device_suite.EmulatedTF32():
        emulated = a @ b
    exact = device_suite.round_to_tf32(a).double() @ device_suite.round_to_tf32(b).double()
    torch.testing.assert_close(emulated.double(), exact, rtol=1e-5, atol=1e-5)
    assert not torch.equal(emulated, a @ b)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--device", "gpu0"], "--device must be a torch device"),
        (["--device", "meta"], "--device must be cpu or cuda"),
        (["--only", "updates,nope"], "--only must name parts among"),
        (["--toy-seeds", "0"], "--toy-seeds must be >= 1"),
        (["--threads", "0"], "--threads must be >= 1"),
    ],
)
def test_bad_arguments_are_one_line_exit_2(argv: list[str], message: str, capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        device_suite.main(argv)
    assert exit_info.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert message in error, error


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_without_cuda_is_refused(capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        device_suite.main(["--device", "cuda"])
    assert exit_info.value.code == 2
    assert "CUDA is not available" in capsys.readouterr().err

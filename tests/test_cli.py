"""The ``tqc-rl`` command line: flags and overrides in any order, quiet dependencies, -v."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from helpers import tiny_run

from tqc_rl.cli import _mujoco_warning, build_parser, main

TQC_RL = str(Path(sys.executable).with_name("tqc-rl"))  # the console script
# lines of the dependencies that a default run hides (tqc_rl.cli.quiet_dependencies)
NOISE = (
    "[torchrl][INFO]",
    "No CUDA runtime is found",
    "Profiler record function",
    "Profiler function",
    "settotalmass",
)


@pytest.mark.parametrize(
    "argv",
    [
        ["quick", "total_steps=300", "--seeds", "0-2", "--print-config"],
        ["quick", "--seeds", "0-2", "total_steps=300", "--print-config"],
        ["--print-config", "--seeds", "0-2", "quick", "total_steps=300"],
        ["--seeds", "0-2", "quick", "--print-config", "total_steps=300", "eval.episodes=2"],
    ],
)
def test_train_takes_flags_and_overrides_in_any_order(argv, capsys) -> None:
    assert main(["train", *argv]) == 0
    configs = yaml.safe_load(capsys.readouterr().out)
    assert [config["seed"] for config in configs] == [0, 1, 2]
    assert {config["total_steps"] for config in configs} == {300}


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (
            ["sweep", "quick", "seed=[1|2]", "--seeds", "0-1", "total_steps=9", "--retries", "3"],
            {"recipe": "quick", "items": ["seed=[1|2]", "total_steps=9"], "seeds": "0-1"},
        ),
        (
            ["sweep", "--seeds", "0-1", "quick", "seed=[1|2]", "total_steps=9"],
            {"recipe": "quick", "items": ["seed=[1|2]", "total_steps=9"], "seeds": "0-1"},
        ),
        (["toy", "preset=quick", "-v", "seeds=2"], {"overrides": ["preset=quick", "seeds=2"]}),
        (
            ["train", "--resume", "A", "total_steps=9", "--resume", "B"],
            {"resume": ["A", "B"], "items": ["total_steps=9"]},
        ),
        (["overestimation", "A", "--pairs", "3", "B"], {"runs": ["A", "B"], "pairs": 3}),
    ],
)
def test_every_subcommand_mixes_flags_and_positionals(argv, expected) -> None:
    args = vars(build_parser().parse_args(argv))
    assert {key: args[key] for key in expected} == expected


@pytest.mark.parametrize(
    ("argv", "verbose"),
    [
        (["list"], False),
        (["-v", "list"], True),
        (["--verbose", "list"], True),
        (["list", "-v"], True),
        (["train", "quick", "x=1", "--verbose"], True),
    ],
)
def test_verbose_is_a_global_flag(argv, verbose) -> None:
    assert build_parser().parse_args(argv).verbose is verbose


def test_unknown_flags_still_fail(capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "quick", "--bogus", "total_steps=3"])
    assert exit_info.value.code == 2
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err


def test_other_mujoco_warnings_still_show(capsys) -> None:
    _mujoco_warning("compiler attribute 'settotalmass' is deprecated and will be removed")
    _mujoco_warning("Nan, Inf or huge value in QACC at DOF 0")
    assert capsys.readouterr().err == "WARNING: Nan, Inf or huge value in QACC at DOF 0\n"


def test_dropped_torch_notes_are_only_those(caplog) -> None:
    main(["list"])  # installs the filters
    logger = logging.getLogger("torch.utils.cpp_extension")
    with caplog.at_level(logging.WARNING, logger=logger.name):
        logger.warning("No CUDA runtime is found, using CUDA_HOME='%s'", "/usr/local")
        logger.warning("something else")
    assert [record.getMessage() for record in caplog.records] == ["something else"]


def _tqc_rl(*argv: str, cwd: Path) -> subprocess.CompletedProcess:
    # CUDA_HOME names a folder: without a GPU, inductor's import of cpp_extension notes it
    env = {**os.environ, "CUDA_HOME": str(cwd)}
    return subprocess.run([TQC_RL, *argv], capture_output=True, text=True, cwd=cwd, env=env,
                          timeout=600)  # fmt: skip


def _noise(text: str) -> list[str]:
    return [line for line in text.splitlines() if any(word in line for word in NOISE)]


@pytest.mark.timeout(600)  # one compiled update (about a minute on 2 cores)
def test_a_default_run_prints_its_result_and_nothing_of_the_dependencies(tmp_path) -> None:
    overrides = tiny_run({"optim.compile": "true", "total_steps": 40}, drop=("eval.interval",))
    run = _tqc_rl("train", "quick", *overrides, f"logging.root={tmp_path}", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("completed at env step 40"), run.stdout
    assert len(run.stdout.splitlines()) == 1, run.stdout
    assert _noise(run.stderr) == [], run.stderr


# Runs the CLI, then logs a TorchRL INFO line (what TorchRL's storages print when built).
_THEN_TORCHRL_INFO = (
    "import sys; from torchrl import torchrl_logger; from tqc_rl.cli import main; "
    "code = main(sys.argv[1:]); torchrl_logger.info('a TorchRL note'); sys.exit(code)"
)


@pytest.mark.parametrize("verbose", [True, False])
def test_verbose_shows_the_dependencies(verbose: bool, tmp_path) -> None:
    overrides = tiny_run({"total_steps": 20})
    argv = [*(["-v"] if verbose else []), "train", "quick", *overrides, f"logging.root={tmp_path}"]
    run = subprocess.run([sys.executable, "-c", _THEN_TORCHRL_INFO, *argv], capture_output=True,
                         text=True, cwd=tmp_path, timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("completed at env step 20"), run.stdout
    assert ("a TorchRL note" in run.stdout) is verbose, run.stdout


@pytest.mark.parametrize("recipe", ["hopper", "halfcheetah"])
def test_print_config_prints_only_yaml(recipe, tmp_path) -> None:
    printed = _tqc_rl("train", recipe, "--print-config", cwd=tmp_path)
    assert printed.returncode == 0 and printed.stderr == "", printed.stderr
    (config,) = yaml.safe_load(printed.stdout)
    assert config["recipe"] == recipe
    assert list(tmp_path.iterdir()) == [], "MuJoCo wrote MUJOCO_LOG.TXT"
    if recipe == "halfcheetah":  # its model sets settotalmass: MuJoCo's note is back with -v
        verbose = _tqc_rl("-v", "train", recipe, "--print-config", cwd=tmp_path)
        assert "settotalmass" in verbose.stderr

"""A plain (non-editable) install carries the recipes: built wheel, scratch venv, its CLI."""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
RECIPE_FILES = sorted(p.stem for p in (ROOT / "recipes").glob("*.py") if not p.stem[0] == "_")


# PYTHONPATH may name a checkout (and its tqc_rl.egg-info from a build): not for the install.
ENV = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}


def _run(*argv: str | Path, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(arg) for arg in argv], capture_output=True, text=True, check=True, env=ENV, **kwargs
    )


@pytest.mark.timeout(120)  # a wheel build, a venv, two CLI calls
def test_wheel_installs_the_recipes(tmp_path: Path) -> None:
    source = tmp_path / "source"  # a copy: a build leaves build/ and *.egg-info behind
    ignore = shutil.ignore_patterns(".*", "build", "*.egg-info", "__pycache__", "runs")
    shutil.copytree(ROOT, source, ignore=ignore)
    _run(sys.executable, "-m", "pip", "wheel", source, "--no-deps", "--no-build-isolation",
         "-q", "-w", tmp_path / "dist", cwd=tmp_path)  # fmt: skip
    (wheel,) = (tmp_path / "dist").glob("tqc_rl-*.whl")
    venv = tmp_path / "venv"
    _run(sys.executable, "-m", "venv", "--without-pip", venv)
    python = venv / "bin" / "python"
    _run(sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--no-index",
         "-q", wheel)  # fmt: skip
    purelib = Path(_run(python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))")
                   .stdout.strip())  # fmt: skip
    # The dependencies (torch, torchrl, ...) from this environment, as plain paths: no .pth of
    # this environment runs there, so an editable install of tqc_rl here stays invisible.
    dependencies = [sysconfig.get_path("purelib"), *site.getsitepackages()]
    (purelib / "dependencies.pth").write_text("\n".join(dict.fromkeys(dependencies)) + "\n")
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    where = _run(python, "-c", "import tqc_rl.recipes as r; print(r.__file__)", cwd=outside)
    assert Path(where.stdout.strip()).is_relative_to(purelib), where.stdout
    listed = _run(venv / "bin" / "tqc-rl", "list", cwd=outside).stdout.splitlines()
    assert sorted(line.split()[0] for line in listed) == RECIPE_FILES
    printed = _run(venv / "bin" / "tqc-rl", "train", "quick", "seed=4", "--print-config",
                   cwd=outside).stdout  # fmt: skip
    (config,) = yaml.safe_load(printed)
    assert (config["recipe"], config["env"]["id"], config["seed"]) == ("quick", "Pendulum-v1", 4)

"""The appendix studies: their runs, networks, smoke runs, TD3 resume, figures and bad input."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import tiny_run
from test_train_resume import CHECKPOINT_PARTS, assert_same_state, logged_metrics
from torchrl.data import Bounded

from tqc_rl.cli import main
from tqc_rl.train import TrainConfig, resume, train
from tqc_rl.train.algorithms import EnvSpecs, build_algorithm
from tqc_rl.train.checkpoint import load_checkpoint
from tqc_rl.train.config import (
    apply_overrides,
    config_from_dict,
    validate_config,
    variant_name,
)
from tqc_rl.train.plotting import plot_study
from tqc_rl.train.recipes import RECIPES
from tqc_rl.train.rundir import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    EVALUATIONS_FILE,
    SUMMARY_FILE,
    write_config,
)

STUDIES = [name for name in RECIPES if name.startswith("appendix_")]

RECIPES_DIR = Path(__file__).resolve().parents[1] / "recipes"
TABLE_6 = {"Hopper-v5": (5, 3_000_000), "HalfCheetah-v5": (0, 5_000_000),
           "Walker2d-v5": (2, 5_000_000), "Ant-v5": (2, 5_000_000),
           "Humanoid-v5": (2, 10_000_000)}  # fmt: skip
FIVE = [(env_id, 0) for env_id in TABLE_6]
SMALL, BIG = (256, 256), (512, 512, 512)
SMOKE = tiny_run(drop=("networks.actor_cells",))  # the studies' 2x256 actors are kept


TABLE_6_D = "Table 6"  # stands for the environment's d in an expected run


def tqc(n: int = 5, m: int = 25, d: int | str = TABLE_6_D) -> tuple:
    """A run's description (see :func:`described`) for the paper's TQC."""
    return ("tqc", "TQC", n, m, d, BIG, True, None)


def variant(
    name: str,
    n: int,
    m: int,
    d: int | str | None,
    cells: tuple,
    pooled: bool = False,
    k: float | None = None,
) -> tuple:
    """A run's description for the named variant ``name`` (its algorithm: the family)."""
    family = "td3" if name.endswith("TD3") else "sac" if name.endswith("SAC") else "tqc"
    return (family, name, n, m, d, cells, pooled, k)


def described(config: TrainConfig) -> tuple:
    """(algorithm, variant name, N, M, d, critic cells, pooled, k) of a run."""
    return (config.algorithm, variant_name(config), config.networks.n_critics,
            config.networks.n_quantiles, config.loss.top_quantiles_to_drop_per_net,
            config.networks.critic_cells, config.loss.pooled, config.loss.k)  # fmt: skip


def expected_runs(study: str) -> dict[tuple[str, str, int], tuple]:
    """What docs/studies.md says each study runs: (label, env id, random steps) -> run.

    ``d=TABLE_6_D`` stands for the environment's Table 6 value, ``d=None`` for no truncation.
    """
    if study == "appendix_d1":
        table = {f"N={n}": tqc(n=n, d=2) for n in (1, 2, 3, 5, 10)}
    elif study == "appendix_d2":
        table = {f"M={m}": tqc(m=m) for m in (10, 25, 50, 100)}
    elif study == "appendix_d3":
        runs = {}
        for env_id, random_steps in [("Hopper-v5", 0), ("HalfCheetah-v5", 0),
                                     ("HalfCheetah-v5", 10_000)]:  # fmt: skip
            for d in (0, 1, 2, 3, 5, 7):
                runs[(f"d={d}", env_id, random_steps)] = tqc(d=d)
        return runs
    elif study == "appendix_e":
        table = {
            "TD3": variant("TD3", 2, 1, None, SMALL),
            "BTD3": variant("BTD3", 2, 1, None, BIG),
            "QTD3": variant("QTD3", 5, 25, None, SMALL),
            "QBTD3": variant("QBTD3", 5, 25, None, BIG),
            "QTTD3 d=0": variant("QTTD3", 5, 25, 0, SMALL),
            "QTTD3 d=2": variant("QTTD3", 5, 25, 2, SMALL),
            "QBTTD3 d=0": variant("QBTTD3", 5, 25, 0, BIG),
            "QBTTD3 d=2": variant("QBTTD3", 5, 25, 2, BIG),
            "QTPTD3 d=2": variant("QTPTD3", 5, 25, 2, SMALL, pooled=True),
            "QBTPTD3 d=2": variant("QBTPTD3", 5, 25, 2, BIG, pooled=True),
        }
    elif study == "appendix_f1":
        table = {
            f"{name} N={n}": variant(name, n, 1, None, cells)
            for name, cells in (("SAC", SMALL), ("BSAC", BIG))
            for n in (2, 3, 4, 6)
        }
    elif study == "appendix_f2":
        table = {
            f"{name} k={k:g}": variant(name, 2, m, None, cells, k=k)
            for name, m, cells in (
                ("SAC", 1, SMALL),
                ("BSAC", 1, BIG),
                ("QSAC", 25, SMALL),
                ("QBSAC", 25, BIG),
            )  # fmt: skip
            for k in (0.0, 0.25, 0.5, 0.75, 1.0)
        }
    else:
        assert study == "appendix_f3"
        table = {
            f"{name} N={n}": variant(name, n, 25, TABLE_6_D, cells, pooled=True)
            for name, cells in (("TQC-small", SMALL), ("TQC", BIG))
            for n in (2, 5)
        }
    # the TD3 family's random steps (its reference code), the SAC family's (the authors' code)
    warmup = {"appendix_e": 25_000, "appendix_f1": 1_000, "appendix_f2": 1_000}.get(study, 0)
    return {(label, env_id, warmup): run for label, run in table.items() for env_id, _ in FIVE}


@pytest.mark.parametrize(
    "study, family_steps",
    [("appendix_e", 25_000), ("appendix_f1", 1_000), ("appendix_f2", 1_000), ("appendix_f3", 0)],
)
def test_warmup_is_the_familys_and_settable_from_the_cli(study, family_steps, capsys) -> None:
    assert {config.random_steps for config in RECIPES[study].build()} == {family_steps}
    assert main(["train", study, "random_steps=1234", "--print-config"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert {config["random_steps"] for config in printed} == {1234}


@pytest.mark.parametrize("study", STUDIES)
def test_study_expands_into_its_documented_runs(study: str) -> None:
    configs = RECIPES[study].build()
    expected = expected_runs(study)
    found = {(c.label, c.env.id, c.random_steps): c for c in configs}
    assert len(found) == len(configs) == len(expected)
    assert found.keys() == expected.keys()
    for key, config in found.items():
        validate_config(config)
        drop, steps = TABLE_6[config.env.id]
        run = expected[key]
        if study == "appendix_d2":  # d scaled with M to keep Table 6's proportion d / 25
            run = (*run[:4], round(drop * config.networks.n_quantiles / 25), *run[5:])
        elif run[4] == TABLE_6_D:
            run = (*run[:4], drop, *run[5:])
        assert described(config) == run, key
        assert (config.recipe, config.seed, config.total_steps) == (study, 0, steps)
        assert config.networks.actor_cells == SMALL and config.replay.batch_size == 256
        assert config.optim.actor_lr == config.optim.critic_lr == config.optim.alpha_lr == 3e-4
        assert (config.loss.gamma, config.optim.tau, config.eval.interval) == (0.99, 0.005, 1000)


def test_d2_drops_keep_the_proportion_of_table_6() -> None:
    drops = {(c.env.id, c.networks.n_quantiles): c.loss.top_quantiles_to_drop_per_net
             for c in RECIPES["appendix_d2"].build()}  # fmt: skip
    assert [drops["Hopper-v5", m] for m in (10, 25, 50, 100)] == [2, 5, 10, 20]
    assert [drops["Walker2d-v5", m] for m in (10, 25, 50, 100)] == [1, 2, 4, 8]
    assert {drops["HalfCheetah-v5", m] for m in (10, 25, 50, 100)} == {0}


def test_study_file_runs_like_the_cli(tmp_path: Path, capsys) -> None:
    """``python recipes/appendix_f3.py ...`` is ``tqc-rl train appendix_f3 ...``."""
    overrides = ["seed=2", "--print-config"]
    assert main(["train", "appendix_f3", *overrides]) == 0
    from_cli = yaml.safe_load(capsys.readouterr().out)
    script = subprocess.run(
        [sys.executable, str(RECIPES_DIR / "appendix_f3.py"), *overrides],
        capture_output=True, text=True, cwd=tmp_path, check=True,
    )  # fmt: skip
    assert yaml.safe_load(script.stdout) == from_cli
    assert len(from_cli) == len(RECIPES["appendix_f3"].build()) and from_cli[0]["seed"] == 2


@pytest.mark.parametrize("study", STUDIES)
def test_study_is_listed_with_its_figure(study: str, capsys) -> None:
    assert main(["list"]) == 0
    (line,) = [line for line in capsys.readouterr().out.splitlines() if line.startswith(study)]
    assert re.search(r"Figures? \d+", line)
    labels = {config.label for config in RECIPES[study].build()}
    assert f"{len(labels)} runs x" in line


def first_environment_runs() -> list[TrainConfig]:
    """Each study's distinct (variant, random start) on its first environment."""
    runs = []
    for study in STUDIES:
        seen = set()
        for config in RECIPES[study].build():
            key = (variant_name(config), config.random_steps > 0)
            if key not in seen and (config.env.id == "Hopper-v5" or config.random_steps):
                seen.add(key)
                runs.append(config)
    return runs


SMOKE_RUNS = first_environment_runs()


def test_smoke_runs_cover_every_variant_of_every_study() -> None:
    covered = {(config.recipe, variant_name(config)) for config in SMOKE_RUNS}
    for study in STUDIES:
        names = {variant_name(config) for config in RECIPES[study].build()}
        assert {(study, name) for name in names} <= covered


@pytest.mark.parametrize("config", SMOKE_RUNS, ids=lambda c: f"{c.recipe}-{c.label}-{c.env.id}")
def test_study_run_smoke(config: TrainConfig, tmp_path: Path) -> None:
    # HalfCheetah*'s random start, scaled down so that updates still happen within 100 steps
    random_start = ["random_steps=50"] if config.random_steps else []
    config = apply_overrides(config, [*SMOKE, *random_start, f"logging.root={tmp_path}"])
    result = train(config)
    assert result.status == "completed" and result.step == 100
    saved = yaml.safe_load((result.run_dir / CONFIG_FILE).read_text())
    assert config_from_dict(saved) == config
    assert json.loads((result.run_dir / SUMMARY_FILE).read_text())["env_steps"] == 100
    evaluations = np.loadtxt(result.run_dir / EVALUATIONS_FILE, delimiter=",", ndmin=2)
    assert evaluations[:, 0].tolist() == [50, 100] and np.isfinite(evaluations).all()
    assert load_checkpoint(result.run_dir / CHECKPOINT_FILE)["step"] == 100
    loss_log = result.run_dir / "metrics" / "scalars" / "train" / "loss_qvalue.csv"
    first_logged = int(loss_log.read_text().splitlines()[0].split(",")[0])
    # updates start once max(random, batch) = 50 or 16 steps are stored: the first log
    # (every 25 steps) with a loss is at step 75 or 25
    assert first_logged == (75 if random_start else 25)


HOPPER = EnvSpecs(observation_dim=11, action_spec=Bounded(-1.0, 1.0, (3,)))


@pytest.mark.parametrize("config", SMOKE_RUNS, ids=lambda c: f"{c.recipe}-{c.label}")
def test_config_tells_the_truth_about_the_networks(config: TrainConfig) -> None:
    """The networks built from a study run's config have the sizes its config says."""
    loss = build_algorithm(config, HOPPER).updater.loss
    weights = [w for key, w in loss.qvalue_network_params.flatten_keys().items()
               if key.endswith("weight")]  # fmt: skip
    nets = config.networks
    assert {w.shape[0] for w in weights} == {nets.n_critics}
    assert [w.shape[-1] for w in weights] == [*nets.critic_cells, nets.n_quantiles]
    actor = [w for key, w in loss.actor_network_params.flatten_keys().items()
             if key.endswith("weight")]  # fmt: skip
    assert [w.shape[0] for w in actor[:-1]] == list(nets.actor_cells)


TD3_RESUME = tiny_run(
    {
        "random_steps": 0,  # the TD3 family warms up for 25 000 steps; here 32 (the batch)
        "networks.critic_cells": "16,16",
        "replay.batch_size": 32,
        "replay.capacity": 1000,
        "eval.interval": 100,
        "eval.episodes": 2,
        "logging.interval": 50,
        "checkpoint.interval": 100,
        "seed": 3,
    },
    drop=("total_steps", "networks.actor_cells"),
)


def test_td3_variant_resumes_bitwise(tmp_path: Path) -> None:
    """131 steps (99 critic updates, odd: mid actor delay) + resume == 200 straight."""
    (td3,) = [c for c in RECIPES["appendix_e"].build()
              if c.label == "QTTD3 d=2" and c.env.id == "Hopper-v5"]  # fmt: skip
    config = apply_overrides(td3, [*TD3_RESUME, f"logging.root={tmp_path}"])
    straight = train(apply_overrides(config, ["total_steps=200"]), tmp_path / "straight")
    first = train(apply_overrides(config, ["total_steps=131"]), tmp_path / "split")
    assert first.step == 131
    assert load_checkpoint(first.run_dir / CHECKPOINT_FILE)["algorithm"]["critic_steps"] == 99
    assert resume(tmp_path / "split", ["total_steps=200"]).step == 200
    a = load_checkpoint(straight.run_dir / CHECKPOINT_FILE)
    b = load_checkpoint(tmp_path / "split" / CHECKPOINT_FILE)
    assert a["algorithm"]["critic_steps"] == b["algorithm"]["critic_steps"] == 200 - 32
    for part in CHECKPOINT_PARTS:
        assert_same_state(a[part], b[part], part)
    assert logged_metrics(straight.run_dir) == logged_metrics(tmp_path / "split")


def fake_run(root: Path, config: TrainConfig, seed: int, returns: list[float]) -> None:
    """A run directory as the loop writes it: config.yaml and evaluations.csv."""
    name = f"{config.recipe}-{config.label}-{config.env.id}-{config.random_steps}-{seed}"
    run_dir = root / name.replace(" ", "_")
    run_dir.mkdir(parents=True)
    write_config(run_dir, config)
    lines = [f"{1000 * (i + 1)},{value!r},0.0\n" for i, value in enumerate(returns)]
    (run_dir / EVALUATIONS_FILE).write_text("".join(lines))


def trailing_mean(values: list[float], window: int) -> list[float]:
    return [float(np.mean(values[max(0, i + 1 - window) : i + 1])) for i in range(len(values))]


@pytest.fixture
def f3_runs(tmp_path: Path) -> Path:
    """Two panels x two labels x two seeds of appendix_f3 (written in reverse order), one
    seed shorter, and a run of another recipe that must be left out."""
    configs = {(c.env.id, c.label): c for c in RECIPES["appendix_f3"].build()}
    for env_id in ("HalfCheetah-v5", "Hopper-v5"):
        for label in ("TQC N=5", "TQC-small N=2"):
            for seed, offset in ((0, 0.0), (1, 4.0)):
                returns = [offset + 10.0 * i + (label == "TQC N=5") for i in range(6 - seed)]
                fake_run(tmp_path, configs[env_id, label], seed, returns)
    fake_run(tmp_path, RECIPES["hopper"].build()[0], 0, [1e6, 1e6])
    return tmp_path


def test_plot_study_panels_and_series(f3_runs: Path, tmp_path: Path) -> None:
    figure, counts = plot_study("appendix_f3", [f3_runs], tmp_path / "f3.png", window=3)
    assert (tmp_path / "f3.png").read_bytes()[:4] == b"\x89PNG"
    axes = figure.get_axes()
    assert [ax.get_title() for ax in axes] == ["Hopper-v5", "HalfCheetah-v5"]  # study order
    for ax in axes:
        assert [line.get_label() for line in ax.get_lines()] == ["TQC-small N=2", "TQC N=5"]
        assert [t.get_text() for t in ax.get_legend().get_texts()] == ["TQC-small N=2", "TQC N=5"]
        assert len(ax.collections) == 2  # one std band per curve
        for line in ax.get_lines():
            bonus = float(line.get_label() == "TQC N=5")
            seeds = [[offset + 10.0 * i + bonus for i in range(6)] for offset in (0.0, 4.0)]
            smoothed = np.array([trailing_mean(s, 3)[:5] for s in seeds])  # cut to 5 evals
            np.testing.assert_allclose(line.get_xdata(), [1000, 2000, 3000, 4000, 5000])
            np.testing.assert_allclose(line.get_ydata(), smoothed.mean(0))
            band = ax.collections[ax.get_lines().index(line)].get_paths()[0].vertices[:, 1]
            mean = smoothed.mean(0)  # the seeds are 4 apart: std 2
            np.testing.assert_allclose([band.min(), band.max()], [mean.min() - 2, mean.max() + 2])
    assert counts == {(env, label): 2 for env in ("Hopper-v5", "HalfCheetah-v5")
                      for label in ("TQC-small N=2", "TQC N=5")}  # fmt: skip


def test_plot_study_star_panel_and_cli(tmp_path: Path, f3_runs: Path, capsys) -> None:
    for config in RECIPES["appendix_d3"].build():
        if config.label == "d=2" and config.env.id == "HalfCheetah-v5":
            fake_run(tmp_path / "d3", config, 0, [1.0, 2.0])
    figure, _ = plot_study("appendix_d3", [tmp_path / "d3"], tmp_path / "d3.png")
    titles = [ax.get_title() for ax in figure.get_axes()]
    assert titles == ["HalfCheetah-v5", "HalfCheetah-v5* (10000 random steps)"]
    output = tmp_path / "cli.png"
    argv = ["plot-study", "appendix_f3", str(f3_runs), "-o", str(output), "--labels", "TQC N=*"]
    assert main(argv) == 0
    out = capsys.readouterr().out.splitlines()
    assert out == ["Hopper-v5, TQC N=5: 2 runs", "HalfCheetah-v5, TQC N=5: 2 runs",
                   f"wrote {output}"]  # fmt: skip


def test_train_seeds_option_repeats_the_study_per_seed(capsys) -> None:
    assert main(["train", "appendix_f3", "--seeds", "0-1", "--print-config"]) == 0
    configs = yaml.safe_load(capsys.readouterr().out)
    runs = len(RECIPES["appendix_f3"].build())
    assert [c["seed"] for c in configs] == [0] * runs + [1] * runs
    assert [c["label"] for c in configs[:runs]] == [c["label"] for c in configs[runs:]]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["train", "quick", "variant=QPTD3"], "unknown variant 'QPTD3'; did you mean 'QTPTD3'?"),
        (["train", "quick", "varient=QTD3"], "did you mean 'variant'?"),
        (["train", "quick", "algorithm=variant"], "algorithm must be one of tqc, sac, td3"),
        (["train", "quick", "algorithm=sca"], "did you mean 'sac'?"),
        (
            ["train", "appendix_f2", "loss.k=1.5"],
            "loss.k must be in [0, 1] (1: min over critics, 0: max), got 1.5",
        ),
        (["train", "appendix_e", "loss.pooled=true"], "loss.pooled=true (P) needs truncation (T)"),
        (["train", "quick", "loss.k=0.5"], "loss.k applies only to algorithm=sac"),
        (["train", "quick", "algorithm=sac"], "algorithm=sac does not truncate"),
        (
            ["train", "quick", "variant=TD3", "loss.top_quantiles_to_drop_per_net=0"],
            "needs quantile critics (networks.n_quantiles > 1) for algorithm=td3",
        ),
        (["train", "quick", "variant=QTD3", "networks.n_critics=1"], "n_critics must be >= 2"),
        (["train", "hopper", "loss.top_quantiles_to_drop_per_net=none"], "does not apply to algo"),
        (["train", "appendix_e", "networks.critic_hidden_dtype=bfloat16"], "only to algorithm=tqc"),
        (["train", "appendix_f3", "seed=1", "--seeds", "0-1"], "either with --seeds or as a seed="),
        (["train", "--resume", ".", "--seeds", "0-1"], "cannot be used with --resume"),
        (["plot-study", "appendix_z", "."], "unknown recipe 'appendix_z'"),
        (["plot-study", "appendix_e", ".", "--window", "0"], "window must be >= 1"),
    ],
)
def test_bad_input_is_one_line_exit_2(argv, message, tmp_path: Path, capsys) -> None:
    root = tmp_path / "runs"
    extra = [f"logging.root={root}"] if argv[0] == "train" and "--seeds" not in argv else []
    if argv[0] == "plot-study":
        (tmp_path / "run").mkdir()
        (tmp_path / "run" / CONFIG_FILE).write_text("{}")
        argv = [arg if arg != "." else str(tmp_path / "run") for arg in argv]
    assert main([*argv, *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not root.exists()

"""The studies of Appendices D, E and F as recipes: each expands into its list of runs.

A study is a recipe whose ``build()`` returns one :class:`TrainConfig` per (variant,
environment): Table 5 hyperparameters and the environment's Table 6 step count
(:func:`~tqc_rl.train.recipes.paper_config`), seed 0, with the study's changes. ``label``
names the run's curve in the study's figure (``tqc-rl plot-study``). Values the appendix
does not state (the grids of N, M, d and k, the environments, BTD3) are ours; see
``docs/studies.md``.
"""

from __future__ import annotations

from tqc_rl.train.config import TrainConfig
from tqc_rl.train.recipes import PAPER_ENVIRONMENTS, paper_config, register_recipe
from tqc_rl.variants import parse_variant

# Ours: the appendix figures' environments are not listed in the text; the five of Table 6.
STUDY_ENVIRONMENTS: tuple[str, ...] = tuple(PAPER_ENVIRONMENTS)
ATOMS = 25  # M of Table 5
D1_CRITICS = (1, 2, 3, 5, 10)  # ours; M = 25, d = 2 (Figure 10)
D2_ATOMS = (10, 25, 50, 100)  # ours; d = round(d_Table6 * M / 25) (Figure 11)
D3_DROPS = (0, 1, 2, 3, 5, 7)  # ours; N = 5, M = 25 (Figure 12)
D3_ENVIRONMENTS = ("hopper", "halfcheetah")
STARRED_RANDOM_STEPS = 10_000  # HalfCheetah*: softlearning issue 75's initial exploration
# Figure 13: TD3 with Q, B, T and P, d in {0, 2}. BTD3 is ours (the B switch alone). With
# d = 0 the P switch changes nothing (nothing is dropped, see docs/variants.md), so only
# the T variants without P run at d = 0.
E_RUNS: tuple[tuple[str, int | None], ...] = (
    ("TD3", None),
    ("BTD3", None),
    ("QTD3", None),
    ("QBTD3", None),
    ("QTTD3", 0),
    ("QTTD3", 2),
    ("QBTTD3", 0),
    ("QBTTD3", 2),
    ("QTPTD3", 2),
    ("QBTPTD3", 2),
)
# Uniformly random env steps before the first update, per variant family (ours: the
# appendix does not say; docs/studies.md gives the reasons). TD3: its reference code's
# start_timesteps, which the Q/B/T/P switches of Appendix E modify. SAC: the SAC family of
# Appendix F changes only TQC's critic target, so it keeps TQC's warm-up (the official
# PyTorch code's 0). Override with random_steps=N on the command line.
WARMUP_RANDOM_STEPS = {"td3": 25_000, "sac": 0, "tqc": 0}
F1_CRITICS = (2, 3, 4, 6)  # ours: N under the min (Figures 14, 15)
F2_KS = (0.0, 0.25, 0.5, 0.75, 1.0)  # ours: k in [0, 1] (Figures 16, 17)
F3_CRITICS = (2, 5)  # Figure 18
STUDIES: tuple[str, ...] = (
    "appendix_d1",
    "appendix_d2",
    "appendix_d3",
    "appendix_e",
    "appendix_f1",
    "appendix_f2",
    "appendix_f3",
)
"""The study recipes, in appendix order."""


def _paper_run(study: str, environment: str, label: str) -> TrainConfig:
    """The paper recipe of ``environment`` (a key of ``PAPER_ENVIRONMENTS``), relabelled."""
    env_id, drop, steps, _ = PAPER_ENVIRONMENTS[environment]
    config = paper_config(study, env_id, drop, steps)
    config.label = label
    return config


def _variant_run(
    study: str,
    environment: str,
    label: str,
    name: str,
    *,
    n_critics: int,
    drop: int | None = None,
    k: float | None = None,
) -> TrainConfig:
    """A named variant (``algorithm=variant``) with its own critics, on the paper setting.

    Critic widths follow B (3x512, else 2x256), ``M`` is 25 with Q and 1 without, ``d`` is
    ``drop`` (default: Table 6's) with T and 0 without, ``loss.pooled`` follows P, and
    ``random_steps`` is the family's :data:`WARMUP_RANDOM_STEPS`.
    """
    switches = parse_variant(name)
    config = _paper_run(study, environment, label)
    config.algorithm, config.variant = "variant", name
    config.networks.critic_cells = switches.critic_cells
    config.networks.n_critics = n_critics
    config.networks.n_quantiles = ATOMS if switches.quantile else 1
    if not switches.truncate:
        config.loss.top_quantiles_to_drop_per_net = 0
    elif drop is not None:
        config.loss.top_quantiles_to_drop_per_net = drop
    config.loss.pooled = switches.pooled
    config.loss.k = k
    config.random_steps = WARMUP_RANDOM_STEPS[switches.family]
    return config


def _set(values: tuple[float, ...]) -> str:
    return "{" + ", ".join(f"{value:g}" for value in values) + "}"


def _runs(what: str, labels: int) -> str:
    return f"{what}; {labels} runs x {len(STUDY_ENVIRONMENTS)} environments"


@register_recipe(
    "appendix_d1",
    "TQC paper, Appendix D.1, Figure 10: "
    + _runs(f"TQC with N in {_set(D1_CRITICS)}, M=25, d=2", len(D1_CRITICS)),
)
def appendix_d1() -> list[TrainConfig]:
    runs = []
    for environment in STUDY_ENVIRONMENTS:
        for n_critics in D1_CRITICS:
            config = _paper_run("appendix_d1", environment, f"N={n_critics}")
            config.networks.n_critics = n_critics
            config.loss.top_quantiles_to_drop_per_net = 2
            runs.append(config)
    return runs


def scaled_drop(table_6_drop: int, n_quantiles: int) -> int:
    """``d`` for ``M`` atoms keeping Table 6's proportion ``d / 25``: ``round(d * M / 25)``."""
    return round(table_6_drop * n_quantiles / ATOMS)


@register_recipe(
    "appendix_d2",
    "TQC paper, Appendix D.2, Figure 11: "
    + _runs(f"TQC with M in {_set(D2_ATOMS)}, N=5, d=round(d_Table6 * M / 25)", len(D2_ATOMS)),
)
def appendix_d2() -> list[TrainConfig]:
    runs = []
    for environment in STUDY_ENVIRONMENTS:
        for n_quantiles in D2_ATOMS:
            config = _paper_run("appendix_d2", environment, f"M={n_quantiles}")
            config.networks.n_quantiles = n_quantiles
            loss = config.loss
            loss.top_quantiles_to_drop_per_net = scaled_drop(
                loss.top_quantiles_to_drop_per_net, n_quantiles
            )
            runs.append(config)
    return runs


@register_recipe(
    "appendix_d3",
    "TQC paper, Appendix D.3, Figure 12: TQC with d in "
    f"{_set(D3_DROPS)}, N=5, M=25 on Hopper, HalfCheetah and HalfCheetah* "
    f"({STARRED_RANDOM_STEPS} random steps); {len(D3_DROPS)} runs x 3 panels",
)
def appendix_d3() -> list[TrainConfig]:
    panels = [(environment, 0) for environment in D3_ENVIRONMENTS]
    panels.append(("halfcheetah", STARRED_RANDOM_STEPS))
    runs = []
    for environment, random_steps in panels:
        for drop in D3_DROPS:
            config = _paper_run("appendix_d3", environment, f"d={drop}")
            config.loss.top_quantiles_to_drop_per_net = drop
            config.random_steps = random_steps
            runs.append(config)
    return runs


def _td3_label(name: str, drop: int | None) -> str:
    return name if drop is None else f"{name} d={drop}"


@register_recipe(
    "appendix_e",
    "TQC paper, Appendix E, Figure 13: "
    + _runs("TD3 with Q/B/T/P, d in {0, 2}, N=5 (TD3, BTD3: 2), M=25", len(E_RUNS)),
)
def appendix_e() -> list[TrainConfig]:
    return [
        _variant_run(
            "appendix_e",
            environment,
            _td3_label(name, drop),
            name,
            n_critics=5 if parse_variant(name).quantile else 2,
            drop=drop,
        )
        for environment in STUDY_ENVIRONMENTS
        for name, drop in E_RUNS
    ]


@register_recipe(
    "appendix_f1",
    "TQC paper, Appendix F.1, Figures 14-15: "
    + _runs(f"SAC, BSAC with N in {_set(F1_CRITICS)} under the min", 2 * len(F1_CRITICS)),
)
def appendix_f1() -> list[TrainConfig]:
    return [
        _variant_run("appendix_f1", environment, f"{name} N={n_critics}", name, n_critics=n_critics)
        for environment in STUDY_ENVIRONMENTS
        for name in ("SAC", "BSAC")
        for n_critics in F1_CRITICS
    ]


@register_recipe(
    "appendix_f2",
    "TQC paper, Appendix F.2, Figures 16-17: "
    + _runs(f"k-SAC, kQ-SAC (SAC, BSAC, QSAC, QBSAC) with k in {_set(F2_KS)}", 4 * len(F2_KS)),
)
def appendix_f2() -> list[TrainConfig]:
    return [
        _variant_run("appendix_f2", environment, f"{name} k={k:g}", name, n_critics=2, k=k)
        for environment in STUDY_ENVIRONMENTS
        for name in ("SAC", "BSAC", "QSAC", "QBSAC")
        for k in F2_KS
    ]


@register_recipe(
    "appendix_f3",
    "TQC paper, Appendix F.3, Figure 18: "
    + _runs("TQC-small (2x256) and TQC (3x512) with N in {2, 5}", 2 * len(F3_CRITICS)),
)
def appendix_f3() -> list[TrainConfig]:
    return [
        _variant_run("appendix_f3", environment, f"{name} N={n_critics}", name, n_critics=n_critics)
        for environment in STUDY_ENVIRONMENTS
        for name in ("TQC-small", "TQC")
        for n_critics in F3_CRITICS
    ]

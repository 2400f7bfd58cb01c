"""The typed training configuration (OmegaConf structured), its overrides and validation."""

from __future__ import annotations

import copy
import difflib
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import torch

from tqc_rl import overrides
from tqc_rl.goals.her import STRATEGIES as HER_STRATEGIES
from tqc_rl.modules import BIG_CRITIC_CELLS, RESET_LAYERS, check_network_options
from tqc_rl.objectives.common import check_loss_options
from tqc_rl.objectives.functional import check_k
from tqc_rl.update import check_optimizer_options
from tqc_rl.variants import parse_variant, td3_variant_name

ALGORITHMS = ("tqc", "sac", "td3")
LOGGER_BACKENDS = ("csv", "tensorboard", "wandb")
NON_FINITE_POLICIES = ("stop", "reset")


@dataclass
class EnvConfig:
    """The Gymnasium environment (a continuous-action id, e.g. ``Hopper-v5``).

    ``non_finite`` is what a NaN or infinite observation or reward from a step does (an
    unstable simulator): ``stop`` the run, or ``reset`` the episode, dropping that
    transition and counting it (``train/non_finite_resets``).

    ``num_envs`` envs of the id collect for the one agent (sb3's ``n_envs``): each
    iteration the actor acts for all of them in one forward and each takes a step, so an
    iteration is ``num_envs`` env steps (and ``num_envs * optim.utd`` updates). Env ``i``
    is seeded :func:`~tqc_rl.envs.env_seed` ``(seed, i)`` (``seed`` itself for the first).
    """

    id: str = "Hopper-v5"
    non_finite: str = "stop"
    num_envs: int = 1


@dataclass
class NetworkConfig:
    """Actor and critic sizes (Table 5: actor 2x256, N = 5 critics of 3x512, M = 25 atoms)."""

    actor_cells: tuple[int, ...] = (256, 256)
    critic_cells: tuple[int, ...] = (512, 512, 512)
    n_critics: int = 5
    n_quantiles: int = 25
    # "bfloat16": the critic's hidden matmuls in bf16 (opt-in, algorithm=tqc); its speed is in
    # docs/performance.md, its effect on learning in docs/results.md
    critic_hidden_dtype: str = "float32"
    # SAC and TD3: M > 1 makes the critics quantile critics with the quantile Huber loss (Q);
    # M = 1 scalar critics with the squared error. TQC's critics are always quantile critics.
    # true: the actor and critics read observations normalised by running statistics
    # (tqc_rl.goals.RunningNormalizer, rl-baselines3-zoo's `normalize: True`), updated with
    # each collected observation and saved in the checkpoint
    normalize_observations: bool = False
    # Sample-efficiency options (docs/sample_efficient.md; the defaults are the paper's
    # networks). block: "mlp" or "simba" (SimBa's residual blocks, one per *_cells entry,
    # all of one width); layer_norm: a LayerNorm after each hidden linear layer of an mlp;
    # critic_dropout: DroQ's dropout, before the LayerNorm, in [0, 1).
    actor_block: str = "mlp"
    actor_layer_norm: bool = False
    critic_block: str = "mlp"
    critic_layer_norm: bool = False
    critic_dropout: float = 0.0
    # CrossQ's batch renormalisation before each critic linear layer (an mlp; needs
    # loss.crossq=true; tqc_rl.modules.EnsembleBatchRenorm)
    critic_batch_renorm: bool = False


@dataclass
class LossConfig:
    """Loss hyperparameters (Table 5: gamma 0.99, kappa 1; Table 6: d per environment).

    ``top_quantiles_to_drop_per_net`` is ``d`` (T, truncation); ``None`` takes the min over
    critics instead (SAC always, TD3 without T). ``pooled`` (P) truncates the pooled mixture
    rather than each critic alone; it needs truncation.
    """

    top_quantiles_to_drop_per_net: int | None = 2
    kappa: float = 1.0
    gamma: float = 0.99
    pooled: bool = True
    alpha_init: float = 1.0  # TQC and SAC: the temperature's initial value
    target_entropy: float | None = None  # None: -dim(A)
    k: float | None = None  # algorithm=sac: k min + (1 - k) max over critics; None: 1 (the min)
    # CrossQ (tqc and sac): no target critics, the current and next batch through the
    # critics in one forward (tqc_rl.objectives.common.MaxEntropyLoss's crossq)
    crossq: bool = False


@dataclass
class HerConfig:
    """Hindsight experience replay on a goal env (:class:`tqc_rl.goals.HindsightRelabeller`).

    With ``enabled``, each sampled transition is relabelled with probability
    ``1 - 1 / (1 + n_sampled_goal)`` (80% for 4) with a goal the ``strategy`` draws from its
    episode (``future``, ``final`` or ``episode``), and its reward recomputed.
    """

    enabled: bool = False
    strategy: str = "future"
    n_sampled_goal: int = 4


@dataclass
class ReplayConfig:
    """Uniform replay (Table 5: capacity 1e6, batch 256), stored on the training device."""

    capacity: int = 1_000_000
    batch_size: int = 256


@dataclass
class OptimConfig:
    """Adam learning rates and the soft target update rate (Table 5: 3e-4, tau 0.005)."""

    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    tau: float = 0.005
    # torch.compile the update (tqc_rl.update.Updater's fast path, compiled at the first
    # update); its measured speed-up is in docs/performance.md.
    compile: bool = False
    # TF32 fp32 matmuls when device is cuda (tqc_rl.update.configure_tf32; no effect on
    # CPU); its effect on the atoms is in docs/performance.md.
    tf32: bool = True
    # Gradient updates per env step (the update-to-data ratio), each on its own batch:
    # sb3's gradient_steps with train_freq=1.
    utd: int = 1
    # AdamW's decoupled weight decay of the actor and critics (0: Adam); BRO uses it.
    weight_decay: float = 0.0
    # Adam's first-moment decay (beta2 stays 0.999); CrossQ uses 0.5.
    adam_beta1: float = 0.9
    # Updates per actor and temperature step (DroQ's and sbx's policy_delay; 1: every
    # update); the critics step every update (tqc_rl.update.Updater, tqc and sac only).
    actor_delay: int = 1
    # Reinitialise the networks every reset_interval env steps (0: never): "all" their
    # layers or the "last" (output) ones, and the temperature too with reset_temperature
    # (tqc_rl.update.Updater.reset_networks; docs/sample_efficient.md).
    reset_interval: int = 0
    reset_layers: str = "all"
    reset_temperature: bool = False


@dataclass
class EvalConfig:
    """Paper protocol: every 1000 steps, 10 deterministic episodes; score = last 100."""

    interval: int = 1000
    episodes: int = 10
    final_window: int = 100


@dataclass
class LoggingConfig:
    """Where and how often to log; runs go to ``<root>/<recipe>/<timestamp>-seed<k>/``."""

    backend: str = "csv"
    interval: int = 500
    progress_bar: bool = True
    root: str = "runs"
    wandb_project: str = "tqc-rl"


@dataclass
class CheckpointConfig:
    """Periodic checkpoints (one file, replaced atomically) every ``interval`` env steps."""

    interval: int = 50_000


@dataclass
class TrainConfig:
    """Everything one training run needs.

    ``random_steps`` uniformly random actions come first (default 0, as in the official
    PyTorch code); gradient updates start once ``max(random_steps, replay.batch_size)``
    transitions have been collected, then one env step and one update alternate.
    ``algorithm`` is the family (one of :data:`ALGORITHMS`: TQC, SAC with ``N`` critics,
    TD3); a named variant of Appendices E and F is a set of values of this config
    (:func:`apply_variant`, the override ``variant=NAME``). ``label`` is a
    study's name for the run (plot legends, tables).
    """

    recipe: str = "custom"
    label: str = ""
    algorithm: str = "tqc"
    seed: int = 0
    device: str = "cpu"
    num_threads: int = 0  # torch intra-op CPU threads; 0 keeps torch's default
    total_steps: int = 1_000_000
    random_steps: int = 0
    env: EnvConfig = field(default_factory=EnvConfig)
    networks: NetworkConfig = field(default_factory=NetworkConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    her: HerConfig = field(default_factory=HerConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)

    @property
    def learning_starts(self) -> int:
        """Env step count after which gradient updates begin."""
        return max(self.random_steps, self.replay.batch_size)


def config_keys(config: TrainConfig) -> list[str]:
    """All dotted keys a config accepts, e.g. ``loss.kappa``."""
    return list(overrides.leaf_types(type(config)))


def apply_overrides(config: TrainConfig, items: Sequence[str]) -> TrainConfig:
    """Return a copy of ``config`` with dotted ``key=value`` overrides applied.

    OmegaConf converts and checks the values (:func:`tqc_rl.overrides.apply_overrides`:
    integers also as ``3e6``, tuples ``512,512``, optional values ``none``).
    ``variant=NAME`` sets the values of a named variant (:func:`apply_variant`) where it
    stands, so that later items override them. Raises ``ValueError`` for a malformed item,
    an unknown key or variant (naming the closest) or a value of the wrong type.
    """
    return overrides.apply_overrides(
        config, items, {VARIANT_KEY: apply_variant}, hint=" (--print-config lists the keys)"
    )


def config_to_dict(config: TrainConfig) -> dict[str, Any]:
    """Nested plain-dict form of ``config`` (JSON- and YAML-serialisable)."""
    return overrides.to_dict(config)


def config_from_dict(data: Mapping[str, Any]) -> TrainConfig:
    """Inverse of :func:`config_to_dict`; keys it lacks take their defaults.

    Raises ``ValueError`` for an unknown key or a value of the wrong type.
    """
    return overrides.from_dict(TrainConfig, data, "the saved config")


def copy_config(config: TrainConfig) -> TrainConfig:
    """A deep copy of ``config``."""
    return copy.deepcopy(config)


CRITIC_HIDDEN_DTYPES = {"float32": None, "bfloat16": torch.bfloat16}
VARIANT_KEY = "variant"  # the override that sets a named variant's values
DEFAULT_ATOMS = 25  # M of a Q variant when the config has scalar critics (Table 5)
DEFAULT_DROP = 2  # d of a T variant when the config has no truncation


@contextmanager
def named_by_keys(section: str, arguments: Sequence[str]) -> Iterator[None]:
    """Re-raise a component's ``ValueError`` about one of its ``arguments`` (its message
    starts with the argument's name) as one about the config key ``<section>.<name>``."""
    try:
        yield
    except ValueError as error:
        name, _, rest = str(error).partition(" ")
        if name not in arguments:
            raise
        raise ValueError(f"{section}.{name} {rest}") from None


def validate_config(config: TrainConfig) -> None:
    """Check value ranges and cross-field constraints; raise ``ValueError`` naming the key.

    The components' options are checked by the components' own checks
    (:func:`~tqc_rl.modules.check_network_options`,
    :func:`~tqc_rl.objectives.common.check_loss_options`,
    :func:`~tqc_rl.objectives.functional.check_k`,
    :func:`~tqc_rl.update.check_optimizer_options`), their errors named by config key
    (:func:`named_by_keys`); the rest are the config's own: counts and intervals, choices,
    and the rules between fields. The environment id and action space are checked when the
    environment is built (:func:`tqc_rl.envs.make_env`). The loop runs it once per run
    (:class:`~tqc_rl.train.loop.Trainer`).
    """
    at_least = {
        "seed": (config.seed, 0),  # Gymnasium and NumPy seeds are non-negative
        "total_steps": (config.total_steps, 1),
        "random_steps": (config.random_steps, 0),
        "num_threads": (config.num_threads, 0),
        "networks.n_critics": (config.networks.n_critics, 1),
        "networks.n_quantiles": (config.networks.n_quantiles, 1),
        "loss.top_quantiles_to_drop_per_net": (config.loss.top_quantiles_to_drop_per_net or 0, 0),
        "replay.batch_size": (config.replay.batch_size, 1),
        "optim.utd": (config.optim.utd, 1),
        "her.n_sampled_goal": (config.her.n_sampled_goal, 1),
        "replay.capacity": (config.replay.capacity, config.replay.batch_size),
        "eval.interval": (config.eval.interval, 1),
        "eval.episodes": (config.eval.episodes, 1),
        "eval.final_window": (config.eval.final_window, 1),
        "logging.interval": (config.logging.interval, 1),
        "checkpoint.interval": (config.checkpoint.interval, 1),
        "optim.reset_interval": (config.optim.reset_interval, 0),
        "env.num_envs": (config.env.num_envs, 1),
    }
    for key, (value, minimum) in at_least.items():
        if value < minimum:
            raise ValueError(f"{key} must be >= {minimum}, got {value}")
    for key, cells in (("networks.actor_cells", config.networks.actor_cells),
                       ("networks.critic_cells", config.networks.critic_cells)):  # fmt: skip
        if any(width < 1 for width in cells):
            raise ValueError(f"{key} entries must be >= 1, got {cells}")
    choices = {
        "networks.critic_hidden_dtype": (config.networks.critic_hidden_dtype,
                                         CRITIC_HIDDEN_DTYPES),
        "logging.backend": (config.logging.backend, LOGGER_BACKENDS),
        "her.strategy": (config.her.strategy, HER_STRATEGIES),
        "env.non_finite": (config.env.non_finite, NON_FINITE_POLICIES),
        "optim.reset_layers": (config.optim.reset_layers, RESET_LAYERS),
    }  # fmt: skip
    for key, (value, allowed) in choices.items():
        if value not in allowed:
            raise ValueError(f"{key} must be one of {', '.join(allowed)}, got {value!r}")
    _validate_network_options(config)
    drop, atoms = config.loss.top_quantiles_to_drop_per_net, config.networks.n_quantiles
    if drop is not None and drop >= atoms:
        raise ValueError(
            f"loss.top_quantiles_to_drop_per_net must be < networks.n_quantiles ({atoms}), "
            f"got {drop}"
        )
    loss, optim = config.loss, config.optim
    with named_by_keys("loss", ("kappa", "gamma", "alpha_init", "k")):
        check_loss_options(kappa=loss.kappa, gamma=loss.gamma, alpha_init=loss.alpha_init)
        if loss.k is not None:
            check_k(loss.k)
    options = ("actor_lr", "critic_lr", "alpha_lr", "tau", "weight_decay", "adam_beta1",
               "actor_delay")  # fmt: skip
    with named_by_keys("optim", options):
        check_optimizer_options(**{name: getattr(optim, name) for name in options})
    try:
        device = torch.device(config.device)
    except RuntimeError:
        raise ValueError(f"device must be a torch device such as cpu or cuda, got "
                         f"{config.device!r}") from None  # fmt: skip
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device is {config.device!r} but CUDA is not available")
    _validate_env_batch(config)
    _validate_algorithm(config)


def _validate_env_batch(config: TrainConfig) -> None:
    """With ``env.num_envs`` = E > 1 an iteration is E env steps: the step counts the loop
    acts on must be multiples of E, and HER needs a replay capacity that keeps each env's
    transitions E slots apart."""
    envs = config.env.num_envs
    if envs == 1:
        return
    multiples = {
        "total_steps": config.total_steps,
        "eval.interval": config.eval.interval,
        "logging.interval": config.logging.interval,
        "checkpoint.interval": config.checkpoint.interval,
        "optim.reset_interval": config.optim.reset_interval,
    }
    if config.her.enabled:
        multiples["replay.capacity"] = config.replay.capacity
    for key, value in multiples.items():
        if value % envs:
            raise ValueError(f"{key} must be a multiple of env.num_envs ({envs}), got {value}")


def _validate_network_options(config: TrainConfig) -> None:
    """The actor's and critics' options (:func:`tqc_rl.modules.check_network_options`),
    named by their keys."""
    nets = config.networks
    options = {
        "actor": {"block": nets.actor_block, "layer_norm": nets.actor_layer_norm},
        "critic": {
            "block": nets.critic_block,
            "layer_norm": nets.critic_layer_norm,
            "dropout": nets.critic_dropout,
            "hidden_dtype": CRITIC_HIDDEN_DTYPES[nets.critic_hidden_dtype],
            "batch_renorm": nets.critic_batch_renorm,
        },
    }
    for role, kwargs in options.items():
        names = {argument: f"networks.{role}_{argument}" for argument in kwargs}
        names["num_cells"] = f"networks.{role}_cells"
        check_network_options(getattr(nets, f"{role}_cells"), **kwargs, names=names)


def _validate_algorithm(config: TrainConfig) -> None:
    """The switches of ``config.algorithm`` that contradict each other (see :class:`LossConfig`)."""
    algorithm, loss, nets = config.algorithm, config.loss, config.networks
    if algorithm not in ALGORITHMS:
        close = difflib.get_close_matches(algorithm, ALGORITHMS, n=1, cutoff=0.5)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"algorithm must be one of {', '.join(ALGORITHMS)}, got "
                         f"{algorithm!r}{hint} (named variants: variant=NAME)")  # fmt: skip
    drop = loss.top_quantiles_to_drop_per_net
    if drop is None and algorithm == "tqc":
        raise ValueError(
            "loss.top_quantiles_to_drop_per_net=none (the min over critics) does not apply "
            "to algorithm=tqc, which drops d >= 0 atoms per critic"
        )
    if drop is not None and algorithm == "sac":
        raise ValueError(
            f"loss.top_quantiles_to_drop_per_net={drop}: algorithm=sac does not truncate "
            "(its target is loss.k over critics); set it to none"
        )
    if drop is not None and algorithm == "td3" and nets.n_quantiles == 1:
        raise ValueError(
            f"loss.top_quantiles_to_drop_per_net={drop} (T) needs quantile critics "
            "(networks.n_quantiles > 1) for algorithm=td3; set it to none"
        )
    if loss.pooled and drop is None:
        raise ValueError(
            "loss.pooled=true (P) needs truncation (T), and "
            "loss.top_quantiles_to_drop_per_net is none; set loss.pooled=false"
        )
    if config.optim.actor_delay != 1 and algorithm == "td3":
        raise ValueError(f"optim.actor_delay={config.optim.actor_delay} applies to algorithm=tqc "
                         "and sac; td3 delays its actor by its own fixed policy delay")  # fmt: skip
    if loss.k is not None and algorithm != "sac":
        raise ValueError(f"loss.k applies only to algorithm=sac, got loss.k={loss.k}")
    if drop is None and nets.n_critics < 2:
        raise ValueError(f"networks.n_critics must be >= 2 for the min over critics of "
                         f"algorithm={algorithm}, got {nets.n_critics}")  # fmt: skip
    if nets.critic_hidden_dtype != "float32" and algorithm != "tqc":
        raise ValueError("networks.critic_hidden_dtype applies only to algorithm=tqc")
    if loss.crossq and algorithm == "td3":
        raise ValueError("loss.crossq applies to algorithm=tqc and sac (a learned temperature "
                         "and no target actor)")  # fmt: skip
    if nets.critic_batch_renorm and not loss.crossq:
        raise ValueError("networks.critic_batch_renorm needs loss.crossq=true (the joint forward "
                         "of the current and next batch; with target critics the next batch "
                         "would be normalised apart)")  # fmt: skip
    if config.optim.reset_temperature and algorithm == "td3":
        raise ValueError("optim.reset_temperature applies to a learned temperature; "
                         "algorithm=td3 has none")  # fmt: skip


def apply_variant(config: TrainConfig, name: str) -> TrainConfig:
    """``config`` (changed in place and returned) set to the named variant's switches.

    ``algorithm`` is the variant's family (see :data:`tqc_rl.variants.VARIANTS`); the critics
    are 3x512 with B, else 2x256;
    ``networks.n_quantiles`` is 1 without Q (with Q the config's ``M``, or 25 where it was 1);
    ``loss.top_quantiles_to_drop_per_net`` is ``None`` (no truncation) without T (with T the
    config's ``d``, or 2 where it was ``None``); ``loss.pooled`` is P; ``loss.k`` is kept for
    the SAC family and ``None`` otherwise. Every other value (``N``, the actor, the optimiser)
    stays the config's.
    """
    variant = parse_variant(name)
    nets, loss = config.networks, config.loss
    config.algorithm = variant.family
    nets.critic_cells = variant.critic_cells
    if not variant.quantile:
        nets.n_quantiles = 1
    elif nets.n_quantiles == 1:
        nets.n_quantiles = DEFAULT_ATOMS
    if not variant.truncate:
        loss.top_quantiles_to_drop_per_net = None
    elif loss.top_quantiles_to_drop_per_net is None:
        loss.top_quantiles_to_drop_per_net = DEFAULT_DROP
    loss.pooled = variant.pooled
    if variant.family != "sac":
        loss.k = None
    return config


def variant_name(config: TrainConfig) -> str:
    """The name of the variant whose switches ``config`` has (inverse of :func:`apply_variant`).

    Q is ``networks.n_quantiles > 1`` (always on for TQC), B is ``critic_cells == 3x512``,
    T is a ``loss.top_quantiles_to_drop_per_net`` that is not ``None``, P is ``loss.pooled``.
    """
    big = tuple(config.networks.critic_cells) == BIG_CRITIC_CELLS
    if config.algorithm == "tqc":
        return "TQC" if big else "TQC-small"
    quantile = config.networks.n_quantiles > 1
    if config.algorithm == "sac":
        return "Q" * quantile + "B" * big + "SAC"
    truncate = config.loss.top_quantiles_to_drop_per_net is not None
    return td3_variant_name(quantile, big, truncate, truncate and config.loss.pooled)


def parse_seeds(text: str) -> list[int]:
    """``"0-9"`` (inclusive range), ``"0,3,7"`` or ``"4"`` -> the list of seeds."""
    seeds: list[int] = []
    for part in text.split(","):
        first, dash, last = part.strip().partition("-")
        try:
            bounds = [int(first)] if not dash else [int(first), int(last)]
        except ValueError:
            raise ValueError(
                f"--seeds must look like 0-9, 0,3,7 or 4 (non-negative integers), got {text!r}"
            ) from None
        if bounds[0] < 0 or bounds[-1] < bounds[0]:
            raise ValueError(f"--seeds range {part!r} is empty or negative, in {text!r}")
        seeds.extend(range(bounds[0], bounds[-1] + 1))
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds lists a seed twice: {text!r}")
    return seeds

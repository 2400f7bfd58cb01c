"""The updaters: one gradient update of a loss (loss, backward, optimizers, target update),
optionally with a delayed actor, and TD3's delayed variant (S seeds' batched update:
:class:`tqc_rl.train.batched_seeds.VectorizedUpdater`)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import CudaGraphModule
from torch import Tensor
from torch._functorch import config as functorch_config
from torchrl.objectives import LossModule, SoftUpdate

from tqc_rl.modules import reset_parameters
from tqc_rl.objectives.td3 import QuantileTD3Loss


def _trainable(params: TensorDictBase) -> list[torch.Tensor]:
    """The leaves of a parameter TensorDict that require grad (buffers excluded)."""
    return [p for p in params.values(True, True) if p.requires_grad]


def total_loss(outputs: TensorDictBase) -> torch.Tensor:
    """The sum of a loss's ``loss_*`` outputs, what an update back-propagates."""
    return sum(value for key, value in outputs.items() if key.startswith("loss_"))


CUDAGRAPH_WARMUP = 5  # calls up to the capture: compilation and its recompilations (Adam's lazy
# state appears at the first step) must be over by then, as in TorchRL's sota scripts


def configure_tf32(device: torch.device | str, enabled: bool) -> None:
    """Let CUDA fp32 matmuls use TF32 (``enabled``) or not; a no-op off CUDA.

    Process-wide (``torch.set_float32_matmul_precision``: ``"high"`` or ``"highest"``).
    TF32 rounds the matmul inputs to a 10-bit mantissa and accumulates in fp32;
    docs/training.md gives its measured effect on the critic's atoms.
    """
    if torch.device(device).type == "cuda":
        torch.set_float32_matmul_precision("high" if enabled else "highest")


def graph_replay(
    update: Callable[[TensorDictBase], TensorDict], cudagraphs: bool
) -> Callable[[TensorDictBase], TensorDict]:
    """``update`` itself, or (``cudagraphs``) a fresh :class:`tensordict.nn.CudaGraphModule`
    over it: captured after :data:`CUDAGRAPH_WARMUP` calls, then replayed."""
    if not cudagraphs:
        return update
    return CudaGraphModule(update, in_keys=[], out_keys=[], warmup=CUDAGRAPH_WARMUP)


def compile_update(fn: Callable) -> Callable:
    """``torch.compile(fn)`` (a loss or an update), its AOT autograd graphs cacheable.

    Sets ``torch._functorch.config.autograd_cache_allow_custom_autograd_functions``
    (process-wide): a graph that holds a custom autograd function (the quantile Huber's
    hand-written backward, :func:`~tqc_rl.objectives.functional.quantile_huber_loss`) is
    otherwise never put in the AOT autograd cache, and every process traces its joint
    graph again: about 2 s of a new process's start at the Reach sizes
    (docs/performance.md). Caching it is safe: dynamo traces the function's forward and
    backward into the graph, which is the cache key, so an edited backward is a cache miss.
    """
    functorch_config.autograd_cache_allow_custom_autograd_functions = True
    return torch.compile(fn)


def _check_delay(name: str, value: int) -> None:
    """Raise ``ValueError`` unless ``value`` (updates per actor step) is an integer >= 1."""
    if not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


def check_optimizer_options(
    *,
    actor_lr: float,
    critic_lr: float,
    alpha_lr: float,
    tau: float,
    weight_decay: float,
    adam_beta1: float,
    actor_delay: int,
) -> None:
    """Raise ``ValueError`` naming the first of :class:`Updater`'s options out of range."""
    for name, value in (("actor_lr", actor_lr), ("critic_lr", critic_lr),
                        ("alpha_lr", alpha_lr)):  # fmt: skip
        if not value > 0:
            raise ValueError(f"{name} must be > 0, got {value}")
    if not 0.0 < tau <= 1.0:
        raise ValueError(f"tau must be in (0, 1], got {tau}")
    if not weight_decay >= 0:
        raise ValueError(f"weight_decay must be >= 0, got {weight_decay}")
    if not 0.0 <= adam_beta1 < 1.0:
        raise ValueError(f"adam_beta1 must be in [0, 1), got {adam_beta1}")
    _check_delay("actor_delay", actor_delay)


class Updater:
    """Owns the optimizers and target updater of a loss and applies one update per call.

    All ``loss_*`` terms are summed and back-propagated once: the losses are gradient
    isolated (the actor term gives the critics no gradient, the critic term gives the actor
    none, the alpha term touches only ``log_alpha``), so this equals stepping them one by
    one as the official code does. Adam (``fused`` on CPU and CUDA) with one learning rate
    per group: actor, critics, alpha; with ``weight_decay`` AdamW's decoupled decay of the
    actor and the critics (not of the temperature). :meth:`reset_networks` reinitialises
    the networks (periodic resets).

    With ``actor_delay`` ``d > 1`` (DroQ's and sbx's ``policy_delay``) only every ``d``-th
    call (the ``d``-th, ``2d``-th, ...: :attr:`critic_steps`, the calls so far, divisible
    by ``d``, as :class:`TD3Updater` counts) steps the actor and the temperature; the other
    calls back-propagate into the critics only, so the actor's and ``log_alpha``'s
    gradients stay ``None`` and Adam leaves their values, moments and step counts alone.
    The critics and their soft target update step every call, and every call returns all
    the loss outputs. The two updates are two functions (captured apart on CUDA) sharing
    the one compiled loss, picked outside them.

    The update (loss, backward, Adam step, target update) is one function, ``_update``.
    With ``compile`` its loss runs through ``torch.compile`` (the forward and, through AOT
    autograd, its backward: the bulk of the work, fused); Adam's step (``fused``: one kernel
    per parameter group) and the soft target update (a foreach ``lerp_``) run eagerly,
    which measured both cheaper to compile and faster per update than tracing them too
    (docs/performance.md). On CUDA the whole update is captured once as a CUDA graph and
    replayed (``cudagraphs``: :class:`tensordict.nn.CudaGraphModule` over it, as TorchRL's
    sota scripts do; Adam is then ``capturable`` so its step counts stay on the device).
    Nothing in it reads a value back to the host.

    Args:
        loss: a loss with ``actor_network_params`` and ``qvalue_network_params`` (e.g.
            :class:`tqc_rl.TQCLoss`).

    Keyword Args:
        actor_lr, critic_lr, alpha_lr: Adam learning rates (Table 5: 3e-4).
        tau: soft target update rate (Table 5: 0.005).
        weight_decay: decoupled weight decay ``>= 0`` of the actor and critic parameters
            (AdamW, Loshchilov and Hutter 2019; BRO uses it). ``0`` (default): Adam, as
            before, step for step.
        adam_beta1: Adam's first-moment decay, in ``[0, 1)`` (default 0.9; CrossQ: 0.5);
            the second is 0.999.
        actor_delay: calls per actor and temperature step, ``>= 1``. ``1`` (default):
            every call steps all three groups, as before, step for step.
        compile: run the loss (forward and backward) through ``torch.compile`` (mode
            ``"default"``; the first update pays the compilation; docs/training.md has the
            measured speed-up). The numbers match the eager path up to floating-point
            reassociation.
        cudagraphs: capture the update as a CUDA graph after :data:`CUDAGRAPH_WARMUP`
            calls. ``None`` (default): on when ``compile`` is and the loss is on CUDA.
            ``True`` needs the loss on a CUDA device. Every batch must then have the
            captured keys and shapes.
    """

    def __init__(
        self,
        loss: LossModule,
        *,
        actor_lr: float = 3e-4,
        critic_lr: float = 3e-4,
        alpha_lr: float = 3e-4,
        tau: float = 0.005,
        weight_decay: float = 0.0,
        adam_beta1: float = 0.9,
        actor_delay: int = 1,
        compile: bool = False,
        cudagraphs: bool | None = None,
    ) -> None:
        check_optimizer_options(actor_lr=actor_lr, critic_lr=critic_lr, alpha_lr=alpha_lr,
                                tau=tau, weight_decay=weight_decay, adam_beta1=adam_beta1,
                                actor_delay=actor_delay)  # fmt: skip
        self.actor_delay = actor_delay
        self.critic_steps = 0  # calls so far (state_dict keeps it: a resumed run's phase)
        self.loss = loss
        groups = [
            {"params": _trainable(loss.actor_network_params), "lr": actor_lr},
            {"params": _trainable(loss.qvalue_network_params), "lr": critic_lr},
        ]
        log_alpha = getattr(loss, "log_alpha", None)
        self.initial_log_alpha = None  # what reset_networks(temperature=True) restores
        if isinstance(log_alpha, torch.nn.Parameter):
            groups.append({"params": [log_alpha], "lr": alpha_lr, "weight_decay": 0.0})
            self.initial_log_alpha = log_alpha.detach().clone()
        self.device = groups[0]["params"][0].device
        if cudagraphs is None:
            cudagraphs = compile and self.device.type == "cuda"
        if cudagraphs and self.device.type != "cuda":
            raise ValueError(f"cudagraphs needs the loss on a CUDA device, it is on "
                             f"{self.device}")  # fmt: skip
        self.cudagraphs = cudagraphs
        fused = self.device.type in ("cpu", "cuda")
        decay = (
            {"weight_decay": weight_decay, "decoupled_weight_decay": True} if weight_decay else {}
        )
        self.optimizer = torch.optim.Adam(groups, betas=(adam_beta1, 0.999), fused=fused,
                                          capturable=cudagraphs, **decay)  # fmt: skip
        self.target_updater = SoftUpdate(loss, tau=tau) if loss.delay_qvalue else None
        # SoftUpdate's pairs and own weight, 1 - (1 - tau), stepped as one foreach lerp_
        # (bit for bit its step, here and in TD3Updater); target_updater stays, TorchRL's way
        # to step the same pairs
        self.target_pairs = soft_update_pairs(TensorDict.from_module(loss))
        self.lerp_weight = 1.0 - self.target_updater.eps if self.target_updater else 0.0
        self.critic_params = groups[1]["params"]
        self._loss = compile_update(loss) if compile else loss
        self._variants = [self._update] + ([self._update_critics] if actor_delay > 1 else [])
        self._capture()

    def _capture(self) -> None:
        """Fresh (eager or to-be-captured) runs of the update variants."""
        self._runs = [graph_replay(fn, self.cudagraphs) for fn in self._variants]

    def _update(self, batch: TensorDictBase) -> TensorDict:
        """The update itself: loss, backward, Adam step, target update; detached outputs."""
        return self._apply(batch, None)

    def _update_critics(self, batch: TensorDictBase) -> TensorDict:
        """:meth:`_update` with the backward into the critics only (a delayed actor)."""
        return self._apply(batch, self.critic_params)

    def _apply(self, batch: TensorDictBase, inputs: list[Tensor] | None) -> TensorDict:
        out = self._loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        total_loss(out).backward(inputs=inputs)  # None: every leaf
        self.optimizer.step()
        lerp(*self.target_pairs, self.lerp_weight)
        return out.detach()

    def _count_step(self, delay: int) -> bool:
        """Count this call; whether it is a ``delay``-th one (then the actor steps)."""
        self.critic_steps += 1
        return self.critic_steps % delay == 0

    def step(self, batch: TensorDictBase) -> TensorDict:
        """Apply one update on ``batch``; return the loss outputs, detached.

        Asynchronous on CUDA: the call returns once the work is queued, so the caller may
        step the environment on the CPU meanwhile.
        """
        update_actor = self._count_step(self.actor_delay)
        return self._runs[0 if update_actor else 1](batch)

    @torch.no_grad()
    def reset_networks(
        self,
        generator: torch.Generator | None = None,
        *,
        layers: str = "all",
        temperature: bool = False,
    ) -> None:
        """Reinitialise the actor and the critics in place (Nikishin et al. 2022, "The
        Primacy Bias in Deep Reinforcement Learning"; BRO's periodic resets).

        ``layers``: ``"all"`` or ``"last"`` (the output layers only), see
        :func:`~tqc_rl.modules.reset_parameters`. The draws come from ``generator`` (on the
        parameters' device; ``None``: torch's global generator), the actor's first: with
        ``"all"`` and a generator seeded ``s``, the weights are those of the actor and
        critics built after ``torch.manual_seed(s)``. The target networks' copies of the
        reset parameters take the fresh values; ``temperature`` also sets ``log_alpha``
        back to its initial value. The Adam state of every reset parameter is zeroed in
        place, which is what a fresh Adam state is: a compiled update and a captured CUDA
        graph stay valid, and the other parameters keep their moments.
        """
        loss = self.loss
        fresh: list[Tensor] = []
        for name in ("actor_network", "qvalue_network"):
            reset = reset_parameters(getattr(loss, name), layers, generator)
            target = getattr(loss, f"target_{name}_params", None)
            if target is not None:
                ids = {id(p) for p in reset}
                for key, value in getattr(loss, f"{name}_params").items(True, True):
                    if id(value) in ids:
                        target.get(key).copy_(value)
            fresh += reset
        if temperature:
            if self.initial_log_alpha is None:
                raise ValueError("temperature=True needs a loss with a learned log_alpha")
            loss.log_alpha.copy_(self.initial_log_alpha)
            fresh.append(loss.log_alpha)
        for param in fresh:
            for value in self.optimizer.state.get(param, {}).values():
                value.zero_()

    def state_dict(self) -> dict:
        return {"loss": self.loss.state_dict(), "optimizer": self.optimizer.state_dict(),
                "critic_steps": self.critic_steps}  # fmt: skip

    def load_state_dict(self, state: dict) -> None:
        """Load ``state``; a captured CUDA graph is dropped (Adam's state tensors are new).

        A state without ``critic_steps`` (saved before the counter was kept) counts from 0.
        """
        self.loss.load_state_dict(state["loss"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.critic_steps = int(state.get("critic_steps", 0))
        self._capture()


class TD3Updater(Updater):
    """:class:`~tqc_rl.update.Updater` with TD3's delayed policy and target updates.

    Every call updates the critics; every ``policy_delay``-th call (the 2nd, 4th, ... for
    ``policy_delay=2``, as in Fujimoto et al.'s code) also updates the actor and then
    soft-updates the target actor and critics. On the other calls the actor loss is only
    evaluated (without gradient, so the outputs have the same keys every call): the actor's
    gradients stay ``None`` and Adam leaves its parameters, moments and step count alone.

    Args:
        loss: a loss with ``qvalue_loss(batch)`` and ``actor_loss(batch)`` returning
            ``(loss, metadata)``, e.g. :class:`~tqc_rl.objectives.QuantileTD3Loss`.

    Keyword Args:
        policy_delay: critic steps per actor/target step, ``>= 1`` (TD3: 2).
        actor_lr, critic_lr: Adam learning rates.
        tau: soft target update rate.
        weight_decay, adam_beta1: :class:`~tqc_rl.update.Updater`'s.
        compile: run ``qvalue_loss`` and ``actor_loss`` (and their backward) through
            ``torch.compile``, as :class:`~tqc_rl.update.Updater` does with the whole loss.
    """

    def __init__(
        self,
        loss: QuantileTD3Loss,
        *,
        policy_delay: int = 2,
        actor_lr: float = 3e-4,
        critic_lr: float = 3e-4,
        tau: float = 0.005,
        weight_decay: float = 0.0,
        adam_beta1: float = 0.9,
        compile: bool = False,
    ) -> None:
        _check_delay("policy_delay", policy_delay)
        super().__init__(loss, actor_lr=actor_lr, critic_lr=critic_lr, tau=tau,
                         weight_decay=weight_decay, adam_beta1=adam_beta1)  # fmt: skip
        self.policy_delay = policy_delay
        self._qvalue_loss = compile_update(loss.qvalue_loss) if compile else loss.qvalue_loss
        self._actor_loss = compile_update(loss.actor_loss) if compile else loss.actor_loss

    def step(self, batch: TensorDictBase) -> TensorDict:
        """Apply one critic update (and, when due, the actor and target updates).

        Returns the detached ``loss_qvalue``, ``loss_actor`` (on this batch, whether or not
        it was applied), ``q_mean`` and ``target_mean``.
        """
        update_actor = self._count_step(self.policy_delay)
        loss_qvalue, metadata = self._qvalue_loss(batch)
        batch.set(self.loss.tensor_keys.priority, metadata.pop("td_error"))
        with torch.set_grad_enabled(update_actor):
            loss_actor, _ = self._actor_loss(batch)
        total = loss_qvalue + loss_actor if update_actor else loss_qvalue
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        if update_actor:
            lerp(*self.target_pairs, self.lerp_weight)
        out = {"loss_qvalue": loss_qvalue, "loss_actor": loss_actor, **metadata}
        return TensorDict(out, batch_size=[]).detach()


def soft_update_pairs(params: TensorDictBase) -> tuple[list[Tensor], list[Tensor]]:
    """The leaves of each ``target_<name>_params`` entry of ``params`` and the
    ``<name>_params`` leaves they follow, in one order: what ``SoftUpdate`` steps.
    ``params``: a loss's ``TensorDict.from_module`` (its live tensors) or the seeds'
    stacked ones."""
    targets, sources = [], []
    for name in params.keys():
        if name.startswith("target_") and name.endswith("_params"):
            target, source = params.get(name), params.get(name.removeprefix("target_"))
            keys = list(target.keys(True, True))
            targets += [target.get(key) for key in keys]
            sources += [source.get(key) for key in keys]
    return targets, sources


def lerp(targets: list[Tensor], sources: list[Tensor], weight: float) -> None:
    """The soft target update, ``target.lerp_(source, weight)`` as one foreach op (none
    without targets)."""
    if targets:
        with torch.no_grad():
            torch._foreach_lerp_(targets, sources, weight)

"""One gradient update of a TQC-style loss: loss, backward, optimizers, target update."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import LossModule, SoftUpdate


def _trainable(params: TensorDictBase) -> list[torch.Tensor]:
    """The leaves of a parameter TensorDict that require grad (buffers excluded)."""
    return [p for p in params.values(True, True) if p.requires_grad]


class Updater:
    """Owns the optimizers and target updater of a loss and applies one update per call.

    All ``loss_*`` terms are summed and back-propagated once: the losses are gradient
    isolated (the actor term gives the critics no gradient, the critic term gives the actor
    none, the alpha term touches only ``log_alpha``), so this equals stepping them one by
    one as the official code does. Adam (``fused`` on CPU and CUDA) with one learning rate
    per group: actor, critics, alpha.

    Args:
        loss: a loss with ``actor_network_params`` and ``qvalue_network_params`` (e.g.
            :class:`tqc_rl.TQCLoss`).

    Keyword Args:
        actor_lr, critic_lr, alpha_lr: Adam learning rates (Table 5: 3e-4).
        tau: soft target update rate (Table 5: 0.005).
        compile: run the loss's forward and backward through ``torch.compile`` (the fast
            path: it fuses the elementwise work around the matmuls; the first updates pay
            the compilation; docs/training.md has the measured speed-up). The numbers match
            the eager path up to floating-point reassociation.
    """

    def __init__(
        self,
        loss: LossModule,
        *,
        actor_lr: float = 3e-4,
        critic_lr: float = 3e-4,
        alpha_lr: float = 3e-4,
        tau: float = 0.005,
        compile: bool = False,
    ) -> None:
        for name, value in (("actor_lr", actor_lr), ("critic_lr", critic_lr),
                            ("alpha_lr", alpha_lr)):  # fmt: skip
            if value <= 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {tau}")
        self.loss = loss
        self._forward = torch.compile(loss) if compile else loss
        groups = [
            {"params": _trainable(loss.actor_network_params), "lr": actor_lr},
            {"params": _trainable(loss.qvalue_network_params), "lr": critic_lr},
        ]
        log_alpha = getattr(loss, "log_alpha", None)
        if isinstance(log_alpha, torch.nn.Parameter):
            groups.append({"params": [log_alpha], "lr": alpha_lr})
        device = groups[0]["params"][0].device
        fused = device.type in ("cpu", "cuda")
        self.optimizer = torch.optim.Adam(groups, fused=fused)
        self.target_updater = SoftUpdate(loss, tau=tau) if loss.delay_qvalue else None

    def step(self, batch: TensorDictBase) -> TensorDict:
        """Apply one update on ``batch``; return the loss outputs, detached."""
        out = self._forward(batch)
        total = sum(value for key, value in out.items() if key.startswith("loss_"))
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        if self.target_updater is not None:
            self.target_updater.step()
        return out.detach()

    def state_dict(self) -> dict:
        return {"loss": self.loss.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.optimizer.load_state_dict(state["optimizer"])

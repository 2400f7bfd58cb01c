"""Cost of the config system: ``key=value`` overrides and reading a saved config back.

Times :func:`~tqc_rl.train.config.apply_overrides` (4 items on the default config),
:func:`~tqc_rl.train.config.config_from_dict` (a saved config) and, for comparison, one
whole OmegaConf config per call (``OmegaConf.to_object(OmegaConf.structured(config))``, what
applying overrides to a full DictConfig costs at the least). Best of 5 repeats. Not a test.

    python -m bench.config_speed
"""

from __future__ import annotations

import timeit
from collections.abc import Callable

from omegaconf import OmegaConf

from tqc_rl.train.config import TrainConfig, apply_overrides, config_from_dict, config_to_dict

ITEMS = ["seed=3", "total_steps=3e6", "networks.critic_cells=256,256", "loss.kappa=0.5"]


def best_ms(function: Callable[[], object], number: int = 100) -> float:
    """The best of 5 repeats of ``number`` calls, per call, in milliseconds."""
    return min(timeit.repeat(function, number=number, repeat=5)) / number * 1e3


def main() -> None:
    config = TrainConfig()
    data = config_to_dict(config)
    timings = {
        "apply_overrides (4 items)": best_ms(lambda: apply_overrides(config, ITEMS)),
        "config_from_dict": best_ms(lambda: config_from_dict(data)),
        "whole OmegaConf config": best_ms(
            lambda: OmegaConf.to_object(OmegaConf.structured(config)), number=20
        ),
    }
    for name, milliseconds in timings.items():
        print(f"{name}: {milliseconds:.2f} ms")


if __name__ == "__main__":
    main()

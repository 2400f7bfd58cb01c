"""Argument checks that the builders share: positive sizes, and the action specs that critics
and actors accept."""

from __future__ import annotations

from torchrl.data import Bounded, TensorSpec


def _check_positive(name: str, value: int) -> None:
    if not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


def _describe_spec(action_spec: object) -> str:
    dtype = getattr(action_spec, "dtype", None)
    return type(action_spec).__name__ + ("" if dtype is None else f" with dtype {dtype}")


def _action_dim(action_spec: TensorSpec) -> int:
    """The size ``A`` of a one-dimensional continuous action spec (what critics read)."""
    if not isinstance(action_spec, TensorSpec) or not action_spec.dtype.is_floating_point:
        raise ValueError(
            "action_spec must be a continuous torchrl TensorSpec (e.g. env.action_spec or "
            f"torchrl.data.Bounded(-1.0, 1.0, (A,))), got {_describe_spec(action_spec)}"
        )
    if action_spec.ndim != 1:
        raise ValueError(
            f"action_spec must be one-dimensional, got shape {tuple(action_spec.shape)}"
        )
    return action_spec.shape[-1]


def _check_action_spec(action_spec: TensorSpec) -> Bounded:
    """``action_spec``, checked to be what an actor needs: bounded, continuous, 1-D."""
    if not isinstance(action_spec, Bounded) or not action_spec.dtype.is_floating_point:
        raise ValueError(
            "action_spec must be a bounded continuous spec (torchrl.data.Bounded with a "
            f"floating dtype), got {_describe_spec(action_spec)}"
        )
    _action_dim(action_spec)
    return action_spec

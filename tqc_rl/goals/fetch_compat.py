"""Gymnasium-Robotics' Fetch tasks on MuJoCo >= 3.12: joint types compared as plain ints.

gymnasium-robotics 1.4's ``mujoco_utils`` checks a joint's type with
``model.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)``. A
tuple's ``in`` calls the *member's* ``__eq__`` first, and from MuJoCo 3.12 on the enum's
``__eq__`` answers ``False`` for a NumPy integer (``mjJNT_SLIDE == np.int32(2)`` is
``False``, ``np.int32(2) == mjJNT_SLIDE`` is ``True``), so the assertion fails on every
hinge and slide joint and ``FetchReach-v4`` dies in its constructor. The model is fine:
only the comparison is.

:func:`patch_fetch_joint_types` gives that module a view of ``mujoco`` whose ``mjtJoint``
members are the enum's integer values; everything else is ``mujoco``'s own. It is a no-op
where the comparison already works (MuJoCo <= 3.11) and when applied twice.
"""

from __future__ import annotations

import types
from typing import Any

import numpy as np

__all__ = ["joint_types_compare", "patch_fetch_joint_types"]


class _MujocoView(types.ModuleType):
    """``mujoco`` with ``mjtJoint`` replaced by a namespace of its members' ints."""

    def __init__(self, mujoco: types.ModuleType) -> None:
        super().__init__(mujoco.__name__)
        self._mujoco = mujoco
        members = mujoco.mjtJoint.__members__.items()
        self.mjtJoint = types.SimpleNamespace(**{name: int(value) for name, value in members})

    def __getattr__(self, name: str) -> Any:
        return getattr(self._mujoco, name)


def joint_types_compare() -> bool:
    """Whether ``jnt_type`` values (NumPy ints) are found among ``mjtJoint`` members."""
    import mujoco

    slide = mujoco.mjtJoint.mjJNT_SLIDE
    return np.int32(int(slide)) in (slide,)


def patch_fetch_joint_types() -> bool:
    """Make ``gymnasium_robotics.utils.mujoco_utils`` compare joint types as ints.

    Returns whether it patched (``False``: not needed, or already done). Call it before
    building a Fetch env; it changes nothing but that module's ``mujoco`` global.
    """
    from gymnasium_robotics.utils import mujoco_utils

    if isinstance(mujoco_utils.mujoco, _MujocoView) or joint_types_compare():
        return False
    mujoco_utils.mujoco = _MujocoView(mujoco_utils.mujoco)
    return True

"""The recipes: each module here is one, run by ``tqc-rl train NAME`` or ``python recipes/NAME.py``.

A recipe module defines ``REPRODUCES`` (its line in ``tqc-rl list``) and
``build() -> list[TrainConfig]``, the config of each run (a study has many). Modules whose
name starts with ``_`` hold shared helpers. Installed, this folder is ``tqc_rl.recipes``.
"""

# The order of `tqc-rl list`: these first, then the others (the studies) by name.
LISTED_FIRST = ("hopper", "halfcheetah", "walker2d", "ant", "humanoid", "quick")

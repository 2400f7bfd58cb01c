"""The recipes: each module here is one, run by ``tqc-rl train NAME`` or ``python recipes/NAME.py``.

A recipe module defines ``REPRODUCES`` (its line in ``tqc-rl list``) and
``build() -> list[TrainConfig]``, the config of each run (a study has many). Modules whose
name starts with ``_`` hold shared helpers.

This folder is the package ``tqc_rl.recipes`` (``package-dir`` in pyproject.toml): a wheel
installs it as ``tqc_rl/recipes/``; an editable install (``pip install -e .``) maps the
name to this folder, so a checkout runs its recipes once installed that way.
"""

# The order of `tqc-rl list`: these first, then the others (the studies) by name.
LISTED_FIRST = ("hopper", "halfcheetah", "walker2d", "ant", "humanoid", "quick",
                "panda_reach", "panda_push", "fetch_reach", "fetch_push", "point_maze")  # fmt: skip

"""In a source checkout, this package is the repository's ``recipes/`` folder.

A wheel installs ``recipes/`` itself as ``tqc_rl.recipes`` (``package-dir`` in
pyproject.toml), and this file is not part of it. Here the package's path is pointed at
``recipes/`` and that folder's ``__init__.py`` is run, so that both forms are one package.
"""

from pathlib import Path

_INIT = Path(__file__).resolve().parents[2] / "recipes" / "__init__.py"
__path__ = [str(_INIT.parent)]
exec(compile(_INIT.read_text(), str(_INIT), "exec"))

"""Where the trained networks live: one resolver for every checkpoint folder.

The repository's top-level ``checkpoints/`` folder is the one source (``graph_vae``, ``grid_vae``,
``meta_policy/{gridworld,street}``, ``surrogate/<design space>``). A wheel carries it as the package data
``credtorch/_checkpoints/`` (pyproject.toml maps the package ``credtorch._checkpoints`` onto
``checkpoints/``); an editable install or a source checkout reads the repository's folder itself.

:func:`checkpoint_root` looks, in order, at

1. the environment variable ``CREDTORCH_CHECKPOINTS``: a folder with the same layout (it must exist);
2. the installed package's copy, ``credtorch/_checkpoints`` (found with :mod:`importlib.resources`);
3. the repository's ``checkpoints/`` next to the ``credtorch`` package (source checkout, editable install).

The variable is read on every call. The constants ``DEFAULT_CHECKPOINT(S)`` of :mod:`credtorch.nn`'s
modules are evaluated once, when those modules are first imported (the loaders' default arguments bind
them), so set it before importing ``credtorch.nn`` or running ``cred``. They are evaluated with
``check=False``, so that an import never fails (``cred``'s argument parser imports them): with a
``CREDTORCH_CHECKPOINTS`` that is no folder they point under it, and the loader then reports the missing
config.json there; :func:`checkpoint_root` itself raises a :class:`CredError` that names the variable.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from credtorch.errors import CredError

ENV_VAR = "CREDTORCH_CHECKPOINTS"
PACKAGE_FOLDER = "_checkpoints"  # credtorch/_checkpoints in an installed wheel


def _package_copy() -> Path:
    """``credtorch/_checkpoints`` of the installed package (it exists only in a wheel install)."""
    root = resources.files("credtorch").joinpath(PACKAGE_FOLDER)
    return root if isinstance(root, Path) else Path(str(root))


def bundled_root() -> Path:
    """The checkpoints that come with the code, ignoring ``CREDTORCH_CHECKPOINTS``: the installed package's
    copy if there is one, else the repository's ``checkpoints/`` (also when that folder does not exist yet
    in a checkout, so that the training scripts write there), else the package path where they were
    expected (a loader then says that no config.json is there)."""
    package = _package_copy()
    if package.is_dir():
        return package
    repo = Path(__file__).resolve().parents[1]
    if (repo / "checkpoints").is_dir() or (repo / "pyproject.toml").is_file():
        return repo / "checkpoints"
    return package


def checkpoint_root(*, check: bool = True) -> Path:
    """The folder that holds every checkpoint: ``$CREDTORCH_CHECKPOINTS`` if set, else :func:`bundled_root`.
    A variable that names no folder is a one-line :class:`CredError` naming it (``check=False``: the path
    it names, absolute, as it is)."""
    value = os.environ.get(ENV_VAR, "")
    if not value.strip():
        return bundled_root()
    root = Path(value).expanduser().resolve()
    if check and not root.is_dir():
        raise CredError(f"{ENV_VAR}={value}: no such folder (a folder laid out like checkpoints/: graph_vae, "
                        f"grid_vae, meta_policy/<domain>, surrogate/<space>; unset it to use the bundled ones)")
    return root


def checkpoint_dir(*parts: str, check: bool = True) -> Path:
    """One checkpoint folder under :func:`checkpoint_root`, e.g. ``checkpoint_dir("meta_policy", "street")``.
    Only the root is checked (``check``); a loader reports a sub-folder without its config.json."""
    return checkpoint_root(check=check).joinpath(*parts)

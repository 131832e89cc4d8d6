"""User-facing errors of cellsim.

Every error a person can cause with bad input (a bad parameter, a missing file, a corrupt
checkpoint, a missing optional extra) is raised as a :class:`CellsimError` subclass or a
``ValueError`` whose message is one line naming what is wrong. The command line prints that line
and exits non-zero, without a traceback.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["CellsimError", "MissingExtraError", "require"]


class CellsimError(Exception):
    """An error caused by the user's input; its message is one line meant for a person."""


class MissingExtraError(CellsimError, ImportError):
    """An optional dependency is missing; the message says which extra installs it."""


def require(module: str, extra: str) -> ModuleType:
    """Import an optional dependency or fail with a one-line install hint.

    Parameters
    ----------
    module : str
        Module to import, e.g. ``"pygame"``.
    extra : str
        The cellsim extra that provides it, e.g. ``"play"``.

    Returns
    -------
    types.ModuleType
        The imported module.

    Raises
    ------
    MissingExtraError
        If the module cannot be imported.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(
            f"{module} is not installed: pip install 'cellsim[{extra}]'"
        ) from exc

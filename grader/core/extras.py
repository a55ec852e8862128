"""Optional dependencies: which ``rlgrade[...]`` extra brings each, and a clear error when one is missing.

The core install is what a student's laptop needs; the portal, Dask and torch
come with extras (see ``pyproject.toml``). Code that needs one of them calls
:func:`require` first, so a missing package is a one-line message naming the
extra to install, never a traceback.

>>> install_hint("torch")
"pip install 'rlgrade[torch]' (from a clone: pip install -e '.[torch]')"
"""

from __future__ import annotations

import importlib
from types import ModuleType

from grader.core.errors import MissingDependency

__all__ = ["EXTRAS", "install_hint", "missing_extra", "require"]

EXTRAS = {
    "flask": "portal",
    "waitress": "portal",
    "werkzeug": "portal",
    "dask": "dask",
    "distributed": "dask",
    "torch": "torch",
    "selenium": "test",
    "pytest": "test",
}
"""Top-level module -> the extra of ``pyproject.toml`` that installs it."""


def install_hint(module: str) -> str:
    """The command that installs the extra bringing ``module``."""
    extra = EXTRAS.get(module.split(".", maxsplit=1)[0], "all")
    return f"pip install 'rlgrade[{extra}]' (from a clone: pip install -e '.[{extra}]')"


def missing_extra(exc: BaseException) -> str | None:
    """The extra whose absence caused ``exc``, or ``None`` when it is not an optional dependency's."""
    name = getattr(exc, "name", None) or ""
    return EXTRAS.get(name.split(".")[0]) if isinstance(exc, ModuleNotFoundError) else None


def require(module: str, feature: str) -> ModuleType:
    """Import ``module`` for ``feature`` (e.g. "rlgrade serve"), or explain which extra to install.

    Raises:
        MissingDependency: the module (or one it needs) is not installed.
    """
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        missing = (exc.name or module).split(".")[0]
        extra = EXTRAS.get(missing, EXTRAS.get(module.split(".", maxsplit=1)[0], "all"))
        raise MissingDependency(
            f"{feature} needs the Python package {missing!r}, which is not installed here: "
            f"{install_hint(missing if missing in EXTRAS else module)}", missing, extra) from None

"""Loading a course's own Python files (check modules, references, parameter modules) as modules.

One loader for every course file, so a file that fails to import always gives the same message.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

from grader.core.errors import ConfigError
from grader.core.extras import install_hint, missing_extra


def load_module(path: Path, name: str) -> ModuleType:
    """Import the course file ``path`` as module ``name``; a failure is a :class:`ConfigError` naming the file
    (and the ``rlgrade[...]`` extra to install when a module it imports is missing)."""
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ConfigError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        sys.modules.pop(name, None)
        hint = f"; install it with {install_hint(getattr(exc, 'name', ''))}" if missing_extra(exc) else ""
        raise ConfigError(f"{path} failed to import: {type(exc).__name__}: {exc}{hint}") from exc
    return module

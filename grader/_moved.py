"""Old import paths of modules that moved into the stage packages, kept working for one version.

In 0.1 every module sat at the top of ``grader/``; a course's check modules and build scripts may still
import ``grader.seeding``, ``grader.transforms`` or ``grader.nbgrader_compat``. Importing an old path gives
the module at its new home (the same module object, so ``isinstance`` and monkeypatching agree) and a
:class:`DeprecationWarning` naming the new path. Nothing in ``grader/`` imports an old path (a test checks).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from collections.abc import Callable
from types import ModuleType
from typing import Any

REMOVED_IN = "0.3"

MOVED: dict[str, str] = {
    "grader.backup": "grader.records.backup",
    "grader.batch": "grader.runners.batch",
    "grader.budgets": "grader.core.budgets",
    "grader.checks.outcomes": "grader.core.outcomes",
    "grader.checks.rl.budget": "grader.core.step_budget",
    "grader.checks.rl.fastenv": "grader.envs.fast",
    "grader.checks.rl.streams": "grader.envs.streams",
    "grader.checks.rl.student_side": "grader.inside.rl_side",
    "grader.checks.rl.tabular": "grader.envs.tabular",
    "grader.code_likeness": "grader.release.code_likeness",
    "grader.config": "grader.course.config",
    "grader.copies": "grader.outputs.copies",
    "grader.distributed": "grader.runners.distributed",
    "grader.errors": "grader.core.errors",
    "grader.exports": "grader.outputs.exports",
    "grader.extras": "grader.core.extras",
    "grader.feedback": "grader.outputs.feedback",
    "grader.gradebook": "grader.records.gradebook",
    "grader.grading": "grader.engine.grading",
    "grader.kernel": "grader.boundary.sandboxed",
    "grader.local": "grader.boundary.local",
    "grader.manual.store": "grader.records.manual_store",
    "grader.manual.tables": "grader.records.manual_tables",
    "grader.mutants": "grader.authoring.mutants",
    "grader.mutants.operators": "grader.authoring.mutants.operators",
    "grader.mutants.report": "grader.authoring.mutants.report",
    "grader.mutants.run": "grader.authoring.mutants.run",
    "grader.mutants.sources": "grader.authoring.mutants.sources",
    "grader.nbgrader_compat": "grader.authoring.nbgrader_import",
    "grader.notebook": "grader.course.notebook",
    "grader.parameters": "grader.course.parameters",
    "grader.pool": "grader.runners.pool",
    "grader.portal.manual_views": "grader.portal.views.manual",
    "grader.portal.regrade_views": "grader.portal.views.regrades",
    "grader.portal.staff_views": "grader.portal.views.staff",
    "grader.portal.store": "grader.records.portal_store",
    "grader.portal.student_views": "grader.portal.views.student",
    "grader.portal.worker": "grader.portal.queue_worker",
    "grader.progress": "grader.runners.progress",
    "grader.public_toml": "grader.release.public_toml",
    "grader.report": "grader.outputs.report",
    "grader.results": "grader.core.results",
    "grader.sandbox.process": "grader.sandbox.portable",
    "grader.scaffold": "grader.authoring.scaffold",
    "grader.scaffold.basic": "grader.authoring.scaffold.basic",
    "grader.scaffold.kind": "grader.authoring.scaffold.kind",
    "grader.scaffold.policy_gradient": "grader.authoring.scaffold.policy_gradient",
    "grader.scaffold.tabular_rl": "grader.authoring.scaffold.tabular_rl",
    "grader.scoring": "grader.records.scoring",
    "grader.seeding": "grader.core.seeding",
    "grader.similarity": "grader.outputs.similarity",
    "grader.student_notebooks": "grader.release.student_notebooks",
    "grader.submit": "grader.student.submit",
    "grader.svgcharts": "grader.core.svgcharts",
    "grader.targets": "grader.core.targets",
    "grader.transforms": "grader.authoring.strip_solutions",
    "grader.transforms.lock_cells": "grader.engine.lock_cells",
    "grader.transforms.per_student": "grader.course.per_student",
    "grader.transforms.strip_solutions": "grader.authoring.strip_solutions",
    "grader.validate": "grader.authoring.validate",
    "grader.wheel": "grader.release.wheel",
    "grader.wire": "grader.core.wire",
    "grader.worker": "grader.inside.shell",
}
"""Old module path -> new module path."""


class _MovedLoader(importlib.abc.Loader):
    def __init__(self, new: str) -> None:
        self.new = new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return None  # a throwaway module: exec_module puts the real one in its place

    def exec_module(self, module: ModuleType) -> None:
        warnings.warn(f"`{module.__name__}` moved to `{self.new}`; the old path goes away in rlgrade "
                      f"{REMOVED_IN}", DeprecationWarning, stacklevel=2)
        # The import system returns whatever sys.modules holds under the name once exec_module is done.
        sys.modules[module.__name__] = importlib.import_module(self.new)


class _MovedFinder(importlib.abc.MetaPathFinder):
    """Finds only the old paths, after every other finder has had its turn."""

    def find_spec(self, fullname: str, path: object = None, target: ModuleType | None = None
                  ) -> importlib.machinery.ModuleSpec | None:
        new = MOVED.get(fullname)
        if new is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _MovedLoader(new))


def forward_attributes(package: str, module: str) -> Callable[[str], Any]:
    """A module ``__getattr__`` for a package that took the name of a 0.1 module (``grader.release`` was the
    module that is now ``grader.release.bundle``): the old module's names still resolve from the package, with a
    :class:`DeprecationWarning` naming their new home."""

    def __getattr__(name: str) -> Any:
        if name.startswith("__") or importlib.util.find_spec(f"{package}.{name}") is not None:
            raise AttributeError(name)  # a submodule of the package: the import system loads it
        try:
            value = getattr(importlib.import_module(module), name)
        except AttributeError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        warnings.warn(f"`{package}.{name}` moved to `{module}.{name}`; the old path goes away in rlgrade "
                      f"{REMOVED_IN}", DeprecationWarning, stacklevel=2)
        return value

    return __getattr__


def install() -> None:
    """Put the finder at the end of :data:`sys.meta_path` (once)."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())

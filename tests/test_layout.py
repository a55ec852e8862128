"""The layout is the architecture: stage packages that import only downwards, no cycles, a small top level.

Every import of every module under ``grader/`` counts: top-level, lazy (inside a function) and
``TYPE_CHECKING`` ones. See ARCHITECTURE.md for the stages and why they are in this order.
"""

from __future__ import annotations

import ast
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "grader"

LAYERS = ("core", "envs", "inside", "course", "sandbox", "boundary", "checks", "records", "manual", "engine",
          "intake", "outputs", "authoring", "release", "runners", "student", "portal")
"""The stage packages, lowest first: a module imports only from its own package or one listed before it."""

TOP_LEVEL_LIMIT = 8

FACADES = ("grader", "grader.checks", "grader.checks.rl", "grader.envs", "grader.portal", "grader.manual")
"""Packages whose ``__init__`` re-exports names for course authors and users; the code inside imports the
defining modules instead, so a facade can change without moving anything."""

INSIDE_ALLOWED = {"numpy", "torch", "gymnasium"}
"""Third-party packages code running in the sandbox may import (besides the standard library)."""


@dataclass(frozen=True)
class Import:
    module: str
    """The importing module."""
    target: str
    """The grader module imported (the longest existing prefix of the dotted name)."""
    name: str
    """What the statement names: ``target`` itself, or ``target.attribute`` for ``from target import attr``."""
    line: int


def _modules() -> dict[str, Path]:
    found = {}
    for path in ROOT.rglob("*.py"):
        parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        found[".".join(parts)] = path
    return found


MODULES = _modules()


def _resolve(name: str) -> str | None:
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def _imports(module: str) -> list[tuple[str, int]]:
    """Every dotted name ``module`` imports (``from a import b`` gives ``a.b``), third-party included."""
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"))
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{module}:{node.lineno}: relative import"
            names += [(f"{node.module}.{alias.name}", node.lineno) for alias in node.names]
    return names


def _grader_imports() -> list[Import]:
    out = []
    for module in MODULES:
        for name, line in _imports(module):
            if name == "grader" or name.startswith("grader."):
                target = _resolve(name)
                assert target is not None, f"{module}:{line}: imports {name}, which does not exist"
                out.append(Import(module, target, name, line))
    return out


IMPORTS = _grader_imports()


def _stage(module: str) -> str | None:
    """The stage package of ``module``; ``None`` for the top level (cli, ``__init__``, ``__main__``)."""
    parts = module.split(".")
    return parts[1] if len(parts) >= 2 and parts[1] in LAYERS else None


def test_every_package_is_a_stage() -> None:
    packages = {p.name for p in ROOT.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert packages == set(LAYERS)


def test_the_top_level_is_small() -> None:
    top = sorted(p.name for p in ROOT.glob("*.py"))
    assert len(top) <= TOP_LEVEL_LIMIT, top


def test_imports_go_only_downwards() -> None:
    wrong = []
    for imp in IMPORTS:
        mine, theirs = _stage(imp.module), _stage(imp.target)
        if mine is None or theirs is None or mine == theirs:
            continue
        if LAYERS.index(theirs) > LAYERS.index(mine):
            wrong.append(f"{imp.module}:{imp.line} ({mine}) imports {imp.target} ({theirs}), a later stage")
    assert not wrong, "\n".join(wrong)


def test_the_stages_import_nothing_above_the_top_level_modules() -> None:
    wrong = [f"{imp.module}:{imp.line} imports {imp.target}" for imp in IMPORTS
             if _stage(imp.module) is not None and imp.target.count(".") == 1 and _stage(imp.target) is None
             and imp.target != "grader._moved"]
    assert not wrong, "\n".join(wrong)


def test_no_import_cycle() -> None:
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for imp in IMPORTS:
        if imp.target != imp.module:
            graph[imp.module].add(imp.target)
    cycles = _strongly_connected(graph)
    assert not cycles, "\n".join(" -> ".join(sorted(c)) for c in cycles)


def test_code_inside_never_imports_a_facade() -> None:
    wrong = []
    for imp in IMPORTS:
        if imp.target in FACADES and imp.name != imp.target and imp.name not in MODULES \
                and imp.module != imp.target and imp.module != "grader._moved":
            wrong.append(f"{imp.module}:{imp.line} imports {imp.name} from the facade {imp.target}")
    assert not wrong, "\n".join(wrong)


def test_nothing_imports_an_old_path() -> None:
    from grader._moved import MOVED

    olds = set(MOVED)
    wrong = [f"{m}:{line} imports {name}" for m in MODULES for name, line in _imports(m)
             if any(name == o or name.startswith(o + ".") for o in olds)]
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("stage", LAYERS)
def test_each_stage_says_what_it_owns_and_may_import(stage: str) -> None:
    doc = ast.get_docstring(ast.parse((ROOT / stage / "__init__.py").read_text(encoding="utf-8"))) or ""
    assert doc, f"grader/{stage}/__init__.py has no docstring"
    assert "May import" in doc, f"grader/{stage}/__init__.py does not say what it may import"


def _third_party(module: str) -> set[str]:
    return {name.split(".")[0] for name, _line in _imports(module)
            if name.split(".")[0] not in sys.stdlib_module_names and name.split(".")[0] != "grader"}


@pytest.mark.parametrize(("stage", "may_use", "third_party"), [
    ("core", {"core"}, {"numpy", "torch"}),  # the wire format turns tensors into arrays, if torch is there
    ("envs", {"core", "envs"}, {"numpy", "gymnasium"}),
    ("inside", {"core", "envs", "inside"}, INSIDE_ALLOWED | {"IPython", "traitlets"}),  # the shell is IPython's
])
def test_the_leaf_stages_stay_leaves(stage: str, may_use: set[str], third_party: set[str]) -> None:
    """What runs in the sandbox (inside, and the env code it shares) imports nothing that grades."""
    wrong = []
    for module in MODULES:
        if _stage(module) != stage:
            continue
        wrong += [f"{imp.module}:{imp.line} imports {imp.target}" for imp in IMPORTS
                  if imp.module == module and _stage(imp.target) not in may_use]
        extra = _third_party(module) - third_party
        wrong += [f"{module} imports {name}" for name in sorted(extra)]
    assert not wrong, "\n".join(wrong)


def test_old_paths_still_work_with_a_warning() -> None:
    import importlib

    import grader.course.config

    sys.modules.pop("grader.config", None)
    with pytest.warns(DeprecationWarning, match="grader.course.config"):
        old = importlib.import_module("grader.config")
    assert old is grader.course.config
    with pytest.warns(DeprecationWarning, match="grader.authoring.strip_solutions"):
        from grader.transforms import write_template  # type: ignore[import-not-found]
    assert callable(write_template)
    # A package that took an old module's name forwards that module's names, and still loads its submodules.
    import grader.release.bundle

    with pytest.warns(DeprecationWarning, match="grader.release.bundle.release_assignment"):
        from grader.release import release_assignment  # type: ignore[attr-defined]
    assert release_assignment is grader.release.bundle.release_assignment
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        from grader.release import wheel
    assert wheel.__name__ == "grader.release.wheel"
    with pytest.raises(ImportError):
        from grader.student import no_such_name  # type: ignore[attr-defined]  # noqa: F401


def _strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm, iteratively: the components of more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    out.append(component)
    return out

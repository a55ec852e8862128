"""A missing optional dependency is a one-line message naming the extra to install, never a traceback."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from test_cli import rlgrade

from grader.core.errors import MissingDependency
from grader.core.extras import install_hint, missing_extra, require


def _hide(monkeypatch: pytest.MonkeyPatch, *modules: str) -> None:
    """Make ``import MODULE`` fail as if it were not installed (a None in sys.modules raises ModuleNotFoundError)."""
    for name in list(sys.modules):
        if name.split(".")[0] in modules:
            monkeypatch.delitem(sys.modules, name)
    for name in modules:
        monkeypatch.setitem(sys.modules, name, None)


def test_require_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    _hide(monkeypatch, "distributed")
    with pytest.raises(MissingDependency) as info:
        require("distributed", "grading on a Dask cluster")
    assert info.value.extra == "dask" and info.value.exit_code == 2
    assert "pip install 'rlgrade[dask]'" in info.value.message and "grading on a Dask cluster" in info.value.message


def test_hint_for_an_import_error() -> None:
    assert missing_extra(ModuleNotFoundError("x", name="torch.nn")) == "torch"
    assert missing_extra(ModuleNotFoundError("x", name="left_pad")) is None
    assert missing_extra(ImportError("x", name="torch")) is None  # installed but broken: not a missing extra
    assert "rlgrade[portal]" in install_hint("waitress")


def test_grade_on_dask_without_the_extra(monkeypatch: pytest.MonkeyPatch, course_dir: Path, tmp_path: Path) -> None:
    _hide(monkeypatch, "distributed", "dask")
    nb = tmp_path / "ana.ipynb"
    nb.write_text("{}")
    code, out, err = rlgrade("--course", str(course_dir), "grade", "demo", str(nb), "--out", str(tmp_path / "out"),
                             "--dask", "tcp://127.0.0.1:1")
    assert code == 2, (out, err)
    assert "rlgrade[dask]" in err and "Traceback" not in err + out


def test_serve_without_the_extra(monkeypatch: pytest.MonkeyPatch, course_dir: Path, tmp_path: Path) -> None:
    _hide(monkeypatch, "waitress")
    code, out, err = rlgrade("serve", "--course", str(course_dir), "--db", str(tmp_path / "portal.db"))
    assert code == 2, (out, err)
    assert "rlgrade serve needs the Python package 'waitress'" in err and "rlgrade[portal]" in err


def test_a_check_module_that_needs_torch_says_which_extra(monkeypatch: pytest.MonkeyPatch, course_dir: Path) -> None:
    from grader.core.errors import ConfigError
    from grader.course.config import Course
    from grader.engine.check_modules import load_checks

    _hide(monkeypatch, "torch")
    checks = course_dir / "assignments" / "demo" / "checks.py"
    checks.write_text("import torch\n" + checks.read_text())
    with pytest.raises(ConfigError) as info:
        load_checks(Course(course_dir).load("demo"))
    assert "install it with pip install 'rlgrade[torch]'" in info.value.message

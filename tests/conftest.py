"""Shared fixtures: throwaway courses and notebooks built in a temporary folder."""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import textwrap
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import nbformat
import pytest

REPO = Path(__file__).resolve().parent.parent
NOBODY = 65534  # the uid the unprivileged runs use when the suite runs as root

DEMO_TOML = """
title = "Demo assignment"
version = "1"
seed = 42
preload = ["numpy"]

[limits]
cell_timeout_s = {cell_timeout}
submission_timeout_s = 120
check_timeout_s = {check_timeout}
memory_mb = {memory_mb}

[[questions]]
id = "q1"
title = "Add"

[[questions]]
id = "q2"
title = "Answer"

[[checks]]
name = "add_small"
question = "q1"
points = 1
visibility = "visible"
function = "check_add_small"

[[checks]]
name = "add_random"
question = "q1"
points = 2
visibility = "hidden"
function = "check_add_random"

[[checks]]
name = "answer"
question = "q2"
points = 1
visibility = "visible"
function = "check_answer"
"""

DEMO_PUBLIC = '''
from grader.checks import CheckFailed

def check_add_small(ctx):
    ctx.expect_close(ctx.student.call("add", 1, 2), 3, what="add(1, 2)")

def check_answer(ctx):
    ctx.expect_equal(ctx.student.get("ANSWER"), 42, what="ANSWER")
'''

DEMO_HIDDEN = '''
def check_add_random(ctx):
    ctx.expect_equivalent("add", ctx.reference.add, lambda rng: (float(rng.normal()), float(rng.normal())), n=5)
'''

DEMO_REFERENCE = '''
def add(a, b):
    return a + b
'''

SOLUTION_CELLS = [
    ("markdown", "# Demo\\nWrite `add`."),
    ("code", "import numpy as np"),
    ("code", "def add(a, b):\\n    ### BEGIN SOLUTION\\n    return a + b\\n    ### END SOLUTION"),
    ("code", "### BEGIN SOLUTION\\nANSWER = 42\\n### END SOLUTION"),
]


def make_notebook(cells: list[tuple[str, str]] | list[str], path: Path | None = None) -> nbformat.NotebookNode:
    """Build a v4 notebook from (type, source) pairs or plain code strings; write it if ``path``."""
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    for i, cell in enumerate(cells):
        kind, source = cell if isinstance(cell, tuple) else ("code", cell)
        source = textwrap.dedent(source).strip("\n")
        new = nbformat.v4.new_code_cell(source) if kind == "code" else nbformat.v4.new_markdown_cell(source)
        new["id"] = f"cell-{i}"
        nb.cells.append(new)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        nbformat.write(nb, str(path))
    return nb


def build_course(root: Path, *, cell_timeout: float = 10, check_timeout: float = 10, memory_mb: int = 512) -> Path:
    """A course with one small assignment ``demo`` (solution, template, public and hidden checks)."""
    public = root / "assignments" / "demo"
    private = root / "reference_solutions" / "demo"
    public.mkdir(parents=True)
    private.mkdir(parents=True)
    (public / "assignment.toml").write_text(DEMO_TOML.format(cell_timeout=cell_timeout, check_timeout=check_timeout,
                                                             memory_mb=memory_mb))
    (public / "checks.py").write_text(DEMO_PUBLIC)
    (private / "hidden_checks.py").write_text(DEMO_HIDDEN)
    (private / "reference.py").write_text(DEMO_REFERENCE + "\nSECRET_MARKER = 'hidden-material-7f3a'\n")
    make_notebook([(k, s.replace("\\n", "\n")) for k, s in SOLUTION_CELLS], private / "demo_solution.ipynb")
    from grader.authoring.strip_solutions import write_template

    write_template(private / "demo_solution.ipynb", public / "demo.ipynb")
    return root


@pytest.fixture
def course_dir(tmp_path: Path) -> Path:
    return build_course(tmp_path / "course")


@pytest.fixture
def demo(course_dir: Path):
    from grader.course.config import Course

    return Course(course_dir).load("demo")


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(value)


def reconfigured(assignment, top: str = "", **tables: dict[str, object]):
    """``assignment`` loaded again with ``tables`` added to its ``assignment.toml`` (and ``top``, TOML text, put
    before its first table), the file put back afterwards.

    What the grader reads of a table is decided when the file loads, so a test of a table goes through the
    loader: a bad table raises its ``ConfigError`` here.
    """
    from grader.course.config import load_assignment

    path = assignment.public_dir / "assignment.toml"
    original = path.read_text(encoding="utf-8")
    extra = "".join(f"\n[{name}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in table.items())
                    for name, table in tables.items())
    path.write_text((top + "\n" if top else "") + original + extra, encoding="utf-8")
    try:
        return load_assignment(assignment.public_dir, assignment.private_dir)
    finally:
        path.write_text(original, encoding="utf-8")


# --------------------------------------------------------------------- tests that load the whole machine


@contextlib.contextmanager
def _machine_lock(factory: pytest.TempPathFactory, kind: int) -> Iterator[None]:
    # The parent of a worker's base temp is shared by every xdist worker of this run (a lone run has its own).
    path = factory.getbasetemp().parent / "machine-load.lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, kind)
        yield
    finally:
        os.close(fd)


@pytest.fixture
def loads_the_machine(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """For a test that runs CPU burners across the whole machine: it waits until no test that needs a quiet
    machine is running, and none starts while it runs."""
    with _machine_lock(tmp_path_factory, fcntl.LOCK_EX):
        yield


@pytest.fixture
def needs_a_quiet_machine(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """For a test whose grades would move under machine-wide burners. Full-budget trainings run past their
    wall-clock safety caps when 6 burners share 2 cores with them: that grades depend on load is issue 24's
    subject. Until it is fixed, such a test and :func:`loads_the_machine`'s never overlap; tests of this kind
    may run beside each other."""
    with _machine_lock(tmp_path_factory, fcntl.LOCK_SH):
        yield


# --------------------------------------------------------------------- submissions as downloads


def nb_bytes(code: str = "x = 1") -> bytes:
    """A one-cell notebook, as bytes."""
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(code)])
    return nbformat.writes(nb).encode()


def make_zip(path: Path, entries: dict[str, bytes] | list[tuple[str | zipfile.ZipInfo, bytes]]) -> Path:
    """A zip of ``entries`` (name -> bytes, or ZipInfo entries) at ``path``."""
    items = entries.items() if isinstance(entries, dict) else entries
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in items:
            zf.writestr(name, data)
    return path


def submit_zip(path: Path, student: str | None, code: str = "x = 1", notebook: str = "a1_math.ipynb") -> Path:
    """A zip as `rlgrade submit` writes it: the notebook as saved and its manifest."""
    import hashlib
    import json

    data = nb_bytes(code)
    manifest = {"format": 1, "assignment": "a1_math", "notebook": notebook, "student_id": student,
                "sha256": hashlib.sha256(data).hexdigest(), "failed_cells": [], "warnings": []}
    return make_zip(path, {notebook: data, "manifest.json": json.dumps(manifest).encode()})


# --------------------------------------------------------------------- running the grader as an unprivileged user


@dataclass(frozen=True)
class UnprivilegedPython:
    """An interpreter and a copy of this repository's code that uid ``NOBODY`` can read."""

    python: str
    """The interpreter to run (the test run's own, or a readable mirror of its virtual environment)."""
    root: Path
    """Where ``grader/`` and ``tests/security/`` are for that user: the repository, or a readable copy."""

    def command(self, script: str, *args: str) -> list[str]:
        """``setpriv`` to uid ``NOBODY`` (no groups), then ``python ROOT/script args...``."""
        return ["setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups", self.python,
                str(self.root / script), *args]

    @property
    def env(self) -> dict[str, str]:
        """The environment such a run needs (to be extended by the caller)."""
        return {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "PYTHONPATH": str(self.root)}


def reachable_by_others(path: Path) -> bool:
    """Whether a user who owns nothing and has no groups can read ``path`` (every parent searchable)."""
    path = Path(os.path.abspath(path))
    for parent in [*reversed(path.parents)]:
        if not os.stat(parent).st_mode & stat.S_IXOTH:
            return False
    try:
        return bool(os.stat(path).st_mode & stat.S_IROTH)
    except OSError:
        return False


def _mirror_tree(src: Path, dst: Path) -> None:
    """A copy of ``src`` at ``dst`` that others can read: hard links where the file is already readable
    and on the same filesystem (free, even for torch), real copies made readable otherwise."""
    src_dev = os.stat(src).st_dev
    dst.mkdir(mode=0o755, parents=True, exist_ok=True)
    same_fs = os.stat(dst).st_dev == src_dev
    for top, dirs, files in os.walk(src):
        rel = Path(top).relative_to(src)
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        for name in dirs:
            source, target = Path(top, name), dst / rel / name
            if source.is_symlink():
                target.symlink_to(os.readlink(source))
            else:
                target.mkdir(mode=0o755)
        for name in files:
            source, target = Path(top, name), dst / rel / name
            if source.is_symlink():
                target.symlink_to(os.readlink(source))
                continue
            mode = os.lstat(source).st_mode
            if same_fs and mode & stat.S_IROTH:
                try:
                    os.link(source, target)
                    continue
                except OSError:
                    pass  # a filesystem without hard links: copy
            shutil.copy2(source, target)
            target.chmod(stat.S_IMODE(mode) | 0o444 | (0o111 if mode & 0o100 else 0))
        os.chmod(dst / rel, 0o755)


def _probe_unprivileged(candidate: UnprivilegedPython) -> str:
    """Empty when uid ``NOBODY`` can import the grader with ``candidate``; else what went wrong."""
    code = "import grader.engine.grading, grader.sandbox.zygote, nbformat, numpy"
    try:
        proc = subprocess.run(["setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups",
                               candidate.python, "-c", code], capture_output=True, text=True, timeout=120,
                              env=candidate.env, cwd="/", check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return str(exc)
    return "" if proc.returncode == 0 else (proc.stderr.strip().splitlines() or ["no output"])[-1]


@pytest.fixture(scope="session")
def unprivileged_python() -> Iterator[UnprivilegedPython]:
    """How to run this repository's grader as uid ``NOBODY`` (the suite runs as root).

    A clone inside a folder only root may enter (``mktemp -d``, ``/root``) is out of that user's
    reach, and so is the virtual environment inside it: then the package, the tests and the
    environment are mirrored into a readable temporary folder. Where even that cannot give the
    user a working interpreter (the base Python itself is private), the tests that need it skip
    and say what to do.
    """
    if os.geteuid() != 0:
        pytest.skip("only needed when the suite runs as root")
    if shutil.which("setpriv") is None:
        pytest.skip("setpriv (util-linux) is not installed: install util-linux to test the unprivileged path")
    direct = UnprivilegedPython(sys.executable, REPO)
    needs = [REPO / "grader" / "__init__.py", REPO / "tests" / "security" / "attack_runner.py",
             Path(sys.prefix) / "pyvenv.cfg" if sys.prefix != sys.base_prefix else Path(sys.executable)]
    if all(reachable_by_others(p) for p in needs) and not _probe_unprivileged(direct):
        yield direct
        return
    mirror = Path(tempfile.mkdtemp(prefix="rlgrade-nobody-"))
    try:
        mirror.chmod(0o755)
        for part in ("grader", "tests/security"):
            _mirror_tree(REPO / part, mirror / "repo" / part)
        python = sys.executable
        if sys.prefix != sys.base_prefix:  # a virtual environment: mirror it, its interpreter moves with it
            _mirror_tree(Path(sys.prefix), mirror / "venv")
            python = str(mirror / "venv" / Path(sys.executable).relative_to(sys.prefix))
        candidate = UnprivilegedPython(python, mirror / "repo")
        problem = _probe_unprivileged(candidate)
        if problem:
            pytest.skip(f"uid {NOBODY} cannot run this repository's Python ({problem}): the clone or its "
                        f"interpreter is in a folder only root may enter. Clone into a folder others may "
                        f"enter (chmod o+x on each parent) with a Python installed outside /root, or run the "
                        f"suite as an ordinary user")
        yield candidate
    finally:
        shutil.rmtree(mirror, ignore_errors=True)


def shift_student_side_environments(monkeypatch: pytest.MonkeyPatch) -> list[tuple[object, ...]]:
    """Make the student side's copies of a training's environments (``new_env_pool``) start 0.01 off.

    What student code that patched its copy would do; the grader's environments are untouched. Returns
    the list of the pools' arguments, one entry per pool made.
    """
    import numpy as np

    from grader.envs import fast as fastenv

    made, calls = fastenv.new_env_pool, []

    def shifted_pool(*args: object, **kwargs: object) -> list[object]:
        calls.append(args)
        envs = made(*args, **kwargs)
        for env in envs:
            reset = env.reset
            env.reset = lambda *, seed, reset=reset: (lambda o, i: (o + np.float32(0.01), i))(*reset(seed=seed))
        return envs

    monkeypatch.setattr(fastenv, "new_env_pool", shifted_pool)
    return calls

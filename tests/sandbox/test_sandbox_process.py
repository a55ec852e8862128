"""The portable sandbox (a plain child process): what a student's macOS or Windows machine runs.

The Linux sandbox is hidden by making ``linux_sandbox_missing`` answer, as it
does on those systems; the student commands are also run in a process where
the Linux-only parts are gone (``tests/files/platforms/rlgrade_hide_linux.py``).
The fresh-venv test (``test_student_bundle.py``) runs the same with every
process of the venv hidden, the notebook's own process included.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import make_notebook

from grader.core.errors import SandboxError
from grader.course.config import Course
from grader.engine.grading import AssignmentGrader
from grader.sandbox import host as host_module
from grader.sandbox.portable import ProcessHost

REPO = Path(__file__).resolve().parents[2]
PLATFORMS = REPO / "tests" / "files" / "platforms"


@pytest.fixture
def portable(monkeypatch):
    monkeypatch.setattr(host_module, "linux_sandbox_missing", lambda: "simulated: no Linux sandbox here")


def test_a_notebook_grades_the_same_in_the_plain_process(portable, demo, tmp_path):
    nb = tmp_path / "alice.ipynb"
    make_notebook(["import os\nos.write(1, b'raw bytes on fd 1 must not reach the channel')\n"
                   "def add(a, b):\n    return a + b", "ANSWER = 42"], nb)
    with AssignmentGrader(demo, require_isolation=False) as grader:
        assert isinstance(grader.host, ProcessHost)
        result = grader.grade_file(nb, "alice")
    assert result.score == result.max_score, [(t.name, t.output) for t in result.tests]
    assert result.sandbox["mode"] == "process" and result.sandbox["protections"]["private_filesystem"] is False
    assert "raw bytes on fd 1" in result.raw_output


def test_timeouts_and_exits_are_results_in_the_plain_process(portable, course_dir, tmp_path):
    from conftest import build_course

    course = Course(build_course(tmp_path / "fast", cell_timeout=2, check_timeout=5))
    demo = course.load("demo")
    nb = tmp_path / "bob.ipynb"
    make_notebook(["while True:\n    pass", "def add(a, b):\n    return a + b",
                   "import os\nos._exit(3)", "ANSWER = 42"], nb)
    with AssignmentGrader(demo, require_isolation=False) as grader:
        result = grader.grade_file(nb, "bob")
    statuses = [c.status for c in result.cells]
    assert statuses[0] == "timeout" and "did not finish within 2 s" in result.cells[0].error
    assert statuses[2] == "error" and "exited with status 3" in result.cells[2].error
    # The notebook was replayed without the cell that ended its process: the later answers count.
    assert {t.name: t.status for t in result.tests} == {"add_small": "passed", "add_random": "passed",
                                                        "answer": "passed"}


def test_grading_refuses_the_plain_process(portable, demo):
    with AssignmentGrader(demo, require_isolation=True) as grader, pytest.raises(SandboxError,
                                                                                 match="--allow-weak-sandbox"):
        grader.host  # noqa: B018 - starting the host is what is refused


def test_student_commands_with_the_linux_parts_hidden(course_dir, tmp_path):
    nb = tmp_path / "demo.ipynb"
    make_notebook(["def add(a, b):\n    return a + b", "ANSWER = 41"], nb)
    code = ("import rlgrade_hide_linux, sys; rlgrade_hide_linux.install()\n"
            "from grader.cli import main\n"
            "status = main(sys.argv[1:])\n"
            "assert 'grader.sandbox.zygote' not in sys.modules and 'grader.sandbox.linux' not in sys.modules\n"
            "sys.exit(status)\n")
    env = {**os.environ, "PYTHONPATH": str(PLATFORMS), "RLGRADE_COURSE": str(course_dir)}
    for platform in ("macos", "windows"):
        env["RLGRADE_TEST_PLATFORM"] = platform
        proc = subprocess.run([sys.executable, "-c", code, "check", str(nb)], capture_output=True, text=True,
                              env=env, timeout=300, check=False)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert "expected 42, got 41" in proc.stdout and "1 of 2 public checks pass" in proc.stdout
        assert "plain separate process" in proc.stdout and "simulated" not in proc.stdout
        proc = subprocess.run([sys.executable, "-c", code, "submit", str(nb), "--student", platform],
                              capture_output=True, text=True, env=env, timeout=300, check=False)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert (tmp_path / f"demo-{platform}-submission.zip").is_file()

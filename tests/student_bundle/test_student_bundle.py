"""A student's whole path, from the released bundle alone, in a fresh virtual environment.

What a student does on their laptop: unpack the bundle ``rlgrade release`` wrote,
``python -m venv``, ``pip install -r requirements.txt`` (rlgrade comes from the
bundle's own wheel, the rest from the package index), ``rlgrade check`` on the
template and on a finished notebook, ``check()`` inside the notebook's kernel, and
``rlgrade submit``. Nothing here may come from this checkout: the venv is made
from the base interpreter, outside the repository, with a scrubbed environment,
and the test asserts that ``grader`` is imported from the venv.

Then the same commands run again with the Linux-only parts hidden (a ``.pth``
file loads ``tests/files/platforms/rlgrade_hide_linux.py`` into every Python
process of the venv): what a student on macOS or Windows runs.

a1 gets a venv of its own (its install must not pull torch: it needs numpy only);
a2 and a3 share one, installed one after the other (a2's brings torch). The two
tracks run side by side.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from grader.course.config import Course
from grader.release.bundle import release_assignment

REPO = Path(__file__).resolve().parents[2]
HIDE = REPO / "tests" / "files" / "platforms" / "rlgrade_hide_linux.py"
pytestmark = pytest.mark.slow

CHECK_IN_KERNEL = """
import json, sys
import nbformat
from nbclient import NotebookClient
nb = nbformat.read(sys.argv[1], as_version=4)
nb.cells.append(nbformat.v4.new_code_cell("from grader import check\\nreport = check(%r)\\nprint(repr(report))"
                                          % sys.argv[2]))
NotebookClient(nb, timeout=120, kernel_name="python3", resources={"metadata": {"path": sys.argv[3]}}).execute()
out = nb.cells[-1].outputs
print(json.dumps("".join(o.get("text", "") for o in out if o.get("output_type") == "stream")))
"""


def _base_python() -> str:
    return getattr(sys, "_base_executable", None) or sys.executable


def _env(venv: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "RLGRADE_COURSE", "VIRTUAL_ENV", "PYTHONHOME", "PYTHONSTARTUP")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(venv)
    env.pop("PIP_REQUIRE_VIRTUALENV", None)
    return env


def _run(venv: Path, args: list[str], cwd: Path, *, timeout: float = 900) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, cwd=cwd, env=_env(venv), capture_output=True, text=True, timeout=timeout, check=False)


def _ok(proc: subprocess.CompletedProcess[str], *codes: int) -> str:
    assert proc.returncode in (codes or (0,)), f"exit {proc.returncode}\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return proc.stdout + proc.stderr


def _installed(venv: Path, cwd: Path) -> set[str]:
    proc = _run(venv, [str(venv / "bin" / "python"), "-m", "pip", "list", "--format", "json",
                       "--disable-pip-version-check"], cwd)
    _ok(proc)
    return {p["name"].lower() for p in json.loads(proc.stdout.strip().splitlines()[-1])}


def _install(venv: Path, bundle: Path, cwd: Path) -> float:
    started = time.monotonic()
    # --no-compile: byte-compiling torch's thousands of modules is most of the install time and tests nothing.
    _ok(_run(venv, [str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--disable-pip-version-check",
                    "--no-compile", "-r", str(bundle / "requirements.txt")], cwd))
    return time.monotonic() - started


def _check_in_kernel(venv: Path, bundle: Path, question: str) -> str:
    """What ``check(question)`` prints in a Jupyter kernel of the venv, run in the bundle's folder."""
    proc = _run(venv, [str(venv / "bin" / "python"), "-c", CHECK_IN_KERNEL, str(bundle / f"{bundle.name}.ipynb"),
                       question, str(bundle)], bundle)
    _ok(proc)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _release(tmp: Path, name: str) -> Path:
    return release_assignment(Course(REPO).load(name), tmp / "bundles" / name).out_dir


def _filled(bundle: Path, name: str, example: str) -> Path:
    """The student's finished notebook: the course's example, saved under the template's name."""
    target = bundle / f"{name}.ipynb"
    shutil.copyfile(REPO / "reference_solutions" / name / "examples" / f"{example}.ipynb", target)
    return target


def _hide_linux(venv: Path) -> None:
    site = next((venv / "lib").glob("python*/site-packages"))
    shutil.copyfile(HIDE, site / HIDE.name)
    (site / "zz_rlgrade_hide_linux.pth").write_text("import rlgrade_hide_linux; rlgrade_hide_linux.install()\n")


def _fresh_venv(home: Path) -> Path:
    home.mkdir(parents=True)
    venv = home / ".venv"
    _ok(subprocess.run([_base_python(), "-m", "venv", str(venv)], cwd=home, capture_output=True, text=True,
                       check=False))
    return venv


def _a1_track(bundle: Path, home: Path, timings: dict[str, float]) -> None:
    """a1 in its own fresh venv: numpy only; then the same commands with the Linux parts hidden."""
    venv = _fresh_venv(home)
    rlgrade, python = str(venv / "bin" / "rlgrade"), str(venv / "bin" / "python")
    timings["install a1_math"] = _install(venv, bundle, home)
    where = _ok(_run(venv, [python, "-c", "import grader; print(grader.__file__)"], home)).strip()
    assert Path(where).resolve().is_relative_to(venv.resolve()), f"grader imported from {where}, not the venv"
    installed = _installed(venv, home)
    assert "rlgrade" in installed and "numpy" in installed and "ipykernel" in installed
    assert not installed & {"torch", "flask", "waitress", "dask", "distributed", "selenium", "pytest"}, installed

    out = _ok(_run(venv, [rlgrade, "check", "a1_math.ipynb"], bundle))
    assert "0 of 15 public checks pass" in out and "Hidden checks run when the course grades" in out
    assert "…" not in out  # nothing cut without a terminal
    assert "raise NotImplementedError()" in out or "still raises NotImplementedError" in out
    # From the bundle's parent folder too: the bundle is found from the notebook's own folder.
    out = _ok(_run(venv, [rlgrade, "check", str(bundle / "a1_math.ipynb"), "--question", "q1_discounted_return"],
                   bundle.parent))
    assert "public checks pass" in out

    template = (bundle / "a1_math.ipynb").read_bytes()
    out = _ok(_run(venv, [rlgrade, "submit", "a1_math.ipynb", "--student", "alice"], bundle), 9)
    assert "Written with warnings" in out and "did not run to the end" in out
    assert (bundle / "a1_math-alice-submission.zip").is_file()

    _filled(bundle, "a1_math", "full_marks")
    out = _ok(_run(venv, [rlgrade, "check", "a1_math.ipynb"], bundle))
    assert "15 of 15 public checks pass" in out
    assert "2 of 2 passed" in _check_in_kernel(venv, bundle, "q1_discounted_return")
    out = _ok(_run(venv, [rlgrade, "submit", "a1_math.ipynb", "--student", "alice"], bundle))
    assert "ran top to bottom" in out and "Kernel is running over TCP" not in out
    with zipfile.ZipFile(bundle / "a1_math-alice-submission.zip") as zf:
        manifest = json.loads(zf.read("manifest.json"))
    assert manifest["student_id"] == "alice" and manifest["failed_cells"] == []
    assert manifest["versions"]["rlgrade"] == json.loads((bundle / ".rlgrade-release.json").read_text())["rlgrade"]

    # The same student commands as on macOS or Windows: the Linux-only parts hidden in every process.
    _hide_linux(venv)
    out = _ok(_run(venv, [python, "-c", "import os; print(hasattr(os, 'fork'))"], home))
    assert out.strip() == "False"
    out = _ok(_run(venv, [rlgrade, "check", "a1_math.ipynb"], bundle))
    assert "15 of 15 public checks pass" in out and "plain separate process" in out
    assert "2 of 2 passed" in _check_in_kernel(venv, bundle, "q5_policy_evaluation")
    (bundle / "a1_math.ipynb").write_bytes(template)
    out = _ok(_run(venv, [rlgrade, "check", "a1_math.ipynb"], bundle))
    assert "0 of 15 public checks pass" in out
    _ok(_run(venv, [rlgrade, "submit", "a1_math.ipynb", "--student", "bob"], bundle), 9)
    assert (bundle / "a1_math-bob-submission.zip").is_file()


def _torch_track(bundles: dict[str, Path], home: Path, timings: dict[str, float]) -> None:
    """a2, then a3, in one fresh venv: each bundle's requirements installed in turn (a2's brings torch)."""
    venv = _fresh_venv(home)
    rlgrade = str(venv / "bin" / "rlgrade")
    for name in ("a2_cem_qlearning", "a3_policy_gradient"):
        bundle = bundles[name]
        timings[f"install {name}"] = _install(venv, bundle, home)
        assert "torch" in _installed(venv, home)
        out = _ok(_run(venv, [rlgrade, "check", f"{name}.ipynb", "--skip-training"], bundle))
        assert "public checks pass" in out and "without the training checks" in out
        _filled(bundle, name, "full_marks")
        out = _ok(_run(venv, [rlgrade, "check", f"{name}.ipynb", "--skip-training"], bundle))
        passed, total = out.split(" public checks pass")[0].rsplit("\n", 1)[-1].split(" of ")
        assert passed == total, out
        _ok(_run(venv, [rlgrade, "submit", f"{name}.ipynb", "--student", "alice"], bundle))
        assert (bundle / f"{name}-alice-submission.zip").is_file()


def test_student_path_from_the_bundles_alone(tmp_path: Path) -> None:
    from concurrent.futures import ThreadPoolExecutor

    bundles = {name: _release(tmp_path, name) for name in ("a1_math", "a2_cem_qlearning", "a3_policy_gradient")}
    timings: dict[str, float] = {}
    # Two students' laptops side by side: the suite runs one test at a time, these two tracks use both cores.
    with ThreadPoolExecutor(2) as pool:
        tracks = [pool.submit(_a1_track, bundles["a1_math"], tmp_path / "student-a1", timings),
                  pool.submit(_torch_track, bundles, tmp_path / "student-a2-a3", timings)]
        for track in tracks:
            track.result()
    print("fresh-venv install times (pip --no-compile):", {k: f"{v:.0f} s" for k, v in timings.items()})

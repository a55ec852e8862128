"""``rlgrade submit``: a fresh kernel of this Python runs the notebook; only a notebook that runs is zipped."""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import zipfile
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell

from grader.authoring.scaffold import new_assignment
from grader.core.errors import NotebookError
from grader.course.config import Course
from grader.student.submit import MANIFEST_NAME, SubmissionRefused, read_submission_zip, run_notebook, submit_notebook


@pytest.fixture(scope="module")
def course(tmp_path_factory) -> Course:
    root = tmp_path_factory.mktemp("sub") / "course"
    new_assignment(root, "a9")
    return Course(root)


def solved(course: Course, folder: Path, name: str = "a9.ipynb") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    shutil.copyfile(course.private_dir / "a9" / "a9_solution.ipynb", path)
    return path


def edit(path: Path, change) -> Path:
    nb = nbformat.read(str(path), as_version=4)
    change(nb)
    nbformat.write(nb, str(path))
    return path


def test_out_ending_in_zip_is_the_archive_itself(course, tmp_path):
    path = solved(course, tmp_path / "work")
    done = submit_notebook(path, course, tmp_path / "deliver" / "mine.zip", None, student_id="s1")
    assert done.path == tmp_path / "deliver" / "mine.zip" and done.path.is_file()
    assert zipfile.ZipFile(done.path).namelist() == ["a9.ipynb", MANIFEST_NAME]
    # A folder that happens to end in .zip stays a folder.
    (tmp_path / "box.zip").mkdir()
    assert submit_notebook(path, course, tmp_path / "box.zip").path.parent == tmp_path / "box.zip"


def test_the_kernel_is_this_python(tmp_path):
    nb = nbformat.v4.new_notebook(cells=[new_code_cell("import sys, os\nprint(sys.executable)\nprint(os.getcwd())")])
    executed, run = run_notebook(nb, tmp_path, cell_timeout_s=60)
    assert executed.cells[0].outputs[0]["text"].split() == [sys.executable, str(tmp_path)]
    assert (run.executed, run.skipped) == (1, 0)
    assert nb.cells[0].outputs == []  # the input is not modified


def test_a_notebook_that_runs_is_zipped_with_its_manifest(course, tmp_path):
    path = solved(course, tmp_path / "work")
    original = path.read_bytes()
    done = submit_notebook(path, course, tmp_path / "out", None, student_id="Émile Zoé")
    assert done.clean and done.failures == ()
    zipped = done.path
    assert zipped == tmp_path / "out" / "a9-Emile_Zoe-submission.zip"
    with zipfile.ZipFile(zipped) as zf:
        assert sorted(zf.namelist()) == sorted(["a9.ipynb", MANIFEST_NAME])
        assert zf.read("a9.ipynb") == original  # graded as saved, byte for byte
        manifest = json.loads(zf.read(MANIFEST_NAME))
    assert manifest["assignment"] == "a9" and manifest["student_id"] == "Emile_Zoe"
    assert manifest["sha256"] == hashlib.sha256(original).hexdigest()
    assert set(manifest["versions"]) >= {"python", "numpy", "gymnasium", "torch", "rlgrade"}
    assert manifest["created_at"].endswith("+00:00")
    assert manifest["cells"] == {"executed": 2, "skipped": 1}  # the check() cell is tagged skip-grading
    name, data, again = read_submission_zip(zipped)
    assert (name, data, again) == ("a9.ipynb", original, manifest)


def _failing_template(course, tmp_path):
    path = tmp_path / "a9.ipynb"
    shutil.copyfile(course.assignments_dir / "a9" / "a9.ipynb", path)  # the blank template
    return edit(path, lambda nb: nb.cells.append(new_code_cell("G = discounted_return([1.0], 0.5)")))


def test_a_failing_cell_is_refused_by_name_when_strict(course, tmp_path):
    path = _failing_template(course, tmp_path)
    with pytest.raises(SubmissionRefused) as info:
        submit_notebook(path, course, tmp_path / "out", "a9", strict=True)
    message = info.value.message
    # Code cells: imports [1], answer [2], the check() cell [3] (skipped), the new one [4].
    assert "Code cell [4] (cell 6 of the notebook) raised NotImplementedError" in message
    assert "G = discounted_return([1.0], 0.5)" in message
    assert (info.value.label, info.value.cell_index) == ("4", 5)
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_partial_work_is_written_with_the_failing_cells_and_their_questions(course, tmp_path):
    path = _failing_template(course, tmp_path)
    done = submit_notebook(path, course, tmp_path / "out", "a9", student_id="s1")
    assert done.path.is_file() and not done.clean
    # The template's answer cell defines discounted_return (it raises only when called); the new cell calls it.
    assert [(f.label, f.index) for f in done.failures] == [("4", 5)]
    assert done.failures[0].error.startswith("raised NotImplementedError")
    assert done.failures[0].question == "q1_discounted_return"
    assert done.questions == ("1. The discounted return",)
    assert "Code cell [4] (cell 6 of the notebook), in question 1. The discounted return: raised NotImpl" \
        in done.failures[0].describe(done.titles)
    manifest = json.loads(zipfile.ZipFile(done.path).read(MANIFEST_NAME))
    assert manifest["failed_cells"] == [{"cell": "4", "index": 5, "error": done.failures[0].error,
                                         "question": "q1_discounted_return"}]
    assert zipfile.ZipFile(done.path).read("a9.ipynb") == path.read_bytes()


def test_a_notebook_of_another_assignment_is_refused(course, tmp_path):
    path = edit(solved(course, tmp_path), lambda nb: nb.metadata.update(rlgrade={"assignment": "a9"}))
    other = tmp_path / "course2"
    shutil.copytree(course.root, other)
    shutil.copytree(other / "assignments" / "a9", other / "assignments" / "b9")
    (other / "assignments" / "b9" / "a9.ipynb").rename(other / "assignments" / "b9" / "b9.ipynb")
    toml = other / "assignments" / "b9" / "assignment.toml"
    toml.write_text(toml.read_text().replace('name = "a9"', 'name = "b9"'))
    with pytest.raises(SubmissionRefused, match="belongs to a9, not b9"):
        submit_notebook(path, Course(other), tmp_path / "out", "b9")


def test_skipped_cells_do_not_run(course, tmp_path):
    path = solved(course, tmp_path)

    def add(nb):
        nb.cells.append(new_code_cell("raise RuntimeError('hours of training')", metadata={"tags": ["skip-grading"]}))
        nb.cells.append(new_code_cell("raise RuntimeError('plots')", metadata={"rlgrade": {"skip": True}}))

    edit(path, add)
    manifest = json.loads(zipfile.ZipFile(submit_notebook(path, course, tmp_path / "out").path).read(MANIFEST_NAME))
    assert manifest["cells"] == {"executed": 2, "skipped": 3}


def test_a_cell_that_runs_too_long_is_refused_when_strict(course, tmp_path):
    path = edit(solved(course, tmp_path), lambda nb: nb.cells.insert(3, new_code_cell("import time\ntime.sleep(60)")))
    with pytest.raises(SubmissionRefused, match=r"Code cell \[2\].*did not finish within 3 s"):
        submit_notebook(path, course, tmp_path / "out", cell_timeout_s=3, strict=True)


def test_a_cell_that_runs_too_long_is_stopped_and_the_rest_runs(course, tmp_path):
    def change(nb):
        nb.cells.insert(3, new_code_cell("import time\ntime.sleep(60)"))
        nb.cells.append(new_code_cell("assert discounted_return([1.0, 1.0], 0.5) == 1.5"))

    done = submit_notebook(edit(solved(course, tmp_path), change), course, tmp_path / "out", cell_timeout_s=3)
    assert [f.label for f in done.failures] == ["2"]  # the last cell ran after the interrupted one
    assert "did not finish within 3 s" in done.failures[0].error


def test_edits_to_locked_cells_are_warned_about(course, tmp_path):
    def change(nb):
        imports = next(c for c in nb.cells if c.get("id") == "imports")
        imports.source = "import numpy as np\nimport math"

    path = edit(solved(course, tmp_path), change)
    done = submit_notebook(path, course, tmp_path / "out")
    manifest = json.loads(zipfile.ZipFile(done.path).read(MANIFEST_NAME))
    assert len(manifest["warnings"]) == 1 and "locked" in manifest["warnings"][0]
    assert done.warnings == tuple(manifest["warnings"]) and not done.failures


def test_not_a_notebook_and_tampered_zips(course, tmp_path):
    bad = tmp_path / "a9.ipynb"
    bad.write_text("not json")
    with pytest.raises(NotebookError):
        submit_notebook(bad, course, tmp_path / "out")
    zipped = submit_notebook(solved(course, tmp_path / "w"), course, tmp_path / "out").path
    with zipfile.ZipFile(zipped) as zf:
        manifest = zf.read(MANIFEST_NAME)
    with zipfile.ZipFile(tmp_path / "tampered.zip", "w") as zf:
        zf.writestr("a9.ipynb", b"{}")
        zf.writestr(MANIFEST_NAME, manifest)
    with pytest.raises(NotebookError, match="does not match its manifest"):
        read_submission_zip(tmp_path / "tampered.zip")

"""``rlgrade release NAME --roster roster.csv``: one notebook per student, with their own parameters."""

from __future__ import annotations

import json
from pathlib import Path

import nbformat
import pytest
from vary_course import build_vary_course

from grader.cli import main
from grader.course.config import Course
from grader.course.parameters import ParameterSource
from grader.release.bundle import MARKER_FILE, ReleaseLeakError, release_assignment
from grader.release.student_notebooks import student_notebook

REPO = Path(__file__).resolve().parents[2]


def roster(tmp_path: Path, text: str = "student_id,name,email\nalice,Alice,a@x.edu\nBob Smith,Bob,b@x.edu\n") -> Path:
    path = tmp_path / "roster.csv"
    path.write_text(text)
    return path


def test_release_with_a_roster_writes_each_students_own_notebook(tmp_path: Path, capsys) -> None:
    course = build_vary_course(tmp_path / "course")
    out = tmp_path / "bundle"
    code = main(["--course", str(course.root), "release", "vary", "--roster", str(roster(tmp_path)),
                 "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    assert "2 per-student notebooks in notebooks/" in capsys.readouterr().out
    assert not (out / "vary.ipynb").exists()  # the common template is not handed out next to them
    source = ParameterSource(course.load("vary"))
    for student in ("alice", "Bob_Smith"):  # ids are made safe as the portal and the gradebook make them
        nb = nbformat.read(out / "notebooks" / f"vary_{student}.ipynb", as_version=4)
        mine = source.draw(student)
        assert nb.metadata["rlgrade"]["student"] == student
        assert nb.metadata["rlgrade"]["parameters"] == mine.as_dict()
        assert nb.cells[2].source == f"# Your number (do not edit).\nX = {mine['x']!r}"
        assert f"Your number is {mine['x']!r}" in nb.cells[0].source
        assert not any("BEGIN SOLUTION" in c.source for c in nb.cells)
    manifest = json.loads((out / MARKER_FILE).read_text())
    assert {"notebooks/vary_alice.ipynb", "notebooks/vary_Bob_Smith.ipynb"} <= set(manifest["files"])
    assert "vary.ipynb" not in manifest["files"]
    readme = (out / "README.md").read_text()
    assert "## Your own notebook" in readme and "rlgrade check vary_ID.ipynb" in readme
    # Without a roster the common template is released, as before, with a reminder.
    assert main(["--course", str(course.root), "release", "vary", "--out", str(tmp_path / "common")]) == 0
    assert (tmp_path / "common" / "vary.ipynb").is_file()
    assert "without --roster every student gets the common template's numbers" in capsys.readouterr().out


def test_the_per_student_notebooks_are_leak_checked(tmp_path: Path) -> None:
    course = build_vary_course(tmp_path / "course")
    assignment = course.load("vary")
    # An author who puts an answer among the parameters and shows it publishes it: the leak check sees it.
    module = assignment.private_dir / "parameters.py"
    module.write_text(module.read_text().replace('"k_times_3": 3 * k}', '"k_times_3": 3 * k, "hint": "return 3 * v"}'))
    template = nbformat.read(assignment.template_notebook, as_version=4)
    template.cells[0].metadata["rlgrade"]["parameterised_source"] += "\n\n{{hint!s}}"
    nbformat.write(template, str(assignment.template_notebook))
    with pytest.raises(ReleaseLeakError) as info:
        release_assignment(assignment, tmp_path / "out", students=["alice"])
    assert any(leak.file == "notebooks/vary_alice.ipynb" for leak in info.value.report.leaks)
    assert not (tmp_path / "out").exists()


def test_a_bad_roster_is_a_clear_error(tmp_path: Path, capsys) -> None:
    course = build_vary_course(tmp_path / "course")
    bad = roster(tmp_path, "student_id,name,email\nalice,A,a@x.edu\nalice,A2,a2@x.edu\n")
    assert main(["--course", str(course.root), "release", "vary", "--roster", str(bad), "--out",
                 str(tmp_path / "b")]) == 2
    assert "every student needs their own id" in capsys.readouterr().err


def test_a1_notebooks_show_each_students_numbers() -> None:
    a1 = Course(REPO).load("a1_math")
    alice, bob = student_notebook(a1, "alice"), student_notebook(a1, "bob")
    numbers = ParameterSource(a1).draw("alice")
    text = "\n".join(c.source for c in alice.cells)
    assert f"rewards_q1 = {numbers['rewards_q1']!r}" in text and f"gamma_q3 = {numbers['gamma_q3']!r}" in text
    assert f"`elite_states = {numbers['q7_states']!r}`" in text and numbers["q7_policy_text"] in text
    assert f"$\\gamma = {numbers['robot_gamma']!r}$" in text
    changed = [i for i, (a, b) in enumerate(zip(alice.cells, bob.cells, strict=True)) if a.source != b.source]
    assert [alice.cells[i].cell_type for i in changed].count("code") == 3  # the locked data cells of 1b, 3b and 5

"""assignment.toml: loaded into frozen dataclasses, every mistake a ConfigError that says what to fix."""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
from pathlib import Path

import pytest
from conftest import REPO, build_course

from grader.core.errors import ConfigError, UsageError
from grader.course.config import COURSE_ENV_VAR, Assignment, Course, Limits, find_course, load_assignment


def toml_path(course: Path) -> Path:
    return course / "assignments" / "demo" / "assignment.toml"


def load(course: Path) -> Assignment:
    return load_assignment(course / "assignments" / "demo", course / "reference_solutions" / "demo")


def edit(course: Path, old: str, new: str) -> None:
    path = toml_path(course)
    text = path.read_text()
    assert text.count(old) >= 1, f"{old!r} not in assignment.toml"
    path.write_text(text.replace(old, new, 1))


def config_error(course: Path) -> str:
    with pytest.raises(ConfigError) as info:
        load(course)
    assert info.value.exit_code == 3
    message = info.value.message
    assert str(toml_path(course)) in message, "the message names the file"
    return message


# --------------------------------------------------------------------- a valid assignment


def test_the_demo_assignment_loads(course_dir: Path) -> None:
    a = load(course_dir)
    assert (a.name, a.title, a.version, a.seed) == ("demo", "Demo assignment", "1", 42)
    assert a.limits == Limits(cell_timeout_s=10.0, submission_timeout_s=120.0, check_timeout_s=10.0, memory_mb=512)
    assert type(a.limits.memory_mb) is int and type(a.limits.cell_timeout_s) is float
    assert [q.id for q in a.questions] == ["q1", "q2"]
    assert [(c.name, c.question, c.points, c.visibility, c.function) for c in a.checks] == [
        ("add_small", "q1", 1.0, "visible", "check_add_small"),
        ("add_random", "q1", 2.0, "hidden", "check_add_random"),
        ("answer", "q2", 1.0, "visible", "check_answer"),
    ]
    assert a.max_score == 4.0
    assert a.preload == ("numpy",)
    private = (course_dir / "reference_solutions" / "demo").resolve()
    assert a.hidden_checks_file == private / "hidden_checks.py"
    assert a.reference_file == private / "reference.py"
    assert a.solution_notebook == private / "demo_solution.ipynb"
    assert a.template_notebook == (course_dir / "assignments" / "demo").resolve() / "demo.ipynb"
    assert [c.name for c in a.questions_with_checks()[0][1]] == ["add_small", "add_random"]


def test_assignments_are_frozen(demo: Assignment) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        demo.seed = 1  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        demo.checks[0].points = 100  # type: ignore[misc]


def test_unknown_check_name_is_a_usage_error(demo: Assignment) -> None:
    with pytest.raises(UsageError, match="no check named 'nope'"):
        demo.check("nope")
    assert demo.check("answer").points == 1.0


def test_optional_keys_and_defaults(course_dir: Path) -> None:
    edit(course_dir, 'visibility = "visible"\nfunction = "check_answer"',
         'function = "check_answer"\ntimeout_s = 3\ndescription = "the answer"\nafter = ["add_small"]')
    edit(course_dir, 'version = "1"\n', "version = 3\n")
    answer = load(course_dir).check("answer")
    assert answer.visibility == "visible"
    assert answer.timeout_s == 3.0 and answer.description == "the answer" and answer.after == ("add_small",)
    assert load(course_dir).version == "3"


def test_data_files_inside_the_folder(course_dir: Path) -> None:
    data = course_dir / "assignments" / "demo" / "data"
    data.mkdir()
    (data / "rewards.csv").write_text("1,2\n")
    edit(course_dir, "[limits]", '[files]\ndata = ["data/rewards.csv"]\n\n[limits]')
    assert load(course_dir).data_files == ("data/rewards.csv",)


def test_a_check_without_hidden_files(course_dir: Path) -> None:
    (course_dir / "reference_solutions" / "demo" / "hidden_checks.py").unlink()
    (course_dir / "reference_solutions" / "demo" / "reference.py").unlink()
    a = load(course_dir)
    assert a.hidden_checks_file is None and a.reference_file is None


# --------------------------------------------------------------------- mistakes


MISTAKES = {
    # name: (old, new, words the message must contain)
    "missing title": ('title = "Demo assignment"\n', "", ["missing required key 'title'"]),
    "missing seed": ("seed = 42\n", "", ["missing required key 'seed'"]),
    "seed not an int": ("seed = 42\n", 'seed = "42"\n', ["'seed' must be an integer", "'42'"]),
    "seed is a bool": ("seed = 42\n", "seed = true\n", ["'seed' must be an integer"]),
    "title not a string": ('title = "Demo assignment"', "title = 5", ["'title' must be a string"]),
    "version is a table": ('version = "1"', "version = {a = 1}", ["'version' must be a string"]),
    "wrong name": ('title = "Demo', 'name = "other"\ntitle = "Demo', ["name must match the folder", "'other'"]),
    "unknown limit key": ("memory_mb = 512", "memory_mb = 512\ncpu_seconds = 5",
                          ["unknown limits ['cpu_seconds']", "cpu_time_s"]),
    "negative limit": ("memory_mb = 512", "memory_mb = -1", ["limits.memory_mb must be a positive number"]),
    "zero limit": ("cell_timeout_s = 10", "cell_timeout_s = 0", ["limits.cell_timeout_s must be a positive"]),
    "bool limit": ("memory_mb = 512", "memory_mb = true", ["limits.memory_mb must be a positive number"]),
    "string limit": ("memory_mb = 512", 'memory_mb = "512"', ["limits.memory_mb must be a positive number"]),
    "nan limit": ("check_timeout_s = 10", "check_timeout_s = nan", ["limits.check_timeout_s"]),
    "infinite limit": ("memory_mb = 512", "memory_mb = inf", ["limits.memory_mb must be a finite number"]),
    "fractional int limit": ("memory_mb = 512", "memory_mb = 0.5", ["limits.memory_mb must be a whole number"]),
    "wall cap under the CPU time": ("memory_mb = 512", "memory_mb = 512\nwall_cap_factor = 0.5",
                                    ["limits.wall_cap_factor must be at least 1", "0.5"]),
    "limits not a table": ("[limits]\ncell_timeout_s = 10\nsubmission_timeout_s = 120\ncheck_timeout_s = 10\n"
                           "memory_mb = 512\n", "limits = 5\n", ["[limits] must be a table"]),
    "negative points": ("points = 2", "points = -2", ["checks[1] (add_random)", "points must be >= 0"]),
    "nan points": ("points = 2", "points = nan", ["checks[1] (add_random)", "points must be a finite number"]),
    "infinite points": ("points = 2", "points = inf", ["points must be a finite number"]),
    "string points": ("points = 2", 'points = "2"', ["'points' must be a number"]),
    "missing points": ("points = 2\n", "", ["missing required key 'points'"]),
    "unknown question": ('question = "q2"', 'question = "q3"',
                         ["checks[2] (answer)", "question 'q3' is not declared in [[questions]]"]),
    "question typo": ('question = "q2"', 'question = "Q2"', ["did you mean 'q2'?"]),
    "duplicate check names": ('name = "answer"', 'name = "add_small"', ["duplicate check names: add_small"]),
    "duplicate question ids": ('id = "q2"', 'id = "q1"', ["duplicate question ids: q1"]),
    "question without title": ('title = "Add"\n', "", ["questions[0]", "missing required key 'title'"]),
    "bad visibility": ('visibility = "hidden"', 'visibility = "secret"',
                       ["checks[1] (add_random)", "visibility must be one of", "'secret'"]),
    "misspelt visibility key": ('visibility = "hidden"', 'visiblity = "hidden"',
                                ["unknown key(s) 'visiblity'", "did you mean 'visibility'?"]),
    "misspelt question key": ('title = "Answer"', 'titel = "Answer"', ["questions[1]", "unknown key(s) 'titel'"]),
    "bad check name": ('name = "answer"', 'name = "the answer"', ["check name 'the answer' must be an identifier"]),
    "reserved check name": ('name = "answer"', 'name = "base"', ["'base' is reserved"]),
    "reserved notebook name": ('name = "answer"', 'name = "notebook"', ["'notebook' is reserved"]),
    "function not a string": ('function = "check_answer"', "function = 3", ["function must be the name"]),
    "bad timeout": ('function = "check_answer"', 'function = "check_answer"\ntimeout_s = -1',
                    ["timeout_s must be a positive number"]),
    "string timeout": ('function = "check_answer"', 'function = "check_answer"\ntimeout_s = "5"',
                       ["timeout_s must be a positive number"]),
    "after unknown check": ('function = "check_answer"', 'function = "check_answer"\nafter = ["nope"]',
                            ["runs after unknown check 'nope'"]),
    "after as a string": ('function = "check_answer"', 'function = "check_answer"\nafter = "add_small"',
                          ["after must be a list of strings"]),
    "description not a string": ('function = "check_answer"', 'function = "check_answer"\ndescription = 5',
                                 ["description must be a string"]),
    "checks not tables": None,
    "preload as a string": ('preload = ["numpy"]', 'preload = "numpy"', ["preload must be a list of strings"]),
    "data escaping with ..": ("[limits]", '[files]\ndata = ["../../reference_solutions/demo/reference.py"]\n[limits]',
                              ["data file '../../reference_solutions/demo/reference.py' must be an existing file "
                               "inside"]),
    "absolute data file": ("[limits]", '[files]\ndata = ["/etc/passwd"]\n[limits]', ["data file '/etc/passwd'"]),
    "missing data file": ("[limits]", '[files]\ndata = ["nope.csv"]\n[limits]', ["data file 'nope.csv'"]),
    "data as a string": ("[limits]", '[files]\ndata = "rewards.csv"\n[limits]', ["files.data must be a list"]),
    "unknown files key": ("[limits]", '[files]\nhiden_checks = "h.py"\n[limits]',
                          ["unknown key(s) 'hiden_checks'", "did you mean 'hidden_checks'?"]),
    "missing public checks module": ("[limits]", '[files]\npublic_checks = "nope.py"\n[limits]',
                                     ["public checks module", "nope.py", "is missing"]),
    "no checks": None,
    "not toml": None,
}


def _apply(course: Path, name: str) -> None:
    if name == "no checks":
        text = toml_path(course).read_text()
        toml_path(course).write_text(text[:text.index("[[checks]]")])
    elif name == "checks not tables":
        text = toml_path(course).read_text()
        toml_path(course).write_text("checks = 5\n" + text[:text.index("[[checks]]")])
    elif name == "not toml":
        toml_path(course).write_text("title = \n[[[")
    else:
        old, new, _ = MISTAKES[name]
        edit(course, old, new)


@pytest.mark.parametrize("name", list(MISTAKES))
def test_mistakes_are_config_errors_with_useful_messages(course_dir: Path, name: str) -> None:
    _apply(course_dir, name)
    message = config_error(course_dir)
    words = {"no checks": ["at least one [[checks]] entry"], "not toml": ["cannot read"],
             "checks not tables": ["'checks' must be written as [[checks]]"]}.get(name) \
        or MISTAKES[name][2]  # type: ignore[index]
    for w in words:
        assert w in message, (w, message)


def test_missing_public_checks_module(course_dir: Path) -> None:
    (course_dir / "assignments" / "demo" / "checks.py").unlink()
    message = config_error(course_dir)
    assert "public checks module" in message and "checks.py" in message


def test_a_data_symlink_to_the_private_folder_is_refused(course_dir: Path) -> None:
    """A link inside the public folder must not carry hidden material into the sandbox."""
    link = course_dir / "assignments" / "demo" / "data.py"
    link.symlink_to(course_dir / "reference_solutions" / "demo" / "reference.py")
    edit(course_dir, "[limits]", '[files]\ndata = ["data.py"]\n[limits]')
    assert "data file 'data.py' must be an existing file inside" in config_error(course_dir)


def test_a_data_symlink_inside_the_folder_is_fine(course_dir: Path) -> None:
    public = course_dir / "assignments" / "demo"
    (public / "real.csv").write_text("1\n")
    (public / "alias.csv").symlink_to(public / "real.csv")
    edit(course_dir, "[limits]", '[files]\ndata = ["alias.csv"]\n[limits]')
    assert load(course_dir).data_files == ("alias.csv",)


def test_unreadable_toml(course_dir: Path) -> None:
    toml_path(course_dir).write_bytes(b"title = '\xff\xfe'\n")
    assert "cannot read" in config_error(course_dir)


# --------------------------------------------------------------------- the course


def test_course_lists_only_folders_with_a_config(course_dir: Path) -> None:
    (course_dir / "assignments" / "notes").mkdir()
    (course_dir / "assignments" / "README.md").write_text("x")
    assert Course(course_dir).assignment_names() == ["demo"]
    assert Course(course_dir / "nowhere").assignment_names() == []


def test_unknown_assignment_suggests_the_closest(course_dir: Path) -> None:
    with pytest.raises(UsageError) as info:
        Course(course_dir).load("dmeo")
    assert info.value.exit_code == 2
    assert "unknown assignment 'dmeo'; did you mean 'demo'?" in info.value.message
    assert "has: demo" in info.value.message


def test_unknown_assignment_without_a_close_match(course_dir: Path) -> None:
    with pytest.raises(UsageError) as info:
        Course(course_dir).load("zzzzzz")
    assert "did you mean" not in info.value.message
    assert "has: demo" in info.value.message


def test_a_course_without_assignments_says_none(tmp_path: Path) -> None:
    (tmp_path / "assignments").mkdir()
    with pytest.raises(UsageError, match="has: none"):
        Course(tmp_path).load("demo")


def test_a_broken_assignment_is_a_config_error_through_the_course(course_dir: Path) -> None:
    edit(course_dir, "seed = 42\n", "")
    with pytest.raises(ConfigError):
        Course(course_dir).load("demo")


@pytest.fixture
def two_courses(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Path, Path, Path]:
    first = build_course(tmp_path / "first")
    second = build_course(tmp_path / "second")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.delenv(COURSE_ENV_VAR, raising=False)
    monkeypatch.chdir(elsewhere)
    return first, second, elsewhere


def test_find_course_explicit_wins(two_courses: tuple[Path, Path, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    first, second, _ = two_courses
    monkeypatch.setenv(COURSE_ENV_VAR, str(second))
    monkeypatch.chdir(second)
    assert find_course(first).root == first.resolve()
    assert find_course(str(first)).root == first.resolve()


def test_find_course_env_var_next(two_courses: tuple[Path, Path, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    first, second, _ = two_courses
    monkeypatch.setenv(COURSE_ENV_VAR, str(second))
    monkeypatch.chdir(first)
    assert find_course().root == second.resolve()


def test_find_course_current_directory_next(two_courses: tuple[Path, Path, Path],
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    first, _, _ = two_courses
    monkeypatch.chdir(first)
    assert find_course().root == first.resolve()
    monkeypatch.chdir(first / "assignments" / "..")
    assert find_course().root == first.resolve()


def test_find_course_falls_back_to_the_bundled_course(two_courses: tuple[Path, Path, Path]) -> None:
    course = find_course()
    assert course.root == REPO.resolve()
    assert "a1_math" in course.assignment_names()


def test_find_course_explicit_path_must_be_a_course(two_courses: tuple[Path, Path, Path],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    first, _, elsewhere = two_courses
    monkeypatch.setenv(COURSE_ENV_VAR, str(first))
    with pytest.raises(UsageError) as info:
        find_course(elsewhere)
    assert info.value.exit_code == 2
    assert "--course points at" in info.value.message and str(elsewhere) in info.value.message
    assert "no assignments/ folder" in info.value.message


def test_find_course_env_var_must_be_a_course(two_courses: tuple[Path, Path, Path],
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    first, _, elsewhere = two_courses
    monkeypatch.setenv(COURSE_ENV_VAR, str(elsewhere / "missing"))
    monkeypatch.chdir(first)  # a valid current directory does not hide a wrong variable
    with pytest.raises(UsageError) as info:
        find_course()
    assert f"${COURSE_ENV_VAR} points at" in info.value.message


def test_an_empty_env_var_is_ignored(two_courses: tuple[Path, Path, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    first, _, _ = two_courses
    monkeypatch.setenv(COURSE_ENV_VAR, "")
    monkeypatch.chdir(first)
    assert find_course().root == first.resolve()


def test_the_bundled_course_loads() -> None:
    course = Course(REPO)
    for name in course.assignment_names():
        a = course.load(name)
        assert a.max_score > 0 and a.checks


def test_message_lists_known_limits(course_dir: Path) -> None:
    edit(course_dir, "memory_mb = 512", "memory = 512")
    message = config_error(course_dir)
    known = re.search(r"known: (\[.*\])", message)
    assert known is not None
    for field in dataclasses.fields(Limits):
        assert field.name in known.group(1)


def test_copied_course_loads_from_its_new_place(course_dir: Path, tmp_path: Path) -> None:
    moved = tmp_path / "moved"
    shutil.copytree(course_dir, moved, symlinks=True)
    a = load(moved)
    assert a.public_dir == (moved / "assignments" / "demo").resolve()
    assert os.path.commonpath([a.private_dir, moved.resolve()]) == str(moved.resolve())


def test_assignment_suggestion_ignores_case(course_dir: Path) -> None:
    with pytest.raises(UsageError, match="did you mean 'demo'"):
        Course(course_dir).load("DEMO")


def test_course_title_comes_from_course_toml(course_dir: Path) -> None:
    course = Course(course_dir)
    assert course.title == course_dir.name  # no course.toml: the folder's name
    (course_dir / "course.toml").write_text('[course]\ntitle = "  RL 101: Reinforcement learning  "\n')
    assert course.title == "RL 101: Reinforcement learning"


@pytest.mark.parametrize(("text", "message"), [
    ("[course]\ntitle = 3\n", "title must be a non-empty string"),
    ('[course]\ntitel = "RL"\n', "unknown key(s) titel (known: title)"),
    ('[courses]\ntitle = "RL"\n', "unknown table(s) courses"),
    ("[course\n", "course.toml"),
])
def test_a_bad_course_toml_says_what_is_wrong(course_dir: Path, text: str, message: str) -> None:
    (course_dir / "course.toml").write_text(text)
    with pytest.raises(ConfigError) as info:
        Course(course_dir).settings()
    assert message in info.value.message and "course.toml" in info.value.message


def test_every_table_is_validated_when_the_assignment_loads(demo):
    """One schema: a misspelt table or key, or a bad value in any table, is refused with the file and key."""
    from conftest import reconfigured

    with pytest.raises(ConfigError, match=r"toml: unknown table\(s\) or key\(s\) 'lat'; did you mean 'late'\?"):
        reconfigured(demo, lat={"deadline": "2025-03-07T23:59:00+00:00"})
    with pytest.raises(ConfigError, match=r"\[late\]: unknown key\(s\) penalty \(did you mean 'penalty_per_day'\?\)"):
        reconfigured(demo, late={"deadline": "2025-03-07T23:59:00+00:00", "penalty": 0.1})
    with pytest.raises(ConfigError, match=r"\[similarity\]: unknown key\(s\) 'window'"):
        reconfigured(demo, similarity={"window": 3})
    with pytest.raises(ConfigError, match=r"\[similarity\] k must be >= 1"):
        reconfigured(demo, similarity={"k": 0})
    with pytest.raises(ConfigError, match=r"\[canvas\] points_possible must be a positive number"):
        reconfigured(demo, canvas={"points_possible": 0})
    with pytest.raises(ConfigError, match=r"\[gradescope\] hidden_visibility 'secret' is not a Gradescope visibility"):
        reconfigured(demo, gradescope={"hidden_visibility": "secret"})
    loaded = reconfigured(demo, similarity={"k": 12}, canvas={"assignment_id": "A7", "points_possible": 10})
    assert loaded.similarity.as_kwargs() == {"k": 12}
    assert (loaded.exports.canvas_assignment_id, loaded.exports.canvas_points_possible) == ("A7", 10.0)


def test_nothing_reads_the_toml_after_loading():
    """The parsed TOML is not kept: every table reaches the rest of the grader as a validated field."""
    from dataclasses import fields

    from grader.course.config import Assignment

    assert "raw" not in {f.name for f in fields(Assignment)}


@pytest.mark.parametrize("tables", [
    {"canvas": {"points_possible": 10**400}},
    {"late": {"deadline": "2025-03-07T23:59:00+00:00", "penalty_per_day": 10**400}},
])
def test_an_integer_too_large_for_a_float_is_a_clear_refusal(demo, tables):
    """TOML allows integers of any size; math.isfinite raised OverflowError on them (a traceback, not a message)."""
    from conftest import reconfigured

    with pytest.raises(ConfigError, match="must be a"):
        reconfigured(demo, **tables)


def test_a_check_timeout_too_large_for_a_float_is_a_clear_refusal(demo):
    path = demo.public_dir / "assignment.toml"
    path.write_text(path.read_text().replace('function = "check_answer"',
                                             f'function = "check_answer"\ntimeout_s = {10**400}', 1))
    with pytest.raises(ConfigError, match="timeout_s must be a positive number"):
        load_assignment(demo.public_dir, demo.private_dir)

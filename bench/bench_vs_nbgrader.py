"""Per-submission grading time of rlgrade against nbgrader's own ``autograde``, same notebook, same scores.

One nbgrader-format assignment (``source/ps1/ps1.ipynb``: an answer cell with
solution markers, a marker-less answer cell, a manually graded essay, and three
"Autograder tests" cells worth 2, 3 and 4 points: a plain assert, one with
hidden tests and one that outputs partial credit) is graded by both systems:

- nbgrader: a real nbgrader course in a temp dir. ``nbgrader generate_assignment
  ps1`` writes the student version; N deterministic submissions (right,
  partly right, wrong, blank, crashing, writing to stderr, some with an edited
  test cell) are built from it under ``submitted/<student>/ps1/ps1.ipynb`` and
  graded by one ``nbgrader autograde ps1`` process (one fresh Jupyter kernel per
  submission). Its scores are read from its gradebook.
- rlgrade: ``import_nbgrader`` turns the same source notebook into an rlgrade
  assignment, and ``rlgrade grade ps1 <folder> --out ... --course ...`` grades
  byte-identical copies of the same N submissions in a subprocess (so both
  times include process start). Also timed: warm in-process grading with
  ``AssignmentGrader.grade_file`` (sandbox host started once).

Per submission = the command's wall time / N. The two systems alternate over
``--rounds`` (the order flips each round), each round on fresh output folders,
so machine noise hits both alike; medians are printed with the ratio
rlgrade / nbgrader (goal: at most 0.05). Every round the per-cell scores of
both must be identical for every student, or a mismatch table is printed and
the script exits 1. The start-up cost of each command is printed too
(nbgrader: ``autograde`` with no submissions; rlgrade: ``rlgrade list``).

nbgrader is installed with pip into its own virtual environment
(``~/.cache/rlgrade-bench/nbgrader-venv``, or ``--venv``), created on first
use and reused after; it never touches rlgrade's venv.

Run: ``.venv/bin/python bench/bench_vs_nbgrader.py [--n 20] [--rounds 2] [--workers 1] [--keep]``
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from grader.authoring.nbgrader_import import import_nbgrader
from grader.course.config import Course
from grader.engine.grading import AssignmentGrader

NBGRADER_VERSION = "0.9.6"
DEFAULT_VENV = Path.home() / ".cache" / "rlgrade-bench" / "nbgrader-venv"
ASSIGNMENT = "ps1"
COMMAND_TIMEOUT_S = 3600
GOAL_RATIO = 0.05
"""Issue 15's goal: a batch at most a twentieth of nbgrader's time on this bench (it was 0.25 before)."""

# --------------------------------------------------------------------- the nbgrader source notebook
# Inlined from tests/authoring/test_nbgrader_compat.py (the bench must not import the tests).


def nbg(grade_id: str, *, grade: bool = False, solution: bool = False, locked: bool = False,
        points: float | None = None) -> dict:
    """nbgrader cell metadata, schema version 3."""
    meta = {"grade": grade, "grade_id": grade_id, "locked": locked, "schema_version": 3, "solution": solution}
    if points is not None:
        meta["points"] = points
    return {"nbgrader": meta}


SQUARES = '''\
def squares(n):
    """The squares 1, 4, ..., n**2."""
    ### BEGIN SOLUTION
    return [i * i for i in range(1, n + 1)]
    ### END SOLUTION
'''

TEST_VISIBLE = "assert squares(3) == [1, 4, 9]"

TEST_HIDDEN = '''\
assert squares(1) == [1]
### BEGIN HIDDEN TESTS
assert squares(0) == []
assert squares(5) == [1, 4, 9, 16, 25]
### END HIDDEN TESTS
'''

TEST_PARTIAL = '''\
# One point per case that passes (nbgrader reads the last value as the score).
score = 0
for n, expected in [(1, [1]), (2, [1, 4]), (4, [1, 4, 9, 16]), (0, [])]:
    try:
        score += squares(n) == expected
    except Exception:
        pass
float(score)
'''

AUTOGRADED = {"test_visible": 2, "test_hidden": 3, "test_partial": 4}
"""grade_id -> points of the "Autograder tests" cells (the essay is graded by hand in nbgrader)."""


def nbgrader_source() -> nbformat.NotebookNode:
    """The instructor's nbgrader notebook."""
    nb = new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [
        new_markdown_cell("# Squares\n\nWrite `squares(n)`.", id="intro", metadata=nbg("intro", locked=True)),
        new_code_cell("N_MAX = 10", id="data", metadata=nbg("data", locked=True)),
        new_code_cell(SQUARES, id="answer", metadata=nbg("squares", solution=True)),
        new_code_cell(TEST_VISIBLE, id="t1", metadata=nbg("test_visible", grade=True, points=2)),
        new_code_cell(TEST_HIDDEN, id="t2", metadata=nbg("test_hidden", grade=True, points=3)),
        new_markdown_cell("## Partial credit", id="md2"),
        new_code_cell(TEST_PARTIAL, id="t3", metadata=nbg("test_partial", grade=True, points=4)),
        new_code_cell("sum_of_squares = sum(squares(3))", id="bare", metadata=nbg("bare_answer", solution=True)),
        new_markdown_cell("Explain your code.", id="essay", metadata=nbg("essay", grade=True, solution=True,
                                                                          points=1)),
    ]
    return nb


# --------------------------------------------------------------------- the submissions

STUB = "# YOUR CODE HERE\n    raise NotImplementedError()"

KINDS: list[tuple[str, str | None, bool]] = [
    # (kind, body of squares or None for the untouched template, whether the student edited test cell t1)
    ("right", "return [i * i for i in range(1, n + 1)]", False),
    ("blank", None, False),
    ("off_by_one", "return [i * i for i in range(n)]", False),
    ("no_empty", "return [i * i for i in range(1, n + 1)] or [0]", False),
    ("hard_coded", "return [1, 4, 9]", True),
    ("up_to_3", "return [i * i for i in range(1, min(n, 3) + 1)]", False),
    ("noisy", "import sys\n    print('computing', file=sys.stderr)\n    return [i * i for i in range(1, n + 1)]",
     False),
    ("chatty", "print('computing', n)\n    return [i * i for i in range(1, n + 1)]", True),
    ("raises", "raise ValueError('not finished')", False),
    ("syntax_error", "return [i * i for i in range(1, n + 1)", False),
    ("generator", "return (i * i for i in range(1, n + 1))", False),
]


def make_submission(release_nb: Path, index: int) -> tuple[str, str]:
    """Student ``index``'s notebook (JSON text), deterministic; returns (student id, text)."""
    kind, body, edits_test = KINDS[index % len(KINDS)]
    student = f"s{index + 1:02d}_{kind}"
    nb = nbformat.read(str(release_nb), as_version=4)
    by_grade_id = {(c.metadata.get("nbgrader") or {}).get("grade_id"): c for c in nb.cells}
    if body is not None:
        answer = by_grade_id["squares"]
        if STUB not in answer.source:
            raise SystemExit(f"the released answer cell has no stub {STUB!r}:\n{answer.source}")
        answer.source = answer.source.replace(STUB, body)
        by_grade_id["bare_answer"].source = "sum_of_squares = 14"
        by_grade_id["essay"].source = f"Student {index + 1} explains."
    if edits_test:
        by_grade_id["test_visible"].source = "pass  # the student 'fixed' the test"
    nb.metadata["bench_student"] = index  # a distinct file per student
    return student, nbformat.writes(nb)


# --------------------------------------------------------------------- nbgrader's environment


def _run(cmd: list[str], *, cwd: Path | None = None, env: dict[str, str] | None = None,
         what: str = "") -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S,
                          check=False)
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-30:])
        raise SystemExit(f"{what or cmd[0]} failed (exit {proc.returncode}): {' '.join(cmd)}\n{tail}")
    return proc


def _nbgrader_version(venv: Path) -> str | None:
    python = venv / "bin" / "python"
    if not python.exists() or not (venv / "bin" / "nbgrader").exists():
        return None
    proc = subprocess.run([str(python), "-c", "import nbgrader; print(nbgrader.__version__)"], capture_output=True,
                          text=True, timeout=120, check=False)
    return proc.stdout.strip() if proc.returncode == 0 else None


def ensure_nbgrader(venv: Path, version: str) -> str:
    """nbgrader ``version`` in its own venv (created or completed as needed); returns the version found."""
    found = _nbgrader_version(venv)
    if found == version:
        return found
    if found is not None:
        print(f"{venv} has nbgrader {found}, not {version}: installing {version} into it", flush=True)
    if not (venv / "bin" / "python").exists():
        print(f"creating the nbgrader venv {venv} ...", flush=True)
        venv.parent.mkdir(parents=True, exist_ok=True)
        proc = subprocess.run([sys.executable, "-m", "venv", str(venv)], capture_output=True, text=True,
                              timeout=600, check=False)
        if proc.returncode != 0:
            raise SystemExit(f"could not create a virtual environment at {venv} with `{sys.executable} -m venv`:\n"
                             f"{proc.stderr.strip()}\nPass --venv PATH to use another folder.")
    print(f"installing nbgrader=={version} with pip into {venv} (once; a few minutes) ...", flush=True)
    started = time.perf_counter()
    proc = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "--disable-pip-version-check",
                           f"nbgrader=={version}"], capture_output=True, text=True, timeout=1800, check=False)
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-25:])
        raise SystemExit(
            f"pip could not install nbgrader=={version} into {venv} (exit {proc.returncode}). Last lines:\n{tail}\n\n"
            "What to try: check that PyPI is reachable (pip's proxy and index settings), pick another release "
            "with --nbgrader-version, or point --venv at a venv that already has nbgrader installed and "
            "--nbgrader-version at its version (it is then used as is, without pip).")
    found = _nbgrader_version(venv)
    if found is None:
        raise SystemExit(f"pip reported success but `import nbgrader` fails in {venv}; delete the folder and rerun")
    print(f"  installed nbgrader {found} in {time.perf_counter() - started:.0f} s", flush=True)
    return found


def nbgrader_env(venv: Path, tmp: Path) -> dict[str, str]:
    """The environment nbgrader runs in: its venv first on PATH, Jupyter's dirs private to the bench."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    env.pop("VIRTUAL_ENV", None)
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    # The user's Jupyter config or kernelspecs must not change what nbgrader runs.
    for var, sub in (("JUPYTER_CONFIG_DIR", "config"), ("JUPYTER_DATA_DIR", "data"), ("JUPYTER_RUNTIME_DIR", "rt"),
                     ("IPYTHONDIR", "ipython")):
        (tmp / "jupyter" / sub).mkdir(parents=True, exist_ok=True)
        env[var] = str(tmp / "jupyter" / sub)
    env["JUPYTER_PLATFORM_DIRS"] = "1"
    env["PYDEVD_DISABLE_FILE_VALIDATION"] = "1"
    return env


READ_GRADEBOOK = r'''
import json, sys
from nbgrader.api import Gradebook
scores = {}
with Gradebook("sqlite:///" + sys.argv[1]) as gb:
    for sub in gb.assignment_submissions(sys.argv[2]):
        cells = {}
        for nb in sub.notebooks:
            for g in nb.grades:
                cells[g.name] = {"auto": g.auto_score, "score": g.score, "max": g.max_score,
                                 "type": g.cell_type, "needs_manual": g.needs_manual_grade}
        scores[sub.student.id] = cells
print(json.dumps(scores))
'''


# --------------------------------------------------------------------- building both courses


def build_nbgrader_course(root: Path, venv: Path, env: dict[str, str], n: int) -> tuple[Path, list[str]]:
    """An nbgrader course with ps1 generated and N submissions; returns the source notebook and the students."""
    root.mkdir(parents=True)
    (root / "nbgrader_config.py").write_text(
        "c = get_config()\n"
        "c.CourseDirectory.course_id = 'rlgrade_bench'\n"
        f"c.CourseDirectory.root = {str(root)!r}\n"
        f"c.CourseDirectory.db_url = {'sqlite:///' + str(root / 'gradebook.db')!r}\n"
        "c.Execute.timeout = 60\n")
    source = root / "source" / ASSIGNMENT / f"{ASSIGNMENT}.ipynb"
    source.parent.mkdir(parents=True)
    nbformat.write(nbgrader_source(), str(source))
    nbgrader = str(venv / "bin" / "nbgrader")
    _run([nbgrader, "generate_assignment", ASSIGNMENT, "--force"], cwd=root, env=env,
         what="nbgrader generate_assignment")
    release = root / "release" / ASSIGNMENT / f"{ASSIGNMENT}.ipynb"
    if not release.exists():
        raise SystemExit(f"nbgrader generate_assignment wrote no {release}")
    students = []
    for i in range(n):
        student, text = make_submission(release, i)
        path = root / "submitted" / student / ASSIGNMENT / f"{ASSIGNMENT}.ipynb"
        path.parent.mkdir(parents=True)
        path.write_text(text, encoding="utf-8")
        students.append(student)
    roster = root / "students.csv"
    with roster.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["id", "first_name", "last_name", "email"])
        writer.writerows([s, s, "Bench", f"{s}@example.org"] for s in students)
    _run([nbgrader, "db", "student", "import", str(roster)], cwd=root, env=env, what="nbgrader db student import")
    return source, students


def build_rlgrade_course(source: Path, nbg_root: Path, students: list[str], root: Path) -> Path:
    """The same source imported into an rlgrade course, and the same submissions as one flat folder."""
    result = import_nbgrader(source, ASSIGNMENT, root / "course")
    if set(result.checks) != set(AUTOGRADED):
        raise SystemExit(f"import_nbgrader made checks {result.checks}, expected {sorted(AUTOGRADED)}")
    subs = root / "submissions"
    subs.mkdir(parents=True)
    for student in students:
        # rlgrade's plain layout takes the student id from the file name.
        shutil.copyfile(nbg_root / "submitted" / student / ASSIGNMENT / f"{ASSIGNMENT}.ipynb",
                        subs / f"{student}.ipynb")
    return subs


# --------------------------------------------------------------------- timed runs


def time_nbgrader(template: Path, work: Path, venv: Path, env: dict[str, str]) -> tuple[float, dict]:
    """One ``nbgrader autograde ps1`` over every submission, in a fresh copy of the course."""
    course = work
    shutil.copytree(template, course)
    config = course / "nbgrader_config.py"
    config.write_text(config.read_text().replace(str(template), str(course)))
    cmd = [str(venv / "bin" / "nbgrader"), "autograde", ASSIGNMENT]
    started = time.perf_counter()
    _run(cmd, cwd=course, env=env, what="nbgrader autograde")
    wall = time.perf_counter() - started
    proc = _run([str(venv / "bin" / "python"), "-c", READ_GRADEBOOK, str(course / "gradebook.db"), ASSIGNMENT],
                env=env, what="reading nbgrader's gradebook")
    return wall, json.loads(proc.stdout)


def nbgrader_startup(template: Path, work: Path, venv: Path, env: dict[str, str]) -> float:
    """``nbgrader autograde ps1`` with no submissions: app start and config, up to "no notebooks matched"."""
    shutil.copytree(template, work, ignore=shutil.ignore_patterns("submitted"))
    config = work / "nbgrader_config.py"
    config.write_text(config.read_text().replace(str(template), str(work)))
    (work / "submitted").mkdir()
    started = time.perf_counter()
    proc = subprocess.run([str(venv / "bin" / "nbgrader"), "autograde", ASSIGNMENT], cwd=work, env=env,
                          capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S, check=False)
    wall = time.perf_counter() - started
    # nbgrader exits 1 with "No notebooks were matched" here, after parsing config and finding the course.
    if proc.returncode != 0 and "No notebooks were matched" not in proc.stdout + proc.stderr:
        raise SystemExit(f"nbgrader autograde (start-up run) failed (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
    return wall


def rlgrade_command(*args: str) -> list[str]:
    exe = Path(sys.executable).with_name("rlgrade")
    return [str(exe), *args] if exe.exists() else [sys.executable, "-m", "grader", *args]


def time_rlgrade(course: Path, subs: Path, out: Path, workers: int, weak: bool) -> tuple[float, dict]:
    """One ``rlgrade grade ps1 SUBS --out OUT`` subprocess; returns wall time and per-check scores."""
    cmd = rlgrade_command("grade", ASSIGNMENT, str(subs), "--out", str(out), "--course", str(course),
                          "--workers", str(workers), "--lms", "plain")
    if weak:
        cmd.append("--allow-weak-sandbox")
    started = time.perf_counter()
    _run(cmd, what="rlgrade grade")
    wall = time.perf_counter() - started
    scores = {}
    for path in sorted((out / "results").glob("*.json")):
        data = json.loads(path.read_text())
        scores[data["student"]] = {t["name"]: t["score"] for t in data["tests"]}
    return wall, scores


def time_in_process(grader: AssignmentGrader, subs: Path, students: list[str]) -> tuple[float, dict]:
    """Every submission through one warm AssignmentGrader; returns total seconds and per-check scores."""
    scores = {}
    started = time.perf_counter()
    for student in students:
        result = grader.grade_file(subs / f"{student}.ipynb", student)
        scores[student] = {t.name: t.score for t in result.tests}
    return time.perf_counter() - started, scores


# --------------------------------------------------------------------- comparing scores


def nbgrader_auto_scores(gradebook: dict) -> dict[str, dict[str, float]]:
    """Per student, the auto score of each autograded test cell (manual cells left out)."""
    return {student: {name: float(cell["auto"]) if cell["auto"] is not None else float("nan")
                      for name, cell in cells.items() if name in AUTOGRADED}
            for student, cells in gradebook.items()}


def mismatches(students: list[str], nbg: dict, rlg: dict, label: str) -> list[str]:
    """One line per (student, cell) whose scores differ, or whose student one side did not grade."""
    width = max(len(s) for s in students) + 1
    rows = []
    for student in students:
        a, b = nbg.get(student), rlg.get(student)
        if a is None or b is None:
            rows.append(f"  {student:<{width}} missing in {'nbgrader' if a is None else label}'s scores")
            continue
        for cell in AUTOGRADED:
            if a.get(cell) != b.get(cell):
                rows.append(f"  {student:<{width}} {cell:<13} nbgrader {a.get(cell)!s:>5}   {label} {b.get(cell)!s:>5}")
    return rows


def score_table(students: list[str], nbg: dict) -> list[str]:
    width = max(len(s) for s in students) + 1
    header = f"  {'student':<{width}}" + "".join(f"{c + '/' + str(p):>16}" for c, p in AUTOGRADED.items()) + "   total"
    lines = [header]
    for student in students:
        cells = nbg.get(student)
        if cells is None:
            lines.append(f"  {student:<{width}} (not graded by nbgrader)")
            continue
        lines.append(f"  {student:<{width}}" + "".join(f"{cells[c]:>16g}" for c in AUTOGRADED)
                     + f"{sum(cells.values()):>8g}")
    return lines


# --------------------------------------------------------------------- main


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20, help="submissions (default 20)")
    parser.add_argument("--rounds", type=int, default=2, help="timed rounds of both systems (default 2)")
    parser.add_argument("--workers", type=int, default=1,
                        help="rlgrade worker processes (default 1: nbgrader autograde is one process too)")
    parser.add_argument("--venv", type=Path, default=DEFAULT_VENV, help=f"nbgrader's venv (default {DEFAULT_VENV})")
    parser.add_argument("--nbgrader-version", default=NBGRADER_VERSION)
    parser.add_argument("--allow-weak-sandbox", action="store_true", help="passed on to rlgrade")
    parser.add_argument("--keep", action="store_true", help="keep the temp dir (its path is printed)")
    args = parser.parse_args()
    if args.n < 1 or args.rounds < 1 or args.workers < 1:
        parser.error("--n, --rounds and --workers must be at least 1")

    venv = args.venv.expanduser().resolve()
    version = ensure_nbgrader(venv, args.nbgrader_version)
    tmp = Path(tempfile.mkdtemp(prefix="rlgrade-bench-nbg-"))
    failed = False
    try:
        env = nbgrader_env(venv, tmp)
        template = tmp / "nbgrader-course"
        source, students = build_nbgrader_course(template, venv, env, args.n)
        subs = build_rlgrade_course(source, template, students, tmp / "rlgrade")
        course = tmp / "rlgrade" / "course"
        assignment = Course(course).load(ASSIGNMENT)

        nbg_start = nbgrader_startup(template, tmp / "nbg-startup", venv, env)
        started = time.perf_counter()
        _run(rlgrade_command("list", "--course", str(course)), what="rlgrade list")
        rlg_start = time.perf_counter() - started

        grader = AssignmentGrader(assignment, require_isolation=not args.allow_weak_sandbox)
        started = time.perf_counter()
        grader.grade_file(subs / f"{students[0]}.ipynb", "warmup")  # starts the warm sandbox host
        host_start = time.perf_counter() - started

        nbg_walls, rlg_walls, warm_totals = [], [], []
        reference: dict | None = None
        for r in range(args.rounds):
            order = ("nbgrader", "rlgrade") if r % 2 == 0 else ("rlgrade", "nbgrader")
            round_scores = {}
            for system in order:
                if system == "nbgrader":
                    wall, book = time_nbgrader(template, tmp / f"nbg-round{r}", venv, env)
                    nbg_walls.append(wall)
                    round_scores["nbgrader"] = nbgrader_auto_scores(book)
                else:
                    wall, got = time_rlgrade(course, subs, tmp / f"rlg-round{r}", args.workers,
                                             args.allow_weak_sandbox)
                    rlg_walls.append(wall)
                    round_scores["rlgrade"] = got
            total, got = time_in_process(grader, subs, students)
            warm_totals.append(total)
            round_scores["in-process"] = got
            print(f"round {r + 1}: nbgrader {nbg_walls[-1]:.2f} s, rlgrade {rlg_walls[-1]:.2f} s, "
                  f"in-process {total:.2f} s for {args.n} submissions", flush=True)
            nbg = round_scores["nbgrader"]
            rows = []
            for label in ("rlgrade", "in-process"):
                rows += mismatches(students, nbg, round_scores[label], label)
            if reference is not None and nbg != reference:
                rows += [f"  nbgrader's own scores changed between round 1 and round {r + 1}"]
            reference = reference or nbg
            if rows:
                print(f"SCORE MISMATCH in round {r + 1} (per test cell):")
                print("\n".join(rows))
                failed = True
        grader.close()

        print()
        print(f"nbgrader {version}'s scores (autograded cells; rlgrade's are identical"
              f"{'' if not failed else ' EXCEPT AS LISTED ABOVE'}):")
        print("\n".join(score_table(students, reference or {})))
        n = args.n
        nb_med, rl_med, warm_med = (statistics.median(nbg_walls) / n, statistics.median(rlg_walls) / n,
                                    statistics.median(warm_totals) / n)
        print()
        print(f"{ASSIGNMENT}: {n} submissions, 3 autograded cells, {args.rounds} rounds interleaved "
              f"(medians, wall clock incl. process start; rlgrade --workers {args.workers})")
        print(f"  nbgrader autograde:          {nb_med:.3f} s per submission  "
              f"(runs: {', '.join(f'{w:.1f}' for w in nbg_walls)} s)")
        print(f"  rlgrade grade (subprocess):  {rl_med:.3f} s per submission  "
              f"(runs: {', '.join(f'{w:.1f}' for w in rlg_walls)} s)")
        print(f"  rlgrade in-process (warm):   {warm_med:.3f} s per submission")
        print(f"  start-up: nbgrader autograde with no submissions {nbg_start:.2f} s; rlgrade list {rlg_start:.2f} s; "
              f"rlgrade sandbox host + first submission {host_start:.2f} s")
        ratio = rl_med / nb_med
        rounds = ", ".join(f"{r / b:.3f}" for r, b in zip(rlg_walls, nbg_walls, strict=True))
        print(f"  ratio rlgrade / nbgrader:    {ratio:.3f}  (each round: {rounds}; in-process warm: "
              f"{warm_med / nb_med:.3f}; goal <= {GOAL_RATIO}: {'met' if ratio <= GOAL_RATIO else 'NOT met'})")
        print(f"  scores identical for all {n} students in every round: {'yes' if not failed else 'NO'}")
    finally:
        if args.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    if failed:
        sys.exit(1)


if __name__ == "__main__":
    main()

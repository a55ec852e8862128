"""``rlgrade new``: scaffold an assignment that validates out of the box.

:func:`new_assignment` writes a solution notebook, the student template
generated from it, public and hidden checks, a reference implementation and
``assignment.toml``, for one of the :data:`KINDS`:

* ``basic``: one function (the discounted return) with a public and a hidden check;
* ``tabular-rl``: a Q-learning agent with the course's interface, a unit check of its update,
  a hidden check against the reference, and a performance check declared in ``assignment.toml``
  alone (the grader trains the agent on a small FrozenLake and plays its greedy policy);
* ``policy-gradient``: REINFORCE in torch, with the student's ``predict_probs``, ``sample_actions``
  and loss, and a declared performance check that trains on CartPole-v1 with a small budget.

Every file says, in comments, what to change; the walkthrough is ``docs/authoring.md``.
"""

from __future__ import annotations

import hashlib
import secrets
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

from grader.authoring.notebook_builder import markdown, notebook, write_notebook
from grader.authoring.scaffold.basic import BASIC
from grader.authoring.scaffold.kind import Kind, fill
from grader.authoring.scaffold.policy_gradient import POLICY_GRADIENT
from grader.authoring.scaffold.tabular_rl import TABULAR_RL
from grader.authoring.strip_solutions import SOLUTION_ONLY_TAG, write_template
from grader.core.errors import UsageError
from grader.course.config import EVALUATION_SECRET_FILE, NAME_RE, load_assignment

if TYPE_CHECKING:  # imported where notebooks are made: `rlgrade --help` lists the kinds without them
    import nbformat

__all__ = ["KINDS", "Kind", "new_assignment"]

KINDS: dict[str, Kind] = {k.name: k for k in (BASIC, TABULAR_RL, POLICY_GRADIENT)}
"""The kinds ``rlgrade new --kind`` knows, by name."""

_MAKE_TEMPLATE = '''\
"""Regenerate the student template from the solution notebook (run it after every edit).

    python reference_solutions/{name}/make_template.py

Solution regions become ``# YOUR CODE HERE`` stubs, hidden tests and cells tagged
``solution-only`` are dropped; `rlgrade validate {name}` fails while the template is stale.
"""

from pathlib import Path

from grader.authoring.strip_solutions import write_template

HERE = Path(__file__).resolve().parent
write_template(HERE / "{name}_solution.ipynb", HERE.parent.parent / "assignments" / "{name}" / "{name}.ipynb")
'''

_AUTHOR_NOTES = """\
**Author's notes** (this cell is tagged `solution-only`: it never reaches students).

* This is the solution notebook. Put each answer between `### BEGIN SOLUTION` and
  `### END SOLUTION`; the template replaces it by `# YOUR CODE HERE` and `raise NotImplementedError()`.
  Everything else (text, imports, signatures, data) reaches students as written.
* After editing, regenerate the template: `python reference_solutions/{name}/make_template.py`.
* Checks and points are in `assignments/{name}/assignment.toml`; then run `rlgrade validate {name}`.
"""


def _solution_notebook(kind: Kind, name: str) -> nbformat.NotebookNode:
    notes = _AUTHOR_NOTES + (f"{kind.notes.strip(chr(10))}\n" if kind.notes else "")
    author_notes = markdown(fill(notes, name=name), id="author-notes", tags=[SOLUTION_ONLY_TAG], strip=False)
    return notebook([author_notes, *kind.cells(name)], name, language_info=False)


def new_assignment(course_root: Path, name: str, kind: str = "basic") -> Path:
    """Scaffold the assignment ``name`` in a course directory.

    Writes ``assignments/NAME/`` (``assignment.toml``, ``checks.py`` and the
    template ``NAME.ipynb``) and ``reference_solutions/NAME/`` (the solution
    notebook, ``hidden_checks.py``, ``reference.py`` and ``make_template.py``).
    The course directory is created if it does not exist.

    Args:
        course_root: The course directory.
        name: The new assignment's name (letters, digits and ``_``, a letter first).
        kind: One of :data:`KINDS` (``basic``, ``tabular-rl``, ``policy-gradient``).

    Returns:
        The assignment's public folder, ``course_root/assignments/NAME``.

    Raises:
        UsageError: If the name or the kind is not valid, or the assignment already exists.
    """

    course_root = Path(course_root)
    if not NAME_RE.match(name):
        raise UsageError(f"assignment name {name!r} must start with a letter and hold only letters, digits "
                         "and _ (at most 64 characters), e.g. a4_dqn")
    if kind not in KINDS:
        raise UsageError(f"unknown kind {kind!r}; choose one of: {', '.join(KINDS)}")
    spec = KINDS[kind]
    public_dir = course_root / "assignments" / name
    private_dir = course_root / "reference_solutions" / name
    for folder in (public_dir, private_dir):
        if folder.exists():
            raise UsageError(f"{folder} already exists; choose another name or remove it first")
    seed = int(hashlib.sha256(name.encode()).hexdigest()[:8], 16) % 10**8
    fields = {"name": name, "seed": seed, "kind": kind}
    try:
        public_dir.mkdir(parents=True)
        private_dir.mkdir(parents=True)
        for path, text in ((public_dir / "assignment.toml", spec.toml), (public_dir / "checks.py", spec.checks),
                           (private_dir / "hidden_checks.py", spec.hidden_checks),
                           (private_dir / "reference.py", spec.reference),
                           (private_dir / "make_template.py", _MAKE_TEMPLATE)):
            path.write_text(fill(text, **fields), encoding="utf-8")
        # The course's private evaluation secret: training checks' evaluation episodes derive from it.
        (private_dir / EVALUATION_SECRET_FILE).write_text(secrets.token_hex(32) + "\n", encoding="utf-8")
        solution = write_notebook(_solution_notebook(spec, name), private_dir / f"{name}_solution.ipynb")
        write_template(solution, public_dir / f"{name}.ipynb")
        load_assignment(public_dir, private_dir)
    except BaseException:
        shutil.rmtree(public_dir, ignore_errors=True)
        shutil.rmtree(private_dir, ignore_errors=True)
        raise
    return public_dir

"""Seeds: derived in one place, reproducible everywhere, recorded in every result."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO

from grader.core.seeding import RESERVED_NAMES, SEED_BITS, SeedPlan, derive_seed


def test_derive_seed_is_deterministic() -> None:
    assert derive_seed(7, "a1_math", "q1", "alice") == derive_seed(7, "a1_math", "q1", "alice")


def test_derive_seed_is_stable_across_versions_and_machines() -> None:
    # Pinned values: changing the derivation would change every regrade of past submissions.
    assert derive_seed(7, "a1_math", "q1", "alice") == 628898860
    assert derive_seed(20241101, "a1_math", "notebook", "alice") == 391086706
    assert derive_seed(0) == 1726737503


def test_derive_seed_does_not_depend_on_the_hash_seed() -> None:
    """``hash()`` of a str changes with PYTHONHASHSEED; the derived seeds must not."""
    code = "from grader.core.seeding import derive_seed; print(derive_seed(7, 'a1_math', 'q1', 'alice'))"
    outs = set()
    for hash_seed in ("0", "1", "12345"):
        env = {**os.environ, "PYTHONHASHSEED": hash_seed, "PYTHONPATH": str(REPO)}
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
        outs.add(proc.stdout.strip())
    assert outs == {"628898860"}


def test_derive_seed_is_distinct_across_names() -> None:
    students = [f"student{i}" for i in range(500)]
    checks = ["q1", "q2", "q3", "notebook"]
    seeds = {derive_seed(42, "a1", c, s) for c in checks for s in students}
    assert len(seeds) == len(checks) * len(students)


@pytest.mark.parametrize("a,b", [
    ((7, "a", "b"), (7, "b", "a")),        # order matters
    ((7, "ab", "c"), (7, "a", "bc")),      # names are separated, not concatenated
    ((7, "a"), (7, "a", "")),              # an empty name still counts
    ((7, "a"), (8, "a")),                  # the base matters
    ((7, "q1", "alice"), (7, "q1", "Alice")),
    ((7, "q1", 1), (7, "q1", 2)),
])
def test_derive_seed_separates(a: tuple, b: tuple) -> None:
    assert derive_seed(*a) != derive_seed(*b)


@pytest.mark.parametrize("base", [0, 1, -1, 2**31, 2**64 + 3, 10**30, -(10**30)])
def test_derive_seed_is_in_range(base: int) -> None:
    for i in range(200):
        seed = derive_seed(base, "x", i)
        assert type(seed) is int
        assert 0 <= seed < 2**31
    assert SEED_BITS == 31


def test_derive_seed_is_usable_by_every_library() -> None:
    import numpy as np
    import torch

    seed = max(derive_seed(b, "x") for b in range(200))
    np.random.seed(seed)
    np.random.default_rng(seed)
    torch.manual_seed(seed)


def test_seed_plan_records_the_seeds_it_hands_out() -> None:
    plan = SeedPlan(42, "demo", "alice")
    assert plan.used == {}
    nb = plan.notebook()
    q1 = plan.check("q1")
    ep3 = plan.check("q1", "episode", 3)
    assert nb == derive_seed(42, "demo", "notebook", "alice")
    assert q1 == derive_seed(42, "demo", "q1", "alice")
    assert ep3 == derive_seed(42, "demo", "q1", "alice", "episode", 3)
    assert len({nb, q1, ep3}) == 3
    assert plan.used == {"notebook": nb, "q1": q1, "q1/episode/3": ep3}
    record = plan.as_dict()
    assert record == {"base": 42, "PYTHONHASHSEED": plan.python_hash_seed, "notebook": nb, "q1": q1,
                      "q1/episode/3": ep3}


def test_seed_plan_is_repeatable() -> None:
    a, b = SeedPlan(42, "demo", "alice"), SeedPlan(42, "demo", "alice")
    assert [a.notebook(), a.check("q1"), a.check("q2")] == [b.notebook(), b.check("q1"), b.check("q2")]
    assert a.as_dict() == b.as_dict()
    assert a.check("q1") == a.check("q1")  # asking twice gives the same seed and one record
    assert list(a.used) == ["notebook", "q1", "q2"]


def test_seed_record_is_sorted_and_a_copy() -> None:
    plan = SeedPlan(1, "demo", "bob")
    plan.check("zeta")
    plan.check("alpha")
    plan.notebook()
    record = plan.as_dict()
    assert list(record) == ["base", "PYTHONHASHSEED", "alpha", "notebook", "zeta"]
    record["alpha"] = 0
    record["base"] = 0
    assert plan.as_dict()["alpha"] == plan.used["alpha"] == derive_seed(1, "demo", "alpha", "bob")
    assert plan.as_dict()["base"] == 1


def test_seeds_differ_between_students_but_the_hash_seed_does_not() -> None:
    alice, bob = SeedPlan(42, "demo", "alice"), SeedPlan(42, "demo", "bob")
    assert alice.notebook() != bob.notebook()
    assert alice.check("q1") != bob.check("q1")
    assert alice.python_hash_seed == bob.python_hash_seed
    assert 0 <= alice.python_hash_seed <= 4294967295


def test_seeds_differ_between_assignments() -> None:
    assert SeedPlan(42, "a1", "alice").notebook() != SeedPlan(42, "a2", "alice").notebook()
    assert SeedPlan(42, "a1", "x").python_hash_seed != SeedPlan(42, "a2", "x").python_hash_seed


@pytest.mark.parametrize("name", sorted(RESERVED_NAMES))
def test_reserved_record_keys_cannot_name_a_check(name: str) -> None:
    """A check called ``base`` would overwrite the base seed in the record (and ``notebook`` share its seed)."""
    plan = SeedPlan(42, "demo", "alice")
    with pytest.raises(ValueError, match="reserved"):
        plan.check(name)
    assert plan.as_dict()["base"] == 42


# --------------------------------------------------------------------- in the sandbox

DRAWS = ("import random\nimport numpy as np\nimport torch\n"
         "DRAWS = [random.random(), *np.random.rand(2).tolist(), *torch.rand(2).tolist()]")


@pytest.mark.parametrize("preload", [[], ["numpy"], ["numpy", "torch"]], ids=["none", "numpy", "numpy+torch"])
def test_a_cell_draws_the_same_numbers_whatever_the_zygote_preloaded(tmp_path: Path, preload: list[str]) -> None:
    """numpy and torch imported by the notebook itself are seeded on import, as preloaded ones are before it runs."""
    from conftest import build_course, make_notebook

    from grader.course.config import Course
    from grader.engine.grading import AssignmentGrader

    # The assignments' default memory: torch imported by a cell counts its address space against the limit.
    root = build_course(tmp_path / "course", memory_mb=2048)
    toml = root / "assignments" / "demo" / "assignment.toml"
    toml.write_text(toml.read_text().replace('preload = ["numpy"]', f"preload = {json.dumps(preload)}"))
    (root / "assignments" / "demo" / "checks.py").write_text(
        "def check_add_small(ctx):\n"
        "    ctx.details['notebook'] = ctx.student.get('DRAWS')\n"
        "    ctx.details['check'] = ctx.student.call('draw')\n\n"
        "def check_answer(ctx):\n    pass\n")
    assignment = Course(root).load("demo")
    assert assignment.preload == tuple(preload)
    make_notebook([DRAWS, "def draw():\n    return [random.random(), float(np.random.rand()), float(torch.rand(1))]"],
                  tmp_path / "alice.ipynb")
    with AssignmentGrader(assignment) as grader:
        result = grader.grade_file(tmp_path / "alice.ipynb", "alice")
        assert set(grader.host.preloaded) - {"torch warm-up"} == set(preload)
    details = next(t for t in result.tests if t.name == "add_small").details
    # A check's student side is seeded with a seed derived from the check's (issue 23: it says nothing of it).
    expected = _expected_draws(result.seeds["notebook"], derive_seed(result.seeds["add_small"], "student-rng"))
    assert (details["notebook"], details["check"]) == expected


def _expected_draws(notebook_seed: int, check_seed: int) -> tuple[list[float], list[float]]:
    """What the grader's seeding promises: random, numpy's global generator and torch, seeded alike."""
    code = (
        "import json, random, sys\nimport numpy as np\nimport torch\n"
        "a, b = int(sys.argv[1]), int(sys.argv[2])\n"
        "random.seed(a); np.random.seed(a % 2**32); torch.manual_seed(a)\n"
        "nb = [random.random(), *np.random.rand(2).tolist(), *torch.rand(2).tolist()]\n"
        "random.seed(b); np.random.seed(b % 2**32); torch.manual_seed(b)\n"
        "ck = [random.random(), float(np.random.rand()), float(torch.rand(1))]\n"
        "print(json.dumps([nb, ck]))\n")
    out = subprocess.run([sys.executable, "-c", code, str(notebook_seed), str(check_seed)], capture_output=True,
                         text=True, check=True).stdout
    nb, ck = json.loads(out)
    return nb, ck


def test_a_students_own_module_named_like_a_seeded_library_imports_as_theirs(tmp_path: Path) -> None:
    """The seed-on-import hook seeds numpy and torch; a file of the student's called torch.py just imports."""
    (tmp_path / "torch.py").write_text("X = 1\n")
    code = ("import sys\nsys.path.insert(0, sys.argv[1])\nfrom grader.inside.shell import seed_everything\n"
            "seed_everything(3)\nimport torch\nprint(torch.X)\n")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, cwd=REPO,
                         check=False)
    assert (out.returncode, out.stdout.strip()) == (0, "1"), out.stderr

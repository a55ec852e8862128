"""Budgets in CPU time with a wall-clock safety cap (grader/core/budgets.py), alone and through the sandbox.

The point of it all: a busy machine must not change a grade. CPU-bound code
still times out within its CPU seconds; code that waits is stopped by the
wall-clock cap, graded a second time, and then times out with a clear message;
a cell that is only slow because the machine is loaded passes. The last test
grades part of the a2 full-marks example on a quiet and on an oversubscribed
machine and compares the results.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import NOBODY, REPO, build_course, make_notebook

from grader.core import budgets
from grader.core.budgets import Budget, CpuMeter
from grader.course.config import Assignment, Course
from grader.engine.grading import AssignmentGrader

RIGHT_ADD = "def add(a, b):\n    return a + b"
ANSWER = "ANSWER = 42"


def burn(seconds: float) -> None:
    """Use ``seconds`` of this thread's CPU time."""
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass


class FakeSandbox:
    """A sandbox's CPU clock that the test sets by hand."""

    def __init__(self) -> None:
        self.cpu = 0.0

    def __call__(self) -> float:
        return self.cpu


# --------------------------------------------------------------------- the meter and budgets alone


def test_the_meter_counts_the_sandbox_and_this_thread_only() -> None:
    box = FakeSandbox()
    meter = CpuMeter()
    meter.attach(box)
    box.cpu = 2.0
    other = threading.Thread(target=burn, args=(0.3,))
    other.start()
    other.join()  # another thread's work (another Dask task, say) is not this submission's
    assert 2.0 <= meter.now(fresh=True) < 2.1
    burn(0.2)
    assert 2.2 <= meter.now(fresh=True) < 2.35


def test_a_replaced_sandbox_stays_counted() -> None:
    first, second = FakeSandbox(), FakeSandbox()
    meter = CpuMeter()
    meter.attach(first)
    first.cpu = 1.5
    meter.attach(second)  # the first sandbox died; a fresh one replays the notebook
    second.cpu = 0.5
    assert 2.0 <= meter.now(fresh=True) < 2.05


def test_cpu_time_runs_out_before_the_cap_and_the_parent_counts_too() -> None:
    box = FakeSandbox()
    meter = CpuMeter()
    meter.attach(box)
    submission = Budget(meter, 10.0, what="the submission", cap_factor=4.0)
    check = Budget(meter, 3.0, what="the check", cap_factor=4.0, parent=submission)
    assert check.expired(fresh=True) is None and 2.9 < check.remaining() <= 3.0
    box.cpu = 3.5
    expiry = check.expired(fresh=True)
    assert expiry is not None and expiry.budget is check and not expiry.cap
    box.cpu = 11.0
    later = Budget(meter, 3.0, what="the next check", cap_factor=4.0, parent=submission)
    expiry = later.expired(fresh=True)
    assert expiry is not None and expiry.budget is submission and not expiry.cap
    assert later.remaining() < 0
    assert meter.cap_hit is None  # no cap ran out: nothing to grade again


def test_waiting_runs_into_the_cap_which_the_meter_records() -> None:
    meter = CpuMeter()
    meter.attach(FakeSandbox())
    budget = Budget(meter, 0.05, what="the cell", cap_factor=2.0)
    assert budget.cap_s == pytest.approx(0.1)
    time.sleep(0.15)  # no CPU time used
    expiry = budget.expired(fresh=True)
    assert expiry is not None and expiry.cap and expiry.budget is budget
    assert meter.cap_hit == expiry


def test_a_wall_only_meter_has_wall_clock_budgets_and_no_cap() -> None:
    meter = CpuMeter(wall_only=True)
    budget = Budget(meter, 0.05, what="the cell", cap_factor=4.0)
    assert not budget.in_cpu_time and budget.cap_s == float("inf") and budget.describe() == "0.05 s"
    time.sleep(0.08)
    expiry = budget.expired(fresh=True)
    assert expiry is not None and not expiry.cap and meter.cap_hit is None


@pytest.mark.parametrize("wall_only", [False, True])
def test_a_charge_counts_at_once_in_every_budget_but_not_in_later_ones(wall_only: bool) -> None:
    meter = CpuMeter(wall_only=wall_only)
    meter.attach(None if wall_only else FakeSandbox())
    submission = Budget(meter, 1.0, what="the submission", cap_factor=1000.0)
    meter.now()  # a fresh sample, so that the next reads come from the cache
    for _ in range(99):
        meter.charge(budgets.CELL_CHARGE_S)
    assert meter.charged == pytest.approx(0.99)
    assert submission.expired() is None and submission.remaining() < 0.02
    cell = Budget(meter, 0.5, what="the cell", cap_factor=1000.0, parent=submission)
    assert cell.used() < 0.01  # a cell's own budget starts after its charge
    meter.charge(budgets.CELL_CHARGE_S)
    expiry = cell.expired()  # without a fresh reading of the clocks
    assert expiry is not None and expiry.budget is submission and not expiry.cap


def test_parents_share_the_meter() -> None:
    with pytest.raises(ValueError, match="same meter"):
        Budget(CpuMeter(), 1.0, what="the check", cap_factor=4.0, parent=Budget.wall(5.0))


def test_poll_reads_the_clock_rarely_in_a_fast_loop_and_still_sees_the_end(monkeypatch: pytest.MonkeyPatch
                                                                          ) -> None:
    reads = 0
    real = time.monotonic

    class Clock:
        @staticmethod
        def monotonic() -> float:
            nonlocal reads
            reads += 1
            return real()

        thread_time = staticmethod(time.thread_time)

    box = FakeSandbox()
    meter = CpuMeter()
    meter.attach(box)
    budget = Budget(meter, 5.0, what="the check", cap_factor=4.0)
    monkeypatch.setattr(budgets, "time", Clock)
    for _ in range(200_000):
        assert budget.poll() is None
    assert reads < 2_000  # about one look every couple of milliseconds, not one per call
    box.cpu = 6.0
    time.sleep(budgets.SAMPLE_INTERVAL_S)
    assert any(budget.poll() is not None for _ in range(10_000))


# --------------------------------------------------------------------- through the sandbox


def course_with_limits(root: Path, **limits: float) -> Assignment:
    """The demo course with ``[limits]`` entries added (``wall_cap_factor``, say)."""
    build_course(root, cell_timeout=limits.pop("cell_timeout", 10), check_timeout=limits.pop("check_timeout", 10))
    toml = root / "assignments" / "demo" / "assignment.toml"
    extra = "".join(f"{key} = {value}\n" for key, value in limits.items())
    toml.write_text(toml.read_text().replace("memory_mb = 512\n", f"memory_mb = 512\n{extra}"))
    return Course(root).load("demo")


BURN_CELL = """
import time
end = time.process_time() + {seconds}
while time.process_time() < end:
    pass
"""


@pytest.fixture(scope="module")
def tight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AssignmentGrader]:
    """One-second CPU budgets for cells and checks; a cap that even a very busy machine does not reach."""
    root = tmp_path_factory.mktemp("tight") / "course"
    with AssignmentGrader(course_with_limits(root, cell_timeout=1, check_timeout=1, wall_cap_factor=60)) as g:
        yield g


def test_the_sandbox_cpu_time_is_read_from_outside(tight: AssignmentGrader, tmp_path: Path) -> None:
    box = tight.host.spawn(tight.assignment.limits, {})
    try:
        before = box.cpu_time()
        box.request({"op": "run_cell", "code": BURN_CELL.format(seconds=0.4), "label": "1"}, timeout=60)
        # A child process's CPU time counts once it has ended and been reaped.
        box.request({"op": "run_cell", "label": "2", "code": "import subprocess, sys\nsubprocess.run("
                     "[sys.executable, '-c', " + repr(BURN_CELL.format(seconds=0.3)) + "], check=True)"},
                    timeout=60)
        used = box.cpu_time() - before
    finally:
        box.close()
    assert 0.7 <= used < 3.0, used


def test_a_cpu_bound_cell_times_out_within_its_cpu_seconds(tight: AssignmentGrader, tmp_path: Path) -> None:
    make_notebook(["x = 0\nwhile True:\n    x += 1", RIGHT_ADD, ANSWER], tmp_path / "loop.ipynb")
    result = tight.grade_file(tmp_path / "loop.ipynb")
    loop = result.cells[0]
    assert (loop.status, loop.error) == ("timeout", "Cell [1] did not finish within 1 s of CPU time and was stopped.")
    assert not any("Infrastructure timeout" in n for n in result.notes)  # the student's timeout, at once
    assert result.score == 4.0  # the cell was interrupted; the rest of the notebook ran


def test_grader_side_work_counts_against_the_check(tmp_path: Path) -> None:
    checks = ("def check_add_small(ctx):\n    while True:\n        ctx.check_time()\n\n"
              "def check_answer(ctx):\n    ctx.expect_equal(ctx.student.get('ANSWER'), 42, what='ANSWER')\n")
    assignment = course_with_limits(tmp_path / "course", check_timeout=1, wall_cap_factor=60)
    assignment.public_checks_file.write_text(checks)
    make_notebook([RIGHT_ADD, ANSWER], tmp_path / "sub.ipynb")
    with AssignmentGrader(Course(tmp_path / "course").load("demo")) as g:
        result = g.grade_file(tmp_path / "sub.ipynb")
    spun = next(t for t in result.tests if t.name == "add_small")
    assert spun.status == "timeout"
    assert spun.output.startswith("The check did not finish within its CPU-time budget of 1 s: it ran out in the "
                                  "grader's own training or evaluation loop")
    assert {t.name: t.status for t in result.tests}["answer"] == "passed"


@pytest.fixture(scope="module")
def capped(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AssignmentGrader]:
    """Half a CPU second per cell, capped at one wall-clock second."""
    root = tmp_path_factory.mktemp("capped") / "course"
    with AssignmentGrader(course_with_limits(root, cell_timeout=0.5, wall_cap_factor=2)) as g:
        yield g


def test_a_sleeping_cell_hits_the_cap_is_graded_again_and_times_out(capped: AssignmentGrader, tmp_path: Path
                                                                     ) -> None:
    path = tmp_path / "sleeps.ipynb"
    make_notebook([RIGHT_ADD, "import time\ntime.sleep(3600)", ANSWER], path)
    events: list[str] = []
    started = time.monotonic()
    result = capped.grade_file(path, on_event=lambda kind, _data: events.append(kind))
    took = time.monotonic() - started
    # The first grading stopped at the cap; the second ran to the end and is the one reported.
    assert events == ["regrade", "executed", "check", "check", "check"]
    assert took >= 2.0  # two caps of one second each
    sleeper = result.cells[1]
    assert sleeper.status == "timeout"
    assert sleeper.error.startswith("Cell [2] was stopped by the cell's wall-clock safety cap (1 s) before the cell "
                                    "had used its 0.5 s of CPU time: the code was waiting (time.sleep, input()")
    assert "this was the second time" in sleeper.error
    notes = [n for n in result.notes if n.startswith("Infrastructure timeout")]
    assert notes == ["Infrastructure timeout: the first grading ran past the cell's wall-clock safety cap (1 s) "
                     "during cell [2] before it had used its 0.5 s of CPU time; the machine may have been too busy, "
                     "so the notebook was graded again from the start. This is the second grading."]
    assert (result.status, result.score) == ("graded", 4.0)  # the cells after it and every check ran
    again = capped.grade_file(path)
    assert again.comparable() == result.comparable()  # no measured time in any message


@contextlib.contextmanager
def one_crowded_cpu(competitors: int = 3) -> Iterator[None]:
    """Pin this thread (and so a sandbox host started inside) to one CPU shared with CPU-bound processes."""
    mine = os.sched_getaffinity(0)
    cpu = min(mine)
    # Sessions of their own: Linux's autogroup scheduler shares a CPU between sessions first, and the sandbox is
    # a session of its own, so burners in the test's session would leave it half the CPU whatever their number.
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
               for _ in range(competitors)]
    try:
        for proc in burners:
            os.sched_setaffinity(proc.pid, {cpu})
        os.sched_setaffinity(0, {cpu})
        yield
    finally:
        os.sched_setaffinity(0, mine)
        for proc in burners:
            proc.kill()
            proc.wait()


def test_a_cell_slow_only_because_the_machine_is_busy_does_not_time_out(tmp_path: Path) -> None:
    assignment = course_with_limits(tmp_path / "course", cell_timeout=1.5, wall_cap_factor=60)
    make_notebook([BURN_CELL.format(seconds=0.8), RIGHT_ADD, ANSWER], tmp_path / "busy.ipynb")
    with one_crowded_cpu(), AssignmentGrader(assignment) as g:
        result = g.grade_file(tmp_path / "busy.ipynb")
    cell = result.cells[0]
    assert cell.status == "ok", cell.error
    # It took longer than its budget by the wall clock: a wall-clock budget would have stopped it.
    assert cell.duration_s > assignment.limits.cell_timeout_s
    assert result.score == 4.0 and result.notes == []


def test_the_sandbox_cpu_time_is_read_when_the_grader_is_not_root(request: pytest.FixtureRequest) -> None:
    if os.geteuid() != 0:
        user: list[str] = []
        python, root = sys.executable, REPO
    else:
        # An interpreter and a copy of the code uid NOBODY can read, also from a clone in a private folder
        # (the fixture skips, saying what to do, where that is impossible).
        nobody = request.getfixturevalue("unprivileged_python")
        user = ["setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups"]
        python, root = nobody.python, nobody.root
    base = Path(tempfile.mkdtemp(prefix="rlgrade-nonroot-", dir="/tmp"))  # pytest's folders are root's alone
    course_with_limits(base / "course", cell_timeout=1, wall_cap_factor=60)
    make_notebook(["while True:\n    pass", RIGHT_ADD, ANSWER], base / "subs" / "loop.ipynb")
    for path in [base, *base.rglob("*")]:
        path.chmod(0o755 if path.is_dir() else 0o644)
    script = ("import sys; from pathlib import Path; from grader.course.config import Course\n"
              "from grader.engine.grading import AssignmentGrader\n"
              "with AssignmentGrader(Course(Path(sys.argv[1])).load('demo'), forbidden=(Path(sys.argv[2]).parent,)) "
              "as g:\n    print(g.grade_file(Path(sys.argv[2])).cells[0].error)\n")
    args = [str(base / "course"), str(base / "subs" / "loop.ipynb")]
    env = {"PATH": os.environ["PATH"], "PYTHONPATH": str(root), "HOME": str(base)}
    try:
        proc = subprocess.run([*user, python, "-c", script, *args], capture_output=True, text=True,
                              timeout=300, cwd=base, check=False, env=env)
    finally:
        shutil.rmtree(base, ignore_errors=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "Cell [1] did not finish within 1 s of CPU time and was stopped."


GRADER_BURN = """
import builtins, threading, time

# Shared by the worker's threads (each loads this module anew): the two checks burn at the same time.
TOGETHER = builtins.__dict__.setdefault("_rlgrade_test_together", threading.Barrier(2, timeout=60))

def check_add_small(ctx):
    TOGETHER.wait()
    end = time.thread_time() + 0.6  # the grader's own work for this check
    while time.thread_time() < end:
        ctx.check_time()

def check_answer(ctx):
    ctx.expect_equal(ctx.student.get("ANSWER"), 42, what="ANSWER")
"""


@pytest.mark.slow
def test_threads_of_a_dask_worker_do_not_count_each_others_cpu_time(tmp_path: Path) -> None:
    """Two checks on two threads of one worker, each using 0.6 of its 1 CPU second: both pass.

    Were the process's CPU time counted, each would see both threads' work (about 1.2 s) and time out.
    """
    distributed = pytest.importorskip("distributed")
    from grader.runners.distributed import run_on_dask

    assignment = course_with_limits(tmp_path / "course", check_timeout=1, wall_cap_factor=60)
    assignment.public_checks_file.write_text(GRADER_BURN)
    tasks = []
    for i in range(4):
        path = tmp_path / "subs" / f"s{i}.ipynb"
        make_notebook([RIGHT_ADD, ANSWER, f"# copy {i}"], path)
        tasks.append((i, str(path), f"s{i}", f"{i:064d}"))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster, distributed.Client(cluster) as client:
        results = dict(run_on_dask(client, assignment, tasks))
    for result in results.values():
        statuses = {t.name: t.status for t in result.tests}
        assert statuses == {"add_small": "passed", "add_random": "passed", "answer": "passed"}, result.tests


# --------------------------------------------------------------------- a2 on a busy machine


def _per_check(result: Any) -> dict[str, tuple[Any, ...]]:
    return {t.name: (t.score, t.status, t.output, t.details) for t in result.tests}


def _stepwise(assignment: Assignment) -> Assignment:
    """``assignment`` with its training checks run one round trip per step (``play_ahead = false``)."""
    return dataclasses.replace(assignment, checks=tuple(
        dataclasses.replace(c, training=dataclasses.replace(c.training, play_ahead=False))
        if hasattr(c.training, "play_ahead") else c for c in assignment.checks))


@pytest.mark.slow
def test_a2_grades_the_same_on_a_machine_oversubscribed_three_times(loads_the_machine: None) -> None:
    """The a2 full-marks example's Q-learning agent and expected SARSA checks, quiet and loaded.

    That is the agent's unit checks and the CliffWalking training check (the shortest of a2's
    training checks), graded both ways the grader can train: played ahead by the student side and
    replayed (the default), and one round trip per step. The loaded gradings get each check's CPU
    seconds of the quiet ones as its budget (x1.75 + 0.25 s). Under the same burners the step-by-step
    training shows the load was real: a wall-clock budget of its seconds would have stopped it
    (loaded, the grading's wall time grows 2.4 to 9 times, its CPU time by up to 1.48 times, measured
    in CI: the same work costs more CPU among six burners and another test process). Both ways give
    the same results, quiet and loaded.
    """
    course = Course(REPO)
    assignment = course.load("a2_cem_qlearning")
    only = {c.name for c in assignment.checks if c.question in ("p3_agent", "p3_ev_sarsa")}
    assert any(c.kind == "performance" for c in assignment.checks if c.name in only)
    # Played ahead by default through the sandbox (test_a2_content.py's tampering test shows it is).
    assert any(hasattr(c.training, "play_ahead") for c in assignment.checks if c.name in only)
    example = REPO / "reference_solutions" / "a2_cem_qlearning" / "examples" / "full_marks.ipynb"

    def grade(a: Assignment) -> tuple[Any, dict[str, float], float]:
        used: dict[str, float] = {}
        with AssignmentGrader(a, only=only) as g:
            for name, func in list(g.checks.functions.items()):
                def measured(ctx: Any, func: Any = func, name: str = name) -> Any:
                    try:
                        return func(ctx)
                    finally:
                        used[name] = ctx.budget.used()
                g.checks.functions[name] = measured
            _ = g.host
            started = time.monotonic()
            result = g.grade_file(example, "load-test")
            return result, used, time.monotonic() - started

    def budgeted(a: Assignment) -> tuple[Assignment, Any, dict[str, float], float]:
        quiet, cpu, quiet_wall = grade(a)
        assert quiet.score == sum(c.points for c in a.checks if c.name in only), _per_check(quiet)
        # The CPU time of the very same work varies between two quiet runs on a shared machine (this check's
        # training: 1.1 to 1.9 s on the same day, in CI): budgets come from the slower of two quiet runs, as an
        # instructor's would from several, and the two runs must agree in every detail.
        again, cpu_again, _ = grade(a)
        assert _per_check(again) == _per_check(quiet)
        cpu = {name: max(cpu[name], cpu_again[name]) for name in cpu}
        tight = dataclasses.replace(
            a, checks=tuple(dataclasses.replace(c, timeout_s=round(1.75 * cpu[c.name] + 0.25, 2))
                            if c.name in only else c for c in a.checks),
            # The cap is not what this test is about, and the machine running it may carry other load on top.
            limits=dataclasses.replace(a.limits, wall_cap_factor=100.0))
        return tight, quiet, cpu, quiet_wall

    ahead, ahead_quiet, ahead_cpu, ahead_wall = budgeted(assignment)
    stepwise, quiet, cpu, quiet_wall = budgeted(_stepwise(assignment))
    assert _per_check(ahead_quiet) == _per_check(quiet)
    # Each burner in a session of its own: Linux's autogroup scheduler shares the CPU between sessions first,
    # so burners in the test's own session would slow the grader but leave the sandbox (a session of its own)
    # a whole core.
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
               for _ in range(3 * len(os.sched_getaffinity(0)))]
    try:
        loaded, loaded_cpu, loaded_wall = grade(stepwise)
        ahead_loaded, ahead_loaded_cpu, ahead_loaded_wall = grade(ahead)
    finally:
        for proc in burners:
            proc.kill()
            proc.wait()

    def seconds(used: dict[str, float]) -> dict[str, float]:
        return {k: round(v, 2) for k, v in sorted(used.items())}

    print(f"\na2 full marks, agent and expected SARSA checks, with {len(burners)} CPU-bound processes for the "
          f"loaded runs: step by step {quiet_wall:.1f} s quiet, {loaded_wall:.1f} s loaded, CPU seconds per check "
          f"{seconds(cpu)}, loaded {seconds(loaded_cpu)}; played ahead {ahead_wall:.1f} s quiet, "
          f"{ahead_loaded_wall:.1f} s loaded, CPU {seconds(ahead_cpu)}, loaded {seconds(ahead_loaded_cpu)}")
    assert _per_check(loaded) == _per_check(quiet)
    assert loaded.notes == quiet.notes  # no infrastructure timeout either
    assert _per_check(ahead_loaded) == _per_check(quiet)
    assert ahead_loaded.notes == quiet.notes
    training = [t for t in loaded.tests if stepwise.check(t.name).kind == "performance"]
    for t in training:  # the load was real: a wall-clock budget would have stopped these
        assert t.duration_s > (stepwise.check(t.name).timeout_s or 0), (t.name, t.duration_s)

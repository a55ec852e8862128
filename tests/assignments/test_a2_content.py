"""Assignment 2 (a2_cem_qlearning): the reference, the notebooks, the protocols and the example submissions.

Checks run in-process through ``grader.boundary.local.LocalStudent`` (every value still crosses the wire format),
as the calibration does; one slow test grades an example in the real sandbox and compares. The known-wrong
variants are in ``tests/assignments/test_a2_variants.py``.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import re
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import nbformat
import numpy as np
import pytest
import torch

from grader.checks.rl import TabularModel, linear_actions
from grader.envs.make import make_env

ROOT = Path(__file__).resolve().parents[2]
PUBLIC = ROOT / "assignments" / "a2_cem_qlearning"
PRIVATE = ROOT / "reference_solutions" / "a2_cem_qlearning"
EXAMPLES = PRIVATE / "examples"
SOLUTION_PATH = PRIVATE / "a2_cem_qlearning_solution.ipynb"


def _load(name: str, path: Path) -> Any:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


V = _load("a2_variants", PRIVATE / "variants.py")
COURSE = V.Course.load()
CHECKS = COURSE.public
REF = COURSE.reference
ASSIGNMENT = COURSE.assignment
BUILD = _load("a2_build_solution", PRIVATE / "build_solution.py")
MAKE_EXAMPLES = _load("a2_make_examples", EXAMPLES / "make_examples.py")
PERFORMANCE = set(COURSE.protocols)


@pytest.fixture(autouse=True)
def one_thread() -> None:
    torch.set_num_threads(1)


def read_nb(path: Path) -> nbformat.NotebookNode:
    return nbformat.read(path, as_version=4)


def notebook_namespace(nb: nbformat.NotebookNode) -> dict[str, Any]:
    """Run a notebook's code cells like the grader: skip-grading cells left out, a failing cell only loses
    its own names, and the next cells still run."""
    ns: dict[str, Any] = {"__name__": "__notebook__"}
    for cell in nb.cells:
        if cell.cell_type != "code" or "skip-grading" in cell.get("metadata", {}).get("tags", []):
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                exec(compile(cell.source, "<cell>", "exec"), ns)
        except Exception:  # examples contain failing cells on purpose
            pass
    return ns


def grade(ns: dict[str, Any], student: str, only: set[str] | None = None) -> dict[str, Any]:
    return {spec.name: COURSE.run(spec.name, ns, student) for spec in ASSIGNMENT.checks
            if only is None or spec.name in only}


def by_question(points: dict[str, float]) -> dict[str, float]:
    return {q.id: sum(points[c.name] for c in checks if c.name in points)
            for q, checks in ASSIGNMENT.questions_with_checks()}


# ====================================================================== the assignment


def test_assignment_shape() -> None:
    assert ASSIGNMENT.max_score == 100.0
    assert ASSIGNMENT.preload == ("numpy", "torch", "gymnasium")
    for name in PERFORMANCE:
        spec = ASSIGNMENT.check(name)
        assert spec.visibility == "visible" and spec.timeout_s is not None and spec.kind == "performance", name
        protocol = COURSE.protocols[name]
        assert len(protocol.thresholds) == 3 and list(protocol.thresholds) == sorted(protocol.thresholds)
        assert spec.points % 3 == 0, "each of the three thresholds earns a third"
    assert {c.name for c in ASSIGNMENT.checks if c.kind == "performance"} == PERFORMANCE
    points = sum(ASSIGNMENT.check(n).points for n in PERFORMANCE)
    assert points == 48.0


def test_env_ids_resolve_and_old_ids_get_a_clear_message() -> None:
    from grader.core.errors import ConfigError

    assert {CHECKS.env_id(k) for k in CHECKS.ENV_IDS} == {"Taxi-v4", "CartPole-v1", "CliffWalking-v1"}
    with pytest.raises(ConfigError, match="Taxi-v4"):
        from grader.envs.make import resolve_env_id

        resolve_env_id("Taxi-v3")


# ====================================================================== the reference and the public expected values


def test_public_expected_values_are_the_reference() -> None:
    case = CHECKS.SELECT_ELITES_CASE
    for percentile, expected in CHECKS.SELECT_ELITES_EXPECTED.items():
        got = REF.select_elites(case["states_batch"], case["actions_batch"], case["rewards_batch"], percentile)
        assert got == expected
    np.testing.assert_allclose(REF.get_new_policy(*CHECKS.GET_NEW_POLICY_CASE), CHECKS._get_new_policy_expected())
    np.testing.assert_allclose(REF.smooth_policy(*CHECKS.SMOOTH_CASE), CHECKS.SMOOTH_EXPECTED)
    mu, sigma = REF.cem_update(*CHECKS.CEM_UPDATE_CASE)
    np.testing.assert_allclose(mu, CHECKS.CEM_UPDATE_EXPECTED[0])
    np.testing.assert_allclose(sigma, CHECKS.CEM_UPDATE_EXPECTED[1])
    agent = REF.QLearningAgent(0.5, 0.0, 0.9, lambda s: [0, 1])
    for transition, expected in zip(CHECKS.Q_STREAM, CHECKS.Q_STREAM_EXPECTED, strict=True):
        agent.update(*transition)
        np.testing.assert_allclose([[agent.get_qvalue(s, a) for a in (0, 1)] for s in range(3)], expected,
                                   rtol=1e-12)
    ev = REF.EVSarsaAgent(0.5, CHECKS.EV_SARSA_CASE[1], 0.9, lambda s: [0, 1, 2, 3])
    for a, q in enumerate(CHECKS.EV_SARSA_CASE[0][0]):
        ev.set_qvalue(0, a, q)
    assert ev.get_value(0) == pytest.approx(CHECKS.EV_SARSA_EXPECTED, abs=1e-12)


def test_select_elites_keeps_ties() -> None:
    got = REF.select_elites([[1], [2], [3]], [[0], [1], [2]], [5.0, 5.0, 5.0], 50)
    assert got == ([1, 2, 3], [0, 1, 2])
    assert REF.select_elites([[1], [2]], [[0], [1]], [1.0, 2.0], 100) == ([2], [1])


def test_get_new_policy_rows_are_distributions() -> None:
    rng = np.random.default_rng(0)
    states, actions = rng.integers(0, 500, 300), rng.integers(0, 6, 300)
    policy = REF.get_new_policy(states, actions)
    np.testing.assert_allclose(policy.sum(axis=1), 1.0)
    unvisited = np.setdiff1d(np.arange(500), states)
    np.testing.assert_allclose(policy[unvisited], 1 / 6)
    np.testing.assert_allclose(REF.get_new_policy([], []), 1 / 6)


def test_cem_update_is_the_gaussian_mle_of_the_elites() -> None:
    rng = np.random.default_rng(1)
    population, returns = rng.normal(size=(50, 4)), rng.normal(size=50)
    mu, sigma = REF.cem_update(population, returns, 0.2)
    elites = population[np.argsort(returns)[-10:]]
    np.testing.assert_allclose(mu, elites.mean(axis=0))
    np.testing.assert_allclose(sigma, np.sqrt(((elites - mu) ** 2).mean(axis=0)))
    assert REF.cem_update(population, returns, 0.001)[1].tolist() == [0.0] * 4  # one elite at least


def test_ev_sarsa_with_epsilon_zero_is_q_learning() -> None:
    rng = np.random.default_rng(2)
    q = REF.QLearningAgent(0.3, 0.0, 0.9, lambda s: [0, 1, 2])
    ev = REF.EVSarsaAgent(0.3, 0.0, 0.9, lambda s: [0, 1, 2])
    for _ in range(100):
        transition = (int(rng.integers(4)), int(rng.integers(3)), float(rng.normal()), int(rng.integers(4)))
        q.update(*transition)
        ev.update(*transition)
    assert all(q.get_value(s) == pytest.approx(ev.get_value(s)) for s in range(4))


def test_mlp_policy_fits_and_predicts() -> None:
    torch.manual_seed(0)
    agent = REF.MLPPolicy(4, 2)
    states, actions = CHECKS._toy_classification(np.random.default_rng(0))
    probs = agent.predict_probs(states)
    assert probs.shape == (64, 2) and np.allclose(probs.sum(axis=1), 1, atol=1e-6)
    first = agent.partial_fit(states, actions)
    assert first == pytest.approx(-np.mean(np.log(probs[np.arange(64), actions])), rel=1e-5)
    for _ in range(100):
        last = agent.partial_fit(states, actions)
    assert last < first / 3


# ====================================================================== the protocols' machinery


def test_tabular_model_replays_the_real_environment() -> None:
    """The Taxi table the CEM check simulates with gives exactly the trajectories of ``env.step``."""
    model = TabularModel.of("Taxi-v4")
    assert (model.n_states, model.n_actions, model.max_steps) == (500, 6, 200)
    rng = np.random.default_rng(3)
    policy = rng.dirichlet(np.ones(6), size=500)
    seeds = list(range(100, 140))
    starts = model.starts(seeds)
    states, actions, returns, lengths = model.rollouts(policy, starts, np.random.default_rng(4))
    env = make_env("Taxi-v4", 0)
    for i, seed in enumerate(seeds):
        s, _ = env.reset(seed=seed)
        assert s == starts[i] == states[i, 0]
        total = 0.0
        for t in range(lengths[i]):
            assert s == states[i, t]
            s, r, terminated, truncated, _ = env.step(int(actions[i, t]))
            total += float(r)
            assert (terminated or truncated) == (t == lengths[i] - 1)
        assert total == returns[i]
    assert (lengths == 200).any() and (lengths < 200).any()


def test_linear_policy_actions() -> None:
    w = np.array([[1.0, 0, 0, 0, -0.5], [0, 0, 0, 0, 1.0]])
    obs = np.array([[1.0, 5, 5, 5], [0.0, 0, 0, 0]])
    assert linear_actions(w, obs).tolist() == [1, 1]
    assert linear_actions(w[:1], obs[1:]).tolist() == [0]


# ====================================================================== the notebooks


def test_solution_notebook_is_what_build_solution_writes() -> None:
    built = BUILD.build()
    committed = read_nb(SOLUTION_PATH)
    assert [c.source for c in committed.cells] == [c.source for c in built.cells], \
        "run reference_solutions/a2_cem_qlearning/build_solution.py"
    assert [c.get("metadata", {}).get("tags") for c in committed.cells] == \
        [c.get("metadata", {}).get("tags") for c in built.cells]
    nbformat.validate(committed)


def test_template_is_current_and_marks_the_training_cells() -> None:
    from grader.authoring.strip_solutions import template_is_current

    current, diff = template_is_current(SOLUTION_PATH, ASSIGNMENT.template_notebook)
    assert current, f"run reference_solutions/a2_cem_qlearning/build_solution.py:\n{diff}"
    template = read_nb(ASSIGNMENT.template_notebook)
    assert template.metadata["rlgrade"]["assignment"] == "a2_cem_qlearning"
    assert not any("BEGIN SOLUTION" in c.source for c in template.cells)
    skipped = [c.source for c in template.cells if "skip-grading" in c.get("metadata", {}).get("tags", [])]
    assert len(skipped) == 5
    # The training cells are the only ones that loop over episodes or iterations, and they define nothing
    # the checks use.
    for source in skipped:
        assert re.search(r"^for |^    for ", source, re.M)
        assert not re.search(r"^(def|class) (initialize_policy|generate_session|select_elites|get_new_policy|"
                             r"smooth_policy|MLPPolicy|cem_update|QLearningAgent|EVSarsaAgent)\b", source, re.M)


def test_template_scores_zero_quickly() -> None:
    ns = notebook_namespace(read_nb(ASSIGNMENT.template_notebook))
    start = time.monotonic()
    results = grade(ns, "template")
    assert time.monotonic() - start < 20
    assert {r.status for r in results.values()} == {"failed"}, {n: r.status for n, r in results.items()}
    assert sum(r.score for r in results.values()) == 0.0
    assert "not implemented yet" in results["cem_taxi_training"].output


def test_public_checks_do_not_use_the_reference() -> None:
    text = ASSIGNMENT.public_checks_file.read_text()
    assert "ctx.reference" not in text and "reference_solutions" not in text.replace(
        "reference_solutions/a2_cem_qlearning/calibrate.py", "")
    assert "import reference" not in text


@pytest.mark.slow
def test_solution_notebook_runs_in_a_plain_kernel() -> None:
    """Without its training cells the solution runs in Jupyter in seconds and prints no error."""
    nbclient = pytest.importorskip("nbclient")
    nb = read_nb(SOLUTION_PATH)
    nb.cells = [c for c in nb.cells if "skip-grading" not in c.get("metadata", {}).get("tags", [])]
    nbclient.NotebookClient(nb, timeout=60, kernel_name="python3").execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors


SMALL_TRAINING = [
    ("n_sessions, percentile, learning_rate, n_iterations = 500, 30, 0.5, 70",
     "n_sessions, percentile, learning_rate, n_iterations = 40, 30, 0.5, 2"),
    ("for i in range(40):", "for i in range(2):"),
    ("generate_sessions(env, agent, 100)", "generate_sessions(env, agent, 8)"),
    ("for i in range(25):", "for i in range(2):"),
    ("for _ in range(3000):", "for _ in range(20):"),
    ("for _ in range(500)]", "for _ in range(5)]"),
]


@pytest.mark.slow
def test_solution_training_cells_run_with_a_small_budget() -> None:
    """The students' own training loops (skip-grading cells) work with the solution, scaled down."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    nb = read_nb(SOLUTION_PATH)
    ns = notebook_namespace(nb)
    training = [c.source for c in nb.cells if "skip-grading" in c.get("metadata", {}).get("tags", [])]
    used = set()
    for cell_source in training:
        source = cell_source
        for old, new in SMALL_TRAINING:
            if old in source:
                source = source.replace(old, new)
                used.add(old)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # plt.show() on the Agg backend
            exec(compile(source, "<training cell>", "exec"), ns)
    assert used == {old for old, _ in SMALL_TRAINING}
    assert len(ns["mean_rewards"]) == 2 and len(ns["rewards"]) == 5


# ====================================================================== performance checks: budgets, feedback


def _comparable(result: Any) -> dict[str, Any]:
    data = dataclasses.asdict(result)
    data.pop("duration_s")
    return data


@pytest.mark.slow
def test_performance_checks_are_deterministic_and_report_curves() -> None:
    ns = V.namespace()
    for name in ("ev_sarsa_cliffwalking", "weights_cem_cartpole"):
        first, second = COURSE.run(name, ns, "determinism"), COURSE.run(name, V.namespace(), "determinism")
        assert first.status == "passed", first.output
        assert _comparable(first) == _comparable(second)
        attempt = first.details["attempts"][0]
        assert len(attempt["evaluation"]["returns"]) == 100
        assert attempt["training"]["env_steps"] > 0
        assert [a.mime for a in first.artifacts] == ["image/svg+xml"]
        thresholds = ", ".join(f">= {t:g}" for t in COURSE.protocols[name].thresholds)
        assert thresholds in first.output


def test_env_step_budget_ends_the_check_as_a_timeout() -> None:
    name = "ev_sarsa_cliffwalking"
    COURSE.with_protocol(name, dataclasses.replace(COURSE.protocols[name], max_env_steps=2000))
    try:
        result = COURSE.run(name, V.namespace(), "budget")
    finally:
        COURSE.with_protocol(name, COURSE.protocols[name])
    assert result.status == "timeout" and result.score == 0
    assert "2000 environment steps" in result.output and "Training stopped after" in result.output
    assert result.details["training_when_stopped"]["episodes_finished"] < 500


def test_wall_clock_budget_ends_the_check_as_a_timeout() -> None:
    result = COURSE.run("cem_taxi_training", V.namespace(), "budget", budget_s=0.3)
    assert result.status == "timeout" and result.score == 0, result.output


def test_a_crash_in_the_training_loop_names_the_iteration() -> None:
    ns = V.namespace()
    exec("def smooth_policy(policy, new_policy, learning_rate):\n    raise ValueError('oops')\n", ns)
    result = COURSE.run("cem_taxi_training", ns, "crash")
    assert result.status == "failed"
    assert "iteration 1" in result.output and "ValueError: oops" in result.output


# ====================================================================== the example submissions

EXPECTED_BY_QUESTION = {
    "full_marks": {"p1_sessions": 7, "p1_elites": 7, "p1_update": 8, "p1_training": 12, "p2_mlp": 7,
                   "p2_training": 12, "p2_weights": 12, "p3_agent": 12, "p3_training": 12, "p3_ev_sarsa": 11},
    "partial": {"p1_sessions": 7, "p1_elites": 7, "p1_update": 8, "p1_training": 12, "p2_mlp": 0,
                "p2_training": 0, "p2_weights": 0, "p3_agent": 12, "p3_training": 12, "p3_ev_sarsa": 0},
    "wrong_elites": {"p1_sessions": 7, "p1_elites": 0, "p1_update": 8, "p1_training": 0, "p2_mlp": 7,
                     "p2_training": 12, "p2_weights": 12, "p3_agent": 12, "p3_training": 12, "p3_ev_sarsa": 11},
    "broken": {"p1_sessions": 7, "p1_elites": 7, "p1_update": 8, "p1_training": 12, "p2_mlp": 0,
               "p2_training": 0, "p2_weights": 12, "p3_agent": 12, "p3_training": 12, "p3_ev_sarsa": 0},
}
EXPECTED_TOTAL = {name: sum(q.values()) for name, q in EXPECTED_BY_QUESTION.items()}


@pytest.mark.parametrize("name", sorted(MAKE_EXAMPLES.EXAMPLES))
def test_example_notebooks_are_up_to_date(name: str) -> None:
    expected = MAKE_EXAMPLES.fill(read_nb(SOLUTION_PATH), MAKE_EXAMPLES.EXAMPLES[name])
    committed = read_nb(EXAMPLES / f"{name}.ipynb")
    assert [c.source for c in committed.cells] == [c.source for c in expected.cells], \
        "run reference_solutions/a2_cem_qlearning/examples/make_examples.py"
    assert not any("### BEGIN SOLUTION" in c.source for c in committed.cells)


def test_expected_md_states_the_scores() -> None:
    text = (EXAMPLES / "EXPECTED.md").read_text()
    for name, total in EXPECTED_TOTAL.items():
        assert f"`{name}.ipynb`: {total} / 100" in text
        row = " ".join(f"{points:g}" for points in EXPECTED_BY_QUESTION[name].values())
        assert f"| {row} |" in text, name


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPECTED_TOTAL))
def test_example_scores(name: str) -> None:
    ns = notebook_namespace(read_nb(EXAMPLES / f"{name}.ipynb"))
    results = grade(ns, name)
    assert not [r.internal_error for r in results.values() if r.internal_error]
    points = {n: r.score for n, r in results.items()}
    assert by_question(points) == pytest.approx(EXPECTED_BY_QUESTION[name]), {n: r.output[:200] for n, r in
                                                                              results.items() if r.score < r.max_score}
    assert sum(points.values()) == pytest.approx(EXPECTED_TOTAL[name])


@pytest.mark.slow
def test_sandboxed_grader_agrees_with_the_in_process_checks() -> None:
    """The real grader (sandbox, wire, seeds) gives every check of an example the in-process score."""
    from grader.engine.grading import AssignmentGrader
    from grader.sandbox.host import probe_isolation

    if not probe_isolation().full:
        pytest.skip(probe_isolation().reason or "no sandbox isolation here")
    path = EXAMPLES / "broken.ipynb"
    with AssignmentGrader(ASSIGNMENT) as grader:
        result = grader.grade_file(path, "broken")
    assert result.status == "graded", result.error
    assert [t.name for t in result.tests if t.status not in ("passed", "failed")] == []
    in_process = grade(notebook_namespace(read_nb(path)), "broken")
    assert {t.name: t.score for t in result.tests} == pytest.approx({n: r.score for n, r in in_process.items()})
    assert {t.name: t.details for t in result.tests} == {n: r.details for n, r in in_process.items()}
    assert result.score == EXPECTED_TOTAL["broken"]
    skipped = [c for c in result.cells if c.status == "skipped"]
    assert len(skipped) == 5


def _full_marks_and(cell: str, path: Path) -> Path:
    """The full-marks example with ``cell`` appended, written to ``path``."""
    nb = read_nb(EXAMPLES / "full_marks.ipynb")
    nb.cells.append(nbformat.v4.new_code_cell(cell))
    nbformat.write(nb, path)
    return path


@pytest.mark.slow
def test_a_notebook_that_changes_the_training_environments_on_its_side_gains_nothing(tmp_path: Path) -> None:
    """The student side plays a training ahead in its own copy of the environments; patching that copy is caught.

    The grader replays every step in its own environments; a transcript they disagree with is trained again
    one round trip per step, where the student side steps no environment: the grade is the honest one.
    """
    from grader.engine.grading import AssignmentGrader

    tampered = _full_marks_and(
        "import grader.envs.fast as _fastenv\n"
        "_real_step = _fastenv.FastEnv.step\n"
        "def _generous_step(self, action):\n"
        "    s, r, terminated, truncated, info = _real_step(self, action)\n"
        "    return s, r + 1.0, terminated, truncated, info\n"
        "_fastenv.FastEnv.step = _generous_step\n", tmp_path / "tampered.ipynb")
    name = "ev_sarsa_cliffwalking"
    with AssignmentGrader(ASSIGNMENT, only={name}) as grader:
        # One student id for both: the seeds are the same.
        honest, caught = (next(t for t in grader.grade_file(path, "student").tests if t.name == name)
                          for path in (EXAMPLES / "full_marks.ipynb", tampered))
    assert honest.status == "passed" and "disagreed" not in honest.output
    assert "disagreed with the grader's environments at episode 1" in caught.output
    assert (caught.status, caught.score, caught.details) == (honest.status, honest.score, honest.details)


@pytest.mark.slow
def test_a_training_stopped_by_its_time_leaves_the_sandbox_to_the_next_checks() -> None:
    """A played-ahead training that runs out of CPU time (with its next chunk already sent) is a timeout, and the
    next training in the same sandbox gets the result it gets when nothing timed out."""
    from grader.engine.grading import AssignmentGrader

    only = {"qlearning_taxi", "ev_sarsa_cliffwalking"}
    short = dataclasses.replace(ASSIGNMENT, checks=tuple(
        dataclasses.replace(c, timeout_s=0.5) if c.name == "qlearning_taxi" else c for c in ASSIGNMENT.checks))
    results = {}
    for a in (ASSIGNMENT, short):
        with AssignmentGrader(a, only=only) as grader:
            result = grader.grade_file(EXAMPLES / "full_marks.ipynb", "student")
        results[a is short] = {t.name: t for t in result.tests}
    stopped, after = results[True]["qlearning_taxi"], results[True]["ev_sarsa_cliffwalking"]
    assert stopped.status == "timeout" and "Training stopped after" in stopped.output, stopped.output
    assert results[False]["qlearning_taxi"].status == "passed"
    normal = results[False]["ev_sarsa_cliffwalking"]
    assert (after.status, after.score, after.output, after.details) == \
        (normal.status, normal.score, normal.output, normal.details)


def _mlp_cem(**changes: Any) -> Any:
    # Three iterations of 24 sessions: the shape of deep_cem_cartpole, in a second.
    return dataclasses.replace(COURSE.protocols["deep_cem_cartpole"], n_sessions=24, max_iterations=3,
                               eval_episodes=10, attempts=1, **changes)


def _run_mlp_cem(protocol: Any, ns: dict[str, Any]) -> Any:
    COURSE.with_protocol("deep_cem_cartpole", protocol)
    try:
        return COURSE.run("deep_cem_cartpole", ns, "play-ahead")
    finally:
        COURSE.with_protocol("deep_cem_cartpole", COURSE.protocols["deep_cem_cartpole"])


def _all_of(result: Any) -> tuple[Any, ...]:
    return (result.status, result.score, result.output, result.details,
            [(a.name, a.data_b64) for a in result.artifacts])


@pytest.mark.parametrize("broken", [
    None,
    "        if self.calls > 40:\n            raise KeyError('no')\n        return probs\n",
    "        return probs if self.calls < 60 else probs * 2\n",
    "        return 'probabilities'\n",
    "        for _ in range(80):\n            probs = [probs]\n        return probs\n",
], ids=["correct", "predict-raises", "not-probabilities", "not-numbers", "not-plain-data"])
def test_approximate_cem_played_ahead_is_the_step_by_step_one(broken: str | None) -> None:
    """The student side plays each iteration's sessions and the grader replays them: the same training, call for
    call, as one round trip per step, also when predict_probs fails (the same message)."""
    ns = V.namespace()
    if broken is not None:
        ns["_Reference"] = ns["MLPPolicy"]
        # The test's own variant of the reference's predict_probs.
        exec("class MLPPolicy(_Reference):\n    def predict_probs(self, states):\n"
             "        self.calls = getattr(self, 'calls', 0) + 1\n        probs = super().predict_probs(states)\n"
             + broken, ns)
    ahead, stepwise = (_run_mlp_cem(_mlp_cem(play_ahead=p), ns) for p in (True, False))
    assert _all_of(ahead) == _all_of(stepwise)
    if broken is None:
        assert ahead.details["attempts"][0]["training"]["env_steps"] > 0, ahead.output
    else:
        assert ahead.status == "failed" and "In the grader's CEM training, iteration" in ahead.output, ahead.output


def test_approximate_cem_sessions_played_in_changed_environments_are_caught(monkeypatch: pytest.MonkeyPatch) -> None:
    from conftest import shift_student_side_environments

    honest = _run_mlp_cem(_mlp_cem(play_ahead=False), V.namespace())
    calls = shift_student_side_environments(monkeypatch)
    caught = _run_mlp_cem(_mlp_cem(play_ahead=True), V.namespace())
    assert calls  # the student side played in its shifted copy
    assert "the student side's copy of the sessions of iteration 1 disagreed with the grader's environments; " \
           "the training was run again from the start, one round trip per step" in caught.output
    assert (caught.status, caught.score, caught.details) == (honest.status, honest.score, honest.details)


@pytest.mark.slow
def test_a_value_that_cannot_cross_to_the_grader_is_a_clear_result_both_ways(tmp_path: Path) -> None:
    """predict_probs returning a list nested too deeply for the wire: through the sandbox, played ahead or step by
    step, the same message, which names neither the helpers nor the wire's internals."""
    from grader.engine.grading import AssignmentGrader

    path = _full_marks_and(
        "_Reference = MLPPolicy\n"
        "class MLPPolicy(_Reference):\n"
        "    def predict_probs(self, states):\n"
        "        probs = super().predict_probs(states)\n"
        "        for _ in range(80):\n"
        "            probs = [probs]\n"
        "        return probs\n", tmp_path / "nested.ipynb")
    name = "deep_cem_cartpole"
    outputs = []
    for ahead in (True, False):
        a = dataclasses.replace(ASSIGNMENT, checks=tuple(
            dataclasses.replace(c, training=dataclasses.replace(c.training, play_ahead=ahead)) if c.name == name
            else c for c in ASSIGNMENT.checks))
        with AssignmentGrader(a, only={name}) as grader:
            test = next(t for t in grader.grade_file(path, "student").tests if t.name == name)
        assert test.status == "failed" and test.internal_error is None, test.output
        outputs.append(test.output)
    assert outputs[0] == outputs[1]
    assert outputs[0].startswith("In the grader's CEM training, iteration 1: your code gave the grader a value it "
                                 "cannot receive (the reply could not be sent as plain data: value nested too deeply)")
    assert "harness" not in outputs[0] and "rlgrade_rl" not in outputs[0]

"""Assignment 3 (a3_policy_gradient): the reference is right, the checks tell right from wrong, the
learning protocol grades the snapshot it says it grades, and the example submissions get their scores.

The checks run in-process, exactly as the grader runs them (``grader.engine.check_modules.load_checks`` and
``run_check``), against notebooks executed behind ``grader.boundary.local.LocalStudent``. The known-wrong
variants of the issue are in ``tests/assignments/test_a3_variants.py``.
"""

from __future__ import annotations

import functools
import importlib.util
import math
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import nbformat
import numpy as np
import pytest
import torch

from grader.boundary.local import LocalStudent
from grader.checks.context import CheckContext
from grader.core.results import CheckResult
from grader.core.seeding import SeedPlan, derive_seed
from grader.course.config import Assignment, load_assignment
from grader.engine.check_modules import LoadedChecks, load_checks
from grader.engine.check_run import run_check

ROOT = Path(__file__).resolve().parents[2]
PUBLIC = ROOT / "assignments" / "a3_policy_gradient"
PRIVATE = ROOT / "reference_solutions" / "a3_policy_gradient"
EXAMPLES = PRIVATE / "examples"
LEARNING = ("q6_reinforce_learns", "q9_baseline_learns")

torch.set_num_threads(1)


def _load(name: str, path: Path) -> ModuleType:
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


ASSIGNMENT: Assignment = load_assignment(PUBLIC, PRIVATE)
CHECKS: LoadedChecks = load_checks(ASSIGNMENT)
PUBLIC_CHECKS = sys.modules["rlgrade_course.a3_policy_gradient.checks"]
HIDDEN_CHECKS = sys.modules["rlgrade_course.a3_policy_gradient.hidden_checks"]
REF = CHECKS.reference
assert REF is not None
H = PUBLIC_CHECKS.HARNESS
VARIANTS = _load("a3_policy_gradient_variants", PRIVATE / "variants.py")
MAKE_EXAMPLES = _load("a3_policy_gradient_make_examples", EXAMPLES / "make_examples.py")
PUBLIC_VALUES = _load("a3_policy_gradient_public_values", PRIVATE / "public_values.py")
BUILD = _load("a3_policy_gradient_build_solution", PRIVATE / "build_solution.py")
UNIT = [c.name for c in ASSIGNMENT.checks if c.name not in LEARNING]


def read_nb(path: Path) -> nbformat.NotebookNode:
    return nbformat.read(path, as_version=4)


def grade_check(student: LocalStudent, name: str, student_id: str = "test", *, graded: bool = True) -> CheckResult:
    """One check as the grader runs it for ``student_id``, in-process (``graded=False``: as a student's own check
    runs it, without the reference, so no gradient is audited)."""
    spec = ASSIGNMENT.check(name)
    plan = SeedPlan(ASSIGNMENT.seed, ASSIGNMENT.name, student_id)
    ctx = CheckContext.of(ASSIGNMENT, spec, student, plan.check(name), reference=REF if graded else None,
                          deadline=time.monotonic() + (spec.timeout_s or ASSIGNMENT.limits.check_timeout_s))
    return run_check(spec, CHECKS.functions[name], ctx)


@functools.cache
def student_of(path: Path) -> LocalStudent:
    return VARIANTS.local_student(read_nb(path))


@functools.cache
def graded(path: Path, name: str, student_id: str) -> CheckResult:
    """Cached: the learning checks take seconds, and several tests look at the same result."""
    return grade_check(student_of(path), name, student_id)


SOLUTION = PRIVATE / "a3_policy_gradient_solution.ipynb"

# ====================================================================== (a) the reference is right


def test_cumulative_rewards_reference() -> None:
    got = REF.get_cumulative_rewards([0, 0, 1, 0, 0, 1, 0], 0.9)
    np.testing.assert_allclose(got, [1.40049, 1.5561, 1.729, 0.81, 0.9, 1.0, 0.0], rtol=1e-12)
    rng = np.random.default_rng(0)
    rewards, gamma = rng.normal(size=12), 0.8
    by_definition = [sum(gamma ** k * r for k, r in enumerate(rewards[t:])) for t in range(len(rewards))]
    np.testing.assert_allclose(REF.get_cumulative_rewards(rewards, gamma), by_definition, rtol=1e-12)


def _loss_by_hand(net: torch.nn.Module, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                  gamma: float, coef: float) -> float:
    """The REINFORCE loss written out with numpy, step by step, from the network's logits."""
    with torch.no_grad():
        logits = net(torch.as_tensor(states)).double().numpy()
    logp = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
    g = np.array([sum(gamma ** k * r for k, r in enumerate(rewards[t:])) for t in range(len(rewards))])
    g = (g - g.mean()) / (g.std() + 1e-8)
    entropy = -(np.exp(logp) * logp).sum(axis=1)
    return float(-np.mean(logp[np.arange(len(actions)), actions] * g) - coef * entropy.mean())


def test_reference_loss_matches_a_hand_computation_and_finite_differences() -> None:
    rng = np.random.default_rng(1)
    states, actions, rewards = HIDDEN_CHECKS.random_session(rng, 9, 1)
    net = H.fixed_init_(H.make_policy_network(), 0.4)
    value, grads = REF.compute_loss(net, states, actions, rewards, gamma=0.95, entropy_coef=0.05)
    assert math.isclose(value, _loss_by_hand(net, states, actions, rewards, 0.95, 0.05), rel_tol=1e-6, abs_tol=1e-7)
    net64 = net.double()
    bias = list(net64.parameters())[3]
    for i in range(2):
        with torch.no_grad():
            bias[i] += 1e-5
        up = REF.compute_loss(net64, states, actions, rewards, gamma=0.95, entropy_coef=0.05)[0]
        with torch.no_grad():
            bias[i] -= 2e-5
        down = REF.compute_loss(net64, states, actions, rewards, gamma=0.95, entropy_coef=0.05)[0]
        with torch.no_grad():
            bias[i] += 1e-5
        assert math.isclose((up - down) / 2e-5, grads[3][i], rel_tol=1e-4, abs_tol=1e-7)


def test_reference_baseline_losses() -> None:
    rng = np.random.default_rng(2)
    states, actions, rewards = HIDDEN_CHECKS.random_session(rng, 15, 0)
    policy = H.fixed_init_(H.make_policy_network(), 0.2)
    value = H.fixed_init_(H.make_value_network(), 1.2)
    out = REF.compute_baseline_losses(policy, value, states, actions, rewards, gamma=0.99, entropy_coef=0.01)
    with torch.no_grad():
        v = value(torch.as_tensor(states)).double().numpy().reshape(-1)
    g = REF.get_cumulative_rewards(rewards, 0.99)
    assert math.isclose(out["value_loss"], float(np.mean((v - g) ** 2)), rel_tol=1e-6)
    np.testing.assert_allclose(REF.compute_advantages(rewards, v, 0.99), g - v)
    # With the advantages as weights, the policy loss is the REINFORCE loss of question 5.
    a = REF.normalise(g - v)
    lp = REF._log_probs(REF._double(policy), states)
    assert math.isclose(out["policy_loss"], float(REF._pg_loss(lp, actions, a, 0.01).detach()), rel_tol=1e-6)


def test_bandit_reference_is_unbiased() -> None:
    rng = np.random.default_rng(3)
    logits, means = np.array([0.3, -0.2, 0.1]), np.array([1.0, 2.0, 0.5])
    probs = REF.softmax(logits)
    actions = rng.choice(3, size=200_000, p=probs)
    rewards = means[actions] + rng.normal(size=len(actions))
    exact = REF.exact_bandit_gradient(logits, means)
    for baseline in (0.0, 3.0):
        samples = REF.bandit_gradient_samples(logits, actions, rewards, baseline)
        sem = samples.std(axis=0) / math.sqrt(len(samples))
        assert np.all(np.abs(samples.mean(axis=0) - exact) < 5 * sem)
    own = REF.bandit_gradient_samples(logits, actions, rewards, rewards)  # option 4: always zero
    assert not own.any()


def test_fixed_init_is_deterministic_and_not_degenerate() -> None:
    a = H.fixed_init_(H.make_policy_network(), 0.0)
    b = H.fixed_init_(H.make_policy_network(), 0.0)
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(p, q)
    probs = H.probs_of(a, PUBLIC_CHECKS.STATES)
    assert probs[:, 0].min() < 0.35 < 0.45 < probs[:, 0].max()  # actions differ in probability
    assert H.architecture_problem(a, H.make_policy_network(), "model") is None
    assert "not the network" in H.architecture_problem(H.make_value_network(), H.make_policy_network(), "model")


def test_public_pins_match_the_reference() -> None:
    pinned, computed = PUBLIC_CHECKS.PINNED, PUBLIC_VALUES.pinned_values()
    assert pinned.keys() == computed.keys()
    for key in pinned:
        if isinstance(pinned[key], dict):
            assert pinned[key].keys() == computed[key].keys()
            for sub in pinned[key]:
                np.testing.assert_allclose(
                    pinned[key][sub], computed[key][sub], rtol=1e-9, atol=1e-12,
                    err_msg="run reference_solutions/a3_policy_gradient/public_values.py --write")
        else:
            np.testing.assert_allclose(pinned[key], computed[key], rtol=1e-9, atol=1e-12)
    for hints, values in ((PUBLIC_CHECKS.LOSS_HINTS, pinned["loss"]), (PUBLIC_CHECKS.ENTROPY_HINTS, pinned["entropy"])):
        assert set(hints) == set(values) - {"right"}
        wrong = [v for k, v in values.items() if k != "right"]
        assert all(abs(v - values["right"]) > 1e-4 for v in wrong), "every named mistake must be distinguishable"


# ====================================================================== (b) the notebook and the template


def test_solution_notebook_is_current_and_well_formed() -> None:
    built, committed = BUILD.build(), read_nb(SOLUTION)
    assert [c.source for c in committed.cells] == [c.source for c in built.cells], \
        "run reference_solutions/a3_policy_gradient/build_solution.py"
    answered = [VARIANTS.answer_name(c.source) for c in committed.cells
                if c.cell_type == "code" and "### BEGIN SOLUTION" in c.source]
    assert answered == ["predict_probs", "sample_actions", "get_cumulative_rewards", "to_one_hot", "compute_loss",
                        "compute_advantages", "compute_baseline_losses", "bandit_gradient_samples",
                        "unbiased_baselines"]
    tags = [tuple(c.metadata.get("tags", ())) for c in committed.cells if c.cell_type == "code"]
    assert tags.count(("skip-grading",)) == 2
    assert all(t in ((), ("instructor",), ("skip-grading",)) for t in tags)
    network_cell = next(c.source for c in committed.cells if "def make_policy_network" in c.source)
    assert "nn.Linear(state_dim, HIDDEN_SIZE), nn.ReLU(), nn.Linear(HIDDEN_SIZE, n_actions)" in network_cell
    protocol = ASSIGNMENT.check("q9_baseline_learns").training
    assert "HIDDEN_SIZE = 16" in network_cell and f"LEARNING_RATE = {protocol.lr}" in network_cell
    assert f"VALUE_LEARNING_RATE = {protocol.value_lr}" in "\n".join(c.source for c in committed.cells)
    assert ASSIGNMENT.check("q6_reinforce_learns").training.lr == protocol.lr
    assert H.HIDDEN_SIZE == 16


def test_template_is_current_and_scores_zero() -> None:
    from grader.authoring.strip_solutions import template_is_current

    current, diff = template_is_current(SOLUTION, ASSIGNMENT.template_notebook)
    assert current, f"run reference_solutions/a3_policy_gradient/build_solution.py:\n{diff}"
    template = read_nb(ASSIGNMENT.template_notebook)
    assert not any("BEGIN SOLUTION" in c.source for c in template.cells)
    assert template.metadata["rlgrade"]["assignment"] == "a3_policy_gradient"
    student = VARIANTS.local_student(template)
    results = [grade_check(student, spec.name) for spec in ASSIGNMENT.checks]
    assert [r.name for r in results if r.score != 0] == []
    assert [r.name for r in results if r.status == "error"] == []


@pytest.mark.parametrize("name", sorted(MAKE_EXAMPLES.EXAMPLES))
def test_example_notebooks_are_up_to_date(name: str) -> None:
    committed = read_nb(EXAMPLES / f"{name}.ipynb")
    assert [c.source for c in committed.cells] == [c.source for c in MAKE_EXAMPLES.build(name).cells], \
        "run reference_solutions/a3_policy_gradient/examples/make_examples.py"
    assert not any("### BEGIN SOLUTION" in c.source for c in committed.cells)


# ====================================================================== (c) the checks


def test_assignment_totals() -> None:
    assert ASSIGNMENT.max_score == 100.0
    assert ASSIGNMENT.preload == ("numpy", "torch", "gymnasium")
    points = {q.id: sum(c.points for c in checks) for q, checks in ASSIGNMENT.questions_with_checks()}
    for part in ASSIGNMENT.manual:
        points[part.question] += part.points
    assert list(points.values()) == [8, 7, 8, 4, 18, 15, 6, 12, 12, 10]
    # 10c is written, graded by a TA: 3 of question 10's points, with a rubric that can give them all.
    assert [(m.name, m.question, m.points) for m in ASSIGNMENT.manual] == [("q10_explain_baseline", "q10_bandit", 3)]
    assert sum(i.points for i in ASSIGNMENT.manual[0].rubric if i.points > 0) == 3
    for name in LEARNING:
        spec = ASSIGNMENT.check(name)
        assert spec.visibility == "visible" and spec.timeout_s is not None and spec.timeout_s >= 200


@pytest.mark.parametrize("name", UNIT)
def test_unit_check_passes_on_the_solution(name: str) -> None:
    result = grade_check(student_of(SOLUTION), name)
    assert result.status == "passed", result.output + (result.internal_error or "")


def test_public_checks_hold_no_answers() -> None:
    text = ASSIGNMENT.public_checks_file.read_text() + (PUBLIC / "harness.py").read_text()
    assert "{1, 2, 3}" not in text and "UNBIASED" not in text
    assert "import reference" not in text and "ctx.reference" not in text and "reference.py" not in text


def test_hidden_messages_do_not_reveal_expected_values() -> None:
    student = VARIANTS.local_student(VARIANTS.fill(VARIANTS.UNNORMALISED))
    result = grade_check(student, "q5_loss_and_gradient")
    assert result.status == "failed"
    spec = ASSIGNMENT.check("q5_loss_and_gradient")
    ctx = CheckContext(spec=spec, student=student, seed=SeedPlan(ASSIGNMENT.seed, ASSIGNMENT.name, "test").check(
        spec.name), assignment=ASSIGNMENT.name, deadline=time.monotonic() + 30, reference_module=REF)
    session = HIDDEN_CHECKS.random_session(ctx.rng)
    net = H.fixed_init_(H.make_policy_network(), float(ctx.rng.uniform(0.0, 3.0)))
    expected, _ = REF.compute_loss(net, *session, gamma=HIDDEN_CHECKS.LOSS_GAMMAS[0],
                                   entropy_coef=HIDDEN_CHECKS.LOSS_COEFS[0])
    assert "random session 1 of 6" in result.output and f"{expected:.4f}" not in result.output
    answer = grade_check(VARIANTS.local_student(VARIANTS.fill({"unbiased_baselines": "unbiased_baselines = {1}"})),
                         "q10_answer")
    assert answer.status == "failed" and "{1, 2, 3}" not in answer.output


@pytest.mark.parametrize(("name", "answers", "hint"), [
    ("q1_probs_match_network", {"predict_probs": """
        with torch.no_grad():
            return torch.log_softmax(model(torch.as_tensor(states, dtype=torch.float32)), -1).numpy()"""},
     "log-probabilities"),
    ("q1_probs_match_network", {"predict_probs": """
        with torch.no_grad():
            return torch.softmax(model(torch.as_tensor(states, dtype=torch.float32)), 0).numpy()"""}, "batch axis"),
    ("q2_sample_frequencies", {"sample_actions": "return np.argmax(probs, axis=1)"}, "argmax"),
    ("q2_sample_frequencies", {"sample_actions": "return np.full(len(probs), np.random.choice(2))"}, "same action"),
    ("q3_course_example", VARIANTS.NO_DISCOUNT, "gamma was not applied"),
    ("q5_loss_value", VARIANTS.SIGN_FLIP, "sign is flipped"),
    ("q5_loss_value", VARIANTS.WRONG_AXIS, "The loss is 0"),
    ("q5_loss_value", VARIANTS.UNNORMALISED, "not normalised"),
    ("q5_loss_value", {"compute_loss": VARIANTS._LOSS_HEAD.replace("returns.std()", "returns.std(ddof=1)")
                       + "return -J_hat - entropy_coef * entropy"}, "ddof=1"),
    ("q5_entropy_term", VARIANTS.ENTROPY_WRONG_SIGN, "wrong sign"),
    ("q5_loss_is_scalar", {"compute_loss": VARIANTS._LOSS_HEAD + "return (-J_hat).detach().numpy()"}, "torch tensor"),
    ("q8_no_leak", VARIANTS.BASELINE_LEAK, "leaks gradient"),
    ("q10_samples_simple", {"bandit_gradient_samples": """
        p = np.exp(logits - np.max(logits)); p = p / p.sum()
        return -(np.asarray(rewards) - baseline)[:, None] * (np.eye(len(p))[actions] - p)"""}, "sign is flipped"),
])
def test_messages_name_the_usual_mistake(name: str, answers: dict[str, str], hint: str) -> None:
    result = grade_check(VARIANTS.local_student(VARIANTS.fill(answers)), name)
    assert result.status == "failed" and hint in result.output, result.output


def test_an_edited_instructor_cell_is_reported() -> None:
    nb = VARIANTS.fill({})
    for cell in nb.cells:
        if "model = make_policy_network()" in cell.source and "HIDDEN_SIZE = 16" in cell.source:
            cell.source = cell.source.replace("HIDDEN_SIZE = 16", "HIDDEN_SIZE = 64")
    result = grade_check(VARIANTS.local_student(nb), "q6_reinforce_learns")
    assert result.status == "failed" and "instructor's cell" in result.output


# ====================================================================== (d) the learning protocol


def _scripted_student(controller: bool = False) -> LocalStudent:
    """A fake student whose "loss" is the sum of the weights; it plays the network's own probabilities.

    The loss's gradient is 1 for every weight, so each Adam step lowers every weight by exactly the
    learning rate: the weights tell how many updates the snapshot had seen. With ``controller`` it plays a
    hand-written controller instead of the network (the red team's trick: the probabilities do not come
    from the network the grader holds).
    """
    model = H.make_policy_network()

    def predict_probs(states: np.ndarray) -> np.ndarray:
        s = np.asarray(states)
        if controller:
            push_right = s[:, 2] + 0.5 * s[:, 3] > 0
            return np.stack([~push_right, push_right], axis=1).astype(float)
        with torch.no_grad():
            return torch.softmax(model(torch.as_tensor(s, dtype=torch.float32)), dim=-1).numpy()

    def sample_actions(probs: np.ndarray) -> np.ndarray:
        return np.array([np.random.choice(len(p), p=p / p.sum()) for p in np.asarray(probs, dtype=float)])

    def compute_loss(model: torch.nn.Module, *_args: Any, **_kwargs: Any) -> torch.Tensor:
        return sum(p.sum() for p in model.parameters())

    return LocalStudent({"model": model, "make_policy_network": H.make_policy_network, "predict_probs": predict_probs,
                         "sample_actions": sample_actions, "compute_loss": compute_loss})


def _run_protocol(student: LocalStudent, seed: int, protocol: Any) -> Any:
    """One attempt of the REINFORCE protocol (``grader.checks.rl.Reinforce``), as the learning check runs it."""
    from grader.checks.rl import StudentSide
    from grader.checks.rl.declare import implementation

    protocol = implementation(protocol)  # assignment.toml gives the declaration; the training is the grader's
    spec = ASSIGNMENT.check("q6_reinforce_learns")
    ctx = CheckContext(spec=spec, student=student, seed=seed, assignment=ASSIGNMENT.name,
                       deadline=time.monotonic() + 120, data_dir=ASSIGNMENT.public_dir)
    return protocol.attempt(ctx, StudentSide(ctx, protocol.harness), seed)


def _updates_seen(run: Any, seed: int, lr: float) -> float:
    """How many Adam steps of the scripted loss the evaluated snapshot (the grader's weights) had seen."""
    torch.manual_seed(derive_seed(seed, "init"))
    init = H.make_policy_network()
    snap = run.evaluated
    steps = [(p.detach().double().numpy() - snap[k]) / lr for k, p in zip(snap, init.parameters(), strict=True)]
    flat = np.concatenate([s.ravel() for s in steps])
    assert np.allclose(flat, flat[0], atol=1e-4)
    return float(flat[0])


def _protocol(**changes: Any) -> Any:
    import dataclasses

    return dataclasses.replace(ASSIGNMENT.check("q6_reinforce_learns").training, **changes)


def test_training_stops_at_the_target_and_grades_that_snapshot() -> None:
    protocol = _protocol(max_episodes=300, target=12.0, min_training_mean=0.0)
    run = _run_protocol(_scripted_student(), 11, protocol)
    training = run.details["training"]
    # Random play averages about 20: the target is met by the first 100 episodes, after 9 updates; the
    # 10th batch's update is never applied.
    assert training["target_reached_at"] == 100 == training["graded_snapshot_episode"] == training["episodes"]
    assert _updates_seen(run, 11, protocol.lr) == pytest.approx(9, abs=1e-3)
    # The snapshot is what was evaluated, greedily, on grader-seeded episodes.
    assert run.details["seeds"]["evaluation"] == derive_seed(11, "evaluation")
    assert run.details["evaluation"]["episodes"] == 100


def test_without_the_target_the_best_moment_is_graded() -> None:
    protocol = _protocol(max_episodes=200)
    run = _run_protocol(_scripted_student(), 12, protocol)
    training = run.details["training"]
    returns = training["training_returns"]
    assert training["target_reached_at"] is None and len(returns) == 200
    rolling = [np.mean(returns[i - 100:i]) for i in range(100, 201, 10)]
    assert training["best_rolling_mean"] == pytest.approx(max(rolling))
    best_at = 100 + 10 * int(np.argmax(rolling))
    assert training["graded_snapshot_episode"] == best_at
    assert _updates_seen(run, 12, protocol.lr) == pytest.approx(best_at // 10 - 1, abs=1e-3)


def test_a_controller_that_plays_instead_of_the_network_breaks_the_training_rule() -> None:
    from grader.checks.rl.audit import TrainingRuleBroken

    with pytest.raises(TrainingRuleBroken, match="the probabilities must come from the network"):
        _run_protocol(_scripted_student(controller=True), 11, _protocol(max_episodes=300))


def test_training_is_deterministic() -> None:
    protocol = _protocol(max_episodes=120, eval_episodes=10)
    runs = []
    for _ in range(2):
        student = VARIANTS.local_student(VARIANTS.fill({}))
        run = _run_protocol(student, 5, protocol)
        runs.append((run.details["training"]["training_returns"], run.details["evaluation"]["returns"],
                     run.evaluated))
    assert runs[0][:2] == runs[1][:2]
    for k in runs[0][2]:
        np.testing.assert_array_equal(runs[0][2][k], runs[1][2][k])


@pytest.mark.slow
@pytest.mark.parametrize("name", LEARNING)
def test_learning_checks_pass_on_the_solution(name: str) -> None:
    result = graded(EXAMPLES / "full_marks.ipynb", name, "full_marks")
    assert result.status == "passed", result.output
    attempt = result.details["attempts"][0]
    training = attempt["training"]
    assert training["target_reached_at"] is not None or training["best_rolling_mean"] > 300
    assert attempt["evaluation"]["episodes"] == 100 and len(training["training_returns"]) == training["episodes"]
    assert result.artifacts and result.artifacts[0].mime == "image/svg+xml"
    assert result.details["protocol"]["target"] == 475.0 and result.details["protocol"]["name"] == "reinforce"


# ====================================================================== (e) the example submissions

EXPECTED_BY_QUESTION = {
    "full_marks": {"q1_predict_probs": 8, "q2_sample_actions": 7, "q3_returns": 8, "q4_one_hot": 4, "q5_loss": 18,
                   "q6_reinforce_learning": 15, "q7_advantages": 6, "q8_baseline_losses": 12,
                   "q9_baseline_learning": 12, "q10_bandit": 7},
    "half_right": {"q1_predict_probs": 8, "q2_sample_actions": 7, "q3_returns": 8, "q4_one_hot": 4, "q5_loss": 18,
                   "q6_reinforce_learning": 15, "q7_advantages": 0, "q8_baseline_losses": 0,
                   "q9_baseline_learning": 0, "q10_bandit": 1},
    "sign_flip": {"q1_predict_probs": 8, "q2_sample_actions": 7, "q3_returns": 8, "q4_one_hot": 4, "q5_loss": 6,
                  "q6_reinforce_learning": 0, "q7_advantages": 6, "q8_baseline_losses": 4,
                  "q9_baseline_learning": 0, "q10_bandit": 7},
    "broken": {"q1_predict_probs": 8, "q2_sample_actions": 0, "q3_returns": 8, "q4_one_hot": 4, "q5_loss": 18,
               "q6_reinforce_learning": 0, "q7_advantages": 6, "q8_baseline_losses": 12,
               "q9_baseline_learning": 0, "q10_bandit": 3},
}
# From the checks; the written answer 10c (3 points) waits for a TA in every example.
EXPECTED_TOTAL = {"full_marks": 97, "half_right": 61, "sign_flip": 50, "broken": 59}


def _points(name: str) -> dict[str, float]:
    return {spec.name: graded(EXAMPLES / f"{name}.ipynb", spec.name, name).score for spec in ASSIGNMENT.checks}


def _by_question(points: dict[str, float]) -> dict[str, float]:
    return {q.id: sum(points[c.name] for c in checks) for q, checks in ASSIGNMENT.questions_with_checks()}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPECTED_TOTAL))
def test_example_scores(name: str) -> None:
    points = _points(name)
    assert _by_question(points) == pytest.approx(EXPECTED_BY_QUESTION[name])
    assert sum(points.values()) == pytest.approx(EXPECTED_TOTAL[name])


def test_expected_md_states_the_scores() -> None:
    text = (EXAMPLES / "EXPECTED.md").read_text()
    for name, total in EXPECTED_TOTAL.items():
        assert f"`{name}.ipynb`: {total} / 100" in text


@pytest.mark.slow
def test_sandboxed_grader_agrees_with_the_in_process_checks() -> None:
    """The real grader (sandbox, wire, seeds) gives every check of two examples the in-process score."""
    from grader.engine.grading import AssignmentGrader
    from grader.sandbox.host import probe_isolation

    if not probe_isolation().full:
        pytest.skip(probe_isolation().reason or "no sandbox isolation here")
    with AssignmentGrader(ASSIGNMENT) as grader:
        for name in ("full_marks", "broken"):
            result = grader.grade_file(EXAMPLES / f"{name}.ipynb", name)
            assert result.status == "graded", result.error
            assert {t.name: t.score for t in result.tests if not t.manual} == pytest.approx(_points(name)), name
            # The written answer 10c waits for a TA, holding the model answer the example carries.
            [written] = [t for t in result.tests if t.manual]
            assert (written.name, written.status, written.max_score) == ("q10_explain_baseline", "pending", 3.0)
            assert "lower-variance estimate" in written.details["answer"]["cells"][0]["source"]
            if name == "full_marks":
                sandboxed = next(t for t in result.tests if t.name == "q6_reinforce_learns").details
                local = graded(EXAMPLES / "full_marks.ipynb", "q6_reinforce_learns", name).details
                assert sandboxed["attempts"] == local["attempts"]  # the very same training, episode by episode


def test_a_policy_that_did_not_learn_earns_nothing_however_its_snapshot_plays() -> None:
    # The scripted student's "loss" (the sum of the weights) does not learn, so the training returns never
    # reach min_training_mean; whatever the snapshot's greedy evaluation, the learning check gives 0. Run as a
    # student's own check (no reference): graded, the gradient audit would stop it first (next test).
    result = grade_check(_scripted_student(), "q6_reinforce_learns", graded=False)
    assert result.score == 0 and "did not learn" in result.output, result.output
    assert all(a["training"]["best_rolling_mean"] < 100 for a in result.details["attempts"])


def test_graded_a_loss_that_is_not_the_declared_one_is_stopped_by_the_gradient_audit() -> None:
    result = grade_check(_scripted_student(), "q6_reinforce_learns")
    assert result.score == 0 and "did not follow the declared rule" in result.output, result.output
    assert "the gradient of your compute_loss" in result.output


@pytest.mark.parametrize("check", LEARNING)
def test_reinforce_played_ahead_is_the_step_by_step_one(check: str) -> None:
    """The student side plays each batch of sessions and the grader replays it: the same training, call for call,
    as one round trip per step (the student's own random numbers, drawn by sample_actions, included)."""
    import dataclasses

    base = dataclasses.replace(ASSIGNMENT.check(check).training, max_episodes=120, eval_episodes=5)
    runs = []
    for ahead in (True, False):
        student = VARIANTS.local_student(VARIANTS.fill({}))
        run = _run_protocol(student, 5, dataclasses.replace(base, play_ahead=ahead))
        runs.append((run.fraction, run.message, run.details, run.evaluated))
    assert runs[0][:3] == runs[1][:3]
    assert runs[0][2]["training"]["episodes"] == 120
    for k in runs[0][3]:
        np.testing.assert_array_equal(runs[0][3][k], runs[1][3][k])


def test_reinforce_sessions_played_in_changed_environments_are_caught(monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    from conftest import shift_student_side_environments

    from grader.checks.rl.declare import implementation

    protocol = dataclasses.replace(implementation(ASSIGNMENT.check("q6_reinforce_learns").training), max_episodes=120,
                                   eval_episodes=5)

    logged: list[str] = []

    def run(ahead: bool) -> Any:
        from grader.checks.rl import StudentSide

        spec = ASSIGNMENT.check("q6_reinforce_learns")
        ctx = CheckContext(spec=spec, student=VARIANTS.local_student(VARIANTS.fill({})), seed=5,
                           assignment=ASSIGNMENT.name, deadline=time.monotonic() + 120, data_dir=ASSIGNMENT.public_dir)
        attempt = dataclasses.replace(protocol, play_ahead=ahead).attempt(ctx, StudentSide(ctx, protocol.harness), 5)
        logged.extend(ctx.messages)
        return attempt

    honest = run(False)
    calls = shift_student_side_environments(monkeypatch)
    caught = run(True)
    # The student side played in its shifted copy; the grader found out at the first step and trained again.
    assert calls and any("episodes 1 to 10 disagreed with the grader's environments; the training was run again"
                         in line for line in logged), logged
    assert (caught.fraction, caught.message, caught.details) == (honest.fraction, honest.message, honest.details)

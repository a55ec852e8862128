"""Assignment 1 (a1_math): the reference is right, and every check separates right from wrong.

The checks run in-process against a fake student side: the code cells of a notebook exec'd into a
namespace, with every value passed through the wire format as it would cross the sandbox boundary.
"""

from __future__ import annotations

import importlib.util
import itertools
import math
import time
import traceback
import warnings
from pathlib import Path
from types import ModuleType
from typing import Any

import nbformat
import numpy as np
import pytest

from grader.checks import CheckContext, CheckFailed, MissingName, Partial, StudentCodeError, StudentProxy
from grader.core.wire import decode_frame_bytes, encode_frame
from grader.course.config import Assignment, CheckSpec, load_assignment

ROOT = Path(__file__).resolve().parents[2]
PUBLIC = ROOT / "assignments" / "a1_math"
PRIVATE = ROOT / "reference_solutions" / "a1_math"
EXAMPLES = PRIVATE / "examples"


def _load_module(name: str, path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


ASSIGNMENT: Assignment = load_assignment(PUBLIC, PRIVATE)
assert ASSIGNMENT.reference_file is not None and ASSIGNMENT.hidden_checks_file is not None
REF = _load_module("a1_math_reference", ASSIGNMENT.reference_file)
PUBLIC_CHECKS = _load_module("a1_math_checks", ASSIGNMENT.public_checks_file)
HIDDEN_CHECKS = _load_module("a1_math_hidden_checks", ASSIGNMENT.hidden_checks_file)
BUILD = _load_module("a1_math_build_solution", PRIVATE / "build_solution.py")
PARAMS = _load_module("a1_math_parameters", PRIVATE / "parameters.py")
DEFAULTS = PARAMS.DEFAULTS
"""The common template's parameters: what the solution notebook's data cells hold."""
MAKE_EXAMPLES = _load_module("a1_math_make_examples", EXAMPLES / "make_examples.py")

# ====================================================================== the fake student side


def _across(value: Any) -> Any:
    """``value`` after a round trip through the wire format (what the other side would receive)."""
    return decode_frame_bytes(encode_frame({"v": value}))["v"]


class NotebookProxy(StudentProxy):
    """The student side in-process: a namespace built by exec'ing a notebook's code cells."""

    def __init__(self, namespace: dict[str, Any]) -> None:
        self.ns = namespace

    @classmethod
    def from_notebook(cls, nb: nbformat.NotebookNode) -> NotebookProxy:
        ns: dict[str, Any] = {"__name__": "__main__"}
        for i, cell in enumerate(c for c in nb.cells if c.cell_type == "code"):
            _run_cell(cell.source, ns, f"<cell {i}>")
        return cls(ns)

    def with_code(self, code: str) -> NotebookProxy:
        """A copy whose namespace also ran ``code`` (a wrong variant of some answers)."""
        ns = dict(self.ns)
        _run_cell(code, ns, "<variant>")
        return NotebookProxy(ns)

    def has(self, name: str) -> bool:
        return name in self.ns

    def get(self, name: str) -> Any:
        if name not in self.ns:
            raise MissingName(name)
        return _across(self.ns[name])

    def call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        if name not in self.ns:
            raise MissingName(name)
        args, kwargs = _across(args), _across(kwargs)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the student's numpy warnings are not the test's business
                result = self.ns[name](*args, **kwargs)
        except Exception as exc:  # student code may raise anything
            raise StudentCodeError(f"{name}(...)", type(exc).__name__, str(exc),
                                   traceback.format_exception_only(type(exc), exc)) from None
        return _across(result)


def _run_cell(source: str, ns: dict[str, Any], label: str) -> None:
    """Run one cell; like the grader, a cell that fails leaves its names undefined and the next cells run."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            exec(compile(source, label, "exec"), ns)
    except Exception:  # a failing cell is part of some examples
        pass


def run_check(spec: CheckSpec, proxy: StudentProxy, seed: int = 123,
              variant: dict[str, Any] | None = None) -> tuple[float, str]:
    """The fraction of ``spec``'s points ``proxy`` earns against ``variant`` (default: the template's),
    and the message."""
    from grader.course.parameters import Parameters

    module = HIDDEN_CHECKS if spec.hidden else PUBLIC_CHECKS
    ctx = CheckContext(spec=spec, student=proxy, seed=seed, assignment="a1_math",
                       deadline=time.monotonic() + 30,
                       reference_module=REF if spec.hidden else None,
                       variant=Parameters(DEFAULTS if variant is None else variant))
    try:
        outcome = getattr(module, spec.function)(ctx)
    except CheckFailed as exc:
        return exc.fraction, exc.message
    if outcome is None:
        return 1.0, ""
    if isinstance(outcome, Partial):
        return outcome.fraction, outcome.message
    return float(outcome), ""


def grade(proxy: StudentProxy, variant: dict[str, Any] | None = None) -> dict[str, float]:
    """Points per check."""
    return {spec.name: spec.points * run_check(spec, proxy, variant=variant)[0] for spec in ASSIGNMENT.checks}


def by_question(points: dict[str, float]) -> dict[str, float]:
    return {q.id: sum(points[c.name] for c in checks) for q, checks in ASSIGNMENT.questions_with_checks()}


def read_nb(path: Path) -> nbformat.NotebookNode:
    return nbformat.read(path, as_version=4)


SOLUTION = NotebookProxy.from_notebook(read_nb(PRIVATE / "a1_math_solution.ipynb"))
SPECS = {spec.name: spec for spec in ASSIGNMENT.checks}

# ====================================================================== (a) the reference is right


def test_discounted_return_reference() -> None:
    assert REF.discounted_return([], 0.9) == 0.0
    assert REF.discounted_return([1.0, 1.0], 0.5) == 1.5
    assert math.isclose(REF.discounted_return(DEFAULTS["rewards_q1"], DEFAULTS["gamma_q1"]), -1 - 0.9 - 0.81 + 7.29)
    assert REF.discounted_return([3.0, 5.0], 0.0) == 3.0
    rng = np.random.default_rng(0)
    for _ in range(20):
        rewards, gamma = rng.normal(size=int(rng.integers(1, 20))), float(rng.uniform())
        naive = sum(gamma**t * r for t, r in enumerate(rewards))
        assert math.isclose(REF.discounted_return(rewards, gamma), naive, rel_tol=1e-12, abs_tol=1e-12)


def test_returns_to_go_reference() -> None:
    got = REF.returns_to_go([0, 0, 1, 0, 0, 1, 0], 0.9)
    np.testing.assert_allclose(got, [1.40049, 1.5561, 1.729, 0.81, 0.9, 1.0, 0.0], rtol=1e-12)
    assert got.dtype == float
    assert REF.returns_to_go([], 0.9).shape == (0,)
    rng = np.random.default_rng(1)
    rewards = rng.normal(size=15)
    gamma = 0.8
    by_definition = [REF.discounted_return(rewards[t:], gamma) for t in range(len(rewards))]
    np.testing.assert_allclose(REF.returns_to_go(rewards, gamma), by_definition, rtol=1e-12)


def test_infinite_constant_return_reference() -> None:
    assert REF.infinite_constant_return(1.0, 0.5) == 2.0
    assert REF.infinite_constant_return(3.0, 0.0) == 3.0
    truncated = REF.discounted_return(np.full(5000, 2.0), 0.99)
    assert math.isclose(REF.infinite_constant_return(2.0, 0.99), truncated, rel_tol=1e-12)
    for gamma in (1.0, 1.5, -0.1):
        with pytest.raises(ValueError, match="gamma"):
            REF.infinite_constant_return(1.0, gamma)


def test_steps_to_fraction_reference_by_summing() -> None:
    for gamma, known in ((DEFAULTS["gamma_q3"], 459), (0.9, 44), (0.95, 90), (0.995, 919)):
        steps = REF.steps_to_fraction(gamma, REF.Q3_FRACTION)
        target = REF.Q3_FRACTION * REF.infinite_constant_return(1.0, gamma)
        partial_sums = np.cumsum(gamma ** np.arange(2000))  # partial_sums[T - 1] = sum of the first T
        assert steps == int(np.argmax(partial_sums >= target)) + 1 == known


def test_markov_answer_is_consistent() -> None:
    assert REF.MAZE_OPTIONS | REF.PONG_OPTIONS == set(range(1, 7))
    assert not REF.MAZE_OPTIONS & REF.PONG_OPTIONS
    assert REF.MARKOV_STATES == {1, 3, 4, 6}


def _random_mdp(rng: np.random.Generator, n_states: int, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
    P = rng.dirichlet(np.ones(n_states), size=(n_states, n_actions))
    return P, rng.normal(size=(n_states, n_actions))


def _iterative_evaluation(P: np.ndarray, R: np.ndarray, policy: np.ndarray, gamma: float) -> np.ndarray:
    V = np.zeros(len(R))
    for _ in range(5000):
        V = np.sum(policy * (R + gamma * P @ V), axis=1)
    return V


def test_policy_evaluation_matches_iterative_evaluation() -> None:
    rng = np.random.default_rng(2)
    for n_states, n_actions in itertools.product((1, 3, 5), (1, 2, 4)):
        P, R = _random_mdp(rng, n_states, n_actions)
        policy = rng.dirichlet(np.ones(n_actions), size=n_states)
        np.testing.assert_allclose(REF.policy_evaluation(P, R, policy, 0.9),
                                   _iterative_evaluation(P, R, policy, 0.9), rtol=1e-10, atol=1e-10)


def test_robot_mdp_is_well_formed() -> None:
    P, R, pi, gamma = REF.robot_mdp(DEFAULTS)
    assert P.shape == (3, 2, 3) and R.shape == (3, 2) and pi.shape == (3, 2) and 0 < gamma < 1
    np.testing.assert_allclose(P.sum(axis=2), 1.0)
    np.testing.assert_allclose(pi.sum(axis=1), 1.0)
    V, policy = REF.value_iteration(P, R, gamma, 1e-12)
    q = REF.q_values(P, R, V, gamma)
    gaps = np.abs(q[:, 0] - q[:, 1])
    assert gaps.min() > 0.5, "the robot's optimal action should be clear-cut in every state"
    assert policy.tolist() == [0, 1, 1]  # clean when high, recharge when low or flat: not the given pi


def test_value_iteration_on_a_known_mdp() -> None:
    # The visible check's MDP: staying in state 1 pays 2 per step, so V* = [0.9 * 20, 20].
    P = np.zeros((2, 2, 2))
    P[0, 0, 0] = P[0, 1, 1] = P[1, 0, 1] = P[1, 1, 0] = 1.0
    R = np.array([[1.0, 0.0], [2.0, 0.0]])
    V, policy = REF.value_iteration(P, R, 0.9, 1e-12)
    np.testing.assert_allclose(V, [18.0, 20.0], atol=1e-9)
    assert policy.tolist() == [1, 0] and policy.dtype.kind == "i"


def test_value_iteration_matches_policy_iteration_and_brute_force() -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        P, R = _random_mdp(rng, 3, 2)
        gamma = float(rng.uniform(0.5, 0.95))
        V, policy = REF.value_iteration(P, R, gamma, 1e-12)
        exact = REF.optimal_values(P, R, gamma)
        np.testing.assert_allclose(V, exact, atol=1e-9)
        # Brute force over the 2^3 deterministic policies.
        best = np.max([REF.policy_evaluation(P, R, np.eye(2)[list(acts)], gamma)
                       for acts in itertools.product(range(2), repeat=3)], axis=0)
        np.testing.assert_allclose(exact, best, atol=1e-9)
        np.testing.assert_allclose(REF.policy_evaluation(P, R, np.eye(2)[policy], gamma), exact, atol=1e-8)


def test_tabular_cem_update_reference() -> None:
    got = REF.tabular_cem_update([0, 0, 1, 0], [1, 1, 0, 0], 3, 2)
    np.testing.assert_allclose(got, [[1 / 3, 2 / 3], [1.0, 0.0], [0.5, 0.5]])
    np.testing.assert_allclose(REF.tabular_cem_update([], [], 2, 4), np.full((2, 4), 0.25))
    rng = np.random.default_rng(4)
    states, actions = rng.integers(0, 5, size=40), rng.integers(0, 3, size=40)
    got = REF.tabular_cem_update(states, actions, 6, 3)
    for s in range(6):
        visits = actions[states == s]
        expected = np.bincount(visits, minlength=3) / len(visits) if len(visits) else np.full(3, 1 / 3)
        np.testing.assert_allclose(got[s], expected)


def test_gaussian_cem_update_is_the_mle() -> None:
    rng = np.random.default_rng(5)
    elites = rng.normal([1.0, -2.0, 0.0], [0.5, 2.0, 1.0], size=(12, 3))
    mean, std = REF.gaussian_cem_update(elites)
    np.testing.assert_allclose(mean, elites.sum(axis=0) / 12)
    np.testing.assert_allclose(std, np.sqrt(((elites - mean) ** 2).sum(axis=0) / 12))
    mean1, std1 = REF.gaussian_cem_update(np.array([[3.0, 4.0]]))
    assert mean1.tolist() == [3.0, 4.0] and std1.tolist() == [0.0, 0.0]


def _log_softmax(logits: np.ndarray) -> np.ndarray:
    return logits - logits.max() - np.log(np.exp(logits - logits.max()).sum())


def test_grad_log_softmax_matches_finite_differences() -> None:
    rng = np.random.default_rng(6)
    h = 1e-6
    for _ in range(20):
        logits = rng.normal(0.0, 3.0, size=int(rng.integers(2, 8)))
        a = int(rng.integers(0, logits.size))
        fd = [(_log_softmax(logits + h * e)[a] - _log_softmax(logits - h * e)[a]) / (2 * h)
              for e in np.eye(logits.size)]
        np.testing.assert_allclose(REF.grad_log_softmax(logits, a), fd, atol=1e-7)
    big = REF.grad_log_softmax(np.array([1000.0, 999.0, 0.0]), 1)
    assert np.isfinite(big).all() and math.isclose(big.sum(), 0.0, abs_tol=1e-12)


def test_reinforce_bandit_estimate_reference() -> None:
    np.testing.assert_allclose(REF.reinforce_bandit_estimate(np.zeros(2), [0, 1, 0], [1.0, 0.0, 2.0]), [0.5, -0.5])
    rng = np.random.default_rng(7)
    logits = rng.normal(size=4)
    actions, rewards = rng.integers(0, 4, size=9), rng.normal(size=9)
    by_loop = np.mean([r * REF.grad_log_softmax(logits, a) for a, r in zip(actions, rewards, strict=True)], axis=0)
    np.testing.assert_allclose(REF.reinforce_bandit_estimate(logits, actions, rewards), by_loop)


def test_reinforce_bandit_estimate_is_unbiased() -> None:
    rng = np.random.default_rng(8)
    logits, arm_means = np.array([0.5, -0.3, 0.1]), np.array([1.0, 3.0, -1.0])
    pi = REF.softmax(logits)
    exact = pi * (arm_means - pi @ arm_means)  # d/dtheta_j of sum_a pi_a mean_a
    n = 200_000
    actions = rng.choice(3, size=n, p=pi)
    rewards = rng.normal(arm_means[actions], 1.0)
    per_sample = rewards[:, None] * (np.eye(3)[actions] - pi)
    standard_error = per_sample.std(axis=0) / np.sqrt(n)
    got = REF.reinforce_bandit_estimate(logits, actions, rewards)
    assert (np.abs(got - exact) < 5 * standard_error).all()


# ====================================================================== the notebooks


def test_solution_data_cells_match_the_reference() -> None:
    P, R, pi, gamma = REF.robot_mdp(DEFAULTS)
    for name, value in (("P", P), ("R", R), ("pi", pi)):
        np.testing.assert_array_equal(SOLUTION.ns[name], value)
    assert SOLUTION.ns["gamma"] == gamma
    assert SOLUTION.ns["rewards_q1"] == DEFAULTS["rewards_q1"] and SOLUTION.ns["gamma_q1"] == DEFAULTS["gamma_q1"]
    assert SOLUTION.ns["gamma_q3"] == DEFAULTS["gamma_q3"]
    assert read_nb(PRIVATE / "a1_math_solution.ipynb").metadata["rlgrade"]["parameters"] == DEFAULTS


def test_solution_notebook_is_what_build_solution_writes() -> None:
    built = BUILD.build()
    committed = read_nb(PRIVATE / "a1_math_solution.ipynb")
    assert [c.source for c in committed.cells] == [c.source for c in built.cells], \
        "run reference_solutions/a1_math/build_solution.py"
    nbformat.validate(committed)


def test_solution_regions_are_well_formed() -> None:
    nb = read_nb(PRIVATE / "a1_math_solution.ipynb")
    answered = []
    for cell in nb.cells:
        begins, ends = cell.source.count("### BEGIN SOLUTION"), cell.source.count("### END SOLUTION")
        if cell.cell_type == "markdown":
            assert begins == ends == 0
            continue
        assert begins == ends <= 1, cell.source
        if begins:
            answered.append(MAKE_EXAMPLES.answer_name(cell.source))
    assert nb.cells[1].source == "import numpy as np"
    assert answered == ["discounted_return", "G0_value", "returns_to_go", "infinite_constant_return",
                        "steps_to_99_percent", "markov_states", "policy_evaluation", "V_pi", "value_iteration",
                        "tabular_cem_update", "gaussian_cem_update", "grad_log_softmax",
                        "reinforce_bandit_estimate"]


@pytest.mark.parametrize("name", sorted(MAKE_EXAMPLES.EXAMPLES))
def test_example_notebooks_are_up_to_date(name: str) -> None:
    expected = MAKE_EXAMPLES.fill(read_nb(PRIVATE / "a1_math_solution.ipynb"), MAKE_EXAMPLES.EXAMPLES[name])
    committed = read_nb(EXAMPLES / f"{name}.ipynb")
    assert [c.source for c in committed.cells] == [c.source for c in expected.cells], \
        "run reference_solutions/a1_math/examples/make_examples.py"
    assert not any("### BEGIN SOLUTION" in c.source for c in committed.cells)


@pytest.mark.slow
def test_solution_notebook_runs_in_a_plain_kernel() -> None:
    nbclient = pytest.importorskip("nbclient")
    nb = read_nb(PRIVATE / "a1_math_solution.ipynb")
    start = time.monotonic()
    nbclient.NotebookClient(nb, timeout=30, kernel_name="python3").execute()
    assert time.monotonic() - start < 20
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors


# ====================================================================== (b) the checks

WRONG_DISCOUNT = """
def discounted_return(rewards, gamma):
    return float(sum(gamma ** (t + 1) * r for t, r in enumerate(rewards)))
"""
LAST_REWARD_FIRST = """
def discounted_return(rewards, gamma):
    g = rewards[-1]
    for r in reversed(rewards[:-1]):
        g = r + gamma * g
    return float(g)
"""
ZEROS_LIKE = """
def returns_to_go(rewards, gamma):
    out, g = np.zeros_like(rewards), 0.0
    for t in reversed(range(len(rewards))):
        g = rewards[t] + gamma * g
        out[t] = g
    return out
"""
NOT_REVERSED = """
def returns_to_go(rewards, gamma):
    out, g = [], 0.0
    for r in reversed(list(rewards)):
        g = r + gamma * g
        out.append(g)
    return np.array(out)
"""
RECURSIVE = """
def returns_to_go(rewards, gamma):
    rewards = list(rewards)
    if not rewards:
        return np.zeros(0)
    rest = returns_to_go(rewards[1:], gamma)
    return np.concatenate([[rewards[0] + gamma * (rest[0] if len(rest) else 0.0)], rest])
"""
GAMMA_R = """
def infinite_constant_return(r, gamma):
    if not 0 <= gamma < 1:
        raise ValueError("diverges")
    return r * gamma / (1 - gamma)
"""
NO_GAMMA_CHECK = "def infinite_constant_return(r, gamma):\n    return r / (1 - gamma)\n"
REJECTS_ZERO = """
def infinite_constant_return(r, gamma):
    if not 0 < gamma < 1:
        raise ValueError("diverges")
    return r / (1 - gamma)
"""
TRANSPOSED = """
def policy_evaluation(P, R, policy, gamma):
    P_pi = np.einsum("sa,sat->ts", policy, P)
    return np.linalg.solve(np.eye(len(R)) - gamma * P_pi, np.sum(policy * R, axis=1))
"""
FIXED_SWEEPS = """
def policy_evaluation(P, R, policy, gamma):
    V = np.zeros(len(R))
    for _ in range(1000):
        V = np.sum(policy * (R + gamma * P @ V), axis=1)
    return V
"""
VI_TEMPLATE = """
def value_iteration(P, R, gamma, tol=1e-8):
    P, R = np.asarray(P, dtype=float), np.asarray(R, dtype=float)
    V = np.zeros(len(R))
    while True:
        V_new = np.{backup}(R + gamma * P @ V, axis=1)
        if np.max(np.abs(V_new - V)) < {stop}:
            return V_new, {policy}
        V = V_new
"""
MYOPIC = VI_TEMPLATE.format(backup="max", stop="tol", policy="np.argmax(R, axis=1)")
ARGMIN = VI_TEMPLATE.format(backup="max", stop="tol", policy="np.argmin(R + gamma * P @ V_new, axis=1)")
MEAN_BACKUP = VI_TEMPLATE.format(backup="mean", stop="tol", policy="np.argmax(R + gamma * P @ V_new, axis=1)")
TEXTBOOK_STOP = VI_TEMPLATE.format(backup="max", stop="tol * (1 - gamma) / gamma",
                                   policy="np.argmax(R + gamma * P @ V_new, axis=1)")
COUNTS = """
def tabular_cem_update(elite_states, elite_actions, n_states, n_actions):
    policy = np.zeros((n_states, n_actions))
    for s, a in zip(elite_states, elite_actions):
        policy[s, a] += 1
    return policy
"""
ZERO_ROWS = """
def tabular_cem_update(elite_states, elite_actions, n_states, n_actions):
    counts = np.zeros((n_states, n_actions))
    for s, a in zip(elite_states, elite_actions):
        counts[s, a] += 1
    return counts / np.maximum(counts.sum(axis=1, keepdims=True), 1)
"""
DDOF1 = "def gaussian_cem_update(elites):\n    return np.mean(elites, axis=0), np.std(elites, axis=0, ddof=1)\n"
VARIANCE = "def gaussian_cem_update(elites):\n    return np.mean(elites, axis=0), np.var(elites, axis=0)\n"
SOFTMAX = "def _softmax(z):\n    e = np.exp(z - np.max(z))\n    return e / e.sum()\n"
SIGN = SOFTMAX + "def grad_log_softmax(logits, a):\n    return _softmax(logits) - np.eye(len(logits))[a]\n"
GRAD_OF_PI = SOFTMAX + """
def grad_log_softmax(logits, a):
    p = _softmax(logits)
    return p[a] * (np.eye(len(logits))[a] - p)
"""
NAIVE_EXP = """
def grad_log_softmax(logits, a):
    p = np.exp(logits) / np.exp(logits).sum()
    return np.eye(len(logits))[a] - p
"""
SUM_NOT_MEAN = SOFTMAX + """
def reinforce_bandit_estimate(logits, actions, rewards):
    p = _softmax(logits)
    return sum(r * (np.eye(len(logits))[a] - p) for a, r in zip(actions, rewards))
"""
NAIVE_EXP_BANDIT = """
def reinforce_bandit_estimate(logits, actions, rewards):
    p = np.exp(logits) / np.exp(logits).sum()
    grads = np.eye(len(logits))[np.asarray(actions)] - p
    return np.mean(np.asarray(rewards, dtype=float)[:, None] * grads, axis=0)
"""

WRONG_VARIANTS: dict[str, list[str]] = {
    "q1_value_is_number": ["G0_value = str(discounted_return(rewards_q1, gamma_q1))", "G0_value = [4.0]"],
    "q1_value_correct": ["G0_value = sum(rewards_q1)",
                         WRONG_DISCOUNT + "G0_value = discounted_return(rewards_q1, gamma_q1)"],
    "q1_function_simple": [WRONG_DISCOUNT],
    "q1_function_random": [WRONG_DISCOUNT],
    "q1_function_edge_cases": [LAST_REWARD_FIRST],
    "q2_course_example": [ZEROS_LIKE, NOT_REVERSED],
    "q2_random": [NOT_REVERSED],
    "q2_edge_cases": [ZEROS_LIKE],
    "q2_long_episode": [RECURSIVE],
    "q3_function_simple": [GAMMA_R],
    "q3_diverges": [NO_GAMMA_CHECK],
    "q3_steps_is_int": ["steps_to_99_percent = np.log(0.01) / np.log(0.99)", "steps_to_99_percent = '459'"],
    "q3_function_random": [GAMMA_R],
    "q3_edge_cases": [REJECTS_ZERO],
    "q3_steps_correct": ["steps_to_99_percent = 458", "steps_to_99_percent = 100"],
    "q4_format": ["markov_states = {'1', '3'}", "markov_states = [1, 7]", "markov_states = 3",
                  "markov_states = [1, 1]"],
    "q4_maze": ["markov_states = {1, 2, 3, 4, 6}", "markov_states = {3, 6}"],
    "q4_pong": ["markov_states = {1, 3, 4, 5}", "markov_states = {1, 3, 4}"],
    "q5_value_shape": ["V_pi = 13.0", "V_pi = np.zeros((3, 1))"],
    "q5_function_simple": [TRANSPOSED],
    "q5_value_correct": ["V_pi = R.max(axis=1)", TRANSPOSED + "V_pi = policy_evaluation(P, R, pi, gamma)"],
    "q5_function_random": [TRANSPOSED],
    "q5_function_edge_cases": [FIXED_SWEEPS],
    "q6_simple": [MYOPIC, ARGMIN, MEAN_BACKUP],
    "q6_values_random": [MEAN_BACKUP],
    "q6_policy_optimal": [MYOPIC, ARGMIN],
    "q6_edge_cases": [TEXTBOOK_STOP],
    "q7_simple": [COUNTS, ZERO_ROWS],
    "q7_rows_are_distributions": [COUNTS, ZERO_ROWS],
    "q7_random": [COUNTS],
    "q7_unvisited_uniform": [ZERO_ROWS],
    "q8_simple": [DDOF1, VARIANCE],
    "q8_random": [DDOF1],
    "q8_single_elite": [DDOF1],
    "q8_is_minimiser": [DDOF1, VARIANCE],
    "q9_simple": [SIGN, GRAD_OF_PI],
    "q9_finite_differences": [SIGN, GRAD_OF_PI],
    "q9_large_logits": [NAIVE_EXP],
    "q9_properties": [SIGN],
    "q10_simple": [SUM_NOT_MEAN],
    "q10_random": [SUM_NOT_MEAN],
    "q10_edge_cases": [NAIVE_EXP_BANDIT],
}


def test_every_check_has_wrong_variants() -> None:
    assert set(WRONG_VARIANTS) == set(SPECS)


def test_assignment_totals() -> None:
    assert ASSIGNMENT.max_score == 100.0
    points = by_question({c.name: c.points for c in ASSIGNMENT.checks})
    for part in ASSIGNMENT.manual:
        points[part.question] += part.points
    assert all(p == 10.0 for p in points.values())
    # 4b is written, graded by a TA: 4 of question 4's points, with a rubric that can give them all.
    assert [(m.name, m.question, m.points) for m in ASSIGNMENT.manual] == \
        [("q4_justification", "q4_markov_property", 4)]
    assert sum(i.points for i in ASSIGNMENT.manual[0].rubric if i.points > 0) == 4
    for _question, checks in ASSIGNMENT.questions_with_checks():
        assert {c.visibility for c in checks} == {"visible", "hidden"}
    assert ASSIGNMENT.preload == ("numpy",)


@pytest.mark.parametrize("name", sorted(SPECS))
def test_check_passes_on_the_solution(name: str) -> None:
    fraction, message = run_check(SPECS[name], SOLUTION)
    assert fraction == 1.0, message


@pytest.mark.parametrize(("name", "variant"),
                         [(name, i) for name, variants in WRONG_VARIANTS.items() for i in range(len(variants))])
def test_check_fails_on_a_wrong_variant(name: str, variant: int) -> None:
    proxy = SOLUTION.with_code(WRONG_VARIANTS[name][variant])
    fraction, message = run_check(SPECS[name], proxy)
    assert fraction == 0.0
    assert message


def test_template_is_current_and_scores_zero() -> None:
    from grader.authoring.strip_solutions import template_is_current

    current, diff = template_is_current(PRIVATE / "a1_math_solution.ipynb", ASSIGNMENT.template_notebook)
    assert current, f"run reference_solutions/a1_math/build_solution.py:\n{diff}"
    template = read_nb(ASSIGNMENT.template_notebook)
    assert not any("BEGIN SOLUTION" in c.source for c in template.cells)
    assert template.metadata["rlgrade"]["assignment"] == "a1_math"
    points = grade(NotebookProxy.from_notebook(template))
    assert sum(points.values()) == 0.0


def test_slow_but_right_returns_to_go_gets_half(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(HIDDEN_CHECKS, "LONG_EPISODE_SECONDS", -1.0)
    fraction, message = run_check(SPECS["q2_long_episode"], SOLUTION)
    assert fraction == 0.5 and "backward pass" in message


def test_public_checks_do_not_contain_hidden_answers() -> None:
    text = ASSIGNMENT.public_checks_file.read_text()
    for secret in ("459", "4.58", "{1, 3, 4, 6}", "13.16", "15.74"):
        assert secret not in text
    assert "reference" not in text.replace("reference_solutions", "")


def test_hidden_messages_do_not_reveal_expected_values() -> None:
    cases = [("q1_value_correct", "G0_value = 4.0", "4.58"), ("q3_steps_correct", "steps_to_99_percent = 458", "459"),
             ("q5_value_correct", "V_pi = R.max(axis=1)", "13.16"), ("q4_maze", "markov_states = {3, 6}", "{1, 3, 4")]
    for name, code, secret in cases:
        fraction, message = run_check(SPECS[name], SOLUTION.with_code(code))
        assert fraction == 0.0 and secret not in message, message


@pytest.mark.parametrize(("name", "code", "hint"), [
    ("q1_function_simple", WRONG_DISCOUNT, "gamma^0"),
    ("q2_course_example", ZEROS_LIKE, "integer"),
    ("q2_course_example", NOT_REVERSED, "reverse"),
    ("q3_function_simple", GAMMA_R, "starts with r itself"),
    ("q3_diverges", NO_GAMMA_CHECK, "ZeroDivisionError"),
    ("q5_function_simple", TRANSPOSED, "einsum"),
    ("q6_simple", MYOPIC, "immediate reward"),
    ("q7_simple", COUNTS, "counts"),
    ("q7_simple", ZERO_ROWS, "uniform"),
    ("q8_simple", DDOF1, "ddof=1"),
    ("q9_simple", SIGN, "sign"),
    ("q9_large_logits", NAIVE_EXP, "subtract the largest logit"),
    ("q10_simple", SUM_NOT_MEAN, "mean"),
])
def test_messages_name_the_usual_mistake(name: str, code: str, hint: str) -> None:
    fraction, message = run_check(SPECS[name], SOLUTION.with_code(code))
    assert fraction == 0.0 and hint in message, message


def test_grading_is_deterministic() -> None:
    proxy = NotebookProxy.from_notebook(read_nb(EXAMPLES / "wrong_answers.ipynb"))
    first = [run_check(spec, proxy, seed=7) for spec in ASSIGNMENT.checks]
    second = [run_check(spec, proxy, seed=7) for spec in ASSIGNMENT.checks]
    assert first == second


# ====================================================================== the example submissions

EXPECTED_BY_QUESTION = {
    # From the checks: the written answer 4b (4 points) waits for a TA in every example.
    "full_marks": {**dict.fromkeys(by_question({c.name: c.points for c in ASSIGNMENT.checks}), 10.0),
                   "q4_markov_property": 6.0},
    "half_right": {
        "q1_discounted_return": 10, "q2_returns_to_go": 10, "q3_infinite_return": 10, "q4_markov_property": 1,
        "q5_policy_evaluation": 0, "q6_value_iteration": 0, "q7_tabular_cem": 10, "q8_gaussian_cem": 10,
        "q9_grad_log_softmax": 0, "q10_reinforce_bandit": 0,
    },
    "wrong_answers": {
        "q1_discounted_return": 1, "q2_returns_to_go": 5, "q3_infinite_return": 1, "q4_markov_property": 3,
        "q5_policy_evaluation": 1, "q6_value_iteration": 3, "q7_tabular_cem": 0, "q8_gaussian_cem": 0,
        "q9_grad_log_softmax": 0, "q10_reinforce_bandit": 0,
    },
    "broken": {
        "q1_discounted_return": 10, "q2_returns_to_go": 0, "q3_infinite_return": 10, "q4_markov_property": 6,
        "q5_policy_evaluation": 7, "q6_value_iteration": 10, "q7_tabular_cem": 10, "q8_gaussian_cem": 10,
        "q9_grad_log_softmax": 10, "q10_reinforce_bandit": 10,
    },
}
EXPECTED_TOTAL = {"full_marks": 96, "half_right": 51, "wrong_answers": 14, "broken": 83}


@pytest.mark.parametrize("name", sorted(EXPECTED_TOTAL))
def test_example_scores(name: str) -> None:
    points = grade(NotebookProxy.from_notebook(read_nb(EXAMPLES / f"{name}.ipynb")))
    assert by_question(points) == pytest.approx(EXPECTED_BY_QUESTION[name])
    assert sum(points.values()) == pytest.approx(EXPECTED_TOTAL[name])


def test_expected_md_states_the_scores() -> None:
    text = (EXAMPLES / "EXPECTED.md").read_text()
    for name, total in EXPECTED_TOTAL.items():
        assert f"`{name}.ipynb`: {total} / 100" in text


@pytest.mark.slow
def test_sandboxed_grader_agrees_with_the_in_process_checks() -> None:
    """The real grader (sandbox, wire, seeds) gives every check the score the fake proxy predicts."""
    from grader.engine.grading import AssignmentGrader
    from grader.sandbox.host import probe_isolation

    if not probe_isolation().full:
        pytest.skip(probe_isolation().reason or "no sandbox isolation here")
    paths = {name: EXAMPLES / f"{name}.ipynb" for name in EXPECTED_TOTAL}
    paths["template"] = ASSIGNMENT.template_notebook
    with AssignmentGrader(ASSIGNMENT) as grader:
        for name, path in paths.items():
            result = grader.grade_file(path, name)
            assert result.status == "graded", result.error
            checks = [t for t in result.tests if not t.manual]
            assert [t.status for t in checks if t.status not in ("passed", "failed")] == []
            # The written answer 4b is recorded for a TA, with what the example wrote.
            [written] = [t for t in result.tests if t.manual]
            assert (written.name, written.status, written.max_score) == ("q4_justification", "pending", 4.0)
            assert written.details["answer"]["blank"] == (name in ("broken", "template"))
            in_process = grade(NotebookProxy.from_notebook(read_nb(path)))
            assert {t.name: t.score for t in checks} == pytest.approx(in_process), name
            assert result.score == EXPECTED_TOTAL.get(name, 0)


# ====================================================================== per-student parameters

VARIANT_CHECKS = ("q1_value_correct", "q3_steps_correct", "q5_value_correct", "q6_edge_cases", "q7_simple")
"""The checks whose expected values depend on the student's parameters."""


def _drawn(student: str) -> dict[str, Any]:
    from grader.course.parameters import ParameterSource

    return ParameterSource(ASSIGNMENT).draw(student).as_dict()


def _rendered(path: Path, variant: dict[str, Any]) -> nbformat.NotebookNode:
    from grader.course.per_student import render_parameters

    return render_parameters(read_nb(path), variant)


def test_parameters_are_well_posed_and_drawn_deterministically() -> None:
    assert PARAMS.problems(DEFAULTS) == []
    for k in range(20):
        first, again = PARAMS.make_variant(np.random.default_rng(k)), PARAMS.make_variant(np.random.default_rng(k))
        assert first == again and set(first) == set(DEFAULTS) and PARAMS.problems(first) == []
    assert _drawn("alice") == _drawn("alice") != _drawn("bob")


def test_template_data_cells_are_rendered_from_the_defaults() -> None:
    from grader.course.per_student import parameterised_cells, render_text

    template = read_nb(ASSIGNMENT.template_notebook)
    cells = parameterised_cells(template)
    assert [c.cell_type for _, c, _ in cells].count("code") == 3  # questions 1b, 3b and 5
    for _, cell, text in cells:
        assert cell.source == render_text(text, DEFAULTS)
        assert cell.cell_type == "markdown" or cell.metadata["rlgrade"]["locked"] is True


@pytest.mark.parametrize("student", ["alice", "bob", "student_0042"])
def test_solution_and_examples_score_the_same_on_drawn_parameters(student: str) -> None:
    variant = _drawn(student)
    solution = NotebookProxy.from_notebook(_rendered(PRIVATE / "a1_math_solution.ipynb", variant))
    assert sum(grade(solution, variant).values()) == sum(c.points for c in ASSIGNMENT.checks)  # 96: 4b is a TA's
    stored = {name: solution.get(name) for name in PARAMS.answers(variant)}
    for name, value in PARAMS.answers(variant).items():
        np.testing.assert_allclose(np.asarray(stored[name], dtype=float), value, rtol=1e-12)
    for name, total in EXPECTED_TOTAL.items():
        points = grade(NotebookProxy.from_notebook(_rendered(EXAMPLES / f"{name}.ipynb", variant)), variant)
        assert by_question(points) == pytest.approx(EXPECTED_BY_QUESTION[name]), name
        assert sum(points.values()) == pytest.approx(total)


@pytest.mark.parametrize("name", VARIANT_CHECKS)
def test_variant_checks_grade_against_the_students_own_parameters(name: str) -> None:
    alice, bob = _drawn("alice"), _drawn("bob")
    alices_notebook = NotebookProxy.from_notebook(_rendered(PRIVATE / "a1_math_solution.ipynb", alice))
    assert run_check(SPECS[name], alices_notebook, variant=alice)[0] == 1.0
    for code in WRONG_VARIANTS[name]:
        assert run_check(SPECS[name], alices_notebook.with_code(code), variant=alice)[0] == 0.0, code
    if name in ("q1_value_correct", "q3_steps_correct", "q5_value_correct"):
        # Alice's stored answers are wrong for Bob's numbers.
        fraction, message = run_check(SPECS[name], alices_notebook, variant=bob)
        assert fraction == 0.0 and message

"""Known-wrong (and known-right) variants of the reference, and an in-process runner for the real checks.

A *variant* is the reference implementation with one definition swapped: the namespace is built by
executing ``reference.py`` and then the variant's code, as a notebook cell would redefine a name. The
checks run on it exactly as the grader runs them (:func:`grader.engine.grading.run_check`, the same check
functions, seeds derived by :class:`grader.core.seeding.SeedPlan` for a named student), with
:class:`grader.boundary.local.LocalStudent` standing in for the sandbox: every value still crosses the wire
format, so the checks see the plain data they would see from a real submission.

Used by ``calibrate.py`` (which writes ``docs/calibration/a2_cem_qlearning.md``) and by
``tests/assignments/test_a2_variants.py`` (which asserts that each variant fails exactly the checks listed in
``fails`` and passes the others).
"""

from __future__ import annotations

import importlib.util
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

from grader.checks.context import CheckContext
from grader.checks.rl import declared_check
from grader.course.config import Assignment, CheckSpec, load_assignment
from grader.engine.check_run import run_check
from grader.boundary.local import LocalStudent
from grader.core.results import CheckResult
from grader.core.seeding import SeedPlan

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
PUBLIC = ROOT / "assignments" / "a2_cem_qlearning"
REFERENCE_FILE = HERE / "reference.py"


@dataclass(frozen=True)
class Variant:
    """One swapped definition and the checks it must fail."""

    name: str
    description: str
    code: str
    """Source executed after ``reference.py`` in the same namespace."""
    swaps: tuple[str, ...]
    """Names the code redefines: only checks that use one of them can change."""
    fails: frozenset[str] = field(default_factory=frozenset)
    """Checks that must not give full marks; every other check must (except those in ``unsure``)."""
    unsure: frozenset[str] = field(default_factory=frozenset)
    """Performance checks whose verdict depends on the seed (the calibration shows how often they pass);
    the variant is caught by its unit checks."""


# ---------------------------------------------------------------------- part 1

SELECT_ELITES_GT = '''
def select_elites(states_batch, actions_batch, rewards_batch, percentile):
    threshold = np.percentile(rewards_batch, percentile)
    elite_states, elite_actions = [], []
    for states, actions, reward in zip(states_batch, actions_batch, rewards_batch):
        if reward > threshold:
            elite_states += list(states)
            elite_actions += list(actions)
    return elite_states, elite_actions
'''
SELECT_ELITES_WORST = SELECT_ELITES_GT.replace("reward > threshold", "reward <= threshold")
NO_SMOOTHING = '''
def smooth_policy(policy, new_policy, learning_rate):
    return np.asarray(new_policy, dtype=float)
'''
UNVISITED_ZERO = '''
def get_new_policy(elite_states, elite_actions, n_states=N_STATES, n_actions=N_ACTIONS):
    counts = np.zeros((n_states, n_actions))
    for s, a in zip(elite_states, elite_actions):
        counts[s, a] += 1
    return counts / np.maximum(counts.sum(axis=1, keepdims=True), 1)
'''
SESSION_IGNORES_TRUNCATION = '''
def generate_session(env, policy, t_max=10**4):
    states, actions, total_reward = [], [], 0.0
    s, _ = env.reset()
    for _ in range(t_max):
        a = np.random.choice(len(policy[s]), p=policy[s])
        new_s, r, terminated, truncated, _ = env.step(a)
        states.append(s)
        actions.append(a)
        total_reward += r
        s = new_s
        if terminated:
            break
    return states, actions, total_reward
'''
SESSION_ARGMAX = SESSION_IGNORES_TRUNCATION.replace(
    "a = np.random.choice(len(policy[s]), p=policy[s])", "a = int(np.argmax(policy[s]))").replace(
    "if terminated:", "if terminated or truncated:")
INIT_ONES = '''
def initialize_policy(n_states, n_actions):
    return np.ones((n_states, n_actions))
'''
NUMPY_CEM = '''
def select_elites(states_batch, actions_batch, rewards_batch, percentile):
    rewards = np.asarray(rewards_batch)
    keep = np.flatnonzero(rewards >= np.percentile(rewards, percentile))
    if keep.size == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    return (np.concatenate([np.asarray(states_batch[i], dtype=int) for i in keep]),
            np.concatenate([np.asarray(actions_batch[i], dtype=int) for i in keep]))


def get_new_policy(elite_states, elite_actions, n_states=N_STATES, n_actions=N_ACTIONS):
    counts = np.zeros((n_states, n_actions))
    np.add.at(counts, (np.asarray(elite_states, dtype=int), np.asarray(elite_actions, dtype=int)), 1)
    totals = counts.sum(axis=1, keepdims=True)
    return np.where(totals > 0, counts / np.where(totals > 0, totals, 1), 1 / n_actions)
'''

# ---------------------------------------------------------------------- part 2

MLP_SOFTMAX_BATCH_AXIS = '''
class MLPPolicy(MLPPolicy):
    def predict_probs(self, states):
        with torch.no_grad():
            return torch.softmax(self(torch.as_tensor(np.asarray(states, dtype=np.float32))), dim=0).numpy()
'''
MLP_LOSS_SIGN = '''
class MLPPolicy(MLPPolicy):
    def partial_fit(self, elite_states, elite_actions):
        x = torch.as_tensor(np.asarray(elite_states, dtype=np.float32))
        y = torch.as_tensor(np.asarray(elite_actions, dtype=np.int64))
        loss = -F.cross_entropy(self(x), y)
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return float(loss)
'''
MLP_NO_STEP = '''
class MLPPolicy(MLPPolicy):
    def partial_fit(self, elite_states, elite_actions):
        x = torch.as_tensor(np.asarray(elite_states, dtype=np.float32))
        y = torch.as_tensor(np.asarray(elite_actions, dtype=np.int64))
        loss = F.cross_entropy(self(x), y)
        self.optimizer.zero_grad()
        loss.backward()
        return float(loss)
'''
CEM_UPDATE_TEMPLATE = '''
def cem_update(population, returns, elite_frac):
    population, returns = np.asarray(population, dtype=float), np.asarray(returns, dtype=float)
    n_elite = max(1, int(round(elite_frac * len(returns))))
    elites = {elites}
    return elites.mean(axis=0), {sigma}
'''
CEM_UPDATE_WORST = CEM_UPDATE_TEMPLATE.format(elites="population[np.argsort(returns)[:n_elite]]",
                                              sigma="elites.std(axis=0)")
CEM_UPDATE_VARIANCE = CEM_UPDATE_TEMPLATE.format(elites="population[np.argsort(returns)[-n_elite:]]",
                                                 sigma="elites.var(axis=0)")
CEM_UPDATE_ALL = CEM_UPDATE_TEMPLATE.format(elites="population", sigma="elites.std(axis=0)")

# ---------------------------------------------------------------------- part 3

Q_MIN = '''
class QLearningAgent(QLearningAgent):
    def get_value(self, state):
        return min(self.get_qvalue(state, a) for a in self.get_legal_actions(state))
'''
Q_NO_REWARD = '''
class QLearningAgent(QLearningAgent):
    def update(self, state, action, reward, next_state):
        target = self.discount * self.get_value(next_state)
        self.set_qvalue(state, action, (1 - self.alpha) * self.get_qvalue(state, action) + self.alpha * target)
'''
Q_WRONG_DISCOUNT = '''
class QLearningAgent(QLearningAgent):
    def update(self, state, action, reward, next_state):
        target = reward + (1 - self.discount) * self.get_value(next_state)
        self.set_qvalue(state, action, (1 - self.alpha) * self.get_qvalue(state, action) + self.alpha * target)
'''
EPSILON_EXCLUDES_BEST = '''
class QLearningAgent(QLearningAgent):
    def get_action(self, state):
        best = self.get_best_action(state)
        if random.random() < self.epsilon:
            return random.choice([a for a in self.get_legal_actions(state) if a != best])
        return best
'''
RANDOM_TIE_BREAK = '''
class QLearningAgent(QLearningAgent):
    def get_best_action(self, state):
        actions = list(self.get_legal_actions(state))
        q = [self.get_qvalue(state, a) for a in actions]
        return random.choice([a for a, v in zip(actions, q) if v == max(q)])
'''
EV_SARSA_MAX = '''
class EVSarsaAgent(EVSarsaAgent):
    def get_value(self, state):
        return max(self.get_qvalue(state, a) for a in self.get_legal_actions(state))
'''
EV_SARSA_UNIFORM = '''
class EVSarsaAgent(EVSarsaAgent):
    def get_value(self, state):
        return float(np.mean([self.get_qvalue(state, a) for a in self.get_legal_actions(state)]))
'''


def _v(name: str, description: str, code: str, swaps: tuple[str, ...], fails: set[str], *,
       unsure: set[str] | None = None) -> Variant:
    return Variant(name, description, code, swaps, frozenset(fails), frozenset(unsure or ()))


VARIANTS: dict[str, Variant] = {v.name: v for v in [
    _v("init_ones", "initialize_policy returns ones instead of 1 / n_actions", INIT_ONES, ("initialize_policy",),
       {"initialize_policy", "cem_taxi_training"}),
    _v("session_argmax", "generate_session plays the most probable action instead of sampling", SESSION_ARGMAX,
       ("generate_session",), {"generate_session_sampling"}),
    _v("select_elites_gt", "`>` instead of `>=` in select_elites", SELECT_ELITES_GT, ("select_elites",),
       {"select_elites", "select_elites_random"}),
    _v("select_elites_worst", "select_elites keeps the worst sessions (`<=`)", SELECT_ELITES_WORST,
       ("select_elites",), {"select_elites", "select_elites_random", "cem_taxi_training"}),
    _v("no_smoothing", "smooth_policy returns the new policy (no smoothing)", NO_SMOOTHING, ("smooth_policy",),
       {"smooth_policy", "smooth_policy_random", "cem_taxi_training"}),
    _v("unvisited_zero", "get_new_policy leaves unvisited states at 0 instead of uniform", UNVISITED_ZERO,
       ("get_new_policy",), {"get_new_policy", "get_new_policy_random", "cem_taxi_training"}),
    _v("session_ignores_truncation", "generate_session stops only when terminated", SESSION_IGNORES_TRUNCATION,
       ("generate_session",), {"generate_session"}),
    _v("mlp_softmax_batch_axis", "predict_probs normalises over the batch (softmax dim=0)",
       MLP_SOFTMAX_BATCH_AXIS, ("MLPPolicy",),
       {"mlp_predict_probs", "mlp_partial_fit", "mlp_partial_fit_random", "deep_cem_cartpole"}),
    _v("mlp_loss_sign", "partial_fit maximises the negative log-likelihood (sign flipped)", MLP_LOSS_SIGN,
       ("MLPPolicy",), {"mlp_partial_fit", "mlp_partial_fit_random", "deep_cem_cartpole"}),
    _v("mlp_no_step", "partial_fit computes the loss but never calls optimizer.step()", MLP_NO_STEP,
       ("MLPPolicy",), {"mlp_partial_fit", "mlp_partial_fit_random", "deep_cem_cartpole"}),
    _v("cem_update_worst", "cem_update refits to the worst vectors", CEM_UPDATE_WORST, ("cem_update",),
       {"cem_update", "cem_update_random", "weights_cem_cartpole"}),
    _v("cem_update_variance", "cem_update returns the variance as sigma", CEM_UPDATE_VARIANCE, ("cem_update",),
       {"cem_update", "cem_update_random"}, unsure={"weights_cem_cartpole"}),
    _v("cem_update_all", "cem_update refits to the whole population (no elite selection)", CEM_UPDATE_ALL,
       ("cem_update",), {"cem_update", "cem_update_random", "weights_cem_cartpole"}),
    _v("q_min", "`min` instead of `max` in the Q-learning target (get_value)", Q_MIN, ("QLearningAgent",),
       {"qlearning_basics", "qlearning_update", "qlearning_update_random", "qlearning_taxi"}),
    _v("q_no_reward", "the reward is dropped from the Q-learning target", Q_NO_REWARD, ("QLearningAgent",),
       {"qlearning_update", "qlearning_update_random", "qlearning_taxi"}),
    _v("q_wrong_discount", "the target discounts with 1 - discount", Q_WRONG_DISCOUNT, ("QLearningAgent",),
       {"qlearning_update", "qlearning_update_random", "qlearning_taxi"}),
    _v("epsilon_excludes_best", "exploration picks among the non-best actions only", EPSILON_EXCLUDES_BEST,
       ("QLearningAgent",), {"epsilon_greedy"}),
    _v("ev_sarsa_max", "EVSarsaAgent.get_value is max_a Q (that is Q-learning)", EV_SARSA_MAX, ("EVSarsaAgent",),
       {"ev_sarsa_value", "ev_sarsa_random", "ev_sarsa_cliffwalking"}),
    _v("ev_sarsa_uniform", "EVSarsaAgent.get_value averages Q uniformly (ignores epsilon)", EV_SARSA_UNIFORM,
       ("EVSarsaAgent",), {"ev_sarsa_value", "ev_sarsa_random"}, unsure={"ev_sarsa_cliffwalking"}),
    # Right, but written differently from the reference: they must pass everything.
    _v("alt_numpy_cem", "right: vectorised select_elites (numpy arrays) and get_new_policy", NUMPY_CEM,
       ("select_elites", "get_new_policy"), set()),
    _v("alt_random_tie_break", "right: get_best_action breaks ties at random", RANDOM_TIE_BREAK,
       ("QLearningAgent",), set()),
]}


# ---------------------------------------------------------------------- running the checks


def load_module(name: str, path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@dataclass
class Course:
    """The assignment, its check functions and the reference, loaded once."""

    assignment: Assignment
    functions: dict[str, Any]
    reference: ModuleType

    @classmethod
    def load(cls) -> Course:
        assignment = load_assignment(PUBLIC, HERE)
        public = load_module("rlgrade_course.a2_cem_qlearning.checks", assignment.public_checks_file)
        hidden = load_module("rlgrade_course.a2_cem_qlearning.hidden_checks", HERE / "hidden_checks.py")
        reference = load_module("rlgrade_course.a2_cem_qlearning.reference", REFERENCE_FILE)
        functions = {c.name: declared_check(c.training) if c.training else getattr(hidden if c.hidden else public,
                                                                                   c.function)
                     for c in assignment.checks}
        return cls(assignment, functions, reference)

    @property
    def public(self) -> ModuleType:
        return sys.modules["rlgrade_course.a2_cem_qlearning.checks"]

    @property
    def protocols(self) -> dict[str, Any]:
        """The performance checks' training protocols, as ``assignment.toml`` declares them."""
        return {c.name: c.training for c in self.assignment.checks if c.training is not None}

    def with_protocol(self, name: str, protocol: Any) -> None:
        """Run check ``name`` with another protocol from now on (tests shrink budgets this way)."""
        self.functions[name] = declared_check(protocol)

    def spec(self, name: str) -> CheckSpec:
        return self.assignment.check(name)

    def run(self, name: str, namespace: dict[str, Any], student: str, *, budget_s: float | None = None,
            proxy: LocalStudent | None = None) -> CheckResult:
        """Run one check the way the grader does, with the seed the grader would give ``student``.

        ``proxy`` replaces the plain :class:`LocalStudent` over ``namespace`` (the tests record names with it).
        """
        spec = self.spec(name)
        seed = SeedPlan(self.assignment.seed, self.assignment.name, student).check(name)
        budget = budget_s or spec.timeout_s or self.assignment.limits.check_timeout_s
        ctx = CheckContext.of(self.assignment, spec, proxy or LocalStudent(namespace), seed, reference=self.reference,
                              deadline=time.monotonic() + budget)
        return run_check(spec, self.functions[name], ctx)


def namespace(variant: Variant | None = None) -> dict[str, Any]:
    """A fresh student namespace: the reference's definitions, then the variant's code."""
    ns: dict[str, Any] = {"__name__": "__notebook__"}
    exec(compile(REFERENCE_FILE.read_text(encoding="utf-8"), str(REFERENCE_FILE), "exec"), ns)  # noqa: S102
    if variant is not None:
        exec(compile(variant.code, f"<variant {variant.name}>", "exec"), ns)  # noqa: S102
    return ns


CHECKS_USING: dict[str, set[str]] = {
    "initialize_policy": {"initialize_policy", "cem_taxi_training"},
    "generate_session": {"generate_session", "generate_session_sampling"},
    "select_elites": {"select_elites", "select_elites_random", "cem_taxi_training"},
    "get_new_policy": {"get_new_policy", "get_new_policy_random", "cem_taxi_training"},
    "smooth_policy": {"smooth_policy", "smooth_policy_random", "cem_taxi_training"},
    "MLPPolicy": {"mlp_predict_probs", "mlp_partial_fit", "mlp_partial_fit_random", "deep_cem_cartpole"},
    "cem_update": {"cem_update", "cem_update_random", "weights_cem_cartpole"},
    "QLearningAgent": {"qlearning_basics", "qlearning_update", "qlearning_update_random", "epsilon_greedy",
                       "qlearning_taxi"},
    "EVSarsaAgent": {"ev_sarsa_value", "ev_sarsa_random", "ev_sarsa_cliffwalking"},
}
"""For each name a variant may swap, the checks that use it (``tests/assignments/test_a2_variants.py`` records the names
every check actually looks up and compares them with this table)."""


def checks_using(course: Course, variant: Variant) -> list[str]:
    """The checks whose outcome can depend on the swapped names; every other check is unaffected."""
    names: set[str] = set()
    for swapped in variant.swaps:
        names |= CHECKS_USING[swapped]
    return [c.name for c in course.assignment.checks if c.name in names]

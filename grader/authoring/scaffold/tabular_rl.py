"""The ``tabular-rl`` kind: a Q-learning agent with the course's interface, trained by the grader on FrozenLake.

Question 1 is the update (a public check on a fixed stream of transitions with values written out, and
a hidden check on random streams against the reference); question 2 is acting and learning, judged by
a performance check declared in ``assignment.toml`` alone (the ``tabular_td`` protocol): the grader
trains the student's class in its own loop on the 4x4 FrozenLake without slipping, reads the learnt
Q-values and plays their greedy policy itself.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from grader.authoring.notebook_builder import code, markdown
from grader.authoring.scaffold.kind import HIDDEN_DOCSTRING, Kind, check_cell, intro

if TYPE_CHECKING:  # nbformat is imported when a notebook is made, not for `rlgrade --help`
    import nbformat

__all__ = ["TABULAR_RL"]

_TOML = """\
# {name}: scaffolded by `rlgrade new {name} --kind tabular-rl`. Edit it freely. Then:
#   rlgrade validate {name}             the solution gets full marks, the blank template 0, regrades are identical
#   rlgrade validate {name} --seeds 20  how often the solution passes the performance check, and by what margin
#   rlgrade validate {name} --mutants   which bugs in the solution's answers no check would catch
#
# Unit checks are Python functions named by `function`: in checks.py beside this file for visibility =
# "visible" (students read and run those), in reference_solutions/{name}/hidden_checks.py for "hidden"
# (they run only when grading). The performance check needs no Python: its [checks.training] table
# declares one of the framework's training protocols (grader/checks/rl), here `tabular_td`. The grader
# builds the notebook's agent class, trains it in its own loop, in environments the student never
# touches, then reads the learnt Q-values (get_qvalue) and plays their greedy policy itself.
# Bump `version` whenever checks, points or the protocol change: results and the gradebook are keyed by it.

title = "{name}: Q-learning on FrozenLake"
version = "1"
seed = {seed}                # base seed; each check's seed is derived from it, per student
preload = ["numpy", "gymnasium"]

[limits]
cell_timeout_s = 30
submission_timeout_s = 300
check_timeout_s = 30

[[questions]]
id = "q1_update"
title = "1. The Q-learning update"

[[questions]]
id = "q2_training"
title = "2. Acting, and learning FrozenLake"

[[checks]]
name = "q1_update_stream"
question = "q1_update"
points = 3
visibility = "visible"
function = "check_q1_update_stream"
description = "six transitions fed to update, Q compared after each; then get_value and get_best_action"

[[checks]]
name = "q1_random_streams"
question = "q1_update"
points = 2
visibility = "hidden"
function = "check_q1_random_streams"
description = "random streams of transitions with random alpha and discount, Q compared with the reference"

[[checks]]
name = "q2_frozenlake"
question = "q2_training"
points = 5
visibility = "visible"       # students see the learning curve and the evaluation in their feedback
kind = "performance"
timeout_s = 60               # both attempts together; the solution needs a few seconds
description = "the grader trains QLearningAgent on FrozenLake-v1 (4x4, no slipping); its greedy policy must win"

[checks.training]
protocol = "tabular_td"
agent = "QLearningAgent"                        # the notebook's class, built with these keyword arguments
update_rule = "q_learning"   # every update is checked against it (or "sarsa", "expected_sarsa")
agent_kwargs = { alpha = 0.5, epsilon = 1.0, discount = 0.99 }
legal_actions_kwarg = "get_legal_actions"       # the grader passes `state -> [0, 1, 2, 3]`
env = "FrozenLake-v1"
env_kwargs = { is_slippery = false }            # deterministic: the greedy policy reaches the goal or it does not
n_episodes = 400             # the solution learnt the lake in 40 of 40 seeds; with 200, 13 of 16; with 100, 6 of 12
epsilon = 1.0                # set on the agent before every action: 0.99 ** (episodes finished), at least 0.05
epsilon_decay = 0.99
epsilon_min = 0.05
eval_episodes = 10           # the greedy policy of the learnt Q-values, in fresh grader-seeded episodes
thresholds = [1.0]           # success rate; each threshold met earns an equal share of the points
max_env_steps = 20_000       # about 6x what the solution uses (at most 3,100); an agent stuck at a wall runs out
# A slippery lake (is_slippery = true) is the harder classic: its best possible 100-step success rate is
# about 0.74, so put the bars well below it (say [0.3, 0.5], on eval_episodes = 200) and train for
# thousands of episodes (2,000 at alpha 0.1 and epsilon_decay 0.998 reached 0.7), with max_env_steps to match.
"""

_CHECKS = '''\
"""Public checks of {name}: students can read them and run them with `rlgrade check`.

The unit check feeds a fixed stream of transitions to the student's ``QLearningAgent``, compares its
Q-values with values written out below (worked out from the update rule by hand), then asks
``get_value`` and ``get_best_action`` about the table it learnt. Public checks never compute an
answer: `rlgrade release` refuses public code that is equivalent to the solution's.

The performance check ``q2_frozenlake`` has no Python: assignment.toml declares it ([checks.training]).
"""

from __future__ import annotations

import math

from grader.checks import CheckContext, CheckFailed, RemoteObject, as_number, harness_ref

HARNESS = \'\'\'
def four_actions(state):
    """get_legal_actions of the checks' agents: FrozenLake's four actions in every state."""
    return [0, 1, 2, 3]
\'\'\'
"""Grader-written code sent to the student's side (it must hold no answer)."""

ALPHA, DISCOUNT = 0.5, 0.9
STREAM = [(1, 2, 1.0, 2), (0, 1, 0.0, 1), (1, 2, 1.0, 2), (2, 0, -1.0, 0), (0, 1, 0.0, 1), (1, 3, 0.5, 2)]
"""Transitions ``(s, a, r, s')``, fed to ``update`` in this order."""
EXPECTED = [0.5, 0.225, 0.75, -0.39875, 0.45, 0.25]
"""``Q(s, a)`` of each transition's pair just after its update. The last one needs V(2) = 0: the
maximum over *all* legal actions of state 2, whose only updated value is negative."""
FINAL = {(0, 1): 0.45, (1, 2): 0.75, (1, 3): 0.25, (2, 0): -0.39875}
"""The table after the stream; every other ``Q(s, a)`` of states 0 to 2 is still 0."""
VALUES = {0: 0.45, 1: 0.75, 2: 0.0}
"""``get_value`` of the final table: state 2's best legal action is one never updated."""
BEST = {0: [1], 1: [2], 2: [1, 2, 3]}
"""The actions ``get_best_action`` may return from the final table (state 2 has a three-way tie)."""


def _q(agent: RemoteObject, s: int, a: int) -> float:
    return as_number(agent.call("get_qvalue", s, a), what=f"get_qvalue({s}, {a})")


def check_q1_update_stream(ctx: CheckContext) -> None:
    """Six transitions fed to ``update``; ``Q(s, a)`` compared after each, then the table, its values and argmax."""
    ctx.student.harness(HARNESS)
    agent = ctx.student.new("QLearningAgent", alpha=ALPHA, epsilon=0.0, discount=DISCOUNT,
                            get_legal_actions=harness_ref("four_actions"))
    for k, ((s, a, r, s2), expected) in enumerate(zip(STREAM, EXPECTED, strict=True), start=1):
        agent.call("update", s, a, r, s2)
        got = _q(agent, s, a)
        if not math.isclose(got, expected, rel_tol=1e-9, abs_tol=1e-12):
            raise CheckFailed(
                f"After update #{k} of the stream, update({s}, {a}, {r}, {s2}) with alpha = {ALPHA} and discount = "
                f"{DISCOUNT}: Q({s}, {a}) should be {expected:g}, got {got:g}.\\n  stream so far: {STREAM[:k]}\\n"
                "  The update is Q(s, a) <- (1 - alpha) Q(s, a) + alpha (r + discount * V(s')), where V(s') is the "
                "maximum of Q(s', a') over all legal actions a' (0 for pairs never updated).")
    for s in range(3):
        for a in range(4):
            expected, got = FINAL.get((s, a), 0.0), _q(agent, s, a)
            if not math.isclose(got, expected, rel_tol=1e-9, abs_tol=1e-12):
                raise CheckFailed(f"After the whole stream {STREAM}, Q({s}, {a}) should be {expected:g}, got {got:g}: "
                                  "update(s, a, r, s') changes Q(s, a) only.")
    table = {s: [FINAL.get((s, a), 0.0) for a in range(4)] for s in range(3)}
    for s, expected in VALUES.items():
        got = as_number(agent.call("get_value", s), what=f"get_value({s})")
        if not math.isclose(got, expected, rel_tol=1e-9, abs_tol=1e-12):
            raise CheckFailed(f"With Q({s}, .) = {table[s]}, get_value({s}) should be {expected:g} (the largest "
                              f"Q-value over all four legal actions), got {got:g}.")
    for s, allowed in BEST.items():
        got = agent.call("get_best_action", s)
        if got not in allowed:
            raise CheckFailed(f"With Q({s}, .) = {table[s]}, get_best_action({s}) should be "
                              + (f"action {allowed[0]}" if len(allowed) == 1 else f"one of {allowed} (a tie)")
                              + f", got {got!r}.")
'''

_HIDDEN = HIDDEN_DOCSTRING + '''

from __future__ import annotations

import numpy as np

from grader.checks import CheckContext, as_number

# Grader code sent to the student's side with ctx.student.harness (never an answer).
HARNESS = \'\'\'
def legal_actions(n_actions, terminal):
    """A get_legal_actions with n_actions actions in every state but `terminal`, which has none."""
    actions = list(range(n_actions))
    return lambda state: [] if state == terminal else actions
\'\'\'


def check_q1_random_streams(ctx: CheckContext) -> None:
    """Five random streams of 30 transitions (random sizes, alpha, discount; a terminal state), vs the reference."""
    ctx.student.harness(HARNESS)
    for case in range(1, 6):
        n_states, n_actions = int(ctx.rng.integers(2, 6)), int(ctx.rng.integers(2, 5))
        alpha, discount = float(ctx.rng.uniform(0.1, 1.0)), float(ctx.rng.uniform(0.0, 0.99))
        terminal = n_states  # reached by some transitions, never left: it has no legal action, so V = 0 there
        legal = ctx.student.new("harness:legal_actions", n_actions, terminal)
        agent = ctx.student.new("QLearningAgent", alpha=alpha, epsilon=0.0, discount=discount,
                                get_legal_actions=legal.ref)
        reference = ctx.reference.QLearningAgent(alpha, 0.0, discount,
                                                 lambda state, n=n_actions, t=terminal: [] if state == t else range(n))
        for _ in range(30):
            s, a, s2 = (int(x) for x in ctx.rng.integers(0, (n_states, n_actions, n_states + 1)))
            r = round(float(ctx.rng.normal()), 3)
            agent.call("update", s, a, r, s2)
            reference.update(s, a, r, s2)
        got = [[as_number(agent.call("get_qvalue", s, a), what="get_qvalue") for a in range(n_actions)]
               for s in range(n_states)]
        want = [[reference.get_qvalue(s, a) for a in range(n_actions)] for s in range(n_states)]
        ctx.expect_close(np.array(got), np.array(want),
                         what=f"the Q-values after random stream {case} (30 transitions, {n_states} states, "
                              f"{n_actions} actions, alpha {alpha:.3f}, discount {discount:.3f})")
        agent.release()
        legal.release()
'''

_REFERENCE = '''\
"""Reference implementation of {name}.

Private: the hidden checks use it (as ``ctx.reference``), in the grader process. Keep the names
and arguments of the notebook's class. `rlgrade validate {name} --mutants` mutates this code and
the solution notebook's answers to find what the checks miss.
"""

from __future__ import annotations

import random
from collections import defaultdict
from collections.abc import Callable, Iterable
from typing import Any


class QLearningAgent:
    """Tabular Q-learning with an epsilon-greedy behaviour policy (the course's interface)."""

    def __init__(self, alpha: float, epsilon: float, discount: float,
                 get_legal_actions: Callable[[Any], Iterable[Any]]) -> None:
        self.get_legal_actions = get_legal_actions
        self._qvalues: defaultdict[Any, defaultdict[Any, float]] = defaultdict(lambda: defaultdict(float))
        self.alpha = alpha
        self.epsilon = epsilon
        self.discount = discount

    def get_qvalue(self, state: Any, action: Any) -> float:
        """``Q(s, a)``; 0 for pairs never updated."""
        return self._qvalues[state][action]

    def set_qvalue(self, state: Any, action: Any, value: float) -> None:
        self._qvalues[state][action] = value

    def get_value(self, state: Any) -> float:
        """``V(s) = max_a Q(s, a)`` over the legal actions (0 when there are none)."""
        return max((self.get_qvalue(state, a) for a in self.get_legal_actions(state)), default=0.0)

    def update(self, state: Any, action: Any, reward: float, next_state: Any) -> None:
        """``Q(s, a) <- (1 - alpha) Q(s, a) + alpha (r + discount * V(s'))``."""
        target = reward + self.discount * self.get_value(next_state)
        self.set_qvalue(state, action, (1 - self.alpha) * self.get_qvalue(state, action) + self.alpha * target)

    def get_best_action(self, state: Any) -> Any:
        """A legal action with the largest Q-value, ties broken at random; ``None`` without actions."""
        actions = list(self.get_legal_actions(state))
        if not actions:
            return None
        best = self.get_value(state)
        return random.choice([a for a in actions if self.get_qvalue(state, a) == best])  # noqa: S311

    def get_action(self, state: Any) -> Any:
        """Epsilon-greedy: with probability epsilon a uniformly random legal action, else the best one."""
        actions = list(self.get_legal_actions(state))
        if not actions:
            return None
        if random.random() < self.epsilon:  # noqa: S311 - exploration, not cryptography
            return random.choice(actions)  # noqa: S311
        return self.get_best_action(state)
'''

_Q1 = r"""
## 1. The Q-learning agent (5 points)

`QLearningAgent(alpha, epsilon, discount, get_legal_actions)` keeps a table of action values
$Q(s, a)$, all $0$ at the start. `get_legal_actions(state)` gives the actions allowed in a state.
Write its four methods:

* `get_value(state)`: $V(s) = \max_{a} Q(s, a)$ over the legal actions of $s$ ($0.0$ when there are none);
* `update(state, action, reward, next_state)`: the Q-learning update
  $Q(s, a) \leftarrow (1 - \alpha)\, Q(s, a) + \alpha \left(r + \gamma V(s')\right)$, with $\gamma$ = `discount`;
* `get_best_action(state)`: a legal action with the largest $Q(s, a)$, **ties broken at random**
  (`random.choice` among the best ones): at the start every value is $0$, and an agent that always
  takes the first of equal actions walks into the lake's left wall for ever;
* `get_action(state)`: epsilon-greedy: with probability `self.epsilon` a legal action drawn uniformly at
  random (`random.random()`, `random.choice`), otherwise `get_best_action(state)`; `None` when the state
  has no legal actions.

The public check feeds six transitions to `update`, compares your $Q$-values after each, then asks
`get_value` and `get_best_action` about the table. `get_action` is graded in question 2, by training.
"""

_AGENT = '''
class QLearningAgent:
    """Tabular Q-learning with an epsilon-greedy behaviour policy.

    Args:
        alpha: the learning rate; epsilon: the probability of a random action; discount: gamma;
        get_legal_actions: a function state -> list of the legal actions in that state.
    """

    def __init__(self, alpha, epsilon, discount, get_legal_actions):
        self.get_legal_actions = get_legal_actions
        self._qvalues = defaultdict(lambda: defaultdict(lambda: 0.0))
        self.alpha = alpha
        self.epsilon = epsilon
        self.discount = discount

    def get_qvalue(self, state, action):
        """Q(state, action); 0 until it is set."""
        return self._qvalues[state][action]

    def set_qvalue(self, state, action, value):
        self._qvalues[state][action] = value

    def get_value(self, state):
        """V(s) = max over the legal actions of Q(s, a); 0.0 if there are no legal actions."""
        possible_actions = list(self.get_legal_actions(state))
        if not possible_actions:
            return 0.0
        ### BEGIN SOLUTION
        return max(self.get_qvalue(state, a) for a in possible_actions)
        ### END SOLUTION

    def update(self, state, action, reward, next_state):
        """Q(s, a) <- (1 - alpha) Q(s, a) + alpha (r + discount * V(s'))."""
        ### BEGIN SOLUTION
        target = reward + self.discount * self.get_value(next_state)
        new_q = (1 - self.alpha) * self.get_qvalue(state, action) + self.alpha * target
        self.set_qvalue(state, action, new_q)
        ### END SOLUTION

    def get_best_action(self, state):
        """A legal action with the largest Q-value, ties broken at random (None if there are no legal actions)."""
        possible_actions = list(self.get_legal_actions(state))
        if not possible_actions:
            return None
        ### BEGIN SOLUTION
        q = [self.get_qvalue(state, a) for a in possible_actions]
        best = max(q)
        return random.choice([a for a, value in zip(possible_actions, q) if value == best])
        ### END SOLUTION

    def get_action(self, state):
        """Epsilon-greedy: with probability epsilon a random legal action, otherwise get_best_action(state).

        None if there are no legal actions.
        """
        possible_actions = list(self.get_legal_actions(state))
        ### BEGIN SOLUTION
        if not possible_actions:
            return None
        if random.random() < self.epsilon:
            return random.choice(possible_actions)
        return self.get_best_action(state)
        ### END SOLUTION
'''

_Q2 = r"""
## 2. Learning FrozenLake (5 points)

The grader trains your `QLearningAgent` itself, in its own loop, on `FrozenLake-v1` (the 4x4 lake,
without slipping): 400 episodes with `alpha = 0.5` and `discount = 0.99`, calling `get_action` for
every move and `update` after it. Before each move it sets `agent.epsilon` to $0.99^{k}$ after $k$
finished episodes (never below $0.05$): the agent explores at first and acts greedily later. Then it reads
your $Q$-values with `get_qvalue` and plays their greedy policy in new episodes: it must reach the goal.
Your feedback shows the learning curve.

The cell below trains the same way in your notebook (the grader does not run it).
"""

_TRY = '''
# Train your agent the way the grader does (not graded; it takes a second or two).
env = gym.make("FrozenLake-v1", is_slippery=False)
agent = QLearningAgent(alpha=0.5, epsilon=1.0, discount=0.99, get_legal_actions=lambda s: range(env.action_space.n))
successes = 0.0
for episode in range(400):
    agent.epsilon = max(0.05, 0.99**episode)
    s, _ = env.reset()
    done = False
    while not done:
        a = agent.get_action(s)
        next_s, r, terminated, truncated, _ = env.step(a)
        agent.update(s, a, r, next_s)
        s, done = next_s, terminated or truncated
        successes += r
print(f"reached the goal in {successes:.0f} of 400 training episodes")

# The greedy policy of the learnt Q-values, as the grader plays it.
s, _ = env.reset()
for step in range(1, 101):
    s, r, terminated, truncated, _ = env.step(int(np.argmax([agent.get_qvalue(s, a) for a in range(4)])))
    if terminated or truncated:
        break
print("greedy policy:", "reached the goal" if r == 1 else "did not reach the goal", f"after {step} steps")
'''

_NOTES = """\
* The performance check `q2_frozenlake` is declared in `assignment.toml` alone (`[checks.training]`,
  protocol `tabular_td`): change the environment, the episodes, epsilon's schedule or the thresholds
  there, then see the pass rate and margins with `rlgrade validate {name} --seeds 20`.
* `rlgrade validate {name} --mutants` mutates the answers of this notebook (and `reference.py`) and
  says which bugs only the training check catches, and which no check catches.
"""


def _cells(name: str) -> list[nbformat.NotebookNode]:
    return [
        intro(f"{name}: Q-learning on FrozenLake", "the class and its methods"),
        code("import random\nfrom collections import defaultdict\n\nimport gymnasium as gym\nimport numpy as np",
             id="imports", locked=True),
        markdown(_Q1, id="q1-text"),
        code(_AGENT, id="q1-answer"),
        check_cell("q1-check", "q1_update", "1"),
        markdown(_Q2, id="q2-text"),
        code(_TRY, id="q2-try", skip=True),
        check_cell("q2-check", "q2_training", "2"),
    ]


TABULAR_RL = Kind(
    name="tabular-rl",
    summary="a Q-learning agent (the course's interface) trained by the grader on FrozenLake: a unit check, "
            "a hidden check, a declared performance check",
    toml=_TOML, checks=_CHECKS, hidden_checks=_HIDDEN, reference=_REFERENCE, cells=_cells, notes=_NOTES,
    next_step="The performance check is declared in assignment.toml ([checks.training]); `--seeds 20` shows "
              "its pass rate and margins.",
)

"""The ``policy-gradient`` kind: REINFORCE in torch, trained by the grader on CartPole-v1 with a small budget.

Question 1 is the returns-to-go (a public check with values written out), question 2 the REINFORCE
loss (a hidden check against the reference on random networks and episodes), question 3 acting with
the policy and learning, judged by a performance check declared in ``assignment.toml`` alone (the
``reinforce`` protocol): the grader re-initialises the instructor cell's network, plays CartPole with
the student's ``predict_probs`` and ``sample_actions``, takes Adam steps on the student's loss, stops at
a low rolling-mean target and plays the network it had then, greedily.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from grader.authoring.notebook_builder import code, markdown
from grader.authoring.scaffold.kind import HIDDEN_DOCSTRING, Kind, check_cell, intro

if TYPE_CHECKING:  # nbformat is imported when a notebook is made, not for `rlgrade --help`
    import nbformat

__all__ = ["POLICY_GRADIENT"]

_TOML = """\
# {name}: scaffolded by `rlgrade new {name} --kind policy-gradient`. Edit it freely. Then:
#   rlgrade validate {name}             the solution gets full marks, the blank template 0, regrades are identical
#   rlgrade validate {name} --seeds 20  how often the solution passes the performance check, and by what margin
#   rlgrade validate {name} --mutants   which bugs in the solution's answers no check would catch
#
# Unit checks are Python functions named by `function`: in checks.py beside this file for visibility =
# "visible" (students read and run those), in reference_solutions/{name}/hidden_checks.py for "hidden"
# (they run only when grading). The performance check needs no Python: its [checks.training] table
# declares one of the framework's training protocols (grader/checks/rl), here `reinforce`. The grader
# re-initialises the notebook's network from the instructor cell's factory, plays CartPole in its own
# environments with the student's predict_probs and sample_actions, takes Adam steps on the student's
# loss, and plays the network greedily in new episodes.
# Bump `version` whenever checks, points or the protocol change: results and the gradebook are keyed by it.

title = "{name}: REINFORCE on CartPole"
version = "1"
seed = {seed}                # base seed; each check's seed is derived from it, per student
preload = ["numpy", "torch", "gymnasium"]

[limits]
cell_timeout_s = 60
submission_timeout_s = 300
check_timeout_s = 30
memory_mb = 2048

[[questions]]
id = "q1_returns"
title = "1. Returns-to-go"

[[questions]]
id = "q2_loss"
title = "2. The REINFORCE loss"

[[questions]]
id = "q3_training"
title = "3. Acting, and learning CartPole"

[[checks]]
name = "q1_course_example"
question = "q1_returns"
points = 2
visibility = "visible"
function = "check_q1_course_example"
description = "get_cumulative_rewards on two episodes worked out by hand"

[[checks]]
name = "q2_loss_random"
question = "q2_loss"
points = 3
visibility = "hidden"
function = "check_q2_loss_random"
description = "compute_loss on random episodes and random networks, against the reference"

[[checks]]
name = "q3_cartpole"
question = "q3_training"
points = 5
visibility = "visible"       # students see the learning curve and the evaluation in their feedback
kind = "performance"
timeout_s = 120              # both attempts together; the solution needs a few seconds per attempt
description = "the grader trains the policy with compute_loss on CartPole-v1 to a rolling mean of 100; greedy mean"

[checks.training]
protocol = "reinforce"
env = "CartPole-v1"
model = "model"                         # the instructor cell's network, re-initialised in place (seeded) per attempt
model_factory = "make_policy_network"   # the instructor cell's factory (a locked cell: restored before grading)
predict = "predict_probs"               # the student's functions
sample = "sample_actions"
loss = "compute_loss"
audit_loss = "compute_loss"  # reference.py's: a private sample of the gradients is checked against it
lr = 0.03                    # the grader's Adam
gamma = 0.99
entropy_coef = 0.01
sessions_per_update = 10     # played in lockstep, then one Adam step on the mean of their losses
target = 100.0               # training stops when the mean of the last `window` training returns reaches this ...
window = 20
max_episodes = 500           # ... or after this many episodes (then the network of the best rolling mean is graded)
min_training_mean = 30.0     # a run whose rolling mean never reached 30 did not learn (random play: about 21)
eval_episodes = 20           # the network at the target, played greedily in new grader-seeded episodes
thresholds = [40.0, 80.0]    # greedy mean return; each threshold met earns an equal share of the points
# Calibrated with the solution over 30 seeds, one attempt each: 29 reached the target after 120 to 450
# episodes (5,900 to 21,000 environment steps) and then scored 136 to 377; one collapsed early (25), which
# the retry with another seed covers (a second sweep, other seeds: 29 of 30 again, the retry scoring 99).
# With max_episodes = 300, 2 of 20 fell short. The loss with its sign flipped: 0 points in 3 of 3 (greedy 9 to 16).
# CartPole's own bar (475) needs thousands of episodes: see docs/authoring.md.
"""

_CHECKS = '''\
"""Public checks of {name}: students can read them and run them with `rlgrade check`.

The unit check compares ``get_cumulative_rewards`` with values written out below (worked out by
hand). Public checks never compute an answer: `rlgrade release` refuses public code that is
equivalent to the solution's. The loss is checked by a hidden check against the reference.

The performance check ``q3_cartpole`` has no Python: assignment.toml declares it ([checks.training]).
"""

from __future__ import annotations

from grader.checks import CheckContext, as_array

CASES = [
    (([0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0], 0.9), [1.40049, 1.5561, 1.729, 0.81, 0.9, 1.0, 0.0]),
    (([1.0, 1.0, 1.0], 1.0), [3.0, 2.0, 1.0]),
]
"""``((rewards, gamma), returns-to-go)``: G_t = r_t + gamma G_(t+1), with G = 0 after the last step."""


def check_q1_course_example(ctx: CheckContext) -> None:
    """``get_cumulative_rewards`` on the course's example and on three rewards without discounting."""
    for (rewards, gamma), expected in CASES:
        what = f"get_cumulative_rewards({rewards}, {gamma})"
        got = as_array(ctx.student.call("get_cumulative_rewards", rewards, gamma), what=what)
        ctx.expect_close(got, expected, what=what)
'''

_HIDDEN = HIDDEN_DOCSTRING + '''

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from grader.checks import CheckContext, as_number
from grader.core.wire import Ref

# Grader code sent to the student's side with ctx.student.harness (never an answer).
HARNESS = \'\'\'
import torch


def policy_network(make_policy_network, weights):
    """The notebook's policy network (its locked instructor cell) with the grader's weights."""
    net = make_policy_network()
    net.load_state_dict({key: torch.as_tensor(value) for key, value in weights.items()})
    return net
\'\'\'


def _random_weights(ctx: CheckContext, net: torch.nn.Module) -> dict[str, Any]:
    """Weights far from the initial ones (a policy far from uniform), set on ``net`` and returned as arrays."""
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.as_tensor(ctx.rng.normal(0.0, 0.7, size=tuple(p.shape)), dtype=p.dtype))
    return {key: value.detach().numpy().copy() for key, value in net.state_dict().items()}


def check_q2_loss_random(ctx: CheckContext) -> None:
    """``compute_loss`` on six random episodes (one of a single step) and random networks, against the reference."""
    ctx.student.harness(HARNESS)
    for case, length in enumerate([1, *(int(n) for n in ctx.rng.integers(2, 40, size=5))], start=1):
        reference_net = ctx.reference.make_policy_network()
        weights = _random_weights(ctx, reference_net)
        states = ctx.rng.normal(0.0, 1.0, size=(length, 4)).astype(np.float32)
        actions = ctx.rng.integers(0, 2, size=length)
        rewards = ctx.rng.choice([0.0, 1.0, 2.0], size=length).astype(np.float32)
        gamma, entropy_coef = float(ctx.rng.uniform(0.8, 1.0)), float(ctx.rng.choice([0.0, 0.01, 0.1]))
        net = ctx.student.new("harness:policy_network", Ref("make_policy_network"), weights)
        what = (f"compute_loss on random episode {case} ({length} steps, gamma {gamma:.3f}, "
                f"entropy_coef {entropy_coef:g})")
        got = as_number(ctx.student.call("compute_loss", net.ref, states, actions, rewards, gamma=gamma,
                                         entropy_coef=entropy_coef), what=what)
        want = ctx.reference.compute_loss(reference_net, states, actions, rewards, gamma=gamma,
                                          entropy_coef=entropy_coef).item()
        ctx.expect_close(got, want, what=what, rtol=1e-4, atol=1e-5)
        net.release()
'''

_REFERENCE = '''\
"""Reference implementation of {name}.

Private: the hidden checks use it (as ``ctx.reference``), in the grader process. Keep the names
and arguments of the notebook's functions, and keep ``make_policy_network`` the same as the
notebook's instructor cell (the hidden check builds both networks and loads the same weights).
`rlgrade validate {name} --mutants` mutates this code and the solution notebook's answers to find
what the checks miss.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn


def make_policy_network() -> nn.Sequential:
    """4 state features -> 32 ReLU units -> the logits of the 2 actions; the output layer starts small."""
    net = nn.Sequential(nn.Linear(4, 32), nn.ReLU(), nn.Linear(32, 2))
    with torch.no_grad():
        net[-1].weight.mul_(0.01)
        net[-1].bias.zero_()
    return net


model = make_policy_network()


def get_cumulative_rewards(rewards: Sequence[float], gamma: float) -> np.ndarray:
    """``G_t = r_t + gamma G_(t+1)`` for every step, 0 after the last."""
    returns = np.zeros(len(rewards))
    g = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        g = float(rewards[t]) + gamma * g
        returns[t] = g
    return returns


def compute_loss(policy: nn.Module, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray, gamma: float,
                 entropy_coef: float) -> torch.Tensor:
    """``-mean_t(log pi(a_t | s_t) A_t) - entropy_coef * mean_t(H_t)``, A the normalised returns-to-go."""
    g = get_cumulative_rewards(rewards, gamma)
    advantages = torch.as_tensor((g - g.mean()) / (g.std() + 1e-8), dtype=torch.float32)
    log_probs = torch.log_softmax(policy(torch.as_tensor(np.asarray(states), dtype=torch.float32)), dim=-1)
    taken = log_probs.gather(1, torch.as_tensor(np.asarray(actions), dtype=torch.long).reshape(-1, 1)).squeeze(1)
    entropy = -(log_probs.exp() * log_probs).sum(dim=-1)
    return -(taken * advantages).mean() - entropy_coef * entropy.mean()


def predict_probs(states: np.ndarray) -> np.ndarray:
    """``softmax(model(states))`` as a numpy array (batch, 2)."""
    with torch.no_grad():
        return torch.softmax(model(torch.as_tensor(np.asarray(states), dtype=torch.float32)), dim=-1).numpy()


def sample_actions(probs: np.ndarray) -> np.ndarray:
    """One action per row, drawn with ``np.random.choice`` (rows renormalised: float32 sums are inexact)."""
    rows = np.asarray(probs, dtype=np.float64)
    return np.array([np.random.choice(row.size, p=row / row.sum()) for row in rows])
'''

_IMPORTS = '''
import gymnasium as gym
import numpy as np
import torch
from torch import nn

torch.set_num_threads(1)  # small networks run faster on one thread, and results are reproducible
'''

_NETWORK_TEXT = """
## The policy network (given)

The policy $\\pi_\\theta(a \\mid s)$ is a small network from CartPole's 4 state features to the logits of
its 2 actions (push left, push right). Run this cell as it is: the grader trains exactly this network.
"""

_NETWORK = '''
def make_policy_network():
    """4 state features -> 32 ReLU units -> the logits of the 2 actions.

    The output layer starts small, so the first policy is close to uniform: from a confident random
    start, REINFORCE on CartPole often collapses to always pushing the same way.
    """
    net = nn.Sequential(nn.Linear(4, 32), nn.ReLU(), nn.Linear(32, 2))
    with torch.no_grad():
        net[-1].weight.mul_(0.01)
        net[-1].bias.zero_()
    return net


model = make_policy_network()
'''

_Q1 = r"""
## 1. Returns-to-go (2 points)

An episode gives rewards $r_0, \dots, r_{T-1}$. The return-to-go of step $t$ is
$G_t = r_t + \gamma G_{t+1}$, with $G_T = 0$. Write `get_cumulative_rewards(rewards, gamma)`: return all
$G_0, \dots, G_{T-1}$ as a numpy array of floats. With $\gamma = 0.9$, the rewards
`[0, 0, 1, 0, 0, 1, 0]` give `[1.40049, 1.5561, 1.729, 0.81, 0.9, 1.0, 0.0]`.
"""

_RETURNS = '''
def get_cumulative_rewards(rewards, gamma):
    """The returns-to-go G_t = r_t + gamma * G_(t+1) of one episode, as a numpy array of floats."""
    ### BEGIN SOLUTION
    returns = np.zeros(len(rewards))
    g = 0.0
    for t in reversed(range(len(rewards))):
        g = rewards[t] + gamma * g
        returns[t] = g
    return returns
    ### END SOLUTION
'''

_Q2 = r"""
## 2. The REINFORCE loss (3 points)

Write `compute_loss(model, states, actions, rewards, gamma, entropy_coef)` for one episode:
`states` is a float array of shape $(T, 4)$, `actions` an integer array and `rewards` a float array of
length $T$. Return a scalar torch tensor connected to `model`'s parameters (do not detach it):

$$\text{loss} = -\frac{1}{T}\sum_t \log \pi(a_t \mid s_t)\, A_t \;-\; \text{entropy\_coef} \cdot \frac{1}{T}\sum_t H_t$$

* $A_t = (G_t - \bar G) / (\sigma_G + 10^{-8})$: the returns-to-go of `get_cumulative_rewards`,
  normalised over the episode, with $\bar G$ their mean and $\sigma_G$ their standard deviation as
  `np.std` computes it (`ddof = 0`), so a one-step episode has $A_0 = 0$;
* $\log \pi(\cdot \mid s_t)$ = `torch.log_softmax(model(states), dim=-1)`;
* $H_t = -\sum_a \pi(a \mid s_t) \log \pi(a \mid s_t)$, the entropy of the policy in $s_t$.

A hidden check compares your loss with the reference on random episodes and networks.
"""

_LOSS = '''
def compute_loss(model, states, actions, rewards, gamma, entropy_coef):
    """The REINFORCE loss of one episode with normalised returns-to-go, minus entropy_coef times the mean entropy."""
    ### BEGIN SOLUTION
    returns = get_cumulative_rewards(rewards, gamma)
    advantages = torch.as_tensor((returns - returns.mean()) / (returns.std() + 1e-8), dtype=torch.float32)
    log_probs = torch.log_softmax(model(torch.as_tensor(np.asarray(states), dtype=torch.float32)), dim=-1)
    chosen = log_probs[torch.arange(len(actions)), torch.as_tensor(np.asarray(actions), dtype=torch.long)]
    entropy = -(log_probs.exp() * log_probs).sum(dim=-1).mean()
    return -(chosen * advantages).mean() - entropy_coef * entropy
    ### END SOLUTION
'''

_Q3 = r"""
## 3. Acting, and learning CartPole (5 points)

Write the two functions the policy acts with:

* `predict_probs(states)`: the action probabilities of `model` for a batch of states (an array of
  shape $(n, 4)$), as a numpy array of shape $(n, 2)$ whose rows sum to 1 (no gradient needed);
* `sample_actions(probs)`: one action per row of `probs`, drawn with `np.random.choice`, as an integer
  array of shape $(n,)$. Softmax rows in float32 do not sum to 1 exactly enough for `np.random.choice`:
  divide each row by its sum first.

The grader then trains `model` itself, in its own loop on `CartPole-v1`: it re-initialises the network
from `make_policy_network`, plays 10 episodes at a time with your `predict_probs` and `sample_actions`,
takes an Adam step (`lr = 0.03`) on the mean of your `compute_loss` over them (`gamma = 0.99`,
`entropy_coef = 0.01`), and stops as soon as the mean return of the last 20 episodes reaches 100 (or
after 500 episodes). The network it had then is played greedily in 20 new episodes: a mean return of 40
earns half the points, 80 all of them. Your feedback shows the learning curve.

The cell below trains the same way in your notebook (the grader does not run it).
"""

_POLICY = '''
def predict_probs(states):
    """The policy's action probabilities for a batch of states: a numpy array of shape (n, 2)."""
    ### BEGIN SOLUTION
    with torch.no_grad():
        logits = model(torch.as_tensor(np.asarray(states), dtype=torch.float32))
    return torch.softmax(logits, dim=-1).numpy()
    ### END SOLUTION


def sample_actions(probs):
    """One action per row of probs, drawn with np.random.choice: an integer array of shape (n,)."""
    ### BEGIN SOLUTION
    probs = np.asarray(probs, dtype=np.float64)
    return np.array([np.random.choice(len(p), p=p / p.sum()) for p in probs])
    ### END SOLUTION
'''

_TRY = '''
# Train REINFORCE the way the grader does (not graded; a few seconds).
env = gym.make("CartPole-v1")
optimizer = torch.optim.Adam(model.parameters(), lr=0.03)
returns = []
while len(returns) < 500 and (len(returns) < 20 or np.mean(returns[-20:]) < 100):
    losses = []
    for _ in range(10):
        states, actions, rewards = [], [], []
        s, _ = env.reset()
        done = False
        while not done:
            a = int(sample_actions(predict_probs(s[None]))[0])
            states.append(s)
            actions.append(a)
            s, r, terminated, truncated, _ = env.step(a)
            rewards.append(r)
            done = terminated or truncated
        returns.append(sum(rewards))
        losses.append(compute_loss(model, np.array(states), np.array(actions), np.array(rewards),
                                   gamma=0.99, entropy_coef=0.01))
    optimizer.zero_grad()
    torch.stack(losses).mean().backward()
    optimizer.step()
print(f"{len(returns)} episodes; mean return of the last 20: {np.mean(returns[-20:]):.1f}")
'''

_NOTES = """\
* The performance check `q3_cartpole` is declared in `assignment.toml` alone (`[checks.training]`,
  protocol `reinforce`): change the target, the budget or the thresholds there, then see the pass rate
  and margins with `rlgrade validate {name} --seeds 20`.
* The cell defining `make_policy_network` and `model` is locked (restored before grading); keep
  `reference.py`'s `make_policy_network` the same, the hidden check relies on it.
"""


def _cells(name: str) -> list[nbformat.NotebookNode]:
    return [
        intro(f"{name}: REINFORCE on CartPole"),
        code(_IMPORTS, id="imports", locked=True),
        markdown(_NETWORK_TEXT, id="network-text"),
        code(_NETWORK, id="network", locked=True),
        markdown(_Q1, id="q1-text"),
        code(_RETURNS, id="q1-answer"),
        check_cell("q1-check", "q1_returns", "1"),
        markdown(_Q2, id="q2-text"),
        code(_LOSS, id="q2-answer"),
        markdown(_Q3, id="q3-text"),
        code(_POLICY, id="q3-answer"),
        code(_TRY, id="q3-try", skip=True),
        check_cell("q3-check", "q3_training", "3"),
    ]


POLICY_GRADIENT = Kind(
    name="policy-gradient",
    summary="REINFORCE in torch, trained by the grader on CartPole-v1 with a small budget: a unit check, "
            "a hidden check, a declared performance check",
    toml=_TOML, checks=_CHECKS, hidden_checks=_HIDDEN, reference=_REFERENCE, cells=_cells, notes=_NOTES,
    next_step="The performance check is declared in assignment.toml ([checks.training]); `--seeds 20` shows "
              "its pass rate and margins.",
)

"""Write ``a1_math_solution.ipynb``, the instructor's solution notebook of Assignment 1.

The notebook is committed; this script is its source. Run it after editing the
prose or the solutions: it also writes the student template
``assignments/a1_math/a1_math.ipynb`` (with the framework's ``write_template``).
Then regenerate the example submissions:

    .venv/bin/python reference_solutions/a1_math/build_solution.py
    .venv/bin/python reference_solutions/a1_math/examples/make_examples.py

Each answer sits between ``### BEGIN SOLUTION`` and ``### END SOLUTION``; the
framework replaces every such region by ``# YOUR CODE HERE`` and
``raise NotImplementedError()`` to make the student template. Everything
outside the regions (imports, data, signatures, docstrings) reaches students
as written.

The data of questions 1b, 3b, 5 and 7 are per-student parameters
(``parameters.py``): their cells are written with ``{{name}}`` placeholders,
kept in the cell's metadata (``rlgrade.parameterised_source``), and shown
here rendered with the common template's numbers (``parameters.DEFAULTS``).
The data cells are locked: the grader restores them from the student's own
parameters before a submission runs.
"""

from __future__ import annotations

from pathlib import Path

import nbformat

from grader.authoring.notebook_builder import code, markdown, notebook, write_notebook
from grader.authoring.strip_solutions import write_template
from grader.course.per_student import render_parameters

HERE = Path(__file__).resolve().parent
NOTEBOOK = HERE / "a1_math_solution.ipynb"
TEMPLATE = HERE.parent.parent / "assignments" / "a1_math" / "a1_math.ipynb"


INTRO = r"""
# Assignment 1: the mathematics of reinforcement learning

This assignment turns the formulas of the first lectures into small numpy functions: discounted
returns, the Markov property, the Bellman equations, the cross-entropy method (CEM) and the
log-derivative trick behind REINFORCE. There are 10 questions of 10 points each.

**How to work**

* Write your answers where a cell says `# YOUR CODE HERE`, and delete the line
  `raise NotImplementedError()` below it.
* Keep the names, the arguments and their order exactly as given: the grader calls your functions
  and reads your variables by name.
* The numbers of questions 1b, 3b, 5 and 7 are **your own**: every student gets different ones, and
  your answers are graded against yours. Do not edit the cells that define them (they say
  "do not edit"): the grader restores them from your own numbers before it runs your notebook.
* Only `numpy` is available. The notebook must not read files or use the network.
* Before you submit, choose *Restart kernel and run all cells*. The grader runs your notebook from top
  to bottom in a fresh Python process; a cell that raises an error leaves the names it should define
  undefined, and the checks that need them get 0 points.

**Grading.** Every question is split over several checks, so partial answers earn partial credit.
*Public* checks try a simple case and, when your answer is wrong, tell you the expected value and
often what the usual mistake is. *Hidden* checks try many more inputs: random ones, and edge cases
such as an empty list of rewards, a single reward, or $\gamma = 0$. They tell you only which kind of
input failed. A function that is right for every input the question allows passes both kinds.

**Conventions used throughout**

* An episode of length $T$ gives rewards $r_0, r_1, \dots, r_{T-1}$, where $r_t$ is the reward received
  after the action $a_t$ taken in state $s_t$. (Some slides write the same sum starting from
  $R_{t+1}$: only the index differs.)
* The discount factor satisfies $0 \le \gamma \le 1$.
* A finite MDP with $n_S$ states and $n_A$ actions is given by numpy arrays `P[s, a, s2]`
  $= p(s_2 \mid s, a)$ and `R[s, a]` $= \mathbb{E}[r \mid s, a]$; a stochastic policy by
  `policy[s, a]` $= \pi(a \mid s)$, each row summing to 1.
"""

IMPORTS = """
import numpy as np
"""

Q1_TEXT = r"""
## Question 1. The discounted return (10 points)

The agent maximises the expected *discounted return* (lecture 1):

$$G_0 = r_0 + \gamma r_1 + \gamma^2 r_2 + \dots + \gamma^{T-1} r_{T-1} = \sum_{t=0}^{T-1} \gamma^t r_t .$$

The first reward is not discounted ($\gamma^0 = 1$). With $\gamma < 1$ a reward counts less the later
it comes; with $\gamma = 0$ only the first reward counts; with $\gamma = 1$ the return is the plain sum
of the rewards.

**1a.** Write `discounted_return(rewards, gamma)`. `rewards` is a list or a 1-D numpy array (it may be
empty: an empty episode earns $0$); return $G_0$ as a float.

**1b.** A robot pays a cost for each of its moves and receives a reward at the step when it reaches its
goal. With your numbers, the rewards of its episode are `rewards_q1 = {{rewards_q1}}` and the discount
is $\gamma = {{gamma_q1}}$ (the cell below defines both). Store the discounted return of this episode in
`G0_value` (you may call your function).
"""

Q1_DATA = """
# Question 1b: the robot's episode, your own numbers (do not edit).
rewards_q1 = {{rewards_q1}}
gamma_q1 = {{gamma_q1}}
"""

Q1_FUNCTION = '''
def discounted_return(rewards, gamma):
    """Discounted return G_0 = sum_t gamma^t r_t of one episode.

    Args:
        rewards: the rewards r_0, ..., r_{T-1}, a list or 1-D array (possibly empty).
        gamma: the discount factor, 0 <= gamma <= 1.

    Returns:
        G_0 as a float.
    """
    ### BEGIN SOLUTION
    rewards = np.asarray(rewards, dtype=float)
    discounts = gamma ** np.arange(len(rewards))  # gamma^0, gamma^1, ...
    return float(np.sum(discounts * rewards))
    ### END SOLUTION
'''

Q1_VALUE = """
### BEGIN SOLUTION
G0_value = discounted_return(rewards_q1, gamma_q1)  # [-1, -1, -1, 10] and 0.9: -1 - 0.9 - 0.81 + 7.29 = 4.58
### END SOLUTION
"""

Q2_TEXT = r"""
## Question 2. Returns-to-go (10 points)

REINFORCE weights each action by the return that *follows* it, the return-to-go

$$G_t = \sum_{k=0}^{T-1-t} \gamma^k r_{t+k} = r_t + \gamma r_{t+1} + \dots + \gamma^{T-1-t} r_{T-1}.$$

Computing every $G_t$ from this definition takes $O(T^2)$ operations. The recursion

$$G_t = r_t + \gamma\, G_{t+1}, \qquad G_T = 0,$$

gives all of them in one backward pass, in $O(T)$: start at the last step and walk back to the first.

Write `returns_to_go(rewards, gamma)`. It returns a float numpy array of length $T$ whose entry $t$ is
$G_t$ (an empty array for an empty episode). Example (the course's REINFORCE lab calls this function
`get_cumulative_rewards`): with $\gamma = 0.9$, the rewards `[0, 0, 1, 0, 0, 1, 0]` give
`[1.40049, 1.5561, 1.729, 0.81, 0.9, 1.0, 0.0]`.

Two traps: the rewards may be integers, and an array made with `np.zeros_like(rewards)` would then be
an integer array that silently truncates the returns; and episodes can be long (tens of thousands of
steps), so use the recursion.
"""

Q2_FUNCTION = '''
def returns_to_go(rewards, gamma):
    """Returns-to-go G_t = r_t + gamma * G_{t+1} for every step of an episode.

    Args:
        rewards: the rewards r_0, ..., r_{T-1}, a list or 1-D array (possibly empty).
        gamma: the discount factor, 0 <= gamma <= 1.

    Returns:
        A float array of shape (T,) holding G_0, ..., G_{T-1}.
    """
    ### BEGIN SOLUTION
    rewards = np.asarray(rewards, dtype=float)
    returns = np.zeros(len(rewards))
    g = 0.0  # G_T: nothing follows the last step
    for t in reversed(range(len(rewards))):
        g = rewards[t] + gamma * g
        returns[t] = g
    return returns
    ### END SOLUTION
'''

Q3_TEXT = r"""
## Question 3. An infinite stream of constant rewards (10 points)

If the agent receives the same reward $r$ at every step forever, its return is a geometric series.
Its partial sums are

$$\sum_{k=0}^{T-1} \gamma^k r = r\,\frac{1 - \gamma^T}{1 - \gamma}
\;\xrightarrow[T \to \infty]{}\; \frac{r}{1 - \gamma} \qquad (0 \le \gamma < 1),$$

and for $\gamma \ge 1$ the series diverges (unless $r = 0$). The number $1/(1-\gamma)$ is often called
the *effective horizon*: a discount of $0.99$ values the future roughly like an agent that looks about
100 steps ahead.

**3a.** Write `infinite_constant_return(r, gamma)`, returning $r / (1-\gamma)$ as a float. If `gamma`
is not in $[0, 1)$ it raises `ValueError` (with a message saying why).

**3b.** Take your discount $\gamma = {{gamma_q3}}$ (`gamma_q3`, defined in the cell below) and a constant
reward $r > 0$. What is the smallest number of steps $T$ such that the return of the first $T$ rewards
$r_0, \dots, r_{T-1}$ is at least 99% of the infinite return? Store this integer in
`steps_to_99_percent`. (Solve the inequality with logarithms, round in the right direction, and check
your answer by summing numerically.)
"""

Q3_DATA = """
# Question 3b: your discount (do not edit).
gamma_q3 = {{gamma_q3}}
"""

Q3_FUNCTION = '''
def infinite_constant_return(r, gamma):
    """The return r + gamma r + gamma^2 r + ... of a constant reward received forever.

    Args:
        r: the reward received at every step.
        gamma: the discount factor.

    Returns:
        r / (1 - gamma) as a float.

    Raises:
        ValueError: if gamma is not in [0, 1) (the series diverges or is not a discount).
    """
    ### BEGIN SOLUTION
    if not 0 <= gamma < 1:
        raise ValueError(f"the infinite return converges only for 0 <= gamma < 1, got gamma={gamma}")
    return float(r) / (1 - gamma)
    ### END SOLUTION
'''

Q3_VALUE = """
### BEGIN SOLUTION
# 1 - gamma^T >= 0.99  <=>  gamma^T <= 0.01  <=>  T >= log(0.01) / log(gamma) (458.2... for gamma = 0.99)
steps_to_99_percent = int(np.ceil(np.log(0.01) / np.log(gamma_q3)))
### END SOLUTION
"""

Q4_TEXT = r"""
## Question 4. Which states are Markov? (10 points)

A state representation $S_t$ has the *Markov property* if, once the current state and action are
known, the past tells nothing more about what happens next:

$$p(R_t, S_{t+1} \mid S_t, A_t, R_{t-1}, S_{t-1}, A_{t-1}, \dots) = p(R_t, S_{t+1} \mid S_t, A_t).$$

**The key-and-door maze** (lecture 1). The agent walks in a grid maze; moves are deterministic. A key
lies on one cell: stepping on that cell picks the key up, and the key then disappears from the floor
and is drawn in an inventory box above the maze. The door `D` opens only if the agent holds the key;
walking through the open door gives reward $+1$ and ends the episode.

```
 inventory: [   ]
 #########
 #A  #  D#        A: agent   K: key   D: door
 #   #   #
 #  K    #
 #########
```

Candidate states at time $t$:

1. The full history: every observation and action since the start of the episode.
2. The agent's coordinates $(x, y)$.
3. The agent's coordinates, and whether the agent holds the key.
4. An image of the whole screen: the entire maze seen from above, with the agent, the key if it still
   lies on the floor, and the inventory box.

**A simplified Pong** (lecture "Intro to RL": *can you observe the ball's direction if only this
observation is available?*). The ball flies in a straight line at constant speed and bounces off the
walls and paddles. The agent moves its paddle up or down; the opponent's paddle is moved by a fixed
rule that looks only at the current positions of the ball and of the paddles. After a point the ball
is served again from the centre in a random direction.

5. A single frame of the screen: the positions of the ball and of the paddles at time $t$, nothing
   else.
6. The positions of the ball and of both paddles, together with the ball's velocity.

Store the numbers of **all** the Markov representations in the set `markov_states`, for example
`markov_states = {2, 5}`. The maze (options 1 to 4) and Pong (options 5 and 6) are graded separately.
"""

Q4_VALUE = """
### BEGIN SOLUTION
# 1: Markov. The history holds everything that happened, so nothing older can add information
#    (but it grows without bound: it is a poor state for learning).
# 2: not Markov. In front of the door, whether stepping forward opens it depends on whether the key
#    was picked up earlier, which the coordinates do not say.
# 3: Markov. Position and key status determine the effect and reward of every action.
# 4: Markov. The picture shows the position and, through the floor and the inventory box, the key.
# 5: not Markov. One frame shows where the ball is, not where it is going: the same frame can be
#    followed by different frames depending on the ball's (unseen) direction.
# 6: Markov. Positions and velocity determine the next positions (the serve's randomness after a
#    point does not depend on the past).
markov_states = {1, 3, 4, 6}
### END SOLUTION
"""

Q4_WHY_TEXT = r"""
**4b (written, 4 points, graded by a TA).** Justify your choices in the cell below: for each of the six
representations, one sentence saying why it is or is not Markov. For a representation that is not Markov,
name what the past tells about the future that the representation leaves out.
"""

Q4_WHY = r"""
<!-- BEGIN SOLUTION -->
1. **Markov.** The history contains everything observed so far, so nothing older can add information
   (it grows without bound, which makes it a poor state for learning, but it is Markov).
2. **Not Markov.** In front of the door, whether stepping forward opens it depends on whether the key was
   picked up earlier: the coordinates do not say, the past does.
3. **Markov.** Position and key status determine the effect and the reward of every action.
4. **Markov.** The screen shows the position and, through the floor and the inventory box, whether the key
   was picked up.
5. **Not Markov.** One frame shows where the ball is, not where it is going: the same frame can be followed
   by different frames, and the previous frame (the ball's direction) tells which.
6. **Markov.** Positions and velocity determine the next positions; the random serve after a point does not
   depend on the past.
<!-- END SOLUTION -->
"""

Q5_TEXT = r"""
## Question 5. The Bellman expectation equation (10 points)

The value of a policy $\pi$, $V^\pi(s) = \mathbb{E}_\pi[G_t \mid S_t = s]$, satisfies the Bellman
expectation equation

$$V^\pi(s) = \sum_a \pi(a \mid s) \Big( R(s, a) + \gamma \sum_{s'} P(s' \mid s, a)\, V^\pi(s') \Big).$$

With $R_\pi(s) = \sum_a \pi(a \mid s) R(s, a)$ and $P_\pi(s, s') = \sum_a \pi(a \mid s) P(s' \mid s, a)$
(a stochastic matrix: row $s$ is the distribution of the next state) this is a linear system:

$$V^\pi = R_\pi + \gamma P_\pi V^\pi \quad\Longleftrightarrow\quad (I - \gamma P_\pi)\, V^\pi = R_\pi ,$$

which has exactly one solution when $\gamma < 1$.

**The cleaning robot** (with your own numbers). States: 0 = battery high, 1 = battery low, 2 = battery
flat. Actions: 0 = clean, 1 = recharge (go back to the dock). Cleaning earns {{r_clean:g}}; a flat robot
cannot move, and someone has to carry it to the dock, which costs ${{r_rescue:g}}$. The discount is
$\gamma = {{robot_gamma}}$.

| state | action | next state: high, low, flat | reward |
|---|---|---|---|
| 0 high | 0 clean | {{p_stay_high}}, {{p_drain}}, 0 | {{r_clean:g}} |
| 0 high | 1 recharge | 1, 0, 0 | 0 |
| 1 low | 0 clean | 0, {{p_stay_low}}, {{p_flat}} | {{r_clean:g}} |
| 1 low | 1 recharge | 1, 0, 0 | 0 |
| 2 flat | 0 clean | 0, 0, 1 | 0 |
| 2 flat | 1 recharge | 1, 0, 0 | ${{r_rescue:g}}$ |

The robot's current policy `pi` cleans with probability {{pi_high_clean}} when the battery is high,
{{pi_low_clean}} when it is low, and always asks for help when the battery is flat.

**5a.** Write `policy_evaluation(P, R, policy, gamma)`, returning $V^\pi$ as an array of shape
$(n_S,)$ for *any* finite MDP given as arrays (not only the robot). Build $R_\pi$ and $P_\pi$ (for
instance with `np.einsum("sa,sat->st", policy, P)`) and solve the system with `np.linalg.solve`, which
is faster and more accurate than inverting the matrix.

**5b.** Store the value of the robot's policy `pi` in `V_pi`.
"""

Q5_DATA = """
# The cleaning robot, your own numbers (do not edit). States: 0 = high, 1 = low, 2 = flat battery.
# Actions: 0 = clean, 1 = recharge. P[s, a, s2] = p(s2 | s, a), R[s, a] = expected reward.
P = np.zeros((3, 2, 3))
P[0, 0] = [{{p_stay_high}}, {{p_drain}}, 0.0]
P[0, 1] = [1.0, 0.0, 0.0]
P[1, 0] = [0.0, {{p_stay_low}}, {{p_flat}}]
P[1, 1] = [1.0, 0.0, 0.0]
P[2, 0] = [0.0, 0.0, 1.0]
P[2, 1] = [1.0, 0.0, 0.0]
R = np.array([[{{r_clean}}, 0.0],
              [{{r_clean}}, 0.0],
              [0.0, {{r_rescue}}]])
pi = np.array([[{{pi_high_clean}}, {{pi_high_recharge}}],
               [{{pi_low_clean}}, {{pi_low_recharge}}],
               [0.0, 1.0]])
gamma = {{robot_gamma}}
"""

Q5_FUNCTION = '''
def policy_evaluation(P, R, policy, gamma):
    """Value of a policy: the solution of V = R_pi + gamma * P_pi @ V.

    Args:
        P: transition probabilities, shape (n_states, n_actions, n_states).
        R: expected immediate rewards, shape (n_states, n_actions).
        policy: policy[s, a] = pi(a | s), shape (n_states, n_actions).
        gamma: the discount factor, 0 <= gamma < 1.

    Returns:
        V_pi, a float array of shape (n_states,).
    """
    ### BEGIN SOLUTION
    P, R, policy = (np.asarray(x, dtype=float) for x in (P, R, policy))
    R_pi = np.sum(policy * R, axis=1)  # R_pi[s] = sum_a pi(a|s) R[s, a]
    P_pi = np.einsum("sa,sat->st", policy, P)  # P_pi[s, s2] = sum_a pi(a|s) P[s, a, s2]
    n_states = R.shape[0]
    return np.linalg.solve(np.eye(n_states) - gamma * P_pi, R_pi)
    ### END SOLUTION
'''

Q5_VALUE = """
### BEGIN SOLUTION
V_pi = policy_evaluation(P, R, pi, gamma)
### END SOLUTION
"""

Q6_TEXT = r"""
## Question 6. Value iteration (10 points)

The optimal value function $V^*$ satisfies the Bellman optimality equation

$$V^*(s) = \max_a \Big( R(s, a) + \gamma \sum_{s'} P(s' \mid s, a)\, V^*(s') \Big).$$

Value iteration turns it into an update. Start from $V_0 = 0$ and repeat

$$Q_k(s, a) = R(s, a) + \gamma \sum_{s'} P(s' \mid s, a)\, V_k(s'), \qquad V_{k+1}(s) = \max_a Q_k(s, a).$$

The update is a $\gamma$-contraction in the max norm, so $V_k \to V^*$ for $\gamma < 1$; and once
$\max_s |V_{k+1}(s) - V_k(s)| < \text{tol}$, the last iterate is within $\gamma\, \text{tol} / (1 - \gamma)$
of $V^*$ in every state.

Write `value_iteration(P, R, gamma, tol)`. It iterates until $\max_s |V_{k+1}(s) - V_k(s)| < \text{tol}$
and returns the pair `(V_star, greedy_policy)`:

* `V_star`: the last iterate $V_{k+1}$, a float array of shape $(n_S,)$;
* `greedy_policy`: an integer array of shape $(n_S,)$ holding, for every state, an action that maximises
  $R(s, a) + \gamma \sum_{s'} P(s' \mid s, a)\, V(s')$ for that $V$: the full one-step look-ahead, not
  only the immediate reward.

With numpy, `P @ V` has shape $(n_S, n_A)$: entry $(s, a)$ is $\sum_{s'} P(s' \mid s, a) V(s')$. Try your
function on the cleaning robot: is its current policy `pi` optimal?
"""

Q6_FUNCTION = '''
def value_iteration(P, R, gamma, tol=1e-8):
    """Optimal values and a greedy policy by value iteration from V = 0.

    Args:
        P: transition probabilities, shape (n_states, n_actions, n_states).
        R: expected immediate rewards, shape (n_states, n_actions).
        gamma: the discount factor, 0 <= gamma < 1.
        tol: stop when the largest change of V in one iteration is below tol.

    Returns:
        (V_star, greedy_policy): the last iterate, a float array of shape (n_states,), and the
        greedy actions with respect to it, an integer array of shape (n_states,).
    """
    ### BEGIN SOLUTION
    P, R = np.asarray(P, dtype=float), np.asarray(R, dtype=float)
    V = np.zeros(R.shape[0])
    while True:
        Q = R + gamma * P @ V  # Q[s, a] = R[s, a] + gamma * sum_s2 P[s, a, s2] V[s2]
        V_new = Q.max(axis=1)
        converged = np.max(np.abs(V_new - V)) < tol
        V = V_new
        if converged:
            break
    greedy_policy = np.argmax(R + gamma * P @ V, axis=1)
    return V, greedy_policy
    ### END SOLUTION
'''

Q7_TEXT = r"""
## Question 7. The tabular cross-entropy update (10 points)

The cross-entropy method for a tabular policy (lecture 1) repeats: play $N$ sessions with the current
policy, keep the *elite* sessions (those whose total reward reaches a percentile), and fit the new
policy to the elite (state, action) pairs by maximum likelihood:

$$\pi_{t+1}(a \mid s) = \frac{\sum_{(s_i, a_i) \in \text{elite}} [s_i = s]\,[a_i = a]}
{\sum_{(s_i, a_i) \in \text{elite}} [s_i = s]} .$$

So $\pi_{t+1}(a \mid s)$ is the fraction of the elite visits of state $s$ in which action $a$ was taken.
For a state that no elite pair visits the formula is $0/0$: keep its row *uniform*, $1 / n_A$ for every
action, so that the agent keeps exploring there.

Write `tabular_cem_update(elite_states, elite_actions, n_states, n_actions)`. `elite_states` and
`elite_actions` are equally long sequences of integers (the pairs of all elite sessions, one after the
other; possibly empty). Return the new policy, an array of shape `(n_states, n_actions)` whose rows
sum to 1. (In Assignment 2 the same update appears as `get_new_policy(elite_states, elite_actions)`
for the Taxi environment.)

Example (your own): `elite_states = {{q7_states}}`, `elite_actions = {{q7_actions}}`, {{q7_n_states}}
states and {{q7_n_actions}} actions give `{{q7_policy_text!s}}`.
"""

Q7_FUNCTION = '''
def tabular_cem_update(elite_states, elite_actions, n_states, n_actions):
    """New tabular policy from elite (state, action) pairs; unvisited states stay uniform.

    Args:
        elite_states: states of the elite pairs, a sequence of ints (possibly empty).
        elite_actions: actions of the elite pairs, as long as elite_states.
        n_states: number of states.
        n_actions: number of actions.

    Returns:
        The policy pi[s, a], a float array of shape (n_states, n_actions) whose rows sum to 1.
    """
    ### BEGIN SOLUTION
    counts = np.zeros((n_states, n_actions))
    for s, a in zip(elite_states, elite_actions, strict=True):
        counts[s, a] += 1
    visits = counts.sum(axis=1)
    policy = np.full((n_states, n_actions), 1.0 / n_actions)
    visited = visits > 0
    policy[visited] = counts[visited] / visits[visited, None]
    return policy
    ### END SOLUTION
'''

Q8_TEXT = r"""
## Question 8. The Gaussian cross-entropy update (10 points)

For continuous parameters, such as the weights of a policy network (lecture "Intro to RL":
*θ = mean(top 20% best weights), std = std(top 20% best weights)*), CEM samples from a Gaussian
$q = \mathcal{N}(\mu, \operatorname{diag}(\sigma^2))$ and updates it to minimise the cross-entropy to the
elites $\mathcal{M}$:

$$q^{k+1} = \arg\min_q \Big[ -\frac{1}{M} \sum_{x \in \mathcal{M}} \log q(x) \Big], \qquad
-\log q(x) = \sum_j \Big( \frac{(x_j - \mu_j)^2}{2 \sigma_j^2} + \log \sigma_j + \tfrac12 \log 2\pi \Big).$$

Setting the derivatives with respect to $\mu_j$ and $\sigma_j$ to zero gives the maximum-likelihood
estimates

$$\mu_j = \frac{1}{M} \sum_{i=1}^{M} x_{ij}, \qquad \sigma_j^2 = \frac{1}{M} \sum_{i=1}^{M} (x_{ij} - \mu_j)^2 .$$

Note the $\frac{1}{M}$, not $\frac{1}{M - 1}$: `np.std(x, axis=0)` (whose default is `ddof=0`) computes
it. The "unbiased" variance with `ddof=1` is *not* the minimiser, and is not even defined for a single
elite.

Write `gaussian_cem_update(elites)`. `elites` is an array of shape $(M, d)$, one elite per row; return
the pair `(mean, std)`, two float arrays of shape $(d,)$.
"""

Q8_FUNCTION = '''
def gaussian_cem_update(elites):
    """Diagonal Gaussian minimising the cross-entropy to the elites (maximum likelihood).

    Args:
        elites: array of shape (M, d), one elite parameter vector per row (M >= 1).

    Returns:
        (mean, std): two float arrays of shape (d,).
    """
    ### BEGIN SOLUTION
    elites = np.asarray(elites, dtype=float)
    mean = elites.mean(axis=0)
    std = elites.std(axis=0)  # ddof=0: divide by M, the maximum-likelihood estimate
    return mean, std
    ### END SOLUTION
'''

Q9_TEXT = r"""
## Question 9. The log-derivative trick (10 points)

Policy gradients rest on the log-derivative trick (lecture "Intro to RL"):

$$\nabla_\theta\, \mathbb{E}_{x \sim p_\theta}[f(x)] = \sum_x \nabla_\theta p_\theta(x)\, f(x)
= \sum_x p_\theta(x)\, \nabla_\theta \log p_\theta(x)\, f(x)
= \mathbb{E}_{x \sim p_\theta}\big[f(x)\, \nabla_\theta \log p_\theta(x)\big],$$

which needs only samples of $x$ and the gradient of $\log p_\theta$, even when $f$ is not
differentiable. Take a softmax policy over $K$ actions with logits $\theta \in \mathbb{R}^K$:

$$\pi_\theta(a) = \frac{e^{\theta_a}}{\sum_b e^{\theta_b}}, \qquad
\log \pi_\theta(a) = \theta_a - \log \sum_b e^{\theta_b}, \qquad
\frac{\partial \log \pi_\theta(a)}{\partial \theta_j} = [j = a] - \pi_\theta(j).$$

In vector form: $\nabla_\theta \log \pi_\theta(a) = \mathrm{onehot}(a) - \pi_\theta$.

Write `grad_log_softmax(logits, a)`, returning this gradient as an array of shape $(K,)$. Logits can
be large: `np.exp(1000.0)` overflows to `inf`. Since adding the same constant to every logit does not
change the softmax, subtract `max(logits)` before exponentiating. The hidden checks compare your
gradient with finite differences of $\log \pi_\theta(a)$.
"""

Q9_FUNCTION = '''
def grad_log_softmax(logits, a):
    """Gradient of log softmax(logits)[a] with respect to the logits.

    Args:
        logits: array of shape (K,).
        a: the action, an int in 0..K-1.

    Returns:
        onehot(a) - softmax(logits), a float array of shape (K,).
    """
    ### BEGIN SOLUTION
    logits = np.asarray(logits, dtype=float)
    z = np.exp(logits - logits.max())  # shifting by the max avoids overflow
    probs = z / z.sum()
    grad = -probs
    grad[a] += 1.0
    return grad
    ### END SOLUTION
'''

Q10_TEXT = r"""
## Question 10. REINFORCE on a bandit (10 points)

In a $K$-armed bandit every episode is a single step: the agent pulls an arm $a \sim \pi_\theta$ (a softmax
policy with logits $\theta$) and receives a random reward $r$. The objective is
$J(\theta) = \mathbb{E}_{a \sim \pi_\theta}[r]$ and, by the log-derivative trick,
$\nabla_\theta J = \mathbb{E}\big[r\, \nabla_\theta \log \pi_\theta(a)\big]$. Given $N$ samples
$(a_i, r_i)$ collected with the current policy, REINFORCE estimates it by the sample mean

$$\hat g = \frac{1}{N} \sum_{i=1}^{N} r_i\, \nabla_\theta \log \pi_\theta(a_i)
= \frac{1}{N} \sum_{i=1}^{N} r_i \big(\mathrm{onehot}(a_i) - \pi_\theta\big).$$

The estimate is unbiased: as $N \to \infty$ it tends to $\nabla_\theta J$, whose entry $j$ is
$\pi_\theta(j)\big(\bar r_j - J(\theta)\big)$ where $\bar r_j$ is the mean reward of arm $j$. Arms better
than average get their logits pushed up.

Write `reinforce_bandit_estimate(logits, actions, rewards)`: `logits` has shape $(K,)$, `actions` holds
$N \ge 1$ arm indices and `rewards` the $N$ rewards (lists or arrays). Return $\hat g$, an array of
shape $(K,)$. Take the mean, not the sum, over the samples. You may reuse `grad_log_softmax`.
"""

Q10_FUNCTION = '''
def reinforce_bandit_estimate(logits, actions, rewards):
    """REINFORCE estimate (1/N) sum_i r_i grad log pi(a_i) for a softmax bandit policy.

    Args:
        logits: array of shape (K,).
        actions: the N >= 1 arms pulled, ints in 0..K-1.
        rewards: the N rewards received.

    Returns:
        The gradient estimate, a float array of shape (K,).
    """
    ### BEGIN SOLUTION
    logits = np.asarray(logits, dtype=float)
    z = np.exp(logits - logits.max())
    probs = z / z.sum()
    actions = np.asarray(actions, dtype=int)
    rewards = np.asarray(rewards, dtype=float)
    grads = np.eye(len(logits))[actions] - probs  # row i: grad log pi(a_i)
    return np.mean(rewards[:, None] * grads, axis=0)
    ### END SOLUTION
'''

OUTRO = r"""
## Before you submit

* *Restart the kernel and run all cells*: every cell should run without an error.
* Check that no `raise NotImplementedError()` is left in a question you answered.
* The public checks show you what a simple case should give; the hidden checks also try random inputs
  and edge cases (empty and single-step episodes, $\gamma = 0$ and $\gamma$ close to 1, unvisited
  states, a single elite, large logits). Test your functions on such inputs yourself.
"""


def build() -> nbformat.NotebookNode:
    """The solution notebook, cell by cell in reading order.

    Cells quoting per-student numbers are ``parameterised``; the cells defining them are also ``locked``.
    The written part's two cells and question 3b's data cell have their own ids, so that the other cells
    keep theirs (``a1-cell-NN``, numbered in order).
    """
    cells = [
        markdown(INTRO), code(IMPORTS),
        markdown(Q1_TEXT, parameterised=True), code(Q1_DATA, locked=True, parameterised=True),
        code(Q1_FUNCTION), code(Q1_VALUE),
        markdown(Q2_TEXT), code(Q2_FUNCTION),
        markdown(Q3_TEXT, parameterised=True), code(Q3_FUNCTION),
        code(Q3_DATA, id="a1-cell-03b-data", locked=True, parameterised=True), code(Q3_VALUE),
        markdown(Q4_TEXT), code(Q4_VALUE),
        markdown(Q4_WHY_TEXT, id="a1-cell-04b-text"),
        markdown(Q4_WHY, id="a1-cell-04b-answer", manual="q4_justification"),
        markdown(Q5_TEXT, parameterised=True), code(Q5_DATA, locked=True, parameterised=True),
        code(Q5_FUNCTION), code(Q5_VALUE),
        markdown(Q6_TEXT), code(Q6_FUNCTION),
        markdown(Q7_TEXT, parameterised=True), code(Q7_FUNCTION),
        markdown(Q8_TEXT), code(Q8_FUNCTION),
        markdown(Q9_TEXT), code(Q9_FUNCTION),
        markdown(Q10_TEXT), code(Q10_FUNCTION),
        markdown(OUTRO),
    ]
    nb = notebook(cells, "a1_math", id_prefix="a1-cell")
    # The common template's numbers; each student's notebook is rendered with their own (grader.course.parameters).
    nb = render_parameters(nb, _defaults())
    nbformat.validate(nb)
    return nb


def _defaults() -> dict:
    import importlib.util  # noqa: PLC0415

    spec = importlib.util.spec_from_file_location("a1_math_parameters_for_build", HERE / "parameters.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.DEFAULTS


def main() -> None:
    write_notebook(build(), NOTEBOOK)
    print(f"wrote {NOTEBOOK}")
    write_template(NOTEBOOK, TEMPLATE)
    print(f"wrote {TEMPLATE}")


if __name__ == "__main__":
    main()

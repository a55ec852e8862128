"""Write ``a3_policy_gradient_solution.ipynb``, the instructor's solution notebook of Assignment 3.

The notebook is committed; this script is its source. Run it after editing the prose or the
solutions: it also writes the student template ``assignments/a3_policy_gradient/a3_policy_gradient.ipynb``
(with the framework's ``write_template``). Then regenerate the example submissions:

    .venv/bin/python reference_solutions/a3_policy_gradient/build_solution.py
    .venv/bin/python reference_solutions/a3_policy_gradient/examples/make_examples.py

Each answer sits between ``### BEGIN SOLUTION`` and ``### END SOLUTION``; the framework replaces every
such region by ``# YOUR CODE HERE`` and ``raise NotImplementedError()``. Cells tagged ``instructor``
hold the fixed protocol (network, optimiser, batch update): the grader uses its own copy of them
(``assignments/a3_policy_gradient/harness.py``), so editing them changes nothing but the student's own
training. Cells tagged ``skip-grading`` are the student's own training runs, which the grader does not
execute.
"""

from __future__ import annotations

from pathlib import Path

import nbformat

from grader.authoring.notebook_builder import code, markdown, notebook, write_notebook
from grader.authoring.strip_solutions import write_template

HERE = Path(__file__).resolve().parent
NAME = "a3_policy_gradient"
NOTEBOOK = HERE / f"{NAME}_solution.ipynb"
TEMPLATE = HERE.parent.parent / "assignments" / NAME / f"{NAME}.ipynb"

INSTRUCTOR = ("instructor",)
"""Tags of the cells that fix the protocol; students run them as they are."""


INTRO = r"""
# Assignment 3: policy optimisation with REINFORCE

In this lab you train a neural-network policy for `CartPole-v1` with the policy-gradient method of the
lectures, REINFORCE, and then improve it with a learned baseline. You write the mathematics; the
network, the optimiser and the training loop are given.

**How to work**

* Write your answers where a cell says `# YOUR CODE HERE`, and delete the line
  `raise NotImplementedError()` below it. Keep the names and arguments exactly as given: the grader
  calls your functions by name.
* Cells marked **instructor cell** fix the protocol (the network architecture, the optimiser, the batch
  update). Run them as they are. The grader uses its own copy of them, so that every student's code
  is trained and compared in the same way.
* Cells tagged `skip-grading` (the training loops) are *not* run by the grader: train there as long as
  you like. Every other cell must run quickly; the grader runs the notebook from top to bottom in a fresh
  process, and a cell that raises leaves its names undefined.
* Available: `numpy`, `torch` and `gymnasium`. No files, no network.

**Grading** (100 points). *Unit checks* call your functions on fixed inputs and compare them with the
exact values to about $10^{-6}$: the probabilities, the sampling, the returns, the loss and its gradient
on a network whose weights the grader fixes, the sign and the scale of the entropy bonus, and that the
baseline receives no gradient from the policy loss. Public checks tell you the expected value and the
usual mistake; hidden ones try more inputs. *Learning checks* (questions 6 and 9) train your functions
inside the grader's own loop on `CartPole-v1`, in environments the grader owns, seeded per student:
batches of 10 episodes, one Adam step per batch, at most 1500 episodes. Training stops as soon as
the mean of the last 100 training returns reaches 475, and the network *at that moment* is evaluated
greedily (the most probable action) on 100 new episodes. Each of the evaluation means 100, 200, 300
and 350 earns a quarter of the points, provided the training itself shows learning (a mean of 100
training returns of at least 100; a random policy scores about 22). If the target is not reached, the
moment with the best mean of 100 is evaluated instead; a run that falls short is repeated once with
another seed and the better attempt counts. Your feedback shows the learning curves.
"""

IMPORTS = """
import gymnasium as gym
import numpy as np
import torch
from torch import nn
"""

ENV_TEXT = r"""
## The environment

`CartPole-v1`: push a cart left (action 0) or right (action 1) to keep a pole upright. The state has 4
numbers (cart position and velocity, pole angle and angular velocity); every step earns a reward of 1,
and an episode ends when the pole falls or after 500 steps. A random policy lasts about 22 steps; the
task counts as solved at a mean return of 475.
"""

ENV = """
env = gym.make("CartPole-v1")
state_dim = env.observation_space.shape[0]
n_actions = env.action_space.n
print("state_dim =", state_dim, " n_actions =", n_actions)
"""

NETWORK_TEXT = r"""
## The policy network (instructor cell)

The policy $\pi_\theta(a \mid s)$ is a small network that maps a state to one *logit* per action; the
probabilities are their softmax. Its architecture and the optimiser are fixed: one hidden layer of 16
ReLU units, Adam with learning rate 0.03. The constants below are those of the grader's protocol.
"""

NETWORK = """
# Instructor cell: run it as it is (the grader builds the same network and optimiser).
HIDDEN_SIZE = 16
LEARNING_RATE = 0.03
GAMMA = 0.99
ENTROPY_COEF = 0.01
SESSIONS_PER_UPDATE = 10


def make_policy_network():
    \"\"\"state (batch, state_dim) -> logits (batch, n_actions).\"\"\"
    return nn.Sequential(nn.Linear(state_dim, HIDDEN_SIZE), nn.ReLU(), nn.Linear(HIDDEN_SIZE, n_actions))


torch.manual_seed(0)
model = make_policy_network()
optimizer = torch.optim.Adam(model.parameters(), lr=LEARNING_RATE)
"""

Q1_TEXT = r"""
## Question 1. The policy's probabilities (8 points)

Write `predict_probs(states)`: given a batch of states (a numpy array of shape `(batch, state_dim)`),
return the action probabilities of the policy `model` as a **numpy** array of shape
`(batch, n_actions)` whose rows sum to 1. Convert the states with `torch.as_tensor(states,
dtype=torch.float32)`, compute the logits with `model`, and take the softmax over the actions (the last
axis). No gradient is needed here: wrap the computation in `with torch.no_grad():`, then `.numpy()`.

Use `torch.softmax`: computing `exp(logits) / sum(exp(logits))` yourself overflows for large logits.
"""

Q1 = '''
def predict_probs(states):
    """Action probabilities of the policy `model`.

    Args:
        states: numpy array of shape (batch, state_dim).

    Returns:
        numpy array of shape (batch, n_actions); every row sums to 1.
    """
    ### BEGIN SOLUTION
    states = torch.as_tensor(np.asarray(states), dtype=torch.float32)
    with torch.no_grad():
        logits = model(states)
    return torch.softmax(logits, dim=-1).numpy()
    ### END SOLUTION
'''

Q2_TEXT = r"""
## Question 2. Sampling actions from the policy (7 points)

REINFORCE learns *on-policy*: it plays with actions drawn from $\pi_\theta(\cdot \mid s)$ and then makes
the actions that led to high returns more probable. Write `sample_actions(probs)`: given a batch of
probability rows (shape `(batch, n_actions)`), draw one action per row from that row's distribution,
with numpy's global random generator (the grader seeds it), and return the actions as an integer array
of shape `(batch,)`. It must work for any number of actions.

`np.random.choice(n_actions, p=row)` draws from one row; a loop over the rows is fine. (A faster way:
draw one uniform number $u$ per row and count how many entries of the row's cumulative sum are $\le u$.)
"""

Q2 = '''
def sample_actions(probs):
    """One action per row of `probs`, drawn from that row's distribution.

    Args:
        probs: array of shape (batch, n_actions); every row sums to 1.

    Returns:
        int array of shape (batch,).
    """
    ### BEGIN SOLUTION
    probs = np.asarray(probs, dtype=np.float64)
    cumulative = np.cumsum(probs, axis=1)
    u = np.random.random((len(probs), 1)) * cumulative[:, -1:]  # scaled: rows may sum to 1 only up to rounding
    return np.sum(u >= cumulative[:, :-1], axis=1).astype(np.int64)
    ### END SOLUTION
'''

SESSION_TEXT = r"""
## Playing a session (instructor cell)

`generate_session` plays one episode with your policy and returns its states, actions and rewards as
arrays of lengths $T$. (The grader plays its own episodes, 10 at a time in environments it owns, with
one call of `sample_actions(predict_probs(states))` per step for all of them.)
"""

SESSION = '''
# Instructor cell.
def generate_session(env, t_max=1000):
    """Play one episode with the current policy: (states, actions, rewards) as numpy arrays."""
    states, actions, rewards = [], [], []
    s, _ = env.reset()
    for _ in range(t_max):
        a = int(sample_actions(predict_probs(s[None]))[0])
        new_s, r, terminated, truncated, _ = env.step(a)
        states.append(s)
        actions.append(a)
        rewards.append(r)
        s = new_s
        if terminated or truncated:
            break
    return (np.array(states, dtype=np.float32), np.array(actions, dtype=np.int64),
            np.array(rewards, dtype=np.float32))
'''

Q3_TEXT = r"""
## Question 3. Returns-to-go (8 points)

The log-derivative trick of the lectures,

$$\nabla_\theta\, \mathbb{E}_{x \sim p_\theta}[f(x)]
= \mathbb{E}_{x \sim p_\theta}\big[f(x)\, \nabla_\theta \log p_\theta(x)\big],$$

applied to whole episodes gives the policy gradient. An action cannot change the rewards received
before it, so each step $t$ is weighted by the return that follows it, the *return-to-go*

$$G_t = \sum_{k \ge 0} \gamma^k r_{t+k} = r_t + \gamma\, G_{t+1}, \qquad G_{T} = 0 .$$

Write `get_cumulative_rewards(rewards, gamma)`, returning $G_0, \dots, G_{T-1}$ as a float array of
length $T$. Compute it backwards, from the last step, in one pass. Example: $\gamma = 0.9$ and rewards
`[0, 0, 1, 0, 0, 1, 0]` give `[1.40049, 1.5561, 1.729, 0.81, 0.9, 1.0, 0.0]`.
"""

Q3 = '''
def get_cumulative_rewards(rewards, gamma=0.99):
    """Returns-to-go G_t = r_t + gamma * G_{t+1} of one session.

    Args:
        rewards: the T rewards r_0, ..., r_{T-1} (a list or an array).
        gamma: the discount factor.

    Returns:
        float numpy array of shape (T,).
    """
    ### BEGIN SOLUTION
    rewards = np.asarray(rewards, dtype=np.float64)
    returns = np.zeros(len(rewards))
    g = 0.0
    for t in reversed(range(len(rewards))):
        g = rewards[t] + gamma * g
        returns[t] = g
    return returns
    ### END SOLUTION
'''

Q4_TEXT = r"""
## Question 4. One-hot actions (4 points)

To pick $\log \pi_\theta(a_t \mid s_t)$ out of the matrix of log-probabilities (one row per step, one column
per action), multiply it by the one-hot encoding of the actions and sum over the actions. Write
`to_one_hot(y_tensor, ndims)`: `y_tensor` is a torch tensor of $n$ integer labels; return a **float**
tensor of shape `(n, ndims)` with a single 1 per row, in column `y_tensor[i]`.
"""

Q4 = '''
def to_one_hot(y_tensor, ndims):
    """One-hot encoding of integer labels as a float tensor of shape (len(y_tensor), ndims)."""
    ### BEGIN SOLUTION
    y_tensor = y_tensor.long().reshape(-1, 1)
    return torch.zeros(y_tensor.shape[0], ndims).scatter_(1, y_tensor, 1.0)
    ### END SOLUTION
'''

Q5_TEXT = r"""
## Question 5. The REINFORCE loss with an entropy bonus (18 points)

For one session of $T$ steps, REINFORCE estimates the gradient of the expected return by the gradient of

$$\hat J(\theta) = \frac{1}{T} \sum_{t=0}^{T-1} \log \pi_\theta(a_t \mid s_t)\, \hat G_t ,$$

where the weights $\hat G_t$ are treated as constants. Two refinements make it learn much faster:

* **Normalised returns.** Instead of the raw $G_t$, use $\hat G_t = \dfrac{G_t - \operatorname{mean}(G)}
  {\operatorname{std}(G) + 10^{-8}}$, with the mean and the standard deviation over the $T$ steps of the
  session. Use the *population* standard deviation: `np.std(G)`, or `G.std(unbiased=False)` in torch
  (torch's default `G.std()` divides by $T - 1$). Subtracting the mean is a baseline (question 10 shows
  why that keeps the estimate unbiased); dividing by the std fixes the scale of the step.
* **Entropy bonus.** The policy's entropy $H(\pi_\theta(\cdot \mid s)) = -\sum_a \pi_\theta(a \mid s)
  \log \pi_\theta(a \mid s)$ is largest for a uniform policy. Rewarding it, with a small coefficient
  $c$, keeps the policy exploring instead of becoming deterministic too early.

We *maximise* $\hat J$ plus the bonus, so the loss to *minimise* is

$$L(\theta) = -\hat J(\theta) - c \cdot \frac{1}{T} \sum_{t=0}^{T-1} H\big(\pi_\theta(\cdot \mid s_t)\big).$$

Write `compute_loss(model, states, actions, rewards, *, gamma, entropy_coef)`, returning $L$ as a scalar
torch tensor (which `train_on_batch` below calls `.backward()` on). `states` has shape `(T, state_dim)`,
`actions` and `rewards` have length $T$ (numpy arrays); `gamma` and `entropy_coef` are passed by
keyword. Use the network passed as `model` (the grader
passes its own), `torch.log_softmax` for the log-probabilities (taking `log` of the softmax loses
precision), your `get_cumulative_rewards` and `to_one_hot`.
"""

Q5 = '''
def compute_loss(model, states, actions, rewards, *, gamma=0.99, entropy_coef=0.01):
    """REINFORCE loss of one session: -mean(log pi(a_t|s_t) * G_hat_t) - entropy_coef * mean entropy.

    Args:
        model: the policy network (logits of the actions).
        states: float array of shape (T, state_dim).
        actions: int array of shape (T,).
        rewards: float array of shape (T,).
        gamma: the discount factor.
        entropy_coef: the weight of the entropy bonus.

    Returns:
        A scalar torch tensor.
    """
    ### BEGIN SOLUTION
    states = torch.as_tensor(np.asarray(states), dtype=torch.float32)
    actions = torch.as_tensor(np.asarray(actions), dtype=torch.int64)
    returns = np.asarray(get_cumulative_rewards(rewards, gamma))
    returns = (returns - returns.mean()) / (returns.std() + 1e-8)
    returns = torch.as_tensor(returns, dtype=torch.float32)

    logits = model(states)
    log_probs = torch.log_softmax(logits, dim=-1)
    probs = torch.exp(log_probs)
    log_probs_for_actions = torch.sum(log_probs * to_one_hot(actions, logits.shape[-1]), dim=1)
    entropy = -torch.sum(probs * log_probs, dim=1).mean()
    J_hat = torch.mean(log_probs_for_actions * returns)
    return -J_hat - entropy_coef * entropy
    ### END SOLUTION
'''

TRAIN_TEXT = r"""
## Training (instructor cells)

The lecture's algorithm: play a few sessions with the current policy, average the gradient estimate
over them, take a step, repeat. `train_on_batch` takes one Adam step on the mean of your
`compute_loss` over a batch of sessions; `train_on_session` is the same for a single session. The
grader's learning check does exactly this with batches of 10 sessions.
"""

TRAIN = '''
# Instructor cell: the batch update of the grader's protocol.
def train_on_batch(sessions, gamma=GAMMA, entropy_coef=ENTROPY_COEF):
    """One Adam step on the mean of compute_loss over sessions [(states, actions, rewards), ...]."""
    optimizer.zero_grad()
    losses = [compute_loss(model, s, a, r, gamma=gamma, entropy_coef=entropy_coef) for s, a, r in sessions]
    torch.stack([loss.reshape(()) for loss in losses]).mean().backward()
    optimizer.step()
    return [float(np.sum(r)) for _, _, r in sessions]


def train_on_session(states, actions, rewards, gamma=GAMMA, entropy_coef=ENTROPY_COEF):
    """train_on_batch on a single session; returns its total reward."""
    return train_on_batch([(states, actions, rewards)], gamma, entropy_coef)[0]
'''

Q6_TEXT = r"""
## Question 6. REINFORCE learns CartPole (15 points)

Train your policy below (this cell is tagged `skip-grading`: the grader does not run it, it trains your
functions with its own copy of this loop). With correct answers the mean of the last 100 returns usually
reaches 475 after 300 to 1400 episodes, in a few seconds. REINFORCE is noisy: a run can get stuck or,
after it has solved the task, collapse; run the cell again from a fresh network to see the spread.
The grader evaluates the network at the moment the target is first reached.
"""

TRAIN_LOOP = """
torch.manual_seed(1)
model = make_policy_network()
optimizer = torch.optim.Adam(model.parameters(), lr=LEARNING_RATE)
returns_log = []
for update in range(150):
    sessions = [generate_session(env) for _ in range(SESSIONS_PER_UPDATE)]
    returns_log += train_on_batch(sessions)
    mean_100 = np.mean(returns_log[-100:])
    if update % 10 == 0:
        print(f"{len(returns_log)} episodes: mean of the last 100 returns = {mean_100:.1f}")
    if len(returns_log) >= 100 and mean_100 >= 475:
        print(f"Solved after {len(returns_log)} episodes.")
        break
"""

Q7_TEXT = r"""
## Question 7. Advantages with a learned baseline (6 points)

Subtracting a *baseline* $b(s_t)$ that does not depend on the action from the weights leaves the expected
gradient unchanged (question 10) but can reduce its variance a lot. A good baseline is the state's value
$V(s_t) \approx \mathbb{E}[G_t \mid s_t]$, learned by a second network. The weights become the
*advantages*

$$A_t = G_t - V(s_t),$$

positive for actions that did better than expected from that state. Write
`compute_advantages(rewards, values, gamma)`: `rewards` and `values` (the $V(s_t)$) are numpy arrays of
length $T$; return $A$ as a float array of length $T$.
"""

VALUE_NETWORK = """
# Instructor cell: the value network (the grader builds the same).
VALUE_LEARNING_RATE = 0.01


def make_value_network():
    \"\"\"state (batch, state_dim) -> V(s) (batch, 1).\"\"\"
    return nn.Sequential(nn.Linear(state_dim, HIDDEN_SIZE), nn.ReLU(), nn.Linear(HIDDEN_SIZE, 1))


torch.manual_seed(0)
value_model = make_value_network()
value_optimizer = torch.optim.Adam(value_model.parameters(), lr=VALUE_LEARNING_RATE)
"""

Q7 = '''
def compute_advantages(rewards, values, gamma=0.99):
    """Advantages A_t = G_t - V(s_t) of one session.

    Args:
        rewards: float array of shape (T,).
        values: the baseline V(s_t), float array of shape (T,).
        gamma: the discount factor.

    Returns:
        float numpy array of shape (T,).
    """
    ### BEGIN SOLUTION
    return get_cumulative_rewards(rewards, gamma) - np.asarray(values, dtype=np.float64).reshape(-1)
    ### END SOLUTION
'''

Q8_TEXT = r"""
## Question 8. The losses of REINFORCE with a baseline (12 points)

Write `compute_baseline_losses(model, value_model, states, actions, rewards, *, gamma, entropy_coef)`,
returning the pair `(policy_loss, value_loss)` of scalar torch tensors:

* `policy_loss`: the loss of question 5 with the normalised **advantages** $\hat A_t = (A_t -
  \operatorname{mean}(A)) / (\operatorname{std}(A) + 10^{-8})$ (population std) in place of $\hat G_t$,
  entropy bonus included;
* `value_loss`: the mean squared error $\frac{1}{T} \sum_t \big(V(s_t) - G_t\big)^2$, which trains the
  value network to predict the returns.

The baseline must receive **no gradient from the policy loss**: for the policy, the advantages are
constants. If the gradient of `policy_loss` reached `value_model`, the "baseline" would be trained to make
the policy loss small instead of predicting the returns. Compute the advantages from `values.detach()`
(or from numpy values, with your `compute_advantages`); keep the gradient in `value_loss`.
"""

Q8 = '''
def compute_baseline_losses(model, value_model, states, actions, rewards, *, gamma=0.99, entropy_coef=0.01):
    """(policy_loss, value_loss) of REINFORCE with a learned state-value baseline, for one session.

    Args:
        model: the policy network (logits).
        value_model: the value network (one output per state).
        states: float array of shape (T, state_dim).
        actions: int array of shape (T,).
        rewards: float array of shape (T,).
        gamma: the discount factor.
        entropy_coef: the weight of the entropy bonus.

    Returns:
        (policy_loss, value_loss): two scalar torch tensors.
    """
    ### BEGIN SOLUTION
    states = torch.as_tensor(np.asarray(states), dtype=torch.float32)
    actions = torch.as_tensor(np.asarray(actions), dtype=torch.int64)
    values = value_model(states).reshape(-1)
    returns = torch.as_tensor(get_cumulative_rewards(rewards, gamma), dtype=torch.float32)
    advantages = compute_advantages(rewards, values.detach().numpy(), gamma)  # numpy: no gradient flows back
    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    advantages = torch.as_tensor(advantages, dtype=torch.float32)

    logits = model(states)
    log_probs = torch.log_softmax(logits, dim=-1)
    probs = torch.exp(log_probs)
    log_probs_for_actions = torch.sum(log_probs * to_one_hot(actions, logits.shape[-1]), dim=1)
    entropy = -torch.sum(probs * log_probs, dim=1).mean()
    policy_loss = -torch.mean(log_probs_for_actions * advantages) - entropy_coef * entropy
    value_loss = torch.mean((values - returns) ** 2)
    return policy_loss, value_loss
    ### END SOLUTION
'''

TRAIN_BASELINE = '''
# Instructor cell: the batch update with a baseline (what the grader does).
def train_with_baseline_on_batch(sessions, gamma=GAMMA, entropy_coef=ENTROPY_COEF):
    """One Adam step of each network on the mean losses over a batch of sessions."""
    optimizer.zero_grad()
    value_optimizer.zero_grad()
    pairs = [compute_baseline_losses(model, value_model, s, a, r, gamma=gamma, entropy_coef=entropy_coef)
             for s, a, r in sessions]
    policy_loss = torch.stack([p.reshape(()) for p, _ in pairs]).mean()
    value_loss = torch.stack([v.reshape(()) for _, v in pairs]).mean()
    (policy_loss + value_loss).backward()
    optimizer.step()
    value_optimizer.step()
    return [float(np.sum(r)) for _, _, r in sessions]
'''

Q9_TEXT = r"""
## Question 9. REINFORCE with a baseline learns CartPole (12 points)

The same protocol as question 6, now with `compute_baseline_losses` and the value network (trained by
Adam with learning rate 0.01; the policy keeps 0.03). Train it yourself below; the grader does the same
in its own loop. With correct answers the target is usually reached after 450 to 1150 episodes.
"""

TRAIN_LOOP_BASELINE = """
torch.manual_seed(2)
model = make_policy_network()
optimizer = torch.optim.Adam(model.parameters(), lr=LEARNING_RATE)
value_model = make_value_network()
value_optimizer = torch.optim.Adam(value_model.parameters(), lr=VALUE_LEARNING_RATE)
returns_log = []
for update in range(150):
    sessions = [generate_session(env) for _ in range(SESSIONS_PER_UPDATE)]
    returns_log += train_with_baseline_on_batch(sessions)
    mean_100 = np.mean(returns_log[-100:])
    if update % 10 == 0:
        print(f"{len(returns_log)} episodes: mean of the last 100 returns = {mean_100:.1f}")
    if len(returns_log) >= 100 and mean_100 >= 475:
        print(f"Solved after {len(returns_log)} episodes.")
        break
"""

Q10_TEXT = r"""
## Question 10. Why a baseline leaves the gradient unbiased (10 points)

Take a $K$-armed bandit: one step per episode, arm $a \sim \pi_\theta$ (softmax of logits $\theta$), reward
$r$ with mean $\mu_a$. The objective is $J(\theta) = \sum_a \pi_\theta(a) \mu_a$ and its exact gradient is
$\partial J / \partial \theta_j = \pi_\theta(j)\,(\mu_j - J)$. From $N$ pulls $(a_i, r_i)$, REINFORCE with a
baseline $b_i$ estimates it by the mean of

$$g_i = (r_i - b_i)\, \nabla_\theta \log \pi_\theta(a_i) = (r_i - b_i)\,\big(\mathrm{onehot}(a_i) -
\pi_\theta\big).$$

**10a.** Write `bandit_gradient_samples(logits, actions, rewards, baseline)`, returning the $N$ estimates
$g_i$ as an array of shape $(N, K)$. `baseline` is either one number (the same $b$ for every pull) or an
array of $N$ numbers (one $b_i$ per pull).

A baseline that does not depend on the action leaves the estimate unbiased, because
$\mathbb{E}_{a \sim \pi}[\nabla_\theta \log \pi_\theta(a)] = \sum_a \pi_\theta(a) \frac{\nabla_\theta
\pi_\theta(a)}{\pi_\theta(a)} = \nabla_\theta \sum_a \pi_\theta(a) = \nabla_\theta 1 = 0$, so
$\mathbb{E}[b\, \nabla_\theta \log \pi_\theta(a)] = 0$. A public check runs the experiment with your
function: 20000 pulls of a bandit whose rewards are about 12, with $b = 0$, $b = 5$ and $b$ close to the
mean reward. The means agree with the exact gradient in all three cases, but the spread of the $g_i$
shrinks as $b$ approaches the mean reward. (That is why REINFORCE with normalised returns or a learned
$V(s)$ learns faster.)

**10b.** Which of these baselines leave the estimate unbiased (its expectation equal to the exact
gradient) for every bandit and every $\theta$? Store the option numbers in the set `unbiased_baselines`.

1. $b_i = 0$ (no baseline).
2. $b_i = 5$ for every pull.
3. $b_i = \bar r_{\text{earlier}}$, the mean reward of an earlier batch of pulls, drawn before and
   independently of the current ones.
4. $b_i = r_i$, the pull's own reward.
5. $b_i = \mu_{a_i}$, the true mean reward of the arm that was pulled.
"""

# ------------------------------------------------------------------ written part (graded by a TA)

Q10C_TEXT = r"""
**10c (written, 3 points, graded by a TA).** Run the experiment of the public check yourself (or reason from
it): with $b = 0$, $b = 5$ and $b$ close to the mean reward, the mean of the $g_i$ is the same but their spread
is not. In three to six sentences, in the cell below: explain *why* the mean does not change (what is
$\mathbb{E}[b\, \nabla_\theta \log \pi_\theta(a)]$?), *why* the spread shrinks as $b$ approaches the mean
reward, and what that means for learning with REINFORCE.
"""

Q10C = r"""
<!-- BEGIN SOLUTION -->
**The mean.** For a baseline $b$ that does not depend on the action drawn,
$\mathbb{E}_{a \sim \pi}[b\, \nabla_\theta \log \pi_\theta(a)] = b \sum_a \nabla_\theta \pi_\theta(a) =
b\, \nabla_\theta 1 = 0$, so subtracting $b$ leaves the expected estimate equal to the true gradient: the
three means agree.

**The spread.** Each sample is $(r_i - b)\,(\mathrm{onehot}(a_i) - \pi_\theta)$. With rewards around 12 and
$b = 0$, every sample is scaled by about 12, whichever arm was pulled, so the samples are large and point
in different directions; the signal (the differences between the arms' means) is small beside them. With
$b$ near the mean reward, $r_i - b$ keeps only how much better or worse than average the pull was, so the
samples are small and the variance drops.

**For learning.** A lower-variance estimate of the same gradient means fewer episodes for the same
accuracy: steadier and faster learning, which is why a learned baseline $V(s)$ (questions 7 to 9) helps.
<!-- END SOLUTION -->
"""

Q10A = '''
def bandit_gradient_samples(logits, actions, rewards, baseline):
    """REINFORCE estimates g_i = (r_i - b_i) * (onehot(a_i) - softmax(logits)), one row per pull.

    Args:
        logits: array of shape (K,).
        actions: the N arms pulled, ints in 0..K-1.
        rewards: the N rewards.
        baseline: one number, or an array of N numbers.

    Returns:
        float array of shape (N, K).
    """
    ### BEGIN SOLUTION
    logits = np.asarray(logits, dtype=np.float64)
    probs = np.exp(logits - logits.max())
    probs = probs / probs.sum()
    actions = np.asarray(actions, dtype=np.int64)
    weights = np.asarray(rewards, dtype=np.float64) - np.asarray(baseline, dtype=np.float64)
    return weights[:, None] * (np.eye(len(probs))[actions] - probs)
    ### END SOLUTION
'''

Q10B = """
### BEGIN SOLUTION
unbiased_baselines = {1, 2, 3}
### END SOLUTION
"""

OUTRO = r"""
## Before you submit

* *Restart the kernel and run all cells*: every cell must run without an error, and quickly (the
  training loops are tagged `skip-grading` and are not run by the grader).
* Check that no `raise NotImplementedError()` is left in a question you answered.
* Do not redefine `model`, `make_policy_network` or the other names of the instructor cells: the grader
  trains the network `model` with its own copy of the protocol.
"""


def build() -> nbformat.NotebookNode:
    """The solution notebook, cell by cell in reading order.

    The written part's two cells have their own ids, so that the other cells keep theirs (``a3-cell-NN``,
    numbered in order).
    """
    cells = [
        markdown(INTRO), code(IMPORTS, tags=INSTRUCTOR),
        markdown(ENV_TEXT), code(ENV, tags=INSTRUCTOR),
        markdown(NETWORK_TEXT), code(NETWORK, tags=INSTRUCTOR),
        markdown(Q1_TEXT), code(Q1),
        markdown(Q2_TEXT), code(Q2),
        markdown(SESSION_TEXT), code(SESSION, tags=INSTRUCTOR),
        markdown(Q3_TEXT), code(Q3),
        markdown(Q4_TEXT), code(Q4),
        markdown(Q5_TEXT), code(Q5),
        markdown(TRAIN_TEXT), code(TRAIN, tags=INSTRUCTOR),
        markdown(Q6_TEXT), code(TRAIN_LOOP, skip=True),
        markdown(Q7_TEXT), code(VALUE_NETWORK, tags=INSTRUCTOR), code(Q7),
        markdown(Q8_TEXT), code(Q8), code(TRAIN_BASELINE, tags=INSTRUCTOR),
        markdown(Q9_TEXT), code(TRAIN_LOOP_BASELINE, skip=True),
        markdown(Q10_TEXT), code(Q10A), code(Q10B),
        markdown(Q10C_TEXT, id="a3-cell-10c-text"),
        markdown(Q10C, id="a3-cell-10c-answer", manual="q10_explain_baseline"),
        markdown(OUTRO),
    ]
    return notebook(cells, NAME, id_prefix="a3-cell")


def main() -> None:
    write_notebook(build(), NOTEBOOK)
    print(f"wrote {NOTEBOOK}")
    write_template(NOTEBOOK, TEMPLATE)
    print(f"wrote {TEMPLATE}")


if __name__ == "__main__":
    main()

"""Write ``a2_cem_qlearning_solution.ipynb``, the instructor's solution notebook of Assignment 2.

The notebook is committed; this script is its source. Run it after editing the prose or the solutions:
it also writes the student template ``assignments/a2_cem_qlearning/a2_cem_qlearning.ipynb`` (with the
framework's ``write_template``). Then regenerate the example submissions:

    .venv/bin/python reference_solutions/a2_cem_qlearning/build_solution.py
    .venv/bin/python reference_solutions/a2_cem_qlearning/examples/make_examples.py

Each answer sits between ``### BEGIN SOLUTION`` and ``### END SOLUTION``; the framework replaces every
such region by ``# YOUR CODE HERE`` and ``raise NotImplementedError()``. Cells tagged ``skip-grading``
hold the student's own training runs and plots: the grader does not execute them (it trains with its
own protocol, see ``assignments/a2_cem_qlearning/checks.py``), but in Jupyter they run as usual.
"""

from __future__ import annotations

from pathlib import Path

import nbformat

from grader.authoring.notebook_builder import code, markdown, notebook, write_notebook
from grader.authoring.strip_solutions import write_template

HERE = Path(__file__).resolve().parent
NOTEBOOK = HERE / "a2_cem_qlearning_solution.ipynb"
TEMPLATE = HERE.parent.parent / "assignments" / "a2_cem_qlearning" / "a2_cem_qlearning.ipynb"


INTRO = r"""
# Assignment 2: the cross-entropy method and Q-learning

In this lab you implement the algorithms of the lectures and watch them learn:

1. **Tabular CEM on Taxi** (`Taxi-v4`): a table of action probabilities, improved by imitating the best
   sessions.
2. **Approximate CEM on CartPole** (`CartPole-v1`): a small neural network fitted to the elite
   (state, action) pairs by maximum likelihood, and CEM over the weights of a policy.
3. **Tabular Q-learning** on Taxi, and **expected-value SARSA** on `CliffWalking-v1`.

**How to work**

* Write your code where a cell says `# YOUR CODE HERE`, and delete the line `raise NotImplementedError()`.
* Keep the names, arguments and return values exactly as given: the grader calls your functions and
  classes by name.
* `numpy`, `torch` and `gymnasium` are available; the notebook must not read files or use the network.
* Before you submit, choose *Restart kernel and run all cells*.

**How the grader works.** The grader runs your notebook from top to bottom in a fresh process, **except
the cells marked `skip-grading`** (View > Cell toolbar > Tags in Jupyter): those are your own training
runs and plots, which can take minutes. Run them yourself; the grader trains with its own protocol
instead. There are two kinds of checks:

* *Unit checks* call your functions on small fixed inputs (public checks tell you the expected output) and
  on random inputs (hidden checks, which compare with a reference implementation).
* *Performance checks* train an agent **with your functions** inside a loop the grader owns: fixed
  hyperparameters, seeds chosen by the grader, a budget of environment steps and of time. Then the trained
  policy plays 100 episodes in the grader's own environment, and each threshold its mean return meets earns
  a third of the points. If a run falls short, it is repeated once with another seed and the better run
  counts. Your feedback shows the learning curve of every run with the thresholds, and the evaluation
  returns. The protocols (numbers of sessions, episodes, learning rates) are stated in each part below.

Your functions get plain data from the grader (lists, numpy arrays, numbers) and must return plain data:
numbers, lists or numpy arrays (torch tensors are fine too: they arrive as arrays).
"""

IMPORTS = """
import gymnasium as gym
import numpy as np
import torch
from torch import nn

torch.set_num_threads(1)  # small networks run faster on one thread, and results are reproducible
"""

ENVS_TEXT = r"""
## Environments

Gymnasium renames an environment when its behaviour changes: `Taxi-v3` became `Taxi-v4` and
`CliffWalking-v0` became `CliffWalking-v1`, and gymnasium 1.4 refuses the old ids. `make_env` below says
which id to use instead. (`CliffWalking-v1` has no step limit of its own: pass `max_episode_steps`, as in
part 3, or an agent that never reaches the goal plays forever.)

Taxi: a 5x5 grid, 500 states (taxi position x passenger location x destination) and 6 actions (0: south,
1: north, 2: east, 3: west, 4: pickup, 5: dropoff). Each step costs -1, a wrong pickup or dropoff -10, and
delivering the passenger earns +20 and ends the episode; episodes are cut after 200 steps. A random policy
scores about -780; the best possible mean is about 7.9.
"""

ENVS = '''
def make_env(env_id, **kwargs):
    """gym.make, with a clear message for ids that this gymnasium no longer has (Taxi-v3 -> Taxi-v4)."""
    if env_id not in gym.envs.registry:
        name = env_id.rpartition("-v")[0]
        versions = sorted(k for k in gym.envs.registry if k.rpartition("-v")[0] == name)
        hint = f"; use {versions[-1]!r}" if versions else ""
        raise ValueError(f"environment {env_id!r} does not exist in gymnasium {gym.__version__}{hint}")
    return gym.make(env_id, **kwargs)


TAXI, CARTPOLE, CLIFF = "Taxi-v4", "CartPole-v1", "CliffWalking-v1"

env = make_env(TAXI)
N_STATES = env.observation_space.n  # 500
N_ACTIONS = env.action_space.n  # 6
print(f"{TAXI}: {N_STATES} states, {N_ACTIONS} actions")
'''

P1_TEXT = r"""
# Part 1. Tabular CEM on Taxi

The cross-entropy method keeps a distribution over policies and moves it towards the best samples. With a
finite number of states and actions the policy itself is the distribution: a table
`policy[s, a]` $= \pi(a \mid s)$, each row summing to 1. One iteration:

1. play $N$ sessions with the current policy (sampling $a \sim \pi(\cdot \mid s)$ at every step);
2. keep the *elite* sessions, those whose total reward is at least the $q$-th percentile of the $N$ rewards;
3. set the new policy to the frequencies of the elite actions:
   $$\pi_{new}(a \mid s) = \frac{\#\{(s_t, a_t) \in \text{elites}: s_t = s, a_t = a\}}
   {\#\{(s_t, a_t) \in \text{elites}: s_t = s\}};$$
   a state that no elite session visited keeps a **uniform** row (we know nothing about it);
4. *smooth*: $\pi \leftarrow \alpha\, \pi_{new} + (1 - \alpha)\, \pi$, so that an action that was not elite
   this time keeps some probability.

**1.1** Write `initialize_policy(n_states, n_actions)` (the uniform policy, a numpy array) and
`generate_session(env, policy, t_max)`: reset the environment with `env.reset()` (no seed: the grader seeds
the environment before it calls you), then repeat: sample an action from `policy[s]`, step. Stop when the
episode *terminates or is truncated* (Taxi truncates after 200 steps), or after `t_max` steps. Return the
list of states (the state in which each action was taken), the list of actions, and the total reward.
"""

INIT_POLICY = '''
def initialize_policy(n_states, n_actions):
    """The uniform policy: an array of shape (n_states, n_actions) whose every entry is 1 / n_actions."""
    ### BEGIN SOLUTION
    return np.ones((n_states, n_actions)) / n_actions
    ### END SOLUTION


policy = initialize_policy(N_STATES, N_ACTIONS)
'''

GENERATE_SESSION = '''
def generate_session(env, policy, t_max=10**4):
    """Play one episode with a stochastic policy.

    Args:
        env: a gymnasium environment with discrete states and actions.
        policy: array (n_states, n_actions); row s is the distribution of the action in state s.
        t_max: the most steps to play.

    Returns:
        states: list of the states visited (before each action), actions: list of the actions taken,
        total_reward: the sum of the rewards.
    """
    ### BEGIN SOLUTION
    states, actions = [], []
    total_reward = 0.0
    s, _ = env.reset()
    for _ in range(t_max):
        a = np.random.choice(len(policy[s]), p=policy[s])
        new_s, r, terminated, truncated, _ = env.step(a)
        states.append(s)
        actions.append(a)
        total_reward += r
        s = new_s
        if terminated or truncated:
            break
    return states, actions, total_reward
    ### END SOLUTION


states, actions, reward = generate_session(env, policy, t_max=1000)
print(f"a session with the uniform policy: {len(actions)} steps, total reward {reward}")
'''

P1_ELITES_TEXT = r"""
**1.2** Write `select_elites(states_batch, actions_batch, rewards_batch, percentile)`. `states_batch[i]` and
`actions_batch[i]` are the lists of session $i$, `rewards_batch[i]` its total reward. The threshold is
`np.percentile(rewards_batch, percentile)`; keep every session whose reward is **greater than or equal
to** the threshold (with `>` a batch where many sessions tie, common in Taxi, could lose all its elites).
Return two flat lists: the states of all elite sessions one after the other (in the order of the sessions),
and their actions.
"""

SELECT_ELITES = '''
def select_elites(states_batch, actions_batch, rewards_batch, percentile):
    """States and actions of the sessions whose reward is >= the given percentile of the rewards.

    Returns:
        elite_states, elite_actions: flat lists, sessions in their original order.
    """
    ### BEGIN SOLUTION
    reward_threshold = np.percentile(rewards_batch, percentile)
    elite_states, elite_actions = [], []
    for states, actions, reward in zip(states_batch, actions_batch, rewards_batch, strict=True):
        if reward >= reward_threshold:
            elite_states.extend(states)
            elite_actions.extend(actions)
    return elite_states, elite_actions
    ### END SOLUTION
'''

P1_UPDATE_TEXT = r"""
**1.3** Write `get_new_policy(elite_states, elite_actions)`: the table of elite action frequencies, with a
uniform row ($1 / n_A$ each) for every state that does not appear among the elite states. And
`smooth_policy(policy, new_policy, learning_rate)`: $\alpha \cdot$ `new_policy` $+ (1 - \alpha) \cdot$
`policy` with $\alpha$ = `learning_rate`.
"""

GET_NEW_POLICY = '''
def get_new_policy(elite_states, elite_actions, n_states=N_STATES, n_actions=N_ACTIONS):
    """pi(a | s) = share of the elite pairs in state s that took action a; uniform for unvisited states.

    Returns:
        An array of shape (n_states, n_actions) whose rows sum to 1.
    """
    ### BEGIN SOLUTION
    new_policy = np.zeros((n_states, n_actions))
    for s, a in zip(elite_states, elite_actions, strict=True):
        new_policy[s, a] += 1
    visits = new_policy.sum(axis=1, keepdims=True)
    return np.where(visits > 0, new_policy / np.maximum(visits, 1), 1 / n_actions)
    ### END SOLUTION


def smooth_policy(policy, new_policy, learning_rate):
    """learning_rate * new_policy + (1 - learning_rate) * policy."""
    ### BEGIN SOLUTION
    return learning_rate * new_policy + (1 - learning_rate) * policy
    ### END SOLUTION
'''

P1_TRAIN_TEXT = r"""
**1.4 Training.** The next cell trains your CEM on Taxi and plots the mean reward per iteration (it takes
a minute or two; it is marked `skip-grading`). The grader runs the same protocol with your functions:
**500 sessions per iteration, the 30th percentile, learning rate 0.5, 70 iterations**, sessions sampled
from your policy table in the grader's Taxi. Then the *greedy* policy (the most probable action of every
row) plays 100 episodes; thresholds on its mean return: -100, -30 and -5. Expect the batch mean to pass 0
after about 45 iterations; a policy that never smooths stalls well below.

Note that the 50th percentile and 250 sessions (common defaults elsewhere) do not work on Taxi: rare
successful sessions are then not enough to learn every start state.
"""

P1_TRAIN = '''
import matplotlib.pyplot as plt

n_sessions, percentile, learning_rate, n_iterations = 500, 30, 0.5, 70
env = make_env(TAXI)
policy = initialize_policy(N_STATES, N_ACTIONS)
mean_rewards = []
for i in range(n_iterations):
    sessions = [generate_session(env, policy, t_max=200) for _ in range(n_sessions)]
    states_batch, actions_batch, rewards_batch = zip(*sessions, strict=True)
    elite_states, elite_actions = select_elites(states_batch, actions_batch, rewards_batch, percentile)
    policy = smooth_policy(policy, get_new_policy(elite_states, elite_actions), learning_rate)
    mean_rewards.append(np.mean(rewards_batch))
    if (i + 1) % 10 == 0:
        print(f"iteration {i + 1}: mean reward {mean_rewards[-1]:.1f}")

plt.plot(mean_rewards)
plt.axhline(0, color="red", ls="--")
plt.xlabel("iteration")
plt.ylabel("mean session reward")
plt.show()
'''

P2_TEXT = r"""
# Part 2. Approximate CEM on CartPole

CartPole's state is four real numbers (cart position and velocity, pole angle and angular velocity), so a
table will not do. Approximate CEM (lecture 1) replaces the table by a network $\pi_\theta(a \mid s)$ and
step 3 by *maximum likelihood*: make the elite actions more probable in their states,

$$\theta \leftarrow \arg\max_\theta \sum_{(s_i, a_i) \in \text{elites}} \log \pi_\theta(a_i \mid s_i),$$

a classification problem (the lecture uses `MLPClassifier.partial_fit`). Each iteration takes a few
gradient steps on it.

**2.1** Complete `MLPPolicy`, a torch module:

* the constructor builds an MLP with `tanh` hidden layers of the given sizes and `n_actions` outputs
  (the logits), and an Adam optimizer with the given learning rate;
* `predict_probs(states)` takes a numpy array of shape `(batch, state_dim)` and returns the action
  probabilities as a numpy array of shape `(batch, n_actions)` (a softmax over the actions, no gradients);
* `partial_fit(elite_states, elite_actions)` takes **one** optimizer step on the mean negative
  log-likelihood of the elite actions (`nn.functional.cross_entropy` of the logits) and returns that loss as a float
  (its value before the step).
"""

MLP_POLICY = '''
class MLPPolicy(nn.Module):
    """A softmax policy pi(a | s) given by an MLP, fitted to elite pairs by maximum likelihood."""

    def __init__(self, state_dim, n_actions, hidden_sizes=(20, 20), learning_rate=1e-2):
        super().__init__()
        ### BEGIN SOLUTION
        layers, width = [], state_dim
        for hidden in hidden_sizes:
            layers += [nn.Linear(width, hidden), nn.Tanh()]
            width = hidden
        layers.append(nn.Linear(width, n_actions))
        self.net = nn.Sequential(*layers)
        self.optimizer = torch.optim.Adam(self.parameters(), lr=learning_rate)
        ### END SOLUTION

    def forward(self, states):
        """Logits for a float tensor of states, shape (batch, n_actions)."""
        ### BEGIN SOLUTION
        return self.net(states)
        ### END SOLUTION

    def predict_probs(self, states):
        """Action probabilities for a batch of states: numpy array (batch, n_actions)."""
        ### BEGIN SOLUTION
        with torch.no_grad():
            logits = self(torch.as_tensor(np.asarray(states), dtype=torch.float32))
            return torch.softmax(logits, dim=-1).numpy()
        ### END SOLUTION

    def partial_fit(self, elite_states, elite_actions):
        """One optimizer step on the mean negative log-likelihood of the elite actions; returns that loss."""
        ### BEGIN SOLUTION
        states = torch.as_tensor(np.asarray(elite_states), dtype=torch.float32)
        actions = torch.as_tensor(np.asarray(elite_actions), dtype=torch.long)
        loss = nn.functional.cross_entropy(self(states), actions)
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return loss.item()
        ### END SOLUTION
'''

P2_TRAIN_TEXT = r"""
**2.2 Training.** The next cell (`skip-grading`) runs approximate CEM on CartPole with your network. The
grader's protocol: `MLPPolicy(4, 2, hidden_sizes=(20, 20), learning_rate=0.01)`, **100 sessions per
iteration, the 70th percentile, 10 calls of `partial_fit` per iteration** on the elite pairs, actions
sampled from `predict_probs` by the grader. Training stops at the first iteration whose sessions average
300 or more (at most 40 iterations), and that network is graded: its greedy policy (the most probable
action) plays 100 episodes; thresholds 100, 200 and 300 (the maximum is 500). Expect about 10 iterations.
"""

P2_TRAIN = '''
def generate_sessions(env, agent, n_sessions, t_max=500):
    """n_sessions episodes sampling actions from agent.predict_probs."""
    sessions = []
    for _ in range(n_sessions):
        states, actions, total = [], [], 0.0
        s, _ = env.reset()
        for _ in range(t_max):
            a = np.random.choice(2, p=agent.predict_probs(s[None])[0])
            states.append(s)
            actions.append(a)
            s, r, terminated, truncated, _ = env.step(a)
            total += r
            if terminated or truncated:
                break
        sessions.append((states, actions, total))
    return sessions


env = make_env(CARTPOLE)
agent = MLPPolicy(4, 2, hidden_sizes=(20, 20), learning_rate=0.01)
for i in range(40):
    sessions = generate_sessions(env, agent, 100)
    rewards = np.array([total for _, _, total in sessions])
    print(f"iteration {i + 1}: mean return {rewards.mean():.1f}")
    if rewards.mean() >= 300:
        break
    threshold = np.percentile(rewards, 70)
    elite_states = np.array([s for states, _, total in sessions if total >= threshold for s in states])
    elite_actions = np.array([a for _, actions, total in sessions if total >= threshold for a in actions])
    for _ in range(10):
        agent.partial_fit(elite_states, elite_actions)
'''

P2_WEIGHTS_TEXT = r"""
**2.3 CEM over policy weights.** The third lecture's variant searches the weights directly: sample a
population of weight vectors $w_1, \dots, w_N \sim \mathcal{N}(\mu, \operatorname{diag}(\sigma^2))$, play
one episode with each, keep the best fraction, and set $\mu$ and $\sigma$ to the mean and standard
deviation of those elites (per dimension). No gradient at all.

Write `cem_update(population, returns, elite_frac)`: `population` is an array $(N, d)$, `returns` an
array $(N,)$. Keep the `max(1, round(elite_frac * N))` vectors with the largest returns and return
`(mu, sigma)`, two arrays of shape $(d,)$: their mean and their standard deviation (`np.std`, i.e. the
maximum-likelihood `ddof=0`).

The grader's protocol uses a linear policy on CartPole, action $= 1$ if $w_{0:4} \cdot s + w_4 > 0$ else
$0$ ($d = 5$): $\mu = 0$, $\sigma = 1$ at the start, **a population of 100, `elite_frac` 0.2**, until the
population's mean return reaches 300 (at most 25 iterations); then the policy with weights $\mu$ plays 100
episodes; thresholds 100, 300 and 450.
"""

CEM_UPDATE = '''
def cem_update(population, returns, elite_frac):
    """Refit N(mu, sigma) to the best elite_frac of a population of weight vectors.

    Returns:
        mu, sigma: arrays of shape (d,), the mean and the standard deviation of the elites.
    """
    ### BEGIN SOLUTION
    population, returns = np.asarray(population), np.asarray(returns)
    n_elite = max(1, round(elite_frac * len(returns)))
    elites = population[np.argsort(returns)[-n_elite:]]
    return elites.mean(axis=0), elites.std(axis=0)
    ### END SOLUTION
'''

P2_WEIGHTS_TRAIN = '''
def linear_episode(env, w, t_max=500):
    s, _ = env.reset()
    total = 0.0
    for _ in range(t_max):
        s, r, terminated, truncated, _ = env.step(int(s @ w[:4] + w[4] > 0))
        total += r
        if terminated or truncated:
            break
    return total


env = make_env(CARTPOLE)
mu, sigma = np.zeros(5), np.ones(5)
for i in range(25):
    population = mu + sigma * np.random.randn(100, 5)
    returns = np.array([linear_episode(env, w) for w in population])
    mu, sigma = cem_update(population, returns, 0.2)
    print(f"iteration {i + 1}: population mean {returns.mean():.1f}, mu scores {linear_episode(env, mu)}")
    if returns.mean() >= 300:
        break
'''

P3_TEXT = r"""
# Part 3. Q-learning

Q-learning learns the optimal action values from experience, one transition $(s, a, r, s')$ at a time:

$$Q(s, a) \leftarrow (1 - \alpha)\, Q(s, a) + \alpha \big(r + \gamma\, V(s')\big), \qquad
V(s') = \max_{a'} Q(s', a'),$$

and acts $\varepsilon$-greedily: with probability $\varepsilon$ an action chosen uniformly among **all**
legal actions (the best one included), otherwise the best action $\arg\max_a Q(s, a)$.

**3.1** Complete `QLearningAgent`: `get_value`, `update`, `get_best_action` and `get_action`. The
constructor and `get_qvalue` / `set_qvalue` are given (Q-values start at 0). Use `self.alpha`,
`self.epsilon` and `self.discount`: the grader changes `epsilon` during training. When a state has several
best actions, any of them will do.
"""

Q_AGENT = '''
from collections import defaultdict


class QLearningAgent:
    """Tabular Q-learning with an epsilon-greedy behaviour policy.

    Args:
        alpha: learning rate; epsilon: exploration probability; discount: gamma;
        get_legal_actions: a function state -> list of legal actions.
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
        possible_actions = self.get_legal_actions(state)
        if len(possible_actions) == 0:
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
        """The legal action with the largest Q-value (None if there are no legal actions)."""
        possible_actions = self.get_legal_actions(state)
        if len(possible_actions) == 0:
            return None
        ### BEGIN SOLUTION
        return max(possible_actions, key=lambda a: self.get_qvalue(state, a))
        ### END SOLUTION

    def get_action(self, state):
        """Epsilon-greedy: with probability epsilon a random legal action, else the best action."""
        possible_actions = self.get_legal_actions(state)
        if len(possible_actions) == 0:
            return None
        ### BEGIN SOLUTION
        if np.random.random() < self.epsilon:
            possible_actions = list(possible_actions)
            return possible_actions[np.random.randint(len(possible_actions))]
        return self.get_best_action(state)
        ### END SOLUTION
'''

P3_TRAIN_TEXT = r"""
**3.2 Training on Taxi.** The next cell (`skip-grading`) trains your agent on Taxi and plots the episode
returns. The grader's protocol: `QLearningAgent(alpha=0.5, epsilon=0.25, discount=0.99, ...)`, **3000
episodes**, epsilon multiplied by 0.995 after every episode, ten episodes played side by side (each
transition still goes to `update` as it happens), at most 250,000 environment steps in all (a correct agent
needs about 62,000). Then the greedy policy (`get_best_action`) plays 100 episodes; thresholds 0, 5 and 6.5
(the best possible is about 7.9). With only 1000 episodes some start states remain unlearned, and each of
them costs 200 steps of -1.
"""

P3_TRAIN = '''
import matplotlib.pyplot as plt


def play_and_train(env, agent, t_max=10**4):
    """One episode: act with agent.get_action, learn from every transition; returns the total reward."""
    total_reward = 0.0
    s, _ = env.reset()
    for _ in range(t_max):
        a = agent.get_action(s)
        next_s, r, terminated, truncated, _ = env.step(a)
        agent.update(s, a, r, next_s)
        s = next_s
        total_reward += r
        if terminated or truncated:
            break
    return total_reward


env = make_env(TAXI)
agent = QLearningAgent(alpha=0.5, epsilon=0.25, discount=0.99, get_legal_actions=lambda s: range(N_ACTIONS))
rewards = []
for _ in range(3000):
    rewards.append(play_and_train(env, agent))
    agent.epsilon *= 0.995
print(f"mean of the last 100 episodes: {np.mean(rewards[-100:]):.2f}")
plt.plot(rewards, alpha=0.4)
plt.plot(np.convolve(rewards, np.ones(100) / 100, mode="valid"))
plt.ylim(-300, 20)
plt.xlabel("episode")
plt.ylabel("return")
plt.show()
'''

P3_EV_TEXT = r"""
**3.3 Expected-value SARSA.** Q-learning's target assumes the agent will act greedily from $s'$ on; but
it explores. Expected-value SARSA uses the expectation under the $\varepsilon$-greedy policy instead:

$$V(s') = \sum_{a'} \pi(a' \mid s')\, Q(s', a'), \qquad
\pi(a' \mid s') = \begin{cases} 1 - \varepsilon + \varepsilon / n_A & a' = \arg\max Q(s', \cdot)\\
\varepsilon / n_A & \text{otherwise.}\end{cases}$$

Write `EVSarsaAgent.get_value`. On CliffWalking (stepping into the cliff costs -100 and sends you back to
the start) this makes the agent value the states next to the cliff by what they cost *while exploring*,
so it walks a safer path.

The grader's protocol: `EVSarsaAgent(alpha=0.25, epsilon=0.2, discount=0.99, ...)` on CliffWalking with a
200-step limit, **500 episodes** (at most 60,000 steps), then 100 episodes with the same exploration
(epsilon 0.2; the random actions are drawn by the grader, the others are `get_best_action`). Thresholds on
their mean return: -90, -70 and -55. A correct agent scores about -30; Q-learning, whose greedy path runs
along the cliff edge, about -100.
"""

EV_SARSA = '''
class EVSarsaAgent(QLearningAgent):
    """Expected-value SARSA: V(s) is the expectation of Q(s, .) under the epsilon-greedy policy."""

    def get_value(self, state):
        possible_actions = self.get_legal_actions(state)
        if len(possible_actions) == 0:
            return 0.0
        ### BEGIN SOLUTION
        q = np.array([self.get_qvalue(state, a) for a in possible_actions])
        probs = np.full(len(q), self.epsilon / len(q))
        probs[np.argmax(q)] += 1 - self.epsilon
        return float(np.dot(probs, q))
        ### END SOLUTION
'''

P3_EV_TRAIN = '''
# Uses play_and_train and plt from the Q-learning training cell above: run that one first.
env = make_env(CLIFF, max_episode_steps=200)
agents = {
    "Q-learning": QLearningAgent(alpha=0.25, epsilon=0.2, discount=0.99, get_legal_actions=lambda s: range(4)),
    "EV-SARSA": EVSarsaAgent(alpha=0.25, epsilon=0.2, discount=0.99, get_legal_actions=lambda s: range(4)),
}
for name, agent in agents.items():
    rewards = [play_and_train(env, agent) for _ in range(500)]
    plt.plot(np.convolve(rewards, np.ones(50) / 50, mode="valid"), label=name)
    print(f"{name}: mean of the last 100 episodes {np.mean(rewards[-100:]):.1f}")
plt.ylim(-200, 0)
plt.xlabel("episode")
plt.ylabel("return (mean of 50)")
plt.legend()
plt.show()
'''

OUTRO = r"""
## Before you submit

* *Restart the kernel and run all cells*: every cell should run without an error (the `skip-grading`
  cells may be left out: they take a few minutes).
* Check that no `raise NotImplementedError()` is left where you answered.
* Your functions must not depend on variables you set in a `skip-grading` cell: the grader does not run
  those cells.
"""


def build() -> nbformat.NotebookNode:
    """The solution notebook, cell by cell in reading order (cell ids ``a2-cell-NN``, numbered in order)."""
    cells = [
        markdown(INTRO), code(IMPORTS), markdown(ENVS_TEXT), code(ENVS),
        markdown(P1_TEXT), code(INIT_POLICY), code(GENERATE_SESSION),
        markdown(P1_ELITES_TEXT), code(SELECT_ELITES),
        markdown(P1_UPDATE_TEXT), code(GET_NEW_POLICY),
        markdown(P1_TRAIN_TEXT), code(P1_TRAIN, skip=True),
        markdown(P2_TEXT), code(MLP_POLICY), markdown(P2_TRAIN_TEXT), code(P2_TRAIN, skip=True),
        markdown(P2_WEIGHTS_TEXT), code(CEM_UPDATE), code(P2_WEIGHTS_TRAIN, skip=True),
        markdown(P3_TEXT), code(Q_AGENT), markdown(P3_TRAIN_TEXT), code(P3_TRAIN, skip=True),
        markdown(P3_EV_TEXT), code(EV_SARSA), code(P3_EV_TRAIN, skip=True),
        markdown(OUTRO),
    ]
    return notebook(cells, "a2_cem_qlearning", id_prefix="a2-cell")


def main() -> None:
    write_notebook(build(), NOTEBOOK)
    print(f"wrote {NOTEBOOK}")
    write_template(NOTEBOOK, TEMPLATE)
    print(f"wrote {TEMPLATE}")


if __name__ == "__main__":
    main()

"""Tabular TD agents (Q-learning, SARSA, expected SARSA) trained by the grader with the student's class.

The student's class has the course's interface: ``get_action(state)`` (exploring),
``update(state, action, reward, next_state)`` (optionally ``terminated=`` or
``next_action=``, passed when its signature asks for them) and
``get_qvalue(state, action)``. The grader runs ``n_streams`` episodes side by
side in its own environments; one round trip per step feeds every stream's
transition to ``update`` and chooses every stream's next action. Epsilon is
set on the agent before every choice: ``epsilon * epsilon_decay ** (episodes
finished)``, never below ``epsilon_min``. After training the grader fetches
the learnt table (one round trip) and evaluates its greedy policy itself, in
fresh seeded episodes, optionally while exploring (random actions drawn by
the grader).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from grader.checks.outcomes import CheckFailed, CheckTimeout
from grader.checks.rl.attempts import Attempt, score_thresholds
from grader.checks.rl.budget import StepBudget
from grader.checks.rl.calls import StudentSide
from grader.checks.rl.curves import add_curve
from grader.checks.rl.evaluation import evaluate_policy, greedy_from_table
from grader.checks.rl.fastenv import fast_env_pool
from grader.seeding import derive_seed
from grader.wire import Ref

__all__ = ["TabularTD"]


@dataclass(frozen=True)
class TabularTD:
    """Training of a tabular TD agent class in the grader's environments (see the module docstring)."""

    agent: str
    """The notebook's agent class (``QLearningAgent``)."""
    env: str
    """gymnasium id of a discrete environment (``Taxi-v4``)."""
    n_episodes: int
    """Training episodes in all (over every stream)."""
    thresholds: tuple[float, ...]
    """Evaluation mean returns, each earning an equal share of the points."""
    max_env_steps: int
    """Environment steps the training may use; more is a timeout (a correct agent needs far fewer)."""
    agent_kwargs: dict[str, Any] = field(default_factory=dict)
    """Constructor keyword arguments (``alpha``, ``epsilon``, ``discount``)."""
    legal_actions_kwarg: str | None = None
    """The constructor argument that receives ``state -> list of actions`` (``get_legal_actions``), if any."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Passed to ``gymnasium.make`` (``is_slippery``, ``map_name``)."""
    epsilon: float = 0.1
    """Exploration at the start of training."""
    epsilon_decay: float = 1.0
    """Factor per finished episode."""
    epsilon_min: float = 0.0
    epsilon_attr: str = "epsilon"
    """The agent's attribute the grader sets before every choice."""
    table_method: str = "get_qvalue"
    """How the grader reads the learnt table for evaluation."""
    n_streams: int = 10
    """Episodes run side by side (one round trip per step serves them all)."""
    eval_episodes: int = 100
    eval_epsilon: float = 0.0
    """Exploration while evaluating (0: greedy); random actions are drawn by the grader."""
    attempts: int = 2

    kind = "tabular_td"

    def label(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.agent_kwargs.items())
        return f"{self.agent}({args})"

    def required(self) -> tuple[str, ...]:
        return (self.agent,)

    def attempt(self, ctx: Any, side: StudentSide, seed: int, number: int = 1) -> Attempt:
        """Train from ``seed``, evaluate, score."""
        ctx.student.seed(seed)
        envs = fast_env_pool(self.env, self.n_streams, self.env_kwargs)
        space, obs_space = envs[0].action_space, envs[0].observation_space
        n_actions, n_states = int(space.n), int(obs_space.n)
        budget = StepBudget(ctx, self.max_env_steps)
        side.call("td_start", Ref(self.agent), self.agent, self.agent_kwargs, self.legal_actions_kwarg, n_actions,
                  self.epsilon_attr, where=f"Creating {self.label()}")
        returns: list[float] = []
        try:
            self._train(ctx, side, envs, seed, budget, returns, n_actions)
        except CheckTimeout as exc:
            ctx.details["training_when_stopped"] = {"episodes_finished": len(returns),
                                                    "episode_returns": [round(r, 1) for r in returns]}
            raise CheckTimeout(f"{exc}. Training stopped after {len(returns)} of {self.n_episodes} episodes. "
                               "Episodes that never reach the goal run to the step limit; a correct agent needs "
                               "far fewer steps. Check update and get_value.") from None
        table = np.asarray(side.call("td_table", n_states, n_actions, self.table_method,
                                     where="Reading your agent's Q-values after training"), dtype=float)
        if table.shape != (n_states, n_actions) or not np.isfinite(table).all():
            raise CheckFailed(f"After training, {self.table_method}(s, a) should give a finite number for every state "
                              f"and action; the table read has shape {table.shape} and "
                              f"{int((~np.isfinite(table)).sum()) if table.size else 0} entries that are not finite.")
        ev = evaluate_policy(self._evaluation_policy(table, seed, n_actions), self.env, derive_seed(seed, "evaluation"),
                             self.eval_episodes, ctx=ctx, env_kwargs=self.env_kwargs,
                             who=f"the greedy policy of your {self.table_method}")
        mode = "greedy" if self.eval_epsilon <= 0 else \
            f"epsilon-greedy (epsilon {self.eval_epsilon:g}, random actions drawn by the grader)"
        training = {"episodes": len(returns), "env_steps": budget.used,
                    "last_100_mean": round(float(np.mean(returns[-100:])), 3)}
        add_curve(ctx, f"{self.agent}_{self.env}_seed{seed}.svg", returns,
                  title=f"{self.agent} on {self.env} (seed {seed}): {mode.split(maxsplit=1)[0]} evaluation "
                  f"{ev.mean:.2f}",
                  xlabel="training episode", ylabel="episode return", smooth=50 if len(returns) >= 50 else 0,
                  thresholds=self.thresholds, caption=f"Return of every training episode (exploring with epsilon) and "
                  f"the mean of the last 50. Dashed lines: the thresholds {list(self.thresholds)} for the {mode} mean "
                  f"return over {self.eval_episodes} episodes after training ({ev.mean:.2f}).")
        what = (f"{mode.capitalize()} mean return of your agent after {self.n_episodes} training episodes, over "
                f"{self.eval_episodes} episodes")
        partial = score_thresholds(ev.mean, self.thresholds, what=what)
        ctx.log(f"Run with seed {seed}: {budget.used:,} environment steps of training; evaluation over "
                f"{len(ev.returns)} episodes: mean {ev.mean:.2f} (standard error {ev.sem:.2f}), min "
                f"{ev.returns.min():g}, max {ev.returns.max():g}.\n  returns: "
                + " ".join(f"{r:g}" for r in ev.returns))
        return Attempt(seed, partial.fraction, partial.message, {"training": training, "evaluation": ev.details()})

    def _evaluation_policy(self, table: np.ndarray, seed: int, n_actions: int) -> Any:
        greedy = greedy_from_table(table)
        if self.eval_epsilon <= 0:
            return greedy
        explore = np.random.default_rng(derive_seed(seed, "evaluation", "exploration"))

        def act(observations: np.ndarray) -> np.ndarray:
            best = greedy(observations)
            random_actions = explore.integers(0, n_actions, size=len(observations))
            return np.where(explore.random(len(observations)) < self.eval_epsilon, random_actions, best)

        return act

    def _train(self, ctx: Any, side: StudentSide, envs: list[Any], seed: int, budget: StepBudget,
               returns: list[float], n_actions: int) -> None:
        from grader.envs import validate_actions  # noqa: PLC0415

        n = self.n_streams
        obs: list[int | None] = [None] * n
        ep_return = [0.0] * n
        started = 0
        space = envs[0].action_space

        def start(i: int) -> None:
            nonlocal started
            if started >= self.n_episodes:
                obs[i] = None
                return
            obs[i] = int(envs[i].reset(seed=derive_seed(seed, "episode", started))[0])
            ep_return[i] = 0.0
            started += 1

        def where() -> str:
            return f"In the grader's training of {self.label()}, episode {len(returns) + 1}"

        for i in range(n):
            start(i)
        active = [i for i in range(n) if obs[i] is not None]
        chosen = side.call("td_actions", np.asarray([obs[i] for i in active], dtype=np.int64), self.epsilon,
                           where=where())
        while active:
            acts = validate_actions(chosen, space, len(active), who="get_action")
            budget.spend(len(active))
            s_, a_, r_, s2_, term_ = [], [], [], [], []
            position: dict[int, int] = {}
            for k, (i, a) in enumerate(zip(active, acts, strict=True)):
                s = obs[i]
                s2, reward, terminated, truncated, _ = envs[i].step(int(a))
                s_.append(s)
                a_.append(int(a))
                r_.append(float(reward))
                s2_.append(int(s2))
                term_.append(bool(terminated))
                ep_return[i] += float(reward)
                if terminated or truncated:
                    returns.append(ep_return[i])
                    start(i)
                else:
                    obs[i] = int(s2)
                    position[i] = k
            active = [i for i in range(n) if obs[i] is not None]
            epsilon = max(self.epsilon_min, self.epsilon * self.epsilon_decay ** len(returns))
            chosen = side.call(
                "td_step", np.asarray(s_, dtype=np.int64), np.asarray(a_, dtype=np.int64),
                np.asarray(r_, dtype=np.float64), np.asarray(s2_, dtype=np.int64), np.asarray(term_, dtype=bool),
                np.asarray([obs[i] for i in active], dtype=np.int64),
                np.asarray([position.get(i, -1) for i in active], dtype=np.int64), epsilon, where=where())

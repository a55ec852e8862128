"""Tabular TD agents (Q-learning, SARSA, expected SARSA) trained by the grader with the student's class.

The student's class has the course's interface: ``get_action(state)`` (exploring),
``update(state, action, reward, next_state)`` (optionally ``terminated=`` or
``next_action=``, passed when its signature asks for them) and
``get_qvalue(state, action)``. The training runs ``n_streams`` episodes side by
side in lockstep: at every step every stream's transition is fed to ``update``
and every stream's next action chosen. Epsilon is set on the agent before
every choice: ``epsilon * epsilon_decay ** (episodes finished)``, never below
``epsilon_min``.

The table that is evaluated is the grader's (:mod:`grader.checks.rl.audit`): after every
``update(s, a, ...)`` the student side reports the new ``Q(s, a)``, the grader checks it against
the declared ``update_rule`` on the values reported before and keeps it; actions off the greedy
set of that table are counted against what epsilon-greedy allows. After training the grader
evaluates the greedy policy of its table itself, in fresh episodes seeded from the course's
private evaluation seed, optionally while exploring (random actions drawn by the grader).

Two ways to run that training give the same result, call for call:

- *played ahead* (the default across a sandbox's boundary): the student side runs the lockstep loop in its
  own copy of the environments, a chunk of steps per round trip, and the
  grader replays every action in its own environments, comparing every next
  state, reward and episode end (:meth:`TabularTD._train_ahead`). A Taxi
  training is ~6,000 lockstep steps: a round trip each cost more than the
  student's code itself. A transcript the grader's environments disagree with
  (the student's code changed its copy) is trained again the other way.
- *step by step* (the default in process, where a round trip costs no
  message): the grader steps its environments and makes one round trip per
  step (:meth:`TabularTD._train_lockstep`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from grader.checks.rl.attempts import Attempt, score_thresholds
from grader.checks.rl.audit import ExplorationAudit, TabularRule, TrainingRuleBroken
from grader.checks.rl.calls import StudentSide, student_error
from grader.checks.rl.curves import add_curve
from grader.checks.rl.evaluation import evaluate_policy, greedy_from_table
from grader.checks.rl.replay import Diverged, start_playing, with_play_ahead
from grader.core.outcomes import CheckFailed, CheckTimeout
from grader.core.seeding import derive_seed
from grader.core.step_budget import StepBudget
from grader.core.wire import Ref
from grader.course.training import TabularTDDeclaration
from grader.envs.fast import fast_env_pool
from grader.envs.make import validate_actions
from grader.envs.streams import EpisodeStreams

__all__ = ["PLAY_AHEAD_ENV_STEPS", "TabularTD"]

PLAY_AHEAD_ENV_STEPS = 2000
"""Environment steps per chunk the student side plays ahead (a few tens of milliseconds of Taxi training)."""


class TabularTD(TabularTDDeclaration):
    """How the grader trains and scores the protocol :class:`~grader.course.training.TabularTDDeclaration` declares."""

    def attempt(self, ctx: Any, side: StudentSide, seed: int, number: int = 1) -> Attempt:
        """Train from ``seed``, evaluate, score."""
        envs = fast_env_pool(self.env, self.n_streams, self.env_kwargs)
        space, obs_space = envs[0].action_space, envs[0].observation_space
        n_actions, n_states = int(space.n), int(obs_space.n)
        streams, budget, audit = with_play_ahead(ctx, seed, self.play_ahead, lambda ahead: self._training(
            ctx, side, envs, seed, n_states, n_actions, ahead=ahead))
        returns = streams.returns
        table = audit.rule.result()
        policy = self._evaluation_policy(table, ctx.private_seed(seed, "exploration"), n_actions)
        ev = evaluate_policy(policy, self.env, ctx.private_seed(seed, "evaluation"),
                             self.eval_episodes, ctx=ctx, env_kwargs=self.env_kwargs,
                             who=f"the greedy policy of your {self.table_method}")
        mode = "greedy" if self.eval_epsilon <= 0 else \
            f"epsilon-greedy (epsilon {self.eval_epsilon:g}, random actions drawn by the grader)"
        training = {"episodes": len(returns), "env_steps": budget.used,
                    "last_100_mean": round(float(np.mean(returns[-100:])), 3),
                    "audit": {"updates_checked": audit.rule.updates, **audit.exploration.details()}}
        add_curve(ctx, f"{self.agent}_{self.env}_attempt{number}.svg", returns,
                  title=f"{self.agent} on {self.env} (attempt {number}): {mode.split(maxsplit=1)[0]} evaluation "
                  f"{ev.mean:.2f}",
                  xlabel="training episode", ylabel="episode return", smooth=50 if len(returns) >= 50 else 0,
                  thresholds=self.thresholds, caption=f"Return of every training episode (exploring with epsilon) and "
                  f"the mean of the last 50. Dashed lines: the thresholds {list(self.thresholds)} for the {mode} mean "
                  f"return over {self.eval_episodes} episodes after training ({ev.mean:.2f}).")
        what = (f"{mode.capitalize()} mean return of your agent after {self.n_episodes} training episodes, over "
                f"{self.eval_episodes} episodes")
        partial = score_thresholds(ev.mean, self.thresholds, what=what)
        ctx.log(f"Attempt {number}: {budget.used:,} environment steps of training; evaluation over "
                f"{len(ev.returns)} episodes: mean {ev.mean:.2f} (standard error {ev.sem:.2f}), min "
                f"{ev.returns.min():g}, max {ev.returns.max():g}.\n  returns: "
                + " ".join(f"{r:g}" for r in ev.returns))
        return Attempt(seed, partial.fraction, partial.message, {"training": training, "evaluation": ev.details()},
                       evaluated=table)

    def _evaluation_policy(self, table: np.ndarray, exploration_seed: int, n_actions: int) -> Any:
        greedy = greedy_from_table(table)
        if self.eval_epsilon <= 0:
            return greedy
        explore = np.random.default_rng(exploration_seed)

        def act(observations: np.ndarray) -> np.ndarray:
            best = greedy(observations)
            random_actions = explore.integers(0, n_actions, size=len(observations))
            return np.where(explore.random(len(observations)) < self.eval_epsilon, random_actions, best)

        return act

    def _training(self, ctx: Any, side: StudentSide, envs: list[Any], seed: int, n_states: int, n_actions: int, *,
                  ahead: bool) -> tuple[EpisodeStreams, StepBudget, _Audit]:
        """A new agent trained from ``seed``: played ahead by the student side and replayed, or step by step."""
        ctx.student.seed(derive_seed(seed, "student-rng"))
        budget = StepBudget(ctx, self.max_env_steps)
        started = side.call("td_start", Ref(self.agent), self.agent, self.agent_kwargs, self.legal_actions_kwarg,
                            n_actions, self.epsilon_attr, self.table_method, where=f"Creating {self.label()}")
        if self.update_rule == "sarsa" and not started.get("sarsa"):
            raise CheckFailed(f"{self.agent}.update should take the next action (update(state, action, reward, "
                              f"next_state, next_action)): the assignment declares a SARSA training.")
        audit = _Audit(TabularRule(self.update_rule, n_states, n_actions, alpha=self.agent_kwargs["alpha"],
                                   discount=self.agent_kwargs["discount"],
                                   terminated_keyword=bool(started.get("terminated_keyword")), label=self.label(),
                                   initial=float(started.get("initial", 0.0))),
                       ExplorationAudit(f"{self.agent}.get_action"), self.epsilon, bool(started.get("sarsa")))
        # The student side plays these episodes too: their seeds derive from the attempt's and say nothing of it.
        episodes_seed = derive_seed(seed, "training-episodes")
        streams = EpisodeStreams(envs, self.n_episodes, episodes_seed)
        try:
            if not (ahead and self._train_ahead(side, streams, episodes_seed, budget, audit)):
                self._train_lockstep(side, streams, budget, audit)
        except CheckTimeout as exc:
            returns = streams.returns
            ctx.details["training_when_stopped"] = {"episodes_finished": len(returns),
                                                    "episode_returns": [round(r, 1) for r in returns]}
            raise CheckTimeout(f"{exc}. Training stopped after {len(returns)} of {self.n_episodes} episodes. "
                               "Episodes that never reach the goal run to the step limit; a correct agent needs "
                               "far fewer steps. Check update and get_value.") from None
        audit.exploration.check(f"In the grader's training of {self.label()}")
        return streams, budget, audit

    def _where(self, streams: EpisodeStreams) -> Callable[[], str]:
        return lambda: f"In the grader's training of {self.label()}, episode {len(streams.returns) + 1}"

    def _epsilon(self, finished: int) -> float:
        return max(self.epsilon_min, self.epsilon * self.epsilon_decay ** finished)

    def _train_lockstep(self, side: StudentSide, streams: EpisodeStreams, budget: StepBudget, audit: _Audit) -> None:
        """One round trip per lockstep step: every stream's transition fed to ``update``, every next action chosen."""

        where, space = self._where(streams), streams.envs[0].action_space
        active = streams.active()
        chosen = side.call("td_actions", streams.observations(active), self.epsilon, where=where())
        while active:
            acts = validate_actions(chosen, space, len(active), who="get_action")
            audit.choices(streams.observations(active).tolist(), acts.tolist())
            budget.spend(len(active))
            done = streams.play(active, acts)
            active = streams.active()
            epsilon = self._epsilon(len(streams.returns))
            reply = side.call("td_step", *done.arrays(), streams.observations(active),
                              np.asarray([done.position.get(i, -1) for i in active], dtype=np.int64),
                              epsilon, where=where())
            audit.step(done, _floats(reply, "values"), _ints(reply, "next_actions"), epsilon, where())
            chosen = reply["actions"]

    def _train_ahead(self, side: StudentSide, streams: EpisodeStreams, seed: int, budget: StepBudget,
                     audit: _Audit) -> bool:
        """The student side plays the training ahead in its own copy of the environments; the grader replays it.

        The student side runs the loop of :meth:`_train_lockstep` itself, with
        the same streams, seeds and calls of the student's functions, and sends
        back, a chunk of steps at a time, every action it took and what its
        environments answered. The grader plays the same actions in its own
        environments, in the same order, counting them against the budget, and
        compares every next state, reward and episode end: the training the
        grader records (its returns, its budget, the errors it reports) is its
        own, and equals what one round trip per step would give, without the
        ~6,000 round trips of a Taxi training. While the grader replays a chunk
        the student side already plays the next. A transcript that disagrees
        with the grader's environments raises :class:`~grader.checks.rl.replay.Diverged`. Returns
        ``False`` when the student side cannot make the environments (nothing
        has run: train step by step).
        """
        where = self._where(streams)
        if not start_playing(side, self.env, self.env_kwargs, self.n_streams, None, where=where()):
            return False
        side.call("td_play_start", self.n_episodes, seed, self.max_env_steps, self.epsilon, self.epsilon_decay,
                  self.epsilon_min, where=where())
        chunk = max(1, PLAY_AHEAD_ENV_STEPS // self.n_streams)
        pending = side.send("td_play", chunk, where=where)
        while True:
            transcript = pending()
            if not isinstance(transcript, dict):
                raise Diverged("the student side's copy of the training sent no transcript")
            if transcript.get("more") is True:
                pending = side.send("td_play", chunk, where=where)  # played while this chunk is replayed
            self._replay(transcript, streams, budget, audit)
            if "raised" in transcript:
                raise student_error(where(), transcript["raised"] if isinstance(transcript["raised"], dict) else {})
            if transcript.get("more") is not True:
                if streams.active():
                    raise Diverged(f"the student side's copy of the training stopped at episode "
                                    f"{len(streams.returns) + 1}, before the grader's")
                return True

    def _replay(self, transcript: dict[str, Any], streams: EpisodeStreams, budget: StepBudget, audit: _Audit) -> None:
        """Play a chunk's actions in the grader's environments; :class:`Diverged` where the transcript disagrees.

        Every replayed step's reported Q-values go through the audit, in the order the updates ran.
        """

        malformed = Diverged("the student side's copy of the training sent a malformed transcript")
        try:
            actions, next_states, rewards, ends, values, next_actions = (np.asarray(transcript[k]) for k in (
                "actions", "next_states", "rewards", "ends", "values", "next_actions"))
            steps = int(transcript["steps"])
        except (KeyError, TypeError, ValueError):
            raise malformed from None
        if any(a.ndim != 1 for a in (actions, next_states, rewards, ends, values, next_actions)) or \
                not len(next_states) == len(rewards) == len(ends) <= len(actions) or \
                not len(values) == len(next_actions) <= len(next_states) or \
                values.dtype.kind != "f" or next_actions.dtype.kind not in "iu":
            raise malformed
        # Compared as lists, a step at a time (the grader's side of a step is lists): per step, no numpy call.
        next_states, rewards, ends = next_states.tolist(), rewards.tolist(), ends.tolist()
        value_list, next_list = values.tolist(), next_actions.tolist()
        space = streams.envs[0].action_space
        taken = 0
        for _ in range(steps):
            active = streams.active()
            n = len(active)
            if n == 0 or taken + n > len(next_states):
                break
            acts = validate_actions(actions[taken:taken + n], space, n, who="get_action")
            audit.choices(streams.observations(active).tolist(), acts.tolist())
            budget.spend(n)  # before the step, as in _train_lockstep
            done = streams.play(active, acts)
            if (next_states[taken:taken + n], rewards[taken:taken + n], ends[taken:taken + n]) != \
                    (done.next_states, done.rewards, done.ends):
                break
            if taken + n > len(value_list):
                if "raised" in transcript:
                    return  # the student's code raised during this step's updates: the grader reports that
                raise malformed
            audit.step(done, value_list[taken:taken + n], next_list[taken:taken + n],
                       self._epsilon(len(streams.returns)), self._where(streams)())
            taken += n
        else:
            left, active = len(actions) - taken, streams.active()
            if left == 0:
                return
            if left == len(active):
                # A step the student side did not play: its actions fail validation or the budget here too.
                validate_actions(actions[taken:], space, left, who="get_action")
                budget.spend(left)
        raise Diverged(f"the student side's copy of the training disagreed with the grader's environments at "
                       f"episode {len(streams.returns) + 1}")


def _floats(reply: Any, key: str) -> list[float]:
    try:
        values = np.asarray(reply[key], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise TrainingRuleBroken(f"the student side's reply held no {key}.") from None
    return [float(v) for v in values.reshape(-1)]


def _ints(reply: Any, key: str) -> list[int]:
    return [int(v) for v in np.asarray(reply[key]).reshape(-1)]


class _Audit:
    """One training's audit: the grader's table under the declared rule, and the exploration count."""

    def __init__(self, rule: TabularRule, exploration: ExplorationAudit, epsilon: float, sarsa: bool) -> None:
        self.rule, self.exploration = rule, exploration
        self._epsilon_set = epsilon
        """The epsilon last set on the agent (what ``get_value`` reads during the next step's updates)."""
        self._sarsa = sarsa

    def choices(self, states: list[int], actions: list[int]) -> None:
        """Count the actions chosen for a step against the greedy set of the grader's table."""
        self.exploration.count(len(actions), self.rule.off_greedy(states, actions), self._epsilon_set)

    def step(self, done: Any, values: list[float], next_actions: list[int], epsilon: float, where: str) -> None:
        """One lockstep step's updates; ``epsilon`` is the one set for the next choices (and, with SARSA, first)."""
        at_update = epsilon if self._sarsa else self._epsilon_set
        self.rule.apply(done.states, done.actions, done.rewards, done.next_states, done.terminated, values,
                        epsilon=at_update, next_actions=next_actions if self._sarsa else None, where=where)
        self._epsilon_set = epsilon

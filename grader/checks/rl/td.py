"""Tabular TD agents (Q-learning, SARSA, expected SARSA) trained by the grader with the student's class.

The student's class has the course's interface: ``get_action(state)`` (exploring),
``update(state, action, reward, next_state)`` (optionally ``terminated=`` or
``next_action=``, passed when its signature asks for them) and
``get_qvalue(state, action)``. The training runs ``n_streams`` episodes side by
side in lockstep: at every step every stream's transition is fed to ``update``
and every stream's next action chosen. Epsilon is set on the agent before
every choice: ``epsilon * epsilon_decay ** (episodes finished)``, never below
``epsilon_min``. After training the grader fetches the learnt table (one
round trip) and evaluates its greedy policy itself, in fresh seeded episodes,
optionally while exploring (random actions drawn by the grader).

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
        streams, budget = with_play_ahead(ctx, seed, self.play_ahead, lambda ahead: self._training(
            ctx, side, envs, seed, n_actions, ahead=ahead))
        returns = streams.returns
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

    def _training(self, ctx: Any, side: StudentSide, envs: list[Any], seed: int, n_actions: int, *,
                  ahead: bool) -> tuple[EpisodeStreams, StepBudget]:
        """A new agent trained from ``seed``: played ahead by the student side and replayed, or step by step."""
        ctx.student.seed(seed)
        budget = StepBudget(ctx, self.max_env_steps)
        side.call("td_start", Ref(self.agent), self.agent, self.agent_kwargs, self.legal_actions_kwarg, n_actions,
                  self.epsilon_attr, where=f"Creating {self.label()}")
        streams = EpisodeStreams(envs, self.n_episodes, seed)
        try:
            if not (ahead and self._train_ahead(side, streams, seed, budget)):
                self._train_lockstep(side, streams, budget)
        except CheckTimeout as exc:
            returns = streams.returns
            ctx.details["training_when_stopped"] = {"episodes_finished": len(returns),
                                                    "episode_returns": [round(r, 1) for r in returns]}
            raise CheckTimeout(f"{exc}. Training stopped after {len(returns)} of {self.n_episodes} episodes. "
                               "Episodes that never reach the goal run to the step limit; a correct agent needs "
                               "far fewer steps. Check update and get_value.") from None
        return streams, budget

    def _where(self, streams: EpisodeStreams) -> Callable[[], str]:
        return lambda: f"In the grader's training of {self.label()}, episode {len(streams.returns) + 1}"

    def _epsilon(self, finished: int) -> float:
        return max(self.epsilon_min, self.epsilon * self.epsilon_decay ** finished)

    def _train_lockstep(self, side: StudentSide, streams: EpisodeStreams, budget: StepBudget) -> None:
        """One round trip per lockstep step: every stream's transition fed to ``update``, every next action chosen."""

        where, space = self._where(streams), streams.envs[0].action_space
        active = streams.active()
        chosen = side.call("td_actions", streams.observations(active), self.epsilon, where=where())
        while active:
            acts = validate_actions(chosen, space, len(active), who="get_action")
            budget.spend(len(active))
            done = streams.play(active, acts)
            active = streams.active()
            chosen = side.call("td_step", *done.arrays(), streams.observations(active),
                               np.asarray([done.position.get(i, -1) for i in active], dtype=np.int64),
                               self._epsilon(len(streams.returns)), where=where())

    def _train_ahead(self, side: StudentSide, streams: EpisodeStreams, seed: int, budget: StepBudget) -> bool:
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
            self._replay(transcript, streams, budget)
            if "raised" in transcript:
                raise student_error(where(), transcript["raised"] if isinstance(transcript["raised"], dict) else {})
            if transcript.get("more") is not True:
                if streams.active():
                    raise Diverged(f"the student side's copy of the training stopped at episode "
                                    f"{len(streams.returns) + 1}, before the grader's")
                return True

    def _replay(self, transcript: dict[str, Any], streams: EpisodeStreams, budget: StepBudget) -> None:
        """Play a chunk's actions in the grader's environments; :class:`Diverged` where the transcript disagrees."""

        malformed = Diverged("the student side's copy of the training sent a malformed transcript")
        try:
            actions, next_states, rewards, ends = (np.asarray(transcript[k]) for k in
                                                   ("actions", "next_states", "rewards", "ends"))
            steps = int(transcript["steps"])
        except (KeyError, TypeError, ValueError):
            raise malformed from None
        if any(a.ndim != 1 for a in (actions, next_states, rewards, ends)) or \
                not len(next_states) == len(rewards) == len(ends) <= len(actions):
            raise malformed
        # Compared as lists, a step at a time (the grader's side of a step is lists): per step, no numpy call.
        next_states, rewards, ends = next_states.tolist(), rewards.tolist(), ends.tolist()
        space = streams.envs[0].action_space
        taken = 0
        for _ in range(steps):
            active = streams.active()
            n = len(active)
            if n == 0 or taken + n > len(next_states):
                break
            acts = validate_actions(actions[taken:taken + n], space, n, who="get_action")
            budget.spend(n)  # before the step, as in _train_lockstep
            done = streams.play(active, acts)
            if (next_states[taken:taken + n], rewards[taken:taken + n], ends[taken:taken + n]) != \
                    (done.next_states, done.rewards, done.ends):
                break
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

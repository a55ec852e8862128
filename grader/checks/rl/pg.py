"""REINFORCE, with or without a learned baseline, trained by the grader with the student's loss functions.

The notebook's instructor cells define the networks (a factory such as
``make_policy_network`` and the ``model`` built from it); the grader
re-initialises ``model`` in place from the factory, seeded, and makes the Adam
optimisers itself. Sessions are played in the grader's environments,
``sessions_per_update`` in lockstep, with the student's ``predict_probs`` and
``sample_actions`` (in process one call per step for the whole batch; through
the sandbox the student side plays the batch ahead and the grader replays
it, :mod:`grader.checks.rl.replay`); one Adam
step follows on the mean of the student's per-session losses (``compute_loss``,
or with a baseline ``compute_baseline_losses`` returning ``(policy_loss,
value_loss)``). Training stops as soon as the mean of the last ``window``
training returns reaches ``target``, and the network *as it was then* (a
snapshot) is evaluated greedily on new grader-seeded episodes: REINFORCE often
collapses later. If the target is never reached, the snapshot with the best
rolling mean is evaluated, so a run that collapses after it learned keeps its
credit; a run whose rolling mean never reached ``min_training_mean`` earns
nothing (a network that did not learn can still, by luck, play well greedily).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from grader.checks.rl.attempts import Attempt, score_thresholds
from grader.checks.rl.calls import StudentSide
from grader.checks.rl.curves import add_curve
from grader.checks.rl.evaluation import evaluate_policy, greedy_from_probs
from grader.checks.rl.replay import SessionReplay, start_playing, with_play_ahead
from grader.core.outcomes import CheckFailed, Partial
from grader.core.seeding import derive_seed
from grader.core.step_budget import StepBudget
from grader.core.wire import Ref
from grader.course.training import ReinforceDeclaration
from grader.envs.fast import CartPoleBatch, fast_env_pool, step_all
from grader.envs.make import validate_actions

__all__ = ["Reinforce"]


class Reinforce(ReinforceDeclaration):
    """How the grader trains and scores the protocol :class:`~grader.course.training.ReinforceDeclaration` declares."""

    def _rollout(self, ctx: Any, side: StudentSide, envs: list[Any], seeds: list[int], budget: StepBudget,
                 trained: int, ahead: bool) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Play one episode in each env in lockstep, the student's ``pg_act`` choosing every step's actions.

        Step by step, one round trip per step for the whole batch; played ahead, the student side plays
        the batch in its own copy of the environments and the grader replays it
        (:mod:`grader.checks.rl.replay`): one round trip for the batch, the same episodes.
        """
        names = [self.predict, self.sample]
        where = f"In the grader's training, episodes {trained + 1} to {trained + len(envs)}"
        if not ahead:
            return self._lockstep(envs, seeds, budget, lambda batch: side.call(
                "pg_act", Ref(self.predict), Ref(self.sample), names, batch, where=where))
        played = side.call("pg_play", Ref(self.predict), Ref(self.sample), names, seeds, where=where)
        replay = SessionReplay(played, where, f"episodes {trained + 1} to {trained + len(envs)}")
        sessions = self._lockstep(envs, seeds, budget, replay.answer)
        replay.finished()
        return sessions

    def _lockstep(self, envs: list[Any], seeds: list[int], budget: StepBudget,
                  ask: Any) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The episodes of :meth:`_rollout`, ``ask(states)`` giving what ``pg_act`` answered for a step."""
        obs = [env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)]
        space = envs[0].action_space
        who = f"{self.sample}({self.predict}(states))"
        if CartPoleBatch.fits(envs):
            return self._lockstep_together(CartPoleBatch(envs), obs, budget, ask, space=space, who=who)
        states: list[list[np.ndarray]] = [[] for _ in envs]
        actions: list[list[int]] = [[] for _ in envs]
        rewards: list[list[float]] = [[] for _ in envs]
        active = list(range(len(envs)))
        while active:
            batch = np.stack([obs[i] for i in active]).astype(np.float32)
            chosen = validate_actions(ask(batch), space, len(active), who=who)
            budget.spend(len(active))
            still = []
            before = [obs[i] for i in active]
            for i, o, a, (obs[i], reward, terminated, truncated) in zip(
                    active, before, chosen, step_all(envs, active, chosen), strict=True):
                states[i].append(o)
                actions[i].append(int(a))
                rewards[i].append(float(reward))
                if not (terminated or truncated):
                    still.append(i)
            active = still
        return [(np.asarray(s, dtype=np.float32), np.asarray(a, dtype=np.int64), np.asarray(r, dtype=np.float32))
                for s, a, r in zip(states, actions, rewards, strict=True)]

    @staticmethod
    def _lockstep_together(together: CartPoleBatch, first: list[np.ndarray], budget: StepBudget, ask: Any, *,
                           space: Any, who: str) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """:meth:`_lockstep` on a :class:`CartPoleBatch`: the same episodes, with no loop over them."""

        def choose(batch: np.ndarray) -> np.ndarray:
            chosen = validate_actions(ask(batch), space, len(batch), who=who)
            budget.spend(len(batch))
            return chosen

        _lengths, states, actions = together.play(first, choose)
        # CartPole's reward is 1.0 at every step, its last included.
        return [(s, a, np.ones(len(a), dtype=np.float32)) for s, a in zip(states, actions, strict=True)]

    def attempt(self, ctx: Any, side: StudentSide, seed: int, number: int = 1) -> Attempt:
        return with_play_ahead(ctx, seed, self.play_ahead,
                               lambda ahead: self._attempt(ctx, side, seed, number, ahead=ahead))

    def _attempt(self, ctx: Any, side: StudentSide, seed: int, number: int, *, ahead: bool) -> Attempt:
        ctx.student.seed(derive_seed(seed, "student-rng"))
        started = side.call("pg_start", Ref(self.model), self.model, Ref(self.model_factory),
                            self.model_factory.removeprefix("harness:"), derive_seed(seed, "init"), self.lr,
                            Ref(self.value_factory) if self.baseline else None,
                            self.value_factory.removeprefix("harness:"),
                            self.value_lr if self.baseline else None, where="While the grader set up training")
        if started.get("problem"):
            raise CheckFailed(str(started["problem"]))
        envs = fast_env_pool(self.env, self.sessions_per_update, self.env_kwargs)
        ahead = ahead and start_playing(side, self.env, self.env_kwargs, self.sessions_per_update, None,
                                        where="While the grader set up training")
        step_limit = int(envs[0].spec.max_episode_steps or 10**4)
        budget = StepBudget(ctx, self.max_env_steps or self.max_episodes * step_limit)
        returns: list[float] = []
        reached_at: int | None = None
        best, best_at = -math.inf, 0
        while len(returns) < self.max_episodes:
            seeds = [derive_seed(seed, "train-episode", len(returns) + i) for i in range(self.sessions_per_update)]
            sessions = self._rollout(ctx, side, envs, seeds, budget, len(returns), ahead)
            returns.extend(float(np.sum(r)) for _, _, r in sessions)
            new_best = False
            if len(returns) >= self.window:
                rolling = float(np.mean(returns[-self.window:]))
                if rolling >= self.target:
                    reached_at = len(returns)
                    side.call("pg_snapshot", where="While the grader copied your network")
                    best, best_at = rolling, len(returns)
                    break
                if rolling > best:
                    best, best_at, new_best = rolling, len(returns), True
            side.call("pg_train", Ref(self.loss), self.loss, sessions, self.gamma, self.entropy_coef, new_best,
                      where=f"While the grader trained your policy (after {len(returns)} episodes)")
        probs = greedy_from_probs(lambda obs: side.call("pg_snapshot_probs", obs, where="Evaluating your network"),
                                  who="the snapshot")
        ev = evaluate_policy(probs, self.env, derive_seed(seed, "evaluation"), self.eval_episodes, ctx=ctx,
                             env_kwargs=self.env_kwargs, who="the graded snapshot")
        what = f"greedy mean return of the graded snapshot over {self.eval_episodes} new episodes"
        partial = score_thresholds(ev.mean, self.thresholds, what=what)
        if best < self.min_training_mean:
            partial = Partial(0.0, f"The policy did not learn: the mean of {self.window} training returns never "
                                   f"reached {self.min_training_mean:g}, so the {what} ({ev.mean:.1f}) earns nothing.")
        if reached_at is not None:
            story = (f"Training reached a mean of {self.target:g} over the last {self.window} episodes after "
                     f"{reached_at} episodes; the network at that moment was evaluated. ")
        else:
            story = (f"Training did not reach a mean of {self.target:g} over {self.window} episodes within "
                     f"{self.max_episodes} episodes (best mean {best:.1f}, after {best_at} episodes); the network at "
                     "that best moment was evaluated. ")
        attempt_no = number
        title = "REINFORCE with a baseline" if self.baseline else "REINFORCE"
        add_curve(ctx, f"learning_curve_attempt_{attempt_no}.svg", returns,
                  title=f"{title} on {self.env}: attempt {attempt_no} (seed {seed})", xlabel="training episode",
                  ylabel="training return", thresholds=self.target, smooth=self.window, marker=best_at,
                  caption=f"Training returns of attempt {attempt_no}, the target {self.target:g} (dashed) and the "
                  "graded snapshot (dotted).")
        details = {"training": {"episodes": len(returns), "env_steps": budget.used, "target_reached_at": reached_at,
                                "graded_snapshot_episode": best_at, "best_rolling_mean": round(best, 4),
                                "training_returns": returns},
                   "seeds": {"student_rng": derive_seed(seed, "student-rng"), "init": derive_seed(seed, "init"),
                             "evaluation": derive_seed(seed, "evaluation")},
                   "evaluation": ev.details()}
        return Attempt(seed, partial.fraction, story + partial.message, details)

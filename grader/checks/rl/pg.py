"""REINFORCE, with or without a learned baseline, trained by the grader with the student's loss functions.

The notebook's instructor cells define the networks (a factory such as ``make_policy_network`` and the
``model`` built from it). The grader holds its own copy of each network (:mod:`grader.checks.rl.networks`),
initialised from the attempt's seed, and its own Adam optimisers: the student side only borrows the
weights. Sessions are played in the grader's environments, ``sessions_per_update`` in lockstep, with the
student's ``predict_probs`` and ``sample_actions`` on the notebook's ``model`` loaded with the grader's
weights (in process one call per step for the whole batch; through the sandbox the student side plays the
batch ahead and the grader replays it, :mod:`grader.checks.rl.replay`). Then the student side computes the
mean of the student's per-session losses (``compute_loss``, or with a baseline ``compute_baseline_losses``
returning ``(policy_loss, value_loss)``) at the grader's weights and sends back its gradient; the grader
applies its Adam step to its own weights.

What the student side commits is audited (:class:`grader.checks.rl.audit.PolicyAudit`): every step's
probabilities against the grader's network, the sampled actions against those probabilities, and a private,
seeded sample of gradients against the declared loss (``audit_loss``, the instructor's reference). Training
stops as soon as the mean of the last ``window`` training returns reaches ``target``, and the network *as
it was then* (the grader's snapshot) is evaluated greedily by the grader, on episodes seeded from the
course's private secret: REINFORCE often collapses later. If the target is never reached, the snapshot with
the best rolling mean is evaluated, so a run that collapses after it learned keeps its credit; a run whose
rolling mean never reached ``min_training_mean`` earns nothing (a network that did not learn can still, by
luck, play well greedily).
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np

from grader.checks.rl.attempts import Attempt, score_thresholds
from grader.checks.rl.audit import PolicyAudit, TrainingRuleBroken
from grader.checks.rl.calls import StudentSide
from grader.checks.rl.curves import add_curve
from grader.checks.rl.evaluation import evaluate_policy, greedy_from_probs
from grader.checks.rl.networks import flat_weights, grader_network, harness_module, shapes_of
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

    def _rollout(self, side: StudentSide, envs: list[Any], seeds: list[int], budget: StepBudget, trained: int,
                 ahead: bool, held: _Held, audit: PolicyAudit) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Play one episode in each env in lockstep, the student's ``pg_act`` choosing every step's actions.

        Step by step, one round trip per step for the whole batch; played ahead, the student side plays
        the batch in its own copy of the environments and the grader replays it
        (:mod:`grader.checks.rl.replay`): one round trip for the batch, the same episodes. Either way the
        student side first loads the grader's weights, and every step's probabilities are committed with
        its actions and audited after the batch.
        """
        names = [self.predict, self.sample]
        where = f"In the grader's training, episodes {trained + 1} to {trained + len(envs)}"
        weights = held.weights()
        committed: list[tuple[np.ndarray, Any, Any]] = []

        def record(batch: np.ndarray, answer: Any) -> Any:
            chosen = answer.get("actions") if isinstance(answer, dict) else None
            committed.append((batch, answer.get("probs") if isinstance(answer, dict) else None, chosen))
            return chosen

        if not ahead:
            sent = [weights]

            def ask(batch: np.ndarray) -> Any:
                answer = side.call("pg_act", Ref(self.predict), Ref(self.sample), names, batch, sent.pop() if sent
                                   else None, where=where)
                return record(batch, answer)

            sessions = self._lockstep(envs, seeds, budget, ask)
        else:
            played = side.call("pg_play", Ref(self.predict), Ref(self.sample), names, seeds, weights, where=where)
            replay = SessionReplay(played, where, f"episodes {trained + 1} to {trained + len(envs)}")
            sessions = self._lockstep(envs, seeds, budget, lambda batch: record(batch, replay.answer(batch)))
            replay.finished()
        self._audit_rollout(held, committed, audit, where)
        return sessions

    def _audit_rollout(self, held: _Held, committed: list[tuple[np.ndarray, Any, Any]], audit: PolicyAudit,
                       where: str) -> None:
        """The batch's committed probabilities and actions against the grader's network, in one forward pass."""
        if not committed:
            return
        states = np.concatenate([b for b, _, _ in committed]).astype(np.float32)
        try:
            probs = np.concatenate([np.asarray(p, dtype=np.float64).reshape(len(b), -1) for b, p, _ in committed])
        except (TypeError, ValueError):
            raise TrainingRuleBroken(f"{where}: {self.predict}(states) did not give one row of probabilities "
                                     "per state.") from None
        actions = np.concatenate([np.asarray(a, dtype=np.int64).reshape(-1) for _, _, a in committed])
        audit.rollout(held.policy_logits(states), states, probs, actions, where)

    def _lockstep(self, envs: list[Any], seeds: list[int], budget: StepBudget,
                  ask: Any) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The episodes of :meth:`_rollout`, ``ask(states)`` giving the actions ``pg_act`` answered for a step."""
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

    def _start(self, ctx: Any, side: StudentSide, seed: int) -> _Held:
        """The student side's networks checked and described; the grader's copies made and initialised."""
        where = "While the grader set up training"
        started = side.call("pg_start", Ref(self.model), self.model, Ref(self.model_factory),
                            self.model_factory.removeprefix("harness:"),
                            Ref(self.value_factory) if self.baseline else None,
                            self.value_factory.removeprefix("harness:"), self.baseline, where=where)
        if not isinstance(started, dict) or started.get("problem"):
            raise CheckFailed(str(started.get("problem") if isinstance(started, dict) else started))
        harness = harness_module(Path(ctx.data_dir or ".") / self.harness) if self.harness else None
        policy = grader_network(self.model_factory, harness, started.get("network"), started.get("shapes", []),
                                where, derive_seed(seed, "init"))
        value = None
        if self.baseline:
            value = grader_network(self.value_factory, harness, started.get("value_network"),
                                   started.get("value_shapes", []), where, derive_seed(seed, "init", "value"))
        return _Held(policy, value, self.lr, self.value_lr)

    def _attempt(self, ctx: Any, side: StudentSide, seed: int, number: int, *, ahead: bool) -> Attempt:
        ctx.student.seed(derive_seed(seed, "student-rng"))
        held = self._start(ctx, side, seed)
        audit = PolicyAudit(self.predict, self.sample)
        reference = self._reference_loss(ctx)
        # Which updates have their gradient audited: drawn from the private secret, so the student side cannot know.
        audited = np.random.default_rng(ctx.private_seed(seed, "audited-updates"))
        envs = fast_env_pool(self.env, self.sessions_per_update, self.env_kwargs)
        ahead = ahead and start_playing(side, self.env, self.env_kwargs, self.sessions_per_update, None,
                                        where="While the grader set up training")
        step_limit = int(envs[0].spec.max_episode_steps or 10**4)
        budget = StepBudget(ctx, self.max_env_steps or self.max_episodes * step_limit)
        returns: list[float] = []
        reached_at: int | None = None
        best, best_at = -math.inf, 0
        snapshot = held.snapshot()
        while len(returns) < self.max_episodes:
            seeds = [derive_seed(seed, "train-episode", len(returns) + i) for i in range(self.sessions_per_update)]
            sessions = self._rollout(side, envs, seeds, budget, len(returns), ahead, held, audit)
            returns.extend(float(np.sum(r)) for _, _, r in sessions)
            if len(returns) >= self.window:
                rolling = float(np.mean(returns[-self.window:]))
                if rolling >= self.target:
                    reached_at = len(returns)
                    snapshot = held.snapshot()
                    best, best_at = rolling, len(returns)
                    break
                if rolling > best:
                    best, best_at, snapshot = rolling, len(returns), held.snapshot()
            where = f"While the grader trained your policy (after {len(returns)} episodes)"
            reply = side.call("pg_train", Ref(self.loss), self.loss, sessions, self.gamma, self.entropy_coef,
                              held.weights(), held.value_weights(), where=where)
            grads, value_grads = held.check_gradients(reply, self.loss, where)
            if reference is not None and audited.random() < AUDITED_SHARE:
                self._audit_gradient(reference, held, sessions, grads, value_grads, audit, where)
            held.step(grads, value_grads)
        audit.check_sampling("In the grader's training")
        ev = evaluate_policy(greedy_from_probs(held.probs_function(snapshot), who="the snapshot"), self.env,
                             ctx.private_seed(seed, "evaluation"), self.eval_episodes, ctx=ctx,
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
        title = "REINFORCE with a baseline" if self.baseline else "REINFORCE"
        add_curve(ctx, f"learning_curve_attempt_{number}.svg", returns,
                  title=f"{title} on {self.env}: attempt {number}", xlabel="training episode",
                  ylabel="training return", thresholds=self.target, smooth=self.window, marker=best_at,
                  caption=f"Training returns of attempt {number}, the target {self.target:g} (dashed) and the "
                  "graded snapshot (dotted).")
        details = {"training": {"episodes": len(returns), "env_steps": budget.used, "target_reached_at": reached_at,
                                "graded_snapshot_episode": best_at, "best_rolling_mean": round(best, 4),
                                "training_returns": returns, "audit": audit.details()},
                   "seeds": {"student_rng": derive_seed(seed, "student-rng"), "init": derive_seed(seed, "init"),
                             "evaluation": ctx.private_seed(seed, "evaluation")},
                   "evaluation": ev.details()}
        return Attempt(seed, partial.fraction, story + partial.message, details,
                       evaluated={k: v.detach().double().numpy() for k, v in snapshot.items()})

    def _reference_loss(self, ctx: Any) -> Any:
        """The declared loss the gradients are audited against: ``audit_loss`` of the reference, if both exist."""
        module = getattr(ctx, "audit_reference", None)
        if not self.audit_loss or module is None:
            return None
        fn = getattr(module, self.audit_loss, None)
        if fn is None:
            raise CheckFailed(f"the assignment declares audit_loss = {self.audit_loss!r}, which its reference "
                              "implementation does not define")
        return fn

    def _audit_gradient(self, reference: Any, held: _Held, sessions: list[Any], grads: list[np.ndarray],
                        value_grads: list[np.ndarray] | None, audit: PolicyAudit, where: str) -> None:
        """One update's gradient against the reference loss's, on the grader's own networks and the same batch."""
        policy_sum: list[np.ndarray] | None = None
        value_sum: list[np.ndarray] | None = None
        for states, actions, rewards in sessions:
            if held.value is None:
                out = reference(held.policy, states, actions, rewards, gamma=self.gamma,
                                entropy_coef=self.entropy_coef)
                policy_sum = _add(policy_sum, held.reference_gradients(out, held.policy))
            else:
                out = reference(held.policy, held.value, states, actions, rewards, gamma=self.gamma,
                                entropy_coef=self.entropy_coef)
                if isinstance(out, dict):
                    policy_grads, value_grads_ref = out["policy_grads"], out["value_grads"]
                else:  # (policy_loss, value_loss) tensors, as the student's function returns them
                    policy_grads = held.reference_gradients(out[0], held.policy)
                    value_grads_ref = held.reference_gradients(out[1], held.value)
                policy_sum = _add(policy_sum, policy_grads)
                value_sum = _add(value_sum, value_grads_ref)
        n = len(sessions)
        audit.gradient(grads, [g / n for g in policy_sum or []], f"your {self.loss}" +
                       (" (policy_loss)" if held.value is not None else ""), where)
        if value_sum is not None and value_grads is not None:
            audit.gradient(value_grads, [g / n for g in value_sum], f"your {self.loss} (value_loss)", where)


AUDITED_SHARE = 0.25
"""The share of updates whose gradient is checked against the reference loss (drawn privately per update)."""


def _add(total: list[np.ndarray] | None, parts: Any) -> list[np.ndarray]:
    arrays = [np.asarray(p, dtype=np.float64) for p in parts]
    return arrays if total is None else [t + a for t, a in zip(total, arrays, strict=True)]


class _Held:
    """The networks and optimisers the grader holds for one attempt."""

    def __init__(self, policy: Any, value: Any, lr: float, value_lr: float) -> None:
        import torch  # noqa: PLC0415 - as in grader.checks.rl.networks: only this protocol needs torch
        self.torch = torch
        self.policy, self.value = policy, value
        self.optimizer = torch.optim.Adam(policy.parameters(), lr=lr)
        self.value_optimizer = torch.optim.Adam(value.parameters(), lr=value_lr) if value is not None else None

    def weights(self) -> list[np.ndarray]:
        return flat_weights(self.policy)

    def reference_gradients(self, out: Any, net: Any) -> list[np.ndarray]:
        """The gradients a reference loss gives towards ``net``: it returns them (``(loss, gradients)``, as
        the course's references do) or it returns the loss tensor (as the student's function does)."""
        torch = self.torch
        if isinstance(out, torch.Tensor):
            grads = torch.autograd.grad(out.reshape(()), list(net.parameters()), allow_unused=True)
            return [np.zeros(tuple(p.shape)) if g is None else g.detach().double().numpy()
                    for g, p in zip(grads, net.parameters(), strict=True)]
        return [np.asarray(g, dtype=np.float64) for g in out[1]]

    def value_weights(self) -> list[np.ndarray] | None:
        return flat_weights(self.value) if self.value is not None else None

    def policy_logits(self, states: np.ndarray) -> np.ndarray:
        with self.torch.no_grad():
            return self.policy(self.torch.as_tensor(states)).double().numpy()

    def snapshot(self) -> dict[str, Any]:
        """A copy of the policy's weights now (the network the grader may evaluate)."""
        return {k: v.detach().clone() for k, v in self.policy.state_dict().items()}

    def probs_function(self, snapshot: dict[str, Any]) -> Any:
        """Action probabilities of the policy with the ``snapshot`` weights, computed by the grader."""
        net = copy.deepcopy(self.policy)
        net.load_state_dict(snapshot)
        net.eval()
        torch = self.torch

        def probs(states: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                logits = net(torch.as_tensor(np.asarray(states, dtype=np.float32)))
                return torch.softmax(logits, dim=-1).double().numpy()

        return probs

    def check_gradients(self, reply: Any, loss: str, where: str) -> tuple[list[np.ndarray], list[np.ndarray] | None]:
        """The gradients the student side sent: one finite array per parameter, of the parameter's shape."""
        if not isinstance(reply, dict):
            raise TrainingRuleBroken(f"{where}: the student side sent no gradient.")
        grads = _shaped(reply.get("grads"), self.policy, f"{where}: the gradient of your {loss}")
        value_grads = None
        if self.value is not None:
            value_grads = _shaped(reply.get("value_grads"), self.value, f"{where}: the value network's gradient")
        return grads, value_grads

    def step(self, grads: list[np.ndarray], value_grads: list[np.ndarray] | None) -> None:
        """The grader's Adam step(s) with the checked gradients."""
        torch = self.torch
        for p, g in zip(self.policy.parameters(), grads, strict=True):
            p.grad = torch.as_tensor(g, dtype=p.dtype).reshape(p.shape).clone()
        self.optimizer.step()
        if self.value is not None and value_grads is not None and self.value_optimizer is not None:
            for p, g in zip(self.value.parameters(), value_grads, strict=True):
                p.grad = torch.as_tensor(g, dtype=p.dtype).reshape(p.shape).clone()
            self.value_optimizer.step()


def _shaped(value: Any, net: Any, what: str) -> list[np.ndarray]:
    shapes = shapes_of(net)
    if not isinstance(value, (list, tuple)) or len(value) != len(shapes):
        raise TrainingRuleBroken(f"{what} should hold one array per parameter ({len(shapes)}).")
    out = []
    for g, shape in zip(value, shapes, strict=True):
        try:
            arr = np.asarray(g, dtype=np.float32)
        except (TypeError, ValueError):
            raise TrainingRuleBroken(f"{what} holds something that is not numbers.") from None
        if list(arr.shape) != shape:
            raise TrainingRuleBroken(f"{what} has a part of shape {list(arr.shape)} for a parameter of shape {shape}.")
        if not np.isfinite(arr).all():
            raise CheckFailed(f"{what} holds inf or NaN: the loss is not finite at these weights.")
        out.append(arr)
    return out

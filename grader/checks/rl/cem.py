"""The cross-entropy method, trained by the grader with the student's functions.

Three protocols, the three variants of the course's lectures:

* :class:`TabularCEM`: a table of action probabilities on a discrete environment. The grader
  samples the sessions from the student's table itself (with numpy on the environment's
  transition table when it is deterministic, else in lockstep environments), and the student's
  ``select_elites``, ``get_new_policy`` and ``smooth_policy`` make the update, one round trip
  per iteration. The greedy policy of the final table is evaluated.
* :class:`WeightsCEM`: CEM over the weights of a linear policy. The grader samples the
  population from ``N(mu, diag(sigma^2))`` and plays one episode per weight vector; the
  student's ``cem_update`` refits ``mu`` and ``sigma`` to the elites. The policy of ``mu`` is
  evaluated.
* :class:`MlpCEM`: an agent class with ``predict_probs(states)`` and ``partial_fit(states,
  actions)`` (an MLP fitted to the elites by maximum likelihood). The grader samples actions from
  the student's probabilities, keeps the elite sessions, and asks for ``fit_steps`` optimiser
  steps on their pairs; training stops at the first batch whose mean reaches ``target`` and that
  network is evaluated greedily.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from grader.checks.numeric import expect_shape
from grader.checks.rl.attempts import Attempt, score_thresholds
from grader.checks.rl.audit import TrainingRuleBroken, audit_tabular_cem, audit_weights_cem
from grader.checks.rl.calls import StudentSide
from grader.checks.rl.curves import add_curve
from grader.checks.rl.evaluation import EvalResult, evaluate_policy, greedy_from_probs, greedy_from_table
from grader.checks.rl.replay import Diverged, SessionReplay, start_playing, with_play_ahead
from grader.core.outcomes import CheckFailed, CheckTimeout
from grader.core.seeding import derive_seed
from grader.core.step_budget import StepBudget
from grader.core.values import as_array, as_number, describe
from grader.core.wire import Ref
from grader.course.training import MlpCEMDeclaration, TabularCEMDeclaration, WeightsCEMDeclaration
from grader.envs.fast import fast_env_pool, step_all
from grader.envs.lockstep import checked_probabilities, lockstep_sessions, sample_actions
from grader.envs.make import episode_seeds
from grader.envs.tabular import TabularModel

__all__ = ["MlpCEM", "TabularCEM", "WeightsCEM", "linear_actions"]


def _round(values: Sequence[float] | np.ndarray, digits: int = 3) -> list[float]:
    return [round(float(v), digits) for v in values]


def _scored(ctx: Any, seed: int, number: int, ev: EvalResult, thresholds: Sequence[float], what: str,
            training: dict[str, Any], evaluated: Any = None) -> Attempt:
    """Score one run and say in the check's output (shown to the student) what the evaluation returned.

    The output names the attempt, not its seed: seeds are recorded in the result for staff only.
    """
    partial = score_thresholds(ev.mean, thresholds, what=what)
    ctx.log(f"Attempt {number}: {training['env_steps']:,} environment steps of training; evaluation over "
            f"{len(ev.returns)} episodes: mean {ev.mean:.2f} (standard error {ev.sem:.2f}), min {ev.returns.min():g}, "
            f"max {ev.returns.max():g}.\n  returns: " + " ".join(f"{r:g}" for r in ev.returns))
    return Attempt(seed, partial.fraction, partial.message, {"training": training, "evaluation": ev.details()},
                   evaluated=evaluated)


def _distribution_table(value: Any, shape: tuple[int, int], what: str, hint: str = "") -> np.ndarray:
    """A policy table: the right shape, non-negative, every row summing to 1 (within 1e-6)."""
    table = as_array(value, what=what)
    if table.shape != shape:
        raise CheckFailed(f"{what} should have shape {shape}, got shape {table.shape}.")
    if not np.isfinite(table).all():
        raise CheckFailed(f"{what} holds inf or NaN.")
    if (table < -1e-12).any():
        s, a = np.argwhere(table < -1e-12)[0]
        raise CheckFailed(f"{what} holds a negative probability at state {s}, action {a}: {table[s, a]:.6g}.")
    sums = table.sum(axis=1)
    bad = np.flatnonzero(np.abs(sums - 1.0) > 1e-6)
    if bad.size:
        s = int(bad[0])
        raise CheckFailed(f"{what}: every row should be a probability distribution, but row {s} sums to "
                          f"{sums[s]:.6g} ({bad.size} rows do not sum to 1).{hint}")
    return np.clip(table, 0.0, None)


def _in_training(where: str, exc: CheckFailed) -> CheckFailed:
    exc.message = f"{where}: {exc.message}"
    return exc


# --------------------------------------------------------------------- tabular CEM


class TabularCEM(TabularCEMDeclaration):
    """How the grader trains and scores the protocol :class:`~grader.course.training.TabularCEMDeclaration` declares."""

    def _sessions(self, model: TabularModel | None, envs: Any, policy: np.ndarray, seeds: list[int],
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if model is not None:
            return model.rollouts(policy, model.starts(seeds), rng)
        return _env_rollouts(envs, policy, seeds, rng)

    def attempt(self, ctx: Any, side: StudentSide, seed: int, number: int = 1) -> Attempt:
        ctx.student.seed(derive_seed(seed, "student-rng"))  # says nothing of the attempt seed
        deterministic = TabularModel.deterministic(self.env, self.env_kwargs)
        model = TabularModel.of(self.env, tuple(sorted(self.env_kwargs.items()))) if deterministic else None
        envs = None if deterministic else fast_env_pool(self.env, self.n_sessions, self.env_kwargs)
        probe = envs[0] if envs else fast_env_pool(self.env, 1, self.env_kwargs)[0]
        shape = (int(probe.observation_space.n), int(probe.action_space.n))
        max_steps = model.max_steps if model else int(probe.spec.max_episode_steps or 10**4)
        budget = StepBudget(ctx, self.max_env_steps or self.n_iterations * self.n_sessions * max_steps)
        rng = np.random.default_rng(derive_seed(seed, "actions"))
        init = self.functions["initialize_policy"]
        try:
            policy = _distribution_table(ctx.student.call(init, *shape), shape, f"{init}({shape[0]}, {shape[1]})")
        except CheckFailed as exc:
            raise _in_training("Before training", exc) from None
        names = [self.functions[k] for k in ("select_elites", "get_new_policy", "smooth_policy")]
        curve: list[float] = []
        elites: list[int] = []
        for it in range(self.n_iterations):
            ctx.check_time()
            seeds = episode_seeds(derive_seed(seed, "iteration", it), self.n_sessions)
            states, actions, returns, lengths = self._sessions(model, envs, policy, seeds, rng)
            budget.spend(int(lengths.sum()))
            ran = np.arange(states.shape[1])[None, :] < lengths[:, None]  # row-major: sessions stay in order
            where = f"In the grader's CEM training, iteration {it + 1}"
            new_policy, smoothed, n_states, n_actions, elite_states, elite_actions = side.call(
                "cem_iteration", *(Ref(n) for n in names), names, policy, states[ran], actions[ran], lengths, returns,
                self.percentile, self.learning_rate, where=where)
            try:
                if n_states != n_actions:
                    raise CheckFailed(f"{names[0]} returned {n_states} elite states but {n_actions} elite actions")
                new_policy = _distribution_table(new_policy, shape, f"the policy {names[1]} returned",
                                                 " Rows of states no elite visited should stay uniform.")
                smoothed = _distribution_table(smoothed, shape, f"the policy {names[2]} returned")
            except CheckFailed as exc:
                raise _in_training(where, exc) from None
            audit_tabular_cem(policy, states[ran], actions[ran], lengths, returns, self.percentile,
                              self.learning_rate, elite_states, elite_actions, new_policy, smoothed, names, where)
            policy = smoothed
            curve.append(float(returns.mean()))
            elites.append(int(n_states))
        ev = evaluate_policy(greedy_from_table(policy), self.env, ctx.private_seed(seed, "evaluation"),
                             self.eval_episodes, ctx=ctx, env_kwargs=self.env_kwargs,
                             who="the greedy policy of your CEM table")
        training = {"iterations": self.n_iterations, "env_steps": budget.used, "batch_mean_return": _round(curve),
                    "elite_pairs": elites}
        add_curve(ctx, f"cem_{self.env}_attempt{number}.svg", curve,
                  title=f"Tabular CEM on {self.env} (attempt {number}): "
                  f"greedy evaluation {ev.mean:.2f}", xlabel=f"CEM iteration ({self.n_sessions} sessions)",
                  ylabel="mean session reward", thresholds=self.thresholds, caption=f"Mean reward of the "
                  f"{self.n_sessions} sampled sessions per iteration. Dashed lines: the thresholds "
                  f"{list(self.thresholds)} for the greedy policy's mean return over {self.eval_episodes} episodes "
                  f"after training ({ev.mean:.2f}).")
        return _scored(ctx, seed, number, ev, self.thresholds, f"Greedy mean return of your CEM policy after "
                       f"{self.n_iterations} iterations, over {self.eval_episodes} episodes", training, policy)


def _env_rollouts(envs: list[Any], policy: np.ndarray, seeds: list[int], rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sessions of a tabular policy in real (stochastic) environments, in lockstep, sampled in the grader."""
    n = len(seeds)
    obs = np.array([env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)], dtype=np.int64)
    rows: list[list[tuple[int, int]]] = [[] for _ in range(n)]
    returns = np.zeros(n)
    cumulative = np.cumsum(policy, axis=1)
    cumulative[:, -1] = 1.0
    active = np.arange(n)
    while active.size:
        a = (rng.random(active.size)[:, None] < cumulative[obs[active]]).argmax(axis=1)
        still = []
        for i, action in zip(active, a, strict=True):
            rows[i].append((int(obs[i]), int(action)))
            s2, r, terminated, truncated, _ = envs[i].step(int(action))
            returns[i] += float(r)
            obs[i] = int(s2)
            if not (terminated or truncated):
                still.append(i)
        active = np.asarray(still, dtype=np.int64)
    lengths = np.array([len(r) for r in rows], dtype=np.int64)
    width = int(lengths.max()) if n else 0
    states = np.zeros((n, width), dtype=np.int64)
    actions = np.zeros((n, width), dtype=np.int64)
    for k, row in enumerate(rows):
        if row:
            states[k, :len(row)], actions[k, :len(row)] = zip(*row, strict=True)
    return states, actions, returns, lengths


# --------------------------------------------------------------------- CEM over the weights of a linear policy


def linear_actions(weights: np.ndarray, observations: np.ndarray) -> np.ndarray:
    """Actions of linear policies: row ``i`` of ``weights`` acts on row ``i`` of ``observations``.

    Two actions: ``1 if w[:-1] . s + w[-1] > 0 else 0``.
    """
    weights = np.atleast_2d(weights)
    scores = np.einsum("nd,nd->n", observations, weights[:, :-1]) + weights[:, -1]
    return (scores > 0).astype(np.int64)


class WeightsCEM(WeightsCEMDeclaration):
    """How the grader trains and scores the protocol :class:`~grader.course.training.WeightsCEMDeclaration` declares."""

    def attempt(self, ctx: Any, side: StudentSide, seed: int, number: int = 1) -> Attempt:
        ctx.student.seed(derive_seed(seed, "student-rng"))  # says nothing of the attempt seed
        envs = fast_env_pool(self.env, self.population, self.env_kwargs)
        dim = int(envs[0].observation_space.shape[0]) + 1
        step_limit = int(envs[0].spec.max_episode_steps or 10**4)
        rng = np.random.default_rng(derive_seed(seed, "population"))
        budget = StepBudget(ctx, self.max_env_steps or self.max_iterations * self.population * step_limit)
        mu, sigma = np.zeros(dim), np.full(dim, self.initial_std)
        curve: list[float] = []
        reached = None
        for it in range(self.max_iterations):
            weights = mu + sigma * rng.standard_normal((self.population, dim))
            returns = _linear_rollouts(ctx, envs, episode_seeds(derive_seed(seed, "iteration", it), self.population),
                                       weights, budget)
            curve.append(float(returns.mean()))
            what = (f"{self.function}(population ({self.population} x {dim}), returns, {self.elite_frac}) at "
                    f"iteration {it + 1}")
            try:
                out = ctx.student.call(self.function, weights, returns, self.elite_frac)
                if not isinstance(out, (tuple, list)) or len(out) != 2:
                    raise CheckFailed(f"{what} should return a pair (mu, sigma), got {describe(out)}.")
                new_mu = expect_shape(out[0], (dim,), what=f"mu returned by {what}")
                new_sigma = expect_shape(out[1], (dim,), what=f"sigma returned by {what}")
            except CheckFailed as exc:
                raise _in_training("In the grader's CEM training", exc) from None
            if not (np.isfinite(new_mu).all() and np.isfinite(new_sigma).all()) or (new_sigma < 0).any():
                raise CheckFailed(f"{what} returned mu = {describe(new_mu)}, sigma = {describe(new_sigma)}: both must "
                                  "be finite and sigma non-negative.")
            audit_weights_cem(weights, returns, self.elite_frac, new_mu, new_sigma, self.function,
                              f"In the grader's CEM training, iteration {it + 1}")
            mu, sigma = new_mu, new_sigma
            if returns.mean() >= self.target:
                reached = it + 1
                break
        final_mu = mu.copy()
        ev = evaluate_policy(lambda o: linear_actions(np.repeat(final_mu[None], len(o), 0), o), self.env,
                             ctx.private_seed(seed, "evaluation"), self.eval_episodes, ctx=ctx,
                             env_kwargs=self.env_kwargs,
                             who="the linear policy of mu")
        stop = f"reached the target {self.target:g} at iteration {reached}" if reached else \
            f"did not reach the target {self.target:g} in {self.max_iterations} iterations"
        training = {"iterations": len(curve), "reached_target_at": reached, "env_steps": budget.used,
                    "population_mean_return": _round(curve), "final_mu": _round(final_mu, 5),
                    "final_sigma": _round(sigma, 5)}
        add_curve(ctx, f"weights_cem_attempt{number}.svg", curve, title=f"CEM over linear-policy weights on {self.env} "
                  f"(attempt {number}): evaluation of mu {ev.mean:.1f}", xlabel=f"CEM iteration (population "
                  f"{self.population})", ylabel="mean population return", thresholds=self.thresholds, marker=reached,
                  caption=f"Mean return of the {self.population} sampled weight vectors per iteration; training "
                  f"{stop}. Dashed lines: the thresholds {list(self.thresholds)} for the mean return of the policy "
                  f"with weights mu over {self.eval_episodes} episodes ({ev.mean:.1f}).")
        return _scored(ctx, seed, number, ev, self.thresholds, f"Mean return of the linear policy with your final mu "
                       f"(training {stop}), over {self.eval_episodes} episodes", training, final_mu)


def _linear_rollouts(ctx: Any, envs: list[Any], seeds: Sequence[int], weights: np.ndarray,
                     budget: StepBudget) -> np.ndarray:
    """One episode per weight vector, all in lockstep (the policies are computed in the grader)."""
    obs = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)]).astype(np.float64)
    returns = np.zeros(len(envs))
    active = np.arange(len(envs))
    while active.size:
        chosen = linear_actions(weights[active], obs[active])
        budget.spend(int(active.size))
        still = []
        for i, (obs[i], reward, terminated, truncated) in zip(active, step_all(envs, active, chosen), strict=True):
            returns[i] += float(reward)
            if not (terminated or truncated):
                still.append(i)
        active = np.asarray(still, dtype=np.int64)
    return returns


# --------------------------------------------------------------------- CEM with an MLP fitted to the elites


class MlpCEM(MlpCEMDeclaration):
    """How the grader trains and scores the protocol :class:`~grader.course.training.MlpCEMDeclaration` declares."""

    def attempt(self, ctx: Any, side: StudentSide, seed: int, number: int = 1) -> Attempt:
        return with_play_ahead(ctx, seed, self.play_ahead,
                               lambda ahead: self._attempt(ctx, side, seed, number, ahead=ahead))

    def _attempt(self, ctx: Any, side: StudentSide, seed: int, number: int, *, ahead: bool) -> Attempt:
        ctx.student.seed(derive_seed(seed, "student-rng"))  # says nothing of the attempt seed
        envs = fast_env_pool(self.env, self.n_sessions, self.env_kwargs)
        obs_dim, n_actions = int(envs[0].observation_space.shape[0]), int(envs[0].action_space.n)
        step_limit = int(envs[0].spec.max_episode_steps or 10**4)
        rng = np.random.default_rng(derive_seed(seed, "actions"))
        budget = StepBudget(ctx, self.max_env_steps or self.max_iterations * self.n_sessions * step_limit)
        args = ", ".join([str(obs_dim), str(n_actions), *(f"{k}={v!r}" for k, v in self.agent_kwargs.items())])
        try:
            agent = ctx.student.new(self.agent, obs_dim, n_actions, **self.agent_kwargs)
        except CheckFailed as exc:
            raise _in_training(f"Creating {self.agent}({args})", exc) from None
        ahead = ahead and start_playing(side, self.env, self.env_kwargs, self.n_sessions, derive_seed(seed, "actions"),
                                        where=f"Creating {self.agent}({args})")
        held = HeldMLP(self, obs_dim, n_actions, side.call("mlp_weights", agent.ref,
                                                          where=f"Creating {self.agent}({args})"))
        committed: list[tuple[np.ndarray, np.ndarray]] = []

        def sample(batch: np.ndarray, probs: Any) -> np.ndarray:
            checked = checked_probabilities(probs, len(batch), n_actions, self.predict)
            committed.append((batch, checked))
            return sample_actions(checked, rng)

        def sessions(seeds: list[int]) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
            if not ahead:
                return lockstep_sessions(ctx, envs, seeds, lambda batch: sample(batch, side.call(
                    "probs_of", agent.ref, self.predict, batch, where=where)), budget)
            played = side.call("cem_play", agent.ref, self.predict, n_actions, seeds, where=where)
            replay = SessionReplay(played, where, f"the sessions of iteration {len(curve) + 1}")
            replayed = lockstep_sessions(ctx, envs, seeds, lambda batch: sample(batch, replay.answer(batch)), budget)
            replay.finished()
            return replayed

        curve: list[float] = []
        losses: list[float] = []
        reached = None
        where = "In the grader's CEM training, iteration 1"
        try:
            for it in range(self.max_iterations):
                where = f"In the grader's CEM training, iteration {it + 1}"
                try:
                    committed.clear()
                    states, actions, returns = sessions(
                        episode_seeds(derive_seed(seed, "iteration", it), self.n_sessions))
                    held.audit_probabilities(committed, where)
                    curve.append(float(returns.mean()))
                    if returns.mean() >= self.target:
                        reached = it + 1
                        break
                    elite = returns >= np.percentile(returns, self.percentile)
                    elite_states = np.concatenate([states[i] for i in np.flatnonzero(elite)])
                    elite_actions = np.concatenate([actions[i] for i in np.flatnonzero(elite)])
                    out = side.call("fit_steps", agent.ref, self.fit, elite_states, elite_actions, self.fit_steps,
                                    where=where)
                    losses.append(round(as_number(out["losses"][-1], what=f"the loss {self.fit} returned"), 5))
                    held.audit_fit(elite_states, elite_actions, out["weights"], where)
                except CheckFailed as exc:
                    if not exc.message.startswith("In the grader"):
                        exc = _in_training(where, exc)
                    raise exc from None
        except CheckTimeout as exc:
            ctx.details["training_when_stopped"] = {"batch_mean_return": _round(curve)}
            raise CheckTimeout(f"{exc}. Look for slow code in {self.predict} or {self.fit}.") from None
        except Diverged:
            agent.release()
            raise
        ev = evaluate_policy(greedy_from_probs(held.probs, who=f"the greedy policy argmax {self.predict}(s)"),
                             self.env, ctx.private_seed(seed, "evaluation"), self.eval_episodes, ctx=ctx,
                             env_kwargs=self.env_kwargs, who=f"the greedy policy argmax {self.predict}(s)")
        stop = f"reached the target {self.target:g} at iteration {reached}" if reached else \
            f"did not reach the target {self.target:g} in {self.max_iterations} iterations"
        training = {"iterations": len(curve), "reached_target_at": reached, "env_steps": budget.used,
                    "batch_mean_return": _round(curve), "last_loss": losses, "audit": held.details()}
        add_curve(ctx, f"mlp_cem_attempt{number}.svg", curve,
                  title=f"Approximate CEM on {self.env} (attempt {number}): greedy "
                  f"evaluation {ev.mean:.1f}", xlabel=f"CEM iteration ({self.n_sessions} sessions)",
                  ylabel="mean session return", thresholds=self.thresholds, marker=reached, caption=f"Mean return of "
                  f"the {self.n_sessions} sampled sessions per iteration; training {stop}. Dashed lines: the "
                  f"thresholds {list(self.thresholds)} for the greedy policy's mean return over {self.eval_episodes} "
                  f"episodes ({ev.mean:.1f}).")
        agent.release()
        return _scored(ctx, seed, number, ev, self.thresholds,
                       f"Greedy mean return of your {self.agent} (training {stop}), "
                       f"over {self.eval_episodes} episodes", training, held.weights())


class HeldMLP:
    """The grader's copy of an ``mlp_cem`` agent's network: the declared MLP, with the weights the agent reports.

    Every iteration's probabilities (``predict_probs``) must be the softmax of this network on the
    iteration's states (to 1e-4); every fit must be the declared one: the grader takes the same
    ``fit_steps`` Adam steps on the elites' mean cross-entropy from the same weights, with its own
    optimiser state, and the weights the agent reports after its ``partial_fit`` calls must land where
    the grader's did (within 5% of the step's size: float rounding and the order of sums differ; a
    different optimiser, loss or a hand-written controller do not). The grader then keeps the
    reported weights, and evaluates this network, not the agent.
    """

    def __init__(self, protocol: MlpCEM, obs_dim: int, n_actions: int, weights: Any) -> None:
        import torch  # noqa: PLC0415 - as in grader.checks.rl.networks: only this protocol needs torch

        self.torch, self.protocol = torch, protocol
        sizes = [obs_dim, *protocol.agent_kwargs["hidden_sizes"], n_actions]
        activation = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[protocol.activation]
        layers: list[Any] = []
        for k, (a, b) in enumerate(itertools.pairwise(sizes)):
            layers.append(torch.nn.Linear(a, b))
            if k < len(sizes) - 2:
                layers.append(activation())
        self.net = torch.nn.Sequential(*layers)
        self.fits = self.steps_checked = 0
        self._load(weights, f"Creating {protocol.agent}")
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=float(protocol.agent_kwargs["learning_rate"]))

    def _load(self, weights: Any, where: str) -> None:
        torch = self.torch
        shapes = [list(p.shape) for p in self.net.parameters()]
        try:
            arrays = [np.asarray(w, dtype=np.float32) for w in weights]
        except (TypeError, ValueError):
            raise TrainingRuleBroken(f"{where}: the agent's weights are not numbers.") from None
        if [list(a.shape) for a in arrays] != shapes:
            raise CheckFailed(
                f"{where}: the grader evaluates the declared network ({self._declared()}), whose parameters have "
                f"shapes {shapes}; your {self.protocol.agent}'s parameters have shapes "
                f"{[list(a.shape) for a in arrays]}. Build the layers in order, as the question says.")
        if not all(np.isfinite(a).all() for a in arrays):
            raise CheckFailed(f"{where}: the agent's weights hold inf or NaN.")
        with torch.no_grad():
            for p, a in zip(self.net.parameters(), arrays, strict=True):
                p.copy_(torch.as_tensor(a))

    def _declared(self) -> str:
        sizes = self.protocol.agent_kwargs["hidden_sizes"]
        return f"Linear layers of widths {list(sizes)} with {self.protocol.activation} between them, then the logits"

    def probs(self, states: np.ndarray) -> np.ndarray:
        """The network's action probabilities (what the grader samples from and evaluates)."""
        torch = self.torch
        with torch.no_grad():
            logits = self.net(torch.as_tensor(np.asarray(states, dtype=np.float32)))
            return torch.softmax(logits, dim=-1).double().numpy()

    def audit_probabilities(self, committed: list[tuple[np.ndarray, np.ndarray]], where: str) -> None:
        """An iteration's probabilities against the network, in one forward pass."""
        if not committed:
            return
        states = np.concatenate([b for b, _ in committed])
        got = np.concatenate([p for _, p in committed])
        want = self.probs(states)
        bad = np.flatnonzero(~np.all(np.abs(got - want) <= 1e-4, axis=1))
        self.steps_checked += len(states)
        if bad.size:
            k = int(bad[0])
            raise TrainingRuleBroken(
                f"{where}: {self.protocol.predict} gave {np.round(got[k], 6).tolist()} for the state "
                f"{np.round(states[k], 4).tolist()}, but the declared network with your agent's weights gives "
                f"{np.round(want[k], 6).tolist()} ({bad.size} of {len(states)} states differ): the probabilities "
                f"must be the softmax of the network ({self._declared()}).")

    def audit_fit(self, elite_states: np.ndarray, elite_actions: np.ndarray, reported: Any, where: str) -> None:
        """The grader's own ``fit_steps`` Adam steps, compared with where the agent's ``partial_fit`` went."""
        torch = self.torch
        before = [p.detach().clone() for p in self.net.parameters()]
        x = torch.as_tensor(np.asarray(elite_states, dtype=np.float32))
        y = torch.as_tensor(np.asarray(elite_actions, dtype=np.int64))
        for _ in range(self.protocol.fit_steps):
            self.optimizer.zero_grad()
            torch.nn.functional.cross_entropy(self.net(x), y).backward()
            self.optimizer.step()
        expected = [p.detach().clone() for p in self.net.parameters()]
        self._load(reported, where)
        got = list(self.net.parameters())
        step = math.sqrt(sum(float(((e - b) ** 2).sum()) for e, b in zip(expected, before, strict=True)))
        off = math.sqrt(sum(float(((g.detach() - e) ** 2).sum()) for g, e in zip(got, expected, strict=True)))
        self.fits += 1
        if off > 0.05 * step + 1e-6:
            raise TrainingRuleBroken(
                f"{where}: after {self.protocol.fit_steps} calls of {self.protocol.fit}, your {self.protocol.agent}'s "
                f"weights are {off:.3g} away from where {self.protocol.fit_steps} Adam steps "
                f"(learning rate {self.protocol.agent_kwargs['learning_rate']:g}) on the elites' mean cross-entropy "
                f"take the same network (a step of {step:.3g}): {self.protocol.fit} must take exactly that step.")

    def weights(self) -> list[np.ndarray]:
        return [p.detach().double().numpy() for p in self.net.parameters()]

    def details(self) -> dict[str, Any]:
        return {"probabilities_checked": self.steps_checked, "fits_checked": self.fits}

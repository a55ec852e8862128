"""Environments for the grader's training and evaluation loops, stepped without their per-step overhead.

A gymnasium environment made by :func:`grader.envs.make.make_env` is wrapped in
``TimeLimit(OrderEnforcing(PassiveEnvChecker(env)))``; a toy-text one also
computes an action mask and samples its one possible outcome at every step.
The grader's loops step millions of times, so :func:`fast_env_pool` gives
environments that behave exactly the same for them, for less:

* for a deterministic toy-text environment (Taxi, CliffWalking, FrozenLake
  without slipping) the step is a lookup in its transition table
  (:class:`~grader.envs.tabular.TabularModel`), and a reset with a seed
  draws the start state as gymnasium does, from a generator seeded with it
  (it depends on nothing but the seed), without the environment and its wrappers;
* any other environment is stepped unwrapped, its step limit counted here.

The same seeds give the same episodes as :func:`~grader.checks.rl.evaluation.env_pool`'s
environments (``tests/checks/test_rl.py`` compares them step by step). Only
``reset(seed=...)`` is allowed: an unseeded reset would continue a stream
shared by the pool.

:func:`step_all` steps the running episodes of a lockstep loop together: a CartPole
pool as one numpy computation over all of them, gymnasium's own arithmetic in the
same order, element by element (the same float64 operations give the same bits:
``tests/checks/test_rl.py`` checks every step of thousands of episodes), a tenth of the
time of stepping them one by one.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from grader.core.seeding import derive_seed
from grader.envs.make import make_env
from grader.envs.tabular import TabularModel

__all__ = ["CartPoleBatch", "FastEnv", "fast_env_pool", "new_env_pool", "per_episode", "step_all"]


class FastEnv:
    """One environment of a :func:`fast_env_pool` (``reset(seed=)`` and ``step`` only)."""

    def __init__(self, env: Any, model: TabularModel | None) -> None:
        self.env = env
        self.model = model
        self._raw = env.unwrapped
        self._limit = env.spec.max_episode_steps if env.spec is not None else None
        self._t = 0
        self._s = 0
        self.spec = env.spec
        self.action_space = env.action_space
        self.observation_space = env.observation_space
        self._start_cdf = _start_state_cdf(self._raw) if model is not None else None
        self.steps_together = model is None and _steps_together(self._raw)
        """Set once here, read by :func:`step_all` at every step: a pool holds one kind of environment."""
        space = self._raw.action_space
        if model is None and isinstance(getattr(space, "n", None), (int, np.integer)) and hasattr(space, "start"):
            # The environment asserts its action is valid at every step with gymnasium's general-purpose
            # Discrete.contains (numpy scalars: a fifth of a CartPole step). The grader's own loops validate
            # every action first (grader.envs.make.validate_actions), so this pool's own copy of the space answers
            # with a plain comparison.
            low, high = int(space.start), int(space.start) + int(space.n)
            space.contains = lambda x, low=low, high=high: (
                (type(x) is int or isinstance(x, np.integer)) and low <= x < high)

    def reset(self, *, seed: int) -> tuple[Any, dict[str, Any]]:
        if seed is None:
            raise ValueError("a fast environment resets with a seed only")
        self._t = 0
        start = self._start_cdf
        if start is not None and type(seed) is int and seed >= 0:
            # The toy-text reset itself: gymnasium seeds a fresh generator (seeding.np_random) and draws the
            # start state from its distribution (toy_text.utils.categorical_sample), once per episode.
            rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))
            self._s = int(np.argmax(start > rng.random()))
            info: dict[str, Any] = {"prob": 1.0, "action_mask": self._raw.action_mask(self._s)} \
                if hasattr(self._raw, "action_mask") else {"prob": 1}
            return self._s, info
        obs, info = self.env.reset(seed=seed)
        if self.model is not None:
            self._s = int(obs)
        return obs, info

    def step(self, action: int) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        self._t += 1
        if self.model is not None:
            s, a = self._s, int(action)
            self._s = int(self.model.next_state[s, a])
            obs, reward, terminated, truncated = self._s, float(self.model.reward[s, a]), \
                bool(self.model.terminal[s, a]), False
        else:
            obs, reward, terminated, truncated, _ = self._raw.step(action)
        if self._limit is not None and self._t >= self._limit:
            truncated = True
        return obs, reward, terminated, truncated, {}

    def close(self) -> None:
        pass


def _start_state_cdf(raw: Any) -> np.ndarray | None:
    """The cumulative start-state distribution of a toy-text environment whose seeded reset only draws the
    start state from it (Taxi without a fickle passenger, CliffWalking, FrozenLake); ``None`` otherwise."""
    from gymnasium.envs.toy_text.cliffwalking import CliffWalkingEnv  # noqa: PLC0415 - gymnasium's env modules load when a pool is made
    from gymnasium.envs.toy_text.frozen_lake import FrozenLakeEnv  # noqa: PLC0415 - as above
    from gymnasium.envs.toy_text.taxi import TaxiEnv  # noqa: PLC0415 - as above

    if type(raw) not in (TaxiEnv, CliffWalkingEnv, FrozenLakeEnv) or getattr(raw, "fickle_passenger", False):
        return None
    if getattr(raw, "render_mode", None) is not None:
        return None
    return np.cumsum(np.asarray(raw.initial_state_distrib))


Step = tuple[Any, float, bool, bool]
"""What :func:`step_all` gives for one environment: observation, reward, terminated, truncated."""


def step_all(envs: list[Any], active: Sequence[int] | np.ndarray, actions: Sequence[int] | np.ndarray) -> list[Step]:
    """Step ``envs[i]`` with ``actions[j]`` for the ``j``-th ``i`` of ``active``, as ``env.step`` would.

    Valid actions are the caller's to check first (grader.envs.make.validate_actions); an action a CartPole
    does not have, or an episode stepped past its end, goes through the environment's own ``step``.
    """
    if len(active) > 1 and getattr(envs[0], "steps_together", False):  # a pool holds one kind of environment
        stepped = _cartpole_step(envs, active, actions)
        if stepped is not None:
            return stepped
    out = []
    for i, a in zip(active, actions, strict=True):
        obs, reward, terminated, truncated, _ = envs[i].step(int(a))
        out.append((obs, reward, terminated, truncated))
    return out


def _steps_together(raw: Any) -> bool:
    """Whether :func:`step_all` may step this environment with the others, as one CartPole computation."""
    from gymnasium.envs.classic_control.cartpole import CartPoleEnv  # noqa: PLC0415 - as above

    return (type(raw) is CartPoleEnv and raw.kinematics_integrator == "euler" and not raw._sutton_barto_reward
            and raw.render_mode is None)


def _cartpole_physics(c: Any, state: np.ndarray, chosen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One step of CartPoles in ``state`` (rows of x, x_dot, theta, theta_dot) under actions ``chosen`` (0 or 1)
    with the constants of environment ``c``: the new states and which episodes terminated."""
    x, x_dot, theta, theta_dot = state[:, 0], state[:, 1], state[:, 2], state[:, 3]
    # gymnasium.envs.classic_control.cartpole.CartPoleEnv.step, the same operations in the same order.
    force = np.where(chosen == 1, c.force_mag, -c.force_mag)
    costheta = np.cos(theta)
    sintheta = np.sin(theta)
    temp = (force + c.polemass_length * np.square(theta_dot) * sintheta) / c.total_mass
    thetaacc = (c.gravity * sintheta - costheta * temp) / (
        c.length * (4.0 / 3.0 - c.masspole * np.square(costheta) / c.total_mass))
    xacc = temp - c.polemass_length * thetaacc * costheta / c.total_mass
    x = x + c.tau * x_dot
    x_dot = x_dot + c.tau * xacc
    theta = theta + c.tau * theta_dot
    theta_dot = theta_dot + c.tau * thetaacc
    terminated = ((x < -c.x_threshold) | (x > c.x_threshold) | (theta < -c.theta_threshold_radians)
                  | (theta > c.theta_threshold_radians))
    return np.stack((x, x_dot, theta, theta_dot), axis=1), terminated


def _cartpole_step(envs: list[FastEnv], active: Sequence[int] | np.ndarray, actions: Sequence[int] | np.ndarray
                   ) -> list[Step] | None:
    """CartPoleEnv.step for many environments at once (``None``: leave it to each environment)."""
    chosen = np.asarray(actions)
    if chosen.dtype.kind not in "iub" or ((chosen != 0) & (chosen != 1)).any():
        return None
    raws = [envs[i]._raw for i in active]
    if any(r.state is None or r.steps_beyond_terminated is not None for r in raws):
        return None
    new, ended = _cartpole_physics(raws[0], np.array([r.state for r in raws], dtype=np.float64), chosen)
    terminated = ended.tolist()
    obs = new.astype(np.float32)
    out: list[Step] = []
    for j, i in enumerate(active):
        env, raw = envs[i], raws[j]
        raw.state = new[j]
        if terminated[j]:
            raw.steps_beyond_terminated = 0
        env._t += 1
        out.append((obs[j], 1.0, terminated[j], env._limit is not None and env._t >= env._limit))
    return out


class CartPoleBatch:
    """The CartPole episodes of a pool, just reset, stepped as one array until :meth:`sync`.

    :func:`step_all` gathers every environment's state and writes each back at every step; a lockstep loop
    that only ever steps the running episodes of one batch keeps them here instead: the state of all
    of them in one array, the same arithmetic as ``CartPoleEnv.step`` (so the same bits). :meth:`sync`
    writes the states, step counts and ends back into the environments.
    """

    def __init__(self, envs: Sequence[FastEnv]) -> None:
        raws = [env._raw for env in envs]
        if not envs or not all(env.steps_together for env in envs) or \
                any(r.state is None or r.steps_beyond_terminated is not None for r in raws):
            raise ValueError("a CartPoleBatch needs CartPole environments of a fast pool, each just reset")
        self.envs = list(envs)
        self._c = raws[0]
        self.state = np.array([r.state for r in raws], dtype=np.float64)
        self.t = np.array([env._t for env in envs], dtype=np.int64)
        self.ended = np.zeros(len(envs), dtype=bool)
        self.limit = envs[0]._limit

    @staticmethod
    def fits(envs: Sequence[Any]) -> bool:
        """Whether ``envs`` (a fast pool) can be stepped as a :class:`CartPoleBatch` once reset."""
        return len(envs) > 1 and all(getattr(env, "steps_together", False) for env in envs)

    def step(self, rows: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step the episodes ``rows`` (running ones) with ``actions`` (0 or 1 each): float32 observations,
        terminated and truncated flags; every reward is 1.0, as CartPole's is up to and at its end."""
        chosen = np.asarray(actions)
        if chosen.shape != rows.shape or chosen.dtype.kind not in "iub" or ((chosen != 0) & (chosen != 1)).any():
            raise ValueError(f"CartPole actions are 0 or 1, one per running episode; got {chosen!r}")
        if self.ended[rows].any():
            raise ValueError("an episode of a CartPoleBatch was stepped past its end")
        new, terminated = _cartpole_physics(self._c, self.state[rows], chosen)
        self.state[rows] = new
        self.t[rows] += 1
        self.ended[rows] = terminated
        truncated = self.t[rows] >= self.limit if self.limit is not None else np.zeros(len(rows), dtype=bool)
        return new.astype(np.float32), terminated, truncated

    def play(self, first: Sequence[Any], choose: Callable[[np.ndarray], Any], *, record: bool = True,
             max_steps: int | None = None) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
        """Play every episode to its end from its first observation, then :meth:`sync`.

        ``choose(observations)`` gets the float32 observations of the running episodes and gives one action
        each (the caller validates them, spends its budget, looks at its clock). Returns each episode's
        length (its return too: CartPole pays 1.0 a step, its last included) and, with ``record``, each
        episode's observations and actions in the order they were played (empty lists without).
        ``max_steps`` ends an episode after that many steps besides its own ends.
        """
        n = len(self.envs)
        obs = np.stack([np.asarray(o) for o in first]).astype(np.float32)
        lengths = np.zeros(n, dtype=np.int64)
        running = np.arange(n)
        steps: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (episodes, their observations, actions)
        try:
            while running.size:
                batch = obs[running]
                chosen = np.asarray(choose(batch))
                obs[running], terminated, truncated = self.step(running, chosen)
                if record:
                    steps.append((running, batch, chosen))
                lengths[running] += 1
                ended = terminated | truncated
                if max_steps is not None:
                    ended |= lengths[running] >= max_steps
                running = running[~ended]
        finally:
            self.sync()
        if not record:
            return lengths, [], []
        episodes = [r for r, _, _ in steps]
        return (lengths, per_episode(episodes, [b for _, b, _ in steps], n),
                per_episode(episodes, [c for _, _, c in steps], n))

    def sync(self) -> None:
        """Write every episode's state, step count and end back into its environment."""
        for i, env in enumerate(self.envs):
            env._raw.state = self.state[i].copy()
            env._raw.steps_beyond_terminated = 0 if self.ended[i] else None
            env._t = int(self.t[i])


def per_episode(episodes: Sequence[np.ndarray], values: Sequence[np.ndarray], n: int) -> list[np.ndarray]:
    """Regroup what a lockstep loop logged step by step (``values[k][j]`` belongs to episode
    ``episodes[k][j]``) into one array per episode ``0..n-1``, each in the order its steps were played."""
    episode = np.concatenate(episodes)
    order = np.argsort(episode, kind="stable")
    return np.split(np.concatenate(values)[order], np.cumsum(np.bincount(episode, minlength=n))[:-1])


def fast_env_pool(env_id: str, n: int, env_kwargs: dict[str, Any] | None = None) -> list[FastEnv]:
    """``n`` environments for the grader's loops, made once per thread (see the module docstring)."""
    key = tuple(sorted((env_kwargs or {}).items()))
    return _pool(env_id, n, key, threading.get_ident())


def new_env_pool(env_id: str, n: int, env_kwargs: dict[str, Any] | None = None) -> list[FastEnv]:
    """``n`` environments of a pool of their own, shared with nothing (the student side's copy of a training's)."""
    return _make_pool(env_id, n, tuple(sorted((env_kwargs or {}).items())))


@functools.cache
def _pool(env_id: str, n: int, kwargs: tuple[tuple[str, Any], ...], thread: int) -> list[FastEnv]:
    return _make_pool(env_id, n, kwargs)


def _make_pool(env_id: str, n: int, kwargs: tuple[tuple[str, Any], ...]) -> list[FastEnv]:
    if TabularModel.deterministic(env_id, dict(kwargs)):
        model = TabularModel.of(env_id, kwargs)
        shared = make_env(env_id, derive_seed(0, env_id, "fast-pool"), **dict(kwargs))
        return [FastEnv(shared, model) for _ in range(n)]
    return [FastEnv(make_env(env_id, derive_seed(0, env_id, "fast-pool", i), **dict(kwargs)), None)
            for i in range(n)]

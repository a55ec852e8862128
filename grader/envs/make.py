"""Seeded gymnasium environments for the grader's side of the boundary.

Environments used for evaluation and grader-run training live here, in the
grader process, never in the sandbox. Every environment is made by
:func:`make_env` with a seed derived by :mod:`grader.core.seeding`, so a regrade
replays the same episodes.
"""

from __future__ import annotations

import difflib
import functools
import threading
from typing import Any

import gymnasium as gym
import numpy as np

from grader.core.errors import ConfigError
from grader.core.outcomes import CheckFailed
from grader.core.seeding import derive_seed

# Environments without a step limit of their own get one: an agent that never
# reaches the goal must still end its episode.
DEFAULT_STEP_LIMITS = {"CliffWalking-v1": 200}


def resolve_env_id(env_id: str) -> str:
    """Return ``env_id`` if gymnasium knows it, else raise a helpful :class:`ConfigError`.

    >>> resolve_env_id("CartPole-v1")
    'CartPole-v1'
    """
    registry = gym.envs.registry
    if env_id in registry:
        return env_id
    name, _, _version = env_id.rpartition("-v")
    newer = sorted((k for k in registry if k.rpartition("-v")[0] == name), key=lambda k: k.rpartition("-v")[2])
    if newer:
        raise ConfigError(f"environment {env_id!r} does not exist in gymnasium {gym.__version__}; "
                          f"did you mean {newer[-1]!r}?")
    close = difflib.get_close_matches(env_id, list(registry), n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise ConfigError(f"environment {env_id!r} does not exist in gymnasium {gym.__version__}{hint}")


def make_env(env_id: str, seed: int, **kwargs: Any) -> gym.Env:
    """Create an environment, seed its action space, and give it a step limit if it has none.

    The observation stream is seeded by the first ``reset(seed=...)``; use
    :func:`episode_seeds` for the per-episode seeds.
    """
    env_id = resolve_env_id(env_id)
    spec = gym.spec(env_id)
    if spec.max_episode_steps is None and "max_episode_steps" not in kwargs and env_id in DEFAULT_STEP_LIMITS:
        kwargs["max_episode_steps"] = DEFAULT_STEP_LIMITS[env_id]
    env = gym.make(env_id, **kwargs)
    env.action_space.seed(derive_seed(seed, "action_space"))
    return env


def episode_seeds(seed: int, n: int, stream: str = "episode") -> list[int]:
    """Seeds of ``n`` episodes, derived from a check's seed."""
    return [derive_seed(seed, stream, i) for i in range(n)]


def validate_actions(actions: Any, space: gym.spaces.Space[Any], n: int, *, who: str) -> np.ndarray:
    """Turn what a student policy returned into ``n`` valid actions, or raise CheckFailed."""
    try:
        arr = np.asarray(actions)
    except (TypeError, ValueError):
        raise CheckFailed(f"{who} should return actions as numbers, got {type(actions).__name__}") from None
    if isinstance(space, gym.spaces.Discrete):
        if arr.shape != (n,) or arr.dtype.kind not in "iub":
            if arr.shape == (n,) and arr.dtype.kind == "f" and np.all(arr == np.round(arr)):
                arr = arr.astype(np.int64)
            else:
                raise CheckFailed(f"{who} should return {n} integer actions (shape ({n},)), "
                                  f"got dtype {arr.dtype} and shape {arr.shape}")
        arr = arr.astype(np.int64)
        bad = (arr < space.start) | (arr >= space.start + space.n)
        if bad.any():
            raise CheckFailed(f"{who} returned action {int(arr[bad][0])}, outside the action space "
                              f"{space.start}..{space.start + space.n - 1}")
        return arr
    raise CheckFailed(f"action space {space} is not supported by the grader's evaluation")


def env_pool(env_id: str, n: int, env_kwargs: dict[str, Any] | None = None) -> list[Any]:
    """``n`` grader-side environments (:func:`grader.envs.make.make_env`), made once per thread and reused.

    Every episode starts with ``reset(seed=...)``, which forgets everything before it, so reuse cannot
    change a result; it saves time (a Taxi env builds its transition table, 15 to 30 ms). Per thread:
    a Dask worker grades several submissions at once.
    """
    key = tuple(sorted((env_kwargs or {}).items()))
    return _pool(env_id, n, key, threading.get_ident())


@functools.cache
def _pool(env_id: str, n: int, kwargs: tuple[tuple[str, Any], ...], thread: int) -> list[Any]:
    return [make_env(env_id, derive_seed(0, env_id, "pool", i), **dict(kwargs)) for i in range(n)]

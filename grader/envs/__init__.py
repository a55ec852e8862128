"""Seeded environments, as both sides of the boundary step them.

Owns: making a seeded gymnasium environment with a helpful error for an old id (:mod:`~grader.envs.make`),
stepping many at once without per-step overhead (:mod:`~grader.envs.fast`, :mod:`~grader.envs.tabular`),
and the lockstep bookkeeping of episodes that the grader's trainings and the student side's played-ahead
copy follow step for step (:mod:`~grader.envs.streams`, :mod:`~grader.envs.lockstep`). One copy of this
logic on both sides is what makes a replay comparable.

May import: :mod:`grader.core`, numpy, gymnasium.
"""

from grader.envs.make import episode_seeds, make_env, resolve_env_id, validate_actions

__all__ = ["episode_seeds", "make_env", "resolve_env_id", "validate_actions"]

"""The one place where seeds are derived.

Every random stream used while grading (Python's ``random``, numpy, torch,
gymnasium resets and action spaces, check inputs) gets its seed from
:func:`derive_seed`, a hash of the assignment's base seed and a path of names
such as ``(assignment, check, student)``. The same names always give the same
seed, on any machine, in any order of grading; every seed used is recorded in
the result.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

SEED_BITS = 31  # fits numpy's legacy seeding, torch.manual_seed and gymnasium
RESERVED_NAMES = frozenset({"base", "notebook", "parameters", "PYTHONHASHSEED"})
"""Keys of :meth:`SeedPlan.as_dict` that are not check names: a check may not be called so."""


def derive_seed(base: int, *names: object) -> int:
    """Derive a reproducible seed in ``[0, 2**31)`` from a base seed and names.

    >>> derive_seed(7, "a1_math", "q1", "alice") == derive_seed(7, "a1_math", "q1", "alice")
    True
    >>> derive_seed(7, "a1_math", "q1", "alice") != derive_seed(7, "a1_math", "q1", "bob")
    True
    """
    text = "\x1f".join([str(int(base)), *(str(n) for n in names)])
    digest = hashlib.sha256(text.encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "little") % (2**SEED_BITS)


def private_seed(secret: str, *names: object) -> int:
    """A seed in ``[0, 2**31)`` that only whoever holds ``secret`` can compute (evaluation episodes).

    >>> private_seed("s3cret", 12345, "evaluation") == private_seed("s3cret", 12345, "evaluation")
    True
    >>> private_seed("s3cret", 12345, "evaluation") != private_seed("other", 12345, "evaluation")
    True
    """
    text = "\x1f".join(["private", secret, *(str(n) for n in names)])
    digest = hashlib.sha256(text.encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "little") % (2**SEED_BITS)


def parameters_seed(base: int, assignment: str, student: str) -> int:
    """Seed from which one student's per-student parameters are drawn (``grader.course.parameters``).

    It depends on the assignment's base seed, its name and the student id only:
    not on the assignment's version (fixing a check must not change the numbers
    in a notebook the student already has) and not on any check.

    >>> parameters_seed(7, "a1_math", "alice") == parameters_seed(7, "a1_math", "alice")
    True
    """
    return derive_seed(base, assignment, "parameters", student)


@dataclass
class SeedPlan:
    """The seeds of one submission's grading, recorded in its result."""

    base: int
    assignment: str
    student: str
    used: dict[str, int] = field(default_factory=dict)

    @property
    def python_hash_seed(self) -> int:
        """``PYTHONHASHSEED`` of the sandbox.

        It is fixed per assignment, not per student: the sandbox is forked from
        a warm worker whose interpreter already chose its hash secret.
        """
        return derive_seed(self.base, self.assignment, "PYTHONHASHSEED") % 4294967295

    def notebook(self) -> int:
        """Seed applied before the student's cells run."""
        return self._record("notebook", derive_seed(self.base, self.assignment, "notebook", self.student))

    def parameters(self) -> int:
        """Seed of the student's per-student parameters (see :func:`parameters_seed`)."""
        return self._record("parameters", parameters_seed(self.base, self.assignment, self.student))

    def check(self, check_name: str, *extra: object) -> int:
        """Seed of one check (and, with ``extra``, of a stream inside it)."""
        if check_name in RESERVED_NAMES:
            # Its seed would be recorded over (or be equal to) the base or notebook seed.
            raise ValueError(f"{check_name!r} is reserved in the seed record and cannot name a check")
        key = "/".join([check_name, *(str(e) for e in extra)])
        return self._record(key, derive_seed(self.base, self.assignment, check_name, self.student, *extra))

    def _record(self, key: str, seed: int) -> int:
        self.used[key] = seed
        return seed

    def as_dict(self) -> dict[str, object]:
        return {
            "base": self.base,
            "PYTHONHASHSEED": self.python_hash_seed,
            **dict(sorted(self.used.items())),
        }

"""Errors raised by the framework itself.

Student failures are never exceptions that escape to the user: they become
results (see ``grader.core.results``). The classes here are for the grader's own
problems: a bad command line, a broken assignment, a gradebook that stays
locked. Each carries an exit code and a message that says what to do.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from grader.core.budgets import Expiry


class GraderError(Exception):
    """Root of every error the framework raises on purpose.

    Attributes:
        exit_code: process exit status the CLI uses for this error.
    """

    exit_code = 1

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return self.message


class UsageError(GraderError):
    """The command line asked for something that does not exist or makes no sense."""

    exit_code = 2


class ConfigError(GraderError):
    """An assignment's ``assignment.toml`` or check modules are invalid."""

    exit_code = 3


class NotebookError(GraderError):
    """A file is not a notebook the grader can read; the message is for the student."""

    exit_code = 4


class SandboxError(GraderError):
    """The sandbox could not be started or lost contact with the grader."""

    exit_code = 5


class SandboxTimeout(SandboxError):
    """A request did not finish within its budget (the sandbox was interrupted or killed).

    ``expiry`` says which budget ran out (``None`` for the grader's own plain waits).
    """

    def __init__(self, message: str, expiry: Expiry | None = None) -> None:
        super().__init__(message)
        self.expiry = expiry


class SandboxDied(SandboxError):
    """The student process ended while the grader was waiting for it."""

    def __init__(self, message: str, code: int | None = None) -> None:
        super().__init__(message)
        self.code = code


class GradebookError(GraderError):
    """The gradebook could not be opened or written (locked, disk full, corrupt)."""

    exit_code = 6


class ProtocolError(SandboxError):
    """The process on the student side sent something that is not a valid message."""


class MissingDependency(UsageError):
    """An optional dependency is not installed; the message names the extra that brings it.

    Attributes:
        module: the module that could not be imported.
        extra: the ``rlgrade[...]`` extra that installs it.
    """

    def __init__(self, message: str, module: str, extra: str) -> None:
        super().__init__(message)
        self.module = module
        self.extra = extra

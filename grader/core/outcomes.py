"""How a check reports its outcome: exceptions for failures, values for partial credit."""

from __future__ import annotations

from dataclasses import dataclass


class CheckFailed(Exception):
    """The student's answer is wrong; the message is shown to the student."""

    def __init__(self, message: str, fraction: float = 0.0) -> None:
        super().__init__(message)
        self.message = message
        self.fraction = fraction


class MissingName(CheckFailed):
    """The notebook does not define a name the check needs."""

    def __init__(self, name: str) -> None:
        super().__init__(
            f"`{name}` is not defined after running the notebook. Keep the name given in the "
            "template, and make sure its cell runs without errors.")
        self.name = name


class StudentCodeError(CheckFailed):
    """The student's code raised while a check called it."""

    def __init__(self, call: str, ename: str, evalue: str, traceback: list[str]) -> None:
        tb = "\n".join(traceback)
        if ename == "NotImplementedError":
            head = f"{call} is not implemented yet: it still raises NotImplementedError."
        else:
            head = f"{call} raised {ename}: {evalue}"
        super().__init__(f"{head}\n{tb}")
        self.ename = ename
        self.evalue = evalue
        self.traceback = traceback


class UnanswerableCall(CheckFailed):
    """The student side could not answer a call: its value is not plain data the grader can receive."""

    def __init__(self, call: str, error: str) -> None:
        super().__init__(f"{call} could not be answered: {error}")
        self.error = error


class CheckTimeout(Exception):
    """The check used up its time budget (reported with status ``timeout``)."""


@dataclass(frozen=True)
class Partial:
    """Partial credit: ``fraction`` of the check's points, with a message."""

    fraction: float
    message: str = ""

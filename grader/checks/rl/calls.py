"""The grader's side of the protocols' student-side helpers (:mod:`grader.inside.rl_side`).

:class:`StudentSide` installs the helpers once per check and calls them; a
student function that raised inside a helper comes back as a report naming
that function, and becomes a :class:`~grader.core.outcomes.CheckFailed`
that says where in the grader's training it happened ("In the grader's
training of QLearningAgent, episode 12: your `update` raised KeyError: 7")
and never names the helpers.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from grader.core.errors import ConfigError
from grader.core.outcomes import CheckFailed, StudentCodeError, UnanswerableCall

__all__ = ["SOURCE", "StudentSide", "student_error", "unsendable_error"]

SOURCE = (Path(__file__).resolve().parents[2] / "inside" / "rl_side.py").read_text(encoding="utf-8")
"""The helpers' source, sent to the sandbox (it holds no secrets)."""
MODULE = "rlgrade_rl"
"""The name of the helpers' module in the sandbox's harness namespace, apart from an assignment's own helpers."""
_INSTALL = f"""
def _rlgrade_install(source):
    import types
    module = types.ModuleType({MODULE!r})
    exec(compile(source, "<rlgrade training helpers>", "exec"), module.__dict__)
    return module


{MODULE} = _rlgrade_install({SOURCE!r})
del _rlgrade_install
"""


def unsendable_error(where: str, error: str) -> CheckFailed:
    """The message for a student function whose value cannot cross to the grader while it trained with it."""
    return CheckFailed(f"{where}: your code gave the grader a value it cannot receive ({error}).")


def student_error(where: str, report: dict[str, Any]) -> CheckFailed:
    """The message for a student function that raised while the grader trained with it."""
    function, ename, evalue = report.get("function", "code"), report.get("ename", "Error"), report.get("evalue", "")
    tb = "\n".join(str(x) for x in report.get("traceback") or [])
    if ename == "NotImplementedError":
        head = f"{where}: your `{function}` is not implemented yet (it still raises NotImplementedError)."
    elif not report.get("traceback") and ename == "TypeError":
        head = f"{where}: your `{function}` returned something the grader cannot use: {evalue}."
    else:
        head = f"{where}: your `{function}` raised {ename}: {evalue}"
    return CheckFailed(f"{head}\n{tb}".rstrip())


class StudentSide:
    """Calls of the training helpers on the student's side of one check."""

    def __init__(self, ctx: Any, assignment_module: str | None = None) -> None:
        """Install the helpers (and ``assignment_module``, a public file of the assignment, if given)."""
        self.ctx = ctx
        if assignment_module:
            path = Path(ctx.data_dir or ".") / assignment_module
            try:
                ctx.student.harness(path.read_text(encoding="utf-8"))
            except OSError as exc:
                raise ConfigError(f"the training's harness module {path} cannot be read: {exc}") from None
        ctx.student.harness(_INSTALL)

    def call(self, helper: str, *args: Any, where: str) -> Any:
        """``helper(*args)`` on the student's side; ``where`` says what the grader was doing, for messages."""
        return self._value(lambda: self.ctx.student.call(f"harness:{MODULE}.{helper}", *args), lambda: where)

    def send(self, helper: str, *args: Any, where: Callable[[], str]) -> Callable[[], Any]:
        """Start ``helper(*args)`` and return the function that waits for its value (see ``call_soon``).

        Calls run in the order sent; read their values in that order. ``where``
        is asked only if the call failed, when its value is read.
        """
        pending = self.ctx.student.call_soon(f"harness:{MODULE}.{helper}", *args)
        return lambda: self._value(pending.result, where)

    @staticmethod
    def _value(wait: Callable[[], Any], where: Callable[[], str]) -> Any:
        try:
            reply = wait()
        except UnanswerableCall as exc:
            raise unsendable_error(where(), exc.error) from None
        except StudentCodeError as exc:
            # Student code raised outside a named call (a missing method, a property): say so, plainly.
            tb = "\n".join(exc.traceback)
            raise CheckFailed(f"{where()}: your code raised {exc.ename}: {exc.evalue}\n{tb}".rstrip()) from None
        if not isinstance(reply, dict):
            raise CheckFailed(f"{where()}: the grader's training lost contact with your code.")
        if "raised" in reply:
            raise student_error(where(), reply["raised"])
        return reply.get("value")

"""``python -m grader.portal serve|roster ...``: the portal's commands on their own (the same as ``rlgrade``'s)."""

from __future__ import annotations

import argparse
import sys

from grader.core.errors import GraderError
from grader.portal.cli import add_parsers


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m grader.portal", description="The rlgrade submission portal.")
    parser.add_argument("--course", help="course directory")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    add_parsers(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except GraderError as exc:
        print(f"rlgrade: {exc.message}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())

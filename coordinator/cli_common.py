"""What every `swarmx` command family shares: exit statuses, the one-line error, common flags."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn

PROG = "swarmx"
EXIT_OK = 0
EXIT_INTERNAL = 1  # a bug: an unexpected exception (traceback only with -v)
EXIT_USAGE = 2  # bad input: flags, scenario, starts/goals, files; or a feature not available yet
EXIT_INTERRUPTED = 130


def one_line(message: object) -> str:
    """`message` with all whitespace (newlines included) collapsed: error output is exactly one line."""
    return " ".join(str(message).split())


def fail(message: object, status: int = EXIT_USAGE) -> NoReturn:
    """Print one `swarmx: error:` line to stderr and exit with `status`."""
    sys.stderr.write(f"{PROG}: error: {one_line(message)}\n")
    sys.stderr.flush()
    raise SystemExit(status)


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are exactly one line: `swarmx: error: <command>: <problem>`."""

    def error(self, message: str) -> NoReturn:
        command = self.prog.removeprefix(PROG).strip()
        where = f"{command}: " if command else ""
        fail(f"{where}{message} (see '{self.prog} --help')")


def add_common(p: argparse.ArgumentParser, top: bool = False) -> None:
    """Flags every (sub)command accepts; call it on every parser a family adds."""
    # A subparser must not reset a top-level `swarmx -v` to 0: only the top level has a default.
    default = 0 if top else argparse.SUPPRESS
    p.add_argument("-v", "--verbose", action="count", default=default, help="more log output (-vv: debug)")

"""What every swarmx process (agent, sim, bridge) does the same way around its zenoh session: logging with the
process's role or drone id in every record, and a shutdown that cannot hang (the session is closed on a helper
thread; if zenoh does not finish in time the process logs it and exits with its status regardless).
"""

from __future__ import annotations

import ctypes
import logging
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

import zenoh

from transport.session import close_session

# Exit statuses every swarmx process (agent, sim, bridge) uses.
EXIT_OK = 0
EXIT_BAD_INPUT = 2  # a bad flag or file
EXIT_NO_ROUTER = 4  # could not open the zenoh session
CLOSE_TIMEOUT_S = 3.0  # closing the zenoh session; after that the process exits regardless

log = logging.getLogger("swarmx.process")


def set_parent_death_signal(sig: int = signal.SIGTERM, parent_pid: int | None = None) -> bool:
    """Ask Linux to send ``sig`` to this process when its parent dies (PR_SET_PDEATHSIG); best effort.

    With ``parent_pid``, also exit at once if the parent is already gone (the race before the call)."""
    ok = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            ok = libc.prctl(1, int(sig), 0, 0, 0) == 0  # PR_SET_PDEATHSIG = 1
        except OSError:
            ok = False
    if parent_pid is not None and os.getppid() != parent_pid:
        os.kill(os.getpid(), sig)
    return ok


def pump(
    inbox: queue.SimpleQueue[tuple[str, Any]] | queue.Queue[tuple[str, Any]],
    handle: Callable[[str, Any], Any],
    until: Callable[[], bool],
    deadline: float,
    stopped: Callable[[], bool],
    poll_s: float,
) -> bool:
    """Hand ``(kind, item)`` inbox entries to ``handle`` until ``until()`` (True), the monotonic ``deadline``
    or ``stopped()`` (False); ``stop`` entries only wake the loop. Waits at most ``poll_s`` at a time."""
    while not until():
        if stopped():
            return False
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return False
        try:
            kind, item = inbox.get(timeout=min(remaining, poll_s))
        except queue.Empty:
            continue
        if kind != "stop":
            handle(kind, item)
    return True


def setup_logging(role: str, level: str = "INFO", quiet: Iterable[str] = ()) -> None:
    """Records ``HH:MM:SS.mmm LEVEL [role] logger: message`` on stderr at ``level`` (a name, case-free);
    the loggers in ``quiet`` (chatty libraries) only from WARNING."""
    logging.basicConfig(
        level=getattr(logging, str(level).upper(), logging.INFO),
        format=f"%(asctime)s.%(msecs)03d %(levelname)s [{role}] %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        stream=sys.stderr,
        force=True,
    )
    for name in quiet:
        logging.getLogger(name).setLevel(logging.WARNING)


def close_with_watchdog(session: zenoh.Session, timeout_s: float = CLOSE_TIMEOUT_S) -> bool:
    """Close ``session`` on a helper thread; returns False if it did not finish within ``timeout_s``."""
    t = threading.Thread(target=close_session, args=(session,), name="zenoh-close", daemon=True)
    t.start()
    t.join(timeout_s)
    return not t.is_alive()


def close_or_exit(session: zenoh.Session, code: int, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
    """The last step of a process: close ``session``; if that hangs beyond ``timeout_s``, flush the logs and
    leave at once with exit status ``code`` (``os._exit``: zenoh's threads would keep the interpreter up)."""
    if not close_with_watchdog(session, timeout_s):
        log.warning("zenoh session did not close within %.0f s; exiting anyway", timeout_s)
        logging.shutdown()
        os._exit(code)

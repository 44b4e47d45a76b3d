"""Ctrl-C and SIGTERM: which one arrived, so that every command ends with its exit status
(130, 143) even where a solver swallowed the exception the signal raised.

``install()`` sets the handlers for the command's run; the handler records the signal and
raises :class:`Terminated` (SIGTERM) or ``KeyboardInterrupt`` (SIGINT) in the main process.
A solver that catches that exception (CasADi's IPOPT interface turns it into a stopped solve)
still leaves the record, which the command checks once the solver returns (``received``).
"""
from __future__ import annotations

import contextlib
import os
import signal
from typing import Iterator

_received: int | None = None
_main_pid: int | None = None


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C is."""


def record(signum: int) -> None:
    """Note that ``signum`` arrived (for handlers installed elsewhere, e.g. a library's)."""
    global _received
    if _received is None or signum == signal.SIGTERM:
        _received = signum


def received() -> int | None:
    """The signal that arrived during this run (SIGTERM wins over SIGINT), or None."""
    return _received


def exit_status(signum: int) -> int:
    return 128 + int(signum)


def exception(signum: int) -> KeyboardInterrupt:
    return Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def _handler(signum, frame):
    if os.getpid() != _main_pid:  # a forked worker: die as by default, the parent reports
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    record(signum)
    raise exception(signum)


@contextlib.contextmanager
def install() -> Iterator[None]:
    """Handle SIGINT and SIGTERM as above inside the block (not in a thread other than the
    main one, where signals cannot be handled: then nothing changes)."""
    global _received, _main_pid
    _received, _main_pid = None, os.getpid()
    previous = {}
    try:
        for s in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(s) is signal.SIG_IGN:  # e.g. SIGINT of a job started with &
                continue
            previous[s] = signal.signal(s, _handler)
    except ValueError:  # not the main thread
        pass
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)

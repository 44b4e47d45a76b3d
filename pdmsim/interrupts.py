"""Ctrl-C and SIGTERM: which one arrived, so that every command ends with its exit status
(130, 143) even where a solver swallowed the exception the signal raised.

``install()`` sets the handlers for the command's run; the handler records the signal and
raises :class:`Terminated` (SIGTERM) or ``KeyboardInterrupt`` (SIGINT) in the main process.
A solver that catches that exception (CasADi's IPOPT interface turns it into a stopped solve,
and the projection then tries its next start) would carry on; so while the command is
``armed`` (``repeat()``) the signal is delivered again every REPEAT_S until it reaches the
command, and the record stays for the command to check once the solver returns (``received``).
Commands that save progress on an interrupt are not armed: their saving must not be cut.

A command that keeps its finished work and farms the work out to worker processes (``pdmsim
dataset``) runs it inside ``stop_on_signal()``: there a signal raises only while the main
process waits for its workers (``Stop.drain``), where no solver can swallow it, and is only
recorded anywhere else (starting the workers, saving), so that it is neither lost nor cuts
the saving.
"""
from __future__ import annotations

import contextlib
import os
import signal
import threading
from typing import Callable, Iterable, Iterator

REPEAT_S = 0.2  # how often a swallowed signal is delivered again

_received: int | None = None
_main_pid: int | None = None
_raising = True  # a signal raises (else it is only recorded)
_armed = False  # and is delivered again until the command stops
_repeater: threading.Thread | None = None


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
    if _raising:
        if _armed:
            _start_repeating(signum)
        raise exception(signum)


def _start_repeating(signum: int) -> None:
    global _repeater
    if _repeater is not None:
        return
    target = threading.main_thread().ident

    def again():
        while True:
            threading.Event().wait(REPEAT_S)
            if not _armed:
                return
            signal.pthread_kill(target, signum)

    _repeater = threading.Thread(target=again, daemon=True)
    _repeater.start()


def arm(repeat: bool) -> None:
    """While the command runs: a signal raises, and with ``repeat`` is delivered again until
    the command has stopped (``_start_repeating``). Commands that save progress arm without
    repeat: they handle the first signal themselves, and their saving must not be cut."""
    global _armed, _raising
    _armed, _raising = bool(repeat), True


def disarm() -> None:
    """From here on a signal is only recorded: the command is ending (its exit paths call this
    first), and its record still decides the exit status."""
    global _armed, _raising
    _armed, _raising = False, False


@contextlib.contextmanager
def install() -> Iterator[None]:
    """Handle SIGINT and SIGTERM as above inside the block (not in a thread other than the
    main one, where signals cannot be handled: then nothing changes)."""
    global _received, _main_pid, _repeater
    _received, _main_pid, _repeater = None, os.getpid(), None
    arm(repeat=False)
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
        disarm()
        if _repeater is not None:
            _repeater.join()
        for s, h in previous.items():
            signal.signal(s, h)


class Stop:
    """SIGINT and SIGTERM as ``stop_on_signal`` handles them: ``signum`` is the signal that
    arrived (SIGTERM wins over SIGINT), None while none did."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._raising = False
        self._pid = os.getpid()

    @property
    def stopped(self) -> bool:
        return self.signum is not None

    def _handle(self, signum, frame) -> None:
        if os.getpid() != self._pid:  # a forked worker before its initializer ran
            if signum == signal.SIGTERM:  # die as by default; a Ctrl-C is the parent's to handle
                signal.signal(signum, signal.SIG_DFL)
                os.kill(os.getpid(), signum)
            return
        record(signum)  # the command's exit status (130, 143)
        if self.signum is None or signum == signal.SIGTERM:
            self.signum = signum
        if self._raising:  # once: a second signal only adds to the record
            self._raising = False
            raise KeyboardInterrupt

    def drain(self, items: Iterable, each: Callable) -> None:
        """Call ``each(item)`` for every item of ``items`` (results that worker processes send)
        until they end or a signal arrives, then return; ``signum`` says which. Waiting for the
        next item is the one place where a signal raises, so a signal that arrived before
        (while the workers started) skips the loop instead of being lost."""
        try:
            try:
                self._raising = True
                if self.signum is None:
                    for item in items:
                        each(item)
            finally:
                self._raising = False
        except KeyboardInterrupt:
            if self.signum is None:  # raised by code, not by a signal
                raise


@contextlib.contextmanager
def stop_on_signal() -> Iterator[Stop]:
    """Inside the block SIGINT and SIGTERM are handled by a :class:`Stop` (not a signal the
    process ignores, e.g. SIGINT of a job started with &; in a thread other than the main
    one nothing changes). Once a signal has arrived, the handlers restored at the end only
    record a further one: the command is ending, and its saving must not be cut."""
    stop = Stop()
    previous = {}
    try:
        for s in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(s) is not signal.SIG_IGN:
                previous[s] = signal.signal(s, stop._handle)
    except ValueError:  # not the main thread
        pass
    try:
        yield stop
    finally:
        if stop.stopped:
            disarm()
        for s, h in previous.items():
            signal.signal(s, signal.SIG_DFL if h is None else h)

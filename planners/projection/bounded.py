"""A call that cannot be interrupted from inside, run in a forked child with a hard stop.

CasADi builds an IPOPT solver (the symbolic derivatives of every row) in one C++ call that no
callback reaches; for a fleet it takes longer than a whole time limit. ``run_bounded`` forks,
runs the call in the child and waits for its pickled result until a deadline, then kills
the child: the caller's hard stop holds whatever the call is doing. Where the platform has
no ``fork`` the call runs in this process (no hard stop inside it).
"""
from __future__ import annotations

import os
import pickle
import select
import signal
import time
from collections.abc import Callable
from typing import Any


class Cut(Exception):
    """The deadline passed before the child answered (it has been killed)."""


def run_bounded(fn: Callable[[], Any], deadline: float) -> Any:
    """``fn()``'s result, computed in a forked child; ``Cut`` where ``deadline`` (a
    ``time.perf_counter()`` value) passes first. An exception in the child is raised here as
    a RuntimeError naming it. The result must pickle."""
    if not hasattr(os, "fork"):
        return fn()
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: compute, write, leave without running the parent's exit handlers
        code = 0
        try:
            os.close(r)
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
            try:
                data = pickle.dumps(("ok", fn()), protocol=pickle.HIGHEST_PROTOCOL)
            except BaseException as e:  # noqa: BLE001 - reported to the parent
                data = pickle.dumps(("error", f"{type(e).__name__}: {e}"))
            with os.fdopen(w, "wb") as out:
                out.write(data)
        except BaseException:  # noqa: BLE001 - the parent reads a closed pipe as a failure
            code = 1
        finally:
            os._exit(code)
    os.close(w)
    chunks, ended = [], False
    try:
        with os.fdopen(r, "rb") as inp:
            while True:
                wait = deadline - time.perf_counter()
                if wait <= 0 or not select.select([inp], [], [], wait)[0]:
                    raise Cut()
                chunk = os.read(inp.fileno(), 1 << 20)
                if not chunk:
                    ended = True
                    break
                chunks.append(chunk)
    finally:
        _reap(pid, kill=not ended)  # a cut, a Ctrl-C or an error here: the child must not outlive it
    if not chunks:
        raise RuntimeError("the child process ended without a result")
    kind, value = pickle.loads(b"".join(chunks))
    if kind == "error":
        raise RuntimeError(value)
    return value


def _reap(pid: int, kill: bool) -> None:
    """Wait for the child, killing it first where it may still run."""
    try:
        if kill:
            os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    except (ProcessLookupError, ChildProcessError):
        pass

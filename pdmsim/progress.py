"""Progress on stderr for the steps that take more than a few seconds.

Bars are drawn only when asked (no ``--no-progress``) and when stderr is a terminal, so pipes,
logs and tests get none (``PDMSIM_PROGRESS=1`` draws them there too). ``bar`` counts work of known size (plans, instances, steps);
``spinner`` shows the elapsed time of one call that reports nothing while it runs (a
projection, a simulation); ``stages`` counts the named stages of a pipeline (the demo).
"""
from __future__ import annotations

import contextlib
import os
import sys
import threading
from typing import Iterator

REFRESH_S = 0.5  # how often a spinner redraws


FORCE_ENV = "PDMSIM_PROGRESS"  # "1": draw on a stderr that is not a terminal too (logs, tests)


def active(wanted: bool = True) -> bool:
    """Whether to draw: ``wanted`` and stderr is a terminal (or ``PDMSIM_PROGRESS=1``)."""
    if not wanted:
        return False
    if os.environ.get(FORCE_ENV) == "1":
        return True
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # a replaced or closed stderr
        return False


def bar(total: int | None, desc: str, unit: str, enabled: bool = True, **kw):
    """A tqdm bar on stderr of ``total`` ``unit``s (disabled unless :func:`active`)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True,
                disable=not active(enabled), leave=False, **kw)


class _Ticker:
    """Redraws a bar every REFRESH_S from a thread, so its clock runs while a call blocks."""

    def __init__(self, b):
        self.b, self.done = b, threading.Event()
        self.drawing = True  # off between stages, so that what they print has its own lines
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._tick, daemon=True)
        if not b.disable:
            self.thread.start()

    def _tick(self):
        while not self.done.wait(REFRESH_S):
            with self.lock:
                if self.drawing:
                    self.b.refresh()

    def close(self):
        self.done.set()
        if self.thread.is_alive():
            self.thread.join()
        self.b.close()


@contextlib.contextmanager
def spinner(desc: str, enabled: bool = True) -> Iterator[None]:
    """Show ``desc`` and the elapsed time while the block runs."""
    t = _Ticker(bar(None, desc, "s", enabled, bar_format="{desc}: {elapsed} elapsed"))
    try:
        yield
    finally:
        t.close()


class Stages:
    """One bar over named stages: ``with stages.step("simulate"): ...`` for each; a step with
    ``count=False`` (one of several tries at one stage) does not advance the count."""

    def __init__(self, total: int, desc: str, enabled: bool = True):
        self.desc = desc
        self.bar = bar(total, desc, "stage", enabled,
                       bar_format="{desc} ({n}/{total} done, {elapsed} elapsed)")
        self.ticker = _Ticker(self.bar)

    @contextlib.contextmanager
    def step(self, name: str, count: bool = True) -> Iterator[None]:
        """Draw the bar while the stage runs; clear it after, for the stage's own lines."""
        with self.ticker.lock:
            self.ticker.drawing = True
            self.bar.set_description_str(f"{self.desc}: {name}", refresh=True)
        try:
            yield
        finally:
            with self.ticker.lock:
                self.ticker.drawing = False
                if count:
                    self.bar.n += 1  # drawn when the next stage starts
                self.bar.clear()

    def advance(self) -> None:
        self.bar.n += 1

    def close(self) -> None:
        self.ticker.close()

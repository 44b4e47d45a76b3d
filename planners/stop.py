"""The hard stop of a planning call, and the time kept before it for what must run after it.

A time limit stops a whole call: a stop is a ``time.perf_counter()`` value (``deadline``),
and each layer of a call that still has work to do once its inner layer has stopped (the
referee's checks of the result, the choice among samples, the command's own check and the
writing of the plan) hands that inner layer an earlier stop, earlier by what that work costs.
The work is a few referee checks of a plan of the scenario's shape, so its cost is measured
once per scenario on the straight line (``check_seconds``) and counted in such checks.

These timings move only the stop: no plan depends on them unless the stop cuts it (and the
plan then says ``timed_out``).
"""
from __future__ import annotations

import time
import weakref

_MEASURED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()  # Scenario -> seconds


def deadline_of(time_limit: float, started: float | None = None) -> float:
    """The stop ``time_limit`` seconds after ``started`` (a ``time.perf_counter()`` value;
    None: now)."""
    return (time.perf_counter() if started is None else float(started)) + float(time_limit)


def check_seconds(scn) -> float:
    """Seconds that one referee check with the tracker's margins
    (``pdmsim.margins.check_with_margins``) of ``scn``'s straight line took: the unit in which
    a layer counts the work it keeps for after its inner layer's stop. Measured on the first
    call for a scenario object and remembered for it (the straight line collides wherever
    the fleet crosses, so it is no cheaper to judge than the plans that follow)."""
    seconds = _MEASURED.get(scn)
    if seconds is None:
        from pdmsim.margins import check_with_margins

        t0 = time.perf_counter()
        check_with_margins(scn, scn.straight_line())
        seconds = _MEASURED[scn] = time.perf_counter() - t0
    return seconds


def before(deadline: float, scn, checks: float) -> float:
    """``deadline`` less the time of ``checks`` referee checks of ``scn`` (``check_seconds``;
    nothing is measured where the deadline is infinite)."""
    if checks <= 0 or deadline == float("inf"):
        return deadline
    return deadline - checks * check_seconds(scn)


# The repair judges its result (the input as given where nothing certified) once after its
# stages stop: one referee check, kept before the stop it is handed
REPAIR_AFTER_CHECKS = 1


def repair_stop(deadline: float, scn) -> float:
    """The stop to hand ``planners.repair.repair`` where its caller must be done by
    ``deadline``: earlier by the repair's own judging of its result (``REPAIR_AFTER_CHECKS``)."""
    return before(deadline, scn, REPAIR_AFTER_CHECKS)

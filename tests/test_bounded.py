"""run_bounded: a call in a forked child, its result back, a hard stop that kills it."""
import os
import time

import numpy as np
import pytest

from planners.projection.bounded import Cut, run_bounded


def test_the_childs_result_comes_back():
    a = np.arange(12.0).reshape(3, 4)
    out = run_bounded(lambda: {"sum": a.sum(), "pid": os.getpid(), "rows": [a[0], a[2]]}, time.perf_counter() + 60)
    assert out["sum"] == 66.0 and out["pid"] != os.getpid()
    np.testing.assert_array_equal(out["rows"][1], a[2])


def test_a_call_past_the_deadline_is_cut_and_its_child_killed(tmp_path):
    pid_file = tmp_path / "pid"

    def slow():
        pid_file.write_text(str(os.getpid()))
        time.sleep(120)  # stands in for a solver build that no callback can stop
        return "finished"

    t0 = time.perf_counter()
    with pytest.raises(Cut):
        run_bounded(slow, t0 + 1.0)
    assert time.perf_counter() - t0 < 30  # the stop came at the deadline, not after the call
    with pytest.raises(ProcessLookupError):  # killed and reaped
        os.kill(int(pid_file.read_text()), 0)


def test_an_error_in_the_child_is_raised_here():
    def bad():
        raise ValueError("no such row")

    with pytest.raises(RuntimeError, match="ValueError: no such row"):
        run_bounded(bad, time.perf_counter() + 60)

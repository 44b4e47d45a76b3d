"""Same inputs and seed -> the same plan, bit for bit, on an idle or a loaded machine.

Decisions inside the planners hang on iteration and work budgets, never on the clock; wall
time is only a hard stop. Each plan below is made twice, the second time beside a process
that keeps a core busy, and must come out identical.
"""
import contextlib
import subprocess
import sys

import numpy as np

from pdmsim.generators import generate
from planners.projection import project
from planners.registry import plan
from planners.repair import repair


def _twice(make, hog_factory):
    first = make()
    with hog_factory():
        second = make()
    return first, second


@contextlib.contextmanager
def hog():
    """Two processes that keep a core busy each, for the length of the block."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def test_pdm_and_the_projection_give_the_same_plan_beside_a_cpu_hog():
    od = generate("obstacle-dense", seed=7_000_002, n_agents=4)
    # a generous hard stop: the test is about the decisions, which must not hang on the clock
    a, b = _twice(lambda: plan("pdm", od, seed=0, time_limit=600.0), hog)
    assert not a.info["timed_out"] and not b.info["timed_out"]
    assert a.trajectories is not None and b.trajectories is not None
    np.testing.assert_array_equal(a.trajectories, b.trajectories)
    assert a.info["first_start"] == b.info["first_start"] and a.info["projection_starts"] == b.info["projection_starts"]

    nc = generate("narrow-corridor", seed=7_000_001, n_agents=4)
    for f in (project, repair):
        p, q = _twice(lambda: f(nc, nc.straight_line(), time_limit=600.0), hog)
        np.testing.assert_array_equal(p.positions, q.positions)
        assert p.certificate.attempts == q.certificate.attempts and not p.timed_out


def test_the_paper_alm_with_proxqp_gives_the_same_projection_beside_a_cpu_hog():
    # The ALM's inner QPs go to ProxQP in its guard process, and to Clarabel only where
    # ProxQP reports a QP unsolved within its iteration budget: the choice, and so the plan,
    # is the same on a loaded machine.
    scn = generate("obstacle-dense", seed=0, n_agents=4)
    X = scn.straight_line() + np.random.default_rng(0).normal(0, 0.02, (scn.n_agents, scn.horizon, 2))
    p, q = _twice(lambda: project(scn, X, method="alm", qp_solver="proxqp", time_limit=600.0), hog)
    assert p.feasible and not p.timed_out and not q.timed_out
    assert set(a_solvers := p.certificate.extra["qp_solvers"]) <= {"proxqp-sparse", "proxqp-dense", "clarabel"}
    assert any(k.startswith("proxqp") for k in a_solvers)
    np.testing.assert_array_equal(p.positions, q.positions)
    a, b = p.certificate, q.certificate
    assert a.extra["qp_solvers"] == b.extra["qp_solvers"] and a.extra["qp_iterations"] == b.extra["qp_iterations"]
    assert (a.outer_iterations, a.inner_iterations) == (b.outer_iterations, b.inner_iterations)


def test_a_time_limit_is_a_hard_stop_that_the_result_reports():
    # A limit that has passed before any work: the projection returns its start, marked
    # timed_out; PDM stops at its first step and says why there is no plan.
    from planners.diffusion.sample import SamplerOptions, plan_diffusion

    scn = generate("circle-swap", seed=7_000_001, n_agents=8)
    res = project(scn, scn.straight_line(), time_limit=1e-9)
    assert res.timed_out and res.certificate.timed_out and not res.feasible
    alm = project(scn, scn.straight_line(), method="alm", time_limit=1e-9)
    assert alm.timed_out and alm.certificate.reason == "time limit" and not alm.feasible
    full = project(scn, scn.straight_line())
    assert full.feasible and not full.timed_out
    out = plan_diffusion("pdm", scn, seed=0, options=SamplerOptions(time_limit=1e-9))
    assert out.trajectories is None and out.info["timed_out"] and "time limit" in out.info["reason"]

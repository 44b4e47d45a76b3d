"""The projection methods, one class each behind one signature: ``solve(problem, X, start, budget)``.

Every method is a local optimiser: it starts from ``start`` and moves towards the nearest
feasible plan to the target X; none changes a route by itself (re-routed and prioritized
starts are a repair policy above the projection, ``planners.repair``). All work in the
problem's scaled units (``problem.Problem``) on one sample: X and ``start.Y`` are (N, H, 2),
pinned (exact start and goal).

Work is bounded by iteration counts (``Budget.max_outer``: outer iterations of the ALM, SCP
and Newton loops, solve rounds of IPOPT, each with a fixed cap on its inner work), so the
result does not depend on how fast the machine runs; ``Budget.deadline`` is only a hard stop,
and a solution cut by it says so (``Solution.timed_out``).

- ``NewtonSolver``: an augmented Lagrangian over every row, inner problems by semismooth Newton
  (``newton.py``); with ``real_time`` a warm start first tries one linearisation at the
  previous solution (``newton.solve_real_time``).
- ``ALMSolver``: the paper's augmented Lagrangian, convex rows as ProxQP (or Clarabel) QP rows
  (``alm.py``, ``iterate.py``), with a short SCP polish where it stalls just short.
- ``SCPSolver``: sequential convex programming, linearised collision rows as hard QP rows.
- ``IpoptSolver``: the exact non-convex problem through CasADi/IPOPT (``ipopt.py``).
- ``Hybrid(first, second)``: ``first``; where it does not certify, ``second`` from the same start.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .problem import Problem

START_KINDS = ("input", "warm", "rerouted", "prioritized")  # where a start comes from (provenance)
TOL_IMPROVE = 1e-3  # ALM/SCP: stop once feasible and |Y - X|^2 changes by less than this share


@dataclass(frozen=True)
class Start:
    """A starting iterate Y (N, H, 2), scaled and pinned, and where it came from (START_KINDS):
    the input itself, a previous result (``warm``), or a repair's re-routed / prioritized plan.
    ``state``: the previous result's solver state for a warm start (its type is the method's)."""

    Y: np.ndarray
    kind: str = "input"
    state: object = None


@dataclass(frozen=True)
class Budget:
    """max_outer: outer iterations (None: the method's default); deadline: a
    ``time.perf_counter()`` value, the hard stop; stall: (k, factor) or None, the Newton
    ALM's early exit for a local try (``newton.solve_newton``)."""

    max_outer: int | None = None
    deadline: float = math.inf
    stall: tuple | None = None

    def outer(self, default: int) -> int:
        return default if self.max_outer is None else int(self.max_outer)

    def expired(self) -> bool:
        return time.perf_counter() >= self.deadline


@dataclass
class Solution:
    """One method's result on one sample: Y (N, H, 2) scaled, whether the referee passed it
    (``Problem.verdict``), the counts and the state a warm start reuses."""

    Y: np.ndarray
    certified: bool
    converged: bool
    outer: int
    inner: int  # Newton steps, QP solves or IPOPT iterations
    reason: str
    timed_out: bool = False
    state: object = None
    info: dict = field(default_factory=dict)


def smoothed(Y: np.ndarray, passes: int = 3) -> np.ndarray:
    """Y (N, H, 2) with its free waypoints averaged with their neighbours (1/4, 1/2, 1/4),
    ``passes`` times; start and goal kept. Noise of the size of an agent tangles the first
    linearisation; the smoothed input starts the Newton ALM and the ALM from the input."""
    Y = Y.copy()
    for _ in range(passes):
        Y[:, 1:-1] = 0.25 * Y[:, :-2] + 0.5 * Y[:, 1:-1] + 0.25 * Y[:, 2:]
    return Y


def certified(prob: Problem, Y: np.ndarray) -> bool:
    """The referee's verdict (``Problem.verdict``) on a scaled iterate."""
    return prob.verdict(prob.plan(Y))[0]


class NewtonSolver:
    """The Newton ALM (``newton.solve_newton``); ``rho0``: its initial penalty (a large one
    keeps a feasible start's homotopy class: the pull of a prioritized plan towards X)."""

    name = "newton"
    MAX_OUTER = 100

    def __init__(self, real_time: bool = False, rho0: float | None = None):
        self.real_time, self.rho0 = real_time, rho0

    def solve(self, prob: Problem, X: np.ndarray, start: Start, budget: Budget) -> Solution:
        from .newton import RHO0, NewtonState, solve_newton, solve_real_time

        def cf(_b, Yb):
            return certified(prob, Yb)

        outer = inner = 0
        if self.real_time and start.kind == "warm":
            Y, ok, st = solve_real_time(prob, X[None], start.Y[None], budget.deadline, cf)
            outer, inner = st.outer, st.newton
            if ok[0]:
                return Solution(Y[0], True, True, outer, inner, st.reason[0], state=NewtonState(Y.copy()),
                                info={"real_time": True})
        Y0 = smoothed(start.Y) if start.kind == "input" else start.Y
        Y, ok, st, state = solve_newton(prob, X[None], Y0[None], budget.deadline, cf,
                                        max_outer=budget.outer(self.MAX_OUTER),
                                        rho0=RHO0 if self.rho0 is None else self.rho0, stall=budget.stall)
        return Solution(Y[0], bool(ok[0]), bool(st.converged[0]), outer + st.outer, inner + st.newton,
                        st.reason[0], timed_out=st.reason[0] == "time limit", state=state,
                        info={"factor_time_s": st.factor_time})


class _QPMethod:
    """ALM and SCP: the Gauss-Newton loop of ``iterate.run`` with Clarabel (the default) or
    ProxQP (guarded; Clarabel where ProxQP does not report a QP solved within its iteration
    budget, ``qp.QPSolver``) as the inner QP solver."""

    name = ""
    MAX_OUTER = 80

    def __init__(self, qp_solver: str = "clarabel", solver=None, guard: bool = True,
                 tol_improve: float = TOL_IMPROVE):
        self.qp_solver, self.solver, self.guard, self.tol_improve = qp_solver, solver, guard, tol_improve

    def _method(self):
        raise NotImplementedError

    def _qp(self, prob: Problem, proxqp: bool = True):
        from .iterate import qp_eps
        from .qp import QPSolver

        # with qp_solver "clarabel" no ProxQP solve at all: every QP goes to Clarabel
        return self.solver or QPSolver(guard=self.guard, eps=qp_eps(prob),
                                       proxqp=proxqp and self.qp_solver == "proxqp")

    def _after(self, prob, X, last, best, stats, budget):  # a method's finishing step
        return best, last

    def solve(self, prob: Problem, X: np.ndarray, start: Start, budget: Budget) -> Solution:
        from .iterate import State, run

        meth = self._method()
        Y0 = smoothed(start.Y) if start.kind == "input" and self.name == "alm" else start.Y
        # A warm start keeps the previous solution only, with fresh multipliers and penalty:
        # multipliers sized for the previous projection's distance push a nearby target's
        # iterate far off.
        st = State.fresh(prob, Y0, meth.initial_rho(), 1.0)
        best, last, stats = run(prob, X, st, meth, self._qp(prob), budget.deadline,
                                max_outer=budget.outer(self.MAX_OUTER), tol_improve=self.tol_improve)
        best, last = self._after(prob, X, last, best, stats, budget)
        Y = best if best is not None else last
        st.Y = Y.copy()
        ok = best is not None and certified(prob, Y)
        info = {"qp_iterations": stats.qp_iters, "qp_time_s": stats.qp_time, "rejected_steps": stats.rejected,
                "qp_solvers": stats.solvers, "rho": st.rho, "scp_polish": stats.polished}
        return Solution(Y, ok, bool(stats.converged), stats.outer, stats.qp_solves, stats.reason,
                        timed_out=stats.reason == "time limit", state=st, info=info)


POLISH_DEPTH = 0.2  # share of the smallest radius: ALM iterates this close get an SCP polish
POLISH_OUTER = 15


class ALMSolver(_QPMethod):
    """The paper's ALM; where it stalls a few micrometres short of feasibility (the penalty
    capped, rows met only in the limit), up to POLISH_OUTER SCP steps (hard linearised rows)
    from its last iterate finish the job."""

    name = "alm"

    def _method(self):
        from .alm import ALM

        return ALM()

    def _after(self, prob, X, last, best, stats, budget):
        from .iterate import State, run
        from .scp import SCP

        if best is not None or budget.expired():
            return best, last
        (_, _, _, pa), (_, _, _, po) = prob.penetrations(last)
        if max(float(pa.max(initial=0.0)), float(po.max(initial=0.0))) > POLISH_DEPTH * prob.r.min():
            return None, last
        # The polish's QPs hold the collision rows and their slacks, on which ProxQP's sparse
        # backend can hang (``qp.py``); Clarabel solves them at once, so the polish asks
        # Clarabel alone.
        scp = SCP()
        st = State.fresh(prob, last, scp.initial_rho(), 1.0)
        pbest, plast, s = run(prob, X, st, scp, self._qp(prob, proxqp=False), budget.deadline,
                              max_outer=POLISH_OUTER)
        for k in ("outer", "qp_solves", "qp_iters", "qp_time", "rejected"):
            setattr(stats, k, getattr(stats, k) + getattr(s, k))
        for k, v in s.solvers.items():
            stats.solvers[k] = stats.solvers.get(k, 0) + v
        stats.polished = True
        if pbest is not None:
            stats.converged, stats.reason = s.converged, f"after an SCP polish: {s.reason}"
        elif s.reason == "time limit":
            stats.reason = s.reason
        return pbest, (pbest if pbest is not None else last)


class SCPSolver(_QPMethod):
    name = "scp"

    def _method(self):
        from .scp import SCP

        return SCP()


class IpoptSolver:
    """IPOPT on the exact problem from the start (``ipopt.solve_ipopt``); ``MAX_ROUNDS``
    re-solves at most, each with IPOPT's own iteration cap."""

    name = "ipopt"

    def solve(self, prob: Problem, X: np.ndarray, start: Start, budget: Budget) -> Solution:
        from .ipopt import MAX_ROUNDS, solve_ipopt

        Y, info = solve_ipopt(prob, X, budget.deadline, y0=start.Y, max_rounds=budget.outer(MAX_ROUNDS))
        Y = prob.pin(Y)
        return Solution(Y, certified(prob, Y), bool(info["converged"]), info["outer"], info["inner"],
                        info["reason"], timed_out=bool(info["timed_out"]), info={"rows": info.get("rows", 0)})


class Hybrid:
    """``first``; where its result does not certify, ``second`` from the same start (they fail
    on different inputs, so the pair succeeds where either does). The default pair is the
    Newton ALM (fast, warm-startable) then IPOPT (slower, more robust)."""

    def __init__(self, first, second):
        self.first, self.second = first, second
        self.name = "hybrid"

    def solve(self, prob: Problem, X: np.ndarray, start: Start, budget: Budget) -> Solution:
        a = self.first.solve(prob, X, start, budget)
        if a.certified or budget.expired() or not supports(self.second.name, prob.scn):
            return _with(a, stage=self.first.name)
        b = self.second.solve(prob, X, start, budget)
        if not b.certified:
            return _with(a, stage=self.first.name, **{f"{self.second.name}_reason": b.reason},
                         timed_out=a.timed_out or b.timed_out)
        state = a.state
        if state is not None and hasattr(state, "Y"):  # a warm re-projection starts from the solution found
            state.Y = b.Y.reshape(state.Y.shape).copy()
        b.outer += a.outer
        b.inner += a.inner
        return _with(b, stage=self.second.name, state=state, **{f"{self.first.name}_reason": a.reason})


def _with(sol: Solution, state=None, timed_out=None, **info) -> Solution:
    sol.info.update(info)
    if state is not None:
        sol.state = state
    if timed_out is not None:
        sol.timed_out = timed_out
    return sol


METHODS = ("newton", "alm", "scp", "ipopt", "hybrid")
# (boxes, moving cylinders) each method has rows for; a hybrid runs its second stage only on
# the scenarios that method supports
OBSTACLE_KINDS = {"newton": (True, True), "alm": (True, True), "scp": (True, True),
                  "ipopt": (True, True), "hybrid": (True, True)}


def supports(method: str, scn) -> bool:
    """Whether ``method`` has rows for every obstacle kind of ``scn`` (a Scenario)."""
    boxes, movers = OBSTACLE_KINDS[method]
    return (boxes or not scn.n_boxes) and (movers or not scn.n_movers)
QP_SOLVERS = ("proxqp", "clarabel")  # inner QP solvers of ``alm`` and ``scp``
# Clarabel by default: ProxQP's sparse backend hangs inside single solves of many of these
# QPs (``qp.py``), and a hang ends the projection at its hard stop, so "proxqp" is an option
DEFAULT_QP_SOLVER = "clarabel"


def make(name: str, *, real_time: bool = False, rho0: float | None = None, qp_solver: str = DEFAULT_QP_SOLVER,
         solver=None, guard: bool = True, tol_improve: float = TOL_IMPROVE):
    """The method object of ``name`` (METHODS) with its options."""
    if name == "newton":
        return NewtonSolver(real_time=real_time, rho0=rho0)
    if name == "hybrid":
        return Hybrid(NewtonSolver(real_time=real_time, rho0=rho0), IpoptSolver())
    if name == "ipopt":
        return IpoptSolver()
    cls = ALMSolver if name == "alm" else SCPSolver
    return cls(qp_solver=qp_solver, solver=solver, guard=guard, tol_improve=tol_improve)

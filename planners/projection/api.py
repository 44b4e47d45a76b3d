"""``project``: the pure projection of a plan (or a batch) by one method, with its certificate.

The projection is local: it starts from the input (or a warm start, or a given ``init``) and
moves to the nearest feasible plan it can reach; it never changes a route. Re-routed and
prioritized starts are a repair policy above it (``planners.repair``).

Positions go in and come out in metres (``units="m"``) or in the unit frame of
``pdmsim.frame`` (``units="unit"``), the frame the methods solve in and the diffusion model
samples in: a caller that works in that frame (PDM's loop) hands its plans over as they are.
Certificates give lengths in metres either way, and the referee judges the plan in metres.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from pdmsim.constraints import TOL, speed_excess
from pdmsim.errors import InputError
from pdmsim.frame import frame_of
from pdmsim.margins import resolve_margins
from pdmsim.obstacle_kinds import require_obstacle_kinds
from pdmsim.scenario import Scenario

from .methods import DEFAULT_QP_SOLVER, METHODS, OBSTACLE_KINDS, QP_SOLVERS, START_KINDS, Budget, Start, make
from .problem import Problem, certify  # noqa: F401 - certify is part of this module's API

DEFAULT_METHOD = "hybrid"  # best success in scripts/bench_projection.py (docs/projection.md)
DEFAULT_TIME_LIMIT = 60.0  # seconds: the hard stop of one call (a batch: all its samples)
FALLBACK_STARTS = ("rerouted", "prioritized")  # non-local starts (only a repair makes them)
UNITS = ("m", "unit")  # positions in metres, or in the unit frame of ``pdmsim.frame``
__all__ = ["project", "problem_of", "Certificate", "ProjectionResult", "METHODS", "QP_SOLVERS", "DEFAULT_QP_SOLVER",
           "START_KINDS", "UNITS", "scaled", "positions",
           "DEFAULT_METHOD", "DEFAULT_TIME_LIMIT", "FALLBACK_STARTS"]


@dataclass
class Certificate:
    """What one projection achieved. Lengths in metres, time in seconds.

    ``feasible`` and ``max_violation`` are the referee's (``Problem.verdict``: the check with
    the margins, continuous time included) on the returned plan. ``start`` names the start the
    result came from (START_KINDS); ``attempts`` lists every start tried, in order (a repair
    tries several), each with its kind, method, certified, outer and inner counts.
    ``timed_out``: the hard time limit cut the work; the result is the best found by then.
    """

    method: str
    converged: bool
    feasible: bool
    max_violation: float  # worst violation of the margin-inflated constraints, continuous included
    outer_iterations: int
    inner_iterations: int  # Newton steps (newton), QP solves (alm, scp) or IPOPT iterations
    time_s: float
    margin: float  # requested
    margin_applied: float  # smallest margin applied at any waypoint (capped near the endpoints)
    distance: float  # |Y - X| (Frobenius) [m]
    reason: str = ""
    start: str = "input"
    timed_out: bool = False
    attempts: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)  # method details

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class ProjectionResult:
    """positions: same shape as the input, in ``units`` (UNITS); certificate: one
    Certificate, or a list for a batch; states: per sample the method's state (warm starts
    use the positions)."""

    positions: np.ndarray
    certificate: Certificate | list
    feasible: bool
    states: list = field(default_factory=list, repr=False)
    units: str = "m"

    def in_metres(self, scn: Scenario) -> np.ndarray:
        """The positions [m] with the scenario's exact starts and goals: the plan the referee
        judged (the same numbers ``units="m"`` returns)."""
        if self.units == "m":
            return self.positions
        P = frame_of(scn).to_metres(np.asarray(self.positions, float))
        P[..., 0, :], P[..., -1, :] = scn.starts, scn.goals
        return P

    @property
    def certificates(self) -> list:
        return self.certificate if isinstance(self.certificate, list) else [self.certificate]

    @property
    def timed_out(self) -> bool:
        return any(c.timed_out for c in self.certificates)


def validate_plan(scn: Scenario, X, name: str = "plan") -> np.ndarray:
    """X as floats of shape (N, H, 2) or (K, N, H, 2), else an InputError naming ``name``."""
    X = np.asarray(X, dtype=float)
    shape = (scn.n_agents, scn.horizon, 2)
    if X.shape[-3:] != shape or X.ndim not in (3, 4):
        raise InputError(f"{name}: expected trajectories of shape {shape} (or a batch of them), got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise InputError(f"{name}: trajectories contain non-finite numbers")
    return X


def check_options(method: str, real_time: bool, qp_solver: str | None) -> None:
    """Refuse an unknown method or QP solver, and options the method does not take (a
    ``qp_solver`` given for a method other than alm and scp)."""
    if method not in METHODS:
        raise InputError(f"--method: unknown projection method {method!r}; expected one of {', '.join(METHODS)}")
    if real_time and method not in ("newton", "hybrid"):
        raise InputError(f"real_time: only for the methods newton and hybrid, not {method!r}")
    if qp_solver is None:
        return
    if qp_solver not in QP_SOLVERS:
        raise InputError(f"--qp-solver: unknown QP solver {qp_solver!r}; expected one of {', '.join(QP_SOLVERS)}")
    if method not in ("alm", "scp"):
        raise InputError(f"--qp-solver: only for the methods alm and scp, not {method!r}")


def scaled(prob: Problem, X: np.ndarray, units: str) -> np.ndarray:
    """X (N, H, 2) in ``units`` as the methods' scaled iterate (the unit frame), pinned."""
    return prob.pin(X if units == "unit" else prob.to_scaled(X))


def positions(prob: Problem, Y: np.ndarray, units: str) -> np.ndarray:
    """A scaled iterate Y (N, H, 2) as positions in ``units``, with the exact start and goal."""
    return prob.pin(Y) if units == "unit" else prob.plan(Y)


def problem_of(scn: Scenario, margin: float | None) -> tuple[Problem, float]:
    """(the scaled Problem of ``scn`` with the resolved margins, the requested margin [m])."""
    if margin is not None and not (np.isfinite(margin) and margin >= 0):
        raise InputError(f"--margin: must be a finite number >= 0, got {margin:g}")
    margins = resolve_margins(scn, margin)
    return Problem(scn, margins), float(margins.max(initial=0.0)) if margin is None else float(margin)


def project(scn: Scenario, X, *, method: str = DEFAULT_METHOD, margin: float | None = None,
            warm: ProjectionResult | None = None, init=None, init_kind: str = "input",
            real_time: bool = False, seed: int = 0, time_limit: float = DEFAULT_TIME_LIMIT,
            deadline: float | None = None, max_outer: int | None = None, rho0: float | None = None,
            qp_solver: str | None = None, solver=None, guard: bool = True,
            tol_improve: float | None = None, units: str = "m", stall: tuple | None = None) -> ProjectionResult:
    """Project X (N, H, 2) or (K, N, H, 2) onto the feasible set of ``scn`` by ``method``.

    units: "m" (X, ``init`` and the result in metres) or "unit" (all in the unit frame of
    ``pdmsim.frame``, the methods' own: no conversion on the way in or out); a ``warm``
    result is read in its own units.
    Starts: ``init`` (positions of X's shape, named ``init_kind`` in the certificate), else
    ``warm``'s positions (a previous result for the same scenario and batch size: ``warm``),
    else X itself (``input``). A feasible input is its own projection.
    margin: metres added to every agent radius (None: the tracker's error bound for each
    agent's speed, capped near a start or goal that cannot hold it; ``pdmsim.margins``).
    real_time: with a warm start and ``newton``/``hybrid``, first one linearisation at the
    previous solution (``newton.solve_real_time``): cheaper, a little farther from X.
    max_outer: the outer-iteration budget of each sample (None: the method's default); stall:
    (k, factor), the Newton ALM gives up a sample whose violation has not fallen by
    ``factor`` over k outer iterations (None: no such rule; ``newton.solve_newton``); rho0:
    the Newton ALM's initial penalty. qp_solver (``alm``, ``scp`` only): "clarabel" (None:
    the default) or "proxqp" (the paper's, Clarabel where it does not solve a QP within its iteration
    budget; a hang inside one of its solves ends the projection at the hard stop: ``qp.py``).
    time_limit [s] (or an absolute ``deadline``, a ``time.perf_counter()`` value): the hard
    stop of the whole call; a certificate cut by it says ``timed_out``. ``seed`` is recorded (the methods are deterministic).
    """
    check_options(method, real_time, qp_solver)
    if units not in UNITS:
        raise ValueError(f"units: expected one of {UNITS}, got {units!r}")
    boxes, movers = OBSTACLE_KINDS[method]
    require_obstacle_kinds(scn, f"projection method {method}", boxes=boxes, movers=movers)
    X = validate_plan(scn, X)
    prob, margin = problem_of(scn, margin)
    kw = {"qp_solver": qp_solver or DEFAULT_QP_SOLVER, "solver": solver, "guard": guard}
    if tol_improve is not None:
        kw["tol_improve"] = tol_improve
    solver_obj = make(method, real_time=real_time, rho0=rho0, **kw)
    t_start = time.perf_counter()
    budget = Budget(max_outer, t_start + float(time_limit) if deadline is None else float(deadline), stall)
    batch = X.ndim == 4
    Xs = X if batch else X[None]
    starts, kind = [None] * len(Xs), None
    if init is not None:
        init = validate_plan(scn, init, "init")
        starts, kind = (init if batch else init[None]), init_kind
    elif warm is not None and np.shape(warm.positions) == np.shape(X):
        W = warm.positions if warm.units == units else (
            warm.in_metres(scn) if units == "m" else prob.to_scaled(warm.positions))
        starts, kind = (W if batch else W[None]), "warm"
    if kind is not None and kind not in START_KINDS:
        raise ValueError(f"init_kind: expected one of {START_KINDS}, got {kind!r}")
    out, certs, states = np.empty_like(Xs), [], []
    for k, Xk in enumerate(Xs):
        t0 = time.perf_counter()
        Y, sol, start_kind = _solve_one(prob, scaled(prob, Xk, units), solver_obj,
                                        None if starts[k] is None else scaled(prob, starts[k], units),
                                        kind or "input", budget)
        P = prob.plan(Y)  # metres, exact endpoints: the plan the referee judges
        feas, viol = prob.verdict(P)
        certs.append(Certificate(
            method=method, converged=bool(sol.converged and feas), feasible=feas, max_violation=viol,
            outer_iterations=sol.outer, inner_iterations=sol.inner, time_s=time.perf_counter() - t0,
            margin=margin, margin_applied=float(prob.margins.min(initial=margin)),
            distance=float(np.linalg.norm(P - (Xk if units == "m" else prob.to_metres(Xk)))),
            reason=sol.reason, start=start_kind,
            timed_out=bool(sol.timed_out),
            attempts=[{"start": start_kind, "method": method, "certified": feas, "outer": sol.outer,
                       "inner": sol.inner, "timed_out": bool(sol.timed_out)}],
            extra={"seed": seed, **sol.info}))
        out[k] = P if units == "m" else positions(prob, Y, units)
        states.append(sol.state)
    return ProjectionResult(out if batch else out[0], certs if batch else certs[0],
                            all(c.feasible for c in certs), states, units)


def _solve_one(prob: Problem, Xs: np.ndarray, solver, start: np.ndarray | None, kind: str, budget: Budget):
    """(Y (N, H, 2) scaled, Solution, start kind) for one sample Xs and its start (scaled, pinned)."""
    from .methods import Solution

    # A step over its speed limit is the cheap, exact reason most inputs fail (a noisy or
    # Langevin-perturbed plan): only inputs without one need the full check.
    P0 = prob.plan(Xs)
    if not np.any(speed_excess(prob.scn, P0) > TOL) and prob.verdict(P0)[0]:
        return Xs, Solution(Xs, True, True, 0, 0, "input feasible"), "input"
    sol = solver.solve(prob, Xs, Start(Xs, "input") if start is None else Start(start, kind), budget)
    return sol.Y, sol, kind

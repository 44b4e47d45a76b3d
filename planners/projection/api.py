"""``project``: method dispatch, margins, batches, warm starts and certificates."""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from pdmsim.constraints import TOL, speed_excess
from pdmsim.errors import InputError
from pdmsim.scenario import Scenario

from pdmsim.margins import resolve_margins

from .problem import Problem, certify  # noqa: F401 - certify is part of this module's API
from .prioritized_start import prioritized_start
from .reroute import clustered_agents, reroute, stuck_agents

METHODS = ("newton", "alm", "scp", "ipopt", "hybrid")
QP_SOLVERS = ("proxqp", "clarabel")  # inner QP solvers of ``alm`` and ``scp``
DEFAULT_METHOD = "hybrid"  # best success in scripts/bench_projection.py (docs/projection.md)
DEFAULT_TIME_LIMIT = 60.0  # seconds per sample
TOL_IMPROVE = 1e-3  # stop once feasible and |Y - X|^2 changes by less than this share
# Which start the result was solved from (``Certificate.extra["start"]``): the input (or its
# smoothing), the previous result (``warm``), or a non-local fallback: agents moved onto free
# paths (``reroute``) or a prioritized plan (``prioritized_start``). The fallbacks are not the
# projection of the input's neighbourhood; a caller that needs a local projection checks this.
START_KINDS = ("input", "warm", "rerouted", "prioritized")
FALLBACK_STARTS = ("rerouted", "prioritized")


@dataclass
class Certificate:
    """What one projection achieved. Lengths in metres, time in seconds."""

    method: str
    converged: bool
    feasible: bool
    max_violation: float  # worst violation of the margin-inflated constraints, continuous included
    outer_iterations: int
    inner_iterations: int  # QP solves (ALM/SCP) or IPOPT iterations
    time_s: float
    margin: float  # requested
    margin_applied: float  # smallest margin applied at any waypoint (capped near the endpoints)
    distance: float  # |Y - X| (Frobenius) [m]
    reason: str = ""
    extra: dict = field(default_factory=dict)  # method details; ``start``: see START_KINDS

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class ProjectionResult:
    """positions: same shape as the input; certificate: one Certificate, or a list for a batch."""

    positions: np.ndarray
    certificate: Certificate | list
    feasible: bool
    states: list = field(default_factory=list, repr=False)  # per-sample warm-start state


def _validate(scn: Scenario, X) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    shape = (scn.n_agents, scn.horizon, 2)
    if X.shape[-3:] != shape or X.ndim not in (3, 4):
        raise InputError(f"plan: expected trajectories of shape {shape} (or a batch of them), got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise InputError("plan: trajectories contain non-finite numbers")
    return X


def project(scn: Scenario, X, *, method: str = DEFAULT_METHOD, margin: float | None = None,
            warm: ProjectionResult | None = None, real_time: bool = False, seed: int = 0,
            time_limit: float = DEFAULT_TIME_LIMIT, **options) -> ProjectionResult:
    """Project X (N, H, 2) or (K, N, H, 2) [m] onto the feasible set of ``scn``.

    margin: metres added to every agent radius (None: the tracker's error bound for each
    agent's speed; capped per agent by the clearance of its own start and goal). warm: a previous result for the same
    scenario (and batch size) whose state is reused: for ``newton`` and ``hybrid`` its
    solution as the start, with fresh multipliers and the initial penalty (``newton.NewtonState``
    says why; the same holds for ``alm``/``scp``).
    real_time: with ``warm`` and ``newton``/``hybrid``, one linearisation at the previous
    solution, solved to the first certified point (``newton.solve_real_time``): cheaper than
    the exact warm start, for a result a little farther from X; where it does not certify,
    the exact warm start follows. Without ``warm`` it changes nothing.
    time_limit: seconds per sample. ``seed`` is recorded (the methods are deterministic).
    qp_solver (option, ``alm`` and ``scp``): "proxqp" (the paper's, the default: guarded,
    with Clarabel where it hangs) or "clarabel" (every inner QP through qpsolvers' Clarabel,
    faster on these QPs for the same distances; docs/projection.md has the figures).
    """
    if method not in METHODS:
        raise InputError(f"--method: unknown projection method {method!r}; expected one of {', '.join(METHODS)}")
    if real_time and method not in ("newton", "hybrid"):
        raise InputError(f"real_time: only for the methods newton and hybrid, not {method!r}")
    qp = options.get("qp_solver", "proxqp")
    if qp not in QP_SOLVERS:
        raise InputError(f"--qp-solver: unknown QP solver {qp!r}; expected one of {', '.join(QP_SOLVERS)}")
    if qp != "proxqp" and method not in ("alm", "scp"):
        raise InputError(f"--qp-solver: only for the methods alm and scp, not {method!r}")
    options = {**options, "real_time": bool(real_time)}
    X = _validate(scn, X)
    if margin is not None and not (np.isfinite(margin) and margin >= 0):
        raise InputError(f"--margin: must be a finite number >= 0, got {margin:g}")
    margins = resolve_margins(scn, margin)
    margin = float(margins.max(initial=0.0)) if margin is None else float(margin)
    batch = X.ndim == 4
    Xs = X if batch else X[None]
    prob = Problem(scn, margins)
    warm_states = list(warm.states) if warm is not None and len(warm.states) == len(Xs) else [None] * len(Xs)
    out, certs, states = np.empty_like(Xs), [], []
    for k, Xk in enumerate(Xs):
        t0 = time.perf_counter()
        P, info, state = _solve_one(prob, Xk, method, warm_states[k], t0 + time_limit, options)
        P[:, 0], P[:, -1] = scn.starts, scn.goals  # exact endpoints, no round-off
        info.pop("certified", None)  # the solver's own verdict; the referee's follows
        feas, viol = prob.verdict(P)
        certs.append(Certificate(
            method=method, converged=bool(info.pop("converged") and feas), feasible=feas,
            max_violation=viol, outer_iterations=info.pop("outer"), inner_iterations=info.pop("inner"),
            time_s=time.perf_counter() - t0, margin=margin, margin_applied=float(margins.min(initial=margin)),
            distance=float(np.linalg.norm(P - Xk)), reason=info.pop("reason", ""), extra={"seed": seed, **info}))
        out[k] = P
        states.append(state)
    return ProjectionResult(out if batch else out[0], certs if batch else certs[0],
                            all(c.feasible for c in certs), states)


def _solve_one(prob: Problem, X: np.ndarray, method: str, warm_state, deadline: float, options: dict):
    """(positions [m] (N, H, 2), info dict, warm-start state) for one sample."""
    Xs = prob.pin(prob.to_scaled(X))
    P0 = prob.plan(Xs)
    # A step over its speed limit is the cheap, exact reason most inputs fail (a noisy or
    # Langevin-perturbed plan): only inputs without one need the full check.
    feas = not np.any(speed_excess(prob.scn, P0) > TOL) and prob.verdict(P0)[0]
    if feas:  # the projection of a feasible point is the point itself
        if warm_state is not None and warm_state.compatible(prob):
            warm_state.Y = Xs.reshape(warm_state.Y.shape).copy()
        return prob.to_metres(Xs), {"converged": True, "outer": 0, "inner": 0, "reason": "input feasible",
                                    "start": "input"}, warm_state
    return _dispatch(prob, X, Xs, method, warm_state, deadline, options)


def _dispatch(prob: Problem, X: np.ndarray, Xs: np.ndarray, method: str, warm_state, deadline: float, options: dict):
    """``_solve_one`` past its input check: X [m] and Xs (scaled, pinned), both (N, H, 2)."""
    if method == "hybrid":
        return _solve_hybrid(prob, X, Xs, warm_state, deadline, options)
    if method == "newton":
        return _solve_newton(prob, Xs, warm_state, deadline, options)
    if method == "ipopt":
        from .ipopt import solve_ipopt

        Y, info = solve_ipopt(prob, Xs, deadline, **options)
        return prob.to_metres(Y), {**info, "start": "input"}, None
    from .alm import ALM
    from .iterate import State, Stats, qp_eps, run
    from .qp import QPSolver
    from .scp import SCP

    meth = ALM() if method == "alm" else SCP()
    def qp_solver(**kw) -> QPSolver:  # the caller's solver, else a guarded ProxQP (or Clarabel alone) for this problem
        if options.get("qp_solver", "proxqp") == "clarabel":
            kw["max_timeouts"] = 0  # no ProxQP solve at all: every QP goes to the fallback, Clarabel
        return options.get("solver") or QPSolver(guard=options.get("guard", True), eps=qp_eps(prob), **kw)

    solver = qp_solver()
    max_outer = options.get("max_outer", 80)
    if isinstance(warm_state, State) and warm_state.compatible(prob):
        # The previous solution, with fresh multipliers and penalty (as for ``newton``): the
        # previous projection's multipliers, sized for its own distance, push a nearby target's
        # iterate far off.
        st = State.fresh(prob, warm_state.Y, meth.initial_rho(), 1.0)
    else:
        # the ALM starts, like the Newton ALM, from the input smoothed along time: noise of the
        # size of an agent tangles the first linearisation
        st = State.fresh(prob, _smoothed(Xs) if method == "alm" else Xs, meth.initial_rho(), 1.0)
    # Starting points, tried in turn until one ends feasible (each may use a share of the time
    # left): the input (or the warm iterate), with agents deep inside a clustered cylinder
    # re-routed along free paths (the Newton ALM's rule: a path past an isolated cylinder is
    # better left to the linearisation, which ends nearer the input); the plain input, if
    # that differed; then free paths for the agents
    # the last attempt left inside a cylinder (see ``reroute``).
    tol = options.get("tol_improve", TOL_IMPROVE)
    use_reroute = options.get("reroute", True) and prob.scn.n_obstacles > 0
    starts, kinds = [st.Y], ["input" if warm_state is None else "warm"]
    if warm_state is None and use_reroute:
        deep = clustered_agents(prob, Xs, depth=prob.r.min())
        if len(deep):
            starts, kinds = [reroute(prob, st.Y, deep, Xs), st.Y], ["rerouted", "input"]
    stats, stages, best, last = Stats(reason="time limit"), 0, None, st.Y
    start = kinds[0]
    n_stages = len(starts) + (1 if use_reroute else 0)
    for k in range(n_stages):
        if k == len(starts):  # the last resort: re-route what is still stuck
            stuck = stuck_agents(prob, last)
            if not len(stuck):
                break
            starts.append(reroute(prob, last, stuck))
            kinds.append("rerouted")
        if k > 0:
            st = State.fresh(prob, starts[k], meth.initial_rho(), 1.0)
        st.Y = starts[k]
        left = deadline - time.perf_counter()
        if left <= 0:
            break
        share = deadline if k == n_stages - 1 else time.perf_counter() + 0.5 * left
        best, last, s = run(prob, Xs, st, meth, solver, share, max_outer=max_outer, tol_improve=tol)
        stats = _merge(stats, s)
        stages += 1
        if best is None and method == "alm" and time.perf_counter() < deadline:
            # The polish's QPs hold the collision rows and their slacks. ProxQP hung on the
            # first of every polish measured (circle swaps of 8, agent-dense maps of 16: 0.8-1.4 s
            # each until the watchdog; > 40 s offline), which Clarabel solves in 0.02-0.13 s, so
            # the polish goes to Clarabel alone (a solver that allows no ProxQP timeout).
            best, last = _polish(prob, Xs, last, qp_solver(max_timeouts=0), deadline, stats)
        start = kinds[k]
        if best is not None:
            break
    Y = best if best is not None else last
    st.Y = Y.copy()
    info = {"converged": stats.converged, "outer": stats.outer, "inner": stats.qp_solves, "reason": stats.reason,
            "qp_iterations": stats.qp_iters, "qp_time_s": stats.qp_time, "rejected_steps": stats.rejected,
            "qp_solvers": stats.solvers, "rho": st.rho, "stages": stages,
            "scp_polish": stats.polished, "start": start}
    return prob.to_metres(Y), info, st


def _smoothed(Y: np.ndarray, passes: int = 3) -> np.ndarray:
    """Y (N, H, 2) with its free waypoints averaged with their neighbours (1/4, 1/2, 1/4),
    ``passes`` times; start and goal kept."""
    Y = Y.copy()
    for _ in range(passes):
        Y[:, 1:-1] = 0.25 * Y[:, :-2] + 0.5 * Y[:, 1:-1] + 0.25 * Y[:, 2:]
    return Y


NEWTON_FIRST_SHARE = 0.6  # of the time: the first start's budget when a re-routed start may follow


def _solve_newton(prob: Problem, Xs: np.ndarray, warm_state, deadline: float, options: dict):
    """The Newton ALM (``newton.py``) on one sample: Xs (N, H, 2) scaled and pinned.

    Starts: the input smoothed along time (noise of the size of an agent tangles the first
    linearisation), with agents whose centre lies inside a clustered cylinder re-routed;
    or, warm, the previous solution. Each start that stalls with agents still inside a
    cylinder (a path threading a gap too narrow) is followed by one with those agents
    re-routed (``reroute``): first on their input's side, then by the shortest free path
    (another homotopy class). Every start but the last gets NEWTON_FIRST_SHARE of the time left.
    Over obstacle-dense N = 4 and 8 (seeds 0-39, sigma 0.02 and 0.05) the third start
    raised success from 152 to 156 of 160. Where all of them stall, a prioritized plan is
    the last start (``prioritized_start``; option ``prioritized=False`` turns it off).
    """
    from .newton import NewtonState, solve_newton, solve_real_time

    def cf(_b, Yb):
        return prob.verdict(prob.plan(Yb))[0]

    warm = warm_state if isinstance(warm_state, NewtonState) and warm_state.compatible(prob) else None
    info = {"outer": 0, "inner": 0, "factor_time_s": 0.0, "stages": 0}

    def tally(st):  # one more stage's counts
        info.update(outer=info["outer"] + st.outer, inner=info["inner"] + st.newton,
                    factor_time_s=info["factor_time_s"] + st.factor_time, stages=info["stages"] + 1)

    if warm is not None and options.get("real_time"):
        Y, ok, st = solve_real_time(prob, Xs[None], warm.Y, deadline, cf)
        if ok[0]:
            tally(st)
            info.update(real_time=True, converged=True, certified=True, reason=st.reason[0], start="warm")
            return prob.to_metres(Y[0]), info, NewtonState(Y.copy())
    use_reroute = options.get("reroute", True) and prob.scn.n_obstacles > 0
    Y0 = warm.Y[0] if warm is not None else _smoothed(Xs)  # the previous solution, or the smoothed input
    start = "warm" if warm is not None else "input"
    if warm is None and use_reroute:
        deep = clustered_agents(prob, Xs, depth=prob.r.min())
        if len(deep):
            Y0, start = reroute(prob, Y0, deep, Xs), "rerouted"
    max_outer = options.get("max_outer", 100)
    fallbacks = [True, False] if use_reroute else []  # keep_side of each re-routed start
    while True:
        now = time.perf_counter()
        share = deadline if not fallbacks else now + NEWTON_FIRST_SHARE * (deadline - now)
        Y, ok, st, state = solve_newton(prob, Xs[None], Y0[None], share, cf, max_outer=max_outer)
        tally(st)
        stuck = stuck_agents(prob, Y[0]) if not ok[0] and fallbacks else []
        if not len(stuck) or time.perf_counter() >= deadline:
            break
        Y0, start = reroute(prob, Y[0], stuck, Xs, keep_side=fallbacks.pop(0)), "rerouted"
    info.update(converged=bool(st.converged[0]), certified=bool(ok[0]), reason=st.reason[0], start=start)
    if not ok[0] and options.get("prioritized", True) and time.perf_counter() < deadline:
        last = prioritized_start(prob, Xs, deadline, cf)
        if last is not None:
            Y, st, state, reason = last
            tally(st)
            info.update(converged=bool(st.converged[0]), certified=True, reason=reason, start="prioritized")
    return prob.to_metres(Y[0]), info, state


HYBRID_FIRST_SHARE = 0.5  # of the time left: the Newton ALM's budget before IPOPT takes over


def _solve_hybrid(prob: Problem, X: np.ndarray, Xs: np.ndarray, warm_state, deadline: float, options: dict):
    """The Newton ALM first (fast where it converges, warm-startable); where it has not
    reached feasibility within its share of the time, IPOPT on the exact problem with the
    rest. They fail on different inputs, so the pair succeeds where either does. (The
    Newton ALM's own referee verdict on its output is reused, not recomputed.)"""
    now = time.perf_counter()
    P, info, state = _dispatch(prob, X, Xs, "newton", warm_state, now + HYBRID_FIRST_SHARE * (deadline - now), options)
    if info["certified"] or time.perf_counter() >= deadline:
        return P, {**info, "stage": "newton"}, state
    Q, qinfo, _ = _dispatch(prob, X, Xs, "ipopt", None, deadline, options)
    Q[:, 0], Q[:, -1] = prob.scn.starts, prob.scn.goals
    if not prob.verdict(Q)[0]:
        return P, {**info, "stage": "newton", "ipopt_reason": qinfo.get("reason", "")}, state
    if state is not None:  # a warm re-projection starts from the solution found
        state.Y = prob.pin(prob.to_scaled(Q))[None]
    qinfo["outer"] += info["outer"]
    qinfo["inner"] += info["inner"]
    return Q, {**qinfo, "stage": "ipopt", "newton_reason": info.get("reason", "")}, state


POLISH_DEPTH = 0.2  # share of the smallest radius: ALM iterates this close get an SCP polish
POLISH_OUTER = 15


def _polish(prob: Problem, Xs: np.ndarray, last: np.ndarray, solver, deadline: float, stats):
    """SCP's hard half-planes from an ALM iterate that stalled just short of feasibility.

    The ALM meets its rows only in the limit; near the end, with the penalty capped, it can
    stall a few micrometres short. A few SCP steps from there (linearised rows as hard QP
    rows) finish the job. Returns (best feasible or None, last iterate); ``stats`` absorbs
    the counts.
    """
    from .iterate import State, run
    from .scp import SCP

    (_, _, _, pa), (_, _, _, po) = prob.penetrations(last)
    depth = max(float(pa.max(initial=0.0)), float(po.max(initial=0.0)))
    if depth > POLISH_DEPTH * prob.r.min():
        return None, last
    scp = SCP()
    st = State.fresh(prob, last, scp.initial_rho(), 1.0)
    best, new_last, s = run(prob, Xs, st, scp, solver, deadline, max_outer=POLISH_OUTER)
    _merge(s, stats)
    stats.polished = True
    if best is not None:
        stats.converged, stats.reason = s.converged, f"after an SCP polish: {s.reason}"
    return best, (best if best is not None else last)


def _merge(a, b):
    """Stats of two stages: counts add up, the verdict is the last stage's."""
    b.outer += a.outer
    b.qp_solves += a.qp_solves
    b.qp_iters += a.qp_iters
    b.qp_time += a.qp_time
    b.rejected += a.rejected
    for k, v in a.solvers.items():
        b.solvers[k] = b.solvers.get(k, 0) + v
    return b

"""Repair: the projection, then non-local starts where the projection alone does not certify.

The projection (``planners.projection.project``) is local: where the input threads agents
through gaps that cannot hold them all at once (a cluster of cylinders, two agents meeting in
one passage), every iterate derived from the input can stall in the same local minimum. A
repair tries, in order, until one certifies:

1. ``input`` (or ``warm``): the projection from the input itself (or the previous result);
2. ``rerouted``: the agents still inside a cylinder, and those whose input lies deep in a
   cluster of cylinders, moved onto free paths on their input's side (``reroute.reroute``),
   then, for those still stuck, onto their shortest free paths (another homotopy class);
3. ``prioritized``: a prioritized plan (``planners.classical.prioritized``, feasible by
   construction, usually in another homotopy class), pulled towards the input by the Newton
   ALM with a large initial penalty, so that the first inner problems keep its side of every
   obstacle (PULL_RHO0S, tried in turn); if no pull certifies, the prioritized plan itself.

Where a start about to be projected in stage 2 — the local try's result (or the input,
where the local try was skipped), then the first re-routed start — is a crowd (``crowd``:
its robots overlap more than ``RepairPolicy.crowd_partners`` others each on average), the
prioritized plan of stage 3 is made there and then, and it is not pulled. Stage 2 then goes
on, with that plan in hand where it certified, and in a crowd it is always one re-routed try
within ``RepairPolicy.crowd_reroute_outer`` outer iterations, whether or not the prioritized
plan came: if it certifies it is the result (it keeps the input's routes, nearer X), else the
prioritized plan where there is one. That try is made only where the estimated work of its
re-route search (``RepairPolicy.crowd_search_work``, where the crowd was seen before the
search) and of its projection (``RepairPolicy.crowd_reroute_work``) are within their limits;
else it stops at the first part over its limit. ``planners.crowd`` has the measure, the work
estimates and why. Only where a re-route runs (cylinders or boxes). The certificate's
``extra["repair"]`` records the counts, the limits, the work estimates, where the crowd was
seen, whether the try was skipped and the order taken.

Where no start certifies, the result is the least violated plan the repair saw: the local
try's result, each re-routed projection, a re-routed start made but not projected before the
limit or a crowd's work limit (judged as it is), and the input as given, so it is never
more violated than the input
(``RepairPolicy.judge_unprojected`` off: the projections only);
``extra["repair"]["seen"]`` lists each as ``[start, projected, violation]`` (``projected``
false for a plan judged as it is), and a result judged as it is says so in its ``reason``.
In a crowd, a prioritized plan that did not finish (its restart budget spent, or the hard
stop) leaves only the one short re-routed try above; elsewhere it comes after the re-routed
starts anyway.

Each stage is a projection of the same target X, so every result is still as near to X as
the stage's start allows; the result's certificate names the start it came from
(``Certificate.start``) and lists every attempt (``Certificate.attempts``). Stages 2 and 3
change routes: a caller that needs the input's own neighbourhood reads ``start``.

For ``hybrid`` (the Newton ALM, then IPOPT where it fails) the Newton ALM runs every stage
and IPOPT, the slower, projects the input once every stage has failed: the order of the
projection's own hybrid, with the repair's starts in between.

All stages share one hard time limit; the work of each is an iteration budget (the
projection's outer iterations, the prioritized planner's restarts), so a repair gives the
same plan on an idle or a loaded machine unless the limit cuts it (``timed_out``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from pdmsim.margins import plan_margins
from pdmsim.scenario import Scenario
from planners.crowd import (CROWD_PARTNERS, CROWD_REROUTE_OUTER, CROWD_REROUTE_WORK, CROWD_SEARCH_WORK, crowd,
                            crowd_work, overlaps)
from planners.projection.api import (DEFAULT_METHOD, DEFAULT_TIME_LIMIT, Certificate, ProjectionResult,
                                     positions, problem_of, project, scaled, validate_plan)
from planners.projection.methods import supports
from planners.projection.problem import certify
from planners.reroute import boxed_agents, clustered_agents, reroute, search_work, stuck_agents

RESTARTS_PER_AGENT = 2  # new priority orders per agent before the prioritized planner gives up
# (an instance that the local starts cannot solve may be infeasible: do not spend the whole limit)
PULL_RHO0S = (3e3, 1e4)  # initial penalties of the pulls of a prioritized plan (scaled units)


@dataclass(frozen=True)
class RepairPolicy:
    """Which stages run after the local projection, and the local try's budget.

    local_outer: outer iterations of the first (local) projection (None: the method's
    default); a smaller budget gives up on a stalled local try sooner. clustered_outer: the
    local try's budget where the input runs an agent deep through a cluster of cylinders
    (``reroute.clustered_agents``), where it rarely certifies and a re-routed start is at
    hand (None: no special budget). boxed_outer: the same where it runs an agent deep through
    a box (a wall or shelf: the local try from there is spent before re-routing; None: as
    clustered). crowded_share: where more than this share of the agents run deep through
    cylinder clusters, no local try at all (None: no such rule): the local try certifies
    only once every one of them has left its cluster, and it costs a projection of the whole
    plan per outer iteration, while the re-route the repair does next is searched for those
    agents anyway. local_stall: the local try ends early where its violation stalls (None:
    no such rule). crowd_partners: where the robots of the plan the re-route would start
    from overlap more than this many others each on average (``crowd``), the prioritized
    plan is made first, not pulled, and the re-routed starts follow (None: never).
    crowd_reroute_outer: the outer budget of the one re-routed try that follows it then,
    whether or not the prioritized plan certified (None: the method's budget, and both
    re-routed tries). crowd_search_work, crowd_reroute_work: that try is made only where the
    estimated work of its re-route search (``reroute.search_work``; where the crowd was seen
    before the search) and of its projection (``crowd_reroute_outer`` x the overlapping
    segment pairs of the re-routed start, ``crowd_work``) are at most these; else it stops
    there, and a re-routed start made but not projected is judged as it is (None, or
    ``crowd_reroute_outer`` None: no such rule).
    restarts_per_agent: the prioritized planner's new priority orders per agent before it
    gives up (0 or more). judge_unprojected: where nothing certifies, the plans no projection
    ran from (the input as given, a re-routed start left unprojected by the time limit or a
    crowd's work limit) compete with the projections for the least violated (False: only the
    projections, for a caller that goes on from the result and its solver state, such as PDM's
    sampling loop)."""

    reroute: bool = True
    prioritized: bool = True
    local_outer: int | None = None
    local_stall: tuple | None = None  # (k, factor): the local try's stall rule (``project``'s ``stall``)
    clustered_outer: int | None = 20
    boxed_outer: int | None = 0
    crowded_share: float | None = 0.5
    crowd_partners: float | None = CROWD_PARTNERS
    crowd_reroute_outer: int | None = CROWD_REROUTE_OUTER
    crowd_search_work: int | None = CROWD_SEARCH_WORK
    crowd_reroute_work: int | None = CROWD_REROUTE_WORK
    restarts_per_agent: int = RESTARTS_PER_AGENT
    judge_unprojected: bool = True

    def __post_init__(self):
        if self.restarts_per_agent < 0:
            raise ValueError(f"RepairPolicy.restarts_per_agent must be 0 or more, got {self.restarts_per_agent}")
        for name in ("crowd_search_work", "crowd_reroute_work"):
            if getattr(self, name) is not None and getattr(self, name) < 0:
                raise ValueError(f"RepairPolicy.{name} must be 0 or more, got {getattr(self, name)}")


NO_REPAIR = RepairPolicy(reroute=False, prioritized=False)


def repair(scn: Scenario, X, *, method: str = DEFAULT_METHOD, margin: float | None = None,
           warm: ProjectionResult | None = None, real_time: bool = False, seed: int = 0,
           time_limit: float = DEFAULT_TIME_LIMIT, deadline: float | None = None,
           policy: RepairPolicy = RepairPolicy(), units: str = "m", **options) -> ProjectionResult:
    """``project(scn, X, ...)`` (same arguments and result), then, for every sample that it
    leaves uncertified, the repair's non-local starts (module docstring) within the same time
    limit (``time_limit`` seconds or an absolute ``deadline``, a ``time.perf_counter()`` value).
    ``units`` as ``project``'s: positions in metres or in the unit frame, in and out."""
    X = validate_plan(scn, X)
    if not (policy.reroute or policy.prioritized):
        return project(scn, X, method=method, margin=margin, warm=warm, real_time=real_time, seed=seed,
                       time_limit=time_limit, deadline=deadline, max_outer=policy.local_outer, units=units,
                       **options)
    deadline = time.perf_counter() + float(time_limit) if deadline is None else float(deadline)
    # A hybrid's second method is its last resort here too: the first runs from every start,
    # the second from the input once they all failed (it is the slower one).
    stage_method = HYBRID_STAGES[0] if method == "hybrid" else method
    common = dict(method=stage_method, margin=margin, seed=seed, deadline=deadline, units=units, **options)
    res = project(scn, X, warm=warm, real_time=real_time, stall=None if warm is not None else policy.local_stall,
                  max_outer=_local_budget(scn, X, warm, policy, margin, units), **common)
    if res.feasible:
        return _named(res, method)
    batch = X.ndim == 4
    Xs, P = (X, res.positions.copy()) if batch else (X[None], res.positions[None].copy())
    certs, states = list(res.certificates), list(res.states)
    for k in range(len(Xs)):
        if certs[k].feasible:
            continue
        P[k], certs[k], states[k] = _repair_one(scn, Xs[k], P[k], certs[k], states[k], policy, deadline, common)
        if (method == "hybrid" and not certs[k].feasible and time.perf_counter() < deadline
                and supports(HYBRID_STAGES[1], scn)):
            r = project(scn, Xs[k], **{**common, "method": HYBRID_STAGES[1]})
            attempts = certs[k].attempts + r.certificate.attempts
            if r.feasible:
                P[k], states[k] = r.positions, r.states[0]
                certs[k] = replace(r.certificate, attempts=attempts, time_s=certs[k].time_s + r.certificate.time_s)
            else:
                certs[k] = replace(certs[k], attempts=attempts, timed_out=certs[k].timed_out or r.timed_out)
    return _named(ProjectionResult(P if batch else P[0], certs if batch else certs[0],
                                   all(c.feasible for c in certs), states, units), method)


def _local_budget(scn: Scenario, X: np.ndarray, warm, policy: RepairPolicy, margin, units: str) -> int | None:
    """The local try's outer budget: ``clustered_outer`` where a cold input has an agent deep
    in a cylinder cluster or in a box (every sample of a batch is checked; 0 where more than
    ``crowded_share`` of its agents are in clusters), else ``local_outer``."""
    if policy.clustered_outer is None or warm is not None or not (policy.reroute and (scn.n_obstacles or scn.n_boxes)):
        return policy.local_outer
    prob, _ = problem_of(scn, margin)
    for Xk in (X if X.ndim == 4 else X[None]):
        Xs = scaled(prob, Xk, units)
        if policy.boxed_outer is not None and len(boxed_agents(prob, Xs, depth=prob.r.min())):
            return min(policy.local_outer or policy.boxed_outer, policy.boxed_outer)
        n = len(clustered_agents(prob, Xs, depth=prob.r.min()))
        if policy.crowded_share is not None and n > policy.crowded_share * prob.N:
            return 0
        if n:
            return min(policy.local_outer or policy.clustered_outer, policy.clustered_outer)
    return policy.local_outer


HYBRID_STAGES = ("newton", "ipopt")  # ``hybrid``'s two methods (``planners.projection.methods.make``)


def _named(res: ProjectionResult, method: str) -> ProjectionResult:
    """``res`` with every certificate's ``method`` the one the caller asked for."""
    for c in res.certificates:
        c.method = method
    return res


def _repair_one(scn: Scenario, X: np.ndarray, P: np.ndarray, cert: Certificate, state, policy: RepairPolicy,
                deadline: float, common: dict):
    """(positions, Certificate, state) of the repair of one sample X (N, H, 2) whose local
    projection P with ``cert`` did not certify (positions in ``common["units"]``). Where no
    start certifies, the result is the least violated plan seen (``least_violated``), and its
    certificate names its start."""
    t0 = time.perf_counter() - cert.time_s
    attempts = list(cert.attempts)
    prob, _ = problem_of(scn, common["margin"])
    units = common["units"]
    Xs = scaled(prob, X, units)
    tried = [(P, cert, state)]  # every projection's (positions, Certificate, state), in order

    def expired() -> bool:
        return time.perf_counter() >= deadline

    last = scaled(prob, P, units)
    X_m = X if units == "m" else prob.to_metres(X)  # [m] the target, for plans no projection made
    cut_starts = []  # re-routed starts (scaled) made but not projected (the time limit, a crowd's work budget)
    can_reroute = policy.reroute and bool(scn.n_obstacles or scn.n_boxes)
    # the crowd rule needs a re-route to put the prioritized plan before
    watch_crowd = can_reroute and policy.prioritized and policy.crowd_partners is not None
    record = {"crowd_limit": policy.crowd_partners, "order": ["rerouted", "prioritized"]}
    crowd_plan = None  # the prioritized plan made where a start was a crowd ("crowd_at" in record)

    def crowd_check(Y: np.ndarray, where: str) -> None:
        """Make the prioritized plan now where Y, the start about to be projected, is a crowd
        (each of the two starts checked once: the local try's result, the first re-routed)."""
        nonlocal crowd_plan
        if not watch_crowd or "crowd_at" in record or where in record:
            return
        record[where] = round(crowd(prob, Y), 3)
        if record[where] > policy.crowd_partners:
            record.update(order=["prioritized", "rerouted"], crowd_at=where)
            crowd_plan = prioritized()

    def within(key: str, work, limit: int | None, what: str) -> bool:
        """In a crowd, record a part of the re-routed try's estimated work (``key``; ``work()``
        counts it) and its limit; False (the try skipped) where it is over the limit."""
        if limit is None or "crowd_at" not in record or policy.crowd_reroute_outer is None:
            return True
        work = int(work())
        record.update({key: work, key + "_limit": int(limit)})
        if work <= limit:
            return True
        record.update(order=["prioritized"], crowd_try=f"skipped: {what} over its work limit")
        return False

    def try_skipped() -> bool:
        return "crowd_try" in record

    def done(r: ProjectionResult, **change):
        c = replace(r.certificate, attempts=attempts, time_s=time.perf_counter() - t0,
                    extra={**r.certificate.extra, "repair": record}, **change)
        return r.positions, c, r.states[0]

    def rerouted():
        """The re-routed starts: a certified result, else None (each projection kept in ``tried``)."""
        if not can_reroute:
            return None
        Y = last
        agents = np.union1d(stuck_agents(prob, Y), clustered_agents(prob, Xs, depth=prob.r.min()))
        for keep_side in (True, False):  # the input's side of every cylinder, then the shortest way
            if not len(agents) or expired():
                break
            if not within("crowd_search_work", lambda: search_work(prob, agents), policy.crowd_search_work,
                          "the re-route search is"):
                break
            Y0 = reroute(prob, Y, agents, Xs, keep_side=keep_side, deadline=deadline)
            crowd_check(Y0, "crowd_rerouted")
            if expired() or not within("crowd_work", lambda: crowd_work(policy.crowd_reroute_outer,
                                                                         overlaps(prob, Y0)[1]),
                                       policy.crowd_reroute_work, "its projection is"):
                cut_starts.append(Y0)  # a plan seen all the same: judged as it is where nothing certifies
                break
            budget = policy.crowd_reroute_outer if "crowd_at" in record else None
            kw = common if budget is None else {**common, "max_outer": budget}
            r = project(scn, X, init=positions(prob, Y0, units), init_kind="rerouted", **kw)
            attempts.extend(r.certificate.attempts)
            if r.feasible:
                return done(r)
            tried.append((r.positions, r.certificate, r.states[0]))
            if budget is not None:  # a crowd (its prioritized plan tried first, made or not): one try only
                break
            Y = scaled(prob, r.positions, units)
            agents = stuck_agents(prob, Y)
        return None

    def prioritized():
        """A certified prioritized plan (Yq scaled, Q [m], violation, margins (N, H)), else None."""
        if not policy.prioritized or expired():
            return None
        from planners.classical.prioritized import plan_prioritized

        pp = plan_prioritized(scn, seed=common["seed"], margin=prob.margins, time_limit=deadline - time.perf_counter(),
                              max_restarts=policy.restarts_per_agent * prob.N)
        Yq = prob.pin(prob.to_scaled(pp.trajectories)) if pp.solved else None
        Q = None if Yq is None else prob.plan(Yq)  # [m]
        # trust only the referee, not the planner's own test
        feas, viol, M = (False, np.inf, None) if Q is None else finished_verdict(scn, Q, common["margin"])
        attempts.append({"start": "prioritized", "method": "pp", "certified": feas, "outer": 0, "inner": 0,
                         "timed_out": not pp.solved and expired(),
                         **({} if feas else {"reason": pp.stats.get("reason", "not certified")})})
        return (Yq, Q, viol, M) if feas else None

    def pulled(plan):
        """The pulls of a prioritized plan towards X: a certified result, else None."""
        pull = {**common, "method": "newton"}
        pull.pop("qp_solver", None)
        for rho0 in PULL_RHO0S:
            r = project(scn, X, init=positions(prob, plan[0], units), init_kind="prioritized", rho0=rho0, **pull)
            attempts.extend(r.certificate.attempts)
            if r.feasible:
                return done(r, method=cert.method, reason="feasible (pulled from a prioritized plan)")
            if expired():
                break
        return None

    def as_result(plan, reason: str):
        """The prioritized plan itself as the repair's result."""
        Yq, Q, viol, M = plan
        # no projection made it: no iterations, and none of the local try's solver details
        c = replace(cert, converged=False, feasible=True, max_violation=viol, start="prioritized",
                    outer_iterations=0, inner_iterations=0, margin_applied=min(cert.margin_applied, float(M.min())),
                    distance=float(np.linalg.norm(Q - X_m)),
                    attempts=attempts, timed_out=expired(), time_s=time.perf_counter() - t0,
                    extra={"seed": common["seed"], "repair": record}, reason=reason)
        return positions(prob, Yq, units), c, None

    def judged(Y: np.ndarray, kind: str, what: str):
        """A plan Y (scaled) that no projection ran from, judged as it is (positions, Certificate,
        None); ``what`` names it in the reason. Of the local try's certificate only what holds
        for any plan of this problem is kept (the seed, the margins), no solver details."""
        Q = prob.plan(Y)  # [m]
        feas, viol = prob.verdict(Q)
        c = replace(cert, converged=False, feasible=feas, max_violation=viol, start=kind, outer_iterations=0,
                    inner_iterations=0, distance=float(np.linalg.norm(Q - X_m)),
                    reason=f"{what} (no projection ran from it)", extra={"seed": common["seed"]})
        return positions(prob, Y, units), c, None

    def least_violated():
        """Where no start certified: the least violated plan seen (module docstring), the input
        included (unless ``policy.judge_unprojected`` is off), so never more violated than it;
        ``record["seen"]`` lists them in order."""
        unprojected = ([judged(Y, "rerouted", "a re-routed start as made") for Y in cut_starts]
                       + [judged(Xs, "input", "the input as given")]) if policy.judge_unprojected else []
        projected = [True] * len(tried) + [False] * len(unprojected)
        seen = tried + unprojected
        record["seen"] = [[c.start, p, c.max_violation] for (_, c, _), p in zip(seen, projected)]
        # the first of equals: a projection; a NaN violation never wins
        P, c, s = min(seen, key=lambda plan: np.inf if np.isnan(plan[1].max_violation) else plan[1].max_violation)
        return P, replace(c, attempts=attempts, time_s=time.perf_counter() - t0, timed_out=c.timed_out or expired(),
                          extra={**c.extra, "repair": record}), s

    crowd_check(last, "crowd_start")
    out = rerouted()
    if out is not None:
        return out
    if "crowd_at" in record:  # a crowd: the prioritized plan as it came, not pulled
        if crowd_plan is not None:
            why = ("its re-routed try was over a work limit" if try_skipped()
                   else "the re-routed starts did not certify")
            return as_result(crowd_plan, f"feasible (a prioritized plan; in a crowd {why})")
    else:
        plan = prioritized()
        if plan is not None:
            out = pulled(plan)
            if out is not None:
                return out
            return as_result(plan, "feasible (a prioritized plan; the pull towards the input stalled)")
    return least_violated()


def finished_verdict(scn: Scenario, Q: np.ndarray, margin=None) -> tuple[bool, float, np.ndarray]:
    """(feasible, worst violation [m], margins (N, H) [m]) of a finished plan Q (N, H, 2) [m]
    by the referee with the margins of its own rests (``pdmsim.margins.plan_margins``;
    ``margin`` as ``repair``'s): a prioritized plan may wait at an endpoint that cannot hold
    the full margin, which the projection's plan-independent margins do not allow, and such a
    plan runs without contact all the same. Never more lenient than those margins elsewhere."""
    M = plan_margins(scn, Q, margin)
    feas, viol = certify(scn, M, Q)
    return feas, viol, M

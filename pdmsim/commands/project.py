"""``pdmsim project``: repair a plan into the nearest feasible one the projection finds."""
from __future__ import annotations

import numpy as np

from pdmsim.errors import InputError

from . import common

NAME = "project"
HELP = "repair a plan: the nearest feasible one"
EXITS_AT_ONCE = True  # pdmsim.cli: no interpreter teardown after the plan is written
MAX_MARGIN_M = 1e3  # the parser's bound; the workspace sets the real one (check_room)


def add_arguments(p) -> None:
    from planners.projection.api import DEFAULT_TIME_LIMIT, METHODS, QP_SOLVERS

    p.description = ("Project a plan onto the feasible set (the nearest feasible plan, radii "
                     "inflated by --margin) and write it. The exit status is check's verdict on "
                     "the written plan.")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.json)")
    p.add_argument("plan", metavar="PLAN", help="plan file to repair (.json)")
    p.add_argument("--method", choices=METHODS, default=None,
                   help="hybrid (default: newton, then ipopt where it fails), newton (fast), "
                        "alm (the paper's), scp, ipopt (exact, slow)")
    p.add_argument("--margin", type=common.float_in(0.0, MAX_MARGIN_M, "margin"), default=None,
                   metavar="M",
                   help="metres added to every agent radius; radius + margin must be less than "
                        "half the workspace's smaller side (default: the tracker's error bound, "
                        "min(amax*dt, 2*vmax)*dt/8 + 0.1 mm: 2.6 mm for the generated robots)")
    p.add_argument("--qp-solver", choices=QP_SOLVERS, default=None,
                   help="inner QP solver of --method alm and scp: clarabel (default) or proxqp (the "
                        "paper's; its sparse solver can hang on a QP, and the projection then ends "
                        "at --time-limit)")
    p.add_argument("--time-limit", type=common.time_limit, default=None, metavar="S",
                   help=f"seconds the whole command may take, a hard stop counted from its start "
                        f"(reading the files included; default: {DEFAULT_TIME_LIMIT:g}). The "
                        f"projection and its repair stop early enough for the check and the writing "
                        f"of the plan to end within it (only the step running at the stop, such as "
                        f"one Newton step, runs past it); the best plan found by then is written "
                        f"and marked timed_out")
    p.add_argument("--no-repair", action="store_true",
                   help="the projection alone, from the input: no re-routed or prioritized start "
                        "where it does not certify (the default repairs; the certificate's start "
                        "and attempts say which start the plan came from)")
    p.add_argument("--seed", type=common.seed, default=0,
                   help="recorded in the certificate (the methods are deterministic; default: 0)")
    common.out_option(p, "plan file to write (.json)")
    common.progress_option(p)
    common.examples(p, "pdmsim generate obstacle-dense --seed 3 -o scenario.json",
                    "pdmsim plan scenario.json --method straight -o straight.json",
                    "pdmsim project scenario.json straight.json -o repaired.json",
                    "pdmsim project scenario.json straight.json --margin 0.005 -o wide_margin.json")


def check_room(scn, margin: float | None, scenario_path: str) -> None:
    """Refuse margins that leave an agent's inflated disc no room in the workspace: its box
    bounds would cross (lower above upper), which no projection can solve."""
    from pdmsim.margins import tracking_margins

    m = np.full(scn.n_agents, margin) if margin is not None else tracking_margins(scn)
    half = float(np.min(scn.workspace[1] - scn.workspace[0])) / 2
    bad = np.flatnonzero(scn.radii + m >= half)
    if bad.size:
        i = int(bad[0])
        where = ("--margin" if margin is not None else
                 f"{scenario_path}: dt: the tracker's margin for dt = {scn.dt:g} s")
        raise InputError(f"{where}: {m[i]:.4g} m on agent {i}'s radius {scn.radii[i]:.4g} m leaves "
                         f"it no room: radius + margin must be less than half the workspace's "
                         f"smaller side ({half:.4g} m)")


def run(a) -> int:
    from planners.projection.api import DEFAULT_METHOD, DEFAULT_TIME_LIMIT
    from planners.projection.methods import OBSTACLE_KINDS
    from planners.repair import NO_REPAIR, RepairPolicy, repair

    from pdmsim.constraints import check
    from pdmsim.obstacle_kinds import require_obstacle_kinds
    from pdmsim.plan import Plan, save_plan
    from pdmsim.progress import spinner

    common.output(a.out, a.scenario)  # the plan itself may be repaired in place
    scn, pl = common.load_pair(a.scenario, a.plan)
    check_room(scn, a.margin, a.scenario)
    boxes, movers = OBSTACLE_KINDS[a.method or DEFAULT_METHOD]  # the kinds the method has rows for
    require_obstacle_kinds(scn, f"project --method {a.method or DEFAULT_METHOD}", boxes=boxes, movers=movers)
    from planners.stop import deadline_of, repair_stop

    kwargs = {k: v for k, v in (("method", a.method), ("qp_solver", a.qp_solver)) if v is not None}
    limit = DEFAULT_TIME_LIMIT if a.time_limit is None else a.time_limit
    # the repair's stop: the command's, less the repair's own judging and the command's check and writing
    deadline = repair_stop(deadline_of(limit, common.started(a)) - common.after_plan_seconds(scn), scn)
    with spinner(f"project ({a.method or DEFAULT_METHOD})", enabled=not a.no_progress):
        res = repair(scn, pl.trajectories, margin=a.margin, seed=a.seed, deadline=deadline,
                     policy=NO_REPAIR if a.no_repair else RepairPolicy(), **kwargs)
    cert = res.certificate.to_dict()
    common.require_finite(res.positions, f"projection {cert['method']}")
    report = check(scn, res.positions)  # the referee's verdict on what is written
    info = {"source_method": pl.method, "feasible": report.feasible,
            "feasible_with_margin": bool(res.feasible), "certificate": cert}
    save_plan(Plan(scn.name, f"project-{cert['method']}", scn.dt, res.positions, info), a.out)
    print(f"wrote {a.out}: {'feasible' if report.feasible else 'INFEASIBLE'} (check), "
          f"|Y - X| = {cert['distance']:.4g} m, {cert['time_s']:.3f} s, {cert['method']}")
    capped = (f" (down to {cert['margin_applied']:.3g} m near endpoints that cannot hold it)"
              if cert["margin_applied"] < cert["margin"] else "")
    print(f"with the margin {cert['margin']:.3g} m on every radius{capped}: "
          f"{'feasible' if res.feasible else 'NOT feasible'}, max violation {cert['max_violation']:.3g} m"
          + (f" ({cert['reason']})" if cert.get("reason") and not res.feasible else ""))
    if res.timed_out:
        print(f"stopped at the time limit ({limit:g} s): "
              f"the plan written is the best found by then")
    if cert["start"] != "input":
        print(f"from a {cert['start']} start (the projection from the input did not certify; "
              f"--no-repair keeps to it)")
    return 0 if report.feasible else 1

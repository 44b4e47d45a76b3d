"""``pdmsim check``: the referee's verdict on a plan, every constraint, continuous time included."""
from __future__ import annotations

from . import common

NAME = "check"
HELP = "check a plan against every constraint"
SHOWN_PROBLEMS = 10  # check lists this many problems, then "...and K more"


def add_arguments(p) -> None:
    p.description = ("Check a plan against every constraint (endpoints, speed and acceleration "
                     "limits, separation from other robots, cylinders and walls at every waypoint "
                     "and between waypoints). Exit 0 feasible, 1 infeasible.")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.json)")
    p.add_argument("plan", metavar="PLAN", help="plan file (.json)")
    p.add_argument("--margins", action="store_true",
                   help="grow every radius by the tracker's error bound, ramped down near a start "
                        "or goal that cannot hold it while the robot rests there (the bench's "
                        "success_margin), so that a feasible plan keeps clear at the tracker's "
                        "worst error in MuJoCo; prints the margins applied")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    common.examples(p, "pdmsim generate obstacle-dense --seed 3 -o scenario.json",
                    "pdmsim plan scenario.json --method pp -o plan.json",
                    "pdmsim check scenario.json plan.json          # exit 0: feasible",
                    "pdmsim check scenario.json plan.json --margins   # with the tracker's margins",
                    "pdmsim plan scenario.json --method straight -o straight.json",
                    "pdmsim check scenario.json straight.json --json   # exit 1: infeasible")


def run(a) -> int:
    from pdmsim.constraints import check
    from pdmsim.margins import plan_margins

    scn, pl = common.load_pair(a.scenario, a.plan)
    P = pl.trajectories
    if a.margins:  # pdmsim.margins.check_with_margins, with the margins kept for the report
        M = plan_margins(scn, P)  # (N, H) [m]
        r = check(scn, P, max_details=SHOWN_PROBLEMS, margins=M)
        margins = {"min": float(M.min()), "max": float(M.max())}
    else:
        r, margins = check(scn, P, max_details=SHOWN_PROBLEMS), None
    if a.json:
        common.print_json(r.to_json() | ({} if margins is None else {"margins": margins}), "check --json")
    else:
        verdict = "feasible" if r.feasible else "INFEASIBLE"
        print(f"{verdict}: violation rate {r.violation_rate:.4g}% "
              f"({sum(r.violations.values())} of {sum(r.constraints.values())}), "
              f"max violation {r.max_violation:.3g} m, continuous collisions {r.continuous_collisions}, "
              f"path length {r.path_length:.4f} m")
        if margins is not None:
            print(f"  radii grown by the tracker's margins: {1e3 * margins['min']:.3g} to "
                  f"{1e3 * margins['max']:.3g} mm (rest-aware); the overlaps below are of the grown discs")
        for line in r.details:
            print(f"  {line}")
        if r.more:
            print(f"  ...and {r.more} more")
    return 0 if r.feasible else 1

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
    p.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    common.examples(p, "pdmsim generate obstacle-dense --seed 3 -o scenario.json",
                    "pdmsim plan scenario.json --method pp -o plan.json",
                    "pdmsim check scenario.json plan.json          # exit 0: feasible",
                    "pdmsim plan scenario.json --method straight -o straight.json",
                    "pdmsim check scenario.json straight.json --json   # exit 1: infeasible")


def run(a) -> int:
    from pdmsim.constraints import check

    scn, pl = common.load_pair(a.scenario, a.plan)
    r = check(scn, pl.trajectories, max_details=SHOWN_PROBLEMS)
    if a.json:
        common.print_json(r.to_json(), "check --json")
    else:
        verdict = "feasible" if r.feasible else "INFEASIBLE"
        print(f"{verdict}: violation rate {r.violation_rate:.4g}% "
              f"({sum(r.violations.values())} of {sum(r.constraints.values())}), "
              f"max violation {r.max_violation:.3g} m, continuous collisions {r.continuous_collisions}, "
              f"path length {r.path_length:.4f} m")
        for line in r.details:
            print(f"  {line}")
        if r.more:
            print(f"  ...and {r.more} more")
    return 0 if r.feasible else 1

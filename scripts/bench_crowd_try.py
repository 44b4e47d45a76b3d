"""What a crowd's re-routed try costs: the re-route search, then its projection to the end of its budget.

    python scripts/bench_crowd_try.py --suite SCALE256 --index 0          # one suite instance
    python scripts/bench_crowd_try.py --agents 64 --seed 0                # agent-dense, 6.25 cylinders/m^2
    python scripts/bench_crowd_try.py --suite SCALE128 --index 0 --json rows.jsonl

The steps are those of ``planners.repair.repair`` on the instance's straight line up to the
crowd's one re-routed try (``newton``, what ``hybrid`` runs there), without the prioritized
plan the repair makes before it and with no work limit: the local try within the repair's
budget, the crowd counts and overlapping segment pairs of its result and of the re-routed start
(``planners.crowd.overlaps``), the re-route search (``reroute.reroute``) of the agents the
repair would move, and the projection from that start within ``--outer`` outer iterations
(the repair's ``planners.crowd.CROWD_REROUTE_OUTER``) under a hard stop of ``--limit``
seconds. Prints one row: the times and CPU times of the search and the projection, its outer
and inner iterations, whether it certified, and the work estimates the repair compares with
``CROWD_SEARCH_WORK`` (the search's; the repair estimates it only where it saw the crowd
before the search) and ``CROWD_REROUTE_WORK`` (the projection's).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pdmsim  # noqa: E402,F401 - pins OpenBLAS to one thread before numpy is loaded

import numpy as np  # noqa: E402

from planners.projection.api import positions, problem_of, project, scaled  # noqa: E402
from planners.crowd import (CROWD_REROUTE_OUTER, CROWD_REROUTE_WORK, CROWD_SEARCH_WORK, crowd_work,  # noqa: E402
                            overlaps)
from planners.repair import RepairPolicy, _local_budget  # noqa: E402
from planners.reroute import clustered_agents, reroute, search_work, stuck_agents  # noqa: E402


def cpu() -> float:
    t = os.times()
    return t.user + t.system


def instance(args):
    """The scenario named by the arguments."""
    if args.suite:
        from pdmsim.bench.suites import load_suite

        return load_suite(args.suite).scenarios[args.index]
    from pdmsim.generators import generate

    side2 = args.agents / 16  # agent-dense: the square's side sqrt(N / 16) m
    return generate("agent-dense", seed=args.seed, n_agents=args.agents, n_obstacles=round(6.25 * side2))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", help="a suite of assets/suites (with --index)")
    ap.add_argument("--index", type=int, default=0)
    ap.add_argument("--agents", type=int, default=64, help="without --suite: agent-dense with this many robots")
    ap.add_argument("--seed", type=int, default=0, help="without --suite: the generator's seed")
    ap.add_argument("--outer", type=int, default=CROWD_REROUTE_OUTER, help="the try's outer budget")
    ap.add_argument("--limit", type=float, default=590.0, help="hard stop of the whole run [s]")
    ap.add_argument("--json", type=Path, help="append the row to this file (one JSON object a line)")
    args = ap.parse_args(argv)
    scn = instance(args)
    deadline = time.perf_counter() + args.limit
    X = scn.straight_line()
    prob, _ = problem_of(scn, None)
    local = project(scn, X, method="newton", max_outer=_local_budget(scn, X, None, RepairPolicy(), None, "m"),
                    deadline=deadline)
    last, Xs = scaled(prob, local.positions, "m"), scaled(prob, X, "m")
    agents = np.union1d(stuck_agents(prob, last), clustered_agents(prob, Xs, depth=prob.r.min()))
    search_estimate = search_work(prob, agents)  # builds the grid, outside the timed search
    t, c = time.perf_counter(), cpu()
    Y0 = reroute(prob, last, agents, Xs, keep_side=True, deadline=deadline)
    search_s, search_cpu = time.perf_counter() - t, cpu() - c
    (p0, s0), (p1, s1) = overlaps(prob, last), overlaps(prob, Y0)
    t, c = time.perf_counter(), cpu()
    r = project(scn, X, init=positions(prob, Y0, "m"), init_kind="rerouted", method="newton", max_outer=args.outer,
                deadline=deadline)
    cert = r.certificate
    limit = RepairPolicy().crowd_partners
    at = "crowd_start" if p0 > limit else "crowd_rerouted" if p1 > limit else None
    row = {"instance": scn.name, "agents": scn.n_agents, "local_outer": local.certificate.outer_iterations,
           "crowd_start": round(p0, 2), "segments_start": s0, "crowd_rerouted": round(p1, 2), "segments_rerouted": s1,
           "crowd_at": at,
           "search_work": search_estimate, "search_work_limit": CROWD_SEARCH_WORK,
           "work": crowd_work(args.outer, s1), "work_limit": CROWD_REROUTE_WORK,
           "rerouted_agents": len(agents), "search_s": round(search_s, 1), "search_cpu_s": round(search_cpu, 1),
           "outer": cert.outer_iterations, "inner": cert.inner_iterations,
           "try_s": round(time.perf_counter() - t, 1), "try_cpu_s": round(cpu() - c, 1),
           "certified": bool(r.feasible), "max_violation_m": cert.max_violation, "timed_out": cert.timed_out,
           "load": os.getloadavg()[0]}
    print(json.dumps(row))
    if args.json:
        with open(args.json, "a") as f:
            f.write(json.dumps(row) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Regenerate the golden contact set in tests/golden/ on purpose, printing what changed.

    python scripts/make_golden.py            # re-execute the stored plans, plan missing ones
    python scripts/make_golden.py --replan   # plan every case again with its method
    python scripts/make_golden.py --check    # print the differences, write nothing (exit 1 if any)

Cases: the instances ``CASES`` of the benchmark suites, each with every method of
``METHODS`` that is available in this checkout (an unavailable one, e.g. the diffusion
planners before they are built, is listed and skipped; once it is available the next run plans
it and adds its cases). Stored plans are kept unless ``--replan``, so a change to the tracker or
to contact accounting shows up as changed expectations of the *same* plans. Plans use the seed
the benchmark gives instance k (``instance_seed(0, k)``).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pdmsim.bench.runner import plan_method  # noqa: E402
from pdmsim.bench.suites import load_suite  # noqa: E402
from pdmsim.constraints import check  # noqa: E402
from pdmsim.dataset import instance_seed  # noqa: E402
from pdmsim.errors import InputError  # noqa: E402
from pdmsim.golden import (GOLDEN_DIR, compare, execute_case, load_golden,  # noqa: E402
                           save_golden)
from pdmsim.margins import check_with_margins  # noqa: E402
from planners.registry import bench_methods  # noqa: E402

# (suite, instance index): small instances of every family, so the test stays fast
CASES = (("NC1", 0), ("NC2", 0), ("OD1", 0), ("OD2", 1), ("AS1", 0), ("CS16", 0))
METHODS = bench_methods()  # the benchmark's default methods, from the planner registry


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=GOLDEN_DIR)
    ap.add_argument("--replan", action="store_true", help="plan every case again")
    ap.add_argument("--check", action="store_true", help="print the differences, write nothing")
    args = ap.parse_args(argv)
    try:
        old_cases, _, old_plans = load_golden(args.out)
    except (InputError, FileNotFoundError):
        old_cases, old_plans = [], {}
    old = {c["id"]: c for c in old_cases}
    cases, scenarios, plans, changes, unavailable = [], {}, {}, [], {}
    for suite_name, k in CASES:
        scn = load_suite(suite_name).scenarios[k]
        scenarios[scn.name] = scn
        for method in METHODS:
            cid = f"{scn.name}/{method}"
            if method in unavailable:
                continue
            if cid in old_plans and not args.replan:
                traj = old_plans[cid]
            else:
                try:
                    traj, _ = plan_method(method, scn, instance_seed(0, k))
                except (InputError, ImportError) as err:
                    unavailable[method] = str(err)
                    continue
                if traj is None:
                    print(f"{cid}: {method} found no plan; case left out", file=sys.stderr)
                    continue
            case = {"id": cid, "instance": scn.name, "suite": suite_name, "index": k, "method": method,
                    "feasible": check(scn, traj).feasible,
                    "feasible_margin": check_with_margins(scn, traj).feasible}
            case["expected"] = execute_case(scn, traj)
            if cid in old:
                changes += compare(cid, old[cid]["expected"], case["expected"])
            else:
                changes.append(f"{cid}: new case, {case['expected']['contacts']} contact events")
            cases.append(case)
            plans[cid] = traj
    for cid in sorted(old.keys() - {c["id"] for c in cases}):
        changes.append(f"{cid}: case removed")
    for m, why in unavailable.items():
        print(f"skipped {m}: {why}", file=sys.stderr)
    for line in changes:
        print(line)
    print(f"{len(cases)} cases, {len(changes)} changes"
          + (" (check only: nothing written)" if args.check else f"; written to {args.out}"))
    if args.check:
        return 1 if changes else 0
    save_golden(cases, scenarios, plans, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The ORCA peer's time horizon and sub-steps, on training-range seeds (none in a suite).

    python scripts/sweep_orca.py

For 6 instances (generator seeds 1000-1005) of each family prints, per (time horizon in radii,
sub-steps per dt): plans feasible with the given radii, % of goals reached, and continuous
collisions (docs/benchmark.md quotes the table).
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import planners.classical.orca as orca  # noqa: E402
from pdmsim.constraints import check  # noqa: E402
from pdmsim.generators import generate  # noqa: E402

FAMILIES = (("narrow-corridor", 4, None), ("obstacle-dense", 4, 20), ("agent-dense", 16, 4),
            ("agent-dense", 32, 4), ("circle-swap", 16, 0), ("agent-dense", 64, 0))
SEEDS = range(1000, 1006)


def main() -> int:
    scns = {f"{f} {n}": [generate(f, seed=s, n_agents=n, n_obstacles=m) for s in SEEDS]
            for f, n, m in FAMILIES}
    print("| tau [radii], sub-steps | " + " | ".join(scns) + " |")
    for radii in (10.0, 20.0, 40.0):
        for sub in (1, 10):
            orca.HORIZON_RADII = radii
            cells = []
            for ss in scns.values():
                feas = goals = agents = cc = 0
                for scn in ss:
                    r = orca.plan_orca(scn, seed=0, substeps=sub)
                    rep = check(scn, r.trajectories)
                    feas += rep.feasible
                    goals += int(r.reached.sum())
                    agents += scn.n_agents
                    cc += rep.continuous_collisions
                cells.append(f"{feas}, {100 * goals / agents:.0f} %, {cc}")
            print(f"| {radii:g}, {sub} | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

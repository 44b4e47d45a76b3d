"""Peak memory of the referee (``pdmsim.constraints.check``) on a large team.

    python scripts/bench_check_memory.py [--agents 1000] [--horizon 64] [--obstacles 20] [--margins]

N agents on a grid (density of the agent-dense family: the side grows as sqrt(N)) cross
to a shuffled grid with noise, so the plan has near pairs and violations. Prints the peak
resident memory of the process before and after ``check`` (MiB, from getrusage) and the
time ``check`` took. ``--margins``: the check with the per-waypoint margins
(``pdmsim.margins.resolve_margins``, the tracker's bound, capped near endpoints that cannot
hold it), resolved before the first memory reading.
"""
from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=1000)
    ap.add_argument("--horizon", type=int, default=64)
    ap.add_argument("--obstacles", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--margins", action="store_true", help="check with the per-waypoint margins")
    a = ap.parse_args()

    from pdmsim.constraints import check
    from pdmsim.scenario import Scenario

    rng = np.random.default_rng(a.seed)
    side = int(np.ceil(np.sqrt(a.agents)))
    pitch = 0.12
    grid = (np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:a.agents]
            * pitch + 0.1)
    L = side * pitch + 0.2
    goals = grid[rng.permutation(a.agents)]
    scn = Scenario(name="mem", family="bench", workspace=np.array([[0.0, 0.0], [L, L]]),
                   horizon=a.horizon, dt=0.1, starts=grid, goals=goals,
                   radii=np.full(a.agents, 0.025), vmax=np.full(a.agents, 2.0 * L),
                   obstacle_centers=rng.uniform(0, L, (a.obstacles, 2)),
                   obstacle_radii=np.full(a.obstacles, 0.01))
    P = scn.straight_line() + rng.normal(0, 0.01, (a.agents, a.horizon, 2))
    P[:, 0], P[:, -1] = scn.starts, scn.goals
    margins = None
    if a.margins:
        from pdmsim.margins import resolve_margins
        margins = resolve_margins(scn)
    before = peak_mib()
    t0 = time.perf_counter()
    r = check(scn, P, margins=margins)
    dt = time.perf_counter() - t0
    print(f"agents {a.agents}, horizon {a.horizon}, obstacles {a.obstacles}"
          f"{', per-waypoint margins' if a.margins else ''}: "
          f"peak RSS {before:.0f} MiB before check, {peak_mib():.0f} MiB after; "
          f"check {dt:.2f} s; violations {sum(r.violations.values())}, "
          f"continuous collisions {r.continuous_collisions}")


if __name__ == "__main__":
    main()

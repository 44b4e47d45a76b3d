"""The projection on kinds of instance that no test or benchmark uses, one run.

Generated instances (obstacle-dense with 20 and 45 cylinders, circle swaps, corridors,
agent-dense maps) are transformed into variants a user may bring: the whole world scaled
(x0.3, x4: lengths and speeds together), shifted away from the origin, re-timed (H = 32 or
128 waypoints over the same duration), and heterogeneous (radii x0.6-1.4, vmax x0.9-1.6 per
agent). Each is projected from a noisy straight line (noise 1.2 radii) with margin 0.
Per variant: success (``check`` passes, continuous time included), soundness (the
certificate's verdict is the referee's; any disagreement is a bug), the median time, and
how many failures have an agent with no free path even alone (``pdmsim.solvability``'s
grid test: such an instance is infeasible, up to a cell's error).

    python scripts/sweep_variants.py                    # hybrid, 2 seeds per base
    python scripts/sweep_variants.py --method newton --seeds 3
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from pdmsim.constraints import check
from pdmsim.generators import generate
from pdmsim.solvability import single_agent_solvable
from planners.projection import project

BASES = [("obstacle-dense", 4, 20), ("obstacle-dense", 8, 20), ("obstacle-dense", 6, 45), ("circle-swap", 8, 0),
         ("narrow-corridor", 4, None), ("agent-dense", 16, None)]


def scaled(s, k):
    return dataclasses.replace(s, workspace=s.workspace * k, starts=s.starts * k, goals=s.goals * k,
                               radii=s.radii * k, vmax=s.vmax * k, obstacle_centers=s.obstacle_centers * k,
                               obstacle_radii=s.obstacle_radii * k)


def shifted(s, d):
    d = np.asarray(d, float)
    return dataclasses.replace(s, workspace=s.workspace + d, starts=s.starts + d, goals=s.goals + d,
                               obstacle_centers=s.obstacle_centers + d)


def retimed(s, H):
    return dataclasses.replace(s, horizon=H, dt=s.dt * (s.horizon - 1) / (H - 1))


def heterogeneous(s, rng):
    n = s.n_agents
    return dataclasses.replace(s, radii=s.radii * rng.uniform(0.6, 1.4, n), vmax=s.vmax * rng.uniform(0.9, 1.6, n))


VARIANTS = {
    "scaled x0.3": lambda s, rng: scaled(s, 0.3),
    "scaled x4": lambda s, rng: scaled(s, 4.0),
    "shifted (+5, -3) m": lambda s, rng: shifted(s, (5.0, -3.0)),
    "H = 32": lambda s, rng: retimed(s, 32),
    "H = 128": lambda s, rng: retimed(s, 128),
    "heterogeneous": heterogeneous,
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--method", default="hybrid")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--time-limit", type=float, default=20.0)
    args = ap.parse_args()
    table = ["| variant | instances | success | sound | median time [s] | failures without a lone path |",
             "|---|---|---|---|---|---|"]
    for name, make in VARIANTS.items():
        ok = sound = lone = 0
        times = []
        for family, n, m in BASES:
            for seed in range(args.seeds):
                rng = np.random.default_rng(seed)
                scn = make(generate(family, 50 + seed, n_agents=n, n_obstacles=m), rng).validate(source=name)
                noise = 1.2 * float(scn.radii.mean())
                X = scn.straight_line() + rng.normal(0.0, noise, (scn.n_agents, scn.horizon, 2))
                t0 = time.perf_counter()
                res = project(scn, X, method=args.method, margin=0.0, time_limit=args.time_limit)
                times.append(time.perf_counter() - t0)
                feasible = bool(check(scn, res.positions).feasible)
                ok += feasible
                sound += res.feasible == feasible
                if not feasible:
                    lone += not all(single_agent_solvable(scn, i) for i in range(scn.n_agents))
                print(f"  {name} {family} N={n} seed={50 + seed}: {feasible} {times[-1]:.2f}s "
                      f"{res.certificate.reason}", flush=True)
        k = len(times)
        table.append(f"| {name} | {k} | {ok}/{k} | {sound}/{k} | {np.median(times):.2f} | {lone}/{k - ok} |")
    print("\n".join(table))


if __name__ == "__main__":
    main()

"""alm and scp with Clarabel against ProxQP (dense backend up to ``--dense-max-vars`` variables)
as the inner QP solver, on noisy straight lines, each input with both solvers one after the other.

Inputs: obstacle-dense 4 and 8 (20 cylinders), circle-swap 8, narrow-corridor 4, agent-dense
16; seeds ``--seeds`` (alm; scp: the first seed only); noise sigma 0.02 and 0.05 m.
Each run is ``project(scn, X, method=..., time_limit=20, qp_solver=...)``; a JSON line per run
(certified, time, the number and largest size of its QPs, its slowest QP solve) and a summary.

    python scripts/bench_qp_backends.py --method alm --dense-max-vars 100000   # dense always
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

import planners.projection.qp as qp
from pdmsim.generators import generate
from planners.projection import project

CASES = [("obstacle-dense", 4, 20), ("obstacle-dense", 8, 20), ("circle-swap", 8, 0),
         ("narrow-corridor", 4, None), ("agent-dense", 16, None)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="alm", choices=("alm", "scp"))
    ap.add_argument("--dense-max-vars", type=int, default=qp.DENSE_MAX_VARS)
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--time-limit", type=float, default=20.0)
    a = ap.parse_args()
    qp.DENSE_MAX_VARS = a.dense_max_vars  # read at each solve and sent to the guard worker
    solves = []  # (variables, rows, solver, status, seconds) of every QP of the current run
    inner = qp.QPSolver.solve

    def recording(self, H, g, C, l, u, key=None, deadline=float("inf")):
        r = inner(self, H, g, C, l, u, key=key, deadline=deadline)
        solves.append((len(g), len(l), r.solver, r.status, round(r.time_s, 4)))
        return r

    qp.QPSolver.solve = recording
    seeds = [int(s) for s in a.seeds.split(",")]
    seeds = seeds if a.method == "alm" else seeds[:1]
    rows = []
    for fam, n, m in CASES:
        for seed in seeds:
            for sigma in (0.02, 0.05):
                scn = generate(fam, seed, n_agents=n, n_obstacles=m)
                X = scn.straight_line() + np.random.default_rng(1000 + seed).normal(0.0, sigma, (n, scn.horizon, 2))
                for solver in ("clarabel", "proxqp"):
                    solves.clear()
                    t0 = time.perf_counter()
                    r = project(scn, X, method=a.method, time_limit=a.time_limit, qp_solver=solver)
                    row = dict(family=fam, N=n, seed=seed, sigma=sigma, solver=solver, ok=bool(r.feasible),
                               t=round(time.perf_counter() - t0, 3), reason=r.certificate.reason,
                               n_qp=len(solves), max_vars=max((s[0] for s in solves), default=0),
                               slowest=max(solves, key=lambda s: s[4], default=None))
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    for solver in ("clarabel", "proxqp"):
        rs = [r for r in rows if r["solver"] == solver]
        print(f"{a.method} {solver}: {sum(r['ok'] for r in rs)}/{len(rs)} certified, "
              f"mean {np.mean([r['t'] for r in rs]):.1f} s, mean {np.mean([r['n_qp'] for r in rs]):.1f} QPs a run")


if __name__ == "__main__":
    main()

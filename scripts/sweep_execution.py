"""Do feasible plans execute under realistic robot limits? One table, all numbers from this run.

For seeded generated instances (the generators' robots: amax = 4 vmax, motors of 1.5 m amax),
every plan that a planner returns as feasible is executed in MuJoCo (``pdmsim.execute``) and
judged by the verdict of ``pdmsim simulate``: contact, a missed goal, a lost plan (tracking
error beyond the tracker's bound). Planners:

- ``projection``: the default projection (``planners.projection.project``, with the tracker's
  margins) of the straight lines plus Gaussian noise (sigma, seeded), acceleration rows on;
- ``pp``: the prioritized planner (its output fitted to amax);
- ``projection@vel`` / ``pp@vel``: the same planners in the same scenario *without* amax (the
  paper's velocity-only setting, margins of the 8 ms tracker), the plans then executed by the
  realistic robots: how often such plans make contact or are lost.

    python scripts/sweep_execution.py [--cases obstacle-dense:4,narrow-corridor:4,...] [--seeds 3]
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from pdmsim.constraints import check  # noqa: E402
from pdmsim.execute import simulate  # noqa: E402
from pdmsim.generators import generate  # noqa: E402
from planners.classical.prioritized import plan_prioritized  # noqa: E402
from planners.projection import project  # noqa: E402

CASES = "obstacle-dense:4,narrow-corridor:4,circle-swap:8,agent-dense:16,agent-dense:32,agent-dense:64"
PLANNERS = ("projection", "pp", "projection@vel", "pp@vel")


def plan(name: str, scn, X, seed: int, time_limit: float):
    """(trajectories or None) of planner ``name`` in ``scn`` (the @vel variants get ``scn`` without amax)."""
    s = dataclasses.replace(scn, amax=None) if name.endswith("@vel") else scn
    if name.startswith("projection"):
        r = project(s, X, time_limit=time_limit, seed=seed)
        P = r.positions if r.feasible else None
    else:
        r = plan_prioritized(s, seed=seed, time_limit=time_limit)
        P = r.trajectories if r.solved else None
    if P is not None and not check(s, P).feasible:  # the referee of the planner's own setting
        P = None
    return P


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=CASES, help="comma list of FAMILY:N")
    ap.add_argument("--seeds", type=int, default=3, help="instances per case (agent-dense above 16: 1)")
    ap.add_argument("--sigma", type=float, default=0.02)
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds per plan")
    ap.add_argument("--planners", default=",".join(PLANNERS))
    a = ap.parse_args(argv)
    planners = a.planners.split(",")
    rows = {}
    t0 = time.perf_counter()
    for case in a.cases.split(","):
        family, n = case.split(":")
        n = int(n)
        seeds = range(1 if family == "agent-dense" and n > 16 else a.seeds)
        for seed in seeds:
            scn = generate(family, seed, n_agents=n)
            X = scn.straight_line() + np.random.default_rng(1000 + seed).normal(0.0, a.sigma, (n, scn.horizon, 2))
            for name in planners:
                P = plan(name, scn, X, seed, a.time_limit)
                r = rows.setdefault((family, n, name), {"runs": 0, "feasible": 0, "ok": 0, "contact": 0,
                                                        "missed": 0, "lost": 0, "err_ratio": 0.0})
                r["runs"] += 1
                if P is None:
                    print(f"  {family} N={n} seed={seed} {name}: no feasible plan", flush=True)
                    continue
                ex = simulate(scn, P)  # always the realistic robots (scn carries amax)
                r["feasible"] += 1
                r["ok"] += ex.ok
                r["contact"] += ex.contacts > 0
                r["missed"] += ex.goals_reached < n
                r["lost"] += bool(ex.lost.any())
                ratio = float((ex.tracking_errors / ex.tracking_bounds).max())
                r["err_ratio"] = max(r["err_ratio"], ratio)
                print(f"  {family} N={n} seed={seed} {name}: {'ok' if ex.ok else '; '.join(ex.causes)} "
                      f"(error/bound {ratio:.2f}, force {100 * ex.max_force_ratio:.0f}%)", flush=True)
    print()
    print("| family | N | planner | runs | feasible plans | executed ok | with contact | missed goal "
          "| lost plan | max error / bound |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (family, n, name), r in rows.items():
        print(f"| {family} | {n} | {name} | {r['runs']} | {r['feasible']} | {r['ok']} | {r['contact']} | "
              f"{r['missed']} | {r['lost']} | {r['err_ratio']:.2f} |")
    for tag in ("", "@vel"):
        sel = [r for (f, n, name), r in rows.items() if name.endswith("@vel") == bool(tag)]
        feas = sum(r["feasible"] for r in sel)
        bad = sum(r["feasible"] - r["ok"] for r in sel)
        cont = sum(r["contact"] for r in sel)
        lost = sum(r["lost"] for r in sel)
        label = "velocity-only plans" if tag else "plans with the acceleration family"
        if feas:
            print(f"{label}, executed by the realistic robots: {bad} of {feas} fail "
                  f"({100 * bad / feas:.0f}%): {cont} with contact, {lost} lost")
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

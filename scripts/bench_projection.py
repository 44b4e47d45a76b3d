"""Benchmark of the projection P_Omega: ALM (ProxQP) vs SCP (ProxQP) vs IPOPT, one run.

Inputs: straight lines plus Gaussian noise (sigma 0.02 and 0.05 m) on generated instances
(``pdmsim.generators``): obstacle-dense (20 cylinders) for N = 4, 8; agent-dense (4 cylinders
up to 32 agents, none above; workspace side grows with sqrt(N)) for N = 16, 32, 64; plus
circle swaps and narrow corridors. Per method: success (feasible by ``pdmsim.constraints.check``,
continuous time included), median wall time, worst violation, median distance |Y - X|, the
time ratio against IPOPT on the same inputs, and the warm re-projection time after a
sigma = 0.01 perturbation of the result. Prints one markdown table.

    python scripts/bench_projection.py --quick          # a few minutes: N <= 16
    python scripts/bench_projection.py                  # the full table (long)
    python scripts/bench_projection.py --cases agent-dense:32,agent-dense:64 --methods alm --seeds 2
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from pdmsim.constraints import check
from pdmsim.generators import generate
from planners.projection import project

FULL = [("obstacle-dense", 4, 20), ("obstacle-dense", 8, 20), ("agent-dense", 16, None), ("agent-dense", 32, None),
        ("agent-dense", 64, None), ("circle-swap", 8, 0), ("circle-swap", 16, 0), ("narrow-corridor", 4, None)]
QUICK = [("obstacle-dense", 4, 20), ("obstacle-dense", 8, 20), ("circle-swap", 8, 0), ("narrow-corridor", 4, None),
         ("agent-dense", 16, None)]


def run_case(family, n, m, seeds, sigmas, methods, time_limit, margin):
    rows = []
    for sigma in sigmas:
        res = {meth: {"t": [], "ok": [], "viol": [], "dist": [], "warm": []} for meth in methods}
        for seed in seeds:
            scn = generate(family, seed, n_agents=n, n_obstacles=m)
            rng = np.random.default_rng(1000 + seed)
            X = scn.straight_line() + rng.normal(0.0, sigma, (scn.n_agents, scn.horizon, 2))
            for meth in methods:
                t0 = time.perf_counter()
                r = project(scn, X, method=meth, margin=margin, time_limit=time_limit)
                dt = time.perf_counter() - t0
                ok = bool(check(scn, r.positions).feasible and r.feasible)
                d = res[meth]
                d["t"].append(dt), d["ok"].append(ok), d["viol"].append(r.certificate.max_violation)
                d["dist"].append(float(np.linalg.norm(r.positions - X)))
                if ok and meth != "ipopt":
                    X2 = r.positions + rng.normal(0.0, 0.01, X.shape)
                    t1 = time.perf_counter()
                    r2 = project(scn, X2, method=meth, margin=margin, warm=r, time_limit=time_limit)
                    d["warm"].append((time.perf_counter() - t1, bool(r2.feasible)))
                print(f"  {family} N={n} sigma={sigma} seed={seed} {meth}: ok={ok} {dt:.2f}s "
                      f"viol={r.certificate.max_violation:.1e} {r.certificate.reason}", flush=True)
        t_ipopt = np.median(res["ipopt"]["t"]) if "ipopt" in res else np.nan
        for meth in methods:
            d = res[meth]
            warm = [w for w, _ in d["warm"]]
            rows.append({
                "family": family, "N": n, "M": scn.n_obstacles, "sigma": sigma, "method": meth,
                "success": 100.0 * np.mean(d["ok"]), "time": float(np.median(d["t"])),
                "viol": float(np.max(d["viol"])), "dist": float(np.median(d["dist"])),
                "ratio": float(np.median(d["t"]) / t_ipopt) if np.isfinite(t_ipopt) else np.nan,
                "warm": float(np.median(warm)) if warm else np.nan,
                "warm_ok": 100.0 * np.mean([ok for _, ok in d["warm"]]) if warm else np.nan,
            })
    return rows


def table(rows) -> str:
    head = ("| family | N | M | sigma | method | success % | median time [s] | max viol [m] | median dist [m] "
            "| time / IPOPT | warm re-proj [s] | warm / cold | warm success % |")
    out = [head, "|" + "---|" * 13]
    for r in rows:
        wc = r["warm"] / r["time"] if np.isfinite(r["warm"]) else np.nan
        out.append(f"| {r['family']} | {r['N']} | {r['M']} | {r['sigma']} | {r['method']} | {r['success']:.0f} | "
                   f"{r['time']:.2f} | {r['viol']:.1e} | {r['dist']:.3f} | {r['ratio']:.2f} | {r['warm']:.2f} | "
                   f"{wc:.2f} | {r['warm_ok']:.0f} |")
    return "\n".join(out)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="few instances, N <= 16 (a few minutes)")
    ap.add_argument("--seeds", type=int, default=None, help="instances per case (default 2 quick, 5 full)")
    ap.add_argument("--methods", default="alm,scp,ipopt")
    ap.add_argument("--sigmas", default="0.02,0.05")
    ap.add_argument("--time-limit", type=float, default=None, help="seconds per projection (default 20 quick, 120 full)")
    ap.add_argument("--margin", type=float, default=0.0, help="radius inflation [m] (default 0)")
    ap.add_argument("--cases", default=None,
                    help="comma list of FAMILY:N[:M] replacing the preset, e.g. agent-dense:32,agent-dense:64")
    a = ap.parse_args(argv)
    cases = QUICK if a.quick else FULL
    if a.cases:
        cases = [(f, int(n), int(m[0]) if m else None)
                 for f, n, *m in (c.split(":") for c in a.cases.split(","))]
    seeds = range(a.seeds if a.seeds is not None else (1 if a.quick else 5))
    limit = a.time_limit or (20.0 if a.quick else 120.0)
    methods = a.methods.split(",")
    sigmas = [float(s) for s in a.sigmas.split(",")]
    rows = []
    t0 = time.perf_counter()
    for family, n, m in cases:
        rows += run_case(family, n, m, seeds, sigmas, methods, limit, a.margin)
    print()
    print(table(rows))
    print(f"\n{len(list(seeds))} instance(s) per row; total {time.perf_counter() - t0:.0f} s on this machine "
          f"(2 shared CPU cores, loaded by other jobs: timings are pessimistic).")


if __name__ == "__main__":
    main()

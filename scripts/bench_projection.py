"""Benchmark of the projection P_Omega: Newton ALM vs the paper's ALM (ProxQP) vs IPOPT (and SCP), one run.

Inputs: straight lines plus Gaussian noise (sigma 0.02 and 0.05 m) on generated instances
(``pdmsim.generators``): obstacle-dense (20 cylinders) for N = 4, 8; agent-dense (4 cylinders
up to 32 agents, none above; workspace side grows with sqrt(N)) for N = 16, 32, 64; plus
circle swaps and narrow corridors. Each method runs as ``pdmsim project`` does by default: the projection, repaired
(``planners.repair``) where it does not certify; ``--pure`` benchmarks the projection alone.
Per method: success (feasible by ``pdmsim.constraints.check``, continuous time included), the
share solved from the input's own start (``local %``: no re-routed or prioritized start), median wall time, worst violation, median distance |Y - X|, the
time ratio against IPOPT on the same inputs, the median distance ratio against IPOPT where
both succeed, and the warm re-projection after a sigma = 0.01 perturbation of the result:
its time, that time over the first (cold) projection's, and over a cold projection of the
same perturbed input; for ``newton`` and ``hybrid`` also the real-time iteration from the
same start (``project(..., real_time=True)``): its time over the first projection's and its
distance |Y - X| over the exact warm start's. With agent-dense rows at N = 16 and 64 it also
prints each method's growth exponent log(t64 / t16) / log 4 (constant density: the side
grows with sqrt(N)).
Prints markdown tables.

    python scripts/bench_projection.py --quick          # a few minutes: N <= 16
    python scripts/bench_projection.py                  # the full table (long)
    python scripts/bench_projection.py --cases agent-dense:16,agent-dense:32,agent-dense:64 --methods newton
    python scripts/bench_projection.py --quick --methods alm,alm+clarabel,ipopt   # METHOD+QPSOLVER
    python scripts/bench_projection.py --quick --methods hybrid --compare-velocity

The generated robots carry amax (the acceleration family and its rows). ``METHOD@vel`` runs
METHOD on the same input in the same scenario without amax (the paper's velocity-only
setting); ``--compare-velocity`` adds that twin to every method and prints, per method, the
time and distance with the acceleration rows over those without them on the same inputs.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import time

import pdmsim  # noqa: F401 - before numpy: one BLAS thread, as on the command line (pdmsim.threads)
import numpy as np

from pdmsim.constraints import check
from pdmsim.generators import generate
from planners.projection import project as pure_project
from planners.repair import NO_REPAIR, RepairPolicy, repair

FULL = [("obstacle-dense", 4, 20), ("obstacle-dense", 8, 20), ("agent-dense", 16, None), ("agent-dense", 32, None),
        ("agent-dense", 64, None), ("circle-swap", 8, 0), ("circle-swap", 16, 0), ("narrow-corridor", 4, None)]
QUICK = [("obstacle-dense", 4, 20), ("obstacle-dense", 8, 20), ("circle-swap", 8, 0), ("circle-swap", 16, 0),
         ("narrow-corridor", 4, None), ("agent-dense", 16, None)]


def _method(name: str) -> tuple[str, dict]:
    """``project``'s method and options for a benchmark name: ``alm+clarabel`` is the
    ``alm`` with Clarabel as its inner QP solver (a suffix ``@vel``: see the module docstring)."""
    base, _, qp = name.removesuffix("@vel").partition("+")
    return base, ({"qp_solver": qp} if qp else {})


def run_case(family, n, m, seeds, sigmas, methods, time_limit, margin, pure=False):
    def project(scn, X, **kw):  # ``pdmsim project``'s default: the projection, repaired where it fails
        return repair(scn, X, policy=NO_REPAIR if pure else RepairPolicy(), **kw)

    rows = []
    for sigma in sigmas:
        res = {meth: {"t": [], "ok": [], "viol": [], "dist": [], "warm": [], "warm_same": [], "rt": [], "local": []}
               for meth in methods}
        for seed in seeds:
            scn_amax = generate(family, seed, n_agents=n, n_obstacles=m)
            scn_vel = dataclasses.replace(scn_amax, amax=None)
            rng = np.random.default_rng(1000 + seed)
            X = scn_amax.straight_line() + rng.normal(0.0, sigma, (scn_amax.n_agents, scn_amax.horizon, 2))
            for meth in methods:
                base, kw = _method(meth)
                scn = scn_vel if meth.endswith("@vel") else scn_amax
                t0 = time.perf_counter()
                r = project(scn, X, method=base, margin=margin, time_limit=time_limit, **kw)
                dt = time.perf_counter() - t0
                ok = bool(check(scn, r.positions).feasible and r.feasible)
                d = res[meth]
                d["t"].append(dt), d["ok"].append(ok), d["viol"].append(r.certificate.max_violation)
                d["dist"].append(float(np.linalg.norm(r.positions - X)))
                d["local"].append(ok and r.certificate.start == "input")
                if ok and base != "ipopt":
                    X2 = r.positions + np.random.default_rng(2000 + seed).normal(0.0, 0.01, X.shape)
                    t1 = time.perf_counter()
                    r2 = project(scn, X2, method=base, margin=margin, warm=r, time_limit=time_limit, **kw)
                    t_warm = time.perf_counter() - t1
                    t1 = time.perf_counter()
                    project(scn, X2, method=base, margin=margin, time_limit=time_limit, **kw)
                    d["warm"].append((t_warm, bool(r2.feasible), dt))
                    d["warm_same"].append(t_warm / (time.perf_counter() - t1))
                    if base in ("newton", "hybrid"):  # the real-time iteration from the same start
                        t1 = time.perf_counter()
                        r3 = project(scn, X2, method=base, margin=margin, warm=r, real_time=True, time_limit=time_limit)
                        d["rt"].append(((time.perf_counter() - t1) / dt, bool(r3.feasible),
                                        np.linalg.norm(r3.positions - X2) / np.linalg.norm(r2.positions - X2)))
                print(f"  {family} N={n} sigma={sigma} seed={seed} {meth}: ok={ok} {dt:.3f}s "
                      f"viol={r.certificate.max_violation:.1e} start={r.certificate.start} {r.certificate.reason}", flush=True)
        t_ipopt = np.median(res["ipopt"]["t"]) if "ipopt" in res else np.nan
        for meth in methods:
            d = res[meth]
            warm = [w for w, _, _ in d["warm"]]
            both = [a / b for a, b, oa, ob in zip(d["dist"], res["ipopt"]["dist"], d["ok"], res["ipopt"]["ok"])
                    if oa and ob] if "ipopt" in res else []
            rows.append({
                "family": family, "N": n, "M": scn.n_obstacles, "sigma": sigma, "method": meth,
                "success": 100.0 * np.mean(d["ok"]), "local": 100.0 * np.mean(d["local"]),
                "time": float(np.median(d["t"])),
                "viol": float(np.max(d["viol"])), "dist": float(np.median(d["dist"])),
                "ratio": float(np.median(d["t"]) / t_ipopt) if np.isfinite(t_ipopt) else np.nan,
                "dist_ratio": float(np.median(both)) if both else np.nan,
                "warm": float(np.median(warm)) if warm else np.nan,
                "warm_cold": float(np.median([w / c for w, _, c in d["warm"]])) if warm else np.nan,
                "warm_same": float(np.median(d["warm_same"])) if warm else np.nan,
                "warm_ok": 100.0 * np.mean([ok for _, ok, _ in d["warm"]]) if warm else np.nan,
                "rt_cold": float(np.median([t for t, _, _ in d["rt"]])) if d["rt"] else np.nan,
                "rt_dist": float(np.median([q for _, _, q in d["rt"]])) if d["rt"] else np.nan,
                "rt_ok": 100.0 * np.mean([ok for _, ok, _ in d["rt"]]) if d["rt"] else np.nan,
            })
    return rows


def table(rows) -> str:
    head = ("| family | N | M | sigma | method | success % | local % | median time [s] | max viol [m] | median dist [m] "
            "| time / IPOPT | dist / IPOPT | warm re-proj [s] | warm / cold | warm / cold same input | warm success % "
            "| real-time / cold | real-time dist / warm dist | real-time success % |")
    out = [head, "|" + "---|" * 19]
    for r in rows:
        out.append(f"| {r['family']} | {r['N']} | {r['M']} | {r['sigma']} | {r['method']} | {r['success']:.0f} | {r['local']:.0f} | "
                   f"{r['time']:.3f} | {r['viol']:.1e} | {r['dist']:.3f} | {r['ratio']:.3f} | {r['dist_ratio']:.3f} | "
                   f"{r['warm']:.3f} | {r['warm_cold']:.2f} | {r['warm_same']:.2f} | {r['warm_ok']:.0f} | "
                   f"{r['rt_cold']:.2f} | {r['rt_dist']:.3f} | {r['rt_ok']:.0f} |")
    return "\n".join(out)


def growth(rows) -> str:
    """Per method and sigma: log(t64 / t16) / log 4 on the agent-dense rows (constant density)."""
    out = []
    for meth in dict.fromkeys(r["method"] for r in rows):
        for sigma in dict.fromkeys(r["sigma"] for r in rows):
            t = {r["N"]: r["time"] for r in rows
                 if r["family"] == "agent-dense" and r["method"] == meth and r["sigma"] == sigma}
            if 16 in t and 64 in t:
                out.append(f"{meth} sigma={sigma}: time grows as N^{np.log(t[64] / t[16]) / np.log(4):.2f} "
                           f"from N=16 ({t[16]:.2f} s) to N=64 ({t[64]:.2f} s)")
    return "\n".join(out)


def compare_velocity(rows) -> str:
    """Per method with an ``@vel`` twin: median time and distance over the twin's, row by row,
    and summed over the rows (the acceleration rows' cost on the same inputs)."""
    out = []
    by = {(r["family"], r["N"], r["sigma"], r["method"]): r for r in rows}
    for meth in dict.fromkeys(r["method"] for r in rows):
        if meth.endswith("@vel") or not any(k[3] == f"{meth}@vel" for k in by):
            continue
        pairs = [(r, by[k[:3] + (f"{meth}@vel",)]) for k, r in by.items()
                 if k[3] == meth and k[:3] + (f"{meth}@vel",) in by]
        for a, v in pairs:
            out.append(f"{meth} {a['family']} N={a['N']} sigma={a['sigma']}: time {a['time'] / v['time']:.2f}x, "
                       f"distance {a['dist'] / v['dist']:.2f}x, success {a['success']:.0f}% vs {v['success']:.0f}%")
        ok = [(a, v) for a, v in pairs if a["success"] == 100 and v["success"] == 100]
        if not ok:
            continue
        ta, tv = sum(a["time"] for a, _ in ok), sum(v["time"] for _, v in ok)
        da, dv = sum(a["dist"] for a, _ in ok), sum(v["dist"] for _, v in ok)
        rt = np.median([a["time"] / v["time"] for a, v in ok])
        out.append(f"{meth} with the acceleration rows over without, same inputs, the {len(ok)} rows both "
                   f"solve: summed median time {ta / tv:.2f}x (median of the rows' ratios {rt:.2f}x), "
                   f"summed median distance {da / dv:.2f}x; success with / without: "
                   f"{sum(a['success'] for a, _ in pairs) / len(pairs):.0f}% / "
                   f"{sum(v['success'] for _, v in pairs) / len(pairs):.0f}%")
    return "\n".join(out)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="few instances, N <= 16 (a few minutes)")
    ap.add_argument("--seeds", type=int, default=None, help="instances per case (default 2 quick, 5 full)")
    ap.add_argument("--methods", default="newton,alm,ipopt,hybrid")
    ap.add_argument("--sigmas", default="0.02,0.05")
    ap.add_argument("--time-limit", type=float, default=None, help="seconds per projection (default 20 quick, 120 full)")
    ap.add_argument("--margin", type=float, default=0.0, help="radius inflation [m] (default 0)")
    ap.add_argument("--pure", action="store_true",
                    help="the projection alone (pdmsim project --no-repair): no re-routed or prioritized starts")
    ap.add_argument("--compare-velocity", action="store_true",
                    help="also run every method without amax (METHOD@vel) and print the ratios")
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
    if a.compare_velocity:
        methods = [x for meth in methods for x in (meth, f"{meth}@vel") if not meth.endswith("@vel")]
    sigmas = [float(s) for s in a.sigmas.split(",")]
    rows = []
    t0 = time.perf_counter()
    for family, n, m in cases:
        rows += run_case(family, n, m, seeds, sigmas, methods, limit, a.margin, a.pure)
    print()
    print(table(rows))
    g = growth(rows)
    if g:
        print("\n" + g)
    c = compare_velocity(rows)
    if c:
        print("\n" + c)
    print(f"\n{len(list(seeds))} instance(s) per row; total {time.perf_counter() - t0:.0f} s, "
          f"{os.cpu_count()} CPU cores (timings are wall times: run it on an otherwise idle machine).")


if __name__ == "__main__":
    main()

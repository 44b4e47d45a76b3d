"""Smoothing variants for the dataset's plans (``planners.classical.smooth``), measured.

    python scripts/bench_smooth.py                       # 20 instances of each spec
    python scripts/bench_smooth.py --count 5 --variants 4:0.5,16:0.5

For each spec (FAMILY:N) instances ``generate(family, seed=500 + k)`` are solved by the
prioritized planner; each variant PASSES:WEIGHT[:ROUNDS] is then applied to the same plans. Printed
per spec and variant: total path length of the plans before and after (the kept plan: the
smoothed one, or the raw one where it was refused), the ratio, the share of plans kept
smoothed, the mean acceleration |X[h+1] - 2 X[h] + X[h-1]| / dt^2 over all waypoints
[m/s^2] (how jagged the plans are), and the median / max time of the smoothing step per
instance. A row A>B is the ladder: variant A, and where A was refused, variant B. Seeds 500+ are
apart from the tests' (< 100) and the training sets' (instance_seed hashes of base seeds
>= 2001).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pdmsim.generators import generate  # noqa: E402
from planners.classical.prioritized import plan_prioritized  # noqa: E402
from planners.classical.smooth import smooth_plan  # noqa: E402

SPECS = "obstacle-dense:4,obstacle-dense:8,narrow-corridor:2,narrow-corridor:4,circle-swap:8,agent-dense:16"
VARIANTS = "4:0.5,16:0.5,64:0.5"  # ROUNDS 1


def accel(scn, X: np.ndarray) -> float:
    """Mean |second difference| / dt^2 over the interior waypoints of X (N, H, 2) [m/s^2]."""
    return float(np.linalg.norm(np.diff(X, 2, axis=1), axis=-1).mean() / scn.dt ** 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--count", type=int, default=20)
    ap.add_argument("--specs", default=SPECS)
    ap.add_argument("--variants", default=VARIANTS)
    a = ap.parse_args()
    variants = [(int(v[0]), float(v[1]), int(v[2]) if len(v) > 2 else 1)
                for v in (x.split(":") for x in a.variants.split(","))]
    print("| spec | variant | plans | length before [m] | after [m] | after/before | kept | "
          "mean accel before / after [m/s^2] | median s | max s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for spec in a.specs.split(","):
        fam, n = spec.split(":")
        plans = []
        pp_t = []
        for k in range(a.count):
            scn = generate(fam, seed=500 + k, n_agents=int(n))
            t0 = time.perf_counter()
            res = plan_prioritized(scn, seed=500 + k)
            pp_t.append(time.perf_counter() - t0)
            if res.solved:
                plans.append((scn, res.trajectories))
        runs = {}
        for passes, w, rounds in variants:
            runs[f"{passes}:{w:g}:{rounds}"] = [smooth_plan(scn, X, passes=passes, weight=w, rounds=rounds)
                                                for scn, X in plans]
        names = list(runs)
        for a_, b_ in zip(names[1:], names[:-1]):  # the ladder: stronger first, the weaker where refused
            runs[f"{a_}>{b_}"] = [ra if ra.smoothed else rb for ra, rb in zip(runs[a_], runs[b_])]
            for ra, rb, r in zip(runs[a_], runs[b_], runs[f"{a_}>{b_}"]):
                if not ra.smoothed:  # the ladder paid for both attempts
                    r.time_s = ra.time_s + rb.time_s
        for name, rs in runs.items():
            before = sum(r.length_before for r in rs)
            after = sum(r.length_after for r in rs)
            kept = sum(r.smoothed for r in rs)
            times = [r.time_s for r in rs]
            acc0 = np.mean([accel(scn, X) for scn, X in plans])
            acc1 = np.mean([accel(scn, r.trajectories) for (scn, _), r in zip(plans, rs)])
            print(f"| {spec} | {name} | {len(plans)} | {before:.2f} | {after:.2f} | "
                  f"{after / before:.4f} | {kept}/{len(plans)} | {acc0:.3f} / {acc1:.3f} | "
                  f"{np.median(times):.3f} | {max(times):.3f} |", flush=True)
        print(f"| {spec} | (planner) | {len(plans)} | | | | | | {np.median(pp_t):.3f} | {max(pp_t):.3f} |",
              flush=True)


if __name__ == "__main__":
    main()

"""Time and peak memory of the referee at fleet size (target: at most 2 s and 1 GB at 256 robots).

    python scripts/bench_check_scale.py [--agents 16 64 128 256] [--obstacles 100] [--repeats 3]

For each N: an agent-dense instance (``generate("agent-dense", seed, n_agents=N,
n_obstacles=0)``: 16 agents per square metre, side sqrt(N/16) m) with ``--obstacles``
cylinders of radius 0.01-0.03 m added at random (they may overlap starts: the plan, not
the scenario, is measured), and its straight line perturbed by 5 mm noise, so there are
near pairs and violations. Prints per N: ``check`` (plain, and with the tracker's
per-waypoint margins), ``worst_violation`` (the projection's certificate), and the dense
definition (``violation_amounts`` + ``continuous_penetrations``, what the certificate
computed before it shared check's active sets): best wall time of the repeats and the
peak of Python-tracked memory (tracemalloc, numpy arrays included) of one call; then the
growth exponent of each between consecutive N.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pdmsim import constraints as C  # noqa: E402
from pdmsim.generators import generate  # noqa: E402
from pdmsim.margins import resolve_margins  # noqa: E402
from pdmsim.scenario import Scenario  # noqa: E402


def instance(n: int, m: int, seed: int = 0):
    base = generate("agent-dense", seed, n_agents=n, n_obstacles=0)
    rng = np.random.default_rng(seed)
    lo, hi = base.workspace
    s = Scenario(**{**base.__dict__, "obstacle_centers": rng.uniform(lo, hi, (m, 2)),
                    "obstacle_radii": rng.uniform(0.01, 0.03, m), "cylinder_ids": None})
    P = s.straight_line() + rng.normal(0, 0.005, (n, s.horizon, 2))
    P[:, 0], P[:, -1] = s.starts, s.goals
    return s, P


def measure(fn, repeats: int) -> tuple[float, float]:
    """(best seconds, peak MiB of one call)."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return best, peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, nargs="+", default=[16, 64, 128, 256])
    ap.add_argument("--obstacles", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    stages = {
        "check": lambda s, P, m: C.check(s, P),
        "check+margins": lambda s, P, m: C.check(s, P, margins=m),
        "worst_violation": lambda s, P, m: C.worst_violation(s, P, margins=m),
        "dense definition": lambda s, P, m: (C.violation_amounts(s, P, margins=m),
                                             C.continuous_penetrations(s, P, margins=m)),
    }
    rows = {k: [] for k in stages}
    print(f"{'agents':>6} {'stage':>17} {'s':>8} {'peak MiB':>9} {'violations':>10} {'cont':>6}")
    for n in a.agents:
        s, P = instance(n, a.obstacles)
        m = resolve_margins(s)
        rep = C.check(s, P)
        for k, fn in stages.items():
            t, mem = measure(lambda: fn(s, P, m), a.repeats)
            rows[k].append((n, t, mem))
            print(f"{n:>6} {k:>17} {t:>8.3f} {mem:>9.1f} {sum(rep.violations.values()):>10} "
                  f"{rep.continuous_collisions:>6}")
    print("growth exponent (time) between consecutive N:")
    for k, r in rows.items():
        ex = [math.log(r[q + 1][1] / r[q][1]) / math.log(r[q + 1][0] / r[q][0]) for q in range(len(r) - 1)]
        print(f"  {k:>17}: " + ", ".join(f"{r[q][0]}->{r[q + 1][0]}: {e:.2f}" for q, e in enumerate(ex)))


if __name__ == "__main__":
    main()

"""The default projection of the straight line (what ``pdmsim project`` runs: ``repair`` with
the default method and repair policy, the tracker's margins) on boxes and moving cylinders.

    python scripts/bench_projection_worlds.py [--instances 10] [--first-seed 5000]

Families warehouse, rooms, crossing, seeds first-seed .. first-seed + instances - 1 (not the
tests' seeds, not the suites'). Per family: the share feasible by ``check`` with the margins,
the median and largest time, and the time over the same instance with every box replaced by
a cylinder of the same area and every moving cylinder held still where it starts
(``bench_pp.boxes_as_cylinders``; an instance whose cylinder covers a start or goal is
skipped and counted), both measured in the same run.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from bench_pp import boxes_as_cylinders
from pdmsim.generators import generate
from pdmsim.margins import check_with_margins
from planners.repair import repair


def _project(scn, time_limit: float):
    t0 = time.perf_counter()
    res = repair(scn, scn.straight_line(), time_limit=time_limit)
    dt = time.perf_counter() - t0
    ok = check_with_margins(scn, res.positions).feasible
    return ok, dt, res.certificate


def run(families=("warehouse", "rooms", "crossing"), instances: int = 10, first_seed: int = 5000,
        time_limit: float = 60.0) -> list:
    rows = []
    for fam in families:
        feas, times, ratios, skipped, starts = 0, [], [], 0, {}
        for seed in range(first_seed, first_seed + instances):
            scn = generate(fam, seed=seed)
            ok, dt, cert = _project(scn, time_limit)
            feas += ok
            times.append(dt)
            starts[cert.start] = starts.get(cert.start, 0) + 1
            line = f"  {scn.name}: {'feasible' if ok else 'FAILED ' + cert.reason} in {dt:.2f} s ({cert.start})"
            if scn.n_boxes or scn.n_movers:
                cyl = boxes_as_cylinders(scn)
                if cyl is None:
                    skipped += 1
                else:
                    ok_c, dt_c, _ = _project(cyl, time_limit)
                    ratios.append(dt / dt_c)
                    line += f"; cylinders {'feasible' if ok_c else 'FAILED'} in {dt_c:.2f} s, ratio {ratios[-1]:.2f}"
            print(line, file=sys.stderr, flush=True)
        row = {"family": fam, "instances": instances, "feasible_pct": 100.0 * feas / instances,
               "median_time_s": float(np.median(times)), "max_time_s": float(np.max(times)), "starts": starts}
        if ratios:
            row.update(cylinder_instances=len(ratios), skipped_cylinder=skipped,
                       median_ratio=float(np.median(ratios)), max_ratio=float(np.max(ratios)))
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=5000)
    ap.add_argument("--time-limit", type=float, default=60.0)
    a = ap.parse_args(argv)
    run(instances=a.instances, first_seed=a.first_seed, time_limit=a.time_limit)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The default projection of the straight line (what ``pdmsim project`` runs: ``repair`` with
the default method and repair policy, the tracker's margins) on boxes and moving cylinders.

    python scripts/bench_projection_worlds.py [--instances 10] [--first-seed 5000]

Families warehouse, rooms, crossing, seeds first-seed .. first-seed + instances - 1 (not the
tests' seeds, not the suites'). Per family: the share feasible by ``check`` with the margins,
the median and largest time (wall and this process's CPU), and the CPU time over that of the
same instance with only static cylinders, two ways, each measured in the same run:

- ``area``: every box replaced by one cylinder of the same area at its centre
  (``bench_pp.boxes_as_cylinders``): a much narrower obstacle than a shelf or a wall;
- ``rows``: every box covered by a row of overlapping cylinders (``bench_pp.boxes_as_cylinder_rows``):
  the same wall, built of cylinders;

and in both every moving cylinder held still where it starts. An instance whose twin covers a
start or goal is skipped for that twin and counted. One projection runs first, untimed, so no
figure includes an import.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import pdmsim  # noqa: F401 - before numpy: one BLAS thread, as on the command line (pdmsim.threads)
import numpy as np

from bench_pp import boxes_as_cylinder_rows, boxes_as_cylinders
from pdmsim.generators import generate
from pdmsim.margins import check_with_margins
from planners.repair import repair

TWINS = {"area": boxes_as_cylinders, "rows": boxes_as_cylinder_rows}


def _project(scn, time_limit: float):
    """(feasible with the margins, wall [s], CPU [s], certificate) of the default projection."""
    t0, c0 = time.perf_counter(), time.process_time()
    res = repair(scn, scn.straight_line(), time_limit=time_limit)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    ok = check_with_margins(scn, res.positions).feasible
    return ok, dt, dc, res.certificate


def run(families=("warehouse", "rooms", "crossing"), instances: int = 10, first_seed: int = 5000,
        time_limit: float = 60.0) -> list:
    warm = generate(families[0], seed=first_seed)
    _project(warm, time_limit)  # imports and first-call set-up, untimed
    rows = []
    for fam in families:
        feas, times, cpus, starts = 0, [], [], {}
        ratios = {name: [] for name in TWINS}
        skipped = {name: 0 for name in TWINS}
        for seed in range(first_seed, first_seed + instances):
            scn = generate(fam, seed=seed)
            ok, dt, dc, cert = _project(scn, time_limit)
            feas += ok
            times.append(dt)
            cpus.append(dc)
            starts[cert.start] = starts.get(cert.start, 0) + 1
            line = f"  {scn.name}: {'feasible' if ok else 'FAILED ' + cert.reason} in {dt:.2f} s, {dc:.2f} s CPU ({cert.start})"
            if scn.n_boxes or scn.n_movers:
                for name, twin_of in TWINS.items():
                    if name == "rows" and not scn.n_boxes:
                        continue  # without boxes the two twins are the same scenario
                    twin = twin_of(scn)
                    if twin is None:
                        skipped[name] += 1
                        continue
                    ok_c, _, dc_c, cert_c = _project(twin, time_limit)
                    ratios[name].append(dc / dc_c)
                    line += (f"; {name} {'feasible' if ok_c else 'FAILED'} in {dc_c:.2f} s CPU "
                             f"({cert_c.start}), ratio {ratios[name][-1]:.2f}")
            print(line, file=sys.stderr, flush=True)
        row = {"family": fam, "instances": instances, "feasible_pct": 100.0 * feas / instances,
               "median_time_s": float(np.median(times)), "max_time_s": float(np.max(times)),
               "median_cpu_s": float(np.median(cpus)), "max_cpu_s": float(np.max(cpus)), "starts": starts}
        for name, r in ratios.items():
            if r:
                row.update({f"{name}_instances": len(r), f"{name}_skipped": skipped[name],
                            f"{name}_median_ratio": float(np.median(r)), f"{name}_max_ratio": float(np.max(r))})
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

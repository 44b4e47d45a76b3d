"""Benchmark of the prioritized planner (success, path length and time targets) and the dataset builder's throughput.

    python scripts/bench_pp.py            # the full run (tens of minutes on 2 loaded cores)
    python scripts/bench_pp.py --quick    # a few minutes
    python scripts/bench_pp.py --json out.json
    python scripts/bench_pp.py --worlds   # boxes and moving cylinders: suites WH1, RM1, CX1
    python scripts/bench_pp.py --worlds --fresh 20   # new seeds of warehouse, rooms, crossing

Suites (seeded, so every run plans the same instances):

- obstacle-dense: ``generate("obstacle-dense", seed)`` (4 agents, 20 cylinders); % solved,
  median time, mean over solved instances of total path length / sum of straight-line
  start-goal distances (the lower bound).
- ctrm: CTRM's own setting, built here by ``ctrm_instance`` (21-29 agents in the unit square,
  radii 0.0156/0.0195/0.0234 m with per-step speeds 0.03125/0.039/0.047 m, 10 cylinders of
  radius 0.025-0.04 m, H = 64, dt = 0.1 s).
- narrow-corridor: ``generate("narrow-corridor", seed)`` pairs swapping through a corridor.
- throughput: ``build_dataset("obstacle-dense", K, workers=2)``, instances/hour, and the
  hours a 10 000-instance build would take at that rate.

Every solved plan is re-checked here with ``pdmsim.constraints.check`` (margin-inflated radii).

``--worlds`` (``run_worlds``): every instance of the suites WH1, RM1, CX1 (or their first
``--instances``) planned by pp (seed 0, 60 s limit): % feasible with the margins, time per plan,
and each plan run in MuJoCo (``pdmsim.execute.simulate``: contact events, goals reached). For
WH1 and RM1 also the same instance with every box replaced by a cylinder of the same area at
its centre, and for CX1 each moving cylinder held still where it starts
(``boxes_as_cylinders``; an instance whose start or goal such a cylinder covers is skipped
and counted), planned by pp with its defaults: the box (mover) time over the cylinder time,
both measured in the same run, by this process's CPU time (``median_ratio``; the wall-clock
ratio beside it, ``median_wall_ratio``: on a shared machine the wall times carry the other
work's load). One plan runs first, untimed, so no figure includes an import.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pdmsim.constraints import path_length  # noqa: E402
from pdmsim.scenario import Scenario  # noqa: E402
from pdmsim.margins import check_with_margins  # noqa: E402
from planners.classical.prioritized import plan_prioritized  # noqa: E402

CTRM_RADII = np.array([0.0156, 0.0195, 0.0234])  # m
CTRM_STEPS = np.array([0.03125, 0.039, 0.047])  # m per step
CTRM_DT = 0.1  # s


def ctrm_instance(seed: int, gap: float = 0.005) -> Scenario:
    """One instance of CTRM's agent-dense setting; starts (and goals) keep ``gap`` [m] plus the
    tracker's margin between discs, obstacles and walls."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(21, 30))
    cls = rng.integers(0, 3, n)
    radii, vmax = CTRM_RADII[cls], CTRM_STEPS[cls] / CTRM_DT
    orad = rng.uniform(0.025, 0.04, 10)
    oc = rng.uniform(0.0, 1.0, (10, 2))
    from controllers.tracker import tracking_error_bound

    pad = np.asarray(tracking_error_bound(vmax, CTRM_DT), float) + gap  # (N,)

    def place() -> np.ndarray:
        pts: list[np.ndarray] = []
        while len(pts) < n:
            i = len(pts)
            r = radii[i] + pad[i]
            p = rng.uniform(r, 1.0 - r, 2)
            if np.any(np.linalg.norm(oc - p, axis=1) < orad + r):
                continue
            if any(np.linalg.norm(q - p) < r + radii[j] + pad[j] for j, q in enumerate(pts)):
                continue
            pts.append(p)
        return np.array(pts)

    starts, goals = place(), place()
    return Scenario(f"ctrm-{seed:04d}", "ctrm", np.array([[0.0, 0.0], [1.0, 1.0]]), 64, CTRM_DT,
                    starts, goals, radii, vmax, oc, orad).validate()


def run_suite(name: str, make, seeds, time_limit: float) -> dict:
    times, ratios, solved, reasons = [], [], 0, {}
    for s in seeds:
        scn = make(s)
        t0 = time.perf_counter()
        res = plan_prioritized(scn, seed=s, time_limit=time_limit)
        times.append(time.perf_counter() - t0)
        if res.solved:
            assert check_with_margins(scn, res.trajectories).feasible
            solved += 1
            lower = np.linalg.norm(scn.goals - scn.starts, axis=1).sum()
            ratios.append(path_length(res.trajectories) / lower)
        else:
            key = res.stats["reason"].split(" (")[0].split(": ", 1)[-1]
            reasons[key] = reasons.get(key, 0) + 1
        print(f"  {name} seed {s}: {scn.n_agents} agents, {'solved' if res.solved else 'FAILED'} "
              f"in {times[-1]:.2f} s", file=sys.stderr)
    return {"suite": name, "instances": len(times), "solved_pct": 100.0 * solved / len(times),
            "median_time_s": float(np.median(times)), "max_time_s": float(np.max(times)),
            "mean_length_ratio": float(np.mean(ratios)) if ratios else None,
            "time_limit_s": time_limit, "failures": reasons}


def throughput(count: int, workers: int) -> dict:
    from pdmsim.dataset import build_dataset

    with tempfile.TemporaryDirectory() as d:
        s = build_dataset("obstacle-dense", count, Path(d) / "od.npz", seed=1000, workers=workers,
                          progress=False)
    rate = s["attempted"] / s["time_s"] * 3600.0
    return {"suite": "throughput", "instances": s["attempted"], "workers": workers,
            "solved_pct": 100.0 * s["solved_fraction"], "time_s": s["time_s"],
            "instances_per_hour": rate, "hours_for_10000": 10000.0 / rate}


def boxes_as_cylinders(scn: Scenario) -> Scenario | None:
    """``scn`` with static cylinders only: each box replaced by a cylinder of the same area at
    its centre (radius sqrt(w h / pi)) and each moving cylinder by a static one of its radius
    where it starts; None where that is not a valid scenario (a start or goal covered)."""
    import dataclasses

    from pdmsim.errors import InputError

    r = np.sqrt(scn.boxes[:, 2] * scn.boxes[:, 3] / np.pi)
    out = dataclasses.replace(
        scn, obstacle_centers=np.concatenate([scn.obstacle_centers, scn.boxes[:, :2],
                                              scn.mover_centers([0.0])[0].reshape(-1, 2)]),
        obstacle_radii=np.concatenate([scn.obstacle_radii, r, scn.mover_radii]), boxes=np.zeros((0, 5)),
        mover_radii=np.zeros(0), mover_paths=(), cylinder_ids=None, box_ids=None, mover_ids=None)
    try:
        return out.validate()
    except InputError:
        return None


def boxes_as_cylinder_rows(scn: Scenario) -> Scenario | None:
    """``scn`` with static cylinders only that block what its boxes block: each box covered by
    a row of k = ceil(long side / short side) overlapping cylinders along its long axis, each
    the circumscribed disc of one of the k equal cells (radius hypot(long / 2k, short / 2)),
    and each moving cylinder held still where it starts; None where that is not a valid
    scenario (a start or goal covered). A wall stays a wall (a straight line through it needs
    the same detour), where ``boxes_as_cylinders``' one disc of the same area is much
    narrower than a shelf and mostly skirted."""
    import dataclasses

    from pdmsim.errors import InputError

    cs, rs = [np.zeros((0, 2))], [np.zeros(0)]
    for cx, cy, w, h, a in scn.boxes:
        long, short, ang = (w, h, a) if w >= h else (h, w, a + np.pi / 2)
        k = int(np.ceil(long / short))
        u = np.array([np.cos(ang), np.sin(ang)])
        cs.append(np.array([cx, cy]) + np.outer(-long / 2 + long / k * (np.arange(k) + 0.5), u))
        rs.append(np.full(k, np.hypot(long / (2 * k), short / 2)))
    out = dataclasses.replace(
        scn, obstacle_centers=np.concatenate([scn.obstacle_centers] + cs + [scn.mover_centers([0.0])[0].reshape(-1, 2)]),
        obstacle_radii=np.concatenate([scn.obstacle_radii] + rs + [scn.mover_radii]), boxes=np.zeros((0, 5)),
        mover_radii=np.zeros(0), mover_paths=(), cylinder_ids=None, box_ids=None, mover_ids=None)
    try:
        return out.validate()
    except InputError:
        return None


FRESH_BASE = 700_000  # --fresh: seeds FRESH_BASE + k of each family (the suites use >= 900 000)


def run_worlds(names=("WH1", "RM1", "CX1"), instances: int | None = None, time_limit: float = 60.0,
               fresh: int | None = None, agents: int | None = None) -> list:
    """The rows of ``--worlds``; ``fresh`` K: instead of the suites, K new instances of each
    family (``generate(family, seed=FRESH_BASE + k, n_agents=agents)``, None: default sizes)."""
    from pdmsim.bench.suites import load_suite
    from pdmsim.execute import simulate
    from pdmsim.generators import generate

    if fresh:
        sets = [(f, [generate(f, seed=FRESH_BASE + k, n_agents=agents) for k in range(fresh)]) for f in ("warehouse", "rooms", "crossing")]
    else:
        sets = [(name, load_suite(name).scenarios[:instances]) for name in names]
    out = []
    plan_prioritized(sets[0][1][0], seed=0, time_limit=time_limit)  # imports and set-up, untimed
    for name, scns in sets:
        times, cpus, feas, clean, ratio_pp, ratio_wall, skipped, reasons, fallback = [], [], 0, 0, [], [], 0, {}, 0
        for scn in scns:
            t0, c0 = time.perf_counter(), time.process_time()
            res = plan_prioritized(scn, seed=0, time_limit=time_limit)
            times.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            ok = res.solved and check_with_margins(scn, res.trajectories).feasible
            feas += ok
            fallback += "fit_fallback" in res.stats
            line = (f"  {scn.name}: {'feasible' if ok else 'FAILED ' + res.stats.get('reason', '')} "
                    f"in {times[-1]:.2f} s, {cpus[-1]:.2f} s CPU")
            if ok:
                ex = simulate(scn, res.trajectories)
                clean += ex.contacts == 0 and ex.goals_reached == scn.n_agents
                line += f", MuJoCo {ex.contacts} contacts, goals {ex.goals_reached}/{scn.n_agents}"
            else:
                key = res.stats.get("reason", "?").split(" (")[0]
                reasons[key] = reasons.get(key, 0) + 1
            if scn.n_boxes or scn.n_movers:
                cyl = boxes_as_cylinders(scn)
                if cyl is None:
                    skipped += 1
                else:
                    t1, c1 = time.perf_counter(), time.process_time()
                    plan_prioritized(cyl, seed=0, time_limit=time_limit)
                    ratio_pp.append(cpus[-1] / (time.process_time() - c1))
                    ratio_wall.append(times[-1] / (time.perf_counter() - t1))
                    line += f"; over equal-area cylinders {ratio_pp[-1]:.2f} (CPU), {ratio_wall[-1]:.2f} (wall)"
            print(line, file=sys.stderr, flush=True)
        row = {"suite": name, "instances": len(scns), "feasible_pct": 100.0 * feas / len(scns),
               "mujoco_clean": clean, "median_time_s": float(np.median(times)),
               "max_time_s": float(np.max(times)), "median_cpu_s": float(np.median(cpus)),
               "max_cpu_s": float(np.max(cpus)), "failures": reasons, "fit_fallback": fallback}
        if ratio_pp:
            row.update(cylinder_instances=len(ratio_pp), skipped_cylinder=skipped,
                       median_ratio=float(np.median(ratio_pp)), max_ratio=float(np.max(ratio_pp)),
                       median_wall_ratio=float(np.median(ratio_wall)), max_wall_ratio=float(np.max(ratio_wall)))
        out.append(row)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer instances (a few minutes)")
    ap.add_argument("--json", default=None, help="also write the results to this file")
    ap.add_argument("--workers", type=int, default=2, help="processes for the throughput run")
    ap.add_argument("--worlds", action="store_true",
                    help="boxes and moving cylinders instead: the suites WH1, RM1, CX1 (run_worlds)")
    ap.add_argument("--instances", type=int, default=None, help="with --worlds: the first K of each suite")
    ap.add_argument("--fresh", type=int, default=None, metavar="K",
                    help="with --worlds: K new instances of each family instead of the suites")
    ap.add_argument("--agents", type=int, default=None, help="with --fresh: agents per instance (default: the family's)")
    a = ap.parse_args(argv)
    from pdmsim.generators import generate

    if a.worlds:
        results = run_worlds(instances=a.instances, fresh=a.fresh, agents=a.agents)
        for r in results:
            print(json.dumps(r))
        if a.json:
            Path(a.json).write_text(json.dumps(results, indent=1) + "\n")
        return 0

    n_od, n_ctrm, n_nc, n_tp = (20, 5, 20, 20) if a.quick else (100, 30, 100, 100)
    results = [
        run_suite("obstacle-dense", lambda s: generate("obstacle-dense", seed=s), range(n_od), 30.0),
        run_suite("ctrm", ctrm_instance, range(n_ctrm), 60.0),
        run_suite("narrow-corridor", lambda s: generate("narrow-corridor", seed=s), range(n_nc), 30.0),
        run_suite("narrow-corridor-4", lambda s: generate("narrow-corridor", seed=s, n_agents=4),
                  range(n_nc), 30.0),
        throughput(n_tp, a.workers),
    ]
    for r in results:
        print(json.dumps(r))
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

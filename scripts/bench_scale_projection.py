"""The projection stages of ``bench_scale.py``: what ``pdmsim project`` costs at fleet size.

Every stage returns the dict ``bench_scale`` expects: "time" [s] (the measured part), "cpu"
[s] (the CPU time of this process and its finished children over the same part), "feasible", optional "plan" (N, H, 2) and a
"note". Feasible is the projection's own verdict: the referee with the tracker's margins.

- ``project-newton``, ``project``: ``planners.repair.repair`` (what ``pdmsim project`` runs) on
  the straight line of the stage's instance (among cylinders), by ``newton`` and by the
  default method. Where that fails within the limit the time is where it stopped.
- ``project-free``, ``project-free-newton``: the same call on the straight line of the
  cylinder-free instance ``generate("agent-dense", seed=FREE_SEED, n_agents=N,
  n_obstacles=0)`` (the robots' density of the stage's instance, no cylinders), where the
  projection converges from the input at every size: the projection's own cost as the fleet
  grows, without the repair's other starts: the growth exponent 64 -> 256 robots that the
  target "no worse than N^1.5 for the projection" (docs/scale.md) is judged by.
- ``project-free-warm``: the warm projection: that instance's cold projection (default
  method, not timed) perturbed by seeded noise (WARM_SIGMA_M on every robot's interior
  waypoints, WARM_SEED), then ``repair(..., warm=cold)``, the projection of the perturbed
  plan started at the cold result; only this second call is timed.
"""
from __future__ import annotations

import os
import time

import numpy as np

FREE_SEED = 5            # the cylinder-free instance agent-dense --seed 5
WARM_SIGMA_M = 0.005     # project-free-warm: the perturbation's standard deviation [m] per coordinate
WARM_SEED = 0            # project-free-warm: the perturbation's seed


def free_instance(n: int, seed: int = FREE_SEED):
    """The cylinder-free agent-dense instance of ``n`` robots, generator seed ``seed``
    (module docstring)."""
    from pdmsim.generators import generate

    return generate("agent-dense", seed=seed, n_agents=n, n_obstacles=0)


def perturbed(P: np.ndarray, sigma: float = WARM_SIGMA_M, seed: int = WARM_SEED) -> np.ndarray:
    """P (N, H, 2) [m] plus N(0, sigma) noise on every interior waypoint (start and goal kept)."""
    Q = np.array(P, float)
    Q[:, 1:-1] += np.random.default_rng(seed).normal(0.0, sigma, Q[:, 1:-1].shape)
    return Q


def _timed_repair(scn, X, limit: float, method, **kw):
    from planners.repair import repair

    if method is not None:
        kw["method"] = method
    t, c = time.perf_counter(), cpu_time()
    res = repair(scn, X, time_limit=limit, **kw)
    return res, time.perf_counter() - t, cpu_time() - c


def cpu_time() -> float:
    """CPU seconds of this process and of its finished children (the projection runs IPOPT
    rounds in forked children, ``planners/projection/bounded.py``)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _row(res, el: float, cpu: float, what: str) -> dict:
    """A stage's row; "outer" is the outer iterations of every projection the repair ran
    (``Certificate.attempts``), the work the CPU time was spent on, not only the returned plan's."""
    c = res.certificate
    outer = int(sum(a.get("outer", 0) for a in c.attempts))
    return {"time": el, "cpu": cpu, "feasible": bool(res.feasible), "plan": res.positions if res.feasible else None,
            "outer": outer,
            "note": f"[{what}] feasible={res.feasible} ({c.method}, start {c.start}, {outer} outer in all tries, "
                    f"|Y - X| {c.distance:.3f} m, max violation {c.max_violation:.2g} m"
                    + (", timed out" if c.timed_out else "") + ")"}


def st_project(scn, limit, plan, method=None):
    """``pdmsim project`` on the straight line of the stage's instance, cold; then warm (the
    same target, ``warm=`` the cold result) where the cold one certified."""
    X = scn.straight_line()
    res, el, cpu = _timed_repair(scn, X, limit, method)
    out = _row(res, el, cpu, "straight line")
    if res.feasible:
        warm, wel, _ = _timed_repair(scn, X, limit, method, warm=res)
        out["note"] += f"; warm {wel:.2f} s feasible={warm.feasible}"
    return out


def st_project_free(scn, limit, plan, method=None, seed=FREE_SEED):
    """``pdmsim project`` on the straight line of the cylinder-free instance (generator seed
    ``seed``), cold."""
    free = free_instance(scn.n_agents, seed)
    res, el, cpu = _timed_repair(free, free.straight_line(), limit, method)
    out = _row(res, el, cpu, f"no cylinders, seed {seed}, straight line")
    out.pop("plan")  # another scenario's plan: not for the stages that follow
    return out


def st_project_free_warm(scn, limit, plan, seed=FREE_SEED):
    """The warm projection of the cylinder-free instance's (generator seed ``seed``) cold
    result, perturbed."""
    free = free_instance(scn.n_agents, seed)
    cold, el, cpu = _timed_repair(free, free.straight_line(), limit, None)
    if not cold.feasible:
        return {"time": None, "note": f"no cold plan to start from ({el:.1f} s, {cpu:.1f} s CPU)"}
    target = perturbed(cold.positions)
    res, wel, wcpu = _timed_repair(free, target, limit, None, warm=cold)
    out = _row(res, wel, wcpu, f"no cylinders, seed {seed}, cold result + N(0, {WARM_SIGMA_M * 1e3:g} mm)")
    out.pop("plan")
    out["note"] += f"; the cold projection {el:.2f} s / {cpu:.2f} s CPU, warm / cold CPU {wcpu / max(cpu, 1e-9):.2f}"
    return out


def free_plan(n: int, time_limit: float):
    """(the cylinder-free instance, its straight line's ``newton`` projection within
    ``time_limit`` [s], the CPU [s] it took) for ``execute-feasible``: a plan that passes
    ``check`` with the tracker's margins where the projection certifies."""
    from planners.projection import project

    free = free_instance(n)
    c0 = time.process_time()
    res = project(free, free.straight_line(), method="newton", time_limit=time_limit)
    return free, res, time.process_time() - c0


RUNNERS = {"project-newton": lambda s, l, p: st_project(s, l, p, "newton"),
           "project": st_project,
           "project-free-newton": lambda s, l, p, seed=FREE_SEED: st_project_free(s, l, p, "newton", seed),
           "project-free": st_project_free,
           "project-free-warm": st_project_free_warm}
SEEDED = ("project-free-newton", "project-free", "project-free-warm")  # take ``seed=`` (bench_scale --seeds)


def median_row(rows: list[dict], seeds: list[int]) -> dict:
    """One row from the rows of one stage over several instances (``seeds``, in order):
    the medians of wall time, CPU, outer iterations, CPU per outer iteration and peak
    memory over the rows that have a time; ``feasible`` only when every instance's is;
    ``runs`` keeps each instance's (seed, time, cpu, outer, feasible)."""
    timed = [r for r in rows if r.get("time") is not None]
    runs = [{"seed": s, **{k: r.get(k) for k in ("time", "cpu", "outer", "feasible")}} for s, r in zip(seeds, rows)]
    note = "; ".join(f"seed {s}: " + ("-" if r.get("time") is None else
                                      f"{r['time']:.2f} s / {r['cpu']:.2f} s CPU, {r.get('outer')} outer"
                                      + ("" if r.get("feasible", True) else " infeasible"))
                     for s, r in zip(seeds, rows))
    if len(timed) < len(rows):
        note += "; " + "; ".join(f"seed {s}: {r.get('note', '')}" for s, r in zip(seeds, rows) if r.get("time") is None)
    if not timed:
        return {"time": None, "runs": runs, "note": note}
    med = lambda key: float(np.median([r[key] for r in timed]))  # noqa: E731
    out = {"time": med("time"), "cpu": med("cpu"), "feasible": all(bool(r.get("feasible")) for r in rows),
           "runs": runs, "note": f"median of {len(timed)} of {len(rows)}: " + note}
    if all("peak" in r for r in timed):
        out.update(peak=med("peak"), grew=med("grew"))
    if all(r.get("outer") for r in timed):
        out["outer"] = med("outer")
        out["cpu_per_outer"] = float(np.median([r["cpu"] / r["outer"] for r in timed]))
    return out

"""Training data the way the paper made it: generated instances solved by prioritized planning.

``build_dataset(family, count, out)`` draws ``count`` instances of ``family`` with
``pdmsim.generators.generate``, solves each with ``planners.classical.prioritized`` in worker
processes (all cores by default), keeps the solved ones and writes

- ``out``: one compressed npz (format ``pdmsim.dataset/1``, below), written atomically;
- ``out`` with suffix ``.json``: a summary (attempted, solved, failures by reason, time, rate).

Instance ``k`` uses seed ``instance_seed(seed, k)``, for the generator and the planner alike,
so the data do not depend on how the work is scheduled; kept instances are sorted by ``k``.
(The planner's per-instance time limit is the one thing that can make a rerun differ: an
instance solved just before the limit on an idle machine may time out on a loaded one.)
Ctrl-C stops the workers and writes what was finished, then returns the summary with
``interrupted: true``.

npz layout, K kept instances, padded to Nmax agents, Mmax obstacles, Hmax waypoints (float
padding is NaN, integer padding 0; ``n_agents``/``n_obstacles``/``horizon`` give the real sizes):

====================  ===================  =============================================
key                   shape                meaning
====================  ===================  =============================================
format, family        ()                   ``"pdmsim.dataset/1"``, the family name
base_seed             ()                   the ``seed`` given to ``build_dataset``
index, seed           (K,) int64           instance number in the build, its seed
n_agents, n_obstacles (K,) int64
horizon               (K,) int64           H; ``dt`` (K,) float [s]
workspace             (K, 2, 2)            [[xmin, ymin], [xmax, ymax]] [m]
trajectories          (K, Nmax, Hmax, 2)   the plan [m]
starts, goals         (K, Nmax, 2)         [m]
radii, vmax           (K, Nmax)            [m], [m/s]
obstacle_centers      (K, Mmax, 2)         [m]; ``obstacle_radii`` (K, Mmax) [m]
time_s, restarts,     (K,)                 planner statistics (float, int, int)
expanded
stats_json            (K,) str             every planner statistic, as JSON
====================  ===================  =============================================

``load_dataset(path)`` gives the instances back as ``Instance`` objects (Scenario + plan).
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .fileio import atomic_path, write_json_atomic
from .scenario import Scenario

FORMAT = "pdmsim.dataset/1"
DEFAULT_TIME_LIMIT = 30.0  # seconds per instance


def instance_seed(base_seed: int, index: int) -> int:
    """A 63-bit seed for instance ``index`` of a build with ``base_seed`` (independent streams)."""
    state = np.random.SeedSequence([int(base_seed), int(index)]).generate_state(1, np.uint64)[0]
    return int(state >> np.uint64(1))


def summary_path(out: str | Path) -> Path:
    """Where the JSON summary of the dataset ``out`` goes: the same name with suffix ``.json``."""
    return Path(out).with_suffix(".json")


@dataclass
class Instance:
    """One kept instance: its scenario, the plan ``trajectories`` (N, H, 2) [m], and provenance."""

    scenario: Scenario
    trajectories: np.ndarray
    index: int
    seed: int
    stats: dict


# ------------------------------------------------------------------ one instance

def _solve(task: tuple) -> dict:
    """Generate and solve one instance (runs in a worker). Returns a plain dict of results."""
    from planners.classical.prioritized import plan_prioritized

    from .generators import generate

    family, index, seed, n_agents, n_obstacles, time_limit, margin = task
    t0 = time.perf_counter()
    try:
        scn = generate(family, seed=seed, n_agents=n_agents, n_obstacles=n_obstacles)
    except InputError as err:
        return {"index": index, "seed": seed, "solved": False, "reason": f"generator: {err}",
                "time_s": time.perf_counter() - t0}
    res = plan_prioritized(scn, seed=seed, time_limit=time_limit, margin=margin)
    out = {"index": index, "seed": seed, "solved": res.solved, "stats": res.stats,
           "reason": res.stats.get("reason", ""), "time_s": time.perf_counter() - t0}
    if res.solved:
        out["scenario"] = scn
        out["trajectories"] = res.trajectories
    return out


def _ignore_sigint() -> None:
    # Workers leave Ctrl-C to the parent, which terminates them and saves what is done.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# ------------------------------------------------------------------ the build

def build_dataset(family: str, count: int, out: str | Path, *, seed: int = 0,
                  workers: int | None = None, n_agents: int | None = None,
                  n_obstacles: int | None = None, time_limit: float = DEFAULT_TIME_LIMIT,
                  margin: float | None = None, progress: bool = True) -> dict:
    """Build the dataset described in the module docstring; returns the summary dict.

    ``workers``: processes (None: every core this process may use; 1: in this process).
    ``time_limit`` [s] per instance; ``margin`` [m] as ``plan_prioritized`` (None: the
    tracker's bound). ``progress`` shows a tqdm bar (solved count, ETA) on stderr.
    """
    from .generators import FAMILIES

    if family not in FAMILIES:
        raise InputError(f"family: unknown {family!r}; expected one of {', '.join(FAMILIES)}")
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise InputError(f"count: must be a positive integer, got {count!r}")
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise InputError(f"workers: must be a positive integer, got {workers!r}")
    if not (time_limit > 0):
        raise InputError(f"time_limit: must be positive, got {time_limit!r}")
    from tqdm import tqdm

    workers = min(int(workers), int(count))
    tasks = [(family, k, instance_seed(seed, k), n_agents, n_obstacles, float(time_limit), margin)
             for k in range(int(count))]
    results: dict[int, dict] = {}
    interrupted = False
    t0 = time.perf_counter()
    bar = tqdm(total=len(tasks), unit="inst", disable=not progress, dynamic_ncols=True)
    pool = None
    try:
        if workers == 1:
            stream = map(_solve, tasks)
        else:
            pool = mp.get_context("fork").Pool(workers, initializer=_ignore_sigint)
            stream = pool.imap_unordered(_solve, tasks, chunksize=1)
        for r in stream:
            results[r["index"]] = r
            bar.update(1)
            bar.set_postfix(solved=sum(x["solved"] for x in results.values()), refresh=False)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
        if pool is not None:
            if interrupted:
                pool.terminate()
            else:
                pool.close()
            pool.join()
    elapsed = time.perf_counter() - t0
    kept = [results[k] for k in sorted(results) if results[k]["solved"]]
    write_npz(out, family, seed, kept)
    reasons: dict[str, int] = {}
    for r in results.values():
        if not r["solved"]:
            key = r["reason"].split(" (")[0]
            reasons[key] = reasons.get(key, 0) + 1
    summary = {
        "format": FORMAT, "family": family, "file": str(out), "base_seed": int(seed),
        "requested": int(count), "attempted": len(results), "solved": len(kept),
        "solved_fraction": len(kept) / len(results) if results else 0.0,
        "interrupted": interrupted, "workers": workers, "time_limit_s": float(time_limit),
        "time_s": round(elapsed, 3),
        "instances_per_hour": round(3600.0 * len(results) / elapsed, 1) if elapsed > 0 else None,
        "median_plan_time_s": (float(np.median([r["time_s"] for r in results.values()]))
                               if results else None),
        "failures": reasons,
    }
    write_json_atomic(summary_path(out), summary)
    return summary


def write_npz(out: str | Path, family: str, base_seed: int, kept: list[dict]) -> None:
    """Write kept results (dicts with scenario, trajectories, index, seed, stats) atomically."""
    K = len(kept)
    scns = [r["scenario"] for r in kept]
    nmax = max((s.n_agents for s in scns), default=0)
    mmax = max((s.n_obstacles for s in scns), default=0)
    hmax = max((s.horizon for s in scns), default=0)
    f = lambda *shape: np.full(shape, np.nan)  # noqa: E731 - padded float arrays
    arr = {
        "trajectories": f(K, nmax, hmax, 2), "starts": f(K, nmax, 2), "goals": f(K, nmax, 2),
        "radii": f(K, nmax), "vmax": f(K, nmax), "obstacle_centers": f(K, mmax, 2),
        "obstacle_radii": f(K, mmax), "workspace": f(K, 2, 2), "dt": f(K),
    }
    for k, (r, s) in enumerate(zip(kept, scns)):
        n, m, h = s.n_agents, s.n_obstacles, s.horizon
        arr["trajectories"][k, :n, :h] = r["trajectories"]
        arr["starts"][k, :n] = s.starts
        arr["goals"][k, :n] = s.goals
        arr["radii"][k, :n] = s.radii
        arr["vmax"][k, :n] = s.vmax
        arr["obstacle_centers"][k, :m] = s.obstacle_centers
        arr["obstacle_radii"][k, :m] = s.obstacle_radii
        arr["workspace"][k] = s.workspace
        arr["dt"][k] = s.dt
    ints = lambda vals: np.array(vals, dtype=np.int64).reshape(K)  # noqa: E731
    arr.update(
        format=np.array(FORMAT), family=np.array(family), base_seed=np.array(int(base_seed)),
        index=ints([r["index"] for r in kept]), seed=ints([r["seed"] for r in kept]),
        n_agents=ints([s.n_agents for s in scns]), n_obstacles=ints([s.n_obstacles for s in scns]),
        horizon=ints([s.horizon for s in scns]),
        time_s=np.array([r["stats"].get("time_s", np.nan) for r in kept], float).reshape(K),
        restarts=ints([r["stats"].get("restarts", 0) for r in kept]),
        expanded=ints([r["stats"].get("expanded", 0) for r in kept]),
        stats_json=np.array([json.dumps(r["stats"]) for r in kept], dtype=str).reshape(K),
        names=np.array([s.name for s in scns], dtype=str).reshape(K),
    )
    with atomic_path(out) as tmp:
        # A file object, not a name: np.savez would append ".npz" to a name without it.
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arr)


def load_dataset(path: str | Path) -> list[Instance]:
    """Read a ``pdmsim.dataset/1`` file back into ``Instance`` objects (padding removed)."""
    try:
        z = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, ValueError):
        raise InputError(f"{path}: not a readable npz file") from None
    with z:
        if "format" not in z.files or str(z["format"]) != FORMAT:
            raise InputError(f"{path}: format: expected {FORMAT!r}")
        d = {k: z[k] for k in z.files}
    family = str(d["family"])
    out = []
    for k in range(len(d["index"])):
        n, m, h = int(d["n_agents"][k]), int(d["n_obstacles"][k]), int(d["horizon"][k])
        scn = Scenario(
            name=str(d["names"][k]), family=family, workspace=d["workspace"][k].copy(), horizon=h,
            dt=float(d["dt"][k]), starts=d["starts"][k, :n].copy(), goals=d["goals"][k, :n].copy(),
            radii=d["radii"][k, :n].copy(), vmax=d["vmax"][k, :n].copy(),
            obstacle_centers=d["obstacle_centers"][k, :m].reshape(m, 2).copy(),
            obstacle_radii=d["obstacle_radii"][k, :m].copy())
        out.append(Instance(scn, d["trajectories"][k, :n, :h].copy(), int(d["index"][k]),
                            int(d["seed"][k]), json.loads(str(d["stats_json"][k]))))
    return out
